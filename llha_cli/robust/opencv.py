"""OpenCV's RANSAC and USAC_MAGSAC essential-matrix estimators."""

from __future__ import annotations

import cv2
import numpy as np

from ..geometry import (
    mean_focal,
    pose_from_essential,
)
from .registry import PoseEstimate, enough_distinct_points, register_estimator


def opencv_essential(
    corr: np.ndarray,
    K1: np.ndarray,
    K2: np.ndarray,
    method: str = "ransac",
    threshold_px: float = 1.0,
    seed: int = 0,
    prob: float = 0.999,
    max_iters: int = 1000,
) -> PoseEstimate | None:
    """OpenCV ``findEssentialMat`` (``ransac`` or ``magsac``: USAC_MAGSAC) on normalised
    matches, the pixel threshold converted with the mean focal length, then the
    cheirality test on each stacked solution."""
    if not enough_distinct_points(corr):
        return None
    flag = {"ransac": cv2.RANSAC, "magsac": cv2.USAC_MAGSAC}[method]
    p1 = np.ascontiguousarray(corr[:, :2], np.float64)
    p2 = np.ascontiguousarray(corr[:, 2:4], np.float64)
    cv2.setRNGSeed(seed)
    try:
        E, mask = cv2.findEssentialMat(
            p1, p2, np.eye(3), method=flag, prob=prob, threshold=threshold_px / mean_focal(K1, K2), maxIters=max_iters
        )
    except cv2.error:
        return None
    if E is None or mask is None:
        return None
    mask = mask.ravel().astype(bool)
    res = pose_from_essential(E, p1[mask], p2[mask]) if mask.sum() >= 5 else None
    if res is None:
        return None
    E, R, t, _ = res
    return PoseEstimate(E, R, t, mask)


@register_estimator("ransac")
def _ransac_estimator(
    corr, K1, K2, threshold_px, seed=0, scores=None, E_net=None, max_iterations=None, refine_scale_px=None
):
    """OpenCV RANSAC (uniform sampling; ``scores`` unused)."""
    return opencv_essential(corr, K1, K2, "ransac", threshold_px, seed, max_iters=_iterations(max_iterations))


@register_estimator("magsac")
def _magsac_estimator(
    corr, K1, K2, threshold_px, seed=0, scores=None, E_net=None, max_iterations=None, refine_scale_px=None
):
    """OpenCV USAC_MAGSAC (``scores`` unused)."""
    return opencv_essential(corr, K1, K2, "magsac", threshold_px, seed, max_iters=_iterations(max_iterations))


def _iterations(max_iterations: int | None) -> int:
    """OpenCV's iteration cap: its own 1000 unless one is given."""
    return 1000 if max_iterations is None else int(max_iterations)
