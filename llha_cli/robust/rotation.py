"""A pure rotation: the fallback when no essential matrix fits (no baseline)."""

from __future__ import annotations

import numpy as np

from ..geometry import (
    essential_from_pose,
    mean_focal,
)
from .registry import PoseEstimate, enough_distinct_points, register_estimator

PURE_ROTATION_ITERATIONS = 200


def rotation_from_rays(p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """The rotation R minimising ``sum |d2 - R d1|^2`` over unit rays of normalised points
    ``p1``, ``p2`` (N x 2): orthogonal Procrustes (Kabsch), det(R) = +1."""
    d1 = np.c_[p1, np.ones(len(p1))]
    d2 = np.c_[p2, np.ones(len(p2))]
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    d2 /= np.linalg.norm(d2, axis=1, keepdims=True)
    U, _, Vt = np.linalg.svd(d2.T @ d1)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ S @ Vt


@register_estimator("rotation")
def pure_rotation_estimator(
    corr, K1, K2, threshold_px, seed=0, scores=None, E_net=None, max_iterations=None, refine_scale_px=None
):
    """A pure rotation (no baseline): R by RANSAC over 2-point Procrustes samples, refit on
    the inliers (angular error under ``threshold_px / focal``). The fallback when no
    essential matrix fits, as for two photos from one viewpoint: ``t`` is undetermined and
    set to the optical axis, and E = [t]x R is reported only to keep the document's shape."""
    if not enough_distinct_points(corr, 5):  # coincident points fit any rotation
        return None
    p1, p2 = corr[:, :2], corr[:, 2:]
    d1 = np.c_[p1, np.ones(len(p1))]
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    d2 = np.c_[p2, np.ones(len(p2))]
    d2 /= np.linalg.norm(d2, axis=1, keepdims=True)
    tol = float(threshold_px) / mean_focal(K1, K2)
    rng = np.random.default_rng(seed)
    best = np.zeros(len(corr), bool)
    for _ in range(PURE_ROTATION_ITERATIONS):
        i = rng.choice(len(corr), 2, replace=False)
        R = rotation_from_rays(p1[i], p2[i])
        inl = np.linalg.norm(d2 - d1 @ R.T, axis=1) < tol
        if inl.sum() > best.sum():
            best = inl
    if best.sum() < 5:
        return None
    R = rotation_from_rays(p1[best], p2[best])
    inliers = np.linalg.norm(d2 - d1 @ R.T, axis=1) < tol
    t = np.array([0.0, 0.0, 1.0])
    return PoseEstimate(essential_from_pose(R, t), R, t, inliers)
