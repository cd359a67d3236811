"""Do the verified pairs agree around triangles? The rotation-cycle check of ``llha batch --colmap-db``
(``--cycle-check``, a default since 0.25) against the ground truth, on the scenes of ``../shared/data/scenes``
with GT cameras.

    python benchmarks/bench_mapping_cycles.py [--scenes desk_gum ...] [--max-images 30] [--tolerance 5] [--prior]
        [--seed S] [--rules votes greedy] [--reference-model DIR] [--list-wrong] [--exempt-planar H]

Per scene: ``llha batch --colmap-db --cycle-check 0`` with the mapping defaults otherwise (no focal prior, as
a new user runs it; ``--prior``: the scene's focal prior as ``--K``; ``bench_mapping.run_llha``), then the
check the batch runs (``llha_cli.rotation_cycles.contradicted_pairs`` at ``--tolerance``: a pair more of
whose image triplets miss closing by that many degrees than close is taken out with
``ColmapDatabase.set_unlinked``; ``--rules``: each rule of ``contradicted_pairs`` on its own copy) on a
copy of the database, and the incremental mapper again. Prints,
before and after: the verified pairs, how many are more than 10 deg off the GT relative rotation and how
many of those the check took out, the registered images, points and the median relative-rotation error
of the largest model against GT; and how the kept pairs that are right (within 10 deg) link the images: the
parts they form, and the kept pairs between the two largest (a scene with a symmetric object splits in two
halves linked mostly by flipped pairs). ``--list-wrong``: every verified pair more than 10 deg off, with its
inliers, the share of them a homography explains (``H_E_inlier_ratio``: near 1, a planar scene part whose E is
ambiguous), its confidence, whether the first rule drops it, and the share of its inliers within 4 px (Sampson)
of the GT epipolar geometry (right matches under a wrong E, or wrong matches; GT cameras with K only).
``--exempt-planar H``: the check keeps every pair whose homography share is at least H (a probe: a planar
pair's E is ambiguous, its matches may still be right).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_mapping  # noqa: E402

from llha_cli.data.sfm import (  # noqa: E402
    SfmConfig,
    _gt_pose,
    _incremental_mapping,
    _pycolmap,
    relative_pose,
    scene_images,
)
from llha_cli.geometry import (  # noqa: E402
    essential_from_pose,
    fundamental_from_essential,
    rotation_angle_deg,
    sampson_distance,
)
from llha_cli.io.colmap import ColmapDatabase  # noqa: E402
from llha_cli.rotation_cycles import CYCLE_RULES, contradicted_pairs  # noqa: E402


class VerifiedPair(NamedTuple):
    R: np.ndarray  # 3 x 3, image 1 to image 2
    homography_share: float  # the pair's H_E_inlier_ratio (0 when absent)
    inliers: int  # its pose inliers
    file: Path  # its result document


def verified_pairs(pairs_dir: Path) -> dict[tuple[str, str], VerifiedPair]:
    """(image1, image2) -> :class:`VerifiedPair` of every verified pair result in ``pairs_dir`` (one read each)."""
    out = {}
    for f in sorted(pairs_dir.glob("*__*.json")):
        d = json.loads(f.read_text())
        if d.get("verified"):
            share = (d.get("geometry") or {}).get("H_E_inlier_ratio") or 0.0
            R = np.asarray(d["pose"]["R"], float)
            out[(d["image1"]["name"], d["image2"]["name"])] = VerifiedPair(R, share, int(d["counts"]["inliers"]), f)
    return out


def wrong_pair_lines(pairs: dict, wrong: set, gt: dict, dropped: set) -> list[str]:
    """One line per pair of ``wrong`` (see ``--list-wrong``; ``pairs``: :func:`verified_pairs`), the
    largest GT error first."""
    rows = []
    for pair in wrong:
        d = json.loads(pairs[pair].file.read_text())
        inl = np.asarray(d["inliers"], bool)
        m = np.asarray(d["matches"])[inl]
        share = None
        if "K" in gt[pair[0]] and "K" in gt[pair[1]]:
            R, t = relative_pose(*_gt_pose(gt[pair[0]]), *_gt_pose(gt[pair[1]]))
            K1, K2 = (np.asarray(gt[n]["K"], float) for n in pair)
            F = fundamental_from_essential(essential_from_pose(R, t), K1, K2)
            kp1, kp2 = np.asarray(d["keypoints1"], float), np.asarray(d["keypoints2"], float)
            share = float(np.mean(sampson_distance(kp1[m[:, 0]], kp2[m[:, 1]], F) < 4)) if len(m) else 0.0
        err = gt_error_deg(pairs[pair].R, gt, *pair)
        g = d["geometry"]
        conf = "-" if d["confidence"] is None else f"{d['confidence']:.2f}"  # weights without a verdict model
        rows.append((err, f"{pair[0]} {pair[1]}: {err:5.1f} deg off, {int(inl.sum())} inliers, H/E "
                     f"{g['H_E_inlier_ratio']:.2f}, confidence {conf}, "
                     f"{'dropped' if frozenset(pair) in dropped else 'kept'}, "
                     f"{'-' if share is None else f'{share:.0%}'} of the inliers fit the GT geometry"))  # fmt: skip
    return [line for _, line in sorted(rows, reverse=True)]


def gt_error_deg(R: np.ndarray, gt: dict, a: str, b: str) -> float:
    """Angle between a pair's relative rotation ``R`` and the GT cameras' (``gt_cameras.json``'s images)."""
    return rotation_angle_deg(R.T @ relative_pose(*_gt_pose(gt[a]), *_gt_pose(gt[b]))[0])


def right_pair_parts(names: list[str], right: set) -> list[set]:
    """The parts (largest first) that the pairs ``right`` (the kept verified pairs within 10 deg
    of GT) link ``names`` into: what a correct map of the scene could be built on."""
    parent = {n: n for n in names}

    def root(n: str) -> str:
        while parent[n] != n:
            parent[n] = parent[parent[n]]
            n = parent[n]
        return n

    for a, b in right:
        parent[root(a)] = root(b)
    parts: dict[str, set] = {}
    for n in names:
        parts.setdefault(root(n), set()).add(n)
    return sorted(parts.values(), key=len, reverse=True)


def fmt_error(err: float | None) -> str:
    return "-" if err is None else f"{err:.3f}"


def map_database(db: Path, images: Path, out: Path, n_images: int, scene_dir: Path) -> dict:
    """The incremental mapper on ``db``: registered images, points and the GT check of the largest model."""
    pycolmap = _pycolmap()
    pycolmap.logging.minloglevel = 2
    models = _incremental_mapping(pycolmap, db, images, out / "sparse", SfmConfig(threads=2), n_images,
                                  relaxed=False, refine_focal=True)  # fmt: skip
    rec, gt = bench_mapping.largest_model(models, out, scene_dir)
    if rec is None:
        return {"registered": 0, "points": 0, "error": None}
    error = gt["rot_err_median_deg"] if gt else None  # a scene judged by --reference-model has no GT file
    return {"registered": rec.num_reg_images(), "points": rec.num_points3D(), "error": error}


def reference_cameras(model_dir: Path) -> dict:
    """``gt_cameras.json``-like entries (name -> {"R", "t"}, x_cam = R X + t) of a COLMAP model's registered images."""
    pycolmap = _pycolmap()
    out = {}
    for image in pycolmap.Reconstruction(model_dir).images.values():
        if image.has_pose:
            pose = image.cam_from_world()
            out[image.name] = {"R": pose.rotation.matrix().tolist(), "t": np.asarray(pose.translation).tolist()}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=None)
    ap.add_argument("--max-images", type=int, default=30)
    ap.add_argument("--prior", action="store_true", help="the scenes' focal prior for llha (--K), as bench_mapping.py")
    ap.add_argument("--tolerance", type=float, default=5.0, help="degrees a triangle may be off and still close")
    ap.add_argument("--seed", type=int, default=0, help="llha batch --seed (the two-view RANSAC seed)")
    ap.add_argument("--reference-model", type=Path, default=None,
                    help="judge a scene without GT cameras (one --scenes) by this COLMAP model's poses instead, "
                    "e.g. one mapped from more of its images; pairs of images outside it are not judged")  # fmt: skip
    ap.add_argument("--rules", nargs="+", default=["votes"], choices=CYCLE_RULES,
                    help="contradicted_pairs rules, each on its own copy of the same database")  # fmt: skip
    ap.add_argument("--list-wrong", action="store_true", help="print every verified pair more than 10 deg off GT")
    ap.add_argument("--exempt-planar", type=float, default=None, metavar="H",
                    help="the check keeps the pairs whose H_E_inlier_ratio is at least H")  # fmt: skip
    args = ap.parse_args()
    with_gt = (p.name for p in bench_mapping.ROOT.iterdir() if (p / "meta" / "gt_cameras.json").is_file())
    scenes = args.scenes or sorted(with_gt)
    for name in scenes:
        scene_dir = bench_mapping.ROOT / name
        if args.reference_model is not None:
            gt = reference_cameras(args.reference_model)
        else:
            gt = json.loads((scene_dir / "meta" / "gt_cameras.json").read_text())["images"]
        names = scene_images(scene_dir, args.max_images)
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp) / "llha"
            extra = ["--cycle-check", "0", "--seed", str(args.seed)]
            before = bench_mapping.run_llha(scene_dir, names, work, extra, 2, prior=args.prior)
            pairs = verified_pairs(work / "pairs")
            rotations = {e: v.R for e, v in pairs.items()}
            planar = set()
            if args.exempt_planar is not None:
                planar = {frozenset(e) for e, v in pairs.items() if v.homography_share >= args.exempt_planar}
            wrong = {e for e in rotations if e[0] in gt and e[1] in gt and gt_error_deg(rotations[e], gt, *e) > 10}
            after = {}
            for rule in args.rules:
                drop = [e for e in contradicted_pairs(rotations, args.tolerance, rule) if frozenset(e) not in planar]
                db = work / f"database_{rule}.db"
                shutil.copy(work / "database.db", db)
                with ColmapDatabase(db) as cdb:
                    cdb.set_unlinked(drop)
                after[rule] = (drop, map_database(db, work / "images", work / rule, len(names), scene_dir))
            listed = []
            if args.list_wrong:
                first = {frozenset(d) for d in after[args.rules[0]][0]}
                listed = wrong_pair_lines(pairs, wrong, gt, first)
        err0 = (before.get("gt") or {}).get("rot_err_median_deg")
        lines = [
            f"{name:32s} seed {args.seed}: verified pairs {len(rotations)}, {len(wrong)} > 10 deg off GT",
            f"{'':32s} no check: {before['n_registered']}/{len(names)} registered, {before['points']} points, "
            f"error {fmt_error(err0)} deg",
        ]
        for rule, (drop, m) in after.items():
            lines.append(
                f"{'':32s} {rule + ':':9s} dropped {len(drop)} ({len(wrong & set(drop))} of the wrong), "
                f"{m['registered']}/{len(names)} registered, {m['points']} points, error {fmt_error(m['error'])} deg"
            )
            dropped = {frozenset(d) for d in drop}
            kept = {e for e in rotations if frozenset(e) not in dropped}
            judged = {e for e in rotations if e[0] in gt and e[1] in gt}
            parts = right_pair_parts(names, (kept & judged) - wrong)
            line = f"{'':32s} {'':9s} the kept right pairs link the images in parts of {[len(p) for p in parts]}"
            if len(parts) > 1:
                between = [e for e in rotations if {*e} & parts[0] and {*e} & parts[1]]
                right_cut = sum(e in judged and e not in wrong for e in between)
                wrong_kept = sum(e in wrong and e in kept for e in between)
                line += (
                    f"; between the two largest {len(between)} verified pairs: {right_cut} right (all dropped by "
                    f"the check), {len(between) - right_cut} wrong ({wrong_kept} kept)"
                )
            lines.append(line)
        lines += [f"{'':32s} {line}" for line in listed]
        print("\n".join(lines), flush=True)


if __name__ == "__main__":
    main()
