"""Is the pose of a pair to be trusted? A verdict from the network's scores and the fit.

An inlier count alone cannot tell: 2000 raw nearest-neighbour matches of two unrelated
photos always leave COLMAP's 15 "inliers" by chance, and a few dozen at 1 px. The
signals here (:func:`verification_features`) also say *how* the inliers look: the
network's scores on them, how many of them pass Lowe's ratio test or are mutual nearest
neighbours, and what share of the network-kept matches the pose explains.

The verdict is a logistic model over those features (:class:`VerificationModel`),
fitted by ``python benchmarks/bench_verification.py --fit llha_cli/verification_model.json``
on development positives (a pose error under 10 deg) and negatives (images of two
different scenes) at 2000 keypoints, and shipped with the package; its output is the pair's
``confidence`` (0-1) and ``verified`` is ``confidence >= threshold``. Without the model
file the rule is the inlier count (:data:`~llha_cli.two_view.MIN_VERIFIED_INLIERS`). Under it, a
floor on the inliers (``MatcherConfig.min_verified_inliers``, 30 by default: for mapping since 0.13,
where 8000 keypoints and the mapping candidates let look-alike pairs through the confidence alone,
benchmarks/HISTORY.md, mapping, 0.12-0.13, and a refit with the number of scored matches as a feature did not
do better there; for pairs since 0.23, whose 2 px pose threshold leaves more chance inliers than the 1 px the model was
fitted on, :data:`~llha_cli.two_view.VERDICT_MIN_INLIERS`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from .features import RATIO_TEST_THRESHOLD

FEATURES = (
    "log_inliers",  # log(1 + inliers)
    "log_kept",  # log(1 + network-kept matches)
    "inliers_of_kept",  # inliers / kept
    "inlier_logit",  # mean network logit of the inliers (clipped to [-10, 10])
    "inlier_ratio_test",  # share of the inliers passing Lowe's ratio test
    "inlier_mutual",  # share of the inliers that are mutual nearest neighbours
)
MODEL_FILE = "verification_model.json"


def verification_features(
    logits: np.ndarray, ratio: np.ndarray, mutual: np.ndarray, network_inliers: np.ndarray, inliers: np.ndarray
) -> np.ndarray:
    """The :data:`FEATURES` of one pair (float64, len(FEATURES)). ``logits``, ``ratio``
    (nearest / second-nearest distance), ``mutual``, ``network_inliers`` and ``inliers``:
    one per raw match (M)."""
    inl = np.asarray(inliers, bool)
    n_inl, n_kept = int(inl.sum()), int(np.sum(network_inliers))
    if n_inl:
        logit = float(np.clip(np.mean(np.asarray(logits, np.float64)[inl]), -10, 10))
        ratio_ok = float(np.mean(np.asarray(ratio)[inl] < RATIO_TEST_THRESHOLD))
        mutual_share = float(np.mean(np.asarray(mutual, bool)[inl]))
    else:
        logit, ratio_ok, mutual_share = -10.0, 0.0, 0.0
    return np.array(
        [np.log1p(n_inl), np.log1p(n_kept), n_inl / max(n_kept, 1), logit, ratio_ok, mutual_share], np.float64
    )


@dataclass(frozen=True)
class VerificationModel:
    """Logistic regression on standardised :data:`FEATURES`: ``confidence = sigmoid(w .
    (f - mean) / std + bias)``; ``threshold``: the confidence at which a pair is verified;
    ``fit``: how it was fitted and measured (command, data, held-out rates)."""

    weights: tuple[float, ...]
    bias: float
    mean: tuple[float, ...]
    std: tuple[float, ...]
    threshold: float
    fit: dict

    def confidence(self, features: np.ndarray) -> float:
        z = (np.asarray(features, np.float64) - np.asarray(self.mean)) / np.asarray(self.std)
        score = float(np.clip(np.dot(self.weights, z) + self.bias, -500.0, 500.0))  # exp stays finite
        return float(1.0 / (1.0 + np.exp(-score)))

    def to_dict(self) -> dict:
        return {"features": list(FEATURES), "weights": list(self.weights), "bias": self.bias, "mean": list(self.mean),
                "std": list(self.std), "threshold": self.threshold, "fit": self.fit}  # fmt: skip

    @classmethod
    def from_dict(cls, d: dict) -> "VerificationModel":
        if tuple(d["features"]) != FEATURES:
            raise ValueError(f"verification model for features {d['features']}, this llha computes {list(FEATURES)}")
        return cls(tuple(d["weights"]), float(d["bias"]), tuple(d["mean"]), tuple(d["std"]), float(d["threshold"]),
                   dict(d.get("fit", {})))  # fmt: skip


@lru_cache(maxsize=4)
def load_verification_model(path: str | None = None) -> VerificationModel | None:
    """The shipped model (``llha_cli/verification_model.json``), or the one at ``path``;
    None when there is none (the inlier-count rule applies)."""
    file = Path(path) if path else Path(__file__).parent / MODEL_FILE
    if not file.is_file():
        return None
    return VerificationModel.from_dict(json.loads(file.read_text()))
