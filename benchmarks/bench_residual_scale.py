"""Could a pair choose its own inlier threshold? The residual scale of the 1 px fit, per set.

``bench_ransac_threshold.py`` found the kitchen better at 2 px and Middlebury at 1 px or below, for
llha and the ratio test alike. A per-pair threshold needs a statistic that tells such pairs apart. This
prints, per development set, the spread (10 / 25 / 50 / 75 / 90th percentiles over the pairs) of
one candidate: the median Sampson distance (px) under the 1 px pose of the matches given to the
estimator that lie within 4 px of it (llha: the network's kept matches; the baseline: the ratio
test's).

    python benchmarks/bench_residual_scale.py [--weights W] [--feature-cache DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from bench_ransac_threshold import llha_pose, ratio_test_pose
from devsets import REALPAIRS, SETS, development_sets

from llha_cli.checkpoint import default_weights_path, load_network
from llha_cli.data.realpairs import record_from_gt_pair
from llha_cli.data.records import network_side
from llha_cli.defaults import DEFAULT_MAX_KEYPOINTS
from llha_cli.feature_cache import FeatureCache
from llha_cli.features import ratio_test
from llha_cli.geometry import essential_from_pose, sampson_distance_px

BAND_PX = 4.0
PERCENTILES = (10, 25, 50, 75, 90)


def residual_scale(est, corr: np.ndarray, K1: np.ndarray, K2: np.ndarray) -> float:
    """Median Sampson distance (px) under ``est`` of the matches ``corr`` (normalised, M x 4)
    within :data:`BAND_PX` of it; NaN without a pose or such matches."""
    if est is None:
        return float("nan")
    r = sampson_distance_px(corr.astype(np.float64), essential_from_pose(est.R, est.t), K1, K2)
    band = r[r < BAND_PX]
    return float(np.median(band)) if len(band) else float("nan")


def spread(values: list[float]) -> str:
    """The :data:`PERCENTILES` of ``values`` (NaN left out), as text."""
    return " ".join(f"{x:.2f}" for x in np.nanpercentile(values, PERCENTILES))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--realpairs", type=Path, default=REALPAIRS)
    ap.add_argument("--feature-cache", type=Path, default=None)
    ap.add_argument("--sets", nargs="+", default=list(SETS))
    args = ap.parse_args()
    model = load_network(args.weights or default_weights_path())
    cache = FeatureCache(args.feature_cache, DEFAULT_MAX_KEYPOINTS)
    print(f"median Sampson distance (px) within {BAND_PX:g} px of the 1 px pose; percentiles {PERCENTILES} over pairs")
    for name, pairs in development_sets(args.realpairs, args.sets):
        llha, ratio = [], []
        for i, pair in enumerate(pairs):
            rec = record_from_gt_pair(pair, cache)
            logits, E_net = model.score(rec.corr, network_side(rec, model.config.side_channels))
            est = llha_pose(rec, logits, E_net, 1.0, i)
            llha.append(residual_scale(est, rec.corr[logits > 0], rec.K1, rec.K2))
            keep = ratio_test(rec.side[:, 0])
            ratio.append(residual_scale(ratio_test_pose(rec, 1.0, i), rec.corr[keep], rec.K1, rec.K2))
        print(f"{name:20s} llha {spread(llha)} | ratio test {spread(ratio)}", flush=True)


if __name__ == "__main__":
    main()
