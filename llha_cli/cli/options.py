"""Every option shared by ``match``, ``register`` and ``batch``, declared once.

One name per quantity: ``--keep-logit`` is the network's cutoff (a logit), thresholds in
pixels end in ``-px`` where they are new and keep their 0.3 names otherwise
(``--ransac-threshold``). ``--threshold`` (0.3's name of ``--keep-logit``) still works
for this release, with a deprecation line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ..defaults import DEFAULT_MAX_KEYPOINTS, DEFAULT_RANSAC_THRESHOLD_PX, DEFAULT_ROBUST
from ..errors import ConfigError
from .common import BACKEND_HELP, K_HELP, ROBUST_HELP, UNCALIBRATED_HELP, WEIGHTS_HELP, fail, warn

KOption = Annotated[Optional[str], typer.Option("--K", help=K_HELP)]
K2Option = Annotated[
    Optional[str], typer.Option("--K2", help="Intrinsics of the second image(s) when they differ (same forms).")
]
CameraId = Annotated[Optional[int], typer.Option("--camera-id", help="COLMAP camera id in --K (default: the first).")]
CameraId2 = Annotated[Optional[int], typer.Option("--camera-id2", help="COLMAP camera id of the second image(s).")]
Weights = Annotated[Optional[Path], typer.Option("--weights", help=WEIGHTS_HELP)]
Device = Annotated[str, typer.Option("--device", help="Device for the network (cpu, cuda, cuda:0, mps).")]
Backend = Annotated[str, typer.Option("--backend", help=BACKEND_HELP)]
Uncalibrated = Annotated[str, typer.Option("--uncalibrated", help=UNCALIBRATED_HELP)]
MaxKeypoints = Annotated[int, typer.Option("--max-keypoints", help="SIFT keypoints per image.")]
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
    float, typer.Option("--ransac-threshold", help="Robust estimator inlier threshold, pixels.")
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

DEFAULTS = {
    "device": "cpu",
    "backend": "auto",
    "uncalibrated": "auto",
    "max_keypoints": DEFAULT_MAX_KEYPOINTS,
    "robust": DEFAULT_ROBUST,
    "keep_logit": 0.0,
    "ransac_threshold": DEFAULT_RANSAC_THRESHOLD_PX,
    "seed": 0,
}


def keep_logit_of(keep_logit: float, threshold: Optional[float]) -> float:
    """``--keep-logit``, or the deprecated ``--threshold`` with a deprecation line."""
    if threshold is None:
        return keep_logit
    warn("--threshold is deprecated and will be removed in 0.5: use --keep-logit")
    return threshold


def transform_threshold_of(value: float, deprecated: Optional[float]) -> float:
    """``--transform-threshold``, or a 0.3 spelling (``--threshold-px`` of register,
    ``--register-threshold`` of batch) with a deprecation line."""
    if deprecated is None:
        return value
    warn("--threshold-px / --register-threshold are deprecated and will be removed in 0.5: use --transform-threshold")
    return deprecated


def matcher_config(
    weights: Optional[Path],
    device: str,
    backend: str,
    max_keypoints: int,
    max_size: Optional[int],
    robust: str,
    keep_logit: float,
    ransac_threshold: float,
    seed: int,
    uncalibrated: str,
):
    """The command's :class:`~llha_cli.matcher_config.MatcherConfig`, or a one-line failure
    naming the option (before any image is read or the network loaded)."""
    from ..matcher_config import MatcherConfig

    try:
        return MatcherConfig(
            weights=None if weights is None else str(weights),
            device=device,
            backend=backend,
            max_keypoints=max_keypoints,
            max_size=max_size,
            robust=robust,
            keep_logit=keep_logit,
            ransac_threshold_px=ransac_threshold,
            seed=seed,
            uncalibrated=uncalibrated,
        )
    except ConfigError as e:
        fail(_as_option(str(e)))


_OPTION_NAMES = {
    "max_keypoints": "--max-keypoints",
    "max_size": "--max-size",
    "keep_logit": "--keep-logit",
    "ransac_threshold_px": "--ransac-threshold",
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
