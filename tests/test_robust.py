import cv2
import numpy as np
import pytest
from helpers import random_rotation, synthetic_scene

from llha_cli.geometry import rotation_error_deg, translation_error_deg
from llha_cli.robust import ESTIMATORS, estimate_pose, opencv_essential, pose_from_network, poselib_available


def scene(seed=0, n=300, outlier_fraction=0.5):
    rng = np.random.default_rng(seed)
    R = random_rotation(rng, 25)
    t = rng.normal(size=3)
    t /= np.linalg.norm(t)
    X = np.c_[rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.uniform(4, 8, n)]
    X2 = X @ R.T + t
    corr = np.c_[X[:, :2] / X[:, 2:], X2[:, :2] / X2[:, 2:]]
    n_out = int(outlier_fraction * n)
    corr[:n_out] = rng.uniform(-0.5, 0.5, (n_out, 4))
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    return corr, R, t, K, np.arange(n) >= n_out


@pytest.mark.parametrize("method", ["ransac", "magsac"] + (["poselib"] if poselib_available() else []))
def test_robust_methods_recover_pose_and_inliers(method):
    corr, R, t, K, true = scene()
    est = estimate_pose(method, corr, K, K, 1.0, seed=0)
    assert est is not None
    assert rotation_error_deg(est.R, R) < 0.5 and translation_error_deg(est.t, t) < 1.0
    assert est.inliers.shape == (len(corr),)
    assert (est.inliers == true).mean() > 0.95


@pytest.mark.skipif(not poselib_available(), reason="poselib not installed")
def test_poselib_best_first_sampling_maps_inliers_back():
    corr, R, t, K, true = scene(1)
    scores = np.where(true, 1.0, -1.0) + np.random.default_rng(0).normal(0, 0.1, len(true))
    est = estimate_pose("poselib", corr, K, K, 1.0, scores=scores)
    assert rotation_error_deg(est.R, R) < 0.5
    assert (est.inliers == true).mean() > 0.95  # indices in the caller's order


def test_degenerate_input_fails_cleanly():
    corr = np.zeros((20, 4))
    K = np.eye(3)
    assert opencv_essential(corr, K, K, "ransac") is None
    assert opencv_essential(corr[:3], K, K, "magsac") is None
    for name in ("ransac", "magsac") + (("poselib",) if poselib_available() else ()):
        assert estimate_pose(name, corr, K, K) is None
    logits = np.zeros(len(corr))
    for name in ("network", "irls", "ranked") + (("refine",) if poselib_available() else ()):  # no RANSAC
        assert estimate_pose(name, corr, K, K, 2.0, scores=logits, E_net=None) is None, name
    with pytest.raises(ValueError, match="unknown estimator"):
        estimate_pose("nope", corr, K, K)


def test_registry_has_one_entry_per_estimator():
    assert {"network", "irls", "refine", "ranked", "rotation", "ransac", "magsac", "poselib"} <= set(ESTIMATORS)


def test_every_estimator_takes_an_iteration_cap_and_a_refinement_scale():
    import inspect

    for name, estimator in ESTIMATORS.items():
        assert "max_iterations" in inspect.signature(estimator).parameters, name
        assert "refine_scale_px" in inspect.signature(estimator).parameters, name


@pytest.mark.skipif(not poselib_available(), reason="poselib not installed")
def test_poselib_refines_at_the_scale_asked_and_at_half_the_threshold_by_default(monkeypatch):
    import poselib

    seen = []
    real = poselib.estimate_relative_pose

    def spy(*args):
        seen.append(args[5] if len(args) > 5 else {})
        return real(*args)

    monkeypatch.setattr(poselib, "estimate_relative_pose", spy)
    corr, R, t, K, true = scene(5, outlier_fraction=0.3)
    corr = corr + np.random.default_rng(5).normal(scale=0.7 / 600, size=corr.shape)  # 0.7 px: exact points refine
    scores = np.where(true, 1.0, -1.0)  # to the same pose at any scale
    default = estimate_pose("poselib", corr, K, K, 2.0, seed=0, scores=scores)
    half = estimate_pose("poselib", corr, K, K, 2.0, seed=0, scores=scores, refine_scale_px=1.0)
    tight = estimate_pose("poselib", corr, K, K, 2.0, seed=0, scores=scores, refine_scale_px=0.25)
    assert seen == [{}, {"loss_scale": 1.0}, {"loss_scale": 0.25}]
    np.testing.assert_array_equal(default.R, half.R)  # PoseLib's own scale is half the threshold
    assert not np.array_equal(default.R, tight.R) and (tight.inliers == default.inliers).mean() > 0.99
    assert rotation_error_deg(tight.R, R) < 1.0


@pytest.mark.parametrize("method", ["ransac"] + (["poselib"] if poselib_available() else []))
def test_iteration_cap_bounds_the_search(method):
    corr, R, t, K, true = scene(3, outlier_fraction=0.6)
    found = estimate_pose(method, corr, K, K, 1.0, seed=0)
    assert (found.inliers == true).mean() > 0.95
    capped = estimate_pose(method, corr, K, K, 1.0, seed=0, max_iterations=2)  # a clean sample: 1% a draw
    assert capped is None or (capped.inliers == true).mean() < 0.9


def test_prosac_options_keep_the_minimum_below_the_cap():
    from llha_cli.robust.poselib_fits import PROSAC_OPTIONS, prosac_options

    assert prosac_options() == PROSAC_OPTIONS and prosac_options() is not PROSAC_OPTIONS
    assert prosac_options(2000) == {"min_iterations": 100, "max_iterations": 2000}
    assert prosac_options(10) == {"min_iterations": 10, "max_iterations": 10}


@pytest.mark.skipif(not poselib_available(), reason="poselib not installed")
@pytest.mark.parametrize("name", ["poselib", "shared-focal", "fundamental"])
def test_poselib_estimators_pass_the_cap_on(monkeypatch, name):
    import poselib

    seen = []
    for fn in ("estimate_relative_pose", "estimate_shared_focal_relative_pose", "estimate_fundamental"):
        real = getattr(poselib, fn)

        def spy(*args, _real=real):
            seen.append(next(a for a in args if isinstance(a, dict) and "max_iterations" in a))
            return _real(*args)

        monkeypatch.setattr(poselib, fn, spy)
    corr, R, t, K, true = scene(4, outlier_fraction=0.3)
    scores = np.where(true, 1.0, -1.0)
    for cap, expected in ((None, 20000), (300, 300)):
        estimate_pose(name, corr, K, K, 1.0, seed=0, scores=scores, max_iterations=cap)
        assert seen[-1]["max_iterations"] == expected and seen[-1]["min_iterations"] <= expected, name


@pytest.mark.parametrize("method", ["ransac", "magsac"] + (["poselib"] if poselib_available() else []))
def test_thresholds_are_pixels_at_any_focal_length(method):
    counts = []
    for focal in (300.0, 3000.0):
        corr, R, t, _, true = scene(6, outlier_fraction=0.0)
        K = np.array([[focal, 0, 320], [0, focal, 240], [0, 0, 1]])
        corr[:, 3] += np.random.default_rng(2).uniform(0, 4, len(corr)) / focal  # 0-4 px off in y
        counts.append([int(estimate_pose(method, corr, K, K, px, seed=0).inliers.sum()) for px in (1.0, 8.0)])
    (a1, a8), (b1, b8) = counts
    assert a1 < 0.85 * a8 and min(a8, b8) >= 290  # 1 px rejects part of the 0-4 px noise, 8 px (almost) none
    assert abs(a1 - b1) <= 0.05 * 300  # the same pixels mean the same at a 10x longer focal length


def test_opencv_error_is_caught(monkeypatch):
    def boom(*a, **k):
        raise cv2.error("degenerate sample")

    monkeypatch.setattr(cv2, "findEssentialMat", boom)
    corr, R, t, K, _ = scene()
    assert opencv_essential(corr, K, K) is None


def test_stacked_opencv_solutions_are_all_tried(monkeypatch):
    from llha_cli.geometry import essential_from_pose

    corr, R, t, K, true = scene(2, outlier_fraction=0.0)
    E_true = essential_from_pose(R, t)
    E_wrong = essential_from_pose(random_rotation(np.random.default_rng(9), 60), [0.0, 1.0, 0.0])
    monkeypatch.setattr(
        cv2, "findEssentialMat", lambda *a, **k: (np.vstack([E_wrong, E_true]), np.ones((len(corr), 1), np.uint8))
    )
    est = opencv_essential(corr, K, K)
    assert rotation_error_deg(est.R, R) < 1e-3


def test_pose_from_network_uses_top_scored_matches():
    corr, R, t, K, true = scene(3)
    logits = np.where(true, 5.0, -5.0)
    est = pose_from_network(corr, logits, refit=True)
    assert rotation_error_deg(est.R, R) < 1e-3 and translation_error_deg(est.t, t) < 1e-3
    assert est.inliers.sum() == int(np.ceil(0.1 * len(corr)))
    assert pose_from_network(corr[:4], logits[:4]) is None


def test_irls_refines_the_network_weights_without_sampling():
    from llha_cli.robust import pose_from_network_irls

    corr, R, t, K, true = scene(4, outlier_fraction=0.3)
    logits = np.where(true, 2.0, 0.3)  # outliers keep some weight, as with a real network
    est = pose_from_network_irls(corr, logits, K, K)
    assert rotation_error_deg(est.R, R) < 0.1 and translation_error_deg(est.t, t) < 0.5
    assert (est.inliers == true).mean() > 0.95


@pytest.mark.skipif(not poselib_available(), reason="needs the poselib extra")
def test_refined_network_pose_is_deterministic_and_accurate_with_noise():
    from llha_cli.robust import pose_from_network_irls, pose_from_network_refined

    corr, R, t, K, true = scene(4, outlier_fraction=0.3)
    rng = np.random.default_rng(5)
    corr[true] += rng.normal(0, 1.0 / 600, (int(true.sum()), 4))  # 1 px noise on the inliers
    logits = np.where(true, 2.0, 0.3)
    a = pose_from_network_refined(corr, logits, K, K)
    b = pose_from_network_refined(corr, logits, K, K)
    assert np.array_equal(a.R, b.R) and np.array_equal(a.t, b.t)  # no random sampling
    assert rotation_error_deg(a.R, R) < 0.5 and translation_error_deg(a.t, t) < 3.0
    irls = pose_from_network_irls(corr, logits, K, K)
    assert rotation_error_deg(a.R, R) <= rotation_error_deg(irls.R, R) + 0.05
    assert (a.inliers == true).mean() > 0.9


def test_ranked_no_ransac_pose_survives_heavily_weighted_outliers():
    from llha_cli.robust import pose_from_network_irls, pose_from_network_ranked

    corr, R, t, K, true = scene(7, n=600, outlier_fraction=0.8)
    rng = np.random.default_rng(3)
    corr[true] += rng.normal(0, 0.5 / 600, (int(true.sum()), 4))
    # the network ranks inliers first but still gives most outliers a large weight
    logits = np.where(true, 2.0, 0.8) + rng.normal(0, 0.3, len(true))
    a = pose_from_network_ranked(corr, logits, K, K, refine=False)
    b = pose_from_network_ranked(corr, logits, K, K, refine=False)
    assert np.array_equal(a.R, b.R)  # deterministic
    assert rotation_error_deg(a.R, R) < 1.0 and translation_error_deg(a.t, t) < 5.0
    irls = pose_from_network_irls(corr, logits, K, K)
    assert irls is None or rotation_error_deg(a.R, R) < rotation_error_deg(irls.R, R)


def test_shared_focal_pose_recovers_the_focal_length():
    from helpers import random_rotation

    from llha_cli.geometry import rotation_error_deg
    from llha_cli.robust import fundamental_pose, shared_focal_pose

    rng = np.random.default_rng(4)
    f, w, h = 900.0, 1200, 800
    K_true = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    K_prior = np.array([[1.2 * w, 0, (w - 1) / 2], [0, 1.2 * w, (h - 1) / 2], [0, 0, 1]])
    R = random_rotation(rng, 20)
    t = np.array([0.8, 0.1, 0.3])
    X = np.c_[rng.uniform(-3, 3, 300), rng.uniform(-2, 2, 300), rng.uniform(5, 12, 300)]
    X2 = X @ R.T + t
    x1 = X[:, :2] / X[:, 2:] * f + K_true[:2, 2]
    x2 = X2[:, :2] / X2[:, 2:] * f + K_true[:2, 2]
    x2[250:] = rng.uniform(0, [w, h], (50, 2))  # outliers
    est = shared_focal_pose(x1, x2, K_prior, K_prior, 1.0, seed=0, scores=-np.arange(300.0))
    assert abs(est.focal_px - f) / f < 0.02 and rotation_error_deg(est.R, R) < 0.5
    assert est.inliers[:250].mean() > 0.95 and est.inliers[250:].mean() < 0.1
    fund = fundamental_pose(x1, x2, K_prior, K_prior, 1.0, seed=0)
    assert fund is not None and fund.inliers[:250].mean() > 0.95 and fund.focal_px is None


def test_matcher_without_intrinsics_estimates_the_focal_length(corner_pair):
    from llha_cli.geometry import rotation_error_deg
    from llha_cli.pipeline import Matcher

    a, b, R = corner_pair["a"], corner_pair["b"], corner_pair["R"]
    shared = Matcher(uncalibrated="shared-focal").match(a, b)
    prior = Matcher(uncalibrated="prior").match(a, b)
    assert shared.pose_method == "poselib shared-focal" and shared.intrinsics1.source == "estimated"
    assert abs(shared.intrinsics1.K[0, 0] - 400) / 400 < 0.15  # the rendering's focal length (prior: 576)
    assert prior.intrinsics1.source == "prior" and prior.pose_method == "poselib"
    assert rotation_error_deg(shared.R, R) < rotation_error_deg(prior.R, R)
    with_K = Matcher(uncalibrated="shared-focal").match(a, b, corner_pair["K"])
    assert with_K.pose_method == "poselib" and with_K.intrinsics1.source != "estimated"


def test_auto_keeps_the_prior_focal_when_the_camera_hardly_rotates(tmp_path):
    import cv2
    from conftest import render_corner_pair

    from llha_cli.pipeline import Matcher

    img1, img2, K, R, t = render_corner_pair(angle_deg=0.5, centre2=(0.6, 0.05, 0.3))
    cv2.imwrite(str(tmp_path / "a.png"), img1)
    cv2.imwrite(str(tmp_path / "b.png"), img2)
    auto = Matcher().match(tmp_path / "a.png", tmp_path / "b.png")
    shared = Matcher(uncalibrated="shared-focal").match(tmp_path / "a.png", tmp_path / "b.png")
    assert auto.pose_method == "poselib" and auto.intrinsics1.source == "prior"
    assert shared.pose_method == "poselib shared-focal"


def test_pure_rotation_is_recovered_where_no_essential_matrix_fits():
    from helpers import random_rotation

    rng = np.random.default_rng(3)
    R = random_rotation(rng, 20)
    d1 = np.c_[rng.uniform(-0.5, 0.5, (150, 2)), np.ones(150)]
    d2 = d1 @ R.T
    corr = np.c_[d1[:, :2], d2[:, :2] / d2[:, 2:]]
    corr[:30, 2:] = rng.uniform(-0.5, 0.5, (30, 2))  # outliers
    K = np.diag([500.0, 500.0, 1.0])
    est = estimate_pose("rotation", corr, K, K, 1.0)
    assert rotation_error_deg(est.R, R) < 0.01
    assert est.inliers[30:].all() and est.inliers[:30].mean() < 0.1


def test_distinct_points_are_counted_without_numpy_ma():
    import subprocess
    import sys

    from llha_cli.robust.registry import enough_distinct_points

    a = np.random.default_rng(0).normal(size=(10, 4))
    assert enough_distinct_points(a) and enough_distinct_points(np.repeat(a[:5], 3, 0))
    assert not enough_distinct_points(np.repeat(a[:4], 3, 0)) and not enough_distinct_points(a[:4])
    assert not enough_distinct_points(a[:1] + 1e-12 * np.arange(6)[:, None])  # equal at 1e-9: one point
    probe = "import sys, numpy as np; from llha_cli.robust.registry import enough_distinct_points as e; "
    probe += "e(np.eye(6, 4)); print('numpy.ma' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True).stdout.strip() == "False"


def test_batched_sampson_distance_matches_one_hypothesis_at_a_time():
    from llha_cli.geometry import essential_from_pose, sampson_distance

    corr, R, t, _, _ = synthetic_scene(5, n=50, outliers=30)
    rng = np.random.default_rng(0)
    Es = np.stack([essential_from_pose(random_rotation(rng, 30), rng.normal(size=3)) for _ in range(7)])
    batched = sampson_distance(corr[:, :2], corr[:, 2:4], Es)
    assert batched.shape == (7, 80)
    for E, row in zip(Es, batched):
        np.testing.assert_allclose(row, sampson_distance(corr[:, :2], corr[:, 2:4], E), rtol=1e-9, atol=1e-15)


@pytest.mark.skipif(not poselib_available(), reason="the five-point start uses PoseLib's solver")
def test_ranked_no_ransac_pose_survives_planar_scenes_through_its_five_point_start():
    from llha_cli.robust import pose_from_network_ranked

    # a plane fills the view: the eight-point starts are degenerate, a five-point solution is not
    K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    good = {8: 0, 0: 0}
    for seed in range(10):
        rng = np.random.default_rng(seed)
        R, t = random_rotation(rng, 10), np.array([1.0, 0.1, 0.05]) / np.linalg.norm([1.0, 0.1, 0.05])
        X = np.c_[rng.uniform(-2, 2, 400), rng.uniform(-2, 2, 400), np.full(400, 6.0)]
        X2 = X @ R.T + t
        corr = np.c_[X[:, :2] / X[:, 2:], X2[:, :2] / X2[:, 2:]] + rng.normal(0, 0.3 / 800, (400, 4))
        corr = np.r_[corr, rng.uniform(-0.4, 0.4, (600, 4))]
        logits = np.r_[rng.normal(3, 0.5, 400), rng.normal(-1, 1.0, 600)]  # inliers ranked first
        for minimal_top in good:
            est = pose_from_network_ranked(corr, logits, K, K, minimal_top=minimal_top)
            good[minimal_top] += max(rotation_error_deg(est.R, R), translation_error_deg(est.t, t)) < 5
        again = pose_from_network_ranked(corr, logits, K, K)
        assert np.array_equal(again.R, pose_from_network_ranked(corr, logits, K, K).R)  # deterministic
    assert good[8] >= 7 and good[8] >= good[0] + 4, good  # measured: 8 of 10 against 2
