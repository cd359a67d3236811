"""llha_cli.batch: resume that never reuses a stale result, a COLMAP database that always
holds every finished pair, one run per output folder, and Ctrl-C that says how to go on."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import cv2
import pytest
from conftest import REPO, _cli_env, render_corner_pair

from llha_cli.atomic import exclusive_lock
from llha_cli.batch import LOCK_NAME, read_pairs_file


@pytest.fixture(scope="module")
def five_pairs(tmp_path_factory):
    """Six views of one textured corner: five consecutive pairs."""
    folder = tmp_path_factory.mktemp("six")
    for i in range(6):
        a, b, *_ = render_corner_pair(seed=0, angle_deg=1.5 * i, centre2=(0.1 * i, 0.02 * i, 0.05 * i))
        cv2.imwrite(str(folder / f"{i:02d}.png"), a if i == 0 else b)
    return folder


def _batch(run_cli, folder, out, weights, *extra):
    return run_cli(
        "batch",
        folder,
        "--out-dir",
        out,
        "--weights",
        weights,
        "--max-keypoints",
        300,
        "--keep-logit",
        "-1e9",
        "-q",
        *extra,
    )


def _db_counts(db):
    con = sqlite3.connect(db)
    n = [con.execute(f"SELECT COUNT(*) FROM {t}").fetchone()[0] for t in ("images", "two_view_geometries")]
    con.close()
    return n


def test_resume_readds_pairs_missing_from_the_database(run_cli, five_pairs, tmp_path, test_weights):
    out, db = tmp_path / "out", tmp_path / "db.db"
    assert _batch(run_cli, five_pairs, out, test_weights, "--window", 1, "--colmap-db", db).returncode == 0
    assert _db_counts(db) == [6, 5]
    con = sqlite3.connect(db)  # a run cut short (disk full): three geometries and an image lost
    con.execute("DELETE FROM two_view_geometries WHERE rowid IN (SELECT rowid FROM two_view_geometries LIMIT 3)")
    con.execute("DELETE FROM keypoints WHERE image_id = (SELECT MAX(image_id) FROM images)")
    con.commit()
    con.close()
    proc = _batch(run_cli, five_pairs, out, test_weights, "--window", 1, "--colmap-db", db, "--resume")
    assert proc.returncode == 0, proc.stderr
    assert _db_counts(db)[1] == 5
    lines = [json.loads(x) for x in (out / "summary.jsonl").read_text().splitlines()]
    assert sum(not x["resumed"] for x in lines) >= 3


def test_a_database_rewritten_with_other_keypoints_says_so_even_quietly(run_cli, five_pairs, tmp_path, test_weights):
    db = tmp_path / "db.db"
    first = _batch(run_cli, five_pairs, tmp_path / "a", test_weights, "--window", 1, "--colmap-db", db)
    assert first.returncode == 0 and "other keypoints" not in first.stderr
    again = _batch(
        run_cli, five_pairs, tmp_path / "b", test_weights, "--window", 1, "--colmap-db", db, "--max-keypoints", 200
    )
    assert again.returncode == 0
    assert [line for line in again.stderr.splitlines() if "other keypoints" in line] == [
        f"warning: {db}: 6 images had other keypoints (other settings before); replaced them and dropped "
        "5 earlier match list(s) that indexed the old ones"
    ]


def test_rootsift_descriptors_reach_the_database_in_colmaps_scale(run_cli, five_pairs, tmp_path, test_weights):
    import numpy as np

    out, db = tmp_path / "out", tmp_path / "db.db"
    proc = _batch(run_cli, five_pairs, out, test_weights, "--window", 1, "--colmap-db", db, "--descriptors", "rootsift")
    assert proc.returncode == 0, proc.stderr
    lines = [json.loads(x) for x in (out / "summary.jsonl").read_text().splitlines()]
    assert json.loads((out / lines[0]["result"]).read_text())["settings"]["descriptors"] == "rootsift"
    con = sqlite3.connect(db)
    rows, cols, data = con.execute("SELECT rows, cols, data FROM descriptors LIMIT 1").fetchone()
    con.close()
    desc = np.frombuffer(data, np.uint8).reshape(rows, cols).astype(np.float64)
    assert desc.max() > 64  # 512 x RootSIFT, as COLMAP stores its own L1-root descriptors, not 0 / 1
    np.testing.assert_allclose(np.linalg.norm(desc / 512, axis=1), 1.0, atol=0.05)  # unit L2 norm


def test_the_database_takes_fundamental_inliers_and_a_resume_rewrites_them(run_cli, example_dir, tmp_path):
    from types import SimpleNamespace

    import numpy as np

    from llha_cli.io.colmap import colmap_pair_id, pair_inliers

    folder, out, db = tmp_path / "photos", tmp_path / "out", tmp_path / "db.db"
    folder.mkdir()
    for name in ("leuvenA.jpg", "leuvenB.jpg"):
        (folder / name).symlink_to(example_dir / name)
    args = ("batch", folder, "--out-dir", out, "--K", example_dir / "K.txt", "--max-keypoints", 2000,
            "--colmap-db", db, "--colmap-inlier-logit", "-inf")  # fmt: skip

    def stored() -> np.ndarray:
        con = sqlite3.connect(db)
        ids = dict(con.execute("SELECT name, image_id FROM images"))
        i1, i2 = ids["leuvenA.jpg"], ids["leuvenB.jpg"]
        rows, data = con.execute(
            "SELECT rows, data FROM two_view_geometries WHERE pair_id = ?", (colmap_pair_id(i1, i2),)
        ).fetchone()
        con.close()
        got = np.frombuffer(data, np.uint32).reshape(rows, 2)
        return got if i1 < i2 else got[:, ::-1]

    first = run_cli(*args, "-q")
    assert first.returncode == 0, first.stderr
    (line,) = (out / "summary.jsonl").read_text().splitlines()
    doc = json.loads((out / json.loads(line)["result"]).read_text())
    assert doc["verified"]
    r = SimpleNamespace(**{k: np.asarray(doc[k]) for k in ("keypoints1", "keypoints2", "matches", "scores")},
                        network_inliers=np.asarray(doc["network_inliers"], bool),
                        inliers=np.asarray(doc["inliers"], bool), settings=doc["settings"])  # fmt: skip
    np.testing.assert_array_equal(stored(), r.matches[r.inliers])  # the default: the pose's
    again = run_cli(*args, "--resume", "--colmap-inliers", "fundamental")
    assert again.returncode == 0, again.stderr
    assert "1 finished pair(s) of" in again.stderr and "other --colmap-inliers" in again.stderr, again.stderr
    want = pair_inliers(r, "fundamental")
    assert want.sum() != r.inliers.sum()
    np.testing.assert_array_equal(stored(), r.matches[want])
    same = run_cli(*args, "--resume", "--colmap-inliers", "fundamental")  # the same settings: nothing rewritten
    assert same.returncode == 0 and "other --colmap-inliers" not in same.stderr, same.stderr


def test_resume_into_a_new_database_fills_it(run_cli, five_pairs, tmp_path, test_weights):
    out = tmp_path / "out"
    assert _batch(run_cli, five_pairs, out, test_weights).returncode == 0
    db = tmp_path / "new.db"
    proc = _batch(run_cli, five_pairs, out, test_weights, "--window", 1, "--colmap-db", db, "--resume")
    assert proc.returncode == 0, proc.stderr
    assert _db_counts(db) == [6, 5]


def test_resume_recomputes_results_of_other_options(run_cli, five_pairs, tmp_path, test_weights):
    out = tmp_path / "out"
    assert _batch(run_cli, five_pairs, out, test_weights).returncode == 0
    proc = run_cli(
        "batch",
        five_pairs,
        "--out-dir",
        out,
        "--weights",
        test_weights,
        "--max-keypoints",
        200,
        "--keep-logit",
        "-1e9",
        "--resume",
    )
    assert proc.returncode == 0, proc.stderr
    assert "5 result file(s) were made with other options" in proc.stderr
    lines = [json.loads(x) for x in (out / "summary.jsonl").read_text().splitlines()]
    assert not any(x["resumed"] for x in lines)
    doc = json.loads((out / lines[0]["result"]).read_text())
    assert doc["settings"]["max_keypoints"] == 200
    again = _batch(run_cli, five_pairs, out, test_weights, "--max-keypoints", 200, "--resume")
    assert again.returncode == 0
    assert all(json.loads(x)["resumed"] for x in (out / "summary.jsonl").read_text().splitlines())


def test_a_second_batch_on_the_same_folder_is_refused(run_cli, five_pairs, tmp_path, test_weights):
    out = tmp_path / "out"
    out.mkdir()
    with exclusive_lock(out / LOCK_NAME, "the test"):
        with exclusive_lock(out / LOCK_NAME, "the test"):  # re-entrant in one process
            proc = _batch(run_cli, five_pairs, out, test_weights, "--colmap-db", tmp_path / "db.db")
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert "in use by" in proc.stderr and str(out) in proc.stderr
    # refused before its first write: no summary, no self-calibration file, no database
    assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME] and not (tmp_path / "db.db").exists()
    assert _batch(run_cli, five_pairs, out, test_weights).returncode == 0  # free again once released


def test_ctrl_c_says_how_to_resume(five_pairs, tmp_path, test_weights):
    out, many = tmp_path / "out", tmp_path / "many"
    many.mkdir()
    for k in range(4):  # 24 images, 276 pairs: far more than run before the interrupt arrives
        for p in five_pairs.iterdir():
            (many / f"{k}_{p.name}").symlink_to(p)
    cmd = [
        sys.executable,
        "-m",
        "llha_cli",
        "batch",
        str(many),
        "--out-dir",
        str(out),
        "--weights",
        str(test_weights),
        "--max-keypoints",
        "300",
        "--exhaustive",
    ]
    out.mkdir()
    (out / "summary.jsonl").write_text('{"an earlier": "summary"}\n')
    # a launcher that ignores SIGINT (a background job of a shell script: nohup CMD &) passes that on, and
    # Python then installs no KeyboardInterrupt handler; the batch must see Ctrl-C as a terminal sends it
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_cli_env(), cwd=REPO,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    deadline = time.time() + 60
    while time.time() < deadline and not (out / "summary.jsonl.part").exists():  # the batch is under way
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    if proc.returncode == 0:
        pytest.skip("the batch finished before the interrupt")
    assert proc.returncode == 130 and "--resume" in stderr and "Traceback" not in stderr
    assert (out / "summary.jsonl").read_text() == '{"an earlier": "summary"}\n'  # the last whole summary stays
    assert (out / "summary.jsonl.part").read_text().count("\n") < 276  # the interrupted run's lines so far


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (Linux's /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux's /proc")
def test_workers_exit_when_the_batch_is_killed(five_pairs, tmp_path, test_weights):
    """SIGKILL reaches no shutdown code: the worker processes must notice on their own
    (0.11 left them idle for good, each holding a matcher)."""
    out, many = tmp_path / "out", tmp_path / "many"
    many.mkdir()
    for k in range(4):
        for p in five_pairs.iterdir():
            (many / f"{k}_{p.name}").symlink_to(p)
    cmd = [sys.executable, "-m", "llha_cli", "batch", str(many), "--out-dir", str(out), "--weights", str(test_weights),
           "--max-keypoints", "300", "--exhaustive", "-q"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=_cli_env(), cwd=REPO)
    deadline = time.time() + 60
    workers: list[int] = []
    while time.time() < deadline and proc.poll() is None and len(workers) < 2:
        time.sleep(0.1)
        workers = [c for c in _children(proc.pid) if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()]
    if proc.poll() is not None:
        pytest.skip("the batch finished before its workers were seen")
    proc.kill()
    proc.wait()

    def running(pid: int) -> bool:  # an exited worker nobody reaps stays a zombie ("Z")
        try:
            return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
        except OSError:
            return False

    deadline = time.time() + 15
    while time.time() < deadline and any(running(w) for w in workers):
        time.sleep(0.2)
    assert not [w for w in workers if running(w)]


def test_a_non_utf8_pairs_file_is_named(tmp_path):
    p = tmp_path / "pairs.txt"
    p.write_bytes(b"a.png b.png\n\xff\xfe\n")
    with pytest.raises(ValueError, match=f"{p}: not UTF-8"):
        read_pairs_file(p)


def test_a_pairs_file_quotes_names_with_spaces_and_keeps_backslashes_and_apostrophes(tmp_path):
    p = tmp_path / "pairs.txt"
    p.write_text('"my photo #1.jpg" b.jpg  # a comment\nO\'Brien.jpg C:\\photos\\c.jpg\n\n# only a comment\n')
    pairs = read_pairs_file(p)
    assert [(q.name1, q.name2) for q in pairs] == [("my photo #1.jpg", "b.jpg"), ("O'Brien.jpg", "C:\\photos\\c.jpg")]
    assert pairs[0].path1 == tmp_path / "my photo #1.jpg"
    p.write_text('"unclosed.jpg b.jpg\n')
    with pytest.raises(ValueError, match=f"{p} line 1: unclosed double quote"):
        read_pairs_file(p)
    p.write_text('"" b.jpg\n')
    with pytest.raises(ValueError, match=f"{p} line 1: an empty name"):
        read_pairs_file(p)


def test_colmap_db_maps_by_default_and_reports_a_graph_that_falls_apart(run_cli, five_pairs, tmp_path, test_weights):
    from conftest import random_texture

    folder = tmp_path / "seven"
    folder.mkdir()
    for p in five_pairs.iterdir():
        (folder / p.name).symlink_to(p)
    cv2.imwrite(str(folder / "99_unrelated.png"), random_texture(240, 320, seed=77))
    out, db = tmp_path / "out", tmp_path / "db.db"
    proc = run_cli("batch", folder, "--out-dir", out, "--weights", test_weights, "--colmap-db", db)
    lines = [json.loads(x) for x in (out / "summary.jsonl").read_text().splitlines()]
    assert len(lines) == 21  # all pairs of 7 images, not the 6 consecutive ones
    doc = json.loads((out / lines[0]["result"]).read_text())
    assert doc["settings"]["max_keypoints"] == 8000  # the mapping budget without --max-keypoints
    # images without intrinsics: the prior focal in every pair, so each image keeps one camera
    # (a per-pair focal fit gave an image a new focal in each pair, and the database refused them)
    assert doc["settings"]["uncalibrated"] == "prior"
    assert doc["settings"]["ransac_iterations"] == 2000  # MAPPING_RANSAC_ITERATIONS
    assert doc["settings"]["sift_contrast"] == 1e-5  # weak keypoints kept: they map better (bench_mapping.py)
    assert doc["settings"]["candidates"] == "mutual-or-ratio"  # MAPPING_CANDIDATES
    assert doc["settings"]["min_verified_inliers"] == 30  # MAPPING_MIN_VERIFIED_INLIERS
    # the pose settings the maps were measured with: 1 px, PoseLib's own refinement scale
    assert doc["settings"]["ransac_threshold_px"] == 1.0 and doc["settings"]["refine_scale_px"] is None
    assert doc["settings"]["guided_refinement"] is False  # MAPPING_GUIDED_REFINEMENT
    assert doc["counts"]["matches"] < doc["counts"]["keypoints1"]  # not every NN match was scored
    assert [x for x in lines if x["status"] != "ok"] == [], proc.stderr
    assert "99_unrelated.png" in proc.stderr and "parts" in proc.stderr, proc.stderr
    assert (
        "21 pairs of 7 images, 8000 keypoints, approximate nearest-neighbour search, at most 2000 RANSAC "
        "iterations, verified from 30 inliers, without intrinsics: prior"
    ) in proc.stderr
    # pair results alone keep the fast defaults
    out2 = tmp_path / "out2"
    assert run_cli("batch", folder, "--out-dir", out2, "--weights", test_weights, "-q").returncode in (0, 1)
    lines2 = [json.loads(x) for x in (out2 / "summary.jsonl").read_text().splitlines()]
    assert len(lines2) == 6
    settings2 = json.loads((out2 / lines2[0]["result"]).read_text())["settings"]
    assert settings2["max_keypoints"] == 2000 and settings2["ransac_iterations"] is None
    assert settings2["sift_contrast"] == 1e-5 and settings2["candidates"] == "all"
    assert settings2["min_verified_inliers"] is None  # the verdict's own floor
    assert settings2["ransac_threshold_px"] == 2.0 and settings2["refine_scale_px"] == 0.25  # the pair defaults
    assert settings2["guided_refinement"] is True
    # the mapping iteration cap is PoseLib's: OpenCV's estimators keep their own
    out3 = tmp_path / "out3"
    run_cli("batch", five_pairs, "--out-dir", out3, "--weights", test_weights, "--colmap-db", tmp_path / "db3.db",
            "--window", "1", "--robust", "magsac", "-q")  # fmt: skip
    lines3 = [json.loads(x) for x in (out3 / "summary.jsonl").read_text().splitlines()]
    assert json.loads((out3 / lines3[0]["result"]).read_text())["settings"]["ransac_iterations"] is None


def test_pairs_on_several_threads_give_what_one_thread_gives(five_pairs, tmp_path, test_weights):
    from helpers import batch_documents, batch_summary

    from llha_cli import Matcher
    from llha_cli.batch import folder_pairs, run_batch

    matcher = Matcher(weights=test_weights, max_keypoints=300)
    pairs = folder_pairs(five_pairs, exhaustive=True)
    for workers in (1, 3):
        (tmp_path / str(workers)).mkdir()
        report = run_batch(matcher, pairs, tmp_path / str(workers), workers=workers)
        assert report.ok + report.failed == 15
    assert batch_documents(tmp_path / "1") == batch_documents(tmp_path / "3")
    assert batch_summary(tmp_path / "1") == batch_summary(tmp_path / "3")  # in pair order


def test_pairs_in_worker_processes_give_what_one_thread_gives(five_pairs, tmp_path, test_weights, monkeypatch):
    """The local engine's process mode: the same documents and summary as one thread, a
    broken image recorded on its pairs while the rest go on, descriptors attached for COLMAP."""
    import shutil

    import numpy as np
    from helpers import batch_documents, batch_summary

    from llha_cli import Matcher
    from llha_cli.batch import folder_pairs, run_batch
    from llha_cli.engines import local
    from llha_cli.engines.base import EngineJob, PairTask

    folder = tmp_path / "images"
    shutil.copytree(five_pairs, folder)
    (folder / "03.png").write_bytes(b"not an image")
    matcher = Matcher(weights=test_weights, max_keypoints=300, nn_search="approximate")
    pairs = folder_pairs(folder, exhaustive=True)
    monkeypatch.setattr(local, "PROCESS_MIN_PAIRS", 1)
    for workers in (1, 2):
        (tmp_path / str(workers)).mkdir()
        report = run_batch(matcher, pairs, tmp_path / str(workers), workers=workers)
        assert report.ok + report.failed == 15 and report.failed >= 5  # the five pairs of 03.png
    assert batch_documents(tmp_path / "1") == batch_documents(tmp_path / "2")
    assert batch_summary(tmp_path / "1") == batch_summary(tmp_path / "2")
    job = EngineJob(matcher, pairs, list(range(len(pairs))), PairTask(), 2, want_descriptors=True)
    by_processes, by_thread = list(local.process_outcomes(job, 2)), list(local.thread_outcomes(job))
    assert [o.index for o in by_processes] == list(range(15))
    for a, b in zip(by_processes, by_thread):
        assert a.reason == b.reason and (a.result is None) == (b.result is None)
        if a.result is not None:
            assert all(np.array_equal(x, y) for x, y in zip(a.descriptors, b.descriptors))
            assert np.array_equal(a.result.inliers, b.result.inliers)
    assert "03.png" in by_processes[2].reason  # (00, 03): one line naming the file


def test_worker_processes_on_a_long_sequence_match_the_right_images(tmp_path, test_weights):
    """Consecutive pairs of 14 images: images are released while later ones are still
    being written for the workers, and each pair must still see its own two images (0.11.0
    reused a released image's scratch file name, so later pairs matched the wrong images)."""
    from helpers import batch_documents, batch_summary

    from llha_cli import Matcher
    from llha_cli.batch import folder_pairs, run_batch

    folder = tmp_path / "images"
    folder.mkdir()
    for i in range(14):
        a, b, *_ = render_corner_pair(seed=i, angle_deg=1.0 + 0.2 * i, centre2=(0.05 * i, 0.02, 0.03))
        cv2.imwrite(str(folder / f"{i:02d}.png"), a if i % 2 == 0 else b)
    matcher = Matcher(weights=test_weights, max_keypoints=300, nn_search="approximate")
    pairs = folder_pairs(folder)
    assert len(pairs) == 13
    for mode, processes in (("processes", True), ("thread", False)):
        (tmp_path / mode).mkdir()
        report = run_batch(matcher, pairs, tmp_path / mode, workers=2 if processes else 1, processes=processes)
        assert report.ok == 13
    assert batch_documents(tmp_path / "processes") == batch_documents(tmp_path / "thread")
    assert batch_summary(tmp_path / "processes") == batch_summary(tmp_path / "thread")


def test_a_worker_without_its_scratch_file_fails_only_that_pair(tmp_path, test_weights, monkeypatch):
    from llha_cli import Matcher
    from llha_cli.engines import local
    from llha_cli.engines.base import PairSpec, PairTask

    matcher = Matcher(weights=test_weights, max_keypoints=300)
    monkeypatch.setattr(local, "_WORKER", {})
    monkeypatch.setattr(local, "_exit_with_parent", lambda parent: None)  # not this test process's watch
    local._init_worker({**matcher.config.to_dict(), "weights": str(matcher.weights)}, os.getpid())
    pair = PairSpec("a.png", "b.png", tmp_path / "a.png", tmp_path / "b.png")
    outcome = local._worker_pair(7, pair, str(tmp_path / "0.npy"), str(tmp_path / "1.npy"), PairTask())
    assert outcome.index == 7 and outcome.result is None
    assert outcome.reason.startswith("a.png / b.png: scratch features unreadable") and "\n" not in outcome.reason


def test_resume_keeps_0_4_results_made_with_the_exact_search(run_cli, five_pairs, tmp_path, test_weights):
    out = tmp_path / "out"
    assert _batch(run_cli, five_pairs, out, test_weights).returncode == 0
    for p in out.glob("*__*.json"):  # as llha 0.4 wrote them: no nn_search in the settings
        doc = json.loads(p.read_text())
        del doc["settings"]["nn_search"]
        p.write_text(json.dumps(doc))
    assert _batch(run_cli, five_pairs, out, test_weights, "--resume").returncode == 0
    lines = [json.loads(x) for x in (out / "summary.jsonl").read_text().splitlines()]
    assert all(x["resumed"] for x in lines)
    proc = _batch(run_cli, five_pairs, out, test_weights, "--resume", "--nn-search", "approximate")
    assert proc.returncode == 0
    assert not any(json.loads(x)["resumed"] for x in (out / "summary.jsonl").read_text().splitlines())


def test_results_from_before_a_setting_existed_resume_with_its_default():
    from llha_cli.batch import result_matches_run
    from llha_cli.engines.base import PairSpec, PairTask

    # a run with the settings' old defaults
    now = {"max_keypoints": 2000, "nn_search": "exact", "ransac_iterations": None, "prior_focal_factor": None,
           "sift_contrast": 1e-5, "candidates": "all", "min_verified_inliers": None,
           "sift_offset_px": 0.0, "descriptors": "sift", "refine_scale_px": None,
           "guided_refinement": False, "nn_probes": None, "camera_focal_factors": []}  # fmt: skip
    pair = PairSpec("a.jpg", "b.jpg", Path("a.jpg"), Path("b.jpg"))
    doc_06 = {"settings": {"max_keypoints": 2000, "nn_search": "exact", "ransac_iterations": None}}
    doc_04 = {"settings": {"max_keypoints": 2000}}
    for doc in (doc_06, doc_04):
        assert result_matches_run(doc, now, "sha", PairTask("register"), pair)
    self_calibrated = {**now, "prior_focal_factor": 0.58}
    assert not result_matches_run(doc_06, self_calibrated, "sha", PairTask("register"), pair)
    doc_07 = {"settings": {**now}}
    del doc_07["settings"]["sift_contrast"]  # 0.7 detected every keypoint at the default threshold
    del doc_07["settings"]["candidates"]  # and scored every candidate
    assert result_matches_run(doc_07, now, "sha", PairTask("register"), pair)
    assert not result_matches_run(doc_07, {**now, "sift_contrast": 0.01}, "sha", PairTask("register"), pair)
    doc_012 = {"settings": {k: v for k, v in now.items() if k != "min_verified_inliers"}}
    assert result_matches_run(doc_012, now, "sha", PairTask("register"), pair)  # the verdict's own floor
    mapping = {**now, "min_verified_inliers": 30}  # 0.12's mapping results were verified from 15 inliers
    assert not result_matches_run(doc_012, mapping, "sha", PairTask("register"), pair)
    doc_014 = {"settings": {k: v for k, v in now.items() if k != "sift_offset_px"}}
    assert result_matches_run(doc_014, now, "sha", PairTask("register"), pair)
    unbiased = {**now, "sift_offset_px": 0.25}  # 0.15: 0.14's keypoints were 0.25 px off, not reused
    assert not result_matches_run(doc_014, unbiased, "sha", PairTask("register"), pair)
    doc_032 = {"settings": {k: v for k, v in now.items() if k != "camera_focal_factors"}}  # one focal a folder
    assert result_matches_run(doc_032, now, "sha", PairTask("register"), pair)
    per_camera = {**now, "camera_focal_factors": [[1024, 576, 0.68]]}
    assert not result_matches_run(doc_032, per_camera, "sha", PairTask("register"), pair)
    doc_022 = {"settings": {k: v for k, v in now.items() if k not in ("descriptors", "refine_scale_px")}}  # 0.23
    assert result_matches_run(doc_022, now, "sha", PairTask("register"), pair)  # before, SIFT's
    assert not result_matches_run(doc_022, {**now, "descriptors": "rootsift"}, "sha", PairTask("register"), pair)
    assert not result_matches_run(doc_022, {**now, "refine_scale_px": 0.25}, "sha", PairTask("register"), pair)
    doc_023 = {"settings": {k: v for k, v in now.items() if k != "guided_refinement"}}  # 0.24: none before
    assert result_matches_run(doc_023, now, "sha", PairTask("register"), pair)
    assert not result_matches_run(doc_023, {**now, "guided_refinement": True}, "sha", PairTask("register"), pair)
    approximate = {**now, "nn_search": "approximate", "nn_probes": 6}
    doc_025 = {"settings": {k: v for k, v in approximate.items() if k != "nn_probes"}}  # 0.26: 8 cells before
    assert not result_matches_run(doc_025, approximate, "sha", PairTask("register"), pair)
    assert result_matches_run(doc_025, {**approximate, "nn_probes": 8}, "sha", PairTask("register"), pair)
    doc_025_exact = {"settings": {k: v for k, v in now.items() if k != "nn_probes"}}
    assert result_matches_run(doc_025_exact, now, "sha", PairTask("register"), pair)


def test_image_features_files_round_trip_without_pickle(five_pairs, tmp_path):
    """The process engine's scratch files: every field back, with and without a cell index
    and lens distortion (np.load refuses pickled objects here)."""
    import dataclasses

    import numpy as np

    from llha_cli.camera import Intrinsics
    from llha_cli.extraction import extract_features
    from llha_cli.nn_index import build_cell_index
    from llha_cli.scoring import load_image_features, save_image_features

    f = extract_features(sorted(five_pairs.iterdir())[0], max_keypoints=300, keep_image=False)
    K = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])
    distorted = Intrinsics(K, "file", "calib.txt", np.array([0.1, -0.01, 0, 0]), "OPENCV", (320, 240), 7, ("a note",))
    rootsift = extract_features(sorted(five_pairs.iterdir())[0], max_keypoints=300, keep_image=False,
                                descriptors="rootsift")  # fmt: skip
    for g in (f, dataclasses.replace(f, cell_index=build_cell_index(f.descriptors), default_intrinsics=distorted),
              rootsift):  # fmt: skip
        save_image_features(tmp_path / "f.npy", g)
        back = load_image_features(tmp_path / "f.npy")
        assert back.descriptor_kind == g.descriptor_kind
        for field in dataclasses.fields(g):
            a, b = getattr(g, field.name), getattr(back, field.name)
            if field.name == "default_intrinsics":
                assert all(np.array_equal(getattr(a, k), getattr(b, k)) if isinstance(getattr(a, k), np.ndarray)
                           else getattr(a, k) == getattr(b, k) for k in ("K", "source", "origin", "distortion", "model",
                                                                         "size", "camera_id", "notes"))  # fmt: skip
            elif field.name == "cell_index":
                assert (a is None) == (b is None)
                if a is not None:
                    cells = ("centroids", "order", "starts", "descriptors", "sq_norms")
                    assert all(np.array_equal(getattr(a, k), getattr(b, k)) for k in cells)
            elif isinstance(a, np.ndarray):
                assert np.array_equal(a, b) and a.dtype == b.dtype
            else:
                assert a == b, field.name


def test_features_handed_to_the_store_are_dropped_after_their_images_last_pair(five_pairs, test_weights):
    import gc
    import weakref

    from llha_cli import Matcher
    from llha_cli.batch import folder_pairs
    from llha_cli.engines.local import FeatureStore
    from llha_cli.shared_features import SharedFeatures

    matcher = Matcher(weights=test_weights, max_keypoints=300)
    pairs = folder_pairs(five_pairs, window=1)  # consecutive: the first image is in one pair only
    shared = SharedFeatures(pairs, matcher.config.extraction)
    first = shared(pairs[0].path1)
    ready = shared.take()
    assert shared.take() == {} and list(ready) == [str(pairs[0].path1)]
    store = FeatureStore(matcher, pairs, 1, 2, ready=ready)
    assert ready == {}  # the store holds them now
    assert store.get(pairs[0].path1) is first
    alive = weakref.ref(first)
    del first
    store.get(pairs[0].path2)
    store.release(pairs[0])
    gc.collect()
    assert alive() is None
    store.close()


def test_the_cycle_check_reads_only_pairs_whose_focal_length_was_given_or_measured():
    from llha_cli.batch import focal_measured
    from llha_cli.matcher_config import MatcherConfig

    def doc(source1, source2="file", size1=(640, 480)):
        return {"intrinsics": {"K1": {"source": source1}, "K2": {"source": source2}},
                "image1": {"size": list(size1)}, "image2": {"size": [640, 480]}}  # fmt: skip

    guess = MatcherConfig()
    assert focal_measured(doc("file"), guess) and focal_measured(doc("exif", "estimated"), guess)
    assert not focal_measured(doc("prior"), guess) and not focal_measured(doc("file", "prior"), guess)
    assert focal_measured(doc("prior"), guess.replace(prior_focal_factor=0.8))  # self-calibrated
    per_camera = guess.replace(camera_focal_factors=((640, 480, 0.8),))
    assert focal_measured(doc("prior"), per_camera) and not focal_measured(doc("prior", size1=(800, 600)), per_camera)
    assert not focal_measured({}, guess)
