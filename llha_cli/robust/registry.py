"""Pose estimation from scored matches: one estimator interface, one registry.

Every estimator is a function

    estimator(corr, K1, K2, threshold_px, seed=0, scores=None, E_net=None, max_iterations=None,
              refine_scale_px=None) -> PoseEstimate | None

over normalised correspondences ``corr`` (N x 4), the two 3 x 3 intrinsics, an inlier
threshold in **pixels**, a seed, and optionally the network's per-match ``scores``
(logits, higher = more likely an inlier), its own essential matrix ``E_net`` and a cap on
the RANSAC iterations (``max_iterations``; None: the estimator's own; unused without RANSAC and
by the pure-rotation fallback, which keeps its own bound) and the robust loss scale in pixels of
the final refinement on the inliers (``refine_scale_px``; None: the estimator's own; used by
PoseLib's calibrated fit, whose own is half the threshold). It returns
None on failure (too few points, degenerate sample, no solution). Estimators are found by
name in :data:`ESTIMATORS` (:func:`estimate_pose` looks them up).

OpenCV's ``findEssentialMat`` may raise ``cv2.error`` on degenerate input and may return
several stacked 3 x 3 solutions; both are handled here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..defaults import ROBUST_METHODS

NO_RANSAC_ESTIMATORS = ("ranked", "network")  # deterministic, from the network's scores on every match


@dataclass
class PoseEstimate:
    """``E``, ``R`` (3 x 3), ``t`` (3, unit) and ``inliers`` (N bool over the input matches)."""

    E: np.ndarray
    R: np.ndarray
    t: np.ndarray
    inliers: np.ndarray
    focal_px: float | None = None  # set by the estimators that find the focal length


Estimator = Callable[..., "PoseEstimate | None"]
ESTIMATORS: dict[str, Estimator] = {}


def register_estimator(name: str) -> Callable[[Estimator], Estimator]:
    def add(fn: Estimator) -> Estimator:
        ESTIMATORS[name] = fn
        return fn

    return add


def poselib_available() -> bool:
    try:
        import poselib  # noqa: F401
    except ImportError:
        return False
    return True


def needs_poselib(name: str) -> bool:
    return name in ("poselib", "refine")


def resolve_robust(method: str) -> str:
    """A ``--robust`` choice to an estimator name: ``auto`` is PoseLib when the optional
    extra is installed (the most accurate mode measured on real pairs, see README), else
    OpenCV USAC_MAGSAC; ``none`` is the deterministic no-RANSAC pose (``ranked``, the most
    accurate one measured); ``network`` is the spec's: the network's own weighted-eight-point E."""
    if method not in ROBUST_METHODS:
        raise ValueError(f"unknown robust method {method!r} (choose from {', '.join(ROBUST_METHODS)})")
    if method == "auto":
        return "poselib" if poselib_available() else "magsac"
    return "ranked" if method == "none" else method


def estimate_pose(
    name: str,
    corr: np.ndarray,
    K1: np.ndarray,
    K2: np.ndarray,
    threshold_px: float = 1.0,
    seed: int = 0,
    scores: np.ndarray | None = None,
    E_net: np.ndarray | None = None,
    max_iterations: int | None = None,
    refine_scale_px: float | None = None,
) -> PoseEstimate | None:
    """Run the estimator registered as ``name`` (see the module docstring)."""
    if name not in ESTIMATORS:
        raise ValueError(f"unknown estimator {name!r} (choose from {', '.join(ESTIMATORS)})")
    if needs_poselib(name) and not poselib_available():
        raise RuntimeError(f"estimator {name!r} needs PoseLib, which is not installed: pip install poselib")
    corr = np.asarray(corr, np.float64).reshape(-1, 4)
    return ESTIMATORS[name](
        corr,
        np.asarray(K1, float),
        np.asarray(K2, float),
        float(threshold_px),
        seed=int(seed),
        scores=scores,
        E_net=E_net,
        max_iterations=max_iterations,
        refine_scale_px=None if refine_scale_px is None else float(refine_scale_px),
    )


def enough_distinct_points(corr: np.ndarray, minimum: int = 5) -> bool:
    """At least ``minimum`` distinct correspondences (N x 4): fewer cannot fix a relative
    pose, and OpenCV returns a meaningless E for coincident points instead of failing."""
    if len(corr) < minimum:
        return False
    rows = np.round(np.asarray(corr, np.float64).reshape(-1, 4), 9)
    rows = rows[np.lexsort(rows.T[::-1])]
    # distinct rows counted on the sorted rows: np.unique(axis=0) would import numpy.ma (12 ms a process)
    return 1 + int(np.count_nonzero(np.any(rows[1:] != rows[:-1], axis=1))) >= minimum
