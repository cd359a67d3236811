"""How far is each map from what a perfect pair filter would give? The GT-oracle ceiling of ``--colmap-db``.

For every scene with GT cameras (``meta/gt_cameras.json``), 30 evenly spaced images (as
``bench_mapping.py --max-images 30 --no-prior``): llha's database (``llha batch --colmap-db``,
the mapping defaults) and COLMAP's own (pycolmap extraction, exhaustive matching and
verification), each mapped as written and again with only the pairs that the GT cameras
confirm (every verified pair whose inlier matches have a median Sampson distance, under
the GT fundamental matrix, above ``--wrong-px`` taken out; llha's pairs that its rotation-cycle
check took out put back when GT confirms them). A scene where the oracle maps no more images than the
database as written is limited by the matches, not by which pairs are kept; where COLMAP's own
oracle maps more than llha's, COLMAP's matches link images that llha's do not.

Reads ``../shared/data/scenes`` (research-only data, never copied into the repo). Every number is
measured on this machine: ``python benchmarks/bench_mapping_oracle.py [--scenes ...] [--seed S]``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sqlite3
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_mapping import ROOT, largest_model, run_colmap, run_llha  # noqa: E402

from llha_cli.defaults import COLMAP_PIXEL_SHIFT  # noqa: E402
from llha_cli.geometry import sampson_distance  # noqa: E402
from llha_cli.io.colmap import COLMAP_PAIR_ID_FACTOR, UNLINKED_TABLE, ColmapDatabase  # noqa: E402


def gt_fundamental(a: dict, b: dict) -> np.ndarray:
    """The GT fundamental matrix (3 x 3, ``x_b^T F x_a = 0`` on undistorted pixels) of two
    ``gt_cameras.json`` entries (``x_cam = R X + t``)."""
    from llha_cli.data.sfm import relative_pose
    from llha_cli.geometry import essential_from_pose, fundamental_from_essential

    R, t = relative_pose(*(np.asarray(a[k], float) for k in ("R", "t")), *(np.asarray(b[k], float) for k in ("R", "t")))
    return fundamental_from_essential(essential_from_pose(R, t), np.asarray(a["K"], float), np.asarray(b["K"], float))


def undistorted(points: np.ndarray, cam: dict) -> np.ndarray:
    """``points`` (N x 2 OpenCV pixels of the images/ files) with the GT lens distortion removed."""
    import cv2

    d = cam.get("dist_opencv") or {}
    dist = np.array([d.get(k, 0.0) for k in ("k1", "k2", "p1", "p2")], float)
    if not np.any(dist) or len(points) == 0:
        return points
    K = np.asarray(cam["K"], float)
    return cv2.undistortPoints(points.reshape(-1, 1, 2).astype(np.float64), K, dist, P=K).reshape(-1, 2)


def read_database(db: Path) -> tuple[dict[str, np.ndarray], dict[tuple[str, str], np.ndarray]]:
    """``db``'s keypoints by image (N x 2, OpenCV pixels: COLMAP's less its +0.5) and every pair
    with two-view inliers (llha's rotation-cycle check's taken-out pairs included):
    ``(name1, name2) -> M x 2`` keypoint rows, by COLMAP image id order."""
    con = sqlite3.connect(str(db))
    try:
        names = dict(con.execute("SELECT image_id, name FROM images"))
        kp = {
            names[image_id]: np.frombuffer(data, np.float32).reshape(n, c)[:, :2] - COLMAP_PIXEL_SHIFT
            for image_id, n, c, data in con.execute("SELECT image_id, rows, cols, data FROM keypoints")
        }
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        rows = list(con.execute("SELECT pair_id, rows, data FROM two_view_geometries WHERE rows > 0"))
        if UNLINKED_TABLE in tables:
            rows += list(con.execute(f"SELECT pair_id, rows, data FROM {UNLINKED_TABLE} WHERE rows > 0"))
    finally:
        con.close()
    pairs = {}
    for pair_id, n, data in rows:
        i1, i2 = divmod(pair_id, COLMAP_PAIR_ID_FACTOR)
        pairs[(names[i1], names[i2])] = np.frombuffer(data, np.uint32).reshape(n, 2)
    return kp, pairs


def oracle_wrong_pairs(db: Path, gt: dict, wrong_px: float) -> tuple[list[tuple[str, str]], int, list[float]]:
    """The verified pairs of ``db`` that GT contradicts (median Sampson distance of their inliers
    above ``wrong_px``), the number verified, and every pair's median distance."""
    kp, pairs = read_database(db)
    wrong, medians = [], []
    for (a, b), m in pairs.items():
        x1 = undistorted(kp[a][m[:, 0]].astype(np.float64), gt[a])
        x2 = undistorted(kp[b][m[:, 1]].astype(np.float64), gt[b])
        med = float(np.median(sampson_distance(x1, x2, gt_fundamental(gt[a], gt[b]))))
        medians.append(med)
        if med > wrong_px:
            wrong.append((a, b))
    return wrong, len(pairs), medians


def map_oracle(scene_dir: Path, work: Path, db: Path, images: Path, n: int, wrong: list, threads: int) -> dict:
    """``db`` copied with exactly the ``wrong`` pairs taken out, mapped."""
    from llha_cli.data.sfm import SfmConfig, _incremental_mapping, _pycolmap

    oracle = work / "oracle.db"
    shutil.copy(db, oracle)
    ColmapDatabase(oracle).set_unlinked(wrong)
    pycolmap = _pycolmap()
    pycolmap.logging.minloglevel = 2
    models = _incremental_mapping(pycolmap, oracle, images, work / "oracle_sparse", SfmConfig(threads=threads), n,
                                  relaxed=False, refine_focal=True)  # fmt: skip
    rec, gt = largest_model(models, work / "oracle_out", scene_dir)
    sizes = sorted((r.num_reg_images() for r in models.values()), reverse=True)
    if rec is None:
        return {"n_registered": 0, "models": sizes}
    return {"n_registered": rec.num_reg_images(), "points": rec.num_points3D(), "gt": gt, "models": sizes}


def cycle_cut(work: Path) -> set[frozenset]:
    """The pairs llha's rotation-cycle check took out (``cycle_check.json``)."""
    f = work / "pairs" / "cycle_check.json"
    return {frozenset(p) for p in json.loads(f.read_text())["unlinked"]} if f.is_file() else set()


def main() -> None:
    from llha_cli.data.sfm import list_scenes, scene_images

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", help="scene folder names (default: every scene with GT cameras)")
    ap.add_argument("--max-images", type=int, default=30)
    ap.add_argument("--seed", type=int, default=None, help="two-view RANSAC seed of both sides")
    ap.add_argument("--wrong-px", type=float, default=4.0, help="a pair's median Sampson distance under GT above "
                    "this: wrong")  # fmt: skip
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--llha-args", default="", help="more llha batch options")
    args = ap.parse_args()
    scenes = [p for p in list_scenes(ROOT) if (p / "meta" / "gt_cameras.json").is_file()]
    if args.scenes:
        scenes = [p for p in scenes if p.name in args.scenes]
    seed = [] if args.seed is None else ["--seed", str(args.seed)]
    for scene_dir in scenes:
        gt = json.loads((scene_dir / "meta" / "gt_cameras.json").read_text())["images"]
        names = scene_images(scene_dir, args.max_images)
        with tempfile.TemporaryDirectory(dir="/var/tmp") as tmp:
            tmp = Path(tmp)
            sides = {
                "COLMAP": (run_colmap(scene_dir, args.max_images, tmp / "colmap", args.threads, 8192, False,
                                      verification_seed=-1 if args.seed is None else args.seed),
                           tmp / "colmap", scene_dir / "images"),
                "llha": (run_llha(scene_dir, names, tmp / "llha", [*args.llha_args.split(), *seed], args.threads,
                                  False), tmp / "llha", tmp / "llha" / "images"),
            }  # fmt: skip
            for who, (r, work, images) in sides.items():
                db = work / "database.db"
                wrong, verified, medians = oracle_wrong_pairs(db, gt, args.wrong_px)
                o = map_oracle(scene_dir, work, db, images, len(names), wrong, args.threads)
                err = (r.get("gt") or {}).get("rot_err_median_deg")
                oerr = (o.get("gt") or {}).get("rot_err_median_deg")
                line = (f"{scene_dir.name:32s} {who:6s} verified {verified:3d}, {len(wrong):3d} wrong by GT "
                        f"(median Sampson > {args.wrong_px:g} px)")  # fmt: skip
                if who == "llha":
                    cut = cycle_cut(work)
                    w = {frozenset(p) for p in wrong}
                    line += f"; cycle check took out {len(cut)}: {len(cut & w)} wrong, {len(cut - w)} right"
                    line += f"; wrong left in {len(w - cut)}"
                print(line, flush=True)
                print(f"{'':32s} {who:6s} as written: {r['n_registered']}/{len(names)}, "
                      f"{'-' if err is None else f'{err:.3f}'} deg, database {r['database_s']:.0f} s; GT oracle: "
                      f"{o['n_registered']}/{len(names)} (models {o['models']}), "
                      f"{'-' if oerr is None else f'{oerr:.3f}'} deg", flush=True)  # fmt: skip
                q = np.percentile(medians, [50, 90, 99]) if medians else []
                print(f"{'':32s} {who:6s} pairs' median Sampson px: p50 / p90 / p99 "
                      f"{' / '.join(f'{v:.2f}' for v in q)}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
