"""How often is the prior pose (PoseLib on the ratio-test matches, ``llha_cli.prior_pose``) right,
in training data and on the development sets? The network that reads it (``--side-info
ratio+mutual+frame+prior``) can only learn to doubt it from training pairs where it is wrong.

    python benchmarks/bench_prior_pose.py --data DATA [--every 8] [--feature-cache DIR]

Prints, per source, the fraction of pairs whose prior pose is within 2 / 5 deg of the ground-truth
rotation and beyond 10 deg (no pose counts as beyond), the fraction the support gate takes out (fewer
than ``PRIOR_MIN_INLIERS`` inliers: no prior) and how many of those, and of the rest, are beyond 10 deg.
``--every N``: every N-th shard of ``--data``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from bench_frontier import SETS, development_sets

from llha_cli.data.realpairs import record_from_gt_pair
from llha_cli.data.records import load_shard
from llha_cli.feature_cache import FeatureCache
from llha_cli.features import ratio_test
from llha_cli.geometry import rotation_error_deg
from llha_cli.prior_pose import (
    PRIOR_ITERATIONS,
    PRIOR_MIN_INLIERS,
    PRIOR_REFINE_SCALE_PX,
    PRIOR_SEED,
    PRIOR_THRESHOLD_PX,
)
from llha_cli.robust import poselib_essential


def prior_rotation_error(rec) -> tuple[float, int]:
    """(rotation error deg against the ground truth, inliers) of the record's prior pose before the
    support gate; (180, 0) without one."""
    keep = ratio_test(rec.side[:, 0])
    if keep.sum() < 5:
        return 180.0, 0
    est = poselib_essential(rec.corr[keep].astype(np.float64), rec.K1, rec.K2, PRIOR_THRESHOLD_PX, PRIOR_SEED,
                            options=PRIOR_ITERATIONS, refine_scale_px=PRIOR_REFINE_SCALE_PX)  # fmt: skip
    return (180.0, 0) if est is None else (rotation_error_deg(est.R, rec.R), int(est.inliers.sum()))


def summary(name: str, rows: list[tuple[float, int]]) -> None:
    e, n = np.array([r[0] for r in rows]), np.array([r[1] for r in rows])
    gated = n < PRIOR_MIN_INLIERS

    def wrong(sel):
        return f"{np.mean(e[sel] > 10):.2f}" if sel.any() else "-"

    print(f"| {name} | {len(e)} | {np.mean(e < 2):.2f} | {np.mean(e < 5):.2f} | {np.mean(e > 10):.2f} | "
          f"{gated.mean():.2f} | {wrong(gated)} | {wrong(~gated)} |", flush=True)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="a dataset folder (llha data build)")
    ap.add_argument("--every", type=int, default=8, help="every N-th shard")
    ap.add_argument("--feature-cache", type=Path, default=None)
    ap.add_argument("--sets", nargs="+", default=list(SETS))
    args = ap.parse_args()
    print("| source | pairs | within 2 deg | within 5 deg | beyond 10 deg | gated | beyond 10 deg: gated | the rest |")
    print("|---|---|---|---|---|---|---|---|")
    shards = sorted(args.data.glob("shard_*.npz"))[:: args.every]
    summary(f"{args.data.name} (every {args.every}th shard)", [prior_rotation_error(r) for s in shards
                                                             for r in load_shard(s)])  # fmt: skip
    cache = FeatureCache(args.feature_cache, 2000)
    for name, pairs in development_sets(args.sets):
        summary(name, [prior_rotation_error(record_from_gt_pair(p, cache)) for p in pairs])


if __name__ == "__main__":
    main()
