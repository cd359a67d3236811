"""What kind of pair is this? The two-view configuration of a pose, as COLMAP's two-view
geometry names it (calibrated, planar, panoramic, degenerate), and whether the
translation direction is determined at all.

The rules follow COLMAP's ``EstimateCalibratedTwoViewGeometry``: a homography is fitted
to the E inliers; when it explains nearly all of them (``H / E inliers`` above
:data:`MAX_H_E_INLIER_RATIO`) the pair is planar or a pure rotation, told apart by the
parallax of the E inliers (their median triangulation angle). Fitting it to the E
inliers rather than to every match (as COLMAP does) answers the same question (does a
homography explain the geometry?) in a few RANSAC iterations: above the 0.8 that
matters, 100 samples miss the model with probability (1 - 0.8^4)^100 < 1e-17. A pair whose inliers have
almost no parallax has no usable translation, whatever E says.

>>> geo = classify_pair(pts1, pts2, inliers, K1, K2, R, t)     # doctest: +SKIP
>>> geo.config, geo.median_triangulation_angle_deg, geo.warning  # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from .geometry import homogeneous, median, normalize_keypoints

# Below it a pair is not verified: 2000 raw matches always leave COLMAP's 15 "inliers" by chance.
# benchmarks/bench_verification.py (135 realpairs positives, 100 pairs of images of two
# different sets): at 50, 95% of the unrelated pairs are rejected and 98% of the
# positives with a correct pose kept; at 15, none of the unrelated pairs is rejected.
MIN_VERIFIED_INLIERS = 50
# The floor under the learned verdict (COLMAP's min_num_inliers is 15). At the 2 px default (0.23)
# chance inliers are about twice 1 px's: with 15, 1.4% of the development negatives were verified, with
# 30 none, and 97.9% of the correct positives both ways (benchmarks/verification_0.23.txt; at 1 px:
# 0.6% / 0.0% and 97.8% / 97.1%)
VERDICT_MIN_INLIERS = 30
MAX_H_E_INLIER_RATIO = 0.8  # COLMAP's max_H_inlier_ratio
MIN_TRIANGULATION_ANGLE_DEG = 1.0  # below it, t is noise (COLMAP's mapper uses 1.5 for initial pairs)

# COLMAP's TwoViewGeometry::ConfigurationType values, as stored in its database
COLMAP_CONFIGS = {
    "undefined": 0,
    "degenerate": 1,
    "calibrated": 2,
    "uncalibrated": 3,
    "planar": 4,
    "panoramic": 5,
    "planar_or_panoramic": 6,
}


@dataclass
class PairGeometry:
    """``config``: calibrated / planar / panoramic / degenerate; ``num_H_inliers`` of the
    homography fitted to the same matches; ``H_E_inlier_ratio``; the E inliers' median
    triangulation angle; ``translation_determined``; a one-line ``warning`` or None."""

    config: str
    num_E_inliers: int
    num_H_inliers: int
    H_E_inlier_ratio: float
    median_triangulation_angle_deg: float
    translation_determined: bool
    warning: str | None = None
    verified: bool = True
    confidence: float | None = None  # the learned verdict's (llha_cli.verification), when a model is shipped
    verification_features: dict[str, float] | None = None  # what the verdict was computed from

    @property
    def colmap_config(self) -> int:
        return COLMAP_CONFIGS[self.config]

    def to_dict(self) -> dict:
        return asdict(self)


def triangulation_angles_deg(p1: np.ndarray, p2: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Angle at each triangulated point between the two viewing rays, degrees.

    ``p1``, ``p2``: N x 2 normalised coordinates; ``R``, ``t``: camera 1 -> camera 2
    (``x2 ~ R X1 + t``). Midpoint triangulation; points behind a camera get the angle of
    their rays anyway (parallax is what matters here)."""
    R = np.asarray(R, np.float64)
    t = np.asarray(t, np.float64).reshape(3)
    d1 = homogeneous(p1)
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    d2 = homogeneous(p2) @ R  # camera-2 rays in camera-1 coordinates: R^T d
    d2 /= np.linalg.norm(d2, axis=1, keepdims=True)
    c2 = -R.T @ t  # camera 2's centre in camera-1 coordinates
    # closest points of the rays c1 + a d1 and c2 + b d2 (c1 = 0)
    b12 = np.sum(d1 * d2, 1)
    dc1, dc2 = d1 @ c2, d2 @ c2
    den = np.maximum(1.0 - b12**2, 1e-12)
    a = (dc1 - b12 * dc2) / den
    b = (b12 * dc1 - dc2) / den
    X = 0.5 * (a[:, None] * d1 + (c2 + b[:, None] * d2))
    r1 = X
    r2 = X - c2
    cos = np.sum(r1 * r2, 1) / np.maximum(np.linalg.norm(r1, axis=1) * np.linalg.norm(r2, axis=1), 1e-12)
    return np.degrees(np.arccos(np.clip(np.abs(cos), -1.0, 1.0)))


def homography_inliers(
    pts1_px: np.ndarray, pts2_px: np.ndarray, threshold_px: float, max_iters: int = 100
) -> np.ndarray:
    """Inlier mask of an OpenCV RANSAC homography (reprojection error in image 2, pixels);
    all False when none is found. ``pts1_px``, ``pts2_px``: N x 2. Deterministic: OpenCV's
    RANSAC seeds its own generator."""
    if len(pts1_px) < 4:
        return np.zeros(len(pts1_px), bool)
    try:
        H, mask = cv2.findHomography(
            np.float64(pts1_px),
            np.float64(pts2_px),
            cv2.RANSAC,
            float(threshold_px),
            maxIters=max_iters,
            confidence=0.999,
        )
    except cv2.error:
        return np.zeros(len(pts1_px), bool)
    if H is None or mask is None:
        return np.zeros(len(pts1_px), bool)
    return mask.ravel().astype(bool)


def classify_pair(
    pts1_px: np.ndarray,
    pts2_px: np.ndarray,
    inliers: np.ndarray,
    K1: np.ndarray,
    K2: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    threshold_px: float = 4.0,
    min_verified_inliers: int | None = None,
    confidence: float | None = None,
    min_confidence: float = 0.5,
) -> PairGeometry:
    """The configuration of a pose estimate.

    ``pts1_px``, ``pts2_px``: M x 2 matched keypoints (undistorted pixels); ``inliers``:
    M bool, the E inliers; ``threshold_px``: the homography's inlier threshold (COLMAP's
    default 4 px); ``R``, ``t``: the pose. The pair is not verified (``degenerate``) when
    it has fewer than ``min_verified_inliers`` inliers (None: :data:`MIN_VERIFIED_INLIERS`,
    or :data:`VERDICT_MIN_INLIERS` under a learned verdict) or, with a learned ``confidence``
    (:mod:`llha_cli.verification`), when that is below ``min_confidence``."""
    inliers = np.asarray(inliers, bool)
    n_e = int(inliers.sum())
    h_inl = homography_inliers(pts1_px[inliers], pts2_px[inliers], threshold_px)
    n_h = int(h_inl.sum())
    ratio = n_h / n_e if n_e else 0.0
    if n_e:
        p1 = normalize_keypoints(pts1_px[inliers], K1)
        p2 = normalize_keypoints(pts2_px[inliers], K2)
        angle = median(triangulation_angles_deg(p1, p2, R, t))
    else:
        angle = 0.0
    parallax = angle >= MIN_TRIANGULATION_ANGLE_DEG
    if min_verified_inliers is None:
        min_verified_inliers = MIN_VERIFIED_INLIERS if confidence is None else VERDICT_MIN_INLIERS
    if confidence is not None and (confidence < min_confidence or n_e < min_verified_inliers):
        config = "degenerate"
        warning = (
            f"not verified: confidence {confidence:.2f} (at least {min_confidence:.2f} needed), {n_e} inliers (at "
            f"least {min_verified_inliers} needed); the images may not show the same scene and the pose is unreliable"
        )
    elif confidence is None and n_e < min_verified_inliers:
        config = "degenerate"
        warning = (
            f"not verified: only {n_e} inliers (fewer than {min_verified_inliers}); the images may not show "
            "the same scene and the pose is unreliable"
        )
    elif ratio > MAX_H_E_INLIER_RATIO and not parallax:
        config = "panoramic"
        warning = (
            f"pure rotation or no baseline (median triangulation angle {angle:.2f} deg, a homography explains "
            f"{n_h} of the {n_e} inliers): the translation direction is undetermined"
        )
    elif ratio > MAX_H_E_INLIER_RATIO:
        config = "planar"
        warning = (
            f"planar scene (a homography explains {n_h} of the {n_e} inliers): E and the translation may be ambiguous"
        )
    elif not parallax:
        config = "calibrated"
        warning = (
            f"almost no parallax (median triangulation angle {angle:.2f} deg): the translation direction "
            "is undetermined"
        )
    else:
        config, warning = "calibrated", None
    determined = parallax and config in ("calibrated", "planar")
    return PairGeometry(config, n_e, n_h, float(ratio), angle, determined, warning, config != "degenerate", confidence)
