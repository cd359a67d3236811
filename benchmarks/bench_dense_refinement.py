"""Coarse to fine: llha's pose found on 2000 keypoints, refined on the nearest neighbours of a denser
extraction of the same images (issue 20's candidates and estimator levers together).

    python benchmarks/bench_dense_refinement.py [--seeds 3] [--per-set N] [--dense 4000 8000] [--feature-cache DIR]

Each image is extracted once at the largest ``--dense`` budget; its strongest 2000 keypoints (the
extraction is sorted by response, so they are what a 2000-keypoint run keeps) are the network's
input, as ``llha match`` at its defaults. Variants, over ``--seeds`` RANSAC seeds (pair i, seed s:
1000 s + i, as ``bench_postprocess.py``):

- ``llha default``: llha's pose policy on the 2000-keypoint matches (guided refinement on those);
- ``+ refined on D``: that pose refined once more, PoseLib's Cauchy refinement at the default scale,
  on every nearest-neighbour match of the strongest D keypoints within the default inlier threshold
  of it (``robust.guided_refinement``, the step ``llha match`` runs on its own candidates);
- ``PoseLib, ratio test, SIFT / RootSIFT at D`` and ``+ guided``: the classical pipeline at budget D
  (Lowe's 0.8 on the nearest neighbours, PoseLib at llha's threshold and refinement scale), and with
  the same guided step on its own nearest neighbours: the best classical configuration at that budget.

Prints AUC@10 (%) per development set of ``../shared/data/realpairs`` and the mean over sets, the
mean over seeds. Time is not measured here (``bench_frontier.py`` times whole matches).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
from bench_frontier import SETS, development_sets, print_variant_table, seed_mean_auc

from llha_cli.checkpoint import default_weights_path, load_network
from llha_cli.data.realpairs import record_from_gt_pair
from llha_cli.data.records import network_side
from llha_cli.defaults import DEFAULT_RANSAC_THRESHOLD_PX, DEFAULT_REFINE_SCALE_PX
from llha_cli.evaluation.methods import pose_error, run_user_mode
from llha_cli.feature_cache import FeatureCache
from llha_cli.features import Features, describe, ratio_test
from llha_cli.matcher_config import MatcherConfig
from llha_cli.robust import estimate_pose, guided_refinement

NETWORK_KEYPOINTS = 2000  # llha match's default budget: the network's input


class StrongestKeypoints:
    """A :class:`FeatureCache` view handing out each image's ``n`` strongest keypoints, their
    descriptors as ``descriptors`` (``sift`` or ``rootsift``: one SIFT cache serves both)."""

    def __init__(self, cache: FeatureCache, n: int, descriptors: str = "sift"):
        self.cache, self.n, self.descriptors = cache, n, descriptors
        self.sift_seconds = cache.sift_seconds

    def get(self, path) -> Features:
        f = self.cache.get(path)
        n = self.n
        return dataclasses.replace(
            f,
            keypoints=f.keypoints[:n],
            descriptors=describe(f.descriptors[:n], self.descriptors),
            scores=f.scores[:n],
            scale_angle=None if f.scale_angle is None else f.scale_angle[:n],
        )


def classical(rec, seed: int):
    """PoseLib on the ratio-test matches of ``rec`` and that pose guided on all of ``rec``'s
    matches: (estimate or None, guided estimate or None)."""
    good = ratio_test(rec.side[:, 0])
    if good.sum() < 5:
        return None, None
    corr = rec.corr.astype(np.float64)
    threshold, scale = DEFAULT_RANSAC_THRESHOLD_PX, DEFAULT_REFINE_SCALE_PX
    est = estimate_pose("poselib", corr[good], rec.K1, rec.K2, threshold, seed, refine_scale_px=scale)
    if est is None:
        return None, None
    return est, guided_refinement(corr, est, rec.K1, rec.K2, threshold, scale)


def add_error(errors: dict, variant: str, seed: int, est, rec) -> None:
    """Append ``est``'s pose error (the larger of rotation and translation direction, deg) to
    ``errors[variant][seed]``."""
    errors.setdefault(variant, {}).setdefault(seed, []).append(max(pose_error(est, rec)[:2]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--per-set", type=int, default=None, help="at most this many pairs a set (evenly spaced)")
    ap.add_argument("--dense", type=int, nargs="+", default=[4000, 8000], help="the refinement's keypoint budgets")
    ap.add_argument("--feature-cache", type=Path, default=None, help="SIFT features on disk, at max(--dense)")
    ap.add_argument("--no-classical", action="store_true", help="llha's rows only")
    args = ap.parse_args()
    if args.seeds < 1:
        ap.error("--seeds must be at least 1")
    if min(args.dense) < NETWORK_KEYPOINTS:
        ap.error(f"--dense budgets must be at least the network's {NETWORK_KEYPOINTS} keypoints")
    model = load_network(args.weights or default_weights_path())
    top = max(args.dense)
    sift = FeatureCache(args.feature_cache, top)
    table: dict[str, dict[str, float]] = {}
    for name, pairs in development_sets(list(SETS), args.per_set):
        errors: dict[str, dict[int, list[float]]] = {}  # variant -> seed -> pose errors
        for i, p in enumerate(pairs):
            rec = record_from_gt_pair(p, StrongestKeypoints(sift, NETWORK_KEYPOINTS))
            dense = {d: record_from_gt_pair(p, StrongestKeypoints(sift, d)) for d in args.dense}
            dense_root = (
                {}
                if args.no_classical
                else {d: record_from_gt_pair(p, StrongestKeypoints(sift, d, "rootsift")) for d in args.dense}
            )
            logits, E_net = model.score(rec.corr, network_side(rec, model.config.side_channels))
            for s in range(args.seeds):
                seed = 1000 * s + i
                est, _ = run_user_mode(MatcherConfig(seed=seed), rec, logits, E_net)
                add_error(errors, "llha default (2000 keypoints)", s, est, rec)
                for d, rd in dense.items():
                    ref = None
                    if est is not None:
                        ref = guided_refinement(
                            rd.corr.astype(np.float64), est, rec.K1, rec.K2, DEFAULT_RANSAC_THRESHOLD_PX,
                            DEFAULT_REFINE_SCALE_PX,
                        )  # fmt: skip
                    add_error(errors, f"llha default, + refined on {d}", s, ref, rec)
                    if args.no_classical:
                        continue
                    for kind, r in (("SIFT", rd), ("RootSIFT", dense_root[d])):
                        plain, guided = classical(r, seed)
                        add_error(errors, f"PoseLib, ratio test, {kind} at {d}", s, plain, rec)
                        add_error(errors, f"PoseLib, ratio test, {kind} at {d}, + guided", s, guided, rec)
        table[name] = seed_mean_auc(errors)
        print(f"{name}: {len(pairs)} pairs", flush=True)
    print(f"\nAUC@10 %, mean over {args.seeds} RANSAC seeds; {DEFAULT_RANSAC_THRESHOLD_PX:g} px, refinement "
          f"scale {DEFAULT_REFINE_SCALE_PX:g} px everywhere\n")  # fmt: skip
    print_variant_table(table)


if __name__ == "__main__":
    main()
