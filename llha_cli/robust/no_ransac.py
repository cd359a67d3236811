"""No RANSAC: deterministic poses from the network's scores on every match (``--robust
none`` is ``ranked``; ``network`` is the spec's weighted eight-point E), and the PoseLib
refinement they end with (:func:`poselib_refine`; :func:`guided_refinement` refines a RANSAC
pose on every match near it)."""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np

from ..geometry import (
    denormalize_keypoints,
    essential_from_pose,
    homogeneous,
    mean_focal,
    pose_from_essential,
    sampson_distance,
    sampson_distance_px,
    weighted_eight_point_normalized,
)
from .poselib_fits import poselib_camera
from .registry import PoseEstimate, poselib_available, register_estimator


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
    return poselib_refine(corr, logits > 0, K1, K2, est, sigma_px)


RANKED_TOP_K = (8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256)
# Five-point starts: every 5-subset of this many best-ranked matches (56 at 8). The eight-point
# starts fail on near-degenerate pairs (small objects, short baselines) where a minimal solver
# does not: Middlebury's no-RANSAC AUC@10 8.8 -> 55 (benchmarks/no_ransac.txt)
RANKED_MINIMAL_TOP = 8


def five_point_hypotheses(corr: np.ndarray, subset_of: np.ndarray) -> np.ndarray:
    """Essential matrices of PoseLib's five-point solver on every 5-subset of the matches
    ``subset_of`` (indices, in a fixed order: the hypotheses are deterministic).
    ``corr``: N x 4 normalised -> H x 3 x 3 (H = 0 when the solver finds nothing)."""
    import poselib

    x1 = homogeneous(corr[:, :2])
    x2 = homogeneous(corr[:, 2:4])
    x1 /= np.linalg.norm(x1, axis=1, keepdims=True)
    x2 /= np.linalg.norm(x2, axis=1, keepdims=True)
    Es = []
    for sub in itertools.combinations(subset_of.tolist(), 5):
        for pose in poselib.relpose_5pt(list(x1[list(sub)]), list(x2[list(sub)])):
            t = np.asarray(pose.t, np.float64).reshape(3)
            n = np.linalg.norm(t)
            if np.isfinite(n) and n > 0:
                Es.append(essential_from_pose(np.asarray(pose.R, np.float64), t / n))
    return np.array(Es, np.float64).reshape(-1, 3, 3)


def _truncated_cost(r_px: np.ndarray, w: np.ndarray, sigma_px: float) -> np.ndarray:
    """The starts' MSAC cost: ``sum w min(r, sigma)^2`` over the last axis of ``r_px``."""
    return np.sum(w * np.minimum(r_px, sigma_px) ** 2, -1)


def pose_from_network_ranked(
    corr: np.ndarray,
    logits: np.ndarray,
    K1: np.ndarray,
    K2: np.ndarray,
    sigma_px: float = 2.0,
    top_k: tuple[int, ...] = RANKED_TOP_K,
    refine: bool = True,
    minimal_top: int = RANKED_MINIMAL_TOP,
) -> PoseEstimate | None:
    """No-RANSAC pose, deterministic: several starts, no random sampling. For each ``k``
    of ``top_k``, the weighted eight-point on the ``k`` best matches by logit, then a few
    refits on its inliers (network-weighted matches within a threshold shrinking to
    ``sigma_px``) and PoseLib's refinement of it; and one five-point start: of PoseLib's
    five-point solutions on every 5-subset of the ``minimal_top`` best-ranked matches
    (:func:`five_point_hypotheses`; 0 turns it off), the one of lowest cost, refined on its
    inliers. The start with the lowest truncated (MSAC) cost over the network-weighted
    matches wins, then the cheirality test and (``refine``) PoseLib's Cauchy refinement.
    A network whose best-ranked matches are right but whose weights still admit many
    outliers gets a usable pose this way where one global weighted fit
    (:func:`pose_from_network_irls`) does not."""
    focal = mean_focal(K1, K2)
    w = _network_weights(logits)
    order = np.argsort(-np.asarray(logits), kind="stable")
    n_weighted = int(np.count_nonzero(w > 0))
    starts = [
        _refit_eight_point_start(corr, w, order, k, K1, K2, sigma_px)
        for k in sorted({min(k, n_weighted) for k in top_k})
    ]
    if minimal_top >= 5 and poselib_available():
        E5 = _best_five_point_hypothesis(corr, w, order[: min(minimal_top, len(corr))], focal, sigma_px)
        if E5 is not None:
            starts.append(_refit_minimal_start(corr, w, K1, K2, E5, sigma_px))
    best_E, best_cost = None, np.inf
    for E in starts:
        if E is None:
            continue
        cost = float(_truncated_cost(_sampson_px(corr, E, focal), w, sigma_px))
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
        est = poselib_refine(corr, inl, K1, K2, est, sigma_px)
    return est


def _best_five_point_hypothesis(
    corr: np.ndarray, w: np.ndarray, subset_of: np.ndarray, focal: float, sigma_px: float
) -> np.ndarray | None:
    """Of :func:`five_point_hypotheses` on ``subset_of``, the one of lowest truncated cost
    over the network-weighted matches (a match of weight 0 costs 0: scored on the rest, in
    chunks so the H x N temporaries stay small at thousands of matches); None without any."""
    hyps = five_point_hypotheses(corr, subset_of)
    weighted = w > 0
    if not len(hyps) or not weighted.any():
        return None
    c = corr[weighted]
    costs = np.concatenate([
        _truncated_cost(focal * sampson_distance(c[:, :2], c[:, 2:4], hyps[i : i + 64]), w[weighted], sigma_px)
        for i in range(0, len(hyps), 64)
    ])  # fmt: skip
    return hyps[int(np.argmin(costs))]


def _refit_eight_point_start(
    corr: np.ndarray, w: np.ndarray, order: np.ndarray, k: int, K1: np.ndarray, K2: np.ndarray, sigma_px: float
) -> np.ndarray | None:
    """An eight-point start of :func:`pose_from_network_ranked`: the weighted eight-point on
    the ``k`` best-ranked matches, refits on its inliers within a threshold shrinking to
    ``sigma_px``, then PoseLib's refinement."""
    if k < 8:
        return None
    focal = mean_focal(K1, K2)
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
        return None
    if poselib_available():
        res = pose_from_essential(E, corr[inl, :2], corr[inl, 2:4]) if inl.sum() >= 8 else None
        if res is not None:
            E = poselib_refine(corr, inl, K1, K2, PoseEstimate(*res[:3], inl), sigma_px).E
    return E


def _refit_minimal_start(
    corr: np.ndarray, w: np.ndarray, K1: np.ndarray, K2: np.ndarray, E: np.ndarray, sigma_px: float
) -> np.ndarray:
    """A five-point start of :func:`pose_from_network_ranked`: PoseLib's refinement on its
    network-weighted inliers within a threshold shrinking to ``sigma_px``, each refinement
    with that threshold as its Cauchy scale (no eight-point refit: on the pairs where this
    start wins the eight-point is what fails)."""
    focal = mean_focal(K1, K2)
    for thr in np.geomspace(4 * sigma_px, sigma_px, 4):
        inl = (_sampson_px(corr, E, focal) < thr) & (w > 0)
        res = pose_from_essential(E, corr[inl, :2], corr[inl, 2:4]) if inl.sum() >= 8 else None
        if res is None:
            break
        E = poselib_refine(corr, inl, K1, K2, PoseEstimate(*res[:3], inl), thr).E
    return E


def poselib_refine(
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
        pose, _ = poselib.refine_relative_pose(kp1, kp2, init, poselib_camera(K1), poselib_camera(K2), opts)
    except Exception:  # degenerate input: keep the unrefined pose
        return est
    R, t = np.asarray(pose.R), np.asarray(pose.t).reshape(3)
    n = np.linalg.norm(t)
    if not (np.all(np.isfinite(R)) and np.isfinite(n) and n > 0):
        return est
    t = t / n
    E = essential_from_pose(R, t)
    return PoseEstimate(E, R, t, keep & (_sampson_px(corr, E, mean_focal(K1, K2)) < sigma_px))


def guided_refinement(
    corr: np.ndarray, est: PoseEstimate, K1: np.ndarray, K2: np.ndarray, band_px: float, sigma_px: float
) -> PoseEstimate:
    """``est`` refined once more (:func:`poselib_refine`, Cauchy scale ``sigma_px``) on every match of
    ``corr`` (M x 4 normalised: all candidates, kept by the network or not) within ``band_px``
    (Sampson, pixels) of it: the true matches the network dropped, found by the pose. The
    returned estimate keeps ``est.inliers`` (the robust fit's, over its own input)."""
    near = sampson_distance_px(corr, est.E, K1, K2) < band_px
    refined = poselib_refine(corr, near, K1, K2, est, sigma_px)
    return PoseEstimate(refined.E, refined.R, refined.t, est.inliers)


def _register_network_estimator(name: str, pose: Callable[..., PoseEstimate | None]) -> None:
    """Register ``pose(corr, logits, K1, K2, threshold_px, E_net)`` under the common
    estimator signature; these estimators need the network's scores."""

    def estimator(
        corr, K1, K2, threshold_px, seed=0, scores=None, E_net=None, max_iterations=None, refine_scale_px=None
    ):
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
