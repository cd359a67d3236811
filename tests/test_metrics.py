import numpy as np
import pytest

from llha_cli.evaluation.metrics import (
    accuracy,
    map_at,
    pose_auc,
    pose_errors,
    pose_summary,
    precision_recall,
    precision_recall_f,
)


def test_precision_recall_per_pair_and_f_of_averages():
    pred = np.array([1, 1, 0, 0, 1], bool)
    label = np.array([1, 0, 1, 0, 1], bool)
    assert precision_recall(pred, label) == pytest.approx((2 / 3, 2 / 3))
    assert precision_recall(np.zeros(3, bool), np.ones(3, bool)) == (0.0, 0.0)
    p, r, f = precision_recall_f([1.0, 0.5], [0.2, 0.4])
    assert (p, r) == pytest.approx((0.75, 0.3))
    assert f == pytest.approx(2 * 0.75 * 0.3 / 1.05)  # F of the averages, not the average F


def test_map_is_the_papers_definition():
    errors = [1, 6, 12, 17, 30, 180]  # pose errors, degrees
    # acc(5)=1/6, acc(10)=2/6, acc(15)=3/6, acc(20)=4/6
    assert map_at(errors, 5) == pytest.approx(1 / 6)
    assert map_at(errors, 10) == pytest.approx((1 / 6 + 2 / 6) / 2)
    assert map_at(errors, 20) == pytest.approx((1 + 2 + 3 + 4) / 6 / 4)
    assert accuracy([5.0], 5) == 0.0  # strictly below the threshold


def test_pose_error_is_max_of_rotation_and_translation():
    np.testing.assert_allclose(pose_errors([1, 10], [5, 2]), [5, 10])


def test_auc_hand_computed():
    # errors 0 and 5 deg, threshold 10: the curve steps to 0.5 at 0 (linear from 0),
    # rises linearly to 1.0 at 5, then flat. Area = trapezoid(0..0)=0, (0.5+1)/2*5, 1*5
    assert pose_auc([0.0, 5.0], 10) == pytest.approx((0.75 * 5 + 5) / 10)
    assert pose_auc([20.0, 30.0], 10) == 0.0
    assert pose_auc([0.0, 0.0], 10) == pytest.approx(1.0)
    # a perfect estimator scores 100 everywhere
    s = pose_summary([0.0] * 5, [0.0] * 5)
    assert all(s[k] == pytest.approx(100.0) for k in ("mAP@5", "mAP@20", "AUC@5", "AUC@20"))
