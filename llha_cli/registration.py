"""Image registration with a 2D transform (``llha register``): the paper's remote-sensing
application. SIFT + nearest-neighbour matches scored by the network, then a robust affine
or homography fit on the matches the network keeps (OpenCV's USAC estimators), the
warped source and a checkerboard overlay.

>>> from llha_cli import Matcher
>>> reg = Matcher().register("src.jpg", "dst.jpg", model="affine")   # doctest: +SKIP
>>> reg.H, reg.inliers.sum()                                          # doctest: +SKIP
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import cv2
import numpy as np

from .defaults import MIN_MATCHES
from .errors import PipelineError
from .matcher_config import check_pixels
from .scoring import PairResult, pair_fields, stage_timings
from .two_view import MIN_VERIFIED_INLIERS


def fit_homography(src: np.ndarray, dst: np.ndarray, threshold_px: float) -> tuple | None:
    """USAC_MAGSAC homography: ``src``, ``dst`` N x 2 pixels -> (3 x 3, inlier mask) or None.
    Deterministic: OpenCV's USAC seeds its own generator."""
    try:
        H, mask = cv2.findHomography(
            np.float64(src), np.float64(dst), cv2.USAC_MAGSAC, float(threshold_px), maxIters=10000, confidence=0.9999
        )
    except cv2.error:
        return None
    if H is None or mask is None or not np.all(np.isfinite(H)):
        return None
    return H / H[2, 2], mask.ravel().astype(bool)


def fit_affine(src: np.ndarray, dst: np.ndarray, threshold_px: float) -> tuple | None:
    """Robust 6-dof affine transform (OpenCV ``estimateAffine2D``, USAC_MAGSAC) as a 3 x 3
    matrix, with its inlier mask, or None. Deterministic, as :func:`fit_homography`."""
    try:
        A, mask = cv2.estimateAffine2D(
            np.float64(src),
            np.float64(dst),
            method=cv2.USAC_MAGSAC,
            ransacReprojThreshold=float(threshold_px),
            maxIters=10000,
            confidence=0.9999,
        )
    except cv2.error:
        return None
    if A is None or mask is None or not np.all(np.isfinite(A)):
        return None
    return np.vstack([A, [0, 0, 1]]), mask.ravel().astype(bool)


TRANSFORMS: dict[str, Callable[..., tuple | None]] = {"homography": fit_homography, "affine": fit_affine}


def transfer_error(H: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Distance in image 2 (pixels) between ``H src`` and ``dst``: N x 2, N x 2 -> N."""
    p = np.c_[np.asarray(src, np.float64), np.ones(len(src))] @ np.asarray(H, np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        q = p[:, :2] / p[:, 2:]
    return np.linalg.norm(q - dst, axis=1)


def corner_error(H_est: np.ndarray, H_true: np.ndarray, width: int, height: int) -> float:
    """Mean distance (pixels) between the four image corners mapped by the estimate and by
    the truth (the HPatches homography metric)."""
    corners = np.array([[0, 0], [width - 1, 0], [width - 1, height - 1], [0, height - 1]], np.float64)
    p = np.c_[corners, np.ones(4)] @ np.asarray(H_true, np.float64).T
    truth = p[:, :2] / p[:, 2:]
    e = transfer_error(H_est, corners, truth)
    return float(np.mean(e)) if np.all(np.isfinite(e)) else float("inf")


@dataclass(kw_only=True)
class RegistrationResult(PairResult):
    """A 2D registration: the :class:`~llha_cli.scoring.PairResult` fields and ``H``: 3 x 3
    mapping image-1 pixels to image-2 pixels (``model`` affine has a last row 0 0 1);
    ``inliers``: M bool, the transform's."""

    kind: ClassVar[str] = "register"

    model: str
    H: np.ndarray

    @property
    def verified(self) -> bool:
        return self.num_inliers >= MIN_VERIFIED_INLIERS

    def payload(self) -> dict:
        return {"counts": self.counts(), "transform": {"model": self.model, "H": self.H.tolist()}}


def register_scored(
    f1, f2, scored, model: str, threshold_px: float, keep_threshold: float, provenance: dict
) -> RegistrationResult:
    """The robust fit of :meth:`llha_cli.pipeline.Matcher.register_features` on scored
    matches: the network-kept ones (logit > ``keep_threshold``); when they are too few or
    give no transform, every match. ``provenance``: ``weights``, ``weights_sha256``,
    ``llha_version`` and ``settings`` of the matcher. Raises PipelineError when no
    transform is found."""
    if model not in TRANSFORMS:
        raise PipelineError(f"unknown transform model {model!r} (choose from {', '.join(TRANSFORMS)})")
    check_pixels("threshold_px", threshold_px)
    t0 = time.perf_counter()
    kept = scored.logits > keep_threshold
    warnings = []
    fit = None
    if kept.sum() >= MIN_MATCHES:
        idx = np.flatnonzero(kept)
        fit = TRANSFORMS[model](scored.points1[idx], scored.points2[idx], threshold_px)
    if fit is None:
        why = "no fit on them" if kept.sum() >= MIN_MATCHES else "too few"
        idx = np.arange(len(kept))
        fit = TRANSFORMS[model](scored.points1, scored.points2, threshold_px)
        warnings.append(
            f"{f1.name} / {f2.name}: the network kept {int(kept.sum())} matches ({why} for a "
            f"{model}); fitted to all {len(kept)}"
        )
    if fit is None:
        raise PipelineError(f"{f1.name} / {f2.name}: no {model} found from {len(kept)} matches")
    H, mask = fit
    inliers = np.zeros(len(kept), bool)
    inliers[idx[mask]] = True
    if inliers.sum() < MIN_VERIFIED_INLIERS:
        warnings.append(
            f"{f1.name} / {f2.name}: not verified: only {int(inliers.sum())} inliers (fewer than "
            f"{MIN_VERIFIED_INLIERS}); the images may not show the same scene"
        )
    timings = stage_timings(
        f1, f2, matching=scored.matching_s, network=scored.network_s, transform=time.perf_counter() - t0
    )
    provenance = {**provenance, "settings": {**provenance["settings"], "transform_threshold_px": threshold_px}}
    return RegistrationResult(
        **pair_fields(f1, f2, scored, kept, inliers, provenance),
        timings=timings,
        warnings=warnings,
        model=model,
        H=H,
    )


def render_overlays(result: RegistrationResult, source, target, tile: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """The source warped onto the target and the checkerboard of the two, at the images'
    full resolution (``result.H`` maps original pixels). ``source``, ``target``: paths or
    BGR arrays. Raises ImageError for an unreadable image."""
    from .images import image_from_array, load_image

    def colour(img):
        return (image_from_array(img) if isinstance(img, np.ndarray) else load_image(img)).color

    src, dst = colour(source), colour(target)
    warped = warp_onto(src, result.H, result.image_size2)
    return warped, checkerboard(warped, dst, tile)


def warp_onto(src: np.ndarray, H: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``src`` (an image in image-1 pixels) warped into image 2's frame of ``size`` (w, h)."""
    return cv2.warpPerspective(
        src, np.asarray(H, np.float64), tuple(size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
    )


def checkerboard(warped: np.ndarray, target: np.ndarray, tile: int = 64) -> np.ndarray:
    """Alternate ``tile`` x ``tile`` squares of the warped source and the target (same
    shape), with a faint grid on the square borders: edges that continue across squares
    show a good registration."""
    if warped.shape != target.shape:
        raise ValueError(f"warped {warped.shape} and target {target.shape} differ")
    h, w = target.shape[:2]
    yy, xx = np.mgrid[:h, :w]
    pick = ((yy // tile + xx // tile) % 2).astype(bool)
    out = target.copy()
    out[pick] = warped[pick]
    border = (yy % tile == 0) | (xx % tile == 0)
    out[border] = (out[border] * 0.6).astype(out.dtype)
    return out
