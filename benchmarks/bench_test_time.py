"""Test-time levers for the bundled network, no retraining (issue 20): does scoring a pair
in both directions, adding the other direction's nearest neighbours as candidates, or
averaging several checkpoints' logits beat the default?

    python benchmarks/bench_test_time.py [--weights W] [--extra-weights W2 W3 ...]
        [--max-keypoints 2000] [--seeds 0 1 2] [--feature-cache DIR] [--sets ...] [--max-pairs N]

Every pair of each development set of ``../shared/data/realpairs``; every variant is llha's
``--robust auto`` pose stage (logit > 0, PoseLib PROSAC by logit, 1 px) on the same SIFT
features, seeded with each of ``--seeds``; the table is the mean over seeds of AUC@10 (%).

- ``default``: image 1 -> image 2 nearest neighbours, one forward pass (what ``llha match`` runs);
- ``both directions``: the same candidates; a mutual match's logit is the mean of its logit
  from this pass and from a second pass on the swapped pair (image 2 -> image 1 candidates);
- ``union``: the candidates of both directions (the 2 -> 1 matches that are not mutual
  added, swapped to image-1-first), each with the logit of the pass that found it;
- ``union, both directions``: the union, mutual matches with the mean of both passes;
- ``ensemble``: the mean logit of ``--weights`` and every ``--extra-weights`` on the default
  candidates (only with ``--extra-weights``);
- ``candidates mutual-or-ratio``: the network scores only the mutual or ratio < 0.9 nearest
  neighbours (``--candidates mutual-or-ratio``, the mapping default), one pass on that subset;
- ``poselib ratio``: the classical pipeline (Lowe 0.8), for reference; ``poselib ratio,
  RootSIFT``: the same on RootSIFT's own nearest neighbours (``bench_keep_rules.py``'s).

A second table: per set, the median number of matches the default keeps (logit > 0) and the
ratio test keeps, and the median share of them within :data:`TRUE_PX` px (Sampson, true
pose) of the true epipolar geometry.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from bench_frontier import SETS, development_sets, print_variant_table, seed_mean_auc
from bench_keep_rules import FAIL_DEG, poselib, rootsift_ratio_corr

from llha_cli.checkpoint import default_weights_path, load_network
from llha_cli.data.records import make_record, network_side
from llha_cli.evaluation.methods import pose_error, run_method
from llha_cli.feature_cache import FeatureCache
from llha_cli.features import candidate_mask, match_nearest_neighbour, ratio_test
from llha_cli.geometry import normalize_keypoints

TRUE_PX = 1.5  # the training labels' threshold (model card, run 6)


def logits_of(model, corr: np.ndarray, side: np.ndarray) -> np.ndarray:
    return np.asarray(model.score(corr, side)[0], np.float64)


def pair_variants(pair, cache: FeatureCache, models: list) -> dict:
    """name -> (record, logits, the network's E) for one GT pair."""
    f1, f2 = cache.get(pair.image1), cache.get(pair.image2)
    m12 = match_nearest_neighbour(f1.descriptors, f2.descriptors)
    m21 = match_nearest_neighbour(f2.descriptors, f1.descriptors)
    x1, x2 = normalize_keypoints(f1.keypoints, pair.K1), normalize_keypoints(f2.keypoints, pair.K2)
    c12 = np.c_[x1[m12.idx1], x2[m12.idx2]]
    c21 = np.c_[x2[m21.idx1], x1[m21.idx2]]  # the swapped pair: image 2's keypoints first
    main = models[0]
    raw12, E = main.score(c12, m12.side_info())
    l12 = np.asarray(raw12, np.float64)
    l21 = logits_of(main, c21, m21.side_info())
    row_of = np.full(len(f2.keypoints), -1)
    row_of[m21.idx1] = np.arange(len(m21.idx1))
    back = row_of[m12.idx2]  # the 2 -> 1 row of each 1 -> 2 match's image-2 keypoint
    mutual = m12.mutual & (back >= 0)
    both = l12.copy()
    both[mutual] = 0.5 * (l12[mutual] + l21[back[mutual]])
    rec = make_record(c12, m12.side_info(), pair.R, pair.t, pair.K1, pair.K2)
    added = ~m21.mutual
    cu = np.r_[c12, np.c_[c21[added, 2:], c21[added, :2]]]
    rec_u = make_record(cu, np.r_[m12.side_info(), m21.side_info()[added]], pair.R, pair.t, pair.K1, pair.K2)
    E = np.asarray(E, np.float64)
    out = {
        "default": (rec, l12, E),
        "both directions": (rec, both, E),
        "union": (rec_u, np.r_[l12, l21[added]], E),
        "union, both directions": (rec_u, np.r_[both, l21[added]], E),
    }
    if len(models) > 1:
        out["ensemble"] = (rec, np.mean([l12] + [logits_of(m, c12, m12.side_info()) for m in models[1:]], 0), E)
    sub = candidate_mask(m12.ratio, m12.mutual, "mutual-or-ratio")
    rec_c = make_record(c12[sub], m12.side_info()[sub], pair.R, pair.t, pair.K1, pair.K2)
    raw_c, E_c = main.score(rec_c.corr, network_side(rec_c, main.config.side_channels))
    out["candidates mutual-or-ratio"] = (rec_c, np.asarray(raw_c, np.float64), np.asarray(E_c, np.float64))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--extra-weights", type=Path, nargs="*", default=[], help="checkpoints averaged in 'ensemble'")
    ap.add_argument("--max-keypoints", type=int, default=2000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--feature-cache", type=Path, default=None)
    ap.add_argument("--sets", nargs="+", default=list(SETS))
    ap.add_argument("--max-pairs", type=int, default=None, help="at most this many pairs per set (evenly spaced)")
    args = ap.parse_args()
    weights = args.weights or default_weights_path()
    models = [load_network(w, backend="numpy") for w in (weights, *args.extra_weights)]
    cache = FeatureCache(args.feature_cache, args.max_keypoints)
    print(f"weights {weights} (+ {[str(w) for w in args.extra_weights]}), SIFT {args.max_keypoints}, "
          f"seeds {args.seeds}; AUC@10 (%), mean over seeds", flush=True)  # fmt: skip
    t0 = time.perf_counter()
    table: dict[str, dict[str, float]] = {}
    kept: dict[str, np.ndarray] = {}
    for s, gt in development_sets(args.sets, args.max_pairs):
        errors: dict[str, dict[int, list[float]]] = {}
        kept_rows = []
        for pair in gt:
            variants = pair_variants(pair, cache, models)
            rec = variants["default"][0]
            true = rec.sampson_px < TRUE_PX
            keep, ratio_ok = variants["default"][1] > 0, ratio_test(rec.side[:, 0])
            rs_corr = rootsift_ratio_corr(cache.get(pair.image1), cache.get(pair.image2), pair.K1, pair.K2)
            kept_rows.append([keep.sum(), true[keep].mean() if keep.any() else 0.0,
                              ratio_ok.sum(), true[ratio_ok].mean() if ratio_ok.any() else 0.0])  # fmt: skip
            for seed in args.seeds:
                for name, (r, logits, E) in variants.items():
                    est = run_method("llha:auto", r, logits, E, seed=seed)[0]
                    errors.setdefault(name, {}).setdefault(seed, []).append(max(pose_error(est, r)[:2]))
                est = run_method("poselib", rec, None, None, seed=seed)[0]
                errors.setdefault("poselib ratio", {}).setdefault(seed, []).append(max(pose_error(est, rec)[:2]))
                est = poselib(rs_corr, pair.K1, pair.K2, seed)
                err = FAIL_DEG if est is None else max(pose_error(est, rec)[:2])
                errors.setdefault("poselib ratio, RootSIFT", {}).setdefault(seed, []).append(err)
        table[s] = seed_mean_auc(errors)
        kept[s] = np.median(np.array(kept_rows, float), 0)
        print(f"{s}: {len(gt)} pairs, {time.perf_counter() - t0:.0f} s", flush=True)
    print_variant_table(table)
    print(f"\n| set | kept by logit > 0 | of them within {TRUE_PX} px | kept by the ratio test | of them |")
    print("|---|---|---|---|---|")
    for s, (n_keep, p_keep, n_ratio, p_ratio) in kept.items():
        print(f"| {s} | {n_keep:.0f} | {100 * p_keep:.0f}% | {n_ratio:.0f} | {100 * p_ratio:.0f}% |")


if __name__ == "__main__":
    main()
