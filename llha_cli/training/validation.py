"""Validation during training: the numbers that select the best checkpoint."""

from __future__ import annotations

import numpy as np

from ..data.records import PairRecord
from ..evaluation.methods import evaluate_records
from ..model import LLHANet

VALIDATION_METHODS = ("llha", "llha+magsac")


def load_validation_pairs(paths, max_pairs: int, cache, log=lambda line: None) -> dict[str, list[PairRecord]]:
    """Records of GT ``pairs.jsonl`` files for validation, keyed by folder name: at most
    ``max_pairs`` per file, evenly spaced; SIFT through ``cache`` (a FeatureCache)."""
    from ..data.realpairs import read_pairs_jsonl, record_from_gt_pair

    out = {}
    for path in paths:
        gt = read_pairs_jsonl(path)
        step = max(1, len(gt) // max_pairs)
        out[path.parent.name] = [record_from_gt_pair(p, cache) for p in gt[::step][:max_pairs]]
        log(f"validation set {path.parent.name}: {len(out[path.parent.name])} pairs")
    return out


def validation_metrics(model: LLHANet, synthetic: list[PairRecord], real: dict[str, list[PairRecord]]) -> dict:
    """Validation on held-out generated pairs and real GT pairs. ``select`` (the
    model-selection metric) is the mean over real sets of the mean of AUC@10 without
    RANSAC and with MAGSAC post-processing; without real sets, the synthetic one."""
    out: dict = {}
    methods = VALIDATION_METHODS
    if synthetic:
        r = evaluate_records(model, synthetic[:150], methods)
        out["synthetic"] = {"F": r["_prf"]["F"], **{m: round(r[m]["AUC@10"], 2) for m in methods}}
        out["select"] = float(np.mean([r[m]["AUC@10"] for m in methods]))
    real_scores = []
    for name, recs in real.items():
        r = evaluate_records(model, recs, methods)
        out[name] = {"P": round(r["_prf"]["P"], 2), "R": round(r["_prf"]["R"], 2),
                     **{m: round(r[m]["AUC@10"], 2) for m in methods}}
        real_scores.append(np.mean([r[m]["AUC@10"] for m in methods]))
    if real_scores:
        out["select"] = float(np.mean(real_scores))
    model.train()
    return out
