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

import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Union

import cv2
import numpy as np

from .camera import Intrinsics, default_intrinsics, load_intrinsics, noted_prior_intrinsics
from .defaults import (
    DEFAULT_MAX_KEYPOINTS,
    DEFAULT_REGISTER_THRESHOLD_PX,
    DEFAULT_SIFT_CONTRAST,
    MIN_MATCHES,
    OPENCV_SIFT_OFFSET_PX,
)
from .errors import ConfigError, LlhaError, PipelineError
from .features import (
    MATCH_THREADS,
    Matches,
    candidate_mask,
    detect_sift,
    match_nearest_neighbour,
    side_information,
)
from .geometry import fundamental_from_essential, keypoints_to_size, normalize_keypoints, rotation_angle_deg
from .images import LoadedImage, image_from_array, load_image
from .matcher_config import MatcherConfig
from .nn_index import build_cell_index, match_nearest_neighbour_cells
from .pose_policy import estimate_pair_pose, reported_method
from .registration import RegistrationResult, register_scored
from .scoring import ImageFeatures, PairResult, ScoredMatches, pair_fields, stage_timings
from .threads import find_blas_libraries, single_threaded
from .two_view import PairGeometry, classify_pair
from .verification import FEATURES as VERIFICATION_FEATURES
from .verification import load_verification_model, verification_features

# torch is imported only for the torch backend (a GPU, or asked for): on the CPU the
# network runs in numpy (llha_cli.numpy_model), so a single pair does not pay the second
# or so of ``import torch``.

ImageInput = Union[str, Path, np.ndarray]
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


def load_input(img: "ImageInput | LoadedImage", max_size: int | None = None, name: str | None = None) -> "LoadedInput":
    """Decode one input (a path, an array or a :class:`LoadedImage`); raises ImageError."""
    t0 = time.perf_counter()
    path = None
    if isinstance(img, LoadedImage):
        loaded = img
    elif isinstance(img, (str, Path)):
        path = str(img)
        loaded = load_image(img, max_size)
    else:
        loaded = image_from_array(img, name or "<array>", max_size)
    return LoadedInput(loaded, path, name or loaded.source, time.perf_counter() - t0)


@dataclass
class LoadedInput:
    """A decoded input before SIFT: the image, its file (None for arrays), name, decode seconds."""

    image: LoadedImage
    path: str | None
    name: str
    load_s: float

    @property
    def pixels(self) -> int:
        return int(self.image.gray.size)


def detect_features(
    inp: LoadedInput,
    max_keypoints: int = DEFAULT_MAX_KEYPOINTS,
    keep_image: bool = True,
    contrast_threshold: float = DEFAULT_SIFT_CONTRAST,
) -> ImageFeatures:
    """SIFT of a decoded input, keypoints mapped back to original pixels; raises
    PipelineError when there are none."""
    loaded = inp.image
    t1 = time.perf_counter()
    feats = detect_sift(loaded.gray, max_keypoints, contrast_threshold)
    sift_s = time.perf_counter() - t1
    if len(feats) == 0:
        raise PipelineError(f"{inp.name}: no keypoints found (blank or textureless image)")
    kpts = keypoints_to_size(feats.keypoints, loaded.size, loaded.original_size)
    scale_angle = feats.scale_angle * np.array([loaded.original_size[0] / loaded.size[0], 1], np.float32)
    intr = default_intrinsics(inp.path, *loaded.original_size)
    return ImageFeatures(
        inp.name,
        inp.path,
        kpts.astype(np.float32),
        feats.descriptors,
        loaded.original_size,
        loaded.size,
        intr,
        inp.load_s,
        sift_s,
        loaded if keep_image else None,
        scale_angle=scale_angle,
    )


def extract_features(
    img: "ImageInput | LoadedImage",
    max_keypoints: int = DEFAULT_MAX_KEYPOINTS,
    max_size: int | None = None,
    name: str | None = None,
    keep_image: bool = True,
    contrast_threshold: float = DEFAULT_SIFT_CONTRAST,
) -> ImageFeatures:
    """Load one image (a path, an array or a :class:`LoadedImage`) and detect SIFT, keypoints
    mapped back to original pixels (``contrast_threshold``: OpenCV SIFT's, see
    :func:`~llha_cli.features.detect_sift`). Raises ImageError (unusable image) or
    PipelineError (no keypoints)."""
    return detect_features(load_input(img, max_size, name), max_keypoints, keep_image, contrast_threshold)


@dataclass
class PendingPair:
    """Two images being extracted on background threads (:func:`extract_pair_async`)."""

    futures: tuple[Future, Future]

    def result(self) -> tuple[ImageFeatures, ImageFeatures]:
        """Wait for both; image 1's error is raised first."""
        return self.futures[0].result(), self.futures[1].result()


# OpenCV's SIFT holds a float pyramid of the image doubled in size, about 250 bytes per
# input pixel: above this many pixels together a pair's two SIFTs run one after the other
PAIR_SIFT_PIXEL_BUDGET = 2_100_000  # two images of up to ~1 MP (e.g. 1280 x 800) side by side


class ExtractionSkipped(Exception):
    """:func:`extract_pair_async` decoded a pair larger than its ``max_pixels`` and did not SIFT it."""


def _run_into(future: Future, fn, *args) -> None:
    """Run ``fn(*args)`` and set its result or exception on ``future``."""
    try:
        future.set_result(fn(*args))
    except Exception as e:  # handed to the caller through the future
        future.set_exception(e)


def extract_pair_async(
    img1: "ImageInput | LoadedImage",
    img2: "ImageInput | LoadedImage",
    max_keypoints: int = DEFAULT_MAX_KEYPOINTS,
    max_size: int | None = None,
    names: tuple[str | None, str | None] = (None, None),
    keep_image: bool = True,
    contrast_threshold: float = DEFAULT_SIFT_CONTRAST,
    max_pixels: int | None = None,
) -> PendingPair:
    """Start :func:`extract_features` of both images in the background and return at once
    (the caller can load the network meanwhile). With ``max_pixels``, a pair whose decoded
    images hold more pixels together is not SIFTed: both results raise :class:`ExtractionSkipped`.

    Both are decoded first; when their pixels fit :data:`PAIR_SIFT_PIXEL_BUDGET` their SIFT
    runs on two threads (OpenCV's SIFT does not keep 2 cores busy on its own: two 1536 px
    images took 767 ms this way against 895 ms one after the other), else one after the
    other on one thread: the second then reuses the memory the first freed
    (on two threads glibc keeps it in the first thread's arena, and the peak doubles: two
    1.5-megapixel images peaked at 893 MiB against 480 MiB, ``bench_process.py``)."""
    futures = (Future(), Future())

    def work():
        try:
            extract_both()
        except BaseException as e:  # e.g. no thread to start: never leave the caller waiting
            for f in futures:
                if not f.done():
                    f.set_exception(e)

    def extract_both():
        inputs = []
        for img, name in ((img1, names[0]), (img2, names[1])):
            try:
                inputs.append(load_input(img, max_size, name))
            except Exception as e:
                inputs.append(e)
        failed = next((e for e in inputs if isinstance(e, Exception)), None)
        if failed is not None:  # the pair cannot be matched: no SIFT, the first error for both
            for inp, f in zip(inputs, futures):
                f.set_exception(inp if isinstance(inp, Exception) else failed)
            return
        todo = list(zip(inputs, futures))
        pixels = sum(inp.pixels for inp in inputs)
        if max_pixels is not None and pixels > max_pixels:
            for f in futures:
                f.set_exception(ExtractionSkipped(f"{pixels} pixels, more than {max_pixels}"))
            return
        if pixels <= PAIR_SIFT_PIXEL_BUDGET:
            inp, f = todo.pop()
            threading.Thread(target=_run_into, args=(f, detect_features, inp, max_keypoints, keep_image,
                                                     contrast_threshold), name="llha-extract").start()  # fmt: skip
        for inp, f in todo:
            _run_into(f, detect_features, inp, max_keypoints, keep_image, contrast_threshold)

    threading.Thread(target=work, name="llha-extract").start()
    return PendingPair(futures)


def extract_pair(img1: "ImageInput | LoadedImage", img2: "ImageInput | LoadedImage",
                 **options) -> tuple[ImageFeatures, ImageFeatures]:  # fmt: skip
    """:func:`extract_features` of two images (:func:`extract_pair_async`); ``options``: those of
    :func:`extract_pair_async` (``max_keypoints``, ``max_size``, ``names``, ``keep_image``,
    ``contrast_threshold``)."""
    return extract_pair_async(img1, img2, **options).result()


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
    ransac_threshold_px = property(lambda self: self.config.ransac_threshold_px)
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
            "sift_offset_px": OPENCV_SIFT_OFFSET_PX,  # subtracted from OpenCV's keypoints
            "candidates": self.config.candidates,
            "robust": self.robust,
            "threshold": self.threshold,
            "ransac_threshold_px": self.ransac_threshold_px,
            "seed": self.seed,
            "device": str(self.device),
            "backend": self.backend,
            "uncalibrated": self.uncalibrated,
            "nn_search": self.config.nn_search,
            "ransac_iterations": self.config.ransac_iterations,
            "min_verified_inliers": self.config.min_verified_inliers,
            "prior_focal_factor": self.config.prior_focal_factor,
            "min_matches": MIN_MATCHES,
            "model": self.model.config.to_dict(),
        }

    def extract(self, img: ImageInput | LoadedImage, name: str | None = None, keep_image: bool = True) -> ImageFeatures:
        """:func:`extract_features` with this matcher's SIFT and downscale settings."""
        return extract_features(img, name=name, keep_image=keep_image, **self.config.extraction)

    def _default_intrinsics(self, f: ImageFeatures) -> Intrinsics:
        """The image's EXIF or prior intrinsics, the prior with this matcher's focal factor."""
        factor = self.config.prior_focal_factor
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
        logits, E_net = self.model.score(corr, side_information(nn, f1.scale_angle, f2.scale_angle))
        return ScoredMatches(nn, pts1, pts2, corr, logits, E_net, t_match, time.perf_counter() - t0)

    @single_threaded
    def register_features(self, f1: ImageFeatures, f2: ImageFeatures, model: str = "homography",
                          threshold_px: float = DEFAULT_REGISTER_THRESHOLD_PX) -> RegistrationResult:  # fmt: skip
        """Register image 1 onto image 2 with a 2D transform (``affine`` or ``homography``,
        :data:`llha_cli.registration.TRANSFORMS`) fitted to the network-kept matches."""
        scored = self.score_matches(f1, f2, *self._intrinsics(f1, f2, None, None))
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
        """Extract both images (concurrently) and match them (see :meth:`match_features`)."""
        f1, f2 = extract_pair(img1, img2, **self.config.extraction)
        return self.match_features(f1, f2, K1, K2)


def match_pair(
    img1: ImageInput, img2: ImageInput, K1: IntrinsicsInput = None, K2: IntrinsicsInput = None, **matcher_kwargs
) -> MatchResult:
    """One-shot :meth:`Matcher.match` (builds a :class:`Matcher` from ``matcher_kwargs``)."""
    return Matcher(**matcher_kwargs).match(img1, img2, K1, K2)
