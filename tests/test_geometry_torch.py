"""The torch geometry the network and the losses use."""

import numpy as np
import pytest
import torch
from helpers import synthetic_scene

from llha_cli.geometry import (
    essential_from_pose,
    pose_from_essential,
    rotation_error_deg,
    symmetric_epipolar_distance,
    translation_error_deg,
)
from llha_cli.geometry_torch import symmetric_epipolar_distance_torch, weighted_eight_point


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


def test_symmetric_epipolar_distance_numpy_and_torch_agree():
    corr, R, t, _, _ = synthetic_scene(4, outliers=20)
    E = essential_from_pose(R, t)
    d = symmetric_epipolar_distance(corr, E)
    assert np.all(d[:200] < 1e-20) and np.all(d[200:] > 1e-8)
    dt = symmetric_epipolar_distance_torch(torch.from_numpy(corr)[None], torch.from_numpy(E)[None])[0].numpy()
    np.testing.assert_allclose(d, dt, rtol=1e-6, atol=1e-24)
