import json

import numpy as np
import pytest

from llha_cli.data.build import build_synthetic
from llha_cli.data.records import dataset_statistics, load_cache, make_record
from llha_cli.data.synthetic import generate_pair
from llha_cli.geometry import essential_from_pose, symmetric_epipolar_distance


def test_synthetic_pairs_look_like_nn_matching():
    rng = np.random.default_rng(0)
    recs = [generate_pair(rng) for _ in range(12)]
    for r in recs:
        assert r.corr.shape == (len(r), 4) and r.side.shape == (len(r), 2) and len(r) <= 2000
        assert np.all(np.isfinite(r.corr)) and np.all(np.isfinite(r.epi))
    # same-point matches satisfy the true geometry (up to keypoints noise of a few px)
    same = np.concatenate([r.labels("spec")[r.true_match] for r in recs])
    assert same.mean() > 0.7
    ratio = np.concatenate([r.labels().mean(keepdims=True) for r in recs])
    assert 0.01 < np.median(ratio) < 0.6  # mostly outliers, as with real NN matching
    inl = np.concatenate([r.side[r.labels(), 0] for r in recs])
    out = np.concatenate([r.side[~r.labels(), 0] for r in recs])
    assert np.median(inl) < np.median(out)  # the ratio score carries signal
    mut_in = np.concatenate([r.side[r.labels(), 1] for r in recs]).mean()
    mut_out = np.concatenate([r.side[~r.labels(), 1] for r in recs]).mean()
    assert mut_in > mut_out


def test_generation_is_seeded():
    a = generate_pair(np.random.default_rng(5))
    b = generate_pair(np.random.default_rng(5))
    np.testing.assert_array_equal(a.corr, b.corr)


def test_label_rules():
    R, t = np.eye(3), np.array([1.0, 0, 0])
    K = np.array([[1000.0, 0, 500], [0, 1000, 500], [0, 0, 1]])
    # pure x translation: epipolar lines are horizontal; offsets of 0, 10 and 3 px in y
    corr = np.array([[0.1, 0.2, 0.0, 0.2], [0.1, 0.2, 0.0, 0.2 + 1e-2], [0.1, 0.2, 0.0, 0.2 + 3e-3]])
    rec = make_record(corr, np.zeros((3, 2)), R, t, K, K)
    np.testing.assert_allclose(rec.epi, symmetric_epipolar_distance(corr, essential_from_pose(R, t)), rtol=1e-5)
    assert rec.labels("spec").tolist() == [True, False, True]  # 3 px off: the 1e-4 rule says inlier
    assert rec.labels("pixel", 1.5).tolist() == [True, False, False]  # 1.5 px test does not
    assert rec.labels("both", 1.5).tolist() == [True, False, False]


def test_build_is_resumable_and_cli_prints_statistics(tmp_path, run_cli):
    info = build_synthetic(tmp_path / "d", 6, seed=3, shard_size=4)
    first = [p.stat().st_mtime_ns for p in sorted((tmp_path / "d").glob("shard_*.npz"))]
    assert len(first) == 2 and info["pairs"] == 6
    build_synthetic(tmp_path / "d", 6, seed=3, shard_size=4)
    assert [p.stat().st_mtime_ns for p in sorted((tmp_path / "d").glob("shard_*.npz"))] == first
    recs = load_cache(tmp_path / "d")
    assert len(recs) == 6 and dataset_statistics(recs)["pairs"] == 6
    build_synthetic(tmp_path / "d", 7, seed=3, shard_size=4)  # more pairs: the short last shard is rebuilt
    grown, fresh = load_cache(tmp_path / "d"), build_synthetic(tmp_path / "f", 7, seed=3, shard_size=4)
    assert fresh["pairs"] == len(grown) == 7
    np.testing.assert_array_equal(np.concatenate([r.corr for r in grown]),
                                  np.concatenate([r.corr for r in load_cache(tmp_path / "f")]))  # fmt: skip
    out = run_cli("data", "build", tmp_path / "e", "--pairs", 3)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["pairs"] == 3


def test_a_record_restricted_to_the_candidate_rule_keeps_its_labels():
    rng = np.random.default_rng(3)
    rec = generate_pair(rng)
    side = rec.side.copy()
    side[:4] = [[0.5, 0], [0.95, 1], [0.95, 0], [0.2, 1]]
    rec = make_record(rec.corr, side, rec.R, rec.t, rec.K1, rec.K2, rec.true_match)
    assert rec.candidates("all") is rec
    sub = rec.candidates("mutual-or-ratio")
    keep = (side[:, 0] < 0.9) | (side[:, 1] > 0.5)
    assert len(sub) == keep.sum() and not keep[2]
    np.testing.assert_array_equal(sub.corr, rec.corr[keep])
    np.testing.assert_array_equal(sub.sampson_px, rec.sampson_px[keep])
    np.testing.assert_array_equal(sub.labels("both"), rec.labels("both")[keep])
    assert sub.R is rec.R and len(sub.true_match) == len(sub)


def test_the_candidate_rule_on_a_record_read_back_from_a_shard_is_the_pipelines(tmp_path):
    from llha_cli.data.records import load_shard, save_shard
    from llha_cli.defaults import CANDIDATE_RATIO

    rec = generate_pair(np.random.default_rng(4))
    side = rec.side.copy()
    side[:, 1] = 0
    side[:3, 0] = [CANDIDATE_RATIO, np.nextafter(np.float32(CANDIDATE_RATIO), 0), CANDIDATE_RATIO + 1e-4]
    rec = make_record(rec.corr, side, rec.R, rec.t, rec.K1, rec.K2, rec.true_match)
    save_shard([rec], tmp_path / "shard_00000.npz")
    back = load_shard(tmp_path / "shard_00000.npz")[0]
    np.testing.assert_array_equal(back.side, rec.side)
    keep = back.candidates("mutual-or-ratio")
    assert len(keep) == int((side[:, 0] < CANDIDATE_RATIO).sum())
    assert keep.side[:, 0].max() < CANDIDATE_RATIO  # ratio 0.9 and just above left out, as llha match does


def test_a_file_that_is_not_a_shard_is_named(tmp_path):
    from llha_cli.data.records import load_shard

    (tmp_path / "garbage.npz").write_text("garbage")
    with pytest.raises(ValueError, match="garbage.npz: not a readable dataset shard \\(not an .npz archive\\)"):
        load_shard(tmp_path / "garbage.npz")
    np.savez(tmp_path / "other.npz", counts=np.array([3]))
    with pytest.raises(ValueError, match="other.npz: not an llha dataset shard \\(no 'corr'"):
        load_shard(tmp_path / "other.npz")
