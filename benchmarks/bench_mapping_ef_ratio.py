"""How often does a pair's essential matrix explain fewer matches than a fundamental matrix? Per scene, the
ratio of the pose's (E) inliers to a fundamental matrix's (F) and a homography's (H), over the verified pairs of
``llha batch --colmap-db`` at the mapping defaults: the signal of COLMAP's own rule between E, F and H
(``TwoViewGeometryOptions``: E when it holds at least 0.95 of F's inliers, planar when H holds more than 0.8).

    python benchmarks/bench_mapping_ef_ratio.py [--scenes cmvs_hall scodive_lounge ...] [--max-images 30] [--seed 1]

Per scene of ``../shared/data/scenes`` with ``meta/gt_cameras.json``, on the images the mapping benchmark uses
(evenly spaced, ``--max-images``, no focal prior): one ``llha batch --colmap-db --colmap-inliers fundamental
--colmap-inlier-logit -inf``, so the database holds every F inlier and the result files the pose's; a
homography (PoseLib, the mapping threshold of 1 px, 2000 iterations) on each pair's network-kept matches. Prints
the quantiles of E / F, the share of pairs below 0.95 / 0.9 / 0.8 / 0.7, and of H / F. The pairs the batch's
rotation-cycle check takes out of the database (no inliers there) are not counted.
"""

from __future__ import annotations

import argparse
import json
import sqlite3
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from bench_mapping import ROOT, link_images

E_F_CUTS = (0.95, 0.9, 0.8, 0.7)
PLANAR_H_F = 0.8  # COLMAP's max_H_inlier_ratio


def pair_ratios(scene_dir: Path, names: list[str], seed: int) -> tuple[np.ndarray, np.ndarray]:
    """E / F and H / F inlier ratios (P each) of the verified pairs of one mapping batch."""
    import poselib

    from llha_cli.defaults import MAPPING_RANSAC_ITERATIONS, MAPPING_RANSAC_THRESHOLD_PX
    from llha_cli.io.colmap import colmap_pair_id

    with tempfile.TemporaryDirectory() as tmp:
        images = link_images(scene_dir, names, Path(tmp))
        cmd = [sys.executable, "-m", "llha_cli", "batch", str(images), "--out-dir", f"{tmp}/out",
               "--colmap-db", f"{tmp}/db.db", "-q", "--seed", str(seed), "--colmap-inliers", "fundamental",
               "--colmap-inlier-logit", "-inf"]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode not in (0, 1):  # 1: some pairs failed, the rest written
            raise SystemExit(f"{scene_dir.name}: llha batch failed: {(proc.stderr.strip().splitlines() or ['?'])[-1]}")
        con = sqlite3.connect(f"{tmp}/db.db")
        ids = dict(con.execute("SELECT name, image_id FROM images"))
        n_f = dict(con.execute("SELECT pair_id, rows FROM two_view_geometries"))
        con.close()
        e_f, h_f = [], []
        for path in sorted(Path(tmp, "out").glob("*__*.json")):
            doc = json.loads(path.read_text())
            pair_id = colmap_pair_id(ids[doc["image1"]["name"]], ids[doc["image2"]["name"]])
            nf = n_f.get(pair_id, 0) if doc.get("verified") else 0
            if not nf:
                continue
            m = np.asarray(doc["matches"])[np.flatnonzero(doc["network_inliers"])]
            x1 = np.asarray(doc["keypoints1"], np.float64)[m[:, 0], :2]
            x2 = np.asarray(doc["keypoints2"], np.float64)[m[:, 1], :2]
            opt = {"max_reproj_error": MAPPING_RANSAC_THRESHOLD_PX, "max_iterations": MAPPING_RANSAC_ITERATIONS}
            _, info = poselib.estimate_homography(x1, x2, {**opt, "seed": seed})
            e_f.append(int(np.sum(doc["inliers"])) / nf)
            h_f.append(info["num_inliers"] / nf)
    return np.array(e_f), np.array(h_f)


def main() -> None:
    from llha_cli.data.sfm import list_scenes, scene_images

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", help="scene folder names (default: every scene with GT cameras)")
    ap.add_argument("--max-images", type=int, default=30, help="images per scene, evenly spaced (the mapping table's)")
    ap.add_argument("--seed", type=int, default=1, help="llha batch --seed")
    args = ap.parse_args()
    scenes = [p for p in list_scenes(ROOT) if (p / "meta" / "gt_cameras.json").is_file()]
    if args.scenes:
        scenes = [p for p in scenes if p.name in args.scenes]
    for scene_dir in scenes:
        e_f, h_f = pair_ratios(scene_dir, scene_images(scene_dir, args.max_images), args.seed)
        if not len(e_f):
            print(f"{scene_dir.name:32s} no verified pairs", flush=True)
            continue
        low = e_f < E_F_CUTS[0]
        q = " ".join(f"{x:.3f}" for x in np.percentile(e_f, [10, 25, 50, 75, 90]))
        print(
            f"{scene_dir.name:32s} {len(e_f)} verified pairs; E / F quantiles 10/25/50/75/90: {q} | below "
            f"{' / '.join(map(str, E_F_CUTS))}: {' '.join(f'{np.mean(e_f < t):.2f}' for t in E_F_CUTS)}",
            flush=True,
        )
        hq = " ".join(f"{x:.3f}" for x in np.percentile(h_f, [10, 50, 90]))
        print(
            f"{'':32s} H / F quantiles 10/50/90: {hq} | H / F > {PLANAR_H_F}: of the pairs with E / F < "
            f"{E_F_CUTS[0]} {np.mean(h_f[low] > PLANAR_H_F) if low.any() else 0:.2f}, of the others "
            f"{np.mean(h_f[~low] > PLANAR_H_F) if (~low).any() else 0:.2f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
