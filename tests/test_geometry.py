import cv2
import numpy as np
import pytest
from helpers import random_rotation, synthetic_scene

from llha_cli.geometry import (
    denormalize_keypoints,
    essential_from_pose,
    fundamental_from_essential,
    mean_focal,
    normalize_keypoints,
    pose_from_essential,
    rotation_error_deg,
    sampson_distance,
    sampson_distance_px,
    split_essential_solutions,
    symmetric_epipolar_distance,
    translation_error_deg,
    virtual_correspondences,
    weighted_eight_point_normalized,
)


def test_normalize_round_trip():
    K = np.array([[800.0, 0.5, 320], [0, 790, 240], [0, 0, 1]])
    kp = np.random.default_rng(0).uniform(0, 640, (50, 2))
    np.testing.assert_allclose(denormalize_keypoints(normalize_keypoints(kp, K), K), kp, atol=1e-9)


def test_conditioned_eight_point_float64_with_long_focal():
    corr, R, t, _, _ = synthetic_scene(3)
    corr = corr * 0.1  # a narrow field of view, as with a long focal length
    noisy = corr + np.random.default_rng(0).normal(0, 1e-5, corr.shape)
    E = weighted_eight_point_normalized(noisy, np.ones(len(corr)))
    s = np.linalg.svd(E, compute_uv=False)
    assert abs(s[0] - s[1]) < 1e-9 and s[2] < 1e-9  # on the essential manifold


def _points_in_front(R, t, corr):
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([R, t.reshape(3, 1)])
    Xh = cv2.triangulatePoints(P1, P2, corr[:, :2].T, corr[:, 2:].T)
    X = (Xh[:3] / Xh[3]).T
    return int(np.sum((X[:, 2] > 0) & ((X @ R.T + t)[:, 2] > 0)))


def test_cheirality_picks_the_right_decomposition():
    corr, R, t, _, _ = synthetic_scene(11)
    E = essential_from_pose(R, t)
    R1, R2, tu = cv2.decomposeEssentialMat(E)
    cands = [(R1, tu.ravel()), (R1, -tu.ravel()), (R2, tu.ravel()), (R2, -tu.ravel())]
    front = [_points_in_front(Rc, tc, corr) for Rc, tc in cands]
    assert sorted(front)[-1] == len(corr) and sorted(front)[-2] < len(corr)  # exactly one is right
    _, R_est, t_est, n = pose_from_essential(E, corr[:, :2], corr[:, 2:])
    Rb, tb = cands[int(np.argmax(front))]
    assert rotation_error_deg(R_est, Rb) < 1e-4 and np.dot(t_est, tb) > 0.999999
    assert rotation_error_deg(R_est, R) < 1e-4 and np.dot(t_est, t) > 0.999999  # sign included


def test_stacked_solutions_are_split_and_best_kept():
    corr, R, t, _, _ = synthetic_scene(2)
    E_true = essential_from_pose(R, t)
    E_wrong = essential_from_pose(random_rotation(np.random.default_rng(1), 90), np.array([1.0, 0, 0]))
    stacked = np.vstack([E_wrong, E_true])
    assert len(split_essential_solutions(stacked)) == 2
    E_best, R_est, _, _ = pose_from_essential(stacked, corr[:, :2], corr[:, 2:])
    assert rotation_error_deg(R_est, R) < 1e-4
    assert split_essential_solutions(None) == [] and split_essential_solutions(np.zeros((0, 3))) == []


def test_angular_errors():
    R = random_rotation(np.random.default_rng(0), 30)
    Rz = np.array([[np.cos(0.1), -np.sin(0.1), 0], [np.sin(0.1), np.cos(0.1), 0], [0, 0, 1]])
    assert rotation_error_deg(Rz @ R, R) == pytest.approx(np.degrees(0.1), abs=1e-9)
    assert translation_error_deg([1, 0, 0], [-1, 0, 0]) == pytest.approx(0.0, abs=1e-6)
    assert translation_error_deg([1, 0, 0], [0, 1, 0]) == pytest.approx(90.0)
    assert translation_error_deg([0, 0, 0], [0, 1, 0]) == 90.0


def test_virtual_correspondences_lie_on_true_geometry():
    _, R, t, _, _ = synthetic_scene(5)
    E = essential_from_pose(R, t)
    v = virtual_correspondences(E)
    assert v.shape == (400, 4)
    assert np.median(symmetric_epipolar_distance(v.astype(np.float64), E)) < 1e-8


def test_sampson_distance_in_pixels_and_normalised_units():
    corr, R, t, K1, K2 = synthetic_scene(6, n=50)
    E = essential_from_pose(R, t)
    kp1, kp2 = denormalize_keypoints(corr[:, :2], K1), denormalize_keypoints(corr[:, 2:], K2)
    moved = kp2 + np.array([0.0, 3.0])  # 3 px off in y: a Sampson error of a few pixels
    d_px = sampson_distance(kp1, moved, fundamental_from_essential(E, K1, K2))
    assert np.all(d_px < 3.0 + 1e-9) and np.median(d_px) > 0.5
    off = np.c_[corr[:, :2], normalize_keypoints(moved, K2)]
    np.testing.assert_allclose(sampson_distance_px(off, E, K1, K2), d_px, rtol=1e-9)
    assert np.all(sampson_distance(corr[:, :2], corr[:, 2:], E) < 1e-9)  # exact matches


def test_mean_focal():
    K1 = np.diag([500.0, 510.0, 1.0])
    K2 = np.diag([700.0, 690.0, 1.0])
    assert mean_focal(K1, K2) == pytest.approx(600.0)


def test_median_is_numpys_median():
    from llha_cli.geometry import median

    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 10, 11, 1000):
        v = rng.normal(size=n).astype(np.float32)
        assert median(v) == float(np.median(v))
    assert np.isnan(median(np.array([1.0, np.nan, 2.0])))
    assert np.isnan(median(np.zeros(0)))


def test_median_of_integers_is_a_float_mean():
    from llha_cli.geometry import median

    v = np.array([60, 120, 180, 240], np.uint8)  # the middle two would overflow uint8
    assert median(v) == float(np.median(v)) == 150.0


def test_resizing_moves_keypoints_and_the_camera_alike():
    from llha_cli.geometry import camera_matrix_to_size, keypoints_to_size, normalize_keypoints

    K = np.array([[800.0, 0, 511.5], [0, 790.0, 383.5], [0, 0, 1]])
    full, copy = (1024, 768), (519, 389)
    kp = np.array([[0.0, 0.0], [1023.0, 767.0], [300.25, 611.5]])
    small = keypoints_to_size(kp, full, copy)
    np.testing.assert_allclose(keypoints_to_size(small, copy, full), kp, atol=1e-9)
    # the same ray whether seen in the full image with K or in the copy with the copy's K
    np.testing.assert_allclose(normalize_keypoints(small, camera_matrix_to_size(K, full, copy)),
                               normalize_keypoints(kp, K), atol=1e-12)  # fmt: skip
    assert keypoints_to_size(kp, full, full) is kp and camera_matrix_to_size(K, full, full) is K
