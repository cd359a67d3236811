import numpy as np
import pytest

from llha_cli.evaluation.metrics import (
    accuracy,
    average_precision,
    map_at,
    pose_auc,
    pose_errors,
    pose_summary,
    precision_at,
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


def test_average_precision_hand_computed():
    label = np.array([True, False, True, False, False])
    # ranked: index 0 (true), 1, 2 (true): precisions 1/1 and 2/3 at the true matches
    assert average_precision(np.array([5.0, 4.0, 3.0, 2.0, 1.0]), label) == pytest.approx((1 + 2 / 3) / 2)
    assert average_precision(np.array([0.0, 9.0, 1.0, 8.0, 7.0]), label) == pytest.approx((1 / 4 + 2 / 5) / 2)
    assert average_precision(np.array([1.0, 1.0, 1.0, 1.0, 1.0]), label) == pytest.approx((1 + 2 / 3) / 2)  # ties
    assert average_precision(np.ones(3), np.zeros(3, bool)) == 0.0


def test_precision_at_k_counts_the_best_scored():
    label = np.array([True, False, True, False])
    scores = np.array([0.1, 0.9, 0.8, 0.2])  # best first: 1 (false), 2 (true), 3 (false), 0 (true)
    assert precision_at(scores, label, 1) == 0.0
    assert precision_at(scores, label, 2) == 0.5
    assert precision_at(scores, label, 100) == 0.5  # fewer than k: all of them
    assert precision_at(np.zeros(0), np.zeros(0, bool), 5) == 0.0
