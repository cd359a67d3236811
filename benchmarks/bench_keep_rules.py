"""Which matches go into PoseLib, and which pose wins (issue 20's "scores in the estimator"
lever): the network's keep rule against the ratio test at a large keypoint budget, with the
same network scores for every variant, and a competition between the poses of several
candidate sets judged on all nearest-neighbour matches.

    python benchmarks/bench_keep_rules.py [--weights W] [--max-keypoints 8000] [--per-set 60]
        [--seeds 0 1 2] [--feature-cache DIR] [--sets ...]

Pairs: the training validation subset (``--per-set`` of each development set of
``../shared/data/realpairs``, evenly spaced as ``llha train --val-max-pairs`` takes them).
Every variant is PoseLib at 1 px (llha's ``ransac_threshold_px``), seeded with each of
``--seeds``; the table is the mean over seeds of AUC@10 (%). Variants:

- ``llha default``: ``--robust auto`` (network logit > 0, PROSAC by logit);
- ``ratio test, SIFT`` / ``ratio test, RootSIFT``: the classical pipeline (Lowe 0.8, uniform
  sampling), RootSIFT with its own nearest neighbours;
- ``logit > T``: other keep thresholds (PROSAC by logit);
- ``logit > 0 and ratio``: both rules; ``ratio, PROSAC by logit``: the ratio test's matches
  sampled in the network's order;
- ``best of A vs B by C``: the poses of candidate sets A and B, the one scoring higher on
  criterion C over all NN matches: ``count`` (matches within 1 px Sampson) or ``weighted``
  (the same count weighted by ``relu(tanh(logit))``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
from bench_frontier import ROOT, SETS, print_variant_table, seed_mean_auc

from llha_cli.checkpoint import default_weights_path, load_network
from llha_cli.data.realpairs import read_pairs_jsonl, record_from_gt_pair
from llha_cli.data.records import network_side
from llha_cli.evaluation.methods import pose_error, run_method
from llha_cli.feature_cache import FeatureCache
from llha_cli.features import RATIO_TEST_THRESHOLD, root_sift
from llha_cli.geometry import essential_from_pose, mean_focal, normalize_keypoints, sampson_distance
from llha_cli.robust import estimate_pose

FAIL_DEG = 180.0


def rootsift_ratio_corr(f1, f2, K1, K2) -> np.ndarray:
    """M x 4 normalised RootSIFT ratio-test matches (OpenCV brute force, k = 2)."""
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(root_sift(f1.descriptors), root_sift(f2.descriptors), k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < RATIO_TEST_THRESHOLD * m[1].distance]
    i1 = np.array([m.queryIdx for m in good], np.int64)
    i2 = np.array([m.trainIdx for m in good], np.int64)
    return np.c_[normalize_keypoints(f1.keypoints[i1], K1), normalize_keypoints(f2.keypoints[i2], K2)]


def poselib(corr: np.ndarray, K1, K2, seed: int, scores: np.ndarray | None = None):
    if len(corr) < 5:
        return None
    return estimate_pose("poselib", corr, K1, K2, 1.0, seed, scores=scores)


def support(est, corr: np.ndarray, focal: float, weights: np.ndarray | None) -> float:
    """Matches of ``corr`` within 1 px Sampson of the pose, optionally weighted."""
    if est is None:
        return -np.inf
    r = focal * sampson_distance(corr[:, :2], corr[:, 2:4], essential_from_pose(est.R, est.t))
    inside = r < 1.0
    return float(inside.sum() if weights is None else (inside * weights).sum())


def candidate_poses(rec, logits, E, rs_corr, seed: int) -> dict:
    K1, K2 = np.asarray(rec.K1, float), np.asarray(rec.K2, float)
    corr = rec.corr.astype(np.float64)
    ratio_ok = rec.side[:, 0] < RATIO_TEST_THRESHOLD
    poses = {
        "llha default": run_method("llha:auto", rec, logits, E, seed=seed)[0],
        "ratio test, SIFT": poselib(corr[ratio_ok], K1, K2, seed),
        "ratio test, RootSIFT": poselib(rs_corr, K1, K2, seed),
    }
    for t in (-1.0, 0.5, 1.0):
        keep = logits > t
        poses[f"logit > {t:g}"] = poselib(corr[keep], K1, K2, seed, logits[keep])
    keep = (logits > 0) & ratio_ok
    poses["logit > 0 and ratio"] = poselib(corr[keep], K1, K2, seed, logits[keep])
    poses["ratio, PROSAC by logit"] = poselib(corr[ratio_ok], K1, K2, seed, logits[ratio_ok])
    return poses


COMPETITIONS = {
    "llha default vs ratio test, RootSIFT": ("llha default", "ratio test, RootSIFT"),
    "llha default vs ratio test, SIFT": ("llha default", "ratio test, SIFT"),
    "llha default vs logit > 1": ("llha default", "logit > 1"),
    "llha default vs logit > 0 and ratio": ("llha default", "logit > 0 and ratio"),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--max-keypoints", type=int, default=8000)
    ap.add_argument("--per-set", type=int, default=60)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--feature-cache", type=Path, default=None)
    ap.add_argument("--sets", nargs="+", default=list(SETS))
    args = ap.parse_args()
    weights = args.weights or default_weights_path()
    model = load_network(weights, backend="numpy")
    cache = FeatureCache(args.feature_cache, args.max_keypoints)
    print(f"weights {weights}, SIFT {args.max_keypoints}, seeds {args.seeds}; AUC@10 (%), mean over seeds", flush=True)
    table: dict[str, dict[str, float]] = {}
    for s in args.sets:
        path = ROOT / s / "pairs.jsonl"
        if not path.is_file():
            continue
        gt = read_pairs_jsonl(path)
        gt = gt[:: max(1, len(gt) // args.per_set)][: args.per_set]  # as load_validation_pairs
        errors: dict[str, dict[int, list[float]]] = {}
        for pair in gt:
            rec = record_from_gt_pair(pair, cache)
            logits, E = model.score(rec.corr, network_side(rec, model.config.side_channels))
            logits = np.asarray(logits, np.float64)
            rs_corr = rootsift_ratio_corr(cache.get(pair.image1), cache.get(pair.image2), pair.K1, pair.K2)
            corr = rec.corr.astype(np.float64)
            focal = mean_focal(np.asarray(rec.K1, float), np.asarray(rec.K2, float))
            weights_nn = np.maximum(np.tanh(logits), 0)
            for seed in args.seeds:
                poses = candidate_poses(rec, logits, E, rs_corr, seed)
                err = {n: (FAIL_DEG if est is None else max(pose_error(est, rec)[:2])) for n, est in poses.items()}
                for crit, w in (("count", None), ("weighted", weights_nn)):
                    for name, members in COMPETITIONS.items():
                        best = max(members, key=lambda m: support(poses[m], corr, focal, w))
                        err[f"best of {name} by {crit}"] = err[best]
                for n, e in err.items():
                    errors.setdefault(n, {}).setdefault(seed, []).append(e)
        table[s] = seed_mean_auc(errors)
        print(f"{s}: {len(gt)} pairs", flush=True)
    print_variant_table(table)


if __name__ == "__main__":
    main()
