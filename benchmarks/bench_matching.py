"""Nearest-neighbour matching at many keypoints: the exact blocked search against OpenCV
FLANN (approximate), on real SIFT descriptors.

    python benchmarks/bench_matching.py [--sizes 2000 8000] [--repeats 3]

Descriptors of the Leuven pair resized to 1536 px (2000 or 8000 keypoints). Prints the
median time of `features.match_nearest_neighbour` with 1 and 2 threads, and of FLANN
(KD-trees, 2-NN plus the reverse 1-NN for the mutual flag) with how many of the exact
nearest neighbours it finds, overall and among the matches passing the ratio test.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the llha command sets it

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def timed(fn, repeats, *args):
    fn(*args)
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn(*args)
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), out


def flann_match(flann, d1, d2) -> np.ndarray:
    knn = flann.knnMatch(d1, d2, k=2)
    flann.match(d2, d1)  # the reverse nearest neighbour, for the mutual flag
    return np.array([m[0].trainIdx for m in knn])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[2000, 8000])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    from llha_cli.features import detect_sift, match_nearest_neighbour

    grays = []
    for name in ("leuvenA.jpg", "leuvenB.jpg"):
        g = cv2.imread(str(ROOT / "examples" / "leuven" / name), cv2.IMREAD_GRAYSCALE)
        s = 1536 / max(g.shape)
        grays.append(cv2.resize(g, None, fx=s, fy=s, interpolation=cv2.INTER_CUBIC))
    for n in args.sizes:
        d1, d2 = (detect_sift(g, n).descriptors for g in grays)
        t1, exact = timed(match_nearest_neighbour, args.repeats, d1, d2, 1)
        t2, _ = timed(match_nearest_neighbour, args.repeats, d1, d2, 2)
        print(f"{len(d1)} x {len(d2)} descriptors: exact {1000 * t1:.0f} ms (1 thread), {1000 * t2:.0f} ms (2 threads)")
        distinctive = exact.ratio < 0.8
        for trees, checks in ((4, 32), (4, 64), (8, 128)):
            flann = cv2.FlannBasedMatcher({"algorithm": 1, "trees": trees}, {"checks": checks})

            tf, nn = timed(flann_match, args.repeats, flann, d1, d2)
            found = nn == exact.idx2
            print(
                f"  FLANN trees {trees} checks {checks}: {1000 * tf:.0f} ms, finds the exact neighbour for "
                f"{100 * np.mean(found):.1f} % of matches, {100 * np.mean(found[distinctive]):.1f} % of ratio-test "
                "ones"
            )


if __name__ == "__main__":
    main()
