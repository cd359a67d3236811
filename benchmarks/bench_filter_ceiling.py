"""How far can a correspondence filter go? The pose from an oracle's matches against the network's.

Every development pair's nearest-neighbour matches are split by the ground-truth pose (Sampson
error under the true E, in pixels, as the training labels), and PoseLib is run on:

- the oracle: every match within ``t`` px (``--oracle-px``, several), i.e. a perfect filter;
- the oracle within the ratio test's matches: a perfect filter of what the ratio test keeps;
- the network's kept set (logit > 0) less its matches beyond ``t`` px: the network's recall at
  perfect precision;
- the network's kept set plus the true matches it missed: its precision at perfect recall;

next to llha's default and PoseLib on ratio-test matches, in the same run. Every PoseLib run
uses the same threshold, sampling and seeds (uniform sampling: the oracles have no scores).
Read: the ceiling of filtering at this keypoint budget, and whether the network loses more on
precision or on recall. The labels carry the ground truth's own error (the kitchen's
KinectFusion poses: about 1.4 px), and an oracle at a tight threshold keeps only matches that
agree with the ground-truth pose, which pulls the fit towards it: read the wider thresholds.

A second table splits each set's pairs by llha's default pose (seed 0: right, under 10 deg, or
wrong) and gives medians of the network's kept matches, how many of them lie beyond 4 px
(false) and within 2 px (true), and the same for the default pose's inliers: whether a wrong
pose comes from false matches or from a fit on true ones.

    python benchmarks/bench_filter_ceiling.py [--feature-cache DIR] [--max-keypoints 2000] [--seeds 3]
        [--oracle-px 1 2 4] [--weights W] [--json OUT]

Needs ``../shared/data/realpairs`` and the poselib extra.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from devsets import REALPAIRS, SETS, development_sets

from llha_cli.checkpoint import default_weights_path, load_network
from llha_cli.data.realpairs import record_from_gt_pair
from llha_cli.data.records import network_side
from llha_cli.defaults import DEFAULT_MAX_KEYPOINTS
from llha_cli.evaluation.methods import PIXEL_THRESHOLD, pose_error, run_method
from llha_cli.evaluation.metrics import pose_summary
from llha_cli.feature_cache import FeatureCache
from llha_cli.features import ratio_test
from llha_cli.robust import estimate_pose


def masks(rec, logits: np.ndarray, oracle_px: list[float]) -> dict[str, np.ndarray]:
    """name -> the matches PoseLib gets (M bool), for one record."""
    ratio_ok = ratio_test(rec.side[:, 0])
    kept = logits > 0
    out = {"PoseLib, ratio test": ratio_ok}
    for t in oracle_px:
        true = rec.sampson_px < t
        out[f"oracle {t:g} px"] = true
        out[f"oracle {t:g} px within the ratio test"] = true & ratio_ok
        out[f"network kept, less its matches beyond {t:g} px"] = kept & true
        out[f"network kept, plus the missed matches within {t:g} px"] = kept | true
    return out


def pose_anatomy(est, error, rec, logits: np.ndarray) -> list[float]:
    """[right (pose error under 10 deg), kept, kept false, kept true, inliers, inliers false, inliers true]
    of one pair (``error``: ``pose_error(est, rec)``): false beyond 4 px, true within 2 px of the
    ground truth's epipolar geometry."""
    kept, false, true = logits > 0, rec.sampson_px > 4, rec.sampson_px < 2
    inliers = est.inliers if est is not None else np.zeros(len(logits), bool)
    right = est is not None and max(error[:2]) < 10
    return (
        [float(right)]
        + [float(np.sum(m)) for m in (kept, kept & false, kept & true)]
        + [float(np.sum(m)) for m in (inliers, inliers & false, inliers & true)]
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--realpairs", type=Path, default=REALPAIRS)
    ap.add_argument("--feature-cache", type=Path, default=None)
    ap.add_argument("--max-keypoints", type=int, default=DEFAULT_MAX_KEYPOINTS)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--oracle-px", type=float, nargs="+", default=[1.0, 2.0, 4.0])
    ap.add_argument("--sets", nargs="+", default=list(SETS))
    ap.add_argument("--max-pairs", type=int, default=None, help="at most this many pairs per set")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    weights = args.weights or default_weights_path()
    model = load_network(weights)
    cache = FeatureCache(args.feature_cache, args.max_keypoints)
    table: dict[str, dict[str, float]] = {}
    share: dict[str, dict[str, float]] = {}  # mean matches given to PoseLib per pair
    anatomies: dict[str, np.ndarray] = {}
    for name, pairs in development_sets(args.realpairs, args.sets, args.max_pairs):
        errs: dict[str, list[list]] = {}
        counts: dict[str, list[int]] = {}
        anatomy = []  # per pair: right?, kept, kept false, kept true, inliers, inliers false, inliers true
        for i, pair in enumerate(pairs):
            rec = record_from_gt_pair(pair, cache)
            logits, E_net = model.score(rec.corr, network_side(rec, model.config.side_channels))
            corr = rec.corr.astype(np.float64)
            for seed in range(args.seeds):
                est = run_method("llha:auto", rec, logits, E_net, seed=1000 * seed + i)[0]
                error = pose_error(est, rec)
                errs.setdefault("llha default", [[] for _ in range(args.seeds)])[seed].append(error)
                if seed == 0:
                    anatomy.append(pose_anatomy(est, error, rec, logits))
            for v, mask in masks(rec, logits, args.oracle_px).items():
                counts.setdefault(v, []).append(int(mask.sum()))
                for seed in range(args.seeds):
                    est = estimate_pose("poselib", corr[mask], rec.K1, rec.K2, PIXEL_THRESHOLD, seed=1000 * seed + i)
                    errs.setdefault(v, [[] for _ in range(args.seeds)])[seed].append(pose_error(est, rec))
        for v, per_seed in errs.items():
            aucs = [pose_summary([e[0] for e in s], [e[1] for e in s])["AUC@10"] for s in per_seed]
            table.setdefault(v, {})[name] = float(np.mean(aucs))
            if v in counts:
                share.setdefault(v, {})[name] = float(np.mean(counts[v]))
        anatomies[name] = np.array(anatomy, float)
        print(f"{name}: {len(pairs)} pairs", flush=True)
    sets = [s for s in args.sets if any(s in row for row in table.values())]
    print(f"\nAUC@10 %, mean over {args.seeds} RANSAC seeds; SIFT {args.max_keypoints}; weights {weights}")
    print("(in brackets: the mean number of matches PoseLib gets per pair)\n")
    print("| matches given to PoseLib | " + " | ".join(sets) + " | mean |")
    print("|---|" + "---|" * (len(sets) + 1))
    for v, row in table.items():
        cells = [f"{row[s]:.1f}" + (f" ({share[v][s]:.0f})" if v in share else "") for s in sets]
        print(f"| {v} | " + " | ".join(cells) + f" | {np.mean([row[s] for s in sets]):.1f} |")
    print("\nllha's default pose (seed 0) by outcome, medians per pair: the network's kept matches (false:")
    print("beyond 4 px under the ground truth, true: within 2 px) and the pose's inliers\n")
    print("| set | pose | pairs | kept | kept false | kept true | inliers | inliers false | inliers true |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, a in anatomies.items():
        for label, rows in (("right", a[a[:, 0] == 1]), ("wrong", a[a[:, 0] == 0])):
            if len(rows):
                cells = " | ".join(f"{np.median(rows[:, j]):.0f}" for j in range(1, 7))
                print(f"| {name} | {label} | {len(rows)} | {cells} |")
    if args.json:
        args.json.write_text(json.dumps({"auc10": table, "matches": share}, indent=1) + "\n")


if __name__ == "__main__":
    main()
