"""Can a cheap look at a pair tell, before the full match, that it will not verify?
(Issue 19's speed target: skipping the pairs that end unverified would save their search,
network and pose.)

    python benchmarks/bench_pair_precheck.py [--scenes alicevision_buddha south_building scodive_lounge]
        [--max-images 30] [--top 500 1000 2000] [--below 5 8 12]

Per scene (evenly spaced images, as ``bench_mapping.py``): ``llha batch --colmap-db`` with
the mapping defaults (no focal prior, as a new user runs it) says which pairs verify and
what each pair's search + network + pose cost. Then, from the same SIFT (8000 keypoints,
strongest first), the pre-check: the mutual nearest neighbours with a ratio below 0.8
among each image's ``--top`` strongest keypoints (exact search, RootSIFT). Printed: the
share of the per-pair cost spent on pairs that do not verify (what a perfect pre-check
would save), the pre-check's statistic on verified and unverified pairs, and for each
cut-off ``--below`` the pairs and cost skipped against the verified pairs lost.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_mapping import ROOT, link_images

from llha_cli.data.sfm import scene_images
from llha_cli.defaults import MAPPING_MAX_KEYPOINTS
from llha_cli.feature_cache import FeatureCache
from llha_cli.features import RATIO_TEST_THRESHOLD, describe, match_nearest_neighbour


def batch_results(scene_dir: Path, names: list[str], work: Path) -> list[dict]:
    """The mapping-default batch over ``names``: per pair, the two names, verified, the
    inlier count and the seconds of search + network + pose."""
    images = link_images(scene_dir, names, work)
    cmd = [sys.executable, "-m", "llha_cli", "batch", str(images), "--out-dir", str(work / "pairs"),
           "--colmap-db", str(work / "db.db"), "-q"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode not in (0, 1):
        raise SystemExit(f"llha batch failed: {proc.stderr.strip().splitlines()[-1:]}")
    rows = []
    for f in sorted((work / "pairs").glob("*__*.json")):
        d = json.loads(f.read_text())
        t = d["timings"]
        rows.append({"names": (d["image1"]["name"], d["image2"]["name"]), "verified": bool(d["verified"]),
                     "inliers": d["counts"]["inliers"], "cost": t["matching"] + t["network"] + t["pose"]})  # fmt: skip
    return rows


def precheck_count(desc1: np.ndarray, desc2: np.ndarray) -> int:
    """Mutual nearest neighbours with a ratio below the ratio test's threshold."""
    m = match_nearest_neighbour(desc1, desc2, 1)
    return int(np.sum(m.mutual & (m.ratio < RATIO_TEST_THRESHOLD)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["alicevision_buddha", "south_building", "scodive_lounge"])
    ap.add_argument("--max-images", type=int, default=30)
    ap.add_argument("--top", type=int, nargs="+", default=[500, 1000, 2000], help="strongest keypoints per image")
    ap.add_argument("--below", type=int, nargs="+", default=[5, 8, 12], help="skip a pair with fewer such matches")
    args = ap.parse_args()
    for scene in args.scenes:
        scene_dir = ROOT / scene
        names = scene_images(scene_dir, args.max_images)
        with tempfile.TemporaryDirectory() as tmp:
            rows = batch_results(scene_dir, names, Path(tmp))
            cache = FeatureCache(None, MAPPING_MAX_KEYPOINTS)
            desc = {n: describe(cache.get(Path(tmp) / "images" / n).descriptors, "rootsift") for n in names}
        verified = np.array([r["verified"] for r in rows])
        cost = np.array([r["cost"] for r in rows])
        wasted = cost[~verified].sum() / cost.sum()
        print(f"\n{scene}: {len(rows)} pairs, {verified.sum()} verified; search + network + pose "
              f"{cost.sum():.0f} s of CPU, {wasted:.0%} of it on the unverified pairs")  # fmt: skip
        print("| strongest keypoints | pre-check ms | verified: p5 / median | unverified: median / p95 | "
              + " | ".join(f"below {b}: pairs, cost skipped, verified lost" for b in args.below) + " |")  # fmt: skip
        print("|---|---|---|---|" + "---|" * len(args.below))
        for k in args.top:
            counts, seconds = [], []
            for r in rows:
                a, b = r["names"]
                t0 = time.perf_counter()
                counts.append(precheck_count(desc[a][:k], desc[b][:k]))
                seconds.append(time.perf_counter() - t0)
            c = np.array(counts)
            cells = []
            for below in args.below:
                skip = c < below
                cells.append(f"{skip.mean():.0%}, {cost[skip].sum() / cost.sum():.0%}, {int((skip & verified).sum())}")
            v, u = c[verified], c[~verified]
            stats = f"{np.percentile(v, 5):.0f} / {np.median(v):.0f} | {np.median(u):.0f} / {np.percentile(u, 95):.0f}"
            print(f"| {k} | {1000 * np.median(seconds):.1f} | {stats} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
