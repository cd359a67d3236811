"""Is 1 px the right inlier threshold, for llha and for the classical baseline alike?

On the development pairs of ``../shared/data/realpairs``, the same features and network scores
for every threshold: llha's default pose (``llha match --robust auto --ransac-threshold T``,
the user path, as ``llha eval``: ``evaluation.methods.run_user_mode``) and PoseLib on ratio-test matches at the
same threshold T (the strongest classical baseline), over several RANSAC seeds (pair ``i``,
seed ``s``: ``1000 * s + i``, as ``bench_postprocess.py``, so its 1 px rows are repeated here).
Prints AUC@10 per set and the mean, one row per method, threshold and refinement scale.

    python benchmarks/bench_ransac_threshold.py [--weights W] [--seeds 3] [--feature-cache DIR]
        [--thresholds 0.5 0.75 1 1.5 2 3] [--refine-scales half 0.25] [--descriptors rootsift]

``--refine-scales``: the Cauchy loss scale (pixels) of PoseLib's final refinement on the inliers,
for both sides (``llha match --refine-scale``); ``half``: PoseLib's own, half the threshold.

``--descriptors rootsift``: nearest neighbours and the ratio test on RootSIFT (the best classical
configuration at 2000 keypoints); llha's row is then llha on RootSIFT candidates, not the default.
``--guided``: a third row, the ratio test's pose refined again on every nearest-neighbour match near
it, as llha's default refines its own (0.24's guided refinement, given to the classical side too).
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
from llha_cli.defaults import DEFAULT_MAX_KEYPOINTS, DESCRIPTOR_KINDS
from llha_cli.evaluation.methods import pose_error, run_user_mode
from llha_cli.evaluation.metrics import pose_summary
from llha_cli.feature_cache import FeatureCache
from llha_cli.features import ratio_test
from llha_cli.matcher_config import MatcherConfig
from llha_cli.robust import estimate_pose, guided_refinement
from llha_cli.threads import single_threaded

LLHA, RATIO = "llha --robust auto (default)", "PoseLib, ratio test"
RATIO_GUIDED = "PoseLib, ratio test, guided refinement"  # the classical pipeline with llha's guided step


@single_threaded
def llha_pose(rec, logits: np.ndarray, E_net: np.ndarray | None, threshold_px: float, seed: int,
              refine_scale_px: float | None = None):  # fmt: skip
    """``llha match``'s pose on a record with its ground-truth K, at ``threshold_px`` (and
    ``refine_scale_px``, None: PoseLib's own)."""
    config = MatcherConfig(robust="auto", ransac_threshold_px=threshold_px, seed=seed, refine_scale_px=refine_scale_px)
    return run_user_mode(config, rec, logits, E_net)[0]


@single_threaded
def ratio_test_pose(rec, threshold_px: float, seed: int, refine_scale_px: float | None = None):
    """PoseLib on the ratio test's matches at ``threshold_px`` (and ``refine_scale_px``)."""
    keep = ratio_test(rec.side[:, 0])
    return estimate_pose("poselib", rec.corr[keep].astype(np.float64), rec.K1, rec.K2, threshold_px, seed=seed,
                         refine_scale_px=refine_scale_px)  # fmt: skip


@single_threaded
def guided_ratio_test_pose(rec, threshold_px: float, seed: int, refine_scale_px: float | None = None):
    """:func:`ratio_test_pose` refined again on every nearest-neighbour match within ``threshold_px`` of it
    (:func:`~llha_cli.robust.guided_refinement`, as llha's default does with its own pose)."""
    est = ratio_test_pose(rec, threshold_px, seed, refine_scale_px)
    if est is None:
        return None
    scale = threshold_px / 2 if refine_scale_px is None else refine_scale_px
    return guided_refinement(rec.corr.astype(np.float64), est, rec.K1, rec.K2, threshold_px, scale)


def refine_scale(text: str) -> float | None:
    """``--refine-scales`` entry: ``half`` (PoseLib's own) or pixels."""
    return None if text == "half" else float(text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--realpairs", type=Path, default=REALPAIRS)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--thresholds", type=float, nargs="+", default=[0.5, 0.75, 1.0, 1.5, 2.0, 3.0])
    ap.add_argument("--refine-scales", type=refine_scale, nargs="+", default=[None],
                    help="PoseLib's refinement loss scales, pixels, or half (its own: half the threshold)")  # fmt: skip
    ap.add_argument("--feature-cache", type=Path, default=None)
    ap.add_argument("--descriptors", choices=DESCRIPTOR_KINDS, default="sift")
    ap.add_argument("--max-keypoints", type=int, default=DEFAULT_MAX_KEYPOINTS)
    ap.add_argument("--sets", nargs="+", default=list(SETS))
    ap.add_argument("--max-pairs", type=int, default=None, help="at most this many pairs per set")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--guided", action="store_true", help="also the ratio test's pose with guided refinement")
    args = ap.parse_args()
    model = load_network(args.weights or default_weights_path())
    cache = FeatureCache(args.feature_cache, args.max_keypoints, descriptors=args.descriptors)
    variants = [(th, sc) for th in args.thresholds for sc in args.refine_scales]
    table: dict[tuple[str, float, float | None], dict[str, float]] = {}
    for name, pairs in development_sets(args.realpairs, args.sets, args.max_pairs):
        errs: dict[tuple[str, float, float | None], list[list]] = {}
        for i, pair in enumerate(pairs):
            rec = record_from_gt_pair(pair, cache)
            logits, E_net = model.score(rec.corr, network_side(rec, model.config.side_channels))
            for th, sc in variants:
                for s in range(args.seeds):
                    seed = 1000 * s + i
                    poses = [
                        (LLHA, llha_pose(rec, logits, E_net, th, seed, sc)),
                        (RATIO, ratio_test_pose(rec, th, seed, sc)),
                    ]
                    if args.guided:
                        poses.append((RATIO_GUIDED, guided_ratio_test_pose(rec, th, seed, sc)))
                    for who, est in poses:
                        errs.setdefault((who, th, sc), [[] for _ in range(args.seeds)])[s].append(pose_error(est, rec))
        for key, per_seed in errs.items():
            aucs = [pose_summary([e[0] for e in s], [e[1] for e in s])["AUC@10"] for s in per_seed]
            table.setdefault(key, {})[name] = float(np.mean(aucs))
        print(f"{name}: {len(pairs)} pairs", flush=True)
    sets = [s for s in args.sets if any(s in row for row in table.values())]
    print(f"\nAUC@10 %, mean over {args.seeds} RANSAC seeds, {args.descriptors}, {args.max_keypoints} keypoints, "
          f"weights {args.weights or default_weights_path()}\n")  # fmt: skip
    print("| method | threshold px | refinement scale px | " + " | ".join(sets) + " | mean |")
    print("|---|---|---|" + "---|" * (len(sets) + 1))
    for who in (LLHA, RATIO, RATIO_GUIDED):
        for th, sc in variants:
            if (who, th, sc) not in table:
                continue
            vals = [table[(who, th, sc)][s] for s in sets]
            scale = f"{th / 2:g} (half)" if sc is None else f"{sc:g}"
            print(f"| {who} | {th:g} | {scale} | " + " | ".join(f"{x:.1f}" for x in vals) + f" | {np.mean(vals):.1f} |")
    if args.json:
        rows = [{"method": who, "threshold_px": th, "refine_scale_px": sc, "auc10": row}
                for (who, th, sc), row in table.items()]  # fmt: skip
        args.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
