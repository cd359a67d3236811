import json
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import random_rotation

from llha_cli.checkpoint import save_model
from llha_cli.data.records import make_record, save_shard
from llha_cli.evaluation import evaluate_records
from llha_cli.model import build_model


def exact_pairs(n_pairs=6, seed=0, outlier_fraction=0.0):
    """Pairs whose matches are exact projections (plus optional uniform junk)."""
    rng = np.random.default_rng(seed)
    recs = []
    for _ in range(n_pairs):
        R = random_rotation(rng, 20)
        t = rng.normal(size=3)
        t /= np.linalg.norm(t)
        K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
        X = np.c_[rng.uniform(-2, 2, 300), rng.uniform(-2, 2, 300), rng.uniform(4, 8, 300)]
        X2 = X @ R.T + t
        corr = np.c_[X[:, :2] / X[:, 2:], X2[:, :2] / X2[:, 2:]]
        n_out = int(outlier_fraction * len(corr))
        if n_out:
            corr[:n_out] = rng.uniform(-0.5, 0.5, (n_out, 4))
        side = np.c_[np.where(np.arange(len(corr)) < n_out, 0.95, 0.5), np.ones(len(corr))]
        recs.append(make_record(corr, side, R, t, K, K, source="test"))
    return recs


def test_perfect_matches_score_100():
    res = evaluate_records(None, exact_pairs(), ["opencv-ransac", "opencv-magsac"])
    for m in ("opencv-ransac", "opencv-magsac"):
        assert res[m]["mAP@5"] == 100.0 and res[m]["mAP@20"] == 100.0
        assert res[m]["AUC@5"] > 99.9 and res[m]["failure_rate"] == 0.0


def test_failures_count_as_180_and_90_degrees():
    recs = exact_pairs(2)
    for r in recs:  # keep only 3 matches: every estimator must fail
        for k in ("corr", "side", "epi", "sampson_px"):
            setattr(r, k, getattr(r, k)[:3])
    res = evaluate_records(None, recs, ["opencv-ransac"])
    assert res["opencv-ransac"]["failure_rate"] == 100.0
    assert res["opencv-ransac"]["median_rot_deg"] == 180.0 and res["opencv-ransac"]["median_trans_deg"] == 90.0


@pytest.fixture()
def eval_set(tmp_path):
    folder = tmp_path / "set"
    folder.mkdir()
    save_shard(exact_pairs(5, outlier_fraction=0.5), folder / "shard_00000.npz")
    torch.manual_seed(0)
    weights = save_model(build_model("tiny", side_info="ratio+mutual"), tmp_path / "w.safetensors", recipe="test")
    return folder, weights


def test_eval_cli_end_to_end(eval_set, tmp_path, run_cli):
    folder, weights = eval_set
    md, pp = tmp_path / "t.md", tmp_path / "pp.jsonl"
    out = run_cli(
        "eval",
        folder,
        "--weights",
        weights,
        "--methods",
        "llha:network,spec:ransac,opencv-ransac,opencv-magsac",
        "--json",
        "--markdown",
        md,
        "--per-pair",
        pp,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    r = d["sets"]["set"]
    assert set(r) >= {"llha:network", "spec:ransac", "opencv-ransac", "opencv-magsac", "_prf"}
    assert r["opencv-magsac"]["mAP@5"] == 100.0  # 50% uniform junk is easy for MAGSAC
    assert 0 <= r["_prf"]["P"] <= 100 and 0 <= r["_prf"]["AP"] <= 100  # the network's ranking, beside its P / R
    assert d["mean"]["opencv-magsac"]["AUC@10"] == r["opencv-magsac"]["AUC@10"]
    assert "| opencv-magsac |" in md.read_text()
    lines = [json.loads(x) for x in pp.read_text().splitlines()]
    assert len(lines) == 5 * 4


def test_eval_cli_errors(eval_set, tmp_path, run_cli):
    folder, weights = eval_set
    for args, needle in [
        ([tmp_path / "missing.jsonl"], "missing.jsonl"),
        ([folder, "--methods", "nope"], "unknown method"),
        ([folder, "--weights", tmp_path / "none.safetensors"], "none.safetensors"),
        ([folder, "--max-pairs", -1], "--max-pairs -1: must be at least 1"),
        ([folder, "--max-pairs", 0], "--max-pairs 0"),
        ([folder, "--out", tmp_path], "is a directory"),  # refused before the evaluation runs
        ([folder, "--markdown", weights / "x.md"], "cannot create output directory"),  # under a file
        ([folder, "--feature-cache", weights], "exists and is not a folder"),
    ]:
        out = run_cli("eval", *args)
        assert out.returncode == 2 and needle in out.stderr and "Traceback" not in out.stderr, out.stderr
        assert len(out.stderr.rstrip("\n").splitlines()) == 1, out.stderr  # no blank line either


def _pairs_file(tmp_path, example_dir, **changes) -> Path:
    pair = {"image1": str(example_dir / "leuvenA.jpg"), "image2": str(example_dir / "leuvenB.jpg"),
            "K1": np.diag([700.0, 700.0, 1.0]).tolist(), "R": np.eye(3).tolist(), "t": [1.0, 0.0, 0.0]}  # fmt: skip
    path = tmp_path / "pairs.jsonl"
    path.write_text(json.dumps({**pair, **changes}, allow_nan=True) + "\n")
    return path


@pytest.mark.parametrize(
    "changes, needle",
    [
        ({"K1": [[float("nan"), 0, 1], [0, 1, 1], [0, 0, 1]]}, "K1: intrinsics contain non-finite numbers"),
        ({"K1": np.zeros((3, 3)).tolist()}, "K1: non-positive focal length"),
        ({"R": np.zeros((3, 3)).tolist()}, "R is not a rotation matrix"),
        ({"R": np.diag([1.0, 1.0, -1.0]).tolist()}, "R is not a rotation matrix"),  # a reflection
        ({"t": [0.0, 0.0, 0.0]}, "t is not a translation direction"),
        ({"image2": "nope.jpg"}, "nope.jpg: image not found"),
    ],
)
def test_a_pairs_file_without_a_usable_ground_truth_is_refused_by_line(tmp_path, example_dir, changes, needle):
    from llha_cli.evaluation.report import eval_set_pairs

    path = _pairs_file(tmp_path, example_dir, **changes)
    with pytest.raises(ValueError, match=f"pairs.jsonl:1: .*{needle}"):
        eval_set_pairs(path, None)
    assert len(eval_set_pairs(_pairs_file(tmp_path, example_dir), None)) == 1  # the same line, usable


def test_a_missing_image_of_a_pair_left_out_by_max_pairs_is_no_error(tmp_path, example_dir):
    from llha_cli.evaluation.report import eval_set_pairs

    good = _pairs_file(tmp_path, example_dir).read_text()
    bad = _pairs_file(tmp_path, example_dir, image2="nope.jpg").read_text()
    path = tmp_path / "pairs.jsonl"
    path.write_text(good + bad)
    assert len(eval_set_pairs(path, 1)) == 1  # the first pair only: the second's image is not needed
    with pytest.raises(ValueError, match="pairs.jsonl:2: .*nope.jpg: image not found"):
        eval_set_pairs(path, None)


def test_eval_refuses_a_bad_ground_truth_in_one_line(tmp_path, example_dir, run_cli):
    path = _pairs_file(tmp_path, example_dir, t=[0.0, 0.0, 0.0])
    out = run_cli("eval", path, "--methods", "opencv-ransac")
    assert out.returncode == 2 and "Traceback" not in out.stderr
    why = "t is not a translation direction (non-finite or zero: the pose error measures its direction)"
    expected = f"error: {path}:1: {why}"
    assert out.stderr.rstrip("\n").splitlines() == [expected]


@pytest.mark.parametrize("mode", ["auto", "none", "network", "magsac", "ransac"])
def test_eval_rows_are_what_llha_match_runs(example_dir, mode):
    """An eval row of llha is the user path: the same pose as Matcher.match_features."""
    import numpy as np

    from llha_cli import Matcher
    from llha_cli.data.records import make_record
    from llha_cli.evaluation.methods import run_method

    matcher = Matcher(robust=mode, seed=3)
    f1, f2 = matcher.extract(example_dir / "leuvenA.jpg"), matcher.extract(example_dir / "leuvenB.jpg")
    result = matcher.match_features(f1, f2, example_dir / "K.txt")
    K = result.intrinsics1.K
    scored = matcher.score_matches(f1, f2, result.intrinsics1, result.intrinsics2)
    rec = make_record(scored.corr, scored.matches.side_info(), np.eye(3), np.array([0, 0, 1.0]), K, K)
    est, used = run_method(f"llha:{mode}", rec, scored.logits, scored.E_network, seed=3)
    np.testing.assert_array_equal(est.inliers, result.inliers)
    np.testing.assert_allclose(est.R, result.R, atol=1e-7)  # records keep float32 coordinates
    assert used == result.num_inliers
