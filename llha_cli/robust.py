"""Pose estimation from scored matches: the network's own E, and robust estimators.

Every estimator takes normalised points (N x 2 each) and returns a :class:`PoseEstimate`
or None on failure (too few points, degenerate sample, no solution). OpenCV's
``findEssentialMat`` may raise ``cv2.error`` on degenerate input and may return several
stacked 3 x 3 solutions; both are handled here.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .geometry import pose_from_essential, weighted_eight_point_normalized

ROBUST_METHODS = ("auto", "none", "ransac", "magsac", "poselib")


@dataclass
class PoseEstimate:
    """``E``, ``R`` (3 x 3), ``t`` (3, unit) and ``inliers`` (N bool over the input points)."""

    E: np.ndarray
    R: np.ndarray
    t: np.ndarray
    inliers: np.ndarray


def poselib_available() -> bool:
    try:
        import poselib  # noqa: F401
    except ImportError:
        return False
    return True


def resolve_robust(method: str) -> str:
    """``auto`` is PoseLib when the optional extra is installed (the most accurate mode
    measured on real pairs, see README), else OpenCV USAC_MAGSAC."""
    if method == "auto":
        return "poselib" if poselib_available() else "magsac"
    return method


def enough_distinct_points(pts1: np.ndarray, pts2: np.ndarray, minimum: int = 5) -> bool:
    """At least ``minimum`` distinct correspondences: fewer cannot fix a relative pose,
    and OpenCV returns a meaningless E for coincident points instead of failing."""
    if len(pts1) < minimum:
        return False
    pairs = np.round(np.concatenate([np.asarray(pts1).reshape(-1, 2), np.asarray(pts2).reshape(-1, 2)], 1), 9)
    return len(np.unique(pairs, axis=0)) >= minimum


def pose_from_network(corr: np.ndarray, logits: np.ndarray, E: np.ndarray | None = None, top_fraction: float = 0.1,
                      refit: bool = False) -> PoseEstimate | None:
    """The spec's "without RANSAC" pose: the network's E, decomposed by the cheirality
    test on the top ``top_fraction`` of matches by logit (at least 8).

    ``refit=True`` re-estimates E first with a conditioned float64 weighted eight-point
    on ``relu(tanh(logits))`` (with the essential-manifold projection)."""
    n = len(corr)
    if n < 5:
        return None
    k = max(int(np.ceil(top_fraction * n)), min(8, n))
    top = np.argsort(-logits, kind="stable")[:k]
    if refit or E is None:
        E = weighted_eight_point_normalized(corr, np.maximum(np.tanh(logits), 0))
        if E is None:
            return None
    res = pose_from_essential(E, corr[top, :2], corr[top, 2:4])
    if res is None:
        return None
    E, R, t, _ = res
    inliers = np.zeros(n, bool)
    inliers[top] = True
    return PoseEstimate(E, R, t, inliers)


def opencv_essential(pts1: np.ndarray, pts2: np.ndarray, method: str = "ransac", threshold: float = 1e-3,
                     prob: float = 0.999, max_iters: int = 1000, seed: int = 0) -> PoseEstimate | None:
    """OpenCV ``findEssentialMat`` (RANSAC or USAC_MAGSAC) on normalised points
    (threshold in normalised units), then the cheirality test on each stacked solution."""
    if not enough_distinct_points(pts1, pts2):
        return None
    flag = {"ransac": cv2.RANSAC, "magsac": cv2.USAC_MAGSAC}[method]
    p1 = np.ascontiguousarray(pts1, np.float64).reshape(-1, 2)
    p2 = np.ascontiguousarray(pts2, np.float64).reshape(-1, 2)
    cv2.setRNGSeed(seed)
    try:
        E, mask = cv2.findEssentialMat(p1, p2, np.eye(3), method=flag, prob=prob, threshold=threshold, maxIters=max_iters)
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


def poselib_essential(pts1: np.ndarray, pts2: np.ndarray, K1: np.ndarray, K2: np.ndarray,
                      threshold_px: float = 1.0, seed: int = 0, progressive: bool = False) -> PoseEstimate | None:
    """PoseLib LO-RANSAC on the relative pose (pixel threshold, calibrated cameras).
    ``progressive=True``: PROSAC sampling, the points must come best first."""
    import poselib

    from .geometry import denormalize_keypoints, essential_from_pose

    if not enough_distinct_points(pts1, pts2):
        return None
    kp1 = denormalize_keypoints(pts1, K1)
    kp2 = denormalize_keypoints(pts2, K2)

    def cam(K):
        return {"model": "PINHOLE", "width": int(2 * K[0, 2]), "height": int(2 * K[1, 2]),
                "params": [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])]}

    opts = {"max_epipolar_error": float(threshold_px), "seed": int(seed), "progressive_sampling": bool(progressive)}
    try:
        pose, info = poselib.estimate_relative_pose(kp1, kp2, cam(K1), cam(K2), opts)
    except Exception:  # poselib raises plain RuntimeError / ValueError on degenerate input
        return None
    inl = np.asarray(info.get("inliers", []), bool)
    if inl.size != len(pts1) or inl.sum() < 5:
        return None
    R = np.asarray(pose.R)
    t = np.asarray(pose.t).reshape(3)
    n = np.linalg.norm(t)
    if not np.isfinite(n) or n == 0:
        return None
    t = t / n
    return PoseEstimate(essential_from_pose(R, t), R, t, inl)


def robust_pose(method: str, pts1: np.ndarray, pts2: np.ndarray, K1: np.ndarray, K2: np.ndarray,
                threshold_px: float = 1.0, seed: int = 0, scores: np.ndarray | None = None) -> PoseEstimate | None:
    """Dispatch a robust estimator by name. Thresholds are pixels, converted to
    normalised units with the mean focal length for the OpenCV methods. With
    ``scores`` (higher = more likely an inlier), PoseLib samples best-first (PROSAC)."""
    if method == "poselib":
        if not poselib_available():
            raise RuntimeError("robust method 'poselib' needs the optional extra: pip install 'llha[poselib]'")
        if scores is None:
            return poselib_essential(pts1, pts2, K1, K2, threshold_px, seed)
        order = np.argsort(-np.asarray(scores), kind="stable")
        est = poselib_essential(pts1[order], pts2[order], K1, K2, threshold_px, seed, progressive=True)
        if est is not None:
            inl = np.zeros(len(order), bool)
            inl[order] = est.inliers
            est.inliers = inl
        return est
    if method in ("ransac", "magsac"):
        f = np.mean([K1[0, 0], K1[1, 1], K2[0, 0], K2[1, 1]])
        return opencv_essential(pts1, pts2, method, threshold_px / f, seed=seed)
    raise ValueError(f"unknown robust method {method!r} (choose from {', '.join(ROBUST_METHODS)})")
