"""``llha match`` / ``llha batch`` through the real command in a subprocess."""

import json
import shutil

import cv2
import numpy as np
import pytest

from llha_cli.checkpoint import default_weights_path
from llha_cli.geometry import rotation_error_deg
from llha_cli.scoring import MATCH_ARRAYS, PairResult

TOP_KEYS = {*PairResult.HEADER_KEYS, "intrinsics", "pose", "geometry", *MATCH_ARRAYS}  # a match document


def _without_timings(doc: dict) -> dict:
    return {k: v for k, v in doc.items() if k != "timings"}


def _assert_clean_error(proc, needle: str, code: int = 2):
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == code, proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(lines) == 1, proc.stderr
    assert needle in lines[0], proc.stderr
    assert proc.stdout == ""


def test_match_example_outputs_and_determinism(run_cli, example_dir, test_weights, tmp_path):
    a, b, K = example_dir / "leuvenA.jpg", example_dir / "leuvenB.jpg", example_dir / "K.txt"
    common = [a, b, "--K", K, "--weights", test_weights, "--max-keypoints", 800]
    proc = run_cli(
        "match",
        *common,
        "--json",
        "--out",
        tmp_path / "r.json",
        "--draw",
        tmp_path / "d.png",
        "--draw-rejected",
        "--colmap-db",
        tmp_path / "db.db",
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)  # stdout holds exactly one JSON document
    assert set(doc) == TOP_KEYS
    c = doc["counts"]
    assert c["matches"] == len(doc["matches"]) == len(doc["scores"]) == len(doc["inliers"]) == 800
    assert c["inliers"] == sum(doc["inliers"]) and c["network_inliers"] == sum(doc["network_inliers"])
    assert np.asarray(doc["keypoints1"]).shape == (c["keypoints1"], 2)
    assert {"R", "t", "E", "F", "method", "rotation_angle_deg", "rotation_axis"} <= set(doc["pose"])
    assert np.asarray(doc["pose"]["R"]).shape == (3, 3) and len(doc["pose"]["t"]) == 3
    assert doc["intrinsics"]["K1"]["source"] == "file" and doc["intrinsics"]["K1"]["origin"].endswith("K.txt")
    assert set(doc["timings"]) == {"load", "sift", "matching", "network", "pose", "total"}
    assert doc["image1"]["size"] == [751, 563] and len(doc["weights"]["sha256"]) == 64
    from llha_cli.robust import resolve_robust

    assert doc["settings"]["robust"] == resolve_robust("auto")  # the default
    # the human summary goes to stderr
    assert "inliers" in proc.stderr and "rotation" in proc.stderr and "timings" in proc.stderr
    saved = json.loads((tmp_path / "r.json").read_text())
    assert _without_timings(saved) == _without_timings(doc)
    drawing = cv2.imread(str(tmp_path / "d.png"))
    assert drawing is not None and drawing.shape[1] == 2 * 751 and drawing.shape[0] > 563
    assert (tmp_path / "db.db").stat().st_size > 0
    # same inputs and flags: the same document apart from timings
    again = run_cli("match", *common, "--json", "--quiet")
    assert again.returncode == 0 and again.stderr == ""
    assert _without_timings(json.loads(again.stdout)) == _without_timings(doc)


def test_match_known_motion(run_cli, corner_pair, test_weights):
    # An untrained network's logits fall either side of 0 at random; --threshold -1e9 keeps
    # every match so this checks the geometry path (MAGSAC on matches that are mostly right).
    K = corner_pair["K"]
    proc = run_cli(
        "match",
        corner_pair["a"],
        corner_pair["b"],
        "--K",
        f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}",
        "--weights",
        test_weights,
        "--robust",
        "magsac",
        "--threshold",
        "-1e9",
        "--json",
        "-q",
        "--max-keypoints",
        1000,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["intrinsics"]["K1"]["source"] == "inline"
    assert rotation_error_deg(np.array(doc["pose"]["R"]), corner_pair["R"]) < 2.0


@pytest.mark.skipif(not default_weights_path().is_file(), reason="bundled checkpoint not trained yet")
def test_match_example_with_bundled_weights(run_cli, example_dir):
    proc = run_cli(
        "match", example_dir / "leuvenA.jpg", example_dir / "leuvenB.jpg", "--K", example_dir / "K.txt", "--json", "-q"
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["counts"]["inliers"] >= 8 and doc["pose"]["fallback"] is None


def test_approximate_nn_search_finds_the_same_pose(run_cli, example_dir):
    args = ("match", example_dir / "leuvenA.jpg", example_dir / "leuvenB.jpg", "--K", example_dir / "K.txt", "--json")
    docs = {}
    for mode in ("exact", "approximate"):
        proc = run_cli(*args, "-q", "--max-keypoints", 8000, "--nn-search", mode)
        assert proc.returncode == 0, proc.stderr
        docs[mode] = json.loads(proc.stdout)
    assert docs["approximate"]["settings"]["nn_search"] == "approximate"
    n_exact, n_approx = (docs[m]["counts"]["inliers"] for m in ("exact", "approximate"))
    assert abs(n_exact - n_approx) <= 0.05 * n_exact
    R1, R2 = (np.array(docs[m]["pose"]["R"]) for m in ("exact", "approximate"))
    assert np.degrees(np.arccos(np.clip((np.trace(R1.T @ R2) - 1) / 2, -1, 1))) < 0.5
    bad = run_cli(*args, "--nn-search", "fast")
    assert bad.returncode != 0 and "--nn-search 'fast'" in bad.stderr and "Traceback" not in bad.stderr


# ------------------------------------------------------------------- batch ---


@pytest.fixture
def batch_folder(tmp_path, corner_pair):
    folder = tmp_path / "images"
    folder.mkdir()
    shutil.copy(corner_pair["a"], folder / "01.png")
    shutil.copy(corner_pair["b"], folder / "02.png")
    shutil.copy(corner_pair["a"], folder / "03.png")
    (folder / "04.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")  # corrupt
    (folder / "notes.txt").write_text("not an image: ignored\n")
    return folder


def test_batch_with_corrupt_image_and_resume(run_cli, batch_folder, test_weights, tmp_path):
    out = tmp_path / "out"
    args = ["batch", batch_folder, "--out-dir", out, "--weights", test_weights]
    args += "--max-keypoints 300 --threshold -1e9 --workers 2".split()
    proc = run_cli(*args)
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [json.loads(line) for line in (out / "summary.jsonl").read_text().splitlines()]
    assert [(s["image1"], s["image2"], s["status"]) for s in lines] == [
        ("01.png", "02.png", "ok"),
        ("02.png", "03.png", "ok"),
        ("03.png", "04.png", "failed"),
    ]
    assert "04.png" in lines[2]["reason"] and lines[2]["result"] is None
    for s in lines[:2]:
        doc = json.loads((out / s["result"]).read_text())
        assert doc["counts"] == s["counts"] and s["R"] == doc["pose"]["R"] and "total" in s["timing"]
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == [
        "01.png__02.png.json",
        "02.png__03.png.json",
        "summary.jsonl",
    ]
    mtimes = {p.name: p.stat().st_mtime_ns for p in out.glob("*.json")}

    again = run_cli(*args, "--resume")
    assert again.returncode == 1
    lines2 = [json.loads(line) for line in (out / "summary.jsonl").read_text().splitlines()]
    assert [s["resumed"] for s in lines2] == [True, True, False]
    assert [s["status"] for s in lines2] == ["ok", "ok", "failed"]
    assert lines2[0]["counts"] == lines[0]["counts"]
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.json")} == mtimes  # skipped, not rewritten


def test_batch_pairs_file_with_K_and_colmap(run_cli, corner_pair, test_weights, tmp_path):
    pairs = corner_pair["dir"] / "pairs.txt"
    K = " ".join(f"{v:g}" for v in corner_pair["K"].ravel())
    pairs.write_text(f"# img1 img2 [K1 K2]\na.png b.png {K} {K}\nb.png a.png\n")
    out = tmp_path / "out"
    options = "--max-keypoints 300 --keep-logit -1e9 -q".split()
    proc = run_cli("batch", "--pairs", pairs, "--out-dir", out, "--weights", test_weights, "--colmap-db",
                   tmp_path / "db.db", *options)  # fmt: skip
    # the second pair has no K: its geometry would disagree with the cameras the first pair stored
    assert proc.returncode == 1, proc.stderr
    lines = [json.loads(line) for line in (out / "summary.jsonl").read_text().splitlines()]
    assert [s["status"] for s in lines] == ["ok", "failed"]
    assert "other intrinsics" in lines[1]["reason"] and "b.png" in lines[1]["reason"]
    first = json.loads((out / lines[0]["result"]).read_text())
    assert first["intrinsics"]["K1"]["source"] == "inline"
    import sqlite3

    con = sqlite3.connect(tmp_path / "db.db")
    assert con.execute("SELECT COUNT(*) FROM images").fetchone()[0] == 2  # reused by name
    assert con.execute("SELECT COUNT(*) FROM two_view_geometries").fetchone()[0] == 1
    con.close()


# ------------------------------------------------------------------ errors ---


@pytest.fixture(scope="module")
def good(corner_pair):
    return str(corner_pair["a"])


ERROR_CASES = {
    # name: (argument builder, text the one-line message must contain)
    "missing file": (lambda g, b, w, t: ["match", t / "nothere.png", g], "nothere.png"),
    "directory": (lambda g, b, w, t: ["match", g, b["folder"]], "folder.png"),
    "not an image": (lambda g, b, w, t: ["match", b["notimage"], g], "notimage.jpg"),
    "truncated": (lambda g, b, w, t: ["match", g, b["truncated"]], "truncated.png"),
    "empty": (lambda g, b, w, t: ["match", b["empty"], g], "empty.png"),
    "too small": (lambda g, b, w, t: ["match", b["tiny"], g], "tiny.png"),
    "no keypoints": (lambda g, b, w, t: ["match", g, b["black"]], "black.png"),
    "too few matches": (lambda g, b, w, t: ["match", b["oneblob"], g], "oneblob.png"),
    "K unparseable": (lambda g, b, w, t: ["match", g, g, "--K", b["K_garbage"]], "K_garbage.txt"),
    "K singular": (lambda g, b, w, t: ["match", g, g, "--K", b["K_singular"]], "K_singular.txt"),
    "K negative focal": (lambda g, b, w, t: ["match", g, g, "--K", b["K_negative"]], "K_negative.txt"),
    "COLMAP model": (lambda g, b, w, t: ["match", g, g, "--K", b["cameras_fisheye"]], "cameras_fisheye.txt"),
    "COLMAP id": (lambda g, b, w, t: ["match", g, g, "--K", b["cameras"], "--camera-id", 7], "cameras.txt"),
    "K2 shape": (lambda g, b, w, t: ["match", g, g, "--K", "400,400,240,180", "--K2", "1,2,3,4,5"], "--K2"),
    "missing weights": (lambda g, b, w, t: ["match", g, g, "--weights", t / "none.safetensors"], "none.safetensors"),
    "bad weights": (lambda g, b, w, t: ["match", g, g, "--weights", b["bad_weights"]], "garbage.safetensors"),
    "out not writable": (lambda g, b, w, t: ["match", g, g, "--out", b["afile"] / "r.json"], "afile"),
    "robust foo": (lambda g, b, w, t: ["match", g, g, "--robust", "foo"], "--robust 'foo'"),
    "out suffix": (lambda g, b, w, t: ["match", g, g, "--out", t / "r.txt"], "r.txt"),
    "batch folder": (lambda g, b, w, t: ["batch", t / "nofolder", "--out-dir", t / "o"], "nofolder"),
    "batch out-dir": (lambda g, b, w, t: ["batch", b["folder"].parent, "--out-dir", b["afile"] / "o"], "afile"),
    "pairs file": (
        lambda g, b, w, t: ["batch", "--pairs", b["K_garbage"], "--out-dir", t / "o"],
        "K_garbage.txt line 1",
    ),
}


@pytest.mark.parametrize("case", list(ERROR_CASES))
def test_error_is_one_clean_line(case, run_cli, good, bad_inputs, test_weights, tmp_path):
    build, needle = ERROR_CASES[case]
    args = [str(a) for a in build(good, bad_inputs, test_weights, tmp_path)]
    if "--weights" not in args:
        args += ["--weights", str(test_weights)]
    proc = run_cli(*args)
    _assert_clean_error(proc, needle)


def test_example_pairs_file_runs_as_examples_readme_says(example_dir, run_cli, tmp_path):
    from llha_cli.batch import read_pairs_file

    pairs = read_pairs_file(example_dir.parent / "pairs.txt")
    assert len(pairs) == 2 and all(p.path1.is_file() and p.path2.is_file() for p in pairs)
    assert all(p.K1 is not None and p.K1.source == "inline" for p in pairs)
    out = tmp_path / "results"  # the command of examples/README.md
    proc = run_cli(
        "batch", "--pairs", example_dir.parent / "pairs.txt", "--out-dir", out, "--colmap-db", out / "database.db"
    )
    assert proc.returncode == 0, proc.stderr
    assert len(list(out.glob("*__*.json"))) == 2 and (out / "summary.jsonl").is_file()


def test_folder_pair_modes(tmp_path):
    from llha_cli.batch import folder_pairs

    for name in ("c.png", "a.jpg", "b.PNG", "d.tif", ".hidden.png", "readme.md"):
        (tmp_path / name).write_bytes(b"")

    def names(pairs):
        return [(p.name1, p.name2) for p in pairs]

    assert names(folder_pairs(tmp_path)) == [("a.jpg", "b.PNG"), ("b.PNG", "c.png"), ("c.png", "d.tif")]
    assert len(folder_pairs(tmp_path, window=2)) == 5
    assert len(folder_pairs(tmp_path, exhaustive=True)) == 6
