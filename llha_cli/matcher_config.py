"""What a :class:`~llha_cli.pipeline.Matcher` does, as one frozen, torch-free value.

Every entry point builds its matcher from a :class:`MatcherConfig`: the CLI commands
(checked before any image is read or the network loaded), ``llha eval`` (a method is a
named config), the benchmarks and the Ray actors (shipped as :meth:`MatcherConfig.to_dict`).
A bad value fails at construction with a one-line :class:`~llha_cli.errors.ConfigError`
naming the option.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from .defaults import (
    CANDIDATE_RULES,
    DEFAULT_DESCRIPTORS,
    DEFAULT_MAX_KEYPOINTS,
    DEFAULT_RANSAC_THRESHOLD_PX,
    DEFAULT_REFINE_SCALE_PX,
    DEFAULT_ROBUST,
    DEFAULT_SIFT_CONTRAST,
    DESCRIPTOR_KINDS,
    GUIDED_REFINEMENT,
    MAX_KEYPOINTS,
    MIN_MATCHES,
    NN_SEARCHES,
    OTHER_FITS_THRESHOLD_PX,
    ROBUST_METHODS,
    UNCALIBRATED_MODELS,
)
from .errors import ConfigError
from .validation import is_integer, is_real_number

BACKENDS = ("auto", "numpy", "torch")
MAX_SEED = 2**31 - 1  # OpenCV's and PoseLib's generators take a 32-bit seed
DEVICE_KINDS = ("cpu", "cuda", "mps")
MIN_FOCAL_FACTOR, MAX_FOCAL_FACTOR = 0.1, 20.0  # the plausible range EXIF focal lengths are held to


def default_ransac_threshold_px(robust: str) -> float:
    """The inlier threshold (pixels) a ``robust`` choice takes when none is given: PoseLib's
    (``auto`` where it is installed, ``poselib``) :data:`~llha_cli.defaults.DEFAULT_RANSAC_THRESHOLD_PX`,
    OpenCV's :data:`~llha_cli.defaults.OTHER_FITS_THRESHOLD_PX` (the no-RANSAC modes use neither)."""
    from .robust import resolve_robust

    return DEFAULT_RANSAC_THRESHOLD_PX if resolve_robust(robust) == "poselib" else OTHER_FITS_THRESHOLD_PX


def check_device_name(device: str) -> None:
    kind, _, index = str(device).partition(":")
    if kind not in DEVICE_KINDS or (index and not index.isdigit()) or str(device).endswith(":"):
        raise ConfigError(f"device {device!r}: unknown device (e.g. cpu, cuda, cuda:0, mps)")


@dataclass(frozen=True)
class MatcherConfig:
    """SIFT, network and pose settings of a matcher (see :class:`~llha_cli.pipeline.Matcher`).

    ``weights``: a checkpoint path, None for ``$LLHA_WEIGHTS`` or the bundled one;
    ``keep_logit``: the network keeps a match when its logit is above it;
    ``ransac_threshold_px``: the robust estimator's inlier threshold in pixels (None: the estimator's own,
    :func:`default_ransac_threshold_px`, read as ``inlier_threshold_px``);
    ``robust``: one of :data:`~llha_cli.defaults.ROBUST_METHODS`; ``uncalibrated``: the
    model for pairs without intrinsics (:data:`~llha_cli.defaults.UNCALIBRATED_MODELS`);
    ``nn_search``: ``exact`` (brute force) or ``approximate`` (k-means cells,
    :mod:`llha_cli.nn_index`: several times faster at thousands of keypoints);
    ``ransac_iterations``: the robust estimator's iteration cap, None for its own (PoseLib
    sampling best first: 20,000; OpenCV: 1,000); ``prior_focal_factor``: the focal length,
    as a multiple of the long side, assumed for images without intrinsics or EXIF (None:
    1.2; ``llha batch --colmap-db`` measures it per camera, :mod:`llha_cli.self_calibration`);
    ``camera_focal_factors``: ``(width, height, factor)`` per image size (as decoded, EXIF orientation
    applied), the focal factor of the images of that size without intrinsics or EXIF, in place of
    ``prior_focal_factor`` (``llha batch --colmap-db`` on a folder of several cameras);
    ``sift_contrast``: OpenCV SIFT's contrast threshold (the default, near 0, fills the
    keypoint budget on every image; higher leaves weak keypoints out: faster on texture-poor
    photos, less accurate on others, see :data:`~llha_cli.defaults.DEFAULT_SIFT_CONTRAST`);
    ``candidates``: which nearest-neighbour matches the network scores
    (:func:`~llha_cli.features.candidate_mask`; ``llha batch --colmap-db``: ``mutual-or-ratio``);
    ``refine_scale_px``: the Cauchy loss scale (pixels) of PoseLib's final refinement of the
    calibrated pose on its inliers (None: PoseLib's own, half ``ransac_threshold_px``;
    ``llha batch --colmap-db``: :data:`~llha_cli.defaults.MAPPING_REFINE_SCALE_PX`, with
    :data:`~llha_cli.defaults.MAPPING_RANSAC_THRESHOLD_PX`);
    ``guided_refinement``: refine the calibrated PoseLib pose once more on every candidate within
    the inlier threshold of it, kept by the network or not
    (:func:`~llha_cli.robust.guided_refinement`; ``llha batch --colmap-db``: off);
    ``descriptors``: what the nearest neighbours are searched on, ``sift`` or ``rootsift``
    (:func:`~llha_cli.features.describe`; the network was trained on SIFT's);
    ``min_verified_inliers``: a pair with fewer pose inliers is not verified, whatever its
    confidence (None: 30, :data:`~llha_cli.two_view.VERDICT_MIN_INLIERS`, under the learned verdict, 50 without it;
    ``llha batch --colmap-db``: :data:`~llha_cli.defaults.MAPPING_MIN_VERIFIED_INLIERS`).
    """

    weights: str | None = None
    device: str = "cpu"
    backend: str = "auto"
    max_keypoints: int = DEFAULT_MAX_KEYPOINTS
    max_size: int | None = None
    robust: str = DEFAULT_ROBUST
    keep_logit: float = 0.0
    ransac_threshold_px: float | None = None
    seed: int = 0
    uncalibrated: str = "auto"
    nn_search: str = "exact"
    ransac_iterations: int | None = None
    prior_focal_factor: float | None = None
    camera_focal_factors: tuple[tuple[int, int, float], ...] = ()  # (width, height, factor)
    sift_contrast: float = DEFAULT_SIFT_CONTRAST
    candidates: str = "all"
    min_verified_inliers: int | None = None
    descriptors: str = DEFAULT_DESCRIPTORS
    refine_scale_px: float | None = DEFAULT_REFINE_SCALE_PX
    guided_refinement: bool = GUIDED_REFINEMENT

    def __post_init__(self):
        if self.weights is not None:
            object.__setattr__(self, "weights", str(self.weights))
        if self.robust not in ROBUST_METHODS:
            raise ConfigError(f"robust method {self.robust!r}: choose from {', '.join(ROBUST_METHODS)}")
        if self.backend not in BACKENDS:
            raise ConfigError(f"backend {self.backend!r}: choose from {', '.join(BACKENDS)}")
        if self.uncalibrated not in UNCALIBRATED_MODELS:
            raise ConfigError(f"uncalibrated model {self.uncalibrated!r}: choose from {', '.join(UNCALIBRATED_MODELS)}")
        if self.candidates not in CANDIDATE_RULES:
            raise ConfigError(f"candidates {self.candidates!r}: choose from {', '.join(CANDIDATE_RULES)}")
        if self.descriptors not in DESCRIPTOR_KINDS:
            raise ConfigError(f"descriptors {self.descriptors!r}: choose from {', '.join(DESCRIPTOR_KINDS)}")
        if self.nn_search not in NN_SEARCHES:
            raise ConfigError(f"nn_search {self.nn_search!r}: choose from {', '.join(NN_SEARCHES)}")
        if not isinstance(self.guided_refinement, bool):
            raise ConfigError(f"guided_refinement {self.guided_refinement!r}: must be True or False")
        check_device_name(self.device)
        _check_int("max_keypoints", self.max_keypoints, MIN_MATCHES, MAX_KEYPOINTS)
        if self.max_size is not None:
            _check_int("max_size", self.max_size, 16)
        if self.ransac_iterations is not None:
            _check_int("ransac_iterations", self.ransac_iterations, 1, MAX_SEED)  # a C int in OpenCV and PoseLib
        _check_int("seed", self.seed, 0, MAX_SEED)
        if self.min_verified_inliers is not None:
            _check_int("min_verified_inliers", self.min_verified_inliers, 0)
        if self.prior_focal_factor is not None and not (
            is_real_number(self.prior_focal_factor) and MIN_FOCAL_FACTOR <= self.prior_focal_factor <= MAX_FOCAL_FACTOR
        ):
            raise ConfigError(
                f"prior_focal_factor {self.prior_focal_factor!r}: must be a number between {MIN_FOCAL_FACTOR} and "
                f"{MAX_FOCAL_FACTOR} (the focal length over the image's long side)"
            )
        object.__setattr__(self, "camera_focal_factors", _checked_camera_factors(self.camera_focal_factors))
        if not (is_real_number(self.sift_contrast) and 0 < self.sift_contrast < 1):
            raise ConfigError(f"sift_contrast {self.sift_contrast!r}: must be a number between 0 and 1 (exclusive)")
        if not is_real_number(self.keep_logit):
            raise ConfigError(f"keep_logit {self.keep_logit!r}: must be a finite number (a logit)")
        check_pixels("ransac_threshold_px", self.ransac_threshold_px, optional=True)
        check_pixels("refine_scale_px", self.refine_scale_px, optional=True)
        for name in ("max_keypoints", "max_size", "ransac_iterations", "seed", "min_verified_inliers"):
            if getattr(self, name) is not None:  # numpy integers in, plain ints stored (the document is JSON)
                object.__setattr__(self, name, int(getattr(self, name)))
        for name in ("keep_logit", "ransac_threshold_px", "refine_scale_px", "sift_contrast", "prior_focal_factor"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, float(getattr(self, name)))
        if self.robust == "poselib":
            from .robust import poselib_available

            if not poselib_available():
                raise ConfigError("robust method 'poselib' needs PoseLib, which is not installed: pip install poselib")

    def focal_factor_of(self, size: tuple[int, int]) -> float | None:
        """The focal factor of an image of ``size`` (w, h) without intrinsics or EXIF: its size's
        entry of ``camera_focal_factors``, else ``prior_focal_factor`` (None: the prior's 1.2)."""
        for width, height, factor in self.camera_focal_factors:
            if (width, height) == tuple(size):
                return factor
        return self.prior_focal_factor

    @property
    def inlier_threshold_px(self) -> float:
        """The calibrated pose's inlier threshold: ``ransac_threshold_px``, or when it is None the
        ``robust`` estimator's own (:func:`default_ransac_threshold_px`)."""
        if self.ransac_threshold_px is not None:
            return float(self.ransac_threshold_px)
        return default_ransac_threshold_px(self.robust)

    @property
    def other_fits_threshold_px(self) -> float:
        """The threshold of the fits without intrinsics and of the pure-rotation fallback:
        ``ransac_threshold_px``, or when it is None :data:`~llha_cli.defaults.OTHER_FITS_THRESHOLD_PX`."""
        return OTHER_FITS_THRESHOLD_PX if self.ransac_threshold_px is None else float(self.ransac_threshold_px)

    @property
    def extraction(self) -> dict[str, Any]:
        """The SIFT settings as keyword arguments of :func:`~llha_cli.extraction.extract_features`
        and :func:`~llha_cli.extraction.extract_pair`."""
        return {
            "max_keypoints": self.max_keypoints,
            "max_size": self.max_size,
            "contrast_threshold": self.sift_contrast,
            "descriptors": self.descriptors,
        }

    def replace(self, **changes) -> "MatcherConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "MatcherConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ConfigError(f"unknown matcher option(s): {', '.join(sorted(unknown))}")
        return cls(**d)


def check_pixels(name: str, value, optional: bool = False) -> None:
    """Raise :class:`ConfigError` unless ``value`` is a positive finite number of pixels (or
    None with ``optional``)."""
    if optional and value is None:
        return
    if not (is_real_number(value) and value > 0):
        raise ConfigError(f"{name} {value!r}: must be a positive number of pixels")


def _check_int(name: str, value, minimum: int, maximum: int | None = None) -> None:
    if not is_integer(value):
        raise ConfigError(f"{name} {value!r}: must be an integer")
    if value < minimum or (maximum is not None and value > maximum):
        bound = f"between {minimum} and {maximum}" if maximum is not None else f"at least {minimum}"
        raise ConfigError(f"{name} {value}: must be {bound}")


def _checked_camera_factors(entries) -> tuple[tuple[int, int, float], ...]:
    """``camera_focal_factors`` as sorted ``(width, height, factor)`` tuples of plain numbers (a JSON
    document gives lists), one entry a size; a ConfigError names a bad entry."""
    out = {}
    if isinstance(entries, (str, bytes)) or not hasattr(entries, "__iter__"):
        raise ConfigError(f"camera_focal_factors {entries!r}: must be a sequence of (width, height, factor)")
    for entry in entries:
        try:
            width, height, factor = entry
            ok = is_integer(width) and is_integer(height) and width > 0 and height > 0
            ok = ok and is_real_number(factor) and MIN_FOCAL_FACTOR <= factor <= MAX_FOCAL_FACTOR
        except (TypeError, ValueError):
            ok = False
        if not ok or (int(width), int(height)) in out:
            raise ConfigError(
                f"camera_focal_factors entry {entry!r}: must be (width, height, factor) with sizes in pixels, "
                f"one entry a size, and a factor between {MIN_FOCAL_FACTOR} and {MAX_FOCAL_FACTOR}"
            )
        out[(int(width), int(height))] = float(factor)
    return tuple((width, height, factor) for (width, height), factor in sorted(out.items()))
