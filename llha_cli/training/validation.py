"""Validation during training: the numbers that select the best checkpoint."""

from __future__ import annotations

import numpy as np

from ..data.records import PairRecord
from ..evaluation.methods import evaluate_records
from ..model import LLHANet

# The selection metric's methods: the deterministic no-RANSAC pose and the default
# post-processing (PoseLib, PROSAC by logit; MAGSAC where PoseLib is missing): llha match's own policy.
VALIDATION_METHODS = ("llha:none", "llha:auto")


def load_validation_pairs(
    paths, max_pairs: int, cache, log=lambda line: None, candidates: str = "all", prior: bool = False
) -> dict[str, list[PairRecord]]:
    """Records of GT ``pairs.jsonl`` files for validation, keyed by folder name: at most
    ``max_pairs`` per file, evenly spaced; SIFT through ``cache`` (a FeatureCache); each
    record holds the matches of the ``candidates`` rule (as the model will run), and with ``prior``
    the prior pose's residual (:func:`~llha_cli.data.records.with_prior_residual`)."""
    from ..data.realpairs import read_pairs_jsonl, record_from_gt_pair
    from ..data.records import with_prior_residual

    out = {}
    for path in paths:
        gt = read_pairs_jsonl(path)
        step = max(1, len(gt) // max_pairs)
        recs = [record_from_gt_pair(p, cache).candidates(candidates) for p in gt[::step][:max_pairs]]
        out[path.parent.name] = [with_prior_residual(r) for r in recs] if prior else recs
        log(f"validation set {path.parent.name}: {len(out[path.parent.name])} pairs")
    return out


def validation_metrics(
    model: LLHANet,
    synthetic: list[PairRecord],
    real: dict[str, list[PairRecord]],
    methods: tuple[str, ...] | None = None,
) -> dict:
    """Validation on held-out generated pairs and real GT pairs. ``select`` (the
    model-selection metric) is the mean over real sets of the mean AUC@10 of ``methods``
    (default :data:`VALIDATION_METHODS`: without RANSAC and with the default
    post-processing); without real sets, the same on the synthetic ones."""
    out: dict = {}
    methods = methods or VALIDATION_METHODS
    tracked = tuple(dict.fromkeys(("llha:network", *methods)))  # the spec's network E is always tracked
    if synthetic:
        r = evaluate_records(model, synthetic[:150], tracked)
        out["synthetic"] = {"F": round(r["_prf"]["F"], 2), **{m: round(r[m]["AUC@10"], 2) for m in tracked}}
        out["select"] = float(np.mean([r[m]["AUC@10"] for m in methods]))
    real_scores = []
    for name, recs in real.items():
        r = evaluate_records(model, recs, tracked)
        out[name] = {
            "P": round(r["_prf"]["P"], 2),
            "R": round(r["_prf"]["R"], 2),
            "AP": round(r["_prf"]["AP"], 2),  # the logits' ranking: no RANSAC draws, steadier than the AUC
            **{m: round(r[m]["AUC@10"], 2) for m in tracked},
        }
        real_scores.append(np.mean([r[m]["AUC@10"] for m in methods]))
    if real_scores:
        out["select"] = float(np.mean(real_scores))
    model.train()
    return out
