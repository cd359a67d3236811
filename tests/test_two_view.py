"""Pair classification: calibrated, planar, panoramic, degenerate, and the parallax check."""

import numpy as np
from helpers import random_rotation

from llha_cli.geometry import denormalize_keypoints
from llha_cli.two_view import classify_pair, triangulation_angles_deg

K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])


def _project(X, R, t):
    X2 = X @ R.T + t
    p1 = denormalize_keypoints(X[:, :2] / X[:, 2:], K)
    p2 = denormalize_keypoints(X2[:, :2] / X2[:, 2:], K)
    return p1, p2


def _scene(rng, n=300, planar=False):
    X = np.c_[rng.uniform(-2, 2, n), rng.uniform(-1.5, 1.5, n), np.full(n, 6.0) if planar else rng.uniform(4, 9, n)]
    return X


def test_triangulation_angle_of_a_known_point():
    # camera 2 one unit to the right: a point 2 units ahead on the midline sees rays 2 atan(0.5 / 2) apart
    R, t = np.eye(3), np.array([-1.0, 0, 0])
    X = np.array([[0.5, 0.0, 2.0]])
    p1, p2 = X[:, :2] / X[:, 2:], (X + t)[:, :2] / (X + t)[:, 2:]
    np.testing.assert_allclose(triangulation_angles_deg(p1, p2, R, t), np.degrees(2 * np.arctan(0.25)), atol=1e-9)


def test_general_scene_with_baseline_is_calibrated():
    rng = np.random.default_rng(0)
    R, t = random_rotation(rng, 10), np.array([1.0, 0.2, 0.1])
    p1, p2 = _project(_scene(rng), R, t)
    g = classify_pair(p1, p2, np.ones(len(p1), bool), K, K, R, t / np.linalg.norm(t))
    assert g.config == "calibrated" and g.translation_determined and g.warning is None
    assert g.median_triangulation_angle_deg > 5 and g.H_E_inlier_ratio < 0.8


def test_pure_rotation_is_panoramic_with_a_warning():
    rng = np.random.default_rng(1)
    R = random_rotation(rng, 15)
    p1, p2 = _project(_scene(rng), R, np.zeros(3))
    t_noise = np.array([0.1, 0.99, 0.0]) / np.linalg.norm([0.1, 0.99, 0.0])  # what an estimator makes up
    g = classify_pair(p1, p2, np.ones(len(p1), bool), K, K, R, t_noise)
    assert g.config == "panoramic" and not g.translation_determined
    assert "undetermined" in g.warning and g.median_triangulation_angle_deg < 1.0


def test_plane_with_baseline_is_planar():
    rng = np.random.default_rng(2)
    R, t = random_rotation(rng, 5), np.array([1.0, 0.0, 0.2])
    p1, p2 = _project(_scene(rng, planar=True), R, t)
    g = classify_pair(p1, p2, np.ones(len(p1), bool), K, K, R, t / np.linalg.norm(t))
    assert g.config == "planar" and g.num_H_inliers >= 0.95 * len(p1) and "planar" in g.warning
    assert g.colmap_config == 4


def _pair_with_inliers(seed: int, n_inliers: int, n: int = 40):
    """A general two-view pair of ``n`` points, the first ``n_inliers`` of them marked inliers."""
    rng = np.random.default_rng(seed)
    R, t = random_rotation(rng, 10), np.array([1.0, 0.0, 0.0])
    p1, p2 = _project(_scene(rng, n), R, t)
    return p1, p2, np.arange(n) < n_inliers, R, t


def test_few_inliers_is_degenerate():
    p1, p2, inl, R, t = _pair_with_inliers(3, 10)
    g = classify_pair(p1, p2, inl, K, K, R, t)
    assert g.config == "degenerate" and g.colmap_config == 1 and "10 inliers" in g.warning


def test_a_confident_pair_with_fewer_inliers_than_the_floor_is_not_verified():
    p1, p2, inl, R, t = _pair_with_inliers(4, 20)
    verdict = {"confidence": 0.9, "min_confidence": 0.2}
    g = classify_pair(p1, p2, inl, K, K, R, t, **verdict)  # the verdict's floor: 30 (VERDICT_MIN_INLIERS)
    assert not g.verified and g.config == "degenerate" and "20 inliers (at least 30 needed)" in g.warning
    assert classify_pair(p1, p2, inl, K, K, R, t, min_verified_inliers=15, **verdict).verified  # COLMAP's 15
    assert not classify_pair(p1, p2, inl, K, K, R, t).verified  # no verdict: 50 inliers needed


def test_an_image_matched_with_itself_warns_that_t_is_undetermined(example_dir):
    from llha_cli.pipeline import Matcher

    a, K_file = example_dir / "leuvenA.jpg", example_dir / "K.txt"
    r = Matcher(max_keypoints=500).match(a, a, K_file)
    assert r.geometry.config == "panoramic" and not r.geometry.translation_determined
    assert any("translation direction is undetermined" in w for w in r.warnings)
    assert r.to_dict()["geometry"]["config"] == "panoramic"
    ok = Matcher(max_keypoints=500).match(a, example_dir / "leuvenB.jpg", K_file)
    assert ok.geometry.config == "calibrated" and ok.geometry.translation_determined
