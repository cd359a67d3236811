"""Where does the mapping gap to COLMAP come from: the keypoints or the matching? On the
scenes of ``../shared/data/scenes`` with ground-truth cameras, four databases of the same
images, each mapped by the same incremental mapper:

    python benchmarks/bench_mapping_features.py [--scenes instantngp_fox ...] [--max-images 30] [--no-prior]

- **COLMAP**: its own pipeline (pycolmap SIFT, exhaustive matching, its verification), as
  ``bench_mapping.py``;
- **llha**: ``llha batch --colmap-db`` with its mapping defaults (OpenCV SIFT);
- **llha, COLMAP SIFT**: the same batch with every image's keypoints and descriptors from
  pycolmap's SIFT (COLMAP's extractor with its defaults, peak threshold included, at llha's
  keypoint budget, except the descriptors: L2-normalised and scaled as OpenCV's instead of
  L1-root; positions moved from COLMAP's pixel convention to llha's), everything after the
  detector llha's (the pairs too: retrieval keeps its own OpenCV SIFT);
- **COLMAP matching, OpenCV SIFT**: llha's database with its matches and geometries deleted,
  then COLMAP's exhaustive matching and verification on llha's keypoints and descriptors
  (all pairs: above 20 images llha's defaults match a window + retrieval, so compare this
  column with ``llha batch --exhaustive`` too).

Prints registered images, mean keypoints per image, 3-D points and the median
relative-rotation error against ``meta/gt_cameras.json`` per database (mapper seed 0; COLMAP's
own side retries with a relaxed initial pair when too few images register, as
``bench_mapping.py``), and the seconds to each database.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import sqlite3
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from llha_cli.defaults import COLMAP_PIXEL_SHIFT, DEFAULT_MAX_KEYPOINTS, DEFAULT_SIFT_CONTRAST  # noqa: E402
from llha_cli.features import Features  # noqa: E402

COLMAP_SIFT_FLAG = "--cli-with-colmap-sift"
_thread_extractor = threading.local()  # one pycolmap extractor per SIFT thread


COLMAP_PEAK_THRESHOLD = 0.02 / 3  # COLMAP's default SiftExtractionOptions.peak_threshold
_peak_threshold = COLMAP_PEAK_THRESHOLD  # what colmap_detect_sift uses in this process


def colmap_detect_sift(gray: np.ndarray, max_keypoints: int = DEFAULT_MAX_KEYPOINTS,
                       contrast_threshold: float = DEFAULT_SIFT_CONTRAST) -> Features:  # fmt: skip
    """:func:`llha_cli.features.detect_sift`'s contract with pycolmap's SIFT as the detector
    (``contrast_threshold`` is OpenCV's and not used: COLMAP's peak threshold,
    ``--colmap-peak-threshold``, takes its place)."""
    import pycolmap

    key = (max_keypoints, max(gray.shape), _peak_threshold)
    extractor = getattr(_thread_extractor, "extractor", None)
    if extractor is None or _thread_extractor.key != key:
        opts = pycolmap.FeatureExtractionOptions()
        opts.num_threads = 1
        opts.use_gpu = False
        opts.max_image_size = max(gray.shape)  # no silent downscaling (it would move the positions)
        opts.sift.max_num_features = max_keypoints
        opts.sift.peak_threshold = _peak_threshold
        opts.sift.normalization = pycolmap.Normalization.L2
        extractor = _thread_extractor.extractor = pycolmap.Sift(opts, pycolmap.Device.cpu)
        _thread_extractor.key = key
    kp, desc = extractor.extract(np.ascontiguousarray(gray))
    # pycolmap lists its keypoints fine to coarse and can return more than max_num_features; cut as
    # COLMAP's cap means to, the larger scales kept
    keep = np.argsort(-kp[:, 2], kind="stable")[:max_keypoints]
    kp, desc = kp[keep], desc[keep]
    h, w = gray.shape
    pts = (kp[:, :2] - np.float32(COLMAP_PIXEL_SHIFT)).astype(np.float32)
    # OpenCV's descriptor scale (unit norm x 512, saturated to 8 bits), so the network's ratio input sees its range
    desc = np.minimum(np.round(desc * 512.0), 255.0).astype(np.float32)
    scale_angle = np.stack([2.0 * kp[:, 2], np.degrees(kp[:, 3]) % 360.0], 1).astype(np.float32)
    scores = -np.arange(len(kp), dtype=np.float32)  # larger scales first, as COLMAP's cap
    return Features(pts, desc, scores, (w, h), scale_angle)


def run_cli_with_colmap_sift(peak_threshold: float, argv: list[str]) -> None:
    """``llha`` with :func:`colmap_detect_sift` at ``peak_threshold`` in place of OpenCV's SIFT
    (the batch's SIFT runs in this process's threads)."""
    global _peak_threshold
    import llha_cli.extraction

    _peak_threshold = peak_threshold
    llha_cli.extraction.detect_sift = colmap_detect_sift
    from llha_cli.cli import main

    sys.argv = ["llha", *argv]
    main()


def mean_keypoints(db: Path) -> float:
    """Mean keypoints per image of a COLMAP database."""
    with contextlib.closing(sqlite3.connect(db)) as con:
        return float(con.execute("SELECT AVG(rows) FROM keypoints").fetchone()[0] or 0.0)


def map_with_colmap_matching(scene_dir: Path, llha_work: Path, work: Path, threads: int, n_images: int) -> dict:
    """COLMAP's exhaustive matching and verification on the keypoints and descriptors of
    llha's database in ``llha_work``, then the mapper."""
    import pycolmap
    from bench_mapping import seed_errors

    work.mkdir(parents=True)
    db = work / "database.db"
    shutil.copy(llha_work / "database.db", db)
    with contextlib.closing(sqlite3.connect(db)) as con, con:
        con.execute("DELETE FROM matches")
        con.execute("DELETE FROM two_view_geometries")
    match = pycolmap.FeatureMatchingOptions()
    match.num_threads = threads
    match.use_gpu = False
    t0 = time.perf_counter()
    pycolmap.match_exhaustive(db, matching_options=match, device=pycolmap.Device.cpu)
    match_s = time.perf_counter() - t0
    reg, points, err = seed_errors(scene_dir, db, llha_work / "images", work, threads, n_images, [0])[0]
    return {"n_input": n_images, "n_registered": reg, "points": points, "gt": {"rot_err_median_deg": err},
            "database_s": match_s, "note": "matching only (llha's SIFT not counted)"}  # fmt: skip


def main() -> None:
    import shlex

    from bench_mapping import ROOT, run_colmap, run_llha

    from llha_cli.data.sfm import list_scenes, scene_images

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", help="scene folder names (default: every scene with GT cameras)")
    ap.add_argument("--max-images", type=int, default=30, help="images per scene, evenly spaced; 0 = all")
    ap.add_argument("--llha-args", default="", help="more llha batch options for both llha databases")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--colmap-peak-threshold", type=float, default=COLMAP_PEAK_THRESHOLD,
                    help="peak threshold of pycolmap's SIFT as llha's detector (COLMAP's own pipeline keeps its "
                         "default); lower keeps more keypoints on texture-poor images")  # fmt: skip
    ap.add_argument("--no-prior", action="store_true", help="no focal prior on either side")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    scenes = [p for p in list_scenes(ROOT) if (p / "meta" / "gt_cameras.json").is_file()]
    if args.scenes:
        scenes = [p for p in scenes if p.name in args.scenes]
    extra = shlex.split(args.llha_args)
    rows = []
    for scene_dir in scenes:
        names = scene_images(scene_dir, args.max_images)
        prior = not args.no_prior
        with tempfile.TemporaryDirectory(dir="/var/tmp") as tmp:
            tmp = Path(tmp)
            row = {"scene": scene_dir.name}
            row["COLMAP"] = run_colmap(scene_dir, args.max_images, tmp / "colmap", args.threads, 8192, prior)
            row["llha"] = run_llha(scene_dir, names, tmp / "llha", extra, args.threads, prior)
            row["llha, COLMAP SIFT"] = run_llha(scene_dir, names, tmp / "llha_colmap_sift", extra, args.threads, prior,
                                                launcher=[sys.executable, __file__, COLMAP_SIFT_FLAG,
                                                          repr(args.colmap_peak_threshold)])  # fmt: skip
            row["COLMAP matching, OpenCV SIFT"] = map_with_colmap_matching(
                scene_dir, tmp / "llha", tmp / "colmap_matching", args.threads, len(names)
            )
            for who, folder in (("COLMAP", "colmap"), ("llha", "llha"), ("llha, COLMAP SIFT", "llha_colmap_sift"),
                                ("COLMAP matching, OpenCV SIFT", "colmap_matching")):  # fmt: skip
                row[who]["keypoints_per_image"] = mean_keypoints(tmp / folder / "database.db")
        rows.append(row)
        for who, r in row.items():
            if who == "scene":
                continue
            err = (r.get("gt") or {}).get("rot_err_median_deg")
            error = f"{err:.3f} deg" if err is not None else "-"
            print(f"{scene_dir.name:32s} {who:30s} registered {r['n_registered']}/{r['n_input']}, "
                  f"{r['keypoints_per_image']:.0f} keypoints per image, {r['points']} points, "
                  f"rotation error vs GT median {error}, database {r['database_s']:.0f} s",
                  flush=True)  # fmt: skip
        if args.json:
            args.json.write_text(json.dumps(rows, indent=1, default=float) + "\n")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == COLMAP_SIFT_FLAG:
        run_cli_with_colmap_sift(float(sys.argv[2]), sys.argv[3:])
    else:
        main()
