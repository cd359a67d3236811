"""Evaluation methods: which matches go to which estimator, on the same SIFT + NN matches.

A method is a row of :data:`METHODS`: a match selection (all, logit >= 0, logit > 0, or
the ratio test), an estimator of :data:`llha_cli.robust.ESTIMATORS`, its threshold
(pixels, or the spec's normalised 1e-3 converted per pair with the mean focal), and
whether the estimator sees the network's scores (PROSAC order, no-RANSAC weights).

- ``llha``: no RANSAC, the network's weighted-eight-point E, cheirality on its top 10%
- ``llha+irls``: no RANSAC: the network's weights refined by deterministic IRLS (Cauchy
  weights on the Sampson error, 2 px), see :func:`llha_cli.robust.irls_essential`
- ``llha+refine``: no RANSAC: IRLS, then PoseLib's Cauchy refinement on logit > 0
- ``llha+ranked``: no RANSAC, deterministic: IRLS from nested top-k sets by logit, the
  best by robust cost, then PoseLib's refinement (see :func:`llha_cli.robust.pose_from_network_ranked`)
- ``llha+ransac``: the spec's "with RANSAC": logit >= 0 -> OpenCV RANSAC, 1e-3 normalised
- ``llha+magsac`` / ``llha+poselib``: logit > 0 -> USAC_MAGSAC / PoseLib LO-RANSAC
  (PROSAC by logit), 1 px (what ``llha match --robust magsac|poselib`` does)
- ``opencv-ransac``: raw NN matches -> OpenCV RANSAC 1e-3 (the paper's baseline)
- ``opencv-magsac`` / ``poselib``: ratio-test (0.8) matches -> USAC_MAGSAC / PoseLib, 1 px
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..data.records import PairRecord
from ..features import ratio_test
from ..geometry import mean_focal, rotation_error_deg, translation_error_deg
from ..robust import PoseEstimate, estimate_pose, needs_poselib, poselib_available
from ..threads import single_threaded
from ..validation import check_literal_fields
from .metrics import FAILURE_ROTATION_DEG, FAILURE_TRANSLATION_DEG, pose_summary, precision_recall, precision_recall_f

PIXEL_THRESHOLD = 1.0
SPEC_RANSAC_THRESHOLD = 1e-3  # normalised units (the paper's OpenCV RANSAC setting)


@dataclass(frozen=True)
class EvalMethod:
    """One evaluated method (see the module docstring)."""

    estimator: str
    select: Literal["all", "logit>=0", "logit>0", "ratio"]
    threshold_px: float | None = PIXEL_THRESHOLD
    threshold_normalised: float | None = None  # instead of threshold_px
    with_scores: bool = False  # the estimator sees the network's logits (and E)
    no_ransac: bool = False  # deterministic, from the network's weights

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


METHODS: dict[str, EvalMethod] = {
    "llha": EvalMethod("network", "all", with_scores=True, no_ransac=True),
    "llha+irls": EvalMethod("irls", "all", threshold_px=2.0, with_scores=True, no_ransac=True),
    "llha+refine": EvalMethod("refine", "all", threshold_px=2.0, with_scores=True, no_ransac=True),
    "llha+ranked": EvalMethod("ranked", "all", threshold_px=2.0, with_scores=True, no_ransac=True),
    "llha+ransac": EvalMethod("ransac", "logit>=0", threshold_px=None, threshold_normalised=SPEC_RANSAC_THRESHOLD),
    "llha+magsac": EvalMethod("magsac", "logit>0", with_scores=True),
    "llha+poselib": EvalMethod("poselib", "logit>0", with_scores=True),
    "opencv-ransac": EvalMethod("ransac", "all", threshold_px=None, threshold_normalised=SPEC_RANSAC_THRESHOLD),
    "opencv-magsac": EvalMethod("magsac", "ratio"),
    "poselib": EvalMethod("poselib", "ratio"),
}
ALL_METHODS = tuple(METHODS)


@single_threaded
def run_method(method: str, rec: PairRecord, logits: np.ndarray | None, E: np.ndarray | None,
               seed: int = 0) -> tuple[PoseEstimate | None, int]:
    """The pose a method estimates on a record, and how many matches it used (the
    selection size; for the no-RANSAC methods the matches the pose rests on)."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r} (choose from {', '.join(ALL_METHODS)})")
    spec = METHODS[method]
    sel = spec.selection(rec, logits)
    corr = rec.corr[sel].astype(np.float64)
    scores = logits[sel] if spec.with_scores else None
    est = estimate_pose(spec.estimator, corr, rec.K1, rec.K2, spec.threshold_for(rec), seed, scores=scores,
                        E_net=E if spec.with_scores else None)
    if est is not None and not sel.all():
        full = np.zeros(len(rec), bool)
        full[np.flatnonzero(sel)[est.inliers]] = True
        est.inliers = full
    used = (0 if est is None else int(est.inliers.sum())) if spec.no_ransac else int(sel.sum())
    return est, used


def pose_error(est: PoseEstimate | None, rec: PairRecord) -> tuple[float, float, bool]:
    """(rotation error deg, translation-direction error deg, failed) of an estimate."""
    if est is None:
        return FAILURE_ROTATION_DEG, FAILURE_TRANSLATION_DEG, True
    return rotation_error_deg(est.R, rec.R), translation_error_deg(est.t, rec.t), False


def available_methods(methods: Sequence[str]) -> list[str]:
    """Drop the methods that need PoseLib when the optional extra is missing."""
    ok = poselib_available()
    return [m for m in methods if ok or not needs_poselib(METHODS[m].estimator)]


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
    label) and ``_timing``."""
    if hasattr(model, "eval"):  # a torch model (training's validation); the numpy forward has no modes
        model.eval()
    methods = available_methods(methods)
    needs_net = model is not None and any(METHODS[m].needs_network for m in methods)
    errs: dict[str, list[tuple[float, float, bool]]] = {m: [] for m in methods}
    times: dict[str, list[float]] = {m: [] for m in methods}
    ps, rs, net_times = [], [], []
    for i, rec in enumerate(records):
        logits = E = None
        if needs_net:
            t0 = time.perf_counter()
            logits, E = model.score(rec.corr, rec.side)
            net_times.append(time.perf_counter() - t0)
            p, r = precision_recall(logits > 0, rec.labels(label_rule))
            ps.append(p)
            rs.append(r)
        for m in methods:
            if METHODS[m].needs_network and logits is None:
                continue
            t0 = time.perf_counter()
            est, kept = run_method(m, rec, logits, E, seed=i)
            dt = time.perf_counter() - t0
            re, te, failed = pose_error(est, rec)
            errs[m].append((re, te, failed))
            times[m].append(dt)
            if per_pair is not None:
                per_pair.append({"pair": i, "method": m, "rot_err": re, "trans_err": te, "failed": failed,
                                 "kept": kept, "time_s": dt,
                                 **{k: rec.meta[k] for k in ("image1", "image2") if k in rec.meta}})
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
        out["_prf"] = {"P": 100 * P, "R": 100 * R, "F": 100 * F}
        out["_timing"] = {"network_ms": 1000 * float(np.mean(net_times))}
    return out
