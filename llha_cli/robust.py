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


def irls_essential(corr: np.ndarray, weights: np.ndarray, focal_px: float, sigma_px: float = 2.0,
                   iterations: int = 40, start_factor: float = 16.0) -> np.ndarray | None:
    """Deterministic robust refit of E from the network's weights, no random sampling:
    iteratively reweighted least squares with Cauchy weights on the Sampson error,
    ``w_i = w_net_i / (1 + (r_i / sigma)^2)``, sigma shrinking geometrically from
    ``start_factor * sigma_px`` to ``sigma_px`` (pixels, via ``focal_px``).

    ``corr``: N x 4 normalised, ``weights``: N (>= 0) -> E 3 x 3 or None."""
    w0 = np.clip(np.asarray(weights, np.float64), 0, None)
    E = weighted_eight_point_normalized(corr, w0)
    if E is None:
        return None
    p1 = np.c_[corr[:, :2], np.ones(len(corr))]
    p2 = np.c_[corr[:, 2:4], np.ones(len(corr))]
    for sigma in np.geomspace(start_factor * sigma_px, sigma_px, iterations) / focal_px:
        Ep1, Etp2 = p1 @ E.T, p2 @ E
        num = np.sum(p2 * Ep1, 1) ** 2
        den = Ep1[:, 0] ** 2 + Ep1[:, 1] ** 2 + Etp2[:, 0] ** 2 + Etp2[:, 1] ** 2
        r2 = num / np.maximum(den, 1e-30)
        E_new = weighted_eight_point_normalized(corr, w0 / (1.0 + r2 / sigma**2))
        if E_new is None:
            break
        E = E_new
    return E


def pose_from_network_irls(corr: np.ndarray, logits: np.ndarray, K1: np.ndarray, K2: np.ndarray,
                           sigma_px: float = 2.0) -> PoseEstimate | None:
    """No-RANSAC pose: :func:`irls_essential` on ``relu(tanh(logits))``, then the
    cheirality test on the matches within ``sigma_px`` (or the top 10% by logit)."""
    focal = float(np.mean([K1[0, 0], K1[1, 1], K2[0, 0], K2[1, 1]]))
    w = np.maximum(np.tanh(logits), 0)
    E = irls_essential(corr, w, focal, sigma_px)
    if E is None:
        return None
    inl = (_sampson_px(corr, E, focal) < sigma_px) & (w > 0)
    if inl.sum() < 8:
        inl = np.zeros(len(corr), bool)
        inl[np.argsort(-logits, kind="stable")[: max(8, int(np.ceil(0.1 * len(corr))))]] = True
    res = pose_from_essential(E, corr[inl, :2], corr[inl, 2:4])
    if res is None:
        return None
    E, R, t, _ = res
    return PoseEstimate(E, R, t, inl)


def pose_from_network_refined(corr: np.ndarray, logits: np.ndarray, K1: np.ndarray, K2: np.ndarray,
                              sigma_px: float = 2.0) -> PoseEstimate | None:
    """No-RANSAC pose, deterministic: :func:`pose_from_network_irls`, then PoseLib's
    non-linear relative-pose refinement (Cauchy loss of scale ``sigma_px`` on the Sampson
    error) over the matches the network keeps (logit > 0). Needs the poselib extra."""
    import poselib

    from .geometry import denormalize_keypoints, essential_from_pose

    est = pose_from_network_irls(corr, logits, K1, K2, sigma_px)
    keep = logits > 0
    if est is None or keep.sum() < 8:
        return est
    kp1 = denormalize_keypoints(corr[keep, :2], K1)
    kp2 = denormalize_keypoints(corr[keep, 2:4], K2)
    init = poselib.CameraPose()
    init.R, init.t = est.R, est.t
    opts = {"loss_type": "CAUCHY", "loss_scale": float(sigma_px), "max_iterations": 100}
    try:
        pose, _ = poselib.refine_relative_pose(kp1, kp2, init, _poselib_camera(K1), _poselib_camera(K2), opts)
    except Exception:  # degenerate input: keep the IRLS pose
        return est
    R, t = np.asarray(pose.R), np.asarray(pose.t).reshape(3)
    n = np.linalg.norm(t)
    if not (np.all(np.isfinite(R)) and np.isfinite(n) and n > 0):
        return est
    t = t / n
    E = essential_from_pose(R, t)
    focal = float(np.mean([K1[0, 0], K1[1, 1], K2[0, 0], K2[1, 1]]))
    inl = keep & (_sampson_px(corr, E, focal) < sigma_px)
    return PoseEstimate(E, R, t, inl)


def _sampson_px(corr: np.ndarray, E: np.ndarray, focal: float) -> np.ndarray:
    p1 = np.c_[corr[:, :2], np.ones(len(corr))]
    p2 = np.c_[corr[:, 2:4], np.ones(len(corr))]
    Ep1, Etp2 = p1 @ E.T, p2 @ E
    den = Ep1[:, 0] ** 2 + Ep1[:, 1] ** 2 + Etp2[:, 0] ** 2 + Etp2[:, 1] ** 2
    return focal * np.sqrt(np.sum(p2 * Ep1, 1) ** 2 / np.maximum(den, 1e-30))


def _poselib_camera(K: np.ndarray) -> dict:
    return {"model": "PINHOLE", "width": int(2 * K[0, 2]), "height": int(2 * K[1, 2]),
            "params": [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])]}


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

    opts = {"max_epipolar_error": float(threshold_px), "seed": int(seed), "progressive_sampling": bool(progressive)}
    try:
        pose, info = poselib.estimate_relative_pose(kp1, kp2, _poselib_camera(K1), _poselib_camera(K2), opts)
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
