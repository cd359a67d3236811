"""``llha data build``, ``llha data prior`` and ``llha data stats``: training datasets."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from ..defaults import DEFAULT_MAX_KEYPOINTS, DEGRADATIONS, DESCRIPTOR_KINDS, MAX_KEYPOINTS
from .common import check_at_least, check_folder_option, fail, progress_bar

data_app = typer.Typer(no_args_is_help=True, help="Build and inspect training datasets.")


@data_app.command("build")
def data_build(
    out: Path = typer.Argument(..., help="Dataset folder (outside the repository)."),
    pairs: int = typer.Option(24000, help="Number of pairs (synthetic, rendered; sfm takes the co-visible pairs)."),
    source: str = typer.Option(
        "synthetic",
        help="synthetic (geometric, simulated NN matching), rendered "
        "(textured planar scenes, real SIFT + NN) or sfm (photo collections posed by "
        "pycolmap, real SIFT + NN).",
    ),
    textures: Optional[Path] = typer.Option(None, help="rendered: a folder of photos used as textures (recursive)."),
    scenes: Optional[Path] = typer.Option(
        None,
        help="sfm: a folder of scenes, each with images/ (and optionally "
        "meta/intrinsics_prior.json, meta/gt_cameras.json).",
    ),
    max_images: int = typer.Option(0, help="sfm: images per scene, evenly spaced; 0 = all (matching is exhaustive)."),
    pairs_per_scene: int = typer.Option(1000, help="sfm: at most this many co-visible pairs per scene."),
    threads: int = typer.Option(2, help="sfm: pycolmap threads."),
    max_keypoints: int = typer.Option(
        DEFAULT_MAX_KEYPOINTS, help="sfm: SIFT keypoints per image of the records (llha's budget)."
    ),
    descriptors: str = typer.Option(
        "sift", help="sfm: nearest neighbours of the records on sift or rootsift descriptors."
    ),
    degrade: str = typer.Option(
        "none",
        help="sfm: none, or handheld (SIFT on downscaled, motion-blurred, noisy copies of the photos, "
        "one per image; the SfM poses label them).",
    ),
    seed: int = typer.Option(0),
):
    """Generate and cache a dataset (resumable: finished shards are kept; seeded)."""
    from ..data.build import SOURCES

    if source not in SOURCES:
        fail(f"unknown data source {source!r} (choose from {', '.join(SOURCES)})")
    check_folder_option("", out)
    check_at_least("--pairs", pairs, 1)
    if source == "rendered" and (textures is None or not textures.is_dir()):
        fail(f"--textures {textures}: the rendered source needs a folder of photos")
    if source == "sfm":
        if max_images == 1 or max_images < 0:
            fail(f"--max-images {max_images}: must be 0 (all) or at least 2")
        check_at_least("--pairs-per-scene", pairs_per_scene, 1)
        check_at_least("--threads", threads, 1)
        check_at_least("--max-keypoints", max_keypoints, 8, MAX_KEYPOINTS)
        if descriptors not in DESCRIPTOR_KINDS:
            fail(f"--descriptors {descriptors!r}: choose from {', '.join(DESCRIPTOR_KINDS)}")
        if degrade not in DEGRADATIONS:
            fail(f"--degrade {degrade!r}: choose from {', '.join(DEGRADATIONS)}")
        if scenes is None or not scenes.is_dir():
            fail(
                f"--scenes {scenes}: the sfm source needs a folder of scenes"
                if scenes
                else "the sfm source needs --scenes, a folder of scenes (each with images/)"
            )
    from ..data.build import build_rendered, build_sfm, build_synthetic, statistics_of

    try:
        with progress_bar(source) as prog:
            task = prog.add_task(source, total=None if source == "sfm" else pairs)

            def step(k):
                prog.advance(task, k)

            if source == "synthetic":
                build_synthetic(out, pairs, seed, progress=step)
            elif source == "rendered":
                build_rendered(out, pairs, textures, seed, progress=step)
            else:
                from ..data.sfm import SfmConfig

                cfg = SfmConfig(
                    max_images=max_images,
                    pairs_per_scene=pairs_per_scene,
                    threads=threads,
                    max_keypoints=max_keypoints,
                    descriptors=descriptors,
                    degrade=degrade,
                    seed=seed,
                )
                build_sfm(
                    out,
                    scenes,
                    cfg,
                    progress=step,
                    set_total=lambda n: prog.update(task, total=n),
                    log=lambda line: prog.console.print(line, highlight=False, soft_wrap=True),
                )
    except (ValueError, OSError, RuntimeError) as e:  # RuntimeError: pycolmap
        fail(str(e))
    print(json.dumps(statistics_of(out), indent=1))


@data_app.command("prior")
def data_prior(
    src: Path = typer.Argument(..., help="A dataset folder built by `llha data build` (data version 3)."),
    out: Path = typer.Option(..., "--out", help="The copy's folder (resumable: finished shards are kept)."),
    false_prior: bool = typer.Option(
        False, help="Also the residual under the false ratio-test matches' pose (for `llha train --prior-swap`)."
    ),
):
    """Copy a dataset with the prior pose's residual as a side channel (for side_info ...+prior)."""
    if not src.is_dir():
        fail(f"{src}: not a dataset folder")
    check_folder_option("--out", out)
    from ..data.build import add_prior_residuals, statistics_of

    try:
        with progress_bar("prior pose") as prog:
            task = prog.add_task("prior pose", total=None)
            add_prior_residuals(src, out, progress=lambda: prog.advance(task),
                                set_total=lambda n: prog.update(task, total=n), false_prior=false_prior)  # fmt: skip
    except (ValueError, OSError) as e:
        fail(str(e))
    print(json.dumps(statistics_of(out), indent=1))


@data_app.command("stats")
def data_stats(
    folder: Path = typer.Argument(..., help="A dataset folder, or a pairs.jsonl with ground truth."),
    max_pairs: int = typer.Option(2000),
    rule: str = typer.Option("spec", help="Label rule: spec, pixel, both."),
    feature_cache: Optional[Path] = typer.Option(None, help="pairs.jsonl: folder caching SIFT features per image."),
):
    """Statistics of a dataset: pairs, matches per pair, inlier ratio, motion."""
    check_at_least("--max-pairs", max_pairs, 1)
    if rule not in ("spec", "pixel", "both"):
        fail(f"--rule {rule!r}: choose from spec, pixel, both")
    if not folder.exists():
        fail(f"{folder}: not found")
    from ..data.build import statistics_of, statistics_of_pairs_file

    try:
        stats = (
            statistics_of_pairs_file(folder, max_pairs, rule, feature_cache)
            if folder.suffix == ".jsonl"
            else statistics_of(folder, max_pairs, rule)
        )
    except (ValueError, OSError) as e:
        fail(str(e))
    print(json.dumps(stats, indent=1))
