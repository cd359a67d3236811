"""Every option shared by ``match``, ``register`` and ``batch``, declared once.

One name per quantity: ``--keep-logit`` is the network's cutoff (a logit),
``--ransac-threshold`` the pose estimator's inlier threshold and ``--transform-threshold``
the 2D transform fit's (both pixels). 0.3's names (``--threshold``, ``--threshold-px``,
``--register-threshold``) still work for this release, with a deprecation line.
"""

from __future__ import annotations

import functools
import inspect
import typing
from pathlib import Path
from typing import Annotated, Optional

import typer

from ..defaults import (
    COLMAP_CAMERA_MODELS,
    DEFAULT_DESCRIPTORS,
    DEFAULT_MAX_KEYPOINTS,
    DEFAULT_RANSAC_THRESHOLD_PX,
    DEFAULT_REFINE_SCALE_PX,
    DEFAULT_ROBUST,
    DEFAULT_SIFT_CONTRAST,
    DESCRIPTOR_KINDS,
    GUIDED_REFINEMENT,
    MAPPING_CANDIDATES,
    MAPPING_GUIDED_REFINEMENT,
    MAPPING_MAX_KEYPOINTS,
    MAPPING_MIN_VERIFIED_INLIERS,
    MAPPING_NN_SEARCH,
    MAPPING_RANSAC_ITERATIONS,
    MAPPING_RANSAC_THRESHOLD_PX,
    MAPPING_REFINE_SCALE_PX,
    MAPPING_UNCALIBRATED,
    NN_SEARCHES,
    OTHER_FITS_THRESHOLD_PX,
)
from ..errors import ConfigError
from .common import BACKEND_HELP, K_HELP, ROBUST_HELP, UNCALIBRATED_HELP, WEIGHTS_HELP, check_weights_file, fail, warn

KOption = Annotated[Optional[str], typer.Option("--K", help=K_HELP)]
K2Option = Annotated[
    Optional[str], typer.Option("--K2", help="Intrinsics of the second image(s) when they differ (same forms).")
]
CameraId = Annotated[Optional[int], typer.Option("--camera-id", help="COLMAP camera id in --K (default: the first).")]
CameraId2 = Annotated[Optional[int], typer.Option("--camera-id2", help="COLMAP camera id of the second image(s).")]
Weights = Annotated[Optional[Path], typer.Option("--weights", help=WEIGHTS_HELP)]
ColmapCamera = Annotated[
    str,
    typer.Option(
        "--colmap-camera",
        help="--colmap-db: how a camera given without distortion is written: radial (SIMPLE_RADIAL, k1 = 0, "
        "refined by COLMAP's bundle adjustment, as COLMAP's own extractor writes it; a camera with fx != fy stays "
        "PINHOLE) or as-given (PINHOLE). Cameras from a COLMAP file or with distortion are written as given.",
    ),
]


def check_colmap_camera(value: str) -> str:
    if value not in COLMAP_CAMERA_MODELS:
        fail(f"--colmap-camera {value!r}: choose from {', '.join(COLMAP_CAMERA_MODELS)}")
    return value


Device = Annotated[str, typer.Option("--device", help="Device for the network (cpu, cuda, cuda:0, mps).")]
Backend = Annotated[str, typer.Option("--backend", help=BACKEND_HELP)]
Uncalibrated = Annotated[
    Optional[str],
    typer.Option(
        "--uncalibrated", help=f"{UNCALIBRATED_HELP} Default auto; {MAPPING_UNCALIBRATED} for batch --colmap-db."
    ),
]
MaxKeypoints = Annotated[
    Optional[int],
    typer.Option(
        "--max-keypoints",
        help=f"SIFT keypoints per image (default {DEFAULT_MAX_KEYPOINTS}; {MAPPING_MAX_KEYPOINTS} for batch "
        "--colmap-db).",
        show_default=False,
    ),
]
SiftContrast = Annotated[
    float,
    typer.Option(
        "--sift-contrast",
        help="SIFT contrast threshold: weaker keypoints are not detected (default "
        f"{DEFAULT_SIFT_CONTRAST:g}: every image fills --max-keypoints; higher is faster on texture-poor photos).",
        show_default=False,
    ),
]
Descriptors = Annotated[
    str,
    typer.Option(
        "--descriptors",
        help=f"What nearest neighbours are searched on: {' or '.join(DESCRIPTOR_KINDS)} (L1-normalised, square "
        f"root). Default {DEFAULT_DESCRIPTORS}, for batch --colmap-db too.",
        show_default=False,
    ),
]
Candidates = Annotated[
    Optional[str],
    typer.Option(
        "--candidates",
        help="Which nearest-neighbour matches the network scores: all, or mutual-or-ratio (mutual ones and "
        f"those with ratio < 0.9: about half at 8000 keypoints). Default all; {MAPPING_CANDIDATES} for batch "
        "--colmap-db.",
        show_default=False,
    ),
]
NnSearch = Annotated[
    Optional[str],
    typer.Option(
        "--nn-search",
        help=f"Nearest-neighbour search: {' or '.join(NN_SEARCHES)} (k-means cells, several times faster at "
        f"thousands of keypoints). Default exact; {MAPPING_NN_SEARCH} for batch --colmap-db.",
        show_default=False,
    ),
]
MaxSize = Annotated[
    Optional[int],
    typer.Option("--max-size", help="Downscale images whose long side is larger (results stay in original pixels)."),
]
Robust = Annotated[str, typer.Option("--robust", help=ROBUST_HELP)]
KeepLogit = Annotated[
    float, typer.Option("--keep-logit", help="The network keeps a match when its logit is above this.")
]
DeprecatedThreshold = Annotated[
    Optional[float], typer.Option("--threshold", hidden=True, help="Deprecated: --keep-logit.")
]
RansacThreshold = Annotated[
    Optional[float],
    typer.Option(
        "--ransac-threshold",
        help=f"Robust estimator inlier threshold, pixels (default {DEFAULT_RANSAC_THRESHOLD_PX:g} for PoseLib, "
        f"{OTHER_FITS_THRESHOLD_PX:g} for OpenCV's ransac / magsac; {MAPPING_RANSAC_THRESHOLD_PX:g} for batch "
        "--colmap-db).",
        show_default=False,
    ),
]
RefineScale = Annotated[
    Optional[float],
    typer.Option(
        "--refine-scale",
        help="Cauchy loss scale, pixels, of PoseLib's final refinement of the pose on its inliers (default "
        f"{DEFAULT_REFINE_SCALE_PX:g}; for batch --colmap-db PoseLib's own, half --ransac-threshold).",
        show_default=False,
    ),
]
GuidedRefinement = Annotated[
    Optional[bool],
    typer.Option(
        "--guided-refinement/--no-guided-refinement",
        help="Refine PoseLib's pose once more on every match within the inlier threshold of it, kept by the "
        "network or not (PoseLib's pose of pairs with intrinsics; default on, off for batch --colmap-db).",
        show_default=False,
    ),
]
RansacIterations = Annotated[
    Optional[int],
    typer.Option(
        "--ransac-iterations",
        help="Most RANSAC iterations per pair (default: the estimator's own, 20000 for PoseLib, 1000 for "
        f"OpenCV; {MAPPING_RANSAC_ITERATIONS} for PoseLib in batch --colmap-db).",
    ),
]
MinVerifiedInliers = Annotated[
    Optional[int],
    typer.Option(
        "--min-verified-inliers",
        help="A pair with fewer pose inliers is not verified, whatever its confidence (default 30 under the learned "
        "verdict, 50 without it; "
        f"{MAPPING_MIN_VERIFIED_INLIERS} for batch --colmap-db, where 8000 keypoints leave more chance inliers).",
        show_default=False,
    ),
]
TransformThreshold = Annotated[
    float, typer.Option("--transform-threshold", help="Inlier threshold of the 2D transform fit (register), pixels.")
]
DeprecatedTransformThreshold = Annotated[
    Optional[float], typer.Option("--threshold-px", "--register-threshold", hidden=True,
                                  help="Deprecated: --transform-threshold.")
]  # fmt: skip
Seed = Annotated[int, typer.Option("--seed", help="Robust estimator seed (0 to 2147483647).")]
AsJson = Annotated[bool, typer.Option("--json", help="Print the result as one JSON document on stdout.")]
Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="No human summary on stderr.")]


def renamed(value: float, old_value: Optional[float], old_names: str, new_name: str) -> float:
    """The option's value, or the value given under its 0.3 name (``old_value``, not None),
    with a deprecation line."""
    if old_value is None:
        return value
    warn(f"{old_names} deprecated: use {new_name}")
    return old_value


def transform_threshold(value: float, old_value: Optional[float]) -> float:
    """``--transform-threshold`` of register and batch (see :func:`renamed`)."""
    return renamed(value, old_value, "--threshold-px / --register-threshold are", "--transform-threshold")


# The MatcherConfig options, declared once: (name, annotation, default); POSE_OPTIONS only
# where a relative pose is estimated (match, batch), not for register.
MATCHER_OPTIONS = (
    ("weights", Weights, None),
    ("device", Device, "cpu"),
    ("backend", Backend, "auto"),
    ("uncalibrated", Uncalibrated, None),
    ("max_keypoints", MaxKeypoints, None),
    ("max_size", MaxSize, None),
    ("sift_contrast", SiftContrast, DEFAULT_SIFT_CONTRAST),
    ("descriptors", Descriptors, DEFAULT_DESCRIPTORS),
    ("nn_search", NnSearch, None),
    ("candidates", Candidates, None),
    ("robust", Robust, DEFAULT_ROBUST),
    ("keep_logit", KeepLogit, 0.0),
    ("threshold", DeprecatedThreshold, None),
    ("ransac_threshold", RansacThreshold, None),
    ("refine_scale", RefineScale, None),
    ("guided_refinement", GuidedRefinement, None),
    ("ransac_iterations", RansacIterations, None),
    ("min_verified_inliers", MinVerifiedInliers, None),
    ("seed", Seed, 0),
)
POSE_OPTIONS = ("uncalibrated", "robust", "ransac_threshold", "refine_scale", "guided_refinement",
                "ransac_iterations", "min_verified_inliers")  # fmt: skip


def with_matcher_options(pose: bool = True, mapping: bool = False):
    """Decorator for a command taking ``config``: adds the :data:`MATCHER_OPTIONS` (without
    :data:`POSE_OPTIONS` unless ``pose``) to its options and calls it with the checked
    :class:`~llha_cli.matcher_config.MatcherConfig` (a bad value is a one-line failure
    before the command body runs). With ``mapping`` (``llha batch``), a run that writes
    ``--colmap-db`` (a map is wanted) takes the mapping defaults for the options not given:
    :data:`MAPPING_MAX_KEYPOINTS`, :data:`MAPPING_NN_SEARCH`, :data:`MAPPING_CANDIDATES`,
    :data:`MAPPING_UNCALIBRATED`, :data:`MAPPING_RANSAC_ITERATIONS`, :data:`MAPPING_RANSAC_THRESHOLD_PX`,
    :data:`MAPPING_REFINE_SCALE_PX`, :data:`MAPPING_GUIDED_REFINEMENT` and
    :data:`MAPPING_MIN_VERIFIED_INLIERS`; every other run
    :data:`DEFAULT_MAX_KEYPOINTS`, the exact search, every candidate, ``auto``, the estimator's own
    iterations and threshold, :data:`DEFAULT_REFINE_SCALE_PX`, :data:`GUIDED_REFINEMENT` and the verdict's own
    inlier floor
    (so ``llha match --colmap-db`` gives the same pair result as without it)."""
    added = [
        inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=annotation)
        for name, annotation, default in MATCHER_OPTIONS
        if pose or name not in POSE_OPTIONS
    ]
    names = {p.name for p in added}

    def decorate(command):
        signature = inspect.signature(command)
        hints = typing.get_type_hints(command, include_extras=True)  # the command's string annotations, resolved
        own = [p.replace(annotation=hints.get(p.name, p.annotation)) for p in signature.parameters.values()
               if p.name != "config"]  # fmt: skip

        @functools.wraps(command)
        def wrapper(**kwargs):
            options = {name: kwargs.pop(name) for name in list(kwargs) if name in names}
            maps = mapping and bool(kwargs.get("colmap_db"))
            if options.get("max_keypoints") is None:
                options["max_keypoints"] = MAPPING_MAX_KEYPOINTS if maps else DEFAULT_MAX_KEYPOINTS
            if options.get("candidates") is None:
                options["candidates"] = MAPPING_CANDIDATES if maps else "all"
            if options.get("nn_search") is None:
                options["nn_search"] = MAPPING_NN_SEARCH if maps else "exact"
            if options.get("uncalibrated") is None and "uncalibrated" in names:
                options["uncalibrated"] = MAPPING_UNCALIBRATED if maps else "auto"
            if options.get("ransac_iterations") is None and maps and options.get("robust") in ("auto", "poselib"):
                options["ransac_iterations"] = MAPPING_RANSAC_ITERATIONS  # PoseLib's cap; OpenCV keeps its 1000
            if options.get("ransac_threshold") is None and maps:  # else the estimator's own (MatcherConfig)
                options["ransac_threshold"] = MAPPING_RANSAC_THRESHOLD_PX
            if options.get("refine_scale") is None and "refine_scale" in names:
                options["refine_scale"] = MAPPING_REFINE_SCALE_PX if maps else DEFAULT_REFINE_SCALE_PX
            if options.get("guided_refinement") is None and "guided_refinement" in names:
                options["guided_refinement"] = MAPPING_GUIDED_REFINEMENT if maps else GUIDED_REFINEMENT
            if options.get("min_verified_inliers") is None and maps:
                options["min_verified_inliers"] = MAPPING_MIN_VERIFIED_INLIERS
            return command(config=matcher_config(**options), **kwargs)

        wrapper.__signature__ = signature.replace(parameters=own + added)
        return wrapper

    return decorate


def matcher_config(
    weights: Optional[Path] = None,
    device: str = "cpu",
    backend: str = "auto",
    uncalibrated: str = "auto",
    max_keypoints: int = DEFAULT_MAX_KEYPOINTS,
    max_size: Optional[int] = None,
    sift_contrast: float = DEFAULT_SIFT_CONTRAST,
    descriptors: str = DEFAULT_DESCRIPTORS,
    nn_search: str = "exact",
    candidates: str = "all",
    robust: str = DEFAULT_ROBUST,
    keep_logit: float = 0.0,
    threshold: Optional[float] = None,
    ransac_threshold: Optional[float] = None,
    refine_scale: Optional[float] = DEFAULT_REFINE_SCALE_PX,
    guided_refinement: bool = GUIDED_REFINEMENT,
    ransac_iterations: Optional[int] = None,
    min_verified_inliers: Optional[int] = None,
    seed: int = 0,
):
    """The command's :class:`~llha_cli.matcher_config.MatcherConfig` from its options, or a
    one-line failure naming the option (before any image is read or the network loaded)."""
    from ..matcher_config import MatcherConfig

    if weights is not None:
        check_weights_file(weights)
    try:
        keep = renamed(keep_logit, threshold, "--threshold is", "--keep-logit")
        return MatcherConfig(
            weights=weights, device=device, backend=backend, max_keypoints=max_keypoints, max_size=max_size,
            nn_search=nn_search, robust=robust, keep_logit=keep, ransac_threshold_px=ransac_threshold, seed=seed,
            ransac_iterations=ransac_iterations, uncalibrated=uncalibrated, sift_contrast=sift_contrast,
            candidates=candidates, min_verified_inliers=min_verified_inliers, descriptors=descriptors,
            refine_scale_px=refine_scale,
            guided_refinement=guided_refinement,
        )  # fmt: skip
    except ConfigError as e:
        fail(_as_option(str(e)))


_OPTION_NAMES = {
    "max_keypoints": "--max-keypoints",
    "max_size": "--max-size",
    "sift_contrast": "--sift-contrast",
    "descriptors": "--descriptors",
    "nn_search": "--nn-search",
    "candidates": "--candidates",
    "keep_logit": "--keep-logit",
    "ransac_threshold_px": "--ransac-threshold",
    "refine_scale_px": "--refine-scale",
    "ransac_iterations": "--ransac-iterations",
    "min_verified_inliers": "--min-verified-inliers",
    "robust method": "--robust",
    "backend": "--backend",
    "device": "--device",
    "seed": "--seed",
    "uncalibrated model": "--uncalibrated",
}


def _as_option(message: str) -> str:
    """A config error in the CLI's words (``max_keypoints 3: ...`` -> ``--max-keypoints 3: ...``)."""
    for field, option in _OPTION_NAMES.items():
        if message.startswith(field + " "):
            return option + message[len(field) :]
    return message
