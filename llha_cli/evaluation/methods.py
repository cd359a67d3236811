"""Evaluation methods, on the same SIFT + NN matches of every record.

Two kinds of rows:

- **llha's modes** (:data:`USER_MODES`): each is a named
  :class:`~llha_cli.matcher_config.MatcherConfig`, and its pose comes from
  :func:`llha_cli.pose_policy.estimate_pair_pose`, the function ``llha match`` runs, so
  a row is what a user gets with ``--robust ...``: ``llha:auto`` (the default: PoseLib,
  PROSAC by logit, on the network-kept matches), ``llha:none`` (no RANSAC, the ranked
  deterministic pose), ``llha:network`` (the paper's: the network's own E),
  ``llha:magsac``, ``llha:ransac``.
- **protocol rows and classical baselines** (:data:`BASELINES`, :class:`EvalMethod`): a
  match selection and one estimator of :data:`llha_cli.robust.ESTIMATORS`:
  ``spec:ransac`` (the spec's "with RANSAC": logit >= 0, OpenCV RANSAC 1e-3 normalised),
  ``opencv-ransac`` (raw NN, 1e-3: the paper's baseline), ``opencv-magsac`` and
  ``poselib`` (ratio-test matches, 1 px).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..camera import Intrinsics
from ..data.records import PairRecord, network_side
from ..errors import PipelineError
from ..features import ratio_test
from ..geometry import mean_focal, rotation_error_deg, translation_error_deg
from ..matcher_config import MatcherConfig
from ..pose_policy import estimate_pair_pose
from ..robust import PoseEstimate, estimate_pose, needs_poselib, poselib_available
from ..threads import single_threaded
from ..validation import check_literal_fields
from .metrics import (
    FAILURE_ROTATION_DEG,
    FAILURE_TRANSLATION_DEG,
    average_precision,
    pose_summary,
    precision_recall,
    precision_recall_f,
)

PIXEL_THRESHOLD = 1.0
SPEC_RANSAC_THRESHOLD = 1e-3  # normalised units (the paper's OpenCV RANSAC setting)


@dataclass(frozen=True)
class EvalMethod:
    """A protocol row or classical baseline (see the module docstring)."""

    estimator: str
    select: Literal["all", "logit>=0", "logit>0", "ratio"]
    threshold_px: float | None = PIXEL_THRESHOLD
    threshold_normalised: float | None = None  # instead of threshold_px
    with_scores: bool = False  # the estimator sees the network's logits (and E)

    def __post_init__(self):
        check_literal_fields(self)

    @property
    def needs_network(self) -> bool:
        return self.with_scores or self.select.startswith("logit")

    def threshold_for(self, rec: PairRecord) -> float:
        if self.threshold_normalised is not None:
            return self.threshold_normalised * mean_focal(rec.K1, rec.K2)
        return float(self.threshold_px)

    def selection(self, rec: PairRecord, logits: np.ndarray | None) -> np.ndarray:
        """The matches (N bool) this method hands to its estimator."""
        if self.select == "all":
            return np.ones(len(rec), bool)
        if self.select == "ratio":
            return ratio_test(rec.side[:, 0])
        return logits >= 0 if self.select == "logit>=0" else logits > 0


USER_MODES: dict[str, MatcherConfig] = {
    f"llha:{robust}": MatcherConfig(robust=robust) for robust in ("auto", "none", "network", "magsac", "ransac")
}
BASELINES: dict[str, EvalMethod] = {
    "spec:ransac": EvalMethod("ransac", "logit>=0", threshold_px=None, threshold_normalised=SPEC_RANSAC_THRESHOLD),
    "opencv-ransac": EvalMethod("ransac", "all", threshold_px=None, threshold_normalised=SPEC_RANSAC_THRESHOLD),
    "opencv-magsac": EvalMethod("magsac", "ratio"),
    "poselib": EvalMethod("poselib", "ratio"),
}
ALL_METHODS = (*USER_MODES, *BASELINES)


def needs_network(method: str) -> bool:
    return method in USER_MODES or BASELINES[method].needs_network


def needs_poselib_extra(method: str) -> bool:
    if method in USER_MODES:
        return False  # auto falls back to MAGSAC, with a warning in match's results
    return needs_poselib(BASELINES[method].estimator)


@single_threaded
def run_method(
    method: str, rec: PairRecord, logits: np.ndarray | None, E: np.ndarray | None, seed: int = 0
) -> tuple[PoseEstimate | None, int]:
    """The pose a method estimates on a record (``inliers`` over all its matches), and how
    many matches it rests on (the final inliers for llha's modes, the selection size for
    the baselines)."""
    if method in USER_MODES:
        return run_user_mode(USER_MODES[method].replace(seed=seed), rec, logits, E)
    if method not in BASELINES:
        raise ValueError(f"unknown method {method!r} (choose from {', '.join(ALL_METHODS)})")
    spec = BASELINES[method]
    sel = spec.selection(rec, logits)
    corr = rec.corr[sel].astype(np.float64)
    scores = logits[sel] if spec.with_scores else None
    est = estimate_pose(
        spec.estimator,
        corr,
        rec.K1,
        rec.K2,
        spec.threshold_for(rec),
        seed,
        scores=scores,
        E_net=E if spec.with_scores else None,
    )
    if est is not None and not sel.all():
        full = np.zeros(len(rec), bool)
        full[np.flatnonzero(sel)[est.inliers]] = True
        est.inliers = full
    return est, int(sel.sum())


def run_user_mode(
    config: MatcherConfig, rec: PairRecord, logits: np.ndarray, E: np.ndarray | None
) -> tuple[PoseEstimate | None, int]:
    """``llha match``'s pose policy under ``config`` on a record with its ground-truth K
    (calibrated): the estimate (None when no pose fits) and its inlier count."""
    corr = rec.corr.astype(np.float64)
    intr1, intr2 = (
        Intrinsics(np.asarray(rec.K1, float), "file", "eval"),
        Intrinsics(np.asarray(rec.K2, float), "file", "eval"),
    )
    try:
        pose = estimate_pair_pose(corr, np.asarray(logits, np.float64), E, intr1, intr2, config)
    except PipelineError:
        return None, 0
    est = pose.estimate
    est.inliers = pose.inliers
    return est, int(pose.inliers.sum())


def pose_error(est: PoseEstimate | None, rec: PairRecord) -> tuple[float, float, bool]:
    """(rotation error deg, translation-direction error deg, failed) of an estimate."""
    if est is None:
        return FAILURE_ROTATION_DEG, FAILURE_TRANSLATION_DEG, True
    return rotation_error_deg(est.R, rec.R), translation_error_deg(est.t, rec.t), False


def available_methods(methods: Sequence[str]) -> list[str]:
    """Drop the baselines that need PoseLib when it is not installed."""
    ok = poselib_available()
    return [m for m in methods if ok or not needs_poselib_extra(m)]


def evaluate_records(
    model,
    records: Sequence[PairRecord],
    methods: Sequence[str] = ALL_METHODS,
    progress: Callable[[int], None] | None = None,
    per_pair: list | None = None,
    label_rule: str = "spec",
) -> dict:
    """Every method on every record (record ``i`` seeds the RANSAC methods with ``i``).
    Returns ``{method: metrics}`` plus ``_prf`` (the network's P / R / F against the
    label, and the mean over pairs of its logits' average precision, AP) and ``_timing``."""
    if hasattr(model, "eval"):  # a torch model (training's validation); the numpy forward has no modes
        model.eval()
    methods = available_methods(methods)
    needs_net = model is not None and any(needs_network(m) for m in methods)
    errs: dict[str, list[tuple[float, float, bool]]] = {m: [] for m in methods}
    times: dict[str, list[float]] = {m: [] for m in methods}
    ps, rs, aps, net_times = [], [], [], []
    for i, rec in enumerate(records):
        logits = E = None
        if needs_net:
            t0 = time.perf_counter()
            logits, E = model.score(rec.corr, network_side(rec, model.config.side_channels))
            net_times.append(time.perf_counter() - t0)
            labels = rec.labels(label_rule)
            p, r = precision_recall(logits > 0, labels)
            ps.append(p)
            rs.append(r)
            aps.append(average_precision(logits, labels))
        for m in methods:
            if needs_network(m) and logits is None:
                continue
            t0 = time.perf_counter()
            est, kept = run_method(m, rec, logits, E, seed=i)
            dt = time.perf_counter() - t0
            re, te, failed = pose_error(est, rec)
            errs[m].append((re, te, failed))
            times[m].append(dt)
            if per_pair is not None:
                per_pair.append(
                    {
                        "pair": i,
                        "method": m,
                        "rot_err": re,
                        "trans_err": te,
                        "failed": failed,
                        "kept": kept,
                        "time_s": dt,
                        **{k: rec.meta[k] for k in ("image1", "image2") if k in rec.meta},
                    }
                )
        if progress:
            progress(1)
    out: dict = {}
    for m in methods:
        if not errs[m]:
            continue
        e = np.array(errs[m])
        s = pose_summary(e[:, 0], e[:, 1])
        s["failure_rate"] = 100 * float(e[:, 2].mean())
        s["estimator_ms"] = 1000 * float(np.mean(times[m]))
        out[m] = s
    if ps:
        P, R, F = precision_recall_f(ps, rs)
        out["_prf"] = {"P": 100 * P, "R": 100 * R, "F": 100 * F, "AP": 100 * float(np.mean(aps))}
        out["_timing"] = {"network_ms": 1000 * float(np.mean(net_times))}
    return out
