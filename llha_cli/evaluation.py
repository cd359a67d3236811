"""Evaluation: the paper's metrics for llha and classical baselines on the same matches.

A method maps (record, network logits and E) to a pose; every method sees the same
SIFT + NN matches of a pair. Methods:

- ``llha``: no RANSAC, the network's weighted-eight-point E, cheirality on its top 10%
- ``llha+irls``: no RANSAC: the network's weights refined by deterministic IRLS (Cauchy
  weights on the Sampson error, 2 px), see :func:`robust.irls_essential`
- ``llha+ransac``: the spec's "with RANSAC": logit >= 0 -> OpenCV RANSAC, 1e-3 normalised
- ``llha+magsac`` / ``llha+poselib``: logit > 0 -> USAC_MAGSAC / PoseLib LO-RANSAC, 1 px
  (what ``llha match --robust magsac|poselib`` does)
- ``opencv-ransac``: raw NN matches -> OpenCV RANSAC 1e-3 (the paper's baseline)
- ``opencv-magsac``: ratio-test (0.8) matches -> USAC_MAGSAC 1 px
- ``poselib``: ratio-test (0.8) matches -> PoseLib LO-RANSAC 1 px (optional extra)
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np
import torch

from .data.records import PairRecord
from .metrics import FAILURE_ROTATION_DEG, FAILURE_TRANSLATION_DEG, precision_recall, precision_recall_f, pose_summary
from .robust import (PoseEstimate, opencv_essential, pose_from_network, pose_from_network_irls,
                     pose_from_network_refined, poselib_available, robust_pose)

LLHA_METHODS = ("llha", "llha+irls", "llha+refine", "llha+ransac", "llha+magsac", "llha+poselib")
BASELINE_METHODS = ("opencv-ransac", "opencv-magsac", "poselib")
ALL_METHODS = LLHA_METHODS + BASELINE_METHODS
RATIO_THRESHOLD = 0.8
PIXEL_THRESHOLD = 1.0


@torch.inference_mode()
def score_record(model, rec: PairRecord, device: str = "cpu") -> tuple[np.ndarray, np.ndarray, float]:
    """Network logits (N) and E (3 x 3) for one record, and the forward time."""
    t0 = time.perf_counter()
    corr = torch.from_numpy(rec.corr).float()[None].to(device)
    side = torch.from_numpy(rec.side).float()[None].to(device)
    s = model.config.side_channels
    out = model(corr, side[..., :s] if s else None)
    logits = out["logits"][0].double().cpu().numpy()
    E = out["E"][0].double().cpu().numpy()
    return logits, E, time.perf_counter() - t0


def run_method(method: str, rec: PairRecord, logits: np.ndarray | None, E: np.ndarray | None, seed: int = 0) -> tuple[PoseEstimate | None, int]:
    """The pose a method estimates on a record, and how many matches it used."""
    p1, p2 = rec.corr[:, :2].astype(np.float64), rec.corr[:, 2:4].astype(np.float64)
    if method == "llha":
        return pose_from_network(rec.corr.astype(np.float64), logits, E), int(np.ceil(0.1 * len(rec)))
    if method == "llha+irls":
        est = pose_from_network_irls(rec.corr.astype(np.float64), logits, rec.K1, rec.K2)
        return est, 0 if est is None else int(est.inliers.sum())
    if method == "llha+refine":
        est = pose_from_network_refined(rec.corr.astype(np.float64), logits, rec.K1, rec.K2)
        return est, 0 if est is None else int(est.inliers.sum())
    if method == "llha+ransac":
        keep = logits >= 0
        return opencv_essential(p1[keep], p2[keep], "ransac", 1e-3, seed=seed), int(keep.sum())
    if method in ("llha+magsac", "llha+poselib"):
        keep = logits > 0  # PoseLib samples them best-first by logit (PROSAC), as `llha match` does
        name = method.split("+")[1]
        return robust_pose(name, p1[keep], p2[keep], rec.K1, rec.K2, PIXEL_THRESHOLD, seed,
                           scores=logits[keep]), int(keep.sum())
    if method == "opencv-ransac":
        return opencv_essential(p1, p2, "ransac", 1e-3, seed=seed), len(rec)
    keep = rec.side[:, 0] < RATIO_THRESHOLD
    if method == "opencv-magsac":
        return robust_pose("magsac", p1[keep], p2[keep], rec.K1, rec.K2, PIXEL_THRESHOLD, seed), int(keep.sum())
    if method == "poselib":
        return robust_pose("poselib", p1[keep], p2[keep], rec.K1, rec.K2, PIXEL_THRESHOLD, seed), int(keep.sum())
    raise ValueError(f"unknown method {method!r} (choose from {', '.join(ALL_METHODS)})")


def pose_error(est: PoseEstimate | None, rec: PairRecord) -> tuple[float, float, bool]:
    from .geometry import rotation_error_deg, translation_error_deg

    if est is None:
        return FAILURE_ROTATION_DEG, FAILURE_TRANSLATION_DEG, True
    return rotation_error_deg(est.R, rec.R), translation_error_deg(est.t, rec.t), False


def available_methods(methods: Sequence[str]) -> list[str]:
    """Drop the methods that need PoseLib when the optional extra is missing."""
    ok = poselib_available()
    return [m for m in methods if ok or ("poselib" not in m and m != "llha+refine")]


def evaluate_records(
    model,
    records: Sequence[PairRecord],
    methods: Sequence[str] = ALL_METHODS,
    device: str = "cpu",
    progress: Callable[[int], None] | None = None,
    per_pair: list | None = None,
    label_rule: str = "spec",
) -> dict:
    """Every method on every record. Returns ``{method: metrics}`` plus ``_prf`` (the
    network's P / R / F against the 1e-4 label) and ``_timing``."""
    if model is not None:
        model.eval()
    methods = available_methods(methods)
    needs_net = any(m.startswith("llha") for m in methods)
    errs: dict[str, list[tuple[float, float, bool]]] = {m: [] for m in methods}
    times: dict[str, list[float]] = {m: [] for m in methods}
    ps, rs, net_times = [], [], []
    for i, rec in enumerate(records):
        logits = E = None
        if needs_net and model is not None:
            logits, E, dt = score_record(model, rec, device)
            net_times.append(dt)
            p, r = precision_recall(logits > 0, rec.labels(label_rule))
            ps.append(p)
            rs.append(r)
        for m in methods:
            if m.startswith("llha") and logits is None:
                continue
            t0 = time.perf_counter()
            est, kept = run_method(m, rec, logits, E, seed=i)
            dt = time.perf_counter() - t0
            re, te, failed = pose_error(est, rec)
            errs[m].append((re, te, failed))
            times[m].append(dt)
            if per_pair is not None:
                per_pair.append({"pair": i, "method": m, "rot_err": re, "trans_err": te, "failed": failed,
                                 "kept": kept, "time_s": dt, **{k: rec.meta[k] for k in ("image1", "image2") if k in rec.meta}})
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
