"""llha_cli.pose_policy: the one policy every entry point runs."""

import numpy as np
import pytest
from helpers import synthetic_scene

from llha_cli.camera import Intrinsics, prior_intrinsics
from llha_cli.errors import PipelineError
from llha_cli.geometry import rotation_error_deg
from llha_cli.matcher_config import MatcherConfig
from llha_cli.pose_policy import estimate_pair_pose, reported_method


def _scene(seed=0):
    corr, R, t, K1, K2 = synthetic_scene(seed, n=200, outliers=100)
    logits = np.r_[np.full(200, 2.0), np.full(100, -2.0)]  # a network that is right
    return corr, logits, R, Intrinsics(K1, "file", "test"), Intrinsics(K2, "file", "test")


@pytest.mark.parametrize("robust", ["auto", "magsac", "ransac", "none"])
def test_every_mode_recovers_the_motion_within_the_kept_set(robust):
    corr, logits, R, i1, i2 = _scene()
    pose = estimate_pair_pose(corr, logits, None, i1, i2, MatcherConfig(robust=robust))
    assert rotation_error_deg(pose.estimate.R, R) < 1.0
    assert not pose.inliers[200:].any() and pose.fallback is None
    assert pose.method == reported_method(MatcherConfig(robust=robust))


def test_too_few_kept_matches_fall_back_to_the_no_ransac_pose():
    corr, logits, R, i1, i2 = _scene(1)
    config = MatcherConfig(robust="magsac", keep_logit=5.0)  # above every logit: nothing kept for MAGSAC
    pose = estimate_pair_pose(corr, logits, None, i1, i2, config)
    assert pose.method == "none" and "found no pose" in pose.fallback
    assert rotation_error_deg(pose.estimate.R, R) < 1.0  # the ranked pose from the scores of every match


def test_prior_intrinsics_take_the_shared_focal_fit():
    rng = np.random.default_rng(2)
    corr = synthetic_scene(2, n=300)[0]  # true focal length 800 px, principal point (320, 240)
    pts1, pts2 = corr[:, :2] * 800 + [320, 240], corr[:, 2:] * 800 + [320, 240]
    prior = prior_intrinsics(640, 480)  # f = 768, the guess without EXIF or --K
    corr_p = np.c_[(pts1 - [319.5, 239.5]) / prior.K[0, 0], (pts2 - [319.5, 239.5]) / prior.K[0, 0]]
    logits = rng.normal(2, 0.1, len(corr))
    pose = estimate_pair_pose(corr_p, logits, None, prior, prior, MatcherConfig(uncalibrated="shared-focal"))
    assert pose.method == "poselib shared-focal" and pose.intrinsics1.source == "estimated"
    assert abs(pose.intrinsics1.K[0, 0] - 800) < 40


def test_no_pose_at_all_names_the_pair():
    corr = np.zeros((20, 4))
    K = Intrinsics(np.eye(3), "file", "test")
    with pytest.raises(PipelineError, match="a.jpg / b.jpg"):
        estimate_pair_pose(corr, np.zeros(20), None, K, K, MatcherConfig(robust="none"), "a.jpg / b.jpg")


def test_pairs_with_only_prior_intrinsics_keep_the_1px_fit_unless_told():
    from llha_cli.pose_policy import calibrated_pose_settings
    from llha_cli.robust import poselib_available

    given = Intrinsics(np.diag([500.0, 500.0, 1.0]), "file", "test")
    prior = Intrinsics(np.diag([500.0, 500.0, 1.0]), "prior", "test")
    config = MatcherConfig()
    if poselib_available():
        assert calibrated_pose_settings(config, given, given) == (2.0, 0.25)  # 0.23's calibrated default
    assert calibrated_pose_settings(config, prior, prior) == (1.0, None)  # as measured without intrinsics
    assert calibrated_pose_settings(config.replace(ransac_threshold_px=3.0), prior, prior) == (3.0, 0.25)


@pytest.mark.skipif(not __import__("llha_cli.robust", fromlist=["x"]).poselib_available(), reason="needs poselib")
def test_guided_refinement_refits_on_every_match_near_the_pose_and_keeps_the_inliers():
    corr, R, t, K1, K2 = synthetic_scene(7, n=300, outliers=150)
    corr = corr + np.random.default_rng(7).normal(scale=0.5 / 800, size=corr.shape)  # sub-pixel noise
    # a network that keeps only a third of the true matches: the pose finds the rest
    logits = np.r_[np.where(np.arange(300) % 3 == 0, 2.0, -1.0), np.full(150, -2.0)]
    i1, i2 = Intrinsics(K1, "file", "test"), Intrinsics(K2, "file", "test")
    off = estimate_pair_pose(corr, logits, None, i1, i2, MatcherConfig(guided_refinement=False))
    on = estimate_pair_pose(corr, logits, None, i1, i2, MatcherConfig())
    assert np.array_equal(on.inliers, off.inliers) and not on.inliers[logits <= 0].any()
    assert not np.array_equal(on.estimate.R, off.estimate.R)  # refined on about three times the matches
    assert rotation_error_deg(on.estimate.R, R) < 0.5
    prior1, prior2 = Intrinsics(K1, "prior", "test"), Intrinsics(K2, "prior", "test")
    p_on = estimate_pair_pose(corr, logits, None, prior1, prior2, MatcherConfig(uncalibrated="prior"))
    p_off = estimate_pair_pose(corr, logits, None, prior1, prior2, MatcherConfig(uncalibrated="prior",
                                                                                 guided_refinement=False))  # fmt: skip
    assert np.array_equal(p_on.estimate.R, p_off.estimate.R)  # the prior-only fit is left as measured
