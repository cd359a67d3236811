"""Evaluation metrics (spec section 7) and the AUC of the pose-error curve."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

FAILURE_ROTATION_DEG = 180.0
FAILURE_TRANSLATION_DEG = 90.0


def precision_recall(pred: np.ndarray, label: np.ndarray) -> tuple[float, float]:
    """Per-pair precision and recall of boolean predictions against boolean labels.
    An empty prediction has precision 0; a pair without true inliers has recall 0."""
    pred, label = np.asarray(pred, bool), np.asarray(label, bool)
    tp = np.count_nonzero(pred & label)
    p = tp / np.count_nonzero(pred) if pred.any() else 0.0
    r = tp / np.count_nonzero(label) if label.any() else 0.0
    return float(p), float(r)


def ranked_labels(scores: np.ndarray, label: np.ndarray) -> np.ndarray:
    """``label`` (N bool) in the order of ``scores`` (N), best first; ties keep the input order."""
    return np.asarray(label, bool)[np.argsort(-np.asarray(scores, np.float64), kind="stable")]


def average_precision(scores: np.ndarray, label: np.ndarray) -> float:
    """Average precision of ranking ``scores`` (N, higher first) for ``label`` (N bool): the
    mean of the precision at each true match's rank; 0 for a pair without one. Ties keep the
    input order (a stable sort), so the number does not depend on the platform's sort."""
    hits = ranked_labels(scores, label)
    if not hits.any():
        return 0.0
    ranks = np.flatnonzero(hits) + 1
    return float(np.mean(np.arange(1, len(ranks) + 1) / ranks))


def precision_at(scores: np.ndarray, label: np.ndarray, k: int) -> float:
    """The share of true matches among the ``k`` best-scored (all N when fewer; 0 when N = 0),
    ties in input order."""
    hits = ranked_labels(scores, label)
    return float(hits[:k].mean()) if len(hits) else 0.0


def precision_recall_f(precisions: Sequence[float], recalls: Sequence[float]) -> tuple[float, float, float]:
    """The paper's P / R / F: P and R averaged over pairs, F of the averages."""
    if len(precisions) == 0:
        return 0.0, 0.0, 0.0
    p, r = float(np.mean(precisions)), float(np.mean(recalls))
    f = 2 * p * r / (p + r) if p + r > 0 else 0.0
    return p, r, f


def pose_errors(rot_err: Sequence[float], trans_err: Sequence[float]) -> np.ndarray:
    """Pose error per pair: the max of rotation and translation errors (degrees)."""
    return np.maximum(np.asarray(rot_err, float), np.asarray(trans_err, float))


def accuracy(errors: Sequence[float], tau: float) -> float:
    """Fraction of pairs with pose error below ``tau`` degrees."""
    e = np.asarray(errors, float)
    return float(np.mean(e < tau)) if len(e) else 0.0


def map_at(errors: Sequence[float], tau: int) -> float:
    """The paper's mAP@tau: mean of acc(5), acc(10), ... up to tau (steps of 5 deg)."""
    taus = np.arange(5, tau + 1, 5)
    return float(np.mean([accuracy(errors, t) for t in taus]))


def pose_auc(errors: Sequence[float], tau: float) -> float:
    """Area under the cumulative pose-error curve up to ``tau``, normalised to [0, 1]
    (the continuous AUC that SuperGlue and LightGlue report)."""
    e = np.sort(np.asarray(errors, float))
    n = len(e)
    if n == 0:
        return 0.0
    recall = np.arange(1, n + 1) / n
    e = np.concatenate([[0.0], e])
    recall = np.concatenate([[0.0], recall])
    last = np.searchsorted(e, tau)
    x = np.concatenate([e[:last], [tau]])
    y = np.concatenate([recall[:last], [recall[last - 1]]])
    return float(np.trapezoid(y, x) / tau) if hasattr(np, "trapezoid") else float(np.trapz(y, x) / tau)


def pose_summary(rot_err: Sequence[float], trans_err: Sequence[float]) -> dict:
    """mAP@5/10/20, AUC@5/10/20 (percent), medians and failure rate."""
    err = pose_errors(rot_err, trans_err)
    out = {f"mAP@{t}": 100 * map_at(err, t) for t in (5, 10, 20)}
    out.update({f"AUC@{t}": 100 * pose_auc(err, t) for t in (5, 10, 20)})
    out["median_rot_deg"] = float(np.median(rot_err)) if len(err) else float("nan")
    out["median_trans_deg"] = float(np.median(trans_err)) if len(err) else float("nan")
    out["pairs"] = int(len(err))
    return out
