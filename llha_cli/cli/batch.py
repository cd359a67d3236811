"""``llha batch``: many pairs, a thin layer over :func:`llha_cli.batch.run_batch`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ..defaults import (
    COLMAP_INLIER_SOURCES,
    DEFAULT_COLMAP_CAMERA_MODEL,
    DEFAULT_REGISTER_THRESHOLD_PX,
    ENGINES,
    MAPPING_CYCLE_TOLERANCE_DEG,
    MAPPING_DATABASE_INLIERS,
    MAPPING_INLIER_LOGIT,
    MAPPING_MAX_KEYPOINTS,
    MAX_FOCAL_PAIRS,
    MIN_FOCAL_PAIRS,
    MIN_MAPPING_INLIERS,
    REGISTRATION_MODELS,
    SELF_CALIBRATION_PAIRS,
    mapping_pairing_text,
)
from . import common
from . import options as o
from .common import escape


def _pairs(
    folder: Optional[Path],
    pairs_file: Optional[Path],
    image_dir: Optional[Path],
    exhaustive: bool,
    window: Optional[int],
    retrieval: Optional[int] = None,
    mapping_default: bool = False,
):
    from ..batch import folder_pairs, mapping_pairs, read_pairs_file

    if (folder is None) == (pairs_file is None):
        common.fail("give either a folder of images or --pairs FILE")
    if image_dir is not None and pairs_file is None:
        common.fail("--image-dir applies to --pairs only")
    if exhaustive and (window is not None or retrieval is not None):
        common.fail("--exhaustive excludes --window and --retrieval")
    try:
        if folder is not None:
            if not folder.exists():
                common.fail(f"{folder}: folder not found")
            if not folder.is_dir():
                common.fail(f"{folder}: not a folder (for a pairs file use --pairs)")
            if mapping_default:
                return mapping_pairs(folder)
            return folder_pairs(folder, exhaustive, window, retrieval)
        if exhaustive or window is not None or retrieval is not None:
            common.fail("--exhaustive / --window / --retrieval apply to a folder, not to --pairs")
        if image_dir is not None and not image_dir.is_dir():
            common.fail(f"{image_dir}: image folder not found")
        return read_pairs_file(pairs_file, image_dir)
    except ValueError as e:  # includes IntrinsicsError of pairs-file K's
        common.fail(str(e))


@o.with_matcher_options(mapping=True)
def batch(
    ctx: typer.Context,
    folder: Optional[Path] = typer.Argument(
        None,
        help="A folder of images (default pairs: consecutive by sorted name; with --colmap-db "
        f"{mapping_pairing_text()}).",
    ),
    pairs_file: Optional[Path] = typer.Option(
        None,
        "--pairs",
        help="Pairs file: 'img1 img2 [K1 (9 numbers) K2 (9 numbers)]' per line; '#' comments;"
        " a name with spaces in double quotes.",
    ),
    image_dir: Optional[Path] = typer.Option(
        None, "--image-dir", help="Root of the pairs file's image paths (default: its folder)."
    ),
    exhaustive: bool = typer.Option(False, "--exhaustive", help="All pairs of the folder's images."),
    window: Optional[int] = typer.Option(None, "--window", help="Pair each image with the next W images by name."),
    retrieval: Optional[int] = typer.Option(
        None,
        "--retrieval",
        help="Also pair each image with its R most similar images (retrieval on aggregated SIFT; with no "
        "--window, retrieval pairs only).",
    ),
    out_dir: Path = typer.Option(..., "--out-dir", help="Folder for one result JSON per pair and summary.jsonl."),
    resume: bool = typer.Option(
        False,
        "--resume",
        help="Skip pairs whose result file exists and was made with the "
        "same options, weights and intrinsics (others are recomputed, as are pairs missing "
        "from --colmap-db).",
    ),
    workers: Optional[int] = typer.Option(
        None,
        "--workers",
        help="local: SIFT threads and pair-matching processes (default 2; pairs on threads below 16 pairs); "
        "ray: matcher actors (default: half the cluster's CPUs).",
    ),
    engine: str = typer.Option(
        "local", "--engine", help="local (this machine) or ray (a Ray cluster; the optional extra llha\\[ray])."
    ),
    address: Optional[str] = typer.Option(
        None,
        "--address",
        help="--engine ray: the cluster (auto = the one "
        "'ray start' runs on this machine, or HOST:PORT); default: a local "
        "Ray cluster on this machine's cores.",
    ),
    K: o.KOption = None,
    K2: o.K2Option = None,
    camera_id: o.CameraId = None,
    camera_id2: o.CameraId2 = None,
    colmap_db: Optional[Path] = typer.Option(
        None,
        "--colmap-db",
        help="Add every ok pair to a COLMAP database. For mapping, the options not given take the mapping "
        f"defaults: {MAPPING_MAX_KEYPOINTS} keypoints, approximate NN search, {mapping_pairing_text()}, "
        "at most 2000 PoseLib iterations, --uncalibrated prior with a self-calibrated focal length, "
        "SIMPLE_RADIAL cameras.",
    ),
    colmap_camera: o.ColmapCamera = DEFAULT_COLMAP_CAMERA_MODEL,
    colmap_inlier_logit: float = typer.Option(
        MAPPING_INLIER_LOGIT,
        "--colmap-inlier-logit",
        help="--colmap-db: the two-view inliers written are those of --colmap-inliers whose network logit is "
        "above this "
        f"(all of a pair's when fewer than {MIN_MAPPING_INLIERS} are; -inf: every inlier). Result files keep all.",
    ),
    colmap_inliers: str = typer.Option(
        MAPPING_DATABASE_INLIERS,
        "--colmap-inliers",
        help="--colmap-db: where the two-view inliers written come from: pose (the pose's E) or fundamental (a "
        "fundamental matrix fitted to the network-kept matches at the RANSAC threshold: no focal length needed). "
        "The geometry written is the pose's either way.",
    ),
    self_calibrate: bool = typer.Option(
        True,
        "--self-calibrate/--no-self-calibrate",
        help="--colmap-db on photos without --K or EXIF focal length: measure one focal length per camera (the "
        "images of one size; shared-focal fits of --self-calibration-pairs of its pairs) instead of assuming 1.2 x "
        "the long side.",
    ),
    self_calibration_pairs: int = typer.Option(
        SELF_CALIBRATION_PAIRS,
        "--self-calibration-pairs",
        help=f"--self-calibrate: the pairs of each camera fitted, spread over its pair list ({MIN_FOCAL_PAIRS}-"
        f"{MAX_FOCAL_PAIRS}; more measure the focal length better and take longer).",
    ),
    cycle_check: float = typer.Option(
        MAPPING_CYCLE_TOLERANCE_DEG,
        "--cycle-check",
        help="--colmap-db: leave out of the database every verified pair more of whose image triplets miss "
        "closing their rotation cycle by this many degrees than close it (a wrong two-view pose); listed in "
        "OUT_DIR/cycle_check.json. 0: no check.",
    ),
    register: Optional[str] = typer.Option(
        None,
        "--register",
        help="Register each pair with a homography or an affine transform instead (as llha register).",
    ),
    transform_threshold: o.TransformThreshold = DEFAULT_REGISTER_THRESHOLD_PX,
    register_threshold: o.DeprecatedTransformThreshold = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar or summary on stderr.")] = False,
    config=None,
):
    """Match many pairs (a folder or a pairs file), SIFT once per image; exit 1 if any pair failed."""
    from rich.progress import TextColumn

    from ..batch import CYCLE_CHECK_FILE, EngineError, batch_folder_lock, run_batch
    from ..io.colmap import check_sqlite_file
    from ..io.results import check_directory_writable, check_writable

    common.check_at_least("--window", window, 1)
    common.check_at_least("--retrieval", retrieval, 1)
    common.check_at_least("--workers", workers, 1)
    if register is not None and register not in REGISTRATION_MODELS:
        common.fail(f"--register {register!r}: choose from {', '.join(REGISTRATION_MODELS)}")
    if register is not None and colmap_db is not None:
        common.fail("--colmap-db takes relative poses: not with --register")
    register_threshold = o.transform_threshold(transform_threshold, register_threshold)
    o.check_colmap_camera(colmap_camera)
    if colmap_inliers not in COLMAP_INLIER_SOURCES:
        common.fail(f"--colmap-inliers {colmap_inliers!r}: choose from {', '.join(COLMAP_INLIER_SOURCES)}")
    if colmap_inlier_logit != colmap_inlier_logit:  # NaN
        common.fail("--colmap-inlier-logit nan: give a number (-inf: every inlier)")
    if not (cycle_check >= 0 and cycle_check < 180):
        common.fail(f"--cycle-check {cycle_check:g}: give degrees from 0 (no check) to below 180")
    if not MIN_FOCAL_PAIRS <= self_calibration_pairs <= MAX_FOCAL_PAIRS:
        common.fail(f"--self-calibration-pairs {self_calibration_pairs}: give {MIN_FOCAL_PAIRS} to {MAX_FOCAL_PAIRS}")
    common.check_positive("--transform-threshold", register_threshold)
    if engine not in ENGINES:
        common.fail(f"--engine {engine!r}: choose from {', '.join(ENGINES)}")
    if address is not None and engine != "ray":
        common.fail("--address applies to --engine ray")
    if engine == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            common.fail("--engine ray needs the optional extra: pip install 'llha[ray]'")
    intr1, intr2 = common.intrinsics_options(K, K2, camera_id, camera_id2)
    # --colmap-db on a folder without a pairing option: the mapping pairs by folder size
    default_pairs = colmap_db is not None and folder is not None and not exhaustive
    default_pairs = default_pairs and window is None and retrieval is None
    pairs = _pairs(folder, pairs_file, image_dir, exhaustive, window, retrieval, mapping_default=default_pairs)
    try:
        check_directory_writable(out_dir)
        if colmap_db is not None:
            check_writable(colmap_db, "COLMAP database")
            check_sqlite_file(colmap_db)  # before the self-calibration's work
    except OSError as e:
        common.fail(str(e))
    try:  # the folder's lock before its first write (the self-calibration's file, the database), held to the end:
        ctx.with_resource(batch_folder_lock(out_dir))  # a batch refused for a busy folder leaves nothing behind
    except BlockingIOError as e:
        common.fail(str(e))
    shared = None
    if self_calibrate and colmap_db is not None and intr1 is None and intr2 is None:
        config, shared = _self_calibrated(config, pairs, out_dir, quiet, self_calibration_pairs)
    matcher = common.load_matcher(config)
    if engine == "ray":  # join (or start) the cluster before any output: an unreachable one is one line
        from ..engines.ray_cluster import connect

        try:
            cpus = int(connect(address).get("CPU", 0))
        except EngineError as e:
            common.fail(str(e))
        if not quiet:
            common.err().print(
                escape(f"ray: {'local cluster' if address is None else address}, {cpus} CPUs"), highlight=False
            )
    db = common.open_colmap(colmap_db, colmap_camera, colmap_inlier_logit, colmap_inliers)
    if colmap_db is not None and not quiet:
        n_images = len({p.path1 for p in pairs} | {p.path2 for p in pairs})
        n_all = n_images * (n_images - 1) // 2
        common.err().print(
            escape(
                f"{colmap_db}: {len(pairs)} pairs of {n_images} images"
                + (
                    f" (of {n_all}" + (": --exhaustive matches all" if default_pairs else "") + ")"
                    if len(pairs) < n_all
                    else ""
                )
                + f", {config.max_keypoints} keypoints, "
                f"{config.nn_search} nearest-neighbour search"
                + (f", at most {config.ransac_iterations} RANSAC iterations" if config.ransac_iterations else "")
                + (f", verified from {config.min_verified_inliers} inliers" if config.min_verified_inliers else "")
                + f", without intrinsics: {config.uncalibrated}, cameras without distortion: {colmap_camera}"
                + f", {colmap_inliers} inliers written above logit {colmap_inlier_logit:g}"
            ),
            highlight=False,
            soft_wrap=True,
        )
    progress = common.progress_bar("batch", TextColumn("{task.fields[status]}"), disable=quiet)
    try:
        with progress:
            task = progress.add_task("batch", total=len(pairs), status="")
            report = run_batch(
                matcher,
                pairs,
                out_dir,
                intr1,
                intr2,
                resume,
                workers or (2 if engine == "local" else None),
                db,
                on_pair=lambda r: progress.update(
                    task, completed=r.ok + r.failed, status=f"ok {r.ok} failed {r.failed}, {r.pairs_per_s:.2f} pairs/s"
                ),
                engine=engine,
                address=address,
                register=register,
                register_threshold_px=register_threshold,
                cycle_tolerance_deg=cycle_check if colmap_db is not None and cycle_check > 0 else None,
                features=shared,
            )
    except EngineError as e:
        common.fail(str(e))
    except BlockingIOError as e:  # another batch holds the folder's lock
        common.fail(str(e))
    except OSError as e:
        if str(out_dir) in str(e):
            common.fail(str(e))
        # name the file the error is about (not always the summary: a scratch file, a database)
        common.fail(f"{e.filename if e.filename else out_dir / 'summary.jsonl'}: {e.strerror or e}")
    except KeyboardInterrupt:
        common.err().print(
            escape(
                f"interrupted: every finished pair is saved in {out_dir}; rerun the same command "
                "with --resume to continue"
            ),
            highlight=False,
            soft_wrap=True,
        )
        raise typer.Exit(130) from None
    finally:
        if db is not None:
            db.close()
    for note in db.notes if db is not None else ():  # even with -q: it is about an existing file's contents
        common.warn(note)
    if not quiet:
        if report.recomputed:
            common.warn(
                f"--resume: {report.recomputed} result file(s) were made with other options, weights or "
                "intrinsics and were recomputed"
            )
        if report.readded:
            common.warn(
                f"--resume: {report.readded} finished pair(s) missing from {colmap_db} were recomputed and added to it"
            )
        if report.rewritten:
            common.warn(
                f"--resume: {report.rewritten} finished pair(s) of {colmap_db} held inliers of other --colmap-inliers "
                "/ --colmap-inlier-logit settings and were recomputed"
            )
        if report.unverified:
            shown = ", ".join(report.unverified[:10]) + (" ..." if len(report.unverified) > 10 else "")
            common.warn(
                f"{len(report.unverified)} pair(s) not verified (too few inliers; 'verified': false in "
                f"summary.jsonl, no inlier matches in --colmap-db): {shown}"
            )
        if report.cycle_unlinked:
            common.warn(
                f"rotation cycles: {len(report.cycle_unlinked)} of {report.cycle_checked} verified pairs "
                f"contradicted by most of their image triplets (> {cycle_check:g} deg) were left out of "
                f"{colmap_db} (listed in {out_dir / CYCLE_CHECK_FILE})"
            )
        if report.cycle_unmeasured and not quiet:
            common.err().print(
                escape(
                    f"rotation cycles: {report.cycle_unmeasured} verified pair(s) with an image at the 1.2 x long-side "
                    "guess (no --K, EXIF or self-calibrated focal length) were not checked: a wrong focal length "
                    "bends every rotation"
                ),
                highlight=False,
                soft_wrap=True,
            )
        _report_graph(report.graph, colmap_db)
        for f in report.failures[:20]:
            common.err().print(f"[red]failed:[/] {escape(f)}", highlight=False, soft_wrap=True)
        if len(report.failures) > 20:
            common.err().print(
                escape(f"... and {len(report.failures) - 20} more failures (see {report.summary_path})"),
                highlight=False,
            )
        common.err().print(
            escape(
                f"{report.pairs} pairs: {report.ok} ok ({report.resumed} resumed), "
                f"{report.failed} failed in {report.seconds:.1f} s ({report.pairs_per_s:.2f} "
                f"pairs/s, engine {engine}); results in {out_dir}, "
                f"summary {report.summary_path}"
            ),
            highlight=False,
            soft_wrap=True,
        )
    if report.failed:
        raise typer.Exit(1)


def _self_calibrated(config, pairs, out_dir: Path, quiet: bool, n_pairs: int = SELF_CALIBRATION_PAIRS):
    """``config`` with the measured focal factor of each camera (:mod:`llha_cli.self_calibration`)
    when its photos have no EXIF focal length and every pair uses one prior camera; the
    calibration (``n_pairs`` fits a camera) is kept in ``out_dir`` and reused by a rerun into it. Also the
    :class:`~llha_cli.shared_features.SharedFeatures` the fits extracted (None if none), for the pairs."""
    from ..errors import LlhaError
    from ..self_calibration import SELF_CALIBRATION_FILE, folder_calibration, shares_batch_features
    from ..shared_features import SharedFeatures

    if (
        config.prior_focal_factor is not None
        or config.camera_focal_factors
        or config.uncalibrated not in ("prior", "fundamental")
    ):
        return config, None
    shared = SharedFeatures(pairs, config.extraction) if shares_batch_features(config) else None
    progress = common.progress_bar("self-calibration", disable=quiet, transient=True)
    with progress:
        task = progress.add_task("self-calibration", total=None)

        def on_camera(i: int, n: int, camera) -> None:
            what = "self-calibration" if n == 1 else f"self-calibration, camera {i}/{n} ({camera[0]} x {camera[1]})"
            progress.update(task, description=what, completed=0, total=None)

        try:
            cal, reused = folder_calibration(
                config,
                pairs,
                out_dir,
                on_camera,
                lambda k, n: progress.update(task, completed=k, total=n),
                shared,
                n_pairs,
            )
        except LlhaError as e:
            common.fail(str(e))
        except OSError as e:
            common.fail(f"{out_dir / SELF_CALIBRATION_FILE}: {e.strerror or e}")
    if cal is None:
        return config, shared  # EXIF focal lengths or K's of their own: each image keeps its own
    reuse_note = f", reused from {out_dir / SELF_CALIBRATION_FILE}" if reused else ""
    for c in cal.cameras:
        est = c.estimate
        where = "" if cal.single_camera else f"camera {c.name}: "
        if est.factor is None:
            common.warn(
                f"self-calibration: {where}{est.summary}; assuming 1.2 x the long side (pass --K for an accurate map)"
            )
        elif not quiet:
            whose = "the photos without intrinsics" if cal.single_camera else "its photos"
            common.err().print(
                escape(f"self-calibration: {where}{est.summary} for {whose}{reuse_note}"),
                highlight=False,
                soft_wrap=True,
            )
    uncalibrated = cal.images - sum(c.images for c in cal.cameras)
    if uncalibrated and not quiet:
        common.err().print(
            escape(
                f"self-calibration: {uncalibrated} image(s) were not calibrated (no pair with another image of their "
                "size, or EXIF focal lengths): each keeps its EXIF focal length, else 1.2 x the long side"
            ),
            highlight=False,
            soft_wrap=True,
        )
    return cal.apply(config), shared


def _report_graph(graph, colmap_db: Optional[Path]) -> None:
    """Warn when the verified pairs do not link every image: a map from them leaves images out."""
    if graph is None or graph.connected or colmap_db is None:  # pair results need not link every image
        return
    isolated = graph.isolated
    shown = ", ".join(isolated[:10]) + (" ..." if len(isolated) > 10 else "")
    common.warn(
        f"the verified pairs split the {graph.images} images into {len(graph.components)} parts (the largest "
        f"has {len(graph.largest)}): a map from {colmap_db} cannot hold them all"
        + (f"; {len(isolated)} image(s) have no verified pair: {shown}" if isolated else "")
        + "; match more pairs (--exhaustive, a larger --window) or more keypoints (--max-keypoints)"
    )
