"""The pose policy: which scored matches go to which estimator, with which fallback.

One function, :func:`estimate_pair_pose`, decides for every entry point: ``llha match``
(:meth:`~llha_cli.pipeline.Matcher.match_features`), ``llha batch`` (both engines),
``llha eval`` (its ``llha:*`` rows are :class:`~llha_cli.matcher_config.MatcherConfig`\\ s)
and the benchmarks. So a number measured by eval is the number of the path users run.

The policy, for a :class:`MatcherConfig` ``config``:

1. ``keep = logits > config.keep_logit`` (the network-kept matches).
2. A robust estimator (``--robust auto | poselib | magsac | ransac``) on the kept
   matches, PoseLib sampling them best-first by logit (PROSAC); for a pair whose images
   both have only the prior intrinsics, the uncalibrated model of ``config.uncalibrated``
   first (:func:`uncalibrated_model`). With ``config.guided_refinement``, PoseLib's
   calibrated pose of a pair with intrinsics is refined once more on every match near it
   (:func:`~llha_cli.robust.guided_refinement`); E, R, t are the refined ones, the inliers stay
   RANSAC's (what the verdict, the triangulation angles and ``--colmap-db``'s two-view geometry read).
3. When there is no robust estimator (``none``, ``network``) or it found nothing: the
   deterministic no-RANSAC pose from the scores of every match.
4. When no essential matrix fits at all (no baseline): a pure rotation.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .camera import Intrinsics
from .defaults import NO_RANSAC_SCALE_PX, SHARED_FOCAL_MIN_ROTATION_DEG, UNCALIBRATED_DEFAULT
from .errors import PipelineError
from .geometry import rotation_angle_deg
from .matcher_config import MatcherConfig
from .robust import NO_RANSAC_ESTIMATORS, PoseEstimate, estimate_pose, guided_refinement, resolve_robust

MIN_KEPT_FOR_RANSAC = 5  # the five-point minimum


@dataclass
class PairPose:
    """The policy's answer. ``estimate``: E, R, t (``inliers`` over the estimator's input);
    ``inliers``: M bool over every match, within the network-kept set except for the
    pure-rotation fallback on too few kept matches; ``network_inliers``: M bool, logit >
    ``keep_logit``; ``method``: the estimator that gave it;
    ``fallback``: why the configured one was not used, or None; ``intrinsics1/2``: as
    given, or as estimated (shared focal length)."""

    estimate: PoseEstimate
    inliers: np.ndarray
    network_inliers: np.ndarray
    method: str
    fallback: str | None
    intrinsics1: Intrinsics
    intrinsics2: Intrinsics


def reported_method(config: MatcherConfig) -> str:
    """The estimator a config runs, by the name results report (``auto`` -> ``poselib``)."""
    estimator = resolve_robust(config.robust)
    return config.robust if estimator in NO_RANSAC_ESTIMATORS else estimator


def prior_only(intr1: Intrinsics, intr2: Intrinsics) -> bool:
    """Whether both images have only the prior intrinsics (no K, no EXIF)."""
    return (intr1.source, intr2.source) == ("prior", "prior")


def uncalibrated_model(config: MatcherConfig, intr1: Intrinsics, intr2: Intrinsics) -> str | None:
    """The model for a pair whose two images have only the prior intrinsics (no K, no
    EXIF), or None to fit E with the K's at hand. ``shared-focal`` needs one camera:
    images of one size; the uncalibrated fits are PoseLib's."""
    if not prior_only(intr1, intr2) or resolve_robust(config.robust) != "poselib":
        return None
    model = UNCALIBRATED_DEFAULT if config.uncalibrated == "auto" else config.uncalibrated
    if model == "shared-focal" and intr1.size != intr2.size:
        return None
    return None if model == "prior" else model


def calibrated_pose_settings(config: MatcherConfig, intr1: Intrinsics, intr2: Intrinsics) -> tuple[float, float | None]:
    """(inlier threshold px, refinement scale px or None) of the calibrated fit: the config's, or for
    a pair with only prior intrinsics (no K, no EXIF) the other fits' threshold and PoseLib's own
    scale unless the config gives them (``--uncalibrated prior`` at 2 px / 0.25 scored 39.6 against
    40.6 at 1 px, ``bench_no_intrinsics.py``)."""
    if not prior_only(intr1, intr2) or config.ransac_threshold_px is not None:
        return config.inlier_threshold_px, config.refine_scale_px
    return config.other_fits_threshold_px, None


def guides(config: MatcherConfig, estimator: str, intr1: Intrinsics, intr2: Intrinsics) -> bool:
    """Whether the calibrated pose gets :func:`~llha_cli.robust.guided_refinement`: asked for, PoseLib's
    pose (OpenCV's estimators were not measured with it) and a pair with intrinsics (K or EXIF:
    the prior-only fit keeps what ``bench_no_intrinsics.py`` measured)."""
    return config.guided_refinement and estimator == "poselib" and not prior_only(intr1, intr2)


def trust_uncalibrated(config: MatcherConfig, model: str, est: PoseEstimate) -> bool:
    """``auto`` keeps a shared-focal fit only when it rotates at least
    :data:`~llha_cli.defaults.SHARED_FOCAL_MIN_ROTATION_DEG`: without rotation the focal
    length is not observable (forward motion), and E with the prior focal did better
    there (benchmarks/bench_no_intrinsics.py)."""
    if config.uncalibrated != "auto" or model != "shared-focal":
        return True
    return rotation_angle_deg(est.R) >= SHARED_FOCAL_MIN_ROTATION_DEG


def uncalibrated_pose(
    config: MatcherConfig,
    model: str,
    corr: np.ndarray,
    scores: np.ndarray,
    intr1: Intrinsics,
    intr2: Intrinsics,
) -> tuple[PoseEstimate | None, Intrinsics, Intrinsics]:
    """(estimate, intrinsics 1, intrinsics 2) of ``model`` (an estimator of the one
    registry) on matches normalised with the prior K's: the shared-focal fit reports the
    focal length it found as the intrinsics."""
    est = estimate_pose(model, corr, intr1.K, intr2.K, config.other_fits_threshold_px, config.seed, scores=scores,
                        max_iterations=config.ransac_iterations)  # fmt: skip
    if model == "fundamental" or est is None:
        return est, intr1, intr2
    out = []
    for intr in (intr1, intr2):
        K = intr.K.copy()
        K[0, 0] = K[1, 1] = est.focal_px
        note = (
            f"no intrinsics given: focal length {est.focal_px:.1f} px estimated from the matches (one camera "
            "for both images), principal point at the centre; pass --K for an accurate pose"
        )
        out.append(replace(intr, K=K, source="estimated", origin="shared focal length from the matches", notes=(note,)))
    return est, out[0], out[1]


def estimate_pair_pose(
    corr: np.ndarray,
    logits: np.ndarray,
    E_network: np.ndarray | None,
    intr1: Intrinsics,
    intr2: Intrinsics,
    config: MatcherConfig,
    pair: str = "pair",
) -> PairPose:
    """The pose of one pair's scored matches under ``config`` (see the module docstring).

    ``corr``: M x 4, undistorted and normalised with ``intr1.K`` / ``intr2.K``; ``logits``: M;
    ``E_network``: the network's own E (3 x 3) or None. Raises
    :class:`~llha_cli.errors.PipelineError` (naming ``pair``) when not even a pure
    rotation fits."""
    estimator = resolve_robust(config.robust)
    method = reported_method(config)
    network_inliers = logits > config.keep_logit
    n = len(logits)
    fallback, est, inliers = None, None, None
    if estimator not in NO_RANSAC_ESTIMATORS:
        kept = np.flatnonzero(network_inliers)
        if len(kept) >= MIN_KEPT_FOR_RANSAC:
            model = uncalibrated_model(config, intr1, intr2)
            if model is not None:
                est, u1, u2 = uncalibrated_pose(config, model, corr[kept], logits[kept], intr1, intr2)
                if est is not None and not trust_uncalibrated(config, model, est):
                    est = None
                if est is not None:
                    intr1, intr2, method = u1, u2, f"poselib {model}"
            if est is None:
                # PROSAC by logit: above uniform sampling of the same matches
                # (benchmarks/bench_postprocess.py, the "uniform sampling" variant). With prior
                # intrinsics only, the settings E was measured with there (benchmarks/no_intrinsics_0.23.txt)
                threshold, scale = calibrated_pose_settings(config, intr1, intr2)
                est = estimate_pose(
                    estimator,
                    corr[kept],
                    intr1.K,
                    intr2.K,
                    threshold,
                    config.seed,
                    scores=logits[kept],
                    max_iterations=config.ransac_iterations,
                    refine_scale_px=scale,
                )
                if est is not None and guides(config, estimator, intr1, intr2):
                    est = guided_refinement(corr, est, intr1.K, intr2.K, threshold, scale or threshold / 2)
        if est is not None:
            inliers = np.zeros(n, bool)
            inliers[kept[est.inliers]] = True
        else:
            method = "none"
            fallback = (
                f"{reported_method(config)} found no pose on the {len(kept)} matches the network kept; "
                "used the no-RANSAC pose"
            )
    if est is None:  # no RANSAC: a deterministic pose from the network's scores on every match
        no_ransac = estimator if estimator in NO_RANSAC_ESTIMATORS else "ranked"
        est = estimate_pose(no_ransac, corr, intr1.K, intr2.K, NO_RANSAC_SCALE_PX, scores=logits, E_net=E_network)
        if est is not None:
            # the spec's pose keeps the network's own inlier set; the ranked pose its inliers within it
            inliers = network_inliers.copy() if no_ransac == "network" else est.inliers & network_inliers
    if est is None:  # no essential matrix at all: two photos from one viewpoint fit a pure rotation
        kept = np.flatnonzero(network_inliers)
        sel = kept if len(kept) >= MIN_KEPT_FOR_RANSAC else np.arange(n)
        est = estimate_pose("rotation", corr[sel], intr1.K, intr2.K, config.other_fits_threshold_px, config.seed)
        if est is not None:
            inliers = np.zeros(n, bool)
            inliers[sel[est.inliers]] = True
            method = "rotation"
            fallback = (
                f"no essential matrix fits the {len(sel)} matches (no baseline?): fitted a pure rotation; "
                "the translation direction is undetermined"
            )
    if est is None:
        raise PipelineError(f"{pair}: degenerate geometry, no pose could be estimated from {n} matches")
    return PairPose(est, np.asarray(inliers, bool), network_inliers, method, fallback, intr1, intr2)
