"""Two checkpoints pair by pair on one development set: the default pose policy's error per
pair and RANSAC seed, and the pairs where they differ most (is a gap in a mean a few pairs?).

    python benchmarks/bench_pair_diff.py --weights A.safetensors --weights B.safetensors \\
        [--set middlebury_mview] [--seeds 3] [--feature-cache DIR] [--top 12]

Error: the larger of the rotation and translation-direction errors (degrees), the measure
AUC@10 integrates; RANSAC seeds as ``bench_postprocess.py`` draws them.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from bench_frontier import ROOT

from llha_cli.checkpoint import load_network
from llha_cli.data.realpairs import read_pairs_jsonl, record_from_gt_pair
from llha_cli.data.records import network_side
from llha_cli.defaults import DEFAULT_MAX_KEYPOINTS
from llha_cli.evaluation.methods import pose_error, run_method
from llha_cli.feature_cache import FeatureCache


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, action="append", required=True, help="two checkpoints")
    ap.add_argument("--set", default="middlebury_mview", help="a folder of ../shared/data/realpairs")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--max-keypoints", type=int, default=DEFAULT_MAX_KEYPOINTS)
    ap.add_argument("--feature-cache", type=Path, default=None)
    ap.add_argument("--top", type=int, default=12, help="pairs to list, largest difference first")
    args = ap.parse_args()
    if len(args.weights) != 2:
        ap.error("give --weights twice")
    cache = FeatureCache(args.feature_cache, args.max_keypoints)
    recs = [record_from_gt_pair(p, cache) for p in read_pairs_jsonl(ROOT / args.set / "pairs.jsonl")]
    errors = np.zeros((2, len(recs), args.seeds))  # checkpoint x pair x seed
    kept = np.zeros((2, len(recs)), int)
    for k, weights in enumerate(args.weights):
        net = load_network(weights)
        for i, rec in enumerate(recs):
            logits, E = net.score(rec.corr, network_side(rec, net.config.side_channels))
            kept[k, i] = int((logits > 0).sum())
            for s in range(args.seeds):
                est = run_method("llha:auto", rec, logits, E, seed=1000 * s + i)[0]
                errors[k, i, s] = max(pose_error(est, rec))
    for k, weights in enumerate(args.weights):
        e = errors[k]
        print(f"{weights}: {np.mean(e < 10):.1%} of {e.size} pair-seeds under 10 deg, {np.mean(e < 5):.1%} under 5;"
              f" {kept[k].mean():.0f} network inliers per pair")  # fmt: skip
    gap = np.median(errors[1], 1) - np.median(errors[0], 1)
    for i in np.argsort(-np.abs(gap), kind="stable")[: args.top]:
        a, b = (", ".join(f"{v:.1f}" for v in errors[k, i]) for k in (0, 1))
        print(f"pair {i:3d}: A [{a}] ({kept[0, i]} kept)   B [{b}] ({kept[1, i]} kept)")


if __name__ == "__main__":
    main()
