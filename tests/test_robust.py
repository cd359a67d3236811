import cv2
import numpy as np
import pytest

from llha_cli.geometry import random_rotation, rotation_error_deg, translation_error_deg
from llha_cli.robust import opencv_essential, pose_from_network, poselib_available, robust_pose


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
    est = robust_pose(method, corr[:, :2], corr[:, 2:], K, K, 1.0, seed=0)
    assert est is not None
    assert rotation_error_deg(est.R, R) < 0.5 and translation_error_deg(est.t, t) < 1.0
    assert est.inliers.shape == (len(corr),)
    assert (est.inliers == true).mean() > 0.95


@pytest.mark.skipif(not poselib_available(), reason="poselib not installed")
def test_poselib_best_first_sampling_maps_inliers_back():
    corr, R, t, K, true = scene(1)
    scores = np.where(true, 1.0, -1.0) + np.random.default_rng(0).normal(0, 0.1, len(true))
    est = robust_pose("poselib", corr[:, :2], corr[:, 2:], K, K, 1.0, scores=scores)
    assert rotation_error_deg(est.R, R) < 0.5
    assert (est.inliers == true).mean() > 0.95  # indices in the caller's order


def test_degenerate_input_fails_cleanly():
    pts = np.zeros((20, 2))
    assert opencv_essential(pts, pts, "ransac") is None
    assert opencv_essential(pts[:3], pts[:3], "magsac") is None
    with pytest.raises(ValueError, match="unknown robust method"):
        robust_pose("nope", pts, pts, np.eye(3), np.eye(3))


def test_opencv_error_is_caught(monkeypatch):
    def boom(*a, **k):
        raise cv2.error("degenerate sample")

    monkeypatch.setattr(cv2, "findEssentialMat", boom)
    corr, *_ = scene()
    assert opencv_essential(corr[:, :2], corr[:, 2:]) is None


def test_stacked_opencv_solutions_are_all_tried(monkeypatch):
    from llha_cli.geometry import essential_from_pose

    corr, R, t, K, true = scene(2, outlier_fraction=0.0)
    E_true = essential_from_pose(R, t)
    E_wrong = essential_from_pose(random_rotation(np.random.default_rng(9), 60), [0.0, 1.0, 0.0])
    monkeypatch.setattr(cv2, "findEssentialMat",
                        lambda *a, **k: (np.vstack([E_wrong, E_true]), np.ones((len(corr), 1), np.uint8)))
    est = opencv_essential(corr[:, :2], corr[:, 2:])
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
