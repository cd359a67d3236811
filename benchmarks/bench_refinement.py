"""The network's scores in the pose's final refinement (issue 20's estimator lever): does a
score-weighted refinement of llha's default pose beat the default?

    python benchmarks/bench_refinement.py [--feature-cache DIR] [--max-pairs 60] [--max-keypoints 2000] [--seeds 0 1 2]

Every variant starts from llha's default pose (``--robust auto``: logit > 0, PoseLib PROSAC by
logit, 1 px, its LO and final refinement on the inliers) and refines it again with PoseLib's
non-linear relative-pose refinement as llha's no-RANSAC pose runs it (Sampson error, Cauchy loss of
scale ``--scale`` px, ``robust.no_ransac.poselib_refine``):

- ``default``: no second refinement (what ``llha match`` returns);
- ``kept``: over every match the network keeps (logit > 0), each once;
- ``kept, weighted``: the same, a match counted ``1 + floor(min(logit, 3))`` times (weights 1-4:
  PoseLib's refinement takes no weights, so a weight is a repeat);
- ``inliers, weighted``: only the default pose's inliers, weighted the same way;
- ``guided``: every candidate, kept or not, within ``--guided-px`` px (Sampson) of the default pose,
  each once (the true matches the network dropped, found by the pose instead of by the scores);
- ``poselib ratio``: PoseLib on ratio-test matches, the classical reference.

AUC@10 (%) per development set of ``../shared/data/realpairs``, mean over RANSAC seeds.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from bench_frontier import SETS, development_sets, print_variant_table, seed_mean_auc

from llha_cli.checkpoint import default_weights_path, load_network
from llha_cli.data.realpairs import record_from_gt_pair
from llha_cli.data.records import network_side
from llha_cli.evaluation.methods import pose_error, run_method
from llha_cli.feature_cache import FeatureCache
from llha_cli.robust import guided_refinement
from llha_cli.robust.no_ransac import poselib_refine
from llha_cli.robust.registry import PoseEstimate


def score_repeats(logits: np.ndarray, top: float = 3.0) -> np.ndarray:
    """How many times each match enters the refinement: ``1 + floor(clip(logit, 0, top))``."""
    return 1 + np.floor(np.clip(logits, 0, top)).astype(int)


def refine(rec, est: PoseEstimate, use: np.ndarray, repeats: np.ndarray, scale_px: float) -> PoseEstimate:
    """llha's PoseLib refinement (Cauchy, ``scale_px``) of ``est`` over the matches ``use``, each
    ``repeats`` times; ``est`` where it fails."""
    idx = np.repeat(np.flatnonzero(use), repeats[use])
    corr = rec.corr.astype(np.float64)[idx]
    return poselib_refine(corr, np.ones(len(idx), bool), rec.K1, rec.K2, est, scale_px)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--max-keypoints", type=int, default=2000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--feature-cache", type=Path, default=None)
    ap.add_argument("--sets", nargs="+", default=list(SETS))
    ap.add_argument("--max-pairs", type=int, default=None, help="at most this many pairs per set (evenly spaced)")
    ap.add_argument("--scale", type=float, default=1.0, help="the Cauchy loss scale in pixels")
    ap.add_argument("--guided-px", type=float, default=2.0, help="the guided variant's band around the pose")
    args = ap.parse_args()
    weights = args.weights or default_weights_path()
    model = load_network(weights, backend="numpy")
    cache = FeatureCache(args.feature_cache, args.max_keypoints)
    print(f"weights {weights}, SIFT {args.max_keypoints}, seeds {args.seeds}, refinement CAUCHY "
          f"{args.scale:g} px; AUC@10 (%), mean over seeds", flush=True)  # fmt: skip
    t0 = time.perf_counter()
    table: dict[str, dict[str, float]] = {}
    for s, gt in development_sets(args.sets, args.max_pairs):
        errors: dict[str, dict[int, list[float]]] = {}
        for pair in gt:
            rec = record_from_gt_pair(pair, cache)
            raw, E = model.score(rec.corr, network_side(rec, model.config.side_channels))
            logits = np.asarray(raw, np.float64)
            kept, ones, reps = logits > 0, np.ones(len(logits), int), score_repeats(logits)
            for seed in args.seeds:
                est = run_method("llha:auto", rec, logits, np.asarray(E, np.float64), seed=seed)[0]
                poses = {"default": est}
                if est is not None:
                    poses["kept"] = refine(rec, est, kept, ones, args.scale)
                    poses["kept, weighted"] = refine(rec, est, kept, reps, args.scale)
                    poses["inliers, weighted"] = refine(rec, est, est.inliers & kept, reps, args.scale)
                    corr = rec.corr.astype(np.float64)
                    poses["guided"] = guided_refinement(corr, est, rec.K1, rec.K2, args.guided_px, args.scale)
                else:
                    poses.update({"kept": None, "kept, weighted": None, "inliers, weighted": None, "guided": None})
                poses["poselib ratio"] = run_method("poselib", rec, None, None, seed=seed)[0]
                for name, p in poses.items():
                    errors.setdefault(name, {}).setdefault(seed, []).append(max(pose_error(p, rec)[:2]))
        table[s] = seed_mean_auc(errors)
        print(f"{s}: {len(gt)} pairs, {time.perf_counter() - t0:.0f} s", flush=True)
    print_variant_table(table)


if __name__ == "__main__":
    main()
