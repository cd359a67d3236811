"""Are fox's wrong pairs what holds its map back? Robust rotation averaging over the verified pairs (a probe
of a rule stricter than the rotation-cycle check), against the ground truth.

    python benchmarks/bench_mapping_averaging.py [--scenes instantngp_fox desk_gum] [--max-images 30] [--seed S]
        [--residual 5]

Per scene: ``llha batch --colmap-db --cycle-check 0`` with the mapping defaults otherwise (no focal prior;
``bench_mapping.run_llha``), then one absolute rotation per image from the verified pairs' relative rotations
(chained along a spanning tree grown through the pairs the cycle check keeps, most inliers first, then iteratively
reweighted least squares on the rotations' log, a Cauchy weight at 2 deg), and the incremental mapper on copies
of the database with the pairs taken out that each rule names: ``votes`` (the batch's cycle check,
``contradicted_pairs`` at 5 deg) and ``averaged`` (every pair whose rotation is more than ``--residual`` deg off
the averaged ones). Prints per rule: pairs taken out, how many of the pairs more than 10 deg off GT they hold,
right pairs taken out, registered images, points and the median relative-rotation error of the largest model.
A probe, not a batch option: pycolmap 4.2's ``run_rotation_averaging`` would be the library to adopt it with.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_mapping  # noqa: E402
from bench_mapping_cycles import gt_error_deg, map_database, verified_pairs  # noqa: E402

from llha_cli.data.sfm import scene_images  # noqa: E402
from llha_cli.defaults import MAPPING_CYCLE_TOLERANCE_DEG  # noqa: E402
from llha_cli.geometry import rotation_angle_deg  # noqa: E402
from llha_cli.io.colmap import ColmapDatabase  # noqa: E402
from llha_cli.rotation_cycles import contradicted_pairs  # noqa: E402

Pair = tuple[str, str]


def chained_rotations(relative: dict[Pair, np.ndarray], order: list[Pair]) -> dict[str, np.ndarray]:
    """Absolute rotations (world to camera, ``R_ab = R_b R_a^T``) chained along a spanning tree grown
    from the first pair of ``order`` (best first), each step the first pair that reaches a new image;
    each part of the graph starts at the identity."""
    out: dict[str, np.ndarray] = {}
    while len(out) < len({n for p in relative for n in p}):
        grown = False
        for a, b in order:
            if (a in out) != (b in out):
                if a in out:
                    out[b] = relative[(a, b)] @ out[a]
                else:
                    out[a] = relative[(a, b)].T @ out[b]
                grown = True
                break
        if not grown:  # a new part: its first pair in ``order`` starts it
            a, b = next(p for p in order if p[0] not in out)
            out[a] = np.eye(3)
            out[b] = relative[(a, b)] @ out[a]
    return out


def averaged_rotations(relative: dict[Pair, np.ndarray], start: dict[str, np.ndarray], scale_deg: float = 2.0,
                       iterations: int = 30) -> dict[str, np.ndarray]:  # fmt: skip
    """IRLS on ``w_b - w_a = log(R_b^T R_ab R_a)`` (world-frame updates ``R <- R exp(w)``), Cauchy
    weights at ``scale_deg``, the first image held fixed."""
    names = sorted(start)
    index = {n: k for k, n in enumerate(names)}
    pairs = list(relative)
    A = np.zeros((len(pairs), len(names)))
    for e, (a, b) in enumerate(pairs):
        A[e, index[a]], A[e, index[b]] = -1.0, 1.0
    A = A[:, 1:]
    R = dict(start)
    for _ in range(iterations):
        r = np.array([cv2.Rodrigues(R[b].T @ relative[(a, b)] @ R[a])[0].ravel() for a, b in pairs])
        w = np.sqrt(1.0 / (1.0 + (np.linalg.norm(r, axis=1) / np.radians(scale_deg)) ** 2))[:, None]
        step = np.vstack([np.zeros(3), np.linalg.lstsq(A * w, r * w, rcond=None)[0]])
        for k, n in enumerate(names):
            R[n] = R[n] @ cv2.Rodrigues(step[k].reshape(3, 1))[0]
        if np.abs(step).max() < 1e-7:
            break
    return R


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["instantngp_fox", "desk_gum"])
    ap.add_argument("--max-images", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0, help="llha batch --seed (the two-view RANSAC seed)")
    ap.add_argument("--residual", type=float, default=5.0, help="degrees off the averaged rotations: taken out")
    args = ap.parse_args()
    for name in args.scenes:
        scene_dir = bench_mapping.ROOT / name
        gt = json.loads((scene_dir / "meta" / "gt_cameras.json").read_text())["images"]
        names = scene_images(scene_dir, args.max_images)
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp) / "llha"
            bench_mapping.run_llha(scene_dir, names, work, ["--cycle-check", "0", "--seed", str(args.seed)], 2,
                                   prior=False)  # fmt: skip
            pairs = verified_pairs(work / "pairs")
            relative = {e: v.R for e, v in pairs.items()}
            votes = contradicted_pairs(relative, MAPPING_CYCLE_TOLERANCE_DEG)
            voted = set(votes)
            order = sorted(relative, key=lambda e: (e in voted, -pairs[e].inliers))
            R = averaged_rotations(relative, chained_rotations(relative, order))
            off = {e: rotation_angle_deg(relative[e].T @ R[e[1]] @ R[e[0]].T) for e in relative}
            wrong = {e for e in relative if gt_error_deg(relative[e], gt, *e) > 10}
            print(f"{name:32s} seed {args.seed}: verified pairs {len(relative)}, {len(wrong)} > 10 deg off GT",
                  flush=True)  # fmt: skip
            for rule, drop in (("votes", votes), ("averaged", [e for e in relative if off[e] > args.residual])):
                db = work / f"database_{rule}.db"
                shutil.copy(work / "database.db", db)
                with ColmapDatabase(db) as cdb:
                    cdb.set_unlinked(drop)
                m = map_database(db, work / "images", work / rule, len(names), scene_dir)
                err = "-" if m["error"] is None else f"{m['error']:.3f}"
                print(f"{'':32s} {rule:9s} took out {len(drop)} ({len(wrong & set(drop))} of the wrong, "
                      f"{len(set(drop) - wrong)} right), {m['registered']}/{len(names)} registered, "
                      f"{m['points']} points, error {err} deg", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
