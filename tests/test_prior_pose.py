"""The prior pose's residual: the side channel that hands the network the ratio-test pipeline's pose."""

import numpy as np
import pytest
from helpers import synthetic_scene

from llha_cli.config import PRIOR_COLUMN
from llha_cli.data.records import load_shard, make_record, network_side, save_shard, with_prior_residual
from llha_cli.features import Matches, side_information
from llha_cli.prior_pose import NO_PRIOR, prior_residual

pytest.importorskip("poselib")


def _scene_with_ratios(seed=0, n=300, outliers=300):
    """Exact matches with distinctive ratios, then uniform outliers, half of them passing the ratio test."""
    corr, R, t, K1, K2 = synthetic_scene(seed, n, outliers)
    rng = np.random.default_rng(seed)
    ratio = np.r_[rng.uniform(0.3, 0.7, n), rng.uniform(0.6, 1.0, outliers)].astype(np.float32)
    return corr, ratio, R, t, K1, K2


def test_true_matches_lie_on_the_prior_pose_and_outliers_off_it():
    corr, ratio, *_, K1, K2 = _scene_with_ratios()
    r = prior_residual(corr, ratio, K1, K2)
    assert r.shape == (600,) and r.dtype == np.float32
    d_px = np.expm1(r)
    assert np.mean(d_px[:300] < 0.5) > 0.99  # exact matches: on the pose PoseLib finds
    assert np.mean(d_px[300:] > 2.0) > 0.9  # uniform outliers: mostly far off it


def test_prior_is_deterministic_and_flat_without_a_pose():
    corr, ratio, *_, K1, K2 = _scene_with_ratios(1)
    assert np.array_equal(prior_residual(corr, ratio, K1, K2), prior_residual(corr, ratio, K1, K2))
    no_ratio_test = np.ones_like(ratio)  # nothing passes the ratio test: no pose to measure against
    assert np.all(prior_residual(corr, no_ratio_test, K1, K2) == np.float32(NO_PRIOR))


def test_a_pose_few_ratio_test_matches_support_is_no_prior():
    from llha_cli.prior_pose import PRIOR_MIN_INLIERS
    from llha_cli.two_view import VERDICT_MIN_INLIERS

    assert PRIOR_MIN_INLIERS == VERDICT_MIN_INLIERS  # the verdict's floor, not a tuned number
    corr, ratio, *_, K1, K2 = _scene_with_ratios(3, n=PRIOR_MIN_INLIERS - 5, outliers=300)
    assert np.all(prior_residual(corr, ratio, K1, K2) == np.float32(NO_PRIOR))
    corr, ratio, *_, K1, K2 = _scene_with_ratios(3, n=PRIOR_MIN_INLIERS + 20, outliers=300)
    assert np.mean(np.expm1(prior_residual(corr, ratio, K1, K2))[: PRIOR_MIN_INLIERS + 20] < 0.5) > 0.95


def test_side_information_puts_the_prior_after_the_frame_change():
    m = Matches(np.arange(4), np.arange(4), np.full(4, 0.5, np.float32), np.ones(4, bool))
    sa = np.tile([[2.0, 10.0]], (4, 1))
    side = side_information(m, sa, sa, prior=np.arange(4))
    assert side.shape == (4, 6) and np.array_equal(side[:, PRIOR_COLUMN], np.arange(4))
    with pytest.raises(ValueError, match="scale_angle"):
        side_information(m, prior=np.arange(4))


def _record(seed=2):
    corr, ratio, R, t, K1, K2 = _scene_with_ratios(seed)
    side = np.c_[ratio, np.ones(len(ratio)), np.zeros((len(ratio), 3))].astype(np.float32)
    return make_record(corr, side, R, t, K1, K2, source="sfm")


def test_records_gain_the_prior_column_where_a_model_reads_it():
    rec = _record()
    with_prior = with_prior_residual(rec)
    assert with_prior.side.shape == (600, 6) and np.array_equal(with_prior.side[:, :5], rec.side)
    assert np.array_equal(with_prior.side[:, 5], prior_residual(rec.corr, rec.side[:, 0], rec.K1, rec.K2))
    assert network_side(rec, 5) is rec.side  # a model without the prior reads the record as it is
    assert np.array_equal(network_side(rec, 6), with_prior.side)
    assert network_side(with_prior, 6) is with_prior.side  # computed once, where the data has it
    old = make_record(rec.corr, rec.side[:, :2], rec.R, rec.t, rec.K1, rec.K2)  # before data version 3
    with pytest.raises(ValueError, match="columns"):
        with_prior_residual(old)


def test_data_prior_copies_a_dataset_resumably(run_cli, tmp_path):
    src, dst = tmp_path / "src", tmp_path / "dst"
    src.mkdir()
    save_shard([_record(3), _record(4)], src / "shard_00000.npz")
    r = run_cli("data", "prior", str(src), "--out", str(dst))
    assert r.returncode == 0, r.stderr
    out = load_shard(dst / "shard_00000.npz")
    assert [x.side.shape for x in out] == [(600, 6), (600, 6)]
    before = (dst / "shard_00000.npz").stat().st_mtime_ns
    assert run_cli("data", "prior", str(src), "--out", str(dst)).returncode == 0  # resumed: the shard is kept
    assert (dst / "shard_00000.npz").stat().st_mtime_ns == before
    bad = run_cli("data", "prior", str(tmp_path / "missing"), "--out", str(dst))
    assert bad.returncode != 0 and "missing: not a dataset folder" in bad.stderr and "Traceback" not in bad.stderr


def test_false_prior_is_the_consensus_of_the_false_matches():
    rec = _record(5)
    both = with_prior_residual(rec, false_prior=True)
    assert both.side.shape == (600, 7) and np.array_equal(both.side[:, :6], with_prior_residual(rec).side)
    d_true, d_false_prior = np.expm1(both.side[:300, 5]), np.expm1(both.side[:300, 6])
    assert np.median(d_true) < 0.5 and np.median(d_false_prior) > 2.0  # the true matches lie off the false pose


def test_prior_swap_trains_on_the_false_prior_only_where_drawn():
    pytest.importorskip("torch")
    from llha_cli.training.loop import TrainConfig, make_batch

    rec = with_prior_residual(_record(6), false_prior=True)
    idx = np.zeros(8, int)
    prior = (("side_info", "ratio+mutual+frame+prior"),)

    def cfg(swap):
        return TrainConfig(max_matches=100, prior_swap=swap, model_overrides=prior)

    kept = make_batch([rec], idx, cfg(0.0), np.random.default_rng(0))["side"]
    swapped = make_batch([rec], idx, cfg(1.0), np.random.default_rng(0))["side"]
    assert kept.shape[-1] == 6 and swapped.shape[-1] == 6  # the false prior column is not fed to the model
    # swapped, column 5 holds the false prior: few matches lie on it
    on_true = rec.side[:, 5] < np.log1p(0.5)
    assert float((kept[..., 5] < np.log1p(0.5)).float().mean()) > 0.3
    assert float((swapped[..., 5] < np.log1p(0.5)).float().mean()) < float(on_true.mean()) / 2
    with pytest.raises(ValueError, match="prior_swap"):
        TrainConfig(prior_swap=1.5, model_overrides=prior)
    with pytest.raises(ValueError, match="reads no prior"):
        TrainConfig(prior_swap=0.5)  # the model reads no prior: nothing to swap
    # a batch mixes datasets with and without the false prior, and with more columns than the model reads
    mixed = make_batch([rec, with_prior_residual(_record(7))], np.array([0, 1]), cfg(0.0), np.random.default_rng(1))
    assert mixed["side"].shape == (2, 100, 6)


def test_training_data_without_the_false_prior_is_named():
    from llha_cli.data.records import side_channels_problem

    problem = side_channels_problem([with_prior_residual(_record(8))], 7)
    assert "llha data prior --false-prior" in problem
