"""How well do checkpoints rank the true matches first? The network's logits against the
ground truth on every development pair: no RANSAC, no random draws, so far less noisy than a
pose AUC over a few dozen pairs (issue 20's "validation by precision@k").

    python benchmarks/bench_ranking.py --weights W1 [W2 ...] [--label-px 2] [--k 25 50 100]
        [--feature-cache DIR] [--max-pairs N]

A match is true when its Sampson distance under the GT pose is below ``--label-px`` (default
the pose's inlier threshold, 2 px). Per pair: the average precision of the logit ranking (AP),
the share of true matches among the ``k`` best-scored (P@k, what PROSAC draws from first) and
the precision / recall of the keep rule (logit > 0); each the mean over a set's pairs (pairs
without a true match count for AP and P@k as 0), and the mean over the sets. Every checkpoint
scores the same matches (SIFT 2000, nearest neighbours, through ``--feature-cache``); the first
row ranks them by Lowe's ratio instead, the classical filter (kept: the ratio test).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from devsets import REALPAIRS, SETS, development_sets

from llha_cli.checkpoint import file_sha256, load_network
from llha_cli.data.realpairs import record_from_gt_pair
from llha_cli.data.records import network_side
from llha_cli.defaults import DEFAULT_MAX_KEYPOINTS
from llha_cli.evaluation.metrics import average_precision, precision_at, precision_recall
from llha_cli.feature_cache import FeatureCache
from llha_cli.features import RATIO_TEST_THRESHOLD

RATIO_ROW = "ratio test (the baseline: ranked by Lowe's ratio, kept below 0.8)"


def pair_ranking(logits: np.ndarray, labels: np.ndarray, ks: list[int]) -> dict[str, float]:
    """AP, P@k for each ``k`` and the keep rule's (logit > 0) P / R of one pair, in percent."""
    out = {"AP": 100 * average_precision(logits, labels)}
    out.update({f"P@{k}": 100 * precision_at(logits, labels, k) for k in ks})
    p, r = precision_recall(logits > 0, labels)
    return {**out, "P": 100 * p, "R": 100 * r}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, nargs="+", required=True, help="checkpoints (safetensors)")
    ap.add_argument("--names", nargs="+", default=None, help="a row name per checkpoint (default: file names)")
    ap.add_argument("--label-px", type=float, default=2.0, help="true match: Sampson distance below this (px)")
    ap.add_argument("--k", type=int, nargs="+", default=[25, 50, 100])
    ap.add_argument("--realpairs", type=Path, default=REALPAIRS)
    ap.add_argument("--feature-cache", type=Path, default=None)
    ap.add_argument("--max-pairs", type=int, default=None, help="the first N pairs of each set (default: all)")
    args = ap.parse_args()
    names = args.names or [str(w) for w in args.weights]
    if len(names) != len(args.weights):
        raise SystemExit("--names: one per --weights")
    models = [load_network(w) for w in args.weights]
    cache = FeatureCache(args.feature_cache, DEFAULT_MAX_KEYPOINTS)
    columns = ["AP", *(f"P@{k}" for k in args.k), "P", "R"]
    per_set: dict[str, dict[str, dict[str, float]]] = {n: {} for n in names}
    sets = []
    for set_name, pairs in development_sets(args.realpairs, SETS, args.max_pairs):
        sets.append(set_name)
        rows: dict[str, list[dict]] = {n: [] for n in [RATIO_ROW, *names]}
        for pair in pairs:
            rec = record_from_gt_pair(pair, cache)
            labels = rec.sampson_px < args.label_px
            ratio_score = RATIO_TEST_THRESHOLD - rec.side[:, 0].astype(np.float64)  # > 0: passes the test
            rows[RATIO_ROW].append(pair_ranking(ratio_score, labels, args.k))
            for name, model in zip(names, models):
                logits, _ = model.score(rec.corr, network_side(rec, model.config.side_channels))
                rows[name].append(pair_ranking(np.asarray(logits, np.float64), labels, args.k))
        for name in rows:
            per_set.setdefault(name, {})[set_name] = {c: float(np.mean([r[c] for r in rows[name]])) for c in columns}
        print(f"{set_name}: {len(pairs)} pairs", flush=True)
    print(f"\nthe network's ranking, true = Sampson distance under the GT pose < {args.label_px:g} px; "
          "mean over pairs, then over sets (%)\n")  # fmt: skip
    for w, name in zip(args.weights, names):
        print(f"{name}: sha256 {file_sha256(w)[:12]}…")
    print()
    print("| checkpoint | " + " | ".join(f"{c} mean" for c in columns) + " | AP by set (" + " / ".join(sets) + ") |")
    print("|---" * (len(columns) + 2) + "|")
    for name in [RATIO_ROW, *names]:
        means = [np.mean([per_set[name][s][c] for s in sets]) for c in columns]
        by_set = " / ".join(f"{per_set[name][s]['AP']:.1f}" for s in sets)
        print(f"| {name} | " + " | ".join(f"{m:.1f}" for m in means) + f" | {by_set} |")


if __name__ == "__main__":
    main()
