"""Scored matches and what every result reports of them: the types and helpers shared by
:mod:`llha_cli.pipeline` (relative pose) and :mod:`llha_cli.registration` (2D transforms),
below both so that neither imports the other's module to get them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .features import Matches

if TYPE_CHECKING:
    from .pipeline import ImageFeatures


@dataclass
class ScoredMatches:
    """Nearest-neighbour matches with the network's scores. ``points1``, ``points2``: M x 2
    undistorted pixels; ``corr``: M x 4 normalised; ``logits``: M; ``E_network``: 3 x 3."""

    matches: Matches
    points1: np.ndarray
    points2: np.ndarray
    corr: np.ndarray
    logits: np.ndarray
    E_network: np.ndarray
    matching_s: float
    network_s: float


MATCH_ARRAYS = ("keypoints1", "keypoints2", "matches", "scores", "network_inliers", "inliers")


def match_counts(result) -> dict:
    """The ``counts`` of a result with the :data:`MATCH_ARRAYS` (a MatchResult or a
    RegistrationResult)."""
    n, inl = len(result.matches), int(np.sum(result.inliers))
    return {
        "keypoints1": len(result.keypoints1),
        "keypoints2": len(result.keypoints2),
        "matches": n,
        "network_inliers": int(np.sum(result.network_inliers)),
        "inliers": inl,
        "inlier_ratio": inl / max(n, 1),
    }


def match_arrays(result) -> dict:
    """The per-keypoint and per-match arrays of a result, as JSON lists."""
    return {name: getattr(result, name).tolist() for name in MATCH_ARRAYS}


def stage_timings(f1: "ImageFeatures", f2: "ImageFeatures", **stages: float) -> dict[str, float]:
    """Seconds per stage of a pair: both images' load and SIFT, then ``stages``, and the total."""
    timings = {"load": f1.load_s + f2.load_s, "sift": f1.sift_s + f2.sift_s, **stages}
    timings["total"] = sum(timings.values())
    return timings
