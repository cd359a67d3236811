"""llha's default against the classical pipeline pair by pair on one development set: which pairs
does PoseLib on ratio-test matches get right (pose error under 10 deg) and llha not, and what do
those pairs look like (how many true matches the network keeps, how many the ratio test keeps)?

    python benchmarks/bench_pair_vs_ratio.py [--set sevenscenes_kitchen] [--seeds 3] [--feature-cache DIR]
        [--baseline-descriptors rootsift --baseline-feature-cache DIR2] [--top 10]

Error: the larger of the rotation and translation-direction errors (degrees), median over RANSAC seeds
drawn as ``bench_postprocess.py`` draws them; the baseline at llha's pose settings (2 px, refinement
scale 0.25). A match is true within 2 px (Sampson) of the ground truth.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from bench_frontier import ROOT

from llha_cli.checkpoint import default_weights_path, load_network
from llha_cli.data.realpairs import read_pairs_jsonl, record_from_gt_pair
from llha_cli.data.records import network_side
from llha_cli.defaults import DEFAULT_RANSAC_THRESHOLD_PX, DEFAULT_REFINE_SCALE_PX, DESCRIPTOR_KINDS
from llha_cli.evaluation.methods import pose_error, run_method
from llha_cli.feature_cache import FeatureCache
from llha_cli.features import ratio_test
from llha_cli.robust import estimate_pose

TRUE_PX = 2.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--set", default="sevenscenes_kitchen", help="a folder of ../shared/data/realpairs")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--feature-cache", type=Path, default=None)
    ap.add_argument("--baseline-descriptors", choices=DESCRIPTOR_KINDS, default="rootsift")
    ap.add_argument("--baseline-feature-cache", type=Path, default=None)
    ap.add_argument("--top", type=int, default=10)
    args = ap.parse_args()
    net = load_network(args.weights or default_weights_path())
    ours, theirs = FeatureCache(args.feature_cache, 2000), FeatureCache(args.baseline_feature_cache, 2000,
                                                                        args.baseline_descriptors)  # fmt: skip
    pairs = read_pairs_jsonl(ROOT / args.set / "pairs.jsonl")
    err = np.zeros((2, len(pairs), args.seeds))
    stats = np.zeros((len(pairs), 4), int)  # kept, kept true, ratio-test matches, ratio-test true
    for i, pair in enumerate(pairs):
        rec, base = record_from_gt_pair(pair, ours), record_from_gt_pair(pair, theirs)
        logits, E = net.score(rec.corr, network_side(rec, net.config.side_channels))
        keep, ratio = logits > 0, ratio_test(base.side[:, 0])
        stats[i] = [keep.sum(), (keep & (rec.sampson_px < TRUE_PX)).sum(), ratio.sum(),
                    (ratio & (base.sampson_px < TRUE_PX)).sum()]  # fmt: skip
        for s in range(args.seeds):
            err[0, i, s] = max(pose_error(run_method("llha:auto", rec, logits, E, seed=1000 * s + i)[0], rec))
            est = estimate_pose(
                "poselib",
                base.corr[ratio].astype(np.float64),
                base.K1,
                base.K2,
                DEFAULT_RANSAC_THRESHOLD_PX,
                seed=1000 * s + i,
                refine_scale_px=DEFAULT_REFINE_SCALE_PX,
            )
            err[1, i, s] = max(pose_error(est, base))
    med = np.median(err, 2)
    good = med < 10
    print(f"{args.set}: {len(pairs)} pairs; median over {args.seeds} seeds under 10 deg: llha {good[0].mean():.1%}, "
          f"ratio test ({args.baseline_descriptors}) {good[1].mean():.1%}")  # fmt: skip
    groups = {"both right": good[0] & good[1], "only the ratio test right": ~good[0] & good[1],
              "only llha right": good[0] & ~good[1], "both wrong": ~good[0] & ~good[1]}  # fmt: skip
    header = "| pairs | count | kept | kept true | kept precision | ratio-test matches | ratio-test true |"
    print(f"\n{header} ratio precision |")
    print("|---|---|---|---|---|---|---|---|")
    for name, sel in groups.items():
        if not sel.any():
            continue
        k, kt, r, rt = np.median(stats[sel], 0)
        pk = np.median(stats[sel, 1] / np.maximum(stats[sel, 0], 1))
        pr = np.median(stats[sel, 3] / np.maximum(stats[sel, 2], 1))
        print(f"| {name} | {sel.sum()} | {k:.0f} | {kt:.0f} | {pk:.2f} | {r:.0f} | {rt:.0f} | {pr:.2f} |")
    gap = med[0] - med[1]
    print(f"\nlargest gaps (llha minus ratio test, deg; median over seeds), top {args.top}:")
    for i in np.argsort(-gap, kind="stable")[: args.top]:
        print(f"pair {i:3d}: llha {med[0, i]:.1f}, ratio {med[1, i]:.1f}; kept {stats[i, 0]} ({stats[i, 1]} true), "
              f"ratio {stats[i, 2]} ({stats[i, 3]} true)")  # fmt: skip


if __name__ == "__main__":
    main()
