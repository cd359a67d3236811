"""Issue 20's candidate lever before any training: how many true matches a second candidate
per keypoint would add to what the network sees.

    python benchmarks/bench_candidates.py [--max-keypoints 2000] [--max-pairs 60] [--feature-cache DIR]

For every pair of the development sets (``--max-pairs`` of each, evenly spaced as
``bench_frontier.development_sets`` picks them), per pair on average: the true matches
(Sampson distance under the ground-truth pose below ``--threshold-px``; 1.5 px, the label
threshold of the checkpoints since v4) among the nearest neighbours llha scores today,
among those passing the ratio test, and what a second candidate per keypoint would add:
the image-1 keypoints whose nearest neighbour is wrong that get a true match from their
second nearest neighbour, or from being the nearest neighbour in image 1 of an image-2
keypoint (the other direction). ``random`` is the same count for one random image-2 keypoint per image-1
keypoint: how many "true" matches a candidate scores by chance, lying near its epipolar
line, which the added counts should be read against.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from bench_frontier import SETS, development_sets

from llha_cli.feature_cache import FeatureCache
from llha_cli.features import Features, ratio_test
from llha_cli.geometry import essential_from_pose, fundamental_from_essential, sampson_distance

COLUMNS = ("nearest", "ratio test", "+ second nearest", "+ other direction", "random")


def candidate_counts(
    f1: Features, f2: Features, F: np.ndarray, threshold_px: float, rng: np.random.Generator
) -> dict[str, int]:
    """True matches (Sampson distance < ``threshold_px`` under ``F``, 3 x 3 in pixels) of each
    candidate source of one pair (:data:`COLUMNS`)."""
    d1, d2 = f1.descriptors, f2.descriptors
    sq = (d1 * d1).sum(1)[:, None] + (d2 * d2).sum(1)[None] - 2 * d1 @ d2.T
    two = np.argpartition(sq, 1, axis=1)[:, :2]
    near = np.take_along_axis(sq, two, 1)
    two = np.take_along_axis(two, np.argsort(near, 1), 1)  # nearest, second nearest
    dist = np.sqrt(np.maximum(np.sort(near, 1), 0))
    ratio = dist[:, 0] / np.maximum(dist[:, 1], 1e-12)
    rows = np.arange(len(d1))

    def true(i1: np.ndarray, i2: np.ndarray) -> np.ndarray:
        """M bool: keypoint pairs (M indices each) within the threshold."""
        return sampson_distance(f1.keypoints[i1], f2.keypoints[i2], F) < threshold_px

    first, second = true(rows, two[:, 0]), true(rows, two[:, 1])
    back = sq.argmin(0)  # every image-2 keypoint's nearest image-1 keypoint
    cols = np.arange(len(d2))
    missed = ~first[back]  # from image-1 keypoints whose own nearest neighbour is wrong
    gained = np.zeros(len(d1), bool)
    gained[back[missed][true(back[missed], cols[missed])]] = True
    return {
        "nearest": int(first.sum()),
        "ratio test": int((first & ratio_test(ratio)).sum()),
        "+ second nearest": int((second & ~first).sum()),
        "+ other direction": int(gained.sum()),
        "random": int(true(rows, rng.integers(0, len(d2), len(d1))).sum()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-keypoints", type=int, default=2000)
    ap.add_argument("--max-pairs", type=int, default=60, help="pairs per set (evenly spaced)")
    ap.add_argument("--feature-cache", type=Path, default=None)
    ap.add_argument("--threshold-px", type=float, default=1.5)
    ap.add_argument("--sets", nargs="+", default=list(SETS))
    args = ap.parse_args()
    cache = FeatureCache(args.feature_cache, args.max_keypoints)
    rng = np.random.default_rng(0)
    print(f"SIFT {args.max_keypoints}: true matches (Sampson < {args.threshold_px} px under GT) per pair, mean")
    print("\n| set (pairs) | candidates | " + " | ".join(COLUMNS) + " |")
    print("|---|---|" + "---|" * len(COLUMNS))
    for name, pairs in development_sets(args.sets, args.max_pairs):
        totals = dict.fromkeys(COLUMNS, 0)
        n_cand = 0
        for p in pairs:
            f1, f2 = cache.get(p.image1), cache.get(p.image2)
            F = fundamental_from_essential(essential_from_pose(p.R, p.t), p.K1, p.K2)
            for k, v in candidate_counts(f1, f2, F, args.threshold_px, rng).items():
                totals[k] += v
            n_cand += len(f1)
        n = len(pairs)
        cells = " | ".join(f"{totals[k] / n:.1f}" for k in COLUMNS)
        print(f"| {name} ({n}) | {n_cand / n:.0f} | {cells} |", flush=True)


if __name__ == "__main__":
    main()
