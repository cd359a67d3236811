"""Two photos in, scored matches and relative pose out: the library behind ``llha match``.

>>> from llha_cli import match_pair
>>> result = match_pair("a.jpg", "b.jpg", K1="K.txt")      # doctest: +SKIP
>>> result.R, result.t, result.inliers.sum()                # doctest: +SKIP

Stages (each timed): load (decode, EXIF orientation, optional downscale), sift, matching
(brute-force nearest neighbour), network (LLHA-Net logits), pose (the network's E, or a
robust estimator on the matches the network keeps).

Keypoints are always reported in original pixel coordinates (OpenCV convention: the
centre of the top-left pixel is (0, 0)), even with ``max_size`` downscaling; lens
distortion, when the intrinsics have some, is removed before normalisation, so E and F
relate undistorted points.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Union

import cv2
import numpy as np

from .camera import Intrinsics, load_intrinsics, noted_prior_intrinsics
from .defaults import (
    DEFAULT_REGISTER_THRESHOLD_PX,
    MIN_MATCHES,
    OPENCV_SIFT_OFFSET_PX,
)
from .errors import ConfigError, LlhaError, PipelineError
from .extraction import ImageInput, extract_features, extract_pair
from .features import (
    MATCH_THREADS,
    Matches,
    candidate_mask,
    match_nearest_neighbour,
    side_information,
)
from .geometry import fundamental_from_essential, normalize_keypoints, rotation_angle_deg
from .images import LoadedImage
from .matcher_config import MatcherConfig
from .nn_index import DEFAULT_PROBES, build_cell_index, match_nearest_neighbour_cells
from .pose_policy import estimate_pair_pose, reported_method
from .prior_pose import prior_residual
from .registration import RegistrationResult, register_scored
from .scoring import ImageFeatures, PairResult, ScoredMatches, pair_fields, stage_timings
from .threads import find_blas_libraries, single_threaded
from .two_view import PairGeometry, classify_pair
from .verification import FEATURES as VERIFICATION_FEATURES
from .verification import load_verification_model, verification_features

# torch is imported only for the torch backend (a GPU, or asked for): on the CPU the
# network runs in numpy (llha_cli.numpy_model), so a single pair does not pay the second
# or so of ``import torch``.

IntrinsicsInput = Union[str, Path, np.ndarray, Intrinsics, None]


@dataclass(kw_only=True)
class MatchResult(PairResult):
    """Everything ``llha match`` reports about a pair: the :class:`PairResult` fields and
    the relative pose. ``inliers``: M bool, always within the network-kept set (the robust
    estimator's; with ``robust="none"`` those of the no-RANSAC pose; with
    ``robust="network"`` the network-kept set itself); ``E``, ``F``, ``R``: 3 x 3 float64;
    ``t``: 3 (unit); ``x2 ~ K2 (R X1 + t)``, ``p2^T E p1 = 0``.
    """

    kind: ClassVar[str] = "match"

    E: np.ndarray
    F: np.ndarray
    R: np.ndarray
    t: np.ndarray
    pose_method: str
    pose_fallback: str | None
    intrinsics1: Intrinsics
    intrinsics2: Intrinsics
    geometry: PairGeometry | None = None

    @property
    def verified(self) -> bool:
        """Whether the pair passed verification (:mod:`llha_cli.verification`)."""
        return self.geometry is None or self.geometry.verified

    @property
    def confidence(self) -> float | None:
        """The learned verdict's confidence (0-1) that the pose is right, when a model is shipped."""
        return None if self.geometry is None else self.geometry.confidence

    @property
    def rotation_angle_deg(self) -> float:
        return rotation_angle_deg(self.R)

    @property
    def rotation_axis(self) -> np.ndarray:
        """Unit axis of R (x, y, z); (0, 0, 0) for the identity."""
        r = cv2.Rodrigues(self.R)[0].ravel()
        n = np.linalg.norm(r)
        return r / n if n > 1e-12 else np.zeros(3)

    def payload(self) -> dict:
        return {
            "intrinsics": {"K1": self.intrinsics1.to_dict(), "K2": self.intrinsics2.to_dict()},
            "counts": self.counts(),
            "pose": {
                "method": self.pose_method,
                "fallback": self.pose_fallback,
                "R": self.R.tolist(),
                "t": self.t.tolist(),
                "rotation_angle_deg": self.rotation_angle_deg,
                "rotation_axis": self.rotation_axis.tolist(),
                "E": self.E.tolist(),
                "F": self.F.tolist(),
            },
            "geometry": self.geometry.to_dict() if self.geometry is not None else None,
        }


class Matcher:
    """Keeps the network and the SIFT / pose settings; matches many pairs.

    ``weights``: a checkpoint (default: :func:`checkpoint.default_weights_path`, which
    honours ``$LLHA_WEIGHTS``); ``robust``: ``auto`` (PoseLib when installed, else
    MAGSAC), ``none`` (no RANSAC: the deterministic ranked multi-start pose from the
    network's scores, :func:`robust.pose_from_network_ranked`), ``network`` (the spec's:
    the network's own E), ``ransac``, ``magsac`` or ``poselib`` (optional extra); ``threshold``: a match is kept
    by the network when its logit is above it; ``max_size``: downscale images whose long
    side is larger (results stay in original pixels); ``ransac_threshold_px``: the robust
    estimators' inlier threshold in pixels; ``seed``: their RNG seed; ``backend``: the
    network's forward, ``auto`` (numpy on the CPU, torch on a GPU), ``numpy`` or ``torch``;
    ``uncalibrated``: what PoseLib fits when an image has no intrinsics (no K given, no
    EXIF focal length): ``prior`` (E with f = 1.2 max(w, h)), ``shared-focal`` (one unknown
    focal length for both images, estimated and reported as the intrinsics),
    ``fundamental`` (F, then the pose with the prior K) or ``auto`` (chosen by
    measurement: the shared-focal fit when it rotates at least 2 degrees, else E with the
    prior focal).
    """

    def __init__(self, config: MatcherConfig | str | Path | None = None, **options):
        from . import __version__
        from .checkpoint import default_weights_path, file_sha256, load_network, resolve_backend

        if isinstance(config, (str, Path)):  # Matcher("w.safetensors", ...): 0.3's first argument, the weights
            config, options = None, {"weights": config, **options}
        elif config is not None and not isinstance(config, MatcherConfig):
            raise ConfigError(
                f"Matcher: the first argument is a MatcherConfig or a weights path, not {type(config).__name__}"
            )
        if "threshold" in options:  # the 0.3 name of keep_logit
            options["keep_logit"] = options.pop("threshold")
        try:
            config = (config or MatcherConfig()).replace(**options)
        except TypeError as e:  # an unknown keyword
            raise ConfigError(f"Matcher: {e}") from None
        self.config = config
        self.weights = Path(config.weights) if config.weights is not None else default_weights_path()
        try:
            self.backend = resolve_backend(config.backend, config.device)
        except ValueError as e:  # the numpy backend on a GPU, torch not installed
            raise ConfigError(str(e)) from None
        try:
            self.model = load_network(self.weights, config.device, self.backend)
        except LlhaError:
            raise
        except ValueError as e:  # an unavailable device (torch's resolve_device)
            raise ConfigError(str(e)) from None
        self.device = str(config.device)
        self.weights_sha256 = file_sha256(self.weights)
        self.version = __version__
        self.robust = reported_method(config)  # as reported in settings
        self.match_threads = MATCH_THREADS  # threads of the nearest-neighbour search (same result with any)
        self.warnings: list[str] = []
        self.verification = load_verification_model()
        # threadpoolctl's library scan, here rather than on the first pair's critical path
        # (``llha match`` builds the matcher while SIFT runs; resolving ``auto`` imported PoseLib)
        find_blas_libraries()
        if config.robust == "auto" and self.robust != "poselib":
            self.warnings.append(
                "--robust auto fell back to OpenCV MAGSAC: PoseLib is not installed "
                "(pip install poselib), and the pose is less accurate without it"
            )

    # the settings by their 0.3 names
    max_keypoints = property(lambda self: self.config.max_keypoints)
    max_size = property(lambda self: self.config.max_size)
    threshold = property(lambda self: self.config.keep_logit)
    ransac_threshold_px = property(lambda self: self.config.inlier_threshold_px)
    seed = property(lambda self: self.config.seed)
    uncalibrated = property(lambda self: self.config.uncalibrated)

    @property
    def provenance(self) -> dict:
        """What every result records of the matcher that made it."""
        return {
            "weights": str(self.weights),
            "weights_sha256": self.weights_sha256,
            "llha_version": self.version,
            "settings": self.settings,
        }

    @property
    def settings(self) -> dict:
        return {
            "max_keypoints": self.max_keypoints,
            "max_size": self.max_size,
            "sift_contrast": self.config.sift_contrast,
            "descriptors": self.config.descriptors,
            "sift_offset_px": OPENCV_SIFT_OFFSET_PX,  # subtracted from OpenCV's keypoints
            "candidates": self.config.candidates,
            "robust": self.robust,
            "threshold": self.threshold,
            "ransac_threshold_px": self.ransac_threshold_px,
            "refine_scale_px": self.config.refine_scale_px,
            "guided_refinement": self.config.guided_refinement,
            "seed": self.seed,
            "device": str(self.device),
            "backend": self.backend,
            "uncalibrated": self.uncalibrated,
            "nn_search": self.config.nn_search,
            "nn_probes": DEFAULT_PROBES if self.config.nn_search == "approximate" else None,
            "ransac_iterations": self.config.ransac_iterations,
            "min_verified_inliers": self.config.min_verified_inliers,
            "prior_focal_factor": self.config.prior_focal_factor,
            "camera_focal_factors": self.config.camera_focal_factors,
            "min_matches": MIN_MATCHES,
            "model": self.model.config.to_dict(),
        }

    def extract(self, img: ImageInput | LoadedImage, name: str | None = None, keep_image: bool = True) -> ImageFeatures:
        """:func:`extract_features` with this matcher's SIFT and downscale settings."""
        return extract_features(img, name=name, keep_image=keep_image, **self.config.extraction)

    def _default_intrinsics(self, f: ImageFeatures) -> Intrinsics:
        """The image's EXIF or prior intrinsics, the prior with this matcher's focal factor for its size."""
        factor = self.config.focal_factor_of(f.original_size)
        if factor is None or f.default_intrinsics.source != "prior":
            return f.default_intrinsics
        return noted_prior_intrinsics(f.path or f.name, *f.original_size, factor)

    def _intrinsics(
        self, f1: ImageFeatures, f2: ImageFeatures, K1: IntrinsicsInput, K2: IntrinsicsInput
    ) -> tuple[Intrinsics, Intrinsics]:
        intr1 = load_intrinsics(K1, what="--K") if K1 is not None else self._default_intrinsics(f1)
        if K2 is not None:
            intr2 = load_intrinsics(K2, what="--K2")
        else:  # one K given: the same camera took both photos
            intr2 = intr1 if K1 is not None else self._default_intrinsics(f2)
        return intr1.for_image_size(*f1.original_size), intr2.for_image_size(*f2.original_size)

    def default_intrinsics(self, f1: ImageFeatures, f2: ImageFeatures) -> tuple[Intrinsics, Intrinsics]:
        """The intrinsics :meth:`match_features` uses when no K is given (EXIF or the prior,
        with this matcher's focal factor), at each image's size."""
        return self._intrinsics(f1, f2, None, None)

    def _nearest_neighbours(self, f1: ImageFeatures, f2: ImageFeatures) -> Matches:
        """Every image-1 descriptor's nearest neighbour in image 2, by the config's ``nn_search``."""
        if self.config.nn_search == "exact":
            return match_nearest_neighbour(f1.descriptors, f2.descriptors, self.match_threads)
        if f2.cell_index is None:  # once per image; two threads racing build the same index
            f2.cell_index = build_cell_index(f2.descriptors)
        return match_nearest_neighbour_cells(f1.descriptors, f2.cell_index)

    def score_matches(
        self, f1: ImageFeatures, f2: ImageFeatures, intr1: Intrinsics, intr2: Intrinsics
    ) -> ScoredMatches:
        """Nearest-neighbour matches of two extracted images, scored by the network (the
        shared first half of :meth:`match_features` and :meth:`register_features`)."""
        pair = f"{f1.name} / {f2.name}"
        t0 = time.perf_counter()
        nn = self._nearest_neighbours(f1, f2)
        if self.config.candidates != "all":
            nn = nn.subset(candidate_mask(nn.ratio, nn.mutual, self.config.candidates))
        t_match = time.perf_counter() - t0
        if len(nn) < MIN_MATCHES:
            raise PipelineError(f"{pair}: only {len(nn)} matches (need at least {MIN_MATCHES})")
        pts1 = intr1.undistort(f1.keypoints[nn.idx1])
        pts2 = intr2.undistort(f2.keypoints[nn.idx2])
        corr = np.concatenate([normalize_keypoints(pts1, intr1.K), normalize_keypoints(pts2, intr2.K)], 1)
        if not np.all(np.isfinite(corr)):
            raise PipelineError(f"{pair}: undistortion gave non-finite points (check the distortion coefficients)")
        t0 = time.perf_counter()
        prior = prior_residual(corr, nn.ratio, intr1.K, intr2.K) if self.model.config.reads_prior else None
        logits, E_net = self.model.score(corr, side_information(nn, f1.scale_angle, f2.scale_angle, prior))
        return ScoredMatches(nn, pts1, pts2, corr, logits, E_net, t_match, time.perf_counter() - t0)

    @single_threaded
    def register_features(self, f1: ImageFeatures, f2: ImageFeatures, model: str = "homography",
                          threshold_px: float = DEFAULT_REGISTER_THRESHOLD_PX) -> RegistrationResult:  # fmt: skip
        """Register image 1 onto image 2 with a 2D transform (``affine`` or ``homography``,
        :data:`llha_cli.registration.TRANSFORMS`) fitted to the network-kept matches."""
        scored = self.score_matches(f1, f2, *self.default_intrinsics(f1, f2))
        return register_scored(f1, f2, scored, model, threshold_px, self.config.keep_logit, self.provenance)

    def register(self, img1: ImageInput, img2: ImageInput, model: str = "homography",
                 threshold_px: float = DEFAULT_REGISTER_THRESHOLD_PX) -> RegistrationResult:  # fmt: skip
        """Extract both images and register image 1 onto image 2 (see :meth:`register_features`)."""
        f1, f2 = extract_pair(img1, img2, **self.config.extraction)
        return self.register_features(f1, f2, model, threshold_px)

    @single_threaded
    def match_features(
        self, f1: ImageFeatures, f2: ImageFeatures, K1: IntrinsicsInput = None, K2: IntrinsicsInput = None
    ) -> MatchResult:
        """Match two extracted images. ``K1`` applies to both images unless ``K2`` is
        given; without any, each image's EXIF / prior intrinsics are used."""
        pair = f"{f1.name} / {f2.name}"
        intr1, intr2 = self._intrinsics(f1, f2, K1, K2)
        scored = self.score_matches(f1, f2, intr1, intr2)
        pts1, pts2, corr, logits, E_net = scored.points1, scored.points2, scored.corr, scored.logits, scored.E_network
        t_match, t_net = scored.matching_s, scored.network_s

        t0 = time.perf_counter()
        pose = estimate_pair_pose(corr, logits, E_net, intr1, intr2, self.config, pair)
        network_inliers = pose.network_inliers
        est, inliers, method, fallback = pose.estimate, pose.inliers, pose.method, pose.fallback
        intr1, intr2 = pose.intrinsics1, pose.intrinsics2
        E = np.asarray(est.E, np.float64)
        E = E / np.linalg.norm(E)  # OpenCV scales E[2, 2] = 1; report unit Frobenius norm like F
        R = np.asarray(est.R, np.float64)
        t = np.asarray(est.t, np.float64).reshape(3)
        F = fundamental_from_essential(E, intr1.K, intr2.K)
        inliers = np.asarray(inliers, bool)
        m = scored.matches
        features = verification_features(logits, m.ratio, m.mutual, network_inliers, inliers)
        verdict = {"min_verified_inliers": self.config.min_verified_inliers}
        if self.verification is not None:
            verdict.update(
                confidence=self.verification.confidence(features), min_confidence=self.verification.threshold
            )
        geometry = classify_pair(pts1, pts2, inliers, intr1.K, intr2.K, R, t, **verdict)
        geometry.verification_features = dict(zip(VERIFICATION_FEATURES, map(float, features)))
        t_pose = time.perf_counter() - t0
        warnings = list(self.warnings) + list(intr1.notes) + [n for n in intr2.notes if n not in intr1.notes]
        if fallback:
            warnings.append(f"{pair}: {fallback}")
        if geometry.warning:
            warnings.append(f"{pair}: {geometry.warning}")
        timings = stage_timings(f1, f2, matching=t_match, network=t_net, pose=t_pose)
        return MatchResult(
            **pair_fields(f1, f2, scored, network_inliers, inliers, self.provenance),
            timings=timings,
            warnings=warnings,
            geometry=geometry,
            E=E,
            F=F,
            R=R,
            t=t,
            pose_method=method,
            pose_fallback=fallback,
            intrinsics1=intr1,
            intrinsics2=intr2,
        )

    def match(
        self, img1: ImageInput, img2: ImageInput, K1: IntrinsicsInput = None, K2: IntrinsicsInput = None
    ) -> MatchResult:
        """Extract both images (one after the other, on a background thread) and match them
        (see :meth:`match_features`)."""
        f1, f2 = extract_pair(img1, img2, **self.config.extraction)
        return self.match_features(f1, f2, K1, K2)


def match_pair(
    img1: ImageInput, img2: ImageInput, K1: IntrinsicsInput = None, K2: IntrinsicsInput = None, **matcher_kwargs
) -> MatchResult:
    """One-shot :meth:`Matcher.match` (builds a :class:`Matcher` from ``matcher_kwargs``)."""
    return Matcher(**matcher_kwargs).match(img1, img2, K1, K2)
