import cv2
import numpy as np
import pytest
import torch

from llha_cli.geometry import (
    denormalize_keypoints,
    essential_from_pose,
    normalize_keypoints,
    pose_from_essential,
    random_rotation,
    rotation_error_deg,
    split_essential_solutions,
    symmetric_epipolar_distance,
    symmetric_epipolar_distance_torch,
    translation_error_deg,
    virtual_correspondences,
    weighted_eight_point,
    weighted_eight_point_normalized,
)


def synthetic_scene(seed, n=200, outliers=0):
    rng = np.random.default_rng(seed)
    R = random_rotation(rng, 40)
    t = rng.normal(size=3)
    t /= np.linalg.norm(t)
    f1, f2 = rng.uniform(300, 1500, 2)
    K1 = np.array([[f1, 0, 320], [0, f1, 240], [0, 0, 1.0]])
    K2 = np.array([[f2, 0, 330], [0, f2, 250], [0, 0, 1.0]])
    X = np.c_[rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.uniform(4, 10, n)]
    X2 = X @ R.T + t
    p1 = X[:, :2] / X[:, 2:]
    p2 = X2[:, :2] / X2[:, 2:]
    corr = np.c_[p1, p2]
    if outliers:
        corr = np.r_[corr, rng.uniform(-0.5, 0.5, (outliers, 4))]
    return corr, R, t, K1, K2


def test_normalize_round_trip():
    K = np.array([[800.0, 0.5, 320], [0, 790, 240], [0, 0, 1]])
    kp = np.random.default_rng(0).uniform(0, 640, (50, 2))
    np.testing.assert_allclose(denormalize_keypoints(normalize_keypoints(kp, K), K), kp, atol=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_weighted_eight_point_recovers_true_pose(seed):
    corr, R, t, _, _ = synthetic_scene(seed)
    E = weighted_eight_point(torch.from_numpy(corr)[None], torch.ones(1, len(corr), dtype=torch.float64))[0].numpy()
    res = pose_from_essential(E, corr[:, :2], corr[:, 2:])
    assert res is not None
    _, R_est, t_est, n_front = res
    assert rotation_error_deg(R_est, R) < 1e-4
    assert translation_error_deg(t_est, t) < 1e-4
    assert n_front == len(corr)


def test_zero_weighted_outliers_do_not_move_the_estimate():
    corr, R, t, _, _ = synthetic_scene(7, n=100, outliers=300)
    w = np.r_[np.ones(100), np.zeros(300)]
    E = weighted_eight_point(torch.from_numpy(corr)[None], torch.from_numpy(w)[None])[0].numpy()
    _, R_est, t_est, _ = pose_from_essential(E, corr[:100, :2], corr[:100, 2:])
    assert rotation_error_deg(R_est, R) < 1e-4 and translation_error_deg(t_est, t) < 1e-4
    # and with the outliers weighted in, the estimate is wrong: the test can fail
    E_bad = weighted_eight_point(torch.from_numpy(corr)[None], torch.ones(1, 400, dtype=torch.float64))[0].numpy()
    res = pose_from_essential(E_bad, corr[:100, :2], corr[:100, 2:])
    assert res is None or max(rotation_error_deg(res[1], R), translation_error_deg(res[2], t)) > 1.0


def test_all_zero_weights_are_finite():
    corr = torch.rand(2, 50, 4, dtype=torch.float64)
    E = weighted_eight_point(corr, torch.zeros(2, 50, dtype=torch.float64))
    assert torch.isfinite(E).all()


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


def test_symmetric_epipolar_distance_numpy_and_torch_agree():
    corr, R, t, _, _ = synthetic_scene(4, outliers=20)
    E = essential_from_pose(R, t)
    d = symmetric_epipolar_distance(corr, E)
    assert np.all(d[:200] < 1e-20) and np.all(d[200:] > 1e-8)
    dt = symmetric_epipolar_distance_torch(torch.from_numpy(corr)[None], torch.from_numpy(E)[None])[0].numpy()
    np.testing.assert_allclose(d, dt, rtol=1e-6, atol=1e-24)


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
