"""Pose estimation from scored matches: one estimator interface, one registry.

Every estimator is a function

    estimator(corr, K1, K2, threshold_px, seed=0, scores=None, E_net=None) -> PoseEstimate | None

over normalised correspondences ``corr`` (N x 4), the two 3 x 3 intrinsics, an inlier
threshold in **pixels**, a seed, and optionally the network's per-match ``scores``
(logits, higher = more likely an inlier) and its own essential matrix ``E_net``. It returns
None on failure (too few points, degenerate sample, no solution). Estimators are found by
name in :data:`ESTIMATORS` (:func:`estimate_pose` looks them up).

OpenCV's ``findEssentialMat`` may raise ``cv2.error`` on degenerate input and may return
several stacked 3 x 3 solutions; both are handled here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from .defaults import ROBUST_METHODS
from .geometry import (
    denormalize_keypoints,
    essential_from_pose,
    mean_focal,
    normalize_keypoints,
    pose_from_essential,
    sampson_distance,
    weighted_eight_point_normalized,
)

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
    )


def enough_distinct_points(corr: np.ndarray, minimum: int = 5) -> bool:
    """At least ``minimum`` distinct correspondences (N x 4): fewer cannot fix a relative
    pose, and OpenCV returns a meaningless E for coincident points instead of failing."""
    if len(corr) < minimum:
        return False
    return len(np.unique(np.round(np.asarray(corr).reshape(-1, 4), 9), axis=0)) >= minimum


def _top_by_score(scores: np.ndarray, fraction: float, minimum: int = 8) -> np.ndarray:
    """Indices of the best ``fraction`` of matches by score (at least ``minimum``)."""
    n = len(scores)
    k = max(int(np.ceil(fraction * n)), min(minimum, n))
    return np.argsort(-np.asarray(scores), kind="stable")[:k]


def _network_weights(logits: np.ndarray) -> np.ndarray:
    """The spec's per-match weights ``relu(tanh(logit))``."""
    return np.maximum(np.tanh(np.asarray(logits, np.float64)), 0)


# ------------------------------------------------------- no RANSAC (network) ---


def pose_from_network(
    corr: np.ndarray, logits: np.ndarray, E: np.ndarray | None = None, top_fraction: float = 0.1, refit: bool = False
) -> PoseEstimate | None:
    """The spec's "without RANSAC" pose: the network's E, decomposed by the cheirality
    test on the top ``top_fraction`` of matches by logit (at least 8).

    ``refit=True`` (or no ``E``) re-estimates E first with a conditioned float64 weighted
    eight-point on ``relu(tanh(logits))`` (with the essential-manifold projection)."""
    n = len(corr)
    if n < 5:
        return None
    top = _top_by_score(logits, top_fraction)
    if refit or E is None:
        E = weighted_eight_point_normalized(corr, _network_weights(logits))
        if E is None:
            return None
    res = pose_from_essential(E, corr[top, :2], corr[top, 2:4])
    if res is None:
        return None
    E, R, t, _ = res
    inliers = np.zeros(n, bool)
    inliers[top] = True
    return PoseEstimate(E, R, t, inliers)


def irls_essential(
    corr: np.ndarray,
    weights: np.ndarray,
    focal_px: float,
    sigma_px: float = 2.0,
    iterations: int = 40,
    start_factor: float = 16.0,
) -> np.ndarray | None:
    """Deterministic robust refit of E from the network's weights, no random sampling:
    iteratively reweighted least squares with Cauchy weights on the Sampson error,
    ``w_i = w_net_i / (1 + (r_i / sigma)^2)``, sigma shrinking geometrically from
    ``start_factor * sigma_px`` to ``sigma_px`` (pixels, via ``focal_px``).

    ``corr``: N x 4 normalised, ``weights``: N (>= 0) -> E 3 x 3 or None."""
    w0 = np.clip(np.asarray(weights, np.float64), 0, None)
    E = weighted_eight_point_normalized(corr, w0)
    if E is None:
        return None
    for sigma in np.geomspace(start_factor * sigma_px, sigma_px, iterations) / focal_px:
        r = sampson_distance(corr[:, :2], corr[:, 2:4], E)
        E_new = weighted_eight_point_normalized(corr, w0 / (1.0 + (r / sigma) ** 2))
        if E_new is None:
            break
        E = E_new
    return E


def _sampson_px(corr: np.ndarray, E: np.ndarray, focal: float) -> np.ndarray:
    """Sampson distance of normalised matches under E, scaled to pixels by one focal."""
    return focal * sampson_distance(corr[:, :2], corr[:, 2:4], E)


def pose_from_network_irls(
    corr: np.ndarray, logits: np.ndarray, K1: np.ndarray, K2: np.ndarray, sigma_px: float = 2.0
) -> PoseEstimate | None:
    """No-RANSAC pose: :func:`irls_essential` on ``relu(tanh(logits))``, then the
    cheirality test on the matches within ``sigma_px`` (or the top 10% by logit)."""
    focal = mean_focal(K1, K2)
    w = _network_weights(logits)
    E = irls_essential(corr, w, focal, sigma_px)
    if E is None:
        return None
    inl = (_sampson_px(corr, E, focal) < sigma_px) & (w > 0)
    if inl.sum() < 8:
        inl = np.zeros(len(corr), bool)
        inl[_top_by_score(logits, 0.1)] = True
    res = pose_from_essential(E, corr[inl, :2], corr[inl, 2:4])
    if res is None:
        return None
    E, R, t, _ = res
    return PoseEstimate(E, R, t, inl)


def pose_from_network_refined(
    corr: np.ndarray, logits: np.ndarray, K1: np.ndarray, K2: np.ndarray, sigma_px: float = 2.0
) -> PoseEstimate | None:
    """No-RANSAC pose, deterministic: :func:`pose_from_network_irls`, then PoseLib's
    non-linear relative-pose refinement (Cauchy loss of scale ``sigma_px`` on the Sampson
    error) over the matches the network keeps (logit > 0). Needs the poselib extra."""
    est = pose_from_network_irls(corr, logits, K1, K2, sigma_px)
    if est is None:
        return None
    return _poselib_refine(corr, logits > 0, K1, K2, est, sigma_px)


RANKED_TOP_K = (8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256)


def pose_from_network_ranked(
    corr: np.ndarray,
    logits: np.ndarray,
    K1: np.ndarray,
    K2: np.ndarray,
    sigma_px: float = 2.0,
    top_k: tuple[int, ...] = RANKED_TOP_K,
    refine: bool = True,
) -> PoseEstimate | None:
    """No-RANSAC pose, deterministic: several starts, no random sampling. For each ``k``
    of ``top_k``, the weighted eight-point on the ``k`` best matches by logit, then a few
    refits on its inliers (network-weighted matches within a threshold shrinking to
    ``sigma_px``) and, with the poselib extra, PoseLib's refinement of it; the start with
    the lowest truncated (MSAC) cost over the network-weighted matches wins, then the
    cheirality test and (``refine``, with the poselib extra) PoseLib's Cauchy
    refinement. A network whose best-ranked matches are
    right but whose weights still admit many outliers gets a usable pose this way where
    one global weighted fit (:func:`pose_from_network_irls`) does not."""
    focal = mean_focal(K1, K2)
    w = _network_weights(logits)
    order = np.argsort(-np.asarray(logits), kind="stable")
    n_weighted = int(np.count_nonzero(w > 0))
    best_E, best_cost = None, np.inf
    for k in sorted({min(k, n_weighted) for k in top_k}):
        if k < 8:
            continue
        start = np.zeros(len(corr))
        start[order[:k]] = np.maximum(w[order[:k]], 1e-6)
        E = weighted_eight_point_normalized(corr, start)
        for thr in np.geomspace(4 * sigma_px, sigma_px, 4):
            if E is None:
                break
            inl = (_sampson_px(corr, E, focal) < thr) & (w > 0)
            E_new = weighted_eight_point_normalized(corr, w * inl) if inl.sum() >= 8 else None
            if E_new is None:
                break
            E = E_new
        if E is None:
            continue
        if poselib_available():
            res = pose_from_essential(E, corr[inl, :2], corr[inl, 2:4]) if inl.sum() >= 8 else None
            if res is not None:
                E = _poselib_refine(corr, inl, K1, K2, PoseEstimate(*res[:3], inl), sigma_px).E
        r_px = _sampson_px(corr, E, focal)
        cost = float(np.sum(w * np.minimum(r_px, sigma_px) ** 2))
        if cost < best_cost:
            best_E, best_cost = E, cost
    if best_E is None:
        return pose_from_network_irls(corr, logits, K1, K2, sigma_px)
    inl = (_sampson_px(corr, best_E, focal) < sigma_px) & (w > 0)
    if inl.sum() < 8:
        inl = np.zeros(len(corr), bool)
        inl[order[:8]] = True
    res = pose_from_essential(best_E, corr[inl, :2], corr[inl, 2:4])
    if res is None:
        return None
    E, R, t, _ = res
    est = PoseEstimate(E, R, t, inl)
    if refine and poselib_available():
        est = _poselib_refine(corr, inl, K1, K2, est, sigma_px)
    return est


def _poselib_refine(
    corr: np.ndarray, keep: np.ndarray, K1: np.ndarray, K2: np.ndarray, est: PoseEstimate, sigma_px: float
) -> PoseEstimate:
    """PoseLib's Cauchy (scale ``sigma_px``) relative-pose refinement of ``est`` on the
    ``keep`` matches; ``est`` itself when that fails."""
    import poselib

    if keep.sum() < 8:
        return est
    kp1 = denormalize_keypoints(corr[keep, :2], K1)
    kp2 = denormalize_keypoints(corr[keep, 2:4], K2)
    init = poselib.CameraPose()
    init.R, init.t = est.R, est.t
    opts = {"loss_type": "CAUCHY", "loss_scale": float(sigma_px), "max_iterations": 100}
    try:
        pose, _ = poselib.refine_relative_pose(kp1, kp2, init, _poselib_camera(K1), _poselib_camera(K2), opts)
    except Exception:  # degenerate input: keep the unrefined pose
        return est
    R, t = np.asarray(pose.R), np.asarray(pose.t).reshape(3)
    n = np.linalg.norm(t)
    if not (np.all(np.isfinite(R)) and np.isfinite(n) and n > 0):
        return est
    t = t / n
    E = essential_from_pose(R, t)
    return PoseEstimate(E, R, t, keep & (_sampson_px(corr, E, mean_focal(K1, K2)) < sigma_px))


def _register_network_estimator(name: str, pose: Callable[..., PoseEstimate | None]) -> None:
    """Register ``pose(corr, logits, K1, K2, threshold_px, E_net)`` under the common
    estimator signature; these estimators need the network's scores."""

    def estimator(corr, K1, K2, threshold_px, seed=0, scores=None, E_net=None):
        if scores is None:
            raise ValueError(f"the {name} estimator needs the network's scores")
        return pose(corr, scores, K1, K2, threshold_px, E_net)

    register_estimator(name)(estimator)


# No RANSAC, deterministic. network: the spec's weighted-eight-point E (threshold unused);
# irls / refine / ranked: Cauchy or truncation scale = the threshold in pixels.
_register_network_estimator("network", lambda c, s, K1, K2, px, E: pose_from_network(c, s, E))
_register_network_estimator("irls", lambda c, s, K1, K2, px, E: pose_from_network_irls(c, s, K1, K2, px))
_register_network_estimator("refine", lambda c, s, K1, K2, px, E: pose_from_network_refined(c, s, K1, K2, px))
_register_network_estimator("ranked", lambda c, s, K1, K2, px, E: pose_from_network_ranked(c, s, K1, K2, px))


# ------------------------------------------------------------------ RANSAC ---


def _poselib_camera(K: np.ndarray) -> dict:
    return {
        "model": "PINHOLE",
        "width": int(2 * K[0, 2]),
        "height": int(2 * K[1, 2]),
        "params": [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])],
    }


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
def _ransac_estimator(corr, K1, K2, threshold_px, seed=0, scores=None, E_net=None):
    """OpenCV RANSAC (uniform sampling; ``scores`` unused)."""
    return opencv_essential(corr, K1, K2, "ransac", threshold_px, seed)


@register_estimator("magsac")
def _magsac_estimator(corr, K1, K2, threshold_px, seed=0, scores=None, E_net=None):
    """OpenCV USAC_MAGSAC (``scores`` unused)."""
    return opencv_essential(corr, K1, K2, "magsac", threshold_px, seed)


def poselib_essential(
    corr: np.ndarray,
    K1: np.ndarray,
    K2: np.ndarray,
    threshold_px: float = 1.0,
    seed: int = 0,
    progressive: bool = False,
    options: dict | None = None,
) -> PoseEstimate | None:
    """PoseLib LO-RANSAC on the relative pose (calibrated cameras, pixel threshold).
    ``progressive=True``: PROSAC sampling, the matches must come best first; ``options``:
    more PoseLib RANSAC options (``min_iterations``, ``success_prob``...)."""
    import poselib

    if not enough_distinct_points(corr):
        return None
    kp1 = denormalize_keypoints(corr[:, :2], K1)
    kp2 = denormalize_keypoints(corr[:, 2:4], K2)
    opts = {**_ransac_options(threshold_px, seed, progressive), **(options or {})}
    try:
        pose, info = poselib.estimate_relative_pose(kp1, kp2, _poselib_camera(K1), _poselib_camera(K2), opts)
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


@register_estimator("poselib")
def _poselib_estimator(corr, K1, K2, threshold_px, seed=0, scores=None, E_net=None):
    """PoseLib LO-RANSAC; with ``scores``, PROSAC: the matches are sampled best first
    (inliers are reported in the caller's order)."""
    if scores is None:
        return poselib_essential(corr, K1, K2, threshold_px, seed)
    return poselib_prosac(corr, K1, K2, threshold_px, seed, scores, PROSAC_OPTIONS)


def poselib_prosac(
    corr: np.ndarray,
    K1: np.ndarray,
    K2: np.ndarray,
    threshold_px: float,
    seed: int,
    scores: np.ndarray,
    options: dict | None = None,
) -> PoseEstimate | None:
    """PoseLib with PROSAC sampling, best ``scores`` first; inliers in the caller's order."""
    order = _prosac_order(scores, len(corr))
    est = poselib_essential(corr[order], K1, K2, threshold_px, seed, progressive=True, options=options)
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


def shared_focal_pose(
    pts1: np.ndarray,
    pts2: np.ndarray,
    K1: np.ndarray,
    K2: np.ndarray,
    threshold_px: float,
    seed: int = 0,
    scores: np.ndarray | None = None,
) -> PoseEstimate | None:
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
            x1, x2, np.zeros(2), {**_ransac_options(threshold_px, seed, scores is not None), **PROSAC_OPTIONS}, {}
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


def fundamental_pose(
    pts1: np.ndarray,
    pts2: np.ndarray,
    K1: np.ndarray,
    K2: np.ndarray,
    threshold_px: float,
    seed: int = 0,
    scores: np.ndarray | None = None,
) -> PoseEstimate | None:
    """PoseLib's fundamental matrix (no intrinsics used), then ``E = K2^T F K1`` with the
    prior K's and the cheirality test for R, t. PROSAC order by ``scores``."""
    import poselib

    if len(pts1) < 8:
        return None
    order = _prosac_order(scores, len(pts1))
    x1, x2 = np.asarray(pts1, np.float64)[order], np.asarray(pts2, np.float64)[order]
    try:
        F, info = poselib.estimate_fundamental(
            x1, x2, {**_ransac_options(threshold_px, seed, scores is not None), **PROSAC_OPTIONS}, {}
        )
    except Exception:
        return None
    inl = np.asarray(info.get("inliers", []), bool)
    if inl.size != len(order) or inl.sum() < 8:
        return None
    E = np.asarray(K2, np.float64).T @ np.asarray(F) @ np.asarray(K1, np.float64)
    n1 = normalize_keypoints(x1[inl], K1)
    n2 = normalize_keypoints(x2[inl], K2)
    best = pose_from_essential(E, n1, n2)
    if best is None:
        return None
    _, R, t, _ = best
    t = t / np.linalg.norm(t)
    return PoseEstimate(essential_from_pose(R, t), R, t, _in_caller_order(order, inl))


UNCALIBRATED_ESTIMATORS: dict[str, Callable[..., PoseEstimate | None]] = {  # by defaults.UNCALIBRATED_MODELS
    "shared-focal": shared_focal_pose,
    "fundamental": fundamental_pose,
}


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
def pure_rotation_estimator(corr, K1, K2, threshold_px, seed=0, scores=None, E_net=None):
    """A pure rotation (no baseline): R by RANSAC over 2-point Procrustes samples, refit on
    the inliers (angular error under ``threshold_px / focal``). The fallback when no
    essential matrix fits, as for two photos from one viewpoint: ``t`` is undetermined and
    set to the optical axis, and E = [t]x R is reported only to keep the document's shape."""
    if len(corr) < 2:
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
