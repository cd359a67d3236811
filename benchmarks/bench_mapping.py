"""Can COLMAP map a scene from llha's database? ``llha batch --colmap-db`` against
COLMAP's own pipeline, on the scenes of ``../shared/data/scenes`` with ground-truth cameras.

    python benchmarks/bench_mapping.py [--scenes llff_fern ...] [--max-images 20] [--llha-args "..." ...]
    python benchmarks/bench_mapping.py --pooled 1000 [--keep DIR]  # 1000 images of every scene in one folder, llha only

Per scene, on the same images (evenly spaced, ``--max-images``) and the same focal prior
(``meta/intrinsics_prior.json``; ``--no-prior``: none on either side, llha without ``--K`` and
COLMAP with its own guess, as a new user runs them):

- **COLMAP**: pycolmap SIFT (``--colmap-features``, default 8192: COLMAP's own), exhaustive matching and its geometric
  verification, incremental mapping (``llha_cli.data.sfm.reconstruct_scene``);
- **llha**: ``llha batch FOLDER --K f,f,cx,cy --colmap-db DB`` (its mapping defaults:
  all pairs up to 20 images, window + retrieval above, 8000 keypoints, approximate NN search; ``--llha-args`` adds
  options), then the same incremental mapping on that database alone.

Prints registered images, 3-D points, the median relative-rotation error of the registered
cameras against ``meta/gt_cameras.json``, and wall seconds on this machine's cores: to the
database (COLMAP: extraction + matching + verification; llha: the whole batch) and in all.

``--pooled N [--scenes ...]``: N images spread evenly over every image of every scene folder (each scene's
in name order), linked into one folder as ``SCENE__NAME``, as a user with a large mixed
collection would run it: ``llha batch FOLDER --colmap-db DB`` with the mapping defaults
(above 100 images each image with the next 10 by name and its 20 most similar), then the
incremental mapper, which builds one model per connected part. Prints the batch's time and
pairs, the mapping time, and per scene the images pooled, the images of its largest model
and the models holding images of more than one scene (a false link), and for a scene with GT
cameras the median rotation error of its largest model and its verified pairs, how many of
them off GT (the pair's rotation, at the focal length the batch used, more than 5 deg from
GT's); ``--recheck DIR`` prints it again from a folder kept with ``--keep``; with ``--scenes``, only
those scenes' images of the same pool (one camera group of it, say). No COLMAP side:
exhaustive matching of N images is N (N - 1) / 2 pairs.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from llha_cli.defaults import COLMAP_PIXEL_SHIFT

ROOT = Path(__file__).resolve().parents[2] / "shared" / "data" / "scenes"


def link_images(scene_dir: Path, names: list[str], work: Path) -> Path:
    """``work/images`` with a link to each of the scene's images ``names`` (what ``llha batch`` reads)."""
    images = work / "images"
    images.mkdir(parents=True)
    for n in names:
        (images / n).symlink_to((scene_dir / "images" / n).resolve())
    return images


def seed_errors(scene_dir: Path, db: Path, images: Path, work: Path, threads: int, n: int, seeds: list[int]) -> list:
    """``--mapper-seeds``: the database mapped again with each seed; per seed [registered,
    points, median rotation error vs GT or None]."""
    from llha_cli.data.sfm import SfmConfig, _incremental_mapping, _pycolmap

    pycolmap = _pycolmap()
    out = []
    for seed in seeds:
        run = work / f"seed{seed}"
        models = _incremental_mapping(pycolmap, db, images, run / "sparse", SfmConfig(threads=threads, seed=seed), n,
                                      relaxed=False, refine_focal=True)  # fmt: skip
        rec, gt = largest_model(models, run, scene_dir)
        if rec is None:
            out.append([0, 0, None])
            continue
        out.append([rec.num_reg_images(), rec.num_points3D(), gt["rot_err_median_deg"] if gt else None])
    return out


def largest_model(models: dict, out: Path, scene_dir: Path):
    """The mapper's largest model of ``models``, written to ``out/model`` with ``out/summary.json``, and
    its check against the scene's GT cameras (None without them); (None, None) without any model."""
    from llha_cli.data.sfm import check_against_gt, load_scene

    if not models:
        return None, None
    rec = max(models.values(), key=lambda r: r.num_reg_images())
    (out / "model").mkdir(parents=True)
    rec.write(out / "model")
    summary = {"n_registered": rec.num_reg_images()}
    (out / "summary.json").write_text(json.dumps(summary))
    gt_file = scene_dir / "meta" / "gt_cameras.json"
    gt = check_against_gt(load_scene(scene_dir, out, summary), gt_file) if gt_file.is_file() else None
    return rec, gt


def run_llha(scene_dir: Path, names: list[str], work: Path, extra: list[str], threads: int, prior: bool = True,
             seeds: list[int] = (), launcher: list[str] | None = None) -> dict:  # fmt: skip
    """``llha batch --colmap-db`` on the scene's images ``names`` (``launcher``: the command that
    stands for ``llha``, default this interpreter's ``-m llha_cli``), then the mapper on that database."""
    from llha_cli.data.sfm import (
        SfmConfig,
        _incremental_mapping,
        _principal_point,
        _pycolmap,
        focal_prior,
    )

    images = link_images(scene_dir, names, work)
    db = work / "database.db"
    cmd = [*(launcher or [sys.executable, "-m", "llha_cli"]), "batch", str(images), "--out-dir", str(work / "pairs"),
           "--colmap-db", str(db), "-q", *extra]  # fmt: skip
    prior = focal_prior(scene_dir) if prior else None
    if prior:
        # the priors' principal points are COLMAP's (pixel centres at +0.5: most are w/2, h/2, as the
        # fallback is); llha's --K has them at integers (0.14 and before passed them unconverted)
        cx, cy = (c - COLMAP_PIXEL_SHIFT for c in _principal_point(prior, images / names[0]))
        cmd += ["--K", f"{prior['f']},{prior['f']},{cx},{cy}"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    batch_s = time.perf_counter() - t0
    if proc.returncode not in (0, 1):  # 1: some pairs failed, the rest are in the database
        raise SystemExit(f"llha batch failed: {proc.stderr.strip().splitlines()[-1:]}")
    pycolmap = _pycolmap()
    pycolmap.logging.minloglevel = 2
    t0 = time.perf_counter()
    models = _incremental_mapping(pycolmap, db, images, work / "sparse", SfmConfig(threads=threads), len(names),
                                  relaxed=False, refine_focal=True)  # fmt: skip
    map_s = time.perf_counter() - t0
    out = {"n_input": len(names), "n_registered": 0, "points": 0, "batch_s": batch_s, "map_s": map_s,
           "database_s": batch_s, "wall_s": batch_s + map_s}  # fmt: skip
    results = sorted((work / "pairs").glob("*__*.json"))
    if results:  # the focal factor the batch used for images without intrinsics (None: the prior's 1.2)
        settings = json.loads(results[0].read_text()).get("settings", {})
        out["prior_focal_factor"] = settings.get("prior_focal_factor")
    rec, gt = largest_model(models, work, scene_dir)
    if rec is not None:
        out.update(n_registered=rec.num_reg_images(), points=rec.num_points3D(), gt=gt)
    if seeds:
        out["seeds"] = seed_errors(scene_dir, db, images, work, threads, len(names), list(seeds))
    return out


def run_colmap(scene_dir: Path, max_images: int, work: Path, threads: int, features: int, prior: bool = True,
               seeds: list[int] = (), verification_seed: int = -1) -> dict:  # fmt: skip
    from llha_cli.data.sfm import SfmConfig, reconstruct_scene

    t0 = time.perf_counter()
    cfg = SfmConfig(max_images=max_images, threads=threads, max_features=features, use_focal_prior=prior,
                    verification_seed=verification_seed)  # fmt: skip
    scene = reconstruct_scene(scene_dir, work, cfg, log=lambda _: None)
    s = scene.summary
    times = s.get("times", {})
    out = {"n_input": s.get("n_input"), "n_registered": s.get("n_registered", 0), "points": s.get("n_points3D", 0),
           "gt": s.get("gt_check"), "wall_s": time.perf_counter() - t0,
           "database_s": times.get("extract_s", 0.0) + times.get("match_s", 0.0)}  # fmt: skip
    if seeds:
        out["seeds"] = seed_errors(scene_dir, work / "database.db", scene_dir / "images", work, threads,
                                   s.get("n_input", 0), list(seeds))  # fmt: skip
    return out


def run_seeds(scene_dir: Path, names: list[str], args, configs: list[str], labels: list[str]) -> dict:
    """``--seeds``: every side once per two-view RANSAC seed; prints each run and, per side, the
    registered images and the median error over the seeds."""
    import numpy as np

    sides = ([] if args.no_colmap else [("COLMAP", None)]) + list(zip(labels, configs))
    runs: dict[str, list[dict]] = {who: [] for who, _ in sides}
    for seed in args.seeds:
        with tempfile.TemporaryDirectory() as tmp:
            for i, (who, extra) in enumerate(sides):
                if extra is None:
                    r = run_colmap(scene_dir, args.max_images, Path(tmp) / "colmap", args.threads,
                                   args.colmap_features, not args.no_prior, verification_seed=seed)  # fmt: skip
                else:
                    r = run_llha(scene_dir, names, Path(tmp) / f"llha{i}", [*shlex.split(extra), "--seed", str(seed)],
                                 args.threads, not args.no_prior)  # fmt: skip
                runs[who].append({"seed": seed, **r})
                err = (r.get("gt") or {}).get("rot_err_median_deg")
                error = "-" if err is None else f"{err:.3f} deg"
                print(f"{scene_dir.name:32s} {who:6s} seed {seed}: registered {r['n_registered']}/{r['n_input']}, "
                      f"{r['points']} points, rotation error vs GT median {error}, "
                      f"database {r['database_s']:.0f} s", flush=True)  # fmt: skip
    for who, rs in runs.items():
        errs = [(r.get("gt") or {}).get("rot_err_median_deg") for r in rs]
        errs = [e for e in errs if e is not None]
        print(f"{scene_dir.name:32s} {who:6s} over seeds {args.seeds}: registered {[r['n_registered'] for r in rs]}, "
              f"errors {' '.join(f'{e:.3f}' for e in errs)} deg"
              + (f", median {float(np.median(errs)):.3f}" if errs else ""), flush=True)  # fmt: skip
    return {"scene": scene_dir.name, "seeds": args.seeds, "runs": runs}


def run_pooled(n: int, work: Path, threads: int, extra: list[str], only: list[str] | None = None) -> dict:
    """``--pooled``: llha batch on ``n`` images of every scene in one folder, then the mapper;
    ``only``: of those images, the named scenes' (the same images as the whole pool's)."""

    import numpy as np

    from llha_cli.batch import folder_images
    from llha_cli.data.sfm import SfmConfig, _incremental_mapping, _pycolmap, list_scenes

    every = [(scene.name, p) for scene in list_scenes(ROOT) for p in folder_images(scene / "images")]
    chosen = [every[i] for i in np.unique(np.linspace(0, len(every) - 1, min(n, len(every))).round().astype(int))]
    if only:
        chosen = [(scene, p) for scene, p in chosen if scene in only]
    images = work / "images"
    images.mkdir(parents=True)
    for scene, p in chosen:
        (images / f"{scene}__{p.name}").symlink_to(p.resolve())
    db = work / "database.db"
    cmd = [sys.executable, "-m", "llha_cli", "batch", str(images), "--out-dir", str(work / "pairs"),
           "--colmap-db", str(db), "-q", *extra]  # fmt: skip
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    batch_s = time.perf_counter() - t0
    if proc.returncode not in (0, 1):
        raise SystemExit(f"llha batch failed: {proc.stderr.strip().splitlines()[-1:]}")
    pycolmap = _pycolmap()
    pycolmap.logging.minloglevel = 2
    t0 = time.perf_counter()
    models = _incremental_mapping(pycolmap, db, images, work / "sparse", SfmConfig(threads=threads), 3,
                                  relaxed=False, refine_focal=True)  # fmt: skip
    map_s = time.perf_counter() - t0
    return {"n_images": len(chosen), "batch_s": batch_s, "map_s": map_s, **pooled_result(work, models)}


def pooled_result(work: Path, models: dict) -> dict:
    """What ``--pooled`` prints of its folder ``work`` (``images/``, ``pairs/``) and the mapper's
    ``models``: pairs, verified, cameras, models, those mixing scenes, and per scene the images
    pooled, in its largest model and :func:`pooled_gt_check`."""
    from collections import Counter

    from llha_cli.self_calibration import load_folder_calibration

    summary = [json.loads(x) for x in (work / "pairs" / "summary.jsonl").read_text().splitlines()]
    pooled = Counter(p.name.split("__")[0] for p in (work / "images").iterdir())
    best: Counter = Counter()
    best_model: dict = {}
    mixed = 0
    for rec in models.values():
        scenes = Counter(im.name.split("__")[0] for im in rec.images.values() if im.has_pose)
        if len(scenes) > 1:
            mixed += 1
        for scene, k in scenes.items():
            if k > best[scene]:
                best[scene], best_model[scene] = k, rec
    gt = {s: pooled_gt_check(ROOT / s, best_model.get(s), summary) for s in sorted(pooled)}
    ok = sum(1 for x in summary if x.get("status") == "ok")
    cal = load_folder_calibration(work / "pairs")
    cameras = [] if cal is None else [(c.name, c.estimate.factor, c.estimate.method, c.estimate.summary)
                                      for c in cal.cameras]  # fmt: skip
    return {"pairs": len(summary), "pairs_ok": ok, "cameras": cameras,
            "verified": sum(1 for x in summary if x.get("verified")),
            "models": len(models), "mixed_models": mixed,
            "scenes": {s: {"pooled": pooled[s], "largest_model": best[s], **gt[s]}
                       for s in sorted(pooled)}}  # fmt: skip


WRONG_PAIR_DEG = 5.0  # a verified pair whose rotation is this far from GT's is wrong (the cycle check's tolerance)


def pooled_gt_check(scene_dir: Path, rec, summary: list[dict]) -> dict:
    """``--pooled``, a scene with ``meta/gt_cameras.json``: the median relative-rotation error
    (deg) of its largest model's cameras against GT (``rec``: that model, None without one),
    and its verified pairs (both images of the scene) and those whose rotation misses GT's by
    more than :data:`WRONG_PAIR_DEG`: the two-view rotation at the focal length the batch used
    (at the 1.2 x guess mostly that focal length's error) and before the cycle check (whose
    pairs are counted). Empty for a scene without GT cameras."""
    from types import SimpleNamespace

    import numpy as np

    from llha_cli.data.sfm import _angle_deg, _gt_pose, check_against_gt, relative_pose

    gt_file = scene_dir / "meta" / "gt_cameras.json"
    if not gt_file.is_file():
        return {}
    gt = json.loads(gt_file.read_text())["images"]
    prefix = scene_dir.name + "__"
    verified = wrong = 0
    for row in summary:
        a, b = row["image1"], row["image2"]
        if not (row.get("verified") and a.startswith(prefix) and b.startswith(prefix)):
            continue
        if a[len(prefix) :] not in gt or b[len(prefix) :] not in gt:
            continue
        Rg, _ = relative_pose(*_gt_pose(gt[a[len(prefix) :]]), *_gt_pose(gt[b[len(prefix) :]]))
        verified += 1
        wrong += _angle_deg(np.asarray(row["R"], float) @ Rg.T) > WRONG_PAIR_DEG
    out = {"verified_pairs": verified, "wrong_pairs": wrong}
    if rec is not None:
        cams = SimpleNamespace(R={}, t={})
        for im in rec.images.values():
            if im.has_pose and im.name.startswith(prefix):
                pose = im.cam_from_world()
                cams.R[im.name[len(prefix) :]] = np.asarray(pose.rotation.matrix(), float)
                cams.t[im.name[len(prefix) :]] = np.asarray(pose.translation, float)
        check = check_against_gt(cams, gt_file)
        if check.get("pairs"):
            out["rot_err_median_deg"] = check["rot_err_median_deg"]
    return out


def main() -> None:
    from llha_cli.data.sfm import list_scenes, scene_images

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+",
                    help="scene folder names (default: every scene with GT cameras; none: no error)")  # fmt: skip
    ap.add_argument("--max-images", type=int, default=0, help="images per scene, evenly spaced; 0 = all")
    ap.add_argument("--llha-args", action="append", default=None,
                    help="more llha batch options, e.g. '--max-keypoints 4000'; repeat it to compare several "
                    "configurations scene by scene in one run (printed as llha[1], llha[2], ...)")  # fmt: skip
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--colmap-features", type=int, default=8192, help="pycolmap SIFT features per image")
    ap.add_argument("--no-prior", action="store_true", help="no focal prior on either side: a new user's run")
    ap.add_argument("--no-colmap", action="store_true", help="llha only (COLMAP's side measured in another run)")
    ap.add_argument("--mapper-seeds", type=int, nargs="+", default=[],
                    help="also map every database with these seeds (mapper options as above)")  # fmt: skip
    ap.add_argument("--seeds", type=int, nargs="+", default=None,
                    help="repeat each side with these two-view RANSAC seeds (llha batch --seed S; COLMAP's "
                    "verification random_seed S) and print the median over them: how far a map moves with the "
                    "verification's random draws, not with the method")  # fmt: skip
    ap.add_argument("--pooled", type=int, default=0, help="N images of every scene in one folder (llha only)")
    ap.add_argument("--keep", type=Path, default=None,
                    help="--pooled: work in this new folder, kept (for bench_mapping_verdict.py)")  # fmt: skip
    ap.add_argument("--recheck", type=Path, default=None,
                    help="print --pooled's result again from a folder it kept (--keep), not rerun")  # fmt: skip
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    if args.pooled or args.recheck:
        if args.recheck:
            from llha_cli.data.sfm import _pycolmap

            pycolmap = _pycolmap()
            kept = sorted(d for d in (args.recheck / "sparse").iterdir() if d.is_dir())
            models = {d.name: pycolmap.Reconstruction(str(d)) for d in kept}
            r = pooled_result(args.recheck, models)
            r["n_images"] = sum(c["pooled"] for c in r["scenes"].values())
            timing = "(kept)"
        else:
            with tempfile.TemporaryDirectory(dir="/var/tmp") as tmp:
                extra = shlex.split((args.llha_args or [""])[0])
                work = args.keep if args.keep is not None else Path(tmp)
                r = run_pooled(args.pooled, work, args.threads, extra, args.scenes)
            timing = f"in {r['batch_s']:.0f} s, mapping {r['map_s']:.0f} s,"
        print(f"pooled {r['n_images']} images: llha batch --colmap-db {r['pairs']} pairs ({r['verified']} verified) "
              f"{timing} {r['models']} models, {r['mixed_models']} with images of more than one scene")  # fmt: skip
        for name, factor, method, why in r["cameras"]:  # the batch's self-calibration, one focal length a camera
            taken = f"not determined: 1.2 ({why})" if factor is None else f"{factor:.3f} ({method})"
            print(f"  self-calibration: camera {name}: focal length over the long side {taken}")
        for scene, c in r["scenes"].items():
            line = f"  {scene:32s} pooled {c['pooled']:4d}, in its largest model {c['largest_model']:4d}"
            if "rot_err_median_deg" in c:
                line += f" (rotation error vs GT median {c['rot_err_median_deg']:.3f} deg)"
            if "verified_pairs" in c:
                line += f"; {c['verified_pairs']} pairs verified, {c['wrong_pairs']} > {WRONG_PAIR_DEG:g} deg from GT"
            print(line)
        if args.json:
            args.json.write_text(json.dumps(r, indent=1, default=float) + "\n")
        return
    if args.scenes:  # named scenes may lack GT cameras: registered images and points only
        scenes = [p for p in list_scenes(ROOT) if p.name in args.scenes]
    else:
        scenes = [p for p in list_scenes(ROOT) if (p / "meta" / "gt_cameras.json").is_file()]
    configs = args.llha_args or [""]
    labels = ["llha"] if len(configs) == 1 else [f"llha[{i + 1}]" for i in range(len(configs))]
    if len(configs) > 1:
        for label, extra in zip(labels, configs):
            print(f"{label}: llha batch --colmap-db {extra or '(the mapping defaults)'}", flush=True)
    rows = []
    for scene_dir in scenes:
        names = scene_images(scene_dir, args.max_images)
        if args.seeds:
            rows.append(run_seeds(scene_dir, names, args, configs, labels))
            if args.json:
                args.json.write_text(json.dumps(rows, indent=1, default=float) + "\n")
            continue
        with tempfile.TemporaryDirectory() as tmp:
            colmap = None if args.no_colmap else run_colmap(
                scene_dir, args.max_images, Path(tmp) / "colmap", args.threads, args.colmap_features, not args.no_prior,
                args.mapper_seeds,
            )  # fmt: skip
            runs = [
                run_llha(
                    scene_dir,
                    names,
                    Path(tmp) / f"llha{i}",
                    shlex.split(extra),
                    args.threads,
                    not args.no_prior,
                    args.mapper_seeds,
                )  # fmt: skip
                for i, extra in enumerate(configs)
            ]
        rows.append({"scene": scene_dir.name, "colmap": colmap, "llha": runs[0],
                     "llha_runs": [{"llha_args": extra, **r} for extra, r in zip(configs, runs)]})  # fmt: skip
        for who, r in ([("COLMAP", colmap)] if colmap else []) + list(zip(labels, runs)):
            gt = r.get("gt") or {}
            error = f"{gt['rot_err_median_deg']:.3f} deg" if "rot_err_median_deg" in gt else "- (no GT cameras)"
            print(f"{scene_dir.name:32s} {who:6s} registered {r['n_registered']}/{r['n_input']}, {r['points']} points,"
                  f" rotation error vs GT median {error},"
                  f" database {r['database_s']:.0f} s, total {r['wall_s']:.0f} s", flush=True)  # fmt: skip
            if r.get("seeds"):
                errs = [e for *_, e in r["seeds"] if e is not None]
                print(f"{'':32s} {who:6s} mapper seeds {args.mapper_seeds}: registered {[x[0] for x in r['seeds']]}, "
                      f"errors {' '.join(f'{e:.3f}' for e in errs)} deg"
                      + (f", median {sorted(errs)[len(errs) // 2]:.3f}" if errs else ""), flush=True)  # fmt: skip
            if r.get("prior_focal_factor"):
                print(f"{'':32s} {who:6s} self-calibrated focal length {r['prior_focal_factor']:.3f} x the long side",
                      flush=True)  # fmt: skip
        if args.json:  # after every scene: a run cut short keeps what it measured
            args.json.write_text(json.dumps(rows, indent=1, default=float) + "\n")
    print_database_totals([r for r in rows if "llha_runs" in r], labels)


def print_database_totals(rows: list[dict], labels: list[str]) -> None:
    """The database seconds summed over the scenes, per side, and each llha configuration's
    ratio to COLMAP's (the speed target: the whole run, SIFT to database, side by side)."""
    if not rows:
        return
    # no ratio without COLMAP's side (or its times) on every scene
    colmap = (sum(r["colmap"]["database_s"] for r in rows) if all(r["colmap"] for r in rows) else 0.0) or None
    parts = [] if colmap is None else [f"COLMAP {colmap:.1f} s"]
    for i, label in enumerate(labels):
        total = sum(r["llha_runs"][i]["database_s"] for r in rows)
        parts.append(f"{label} {total:.1f} s" + ("" if colmap is None else f" ({total / colmap:.2f}x)"))
    print(f"to the database over {len(rows)} scenes: " + ", ".join(parts), flush=True)


if __name__ == "__main__":
    main()
