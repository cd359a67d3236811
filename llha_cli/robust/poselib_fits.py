"""PoseLib's estimators: the calibrated relative pose (LO-RANSAC, PROSAC by score) and
the uncalibrated fits (one shared unknown focal length; F, then E with the prior K)."""

from __future__ import annotations

import numpy as np

from ..geometry import (
    denormalize_keypoints,
    essential_from_pose,
    normalize_keypoints,
    pose_from_essential,
)
from .registry import PoseEstimate, enough_distinct_points, register_estimator


def poselib_camera(K: np.ndarray) -> dict:
    return {
        "model": "PINHOLE",
        "width": int(2 * K[0, 2]),
        "height": int(2 * K[1, 2]),
        "params": [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])],
    }


def poselib_essential(
    corr: np.ndarray,
    K1: np.ndarray,
    K2: np.ndarray,
    threshold_px: float = 1.0,
    seed: int = 0,
    progressive: bool = False,
    options: dict | None = None,
    refine_scale_px: float | None = None,
) -> PoseEstimate | None:
    """PoseLib LO-RANSAC on the relative pose (calibrated cameras, pixel threshold).
    ``progressive=True``: PROSAC sampling, the matches must come best first; ``options``:
    more PoseLib RANSAC options (``min_iterations``, ``success_prob``...); ``refine_scale_px``:
    the Cauchy loss scale (pixels) of PoseLib's final refinement on the inliers (None: PoseLib's
    own, half the threshold)."""
    import poselib

    if not enough_distinct_points(corr):
        return None
    kp1 = denormalize_keypoints(corr[:, :2], K1)
    kp2 = denormalize_keypoints(corr[:, 2:4], K2)
    opts = {**_ransac_options(threshold_px, seed, progressive), **(options or {})}
    bundle = {} if refine_scale_px is None else {"loss_scale": float(refine_scale_px)}
    try:
        pose, info = poselib.estimate_relative_pose(kp1, kp2, poselib_camera(K1), poselib_camera(K2), opts, bundle)
    except Exception:  # poselib raises plain RuntimeError / ValueError on degenerate input
        return None
    inl = np.asarray(info.get("inliers", []), bool)
    if inl.size != len(corr) or inl.sum() < 5:
        return None
    R = np.asarray(pose.R)
    t = np.asarray(pose.t).reshape(3)
    n = np.linalg.norm(t)
    if not np.isfinite(n) or n == 0:
        return None
    t = t / n
    return PoseEstimate(essential_from_pose(R, t), R, t, inl)


# PoseLib's RANSAC options when it samples the network-kept matches best first, chosen by
# benchmarks/bench_postprocess.py (3 seeds, 684 development pairs; poselib_iterations.txt):
# PoseLib's defaults (at least 1,000, at most 100,000 iterations) gave AUC@10 60.23 and
# a pose stage of 54 / 119 ms (median / mean); 100 to 20,000 give 59.93 and 11.6 / 30.6 ms,
# against 32.5 / 62.4 ms for PoseLib on ratio-test matches (59.11). The clean, best-first
# kept set needs few iterations; the cap bounds the hard pairs' tail.
PROSAC_OPTIONS: dict = {"min_iterations": 100, "max_iterations": 20000}


POSELIB_ITERATIONS: dict = {"min_iterations": 1000, "max_iterations": 100000}  # PoseLib's own defaults


def capped_iterations(options: dict, max_iterations: int | None) -> dict:
    """``options`` (min / max iterations) with the cap replaced by ``max_iterations`` when
    given, the minimum lowered to it where it was above."""
    if max_iterations is None:
        return dict(options)
    n = int(max_iterations)
    return {"min_iterations": min(options["min_iterations"], n), "max_iterations": n}


def prosac_options(max_iterations: int | None = None) -> dict:
    """:data:`PROSAC_OPTIONS`, the iteration cap replaced by ``max_iterations`` when given."""
    return capped_iterations(PROSAC_OPTIONS, max_iterations)


@register_estimator("poselib")
def _poselib_estimator(
    corr, K1, K2, threshold_px, seed=0, scores=None, E_net=None, max_iterations=None, refine_scale_px=None
):
    """PoseLib LO-RANSAC; with ``scores``, PROSAC: the matches are sampled best first
    (inliers are reported in the caller's order)."""
    if scores is None:
        cap = None if max_iterations is None else capped_iterations(POSELIB_ITERATIONS, max_iterations)
        return poselib_essential(corr, K1, K2, threshold_px, seed, options=cap, refine_scale_px=refine_scale_px)
    return poselib_prosac(corr, K1, K2, threshold_px, seed, scores, prosac_options(max_iterations), refine_scale_px)


def poselib_prosac(
    corr: np.ndarray,
    K1: np.ndarray,
    K2: np.ndarray,
    threshold_px: float,
    seed: int,
    scores: np.ndarray,
    options: dict | None = None,
    refine_scale_px: float | None = None,
) -> PoseEstimate | None:
    """PoseLib with PROSAC sampling, best ``scores`` first; inliers in the caller's order."""
    order = _prosac_order(scores, len(corr))
    est = poselib_essential(corr[order], K1, K2, threshold_px, seed, progressive=True, options=options,
                            refine_scale_px=refine_scale_px)  # fmt: skip
    if est is not None:
        est.inliers = _in_caller_order(order, est.inliers)
    return est


# -- pairs without intrinsics ------------------------------------------------------------
# Signature: (pts1_px N x 2, pts2_px N x 2, K1_prior, K2_prior, threshold_px, seed, scores)
# -> PoseEstimate | None, E relative to the prior K's (or to the estimated focal length).


def _prosac_order(scores: np.ndarray | None, n: int) -> np.ndarray:
    return np.arange(n) if scores is None else np.argsort(-np.asarray(scores), kind="stable")


def _in_caller_order(order: np.ndarray, inl_sorted: np.ndarray) -> np.ndarray:
    inl = np.zeros(len(order), bool)
    inl[order] = inl_sorted
    return inl


def _ransac_options(threshold_px: float, seed: int, progressive: bool) -> dict:
    """PoseLib's RANSAC options: the pixel threshold, the seed, PROSAC or not."""
    return {"max_epipolar_error": float(threshold_px), "seed": int(seed), "progressive_sampling": bool(progressive)}


def shared_focal_pose(pts1: np.ndarray, pts2: np.ndarray, K1: np.ndarray, K2: np.ndarray, threshold_px: float,
                      seed: int = 0, scores: np.ndarray | None = None,
                      max_iterations: int | None = None) -> PoseEstimate | None:  # fmt: skip
    """PoseLib's relative pose with one unknown focal length shared by both images
    (principal points from the prior K's); sets ``focal_px``. PROSAC order by ``scores``."""
    import poselib

    if len(pts1) < 7:
        return None
    order = _prosac_order(scores, len(pts1))
    x1 = np.asarray(pts1, np.float64)[order] - K1[:2, 2]
    x2 = np.asarray(pts2, np.float64)[order] - K2[:2, 2]
    try:
        pair, info = poselib.estimate_shared_focal_relative_pose(
            x1,
            x2,
            np.zeros(2),
            {**_ransac_options(threshold_px, seed, scores is not None), **prosac_options(max_iterations)},
            {},
        )
    except Exception:  # poselib raises plain RuntimeError / ValueError on degenerate input
        return None
    f = float(pair.camera1.focal())
    inl = np.asarray(info.get("inliers", []), bool)
    R, t = np.asarray(pair.pose.R), np.asarray(pair.pose.t).reshape(3)
    if inl.size != len(order) or inl.sum() < 7 or not (np.isfinite(f) and f > 0) or not np.linalg.norm(t) > 0:
        return None
    t = t / np.linalg.norm(t)
    return PoseEstimate(essential_from_pose(R, t), R, t, _in_caller_order(order, inl), f)


def fundamental_matrix(pts1: np.ndarray, pts2: np.ndarray, threshold_px: float, seed: int = 0,
                       scores: np.ndarray | None = None,
                       max_iterations: int | None = None) -> tuple[np.ndarray, np.ndarray] | None:  # fmt: skip
    """PoseLib's fundamental matrix of N pixel matches (no intrinsics used): ``(F, inliers)``,
    ``x2^T F x1 = 0``, F 3 x 3, inliers N bool in the caller's order; None below 8 inliers
    or on degenerate input. PROSAC order by ``scores``."""
    import poselib

    if len(pts1) < 8:
        return None
    order = _prosac_order(scores, len(pts1))
    x1, x2 = np.asarray(pts1, np.float64)[order], np.asarray(pts2, np.float64)[order]
    try:
        F, info = poselib.estimate_fundamental(
            x1, x2, {**_ransac_options(threshold_px, seed, scores is not None), **prosac_options(max_iterations)}, {}
        )
    except Exception:
        return None
    inl = np.asarray(info.get("inliers", []), bool)
    if inl.size != len(order) or inl.sum() < 8:
        return None
    return np.asarray(F, np.float64), _in_caller_order(order, inl)


def pose_from_fundamental(
    F: np.ndarray, pts1: np.ndarray, pts2: np.ndarray, K1: np.ndarray, K2: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """``(R, t)`` (t unit) of ``E = K2^T F K1`` by the cheirality test on the pixel matches
    ``pts1``, ``pts2`` (N x 2, F's inliers); None when no decomposition puts a point in front."""
    E = np.asarray(K2, np.float64).T @ np.asarray(F, np.float64) @ np.asarray(K1, np.float64)
    best = pose_from_essential(E, normalize_keypoints(pts1, K1), normalize_keypoints(pts2, K2))
    if best is None:
        return None
    _, R, t, _ = best
    return R, t / np.linalg.norm(t)


def fundamental_pose(pts1: np.ndarray, pts2: np.ndarray, K1: np.ndarray, K2: np.ndarray, threshold_px: float,
                     seed: int = 0, scores: np.ndarray | None = None,
                     max_iterations: int | None = None) -> PoseEstimate | None:  # fmt: skip
    """:func:`fundamental_matrix`, then :func:`pose_from_fundamental` with the prior K's."""
    fit = fundamental_matrix(pts1, pts2, threshold_px, seed, scores, max_iterations)
    if fit is None:
        return None
    F, inl = fit
    pose = pose_from_fundamental(F, np.asarray(pts1)[inl], np.asarray(pts2)[inl], K1, K2)
    if pose is None:
        return None
    R, t = pose
    return PoseEstimate(essential_from_pose(R, t), R, t, inl)


@register_estimator("shared-focal")
def _shared_focal_estimator(
    corr, K1, K2, threshold_px, seed=0, scores=None, E_net=None, max_iterations=None, refine_scale_px=None
):
    """:func:`shared_focal_pose` under the common signature: ``corr`` normalised with the
    prior ``K1`` / ``K2`` (their principal points are kept, the focal length is found)."""
    pts1, pts2 = denormalize_keypoints(corr[:, :2], K1), denormalize_keypoints(corr[:, 2:], K2)
    return shared_focal_pose(pts1, pts2, K1, K2, threshold_px, seed, scores, max_iterations)


@register_estimator("fundamental")
def _fundamental_estimator(
    corr, K1, K2, threshold_px, seed=0, scores=None, E_net=None, max_iterations=None, refine_scale_px=None
):
    """:func:`fundamental_pose` under the common signature (F on pixels, then E with K1 / K2)."""
    pts1, pts2 = denormalize_keypoints(corr[:, :2], K1), denormalize_keypoints(corr[:, 2:], K2)
    return fundamental_pose(pts1, pts2, K1, K2, threshold_px, seed, scores, max_iterations)
