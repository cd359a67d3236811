"""The ``llha`` command line: a thin layer over the library."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="llha: learned two-view correspondence filtering and relative pose (LLHA-Net).")
data_app = typer.Typer(no_args_is_help=True, help="Build and inspect training datasets.")
app.add_typer(data_app, name="data")
err = Console(stderr=True)


class UserError(Exception):
    """An input problem: reported as one line on stderr, exit code 2."""


def fail(message: str, code: int = 2):
    err.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _info_dict(weights: Optional[Path], profile: Optional[str]) -> dict:
    from .checkpoint import CheckpointError, default_weights_path, file_sha256, load_model
    from .model import build_model, count_parameters

    if profile is not None:
        try:
            model = build_model(profile)
        except ValueError as e:
            raise UserError(str(e)) from None
        return {"profile": profile, "parameters": count_parameters(model), "config": model.config.to_dict()}
    path = weights or default_weights_path()
    try:
        model = load_model(path)
    except CheckpointError as e:
        raise UserError(str(e)) from None
    meta = {k: v for k, v in model.metadata.items() if k != "config"}
    for k, v in list(meta.items()):
        try:
            meta[k] = json.loads(v)
        except (TypeError, json.JSONDecodeError):
            pass
    return {"weights": str(path), "sha256": file_sha256(path), "parameters": count_parameters(model),
            "config": model.config.to_dict(), "metadata": meta}


@app.command()
def info(
    weights: Optional[Path] = typer.Option(None, help="A checkpoint (default: the bundled one)."),
    profile: Optional[str] = typer.Option(None, help="Describe a model profile instead (paper, cpu, tiny)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON to stdout."),
):
    """Model configuration, parameter count and checkpoint sha256."""
    from . import __version__

    try:
        d = _info_dict(weights, profile)
    except UserError as e:
        fail(str(e))
    d["llha_version"] = __version__
    if as_json:
        print(json.dumps(d, indent=1))
        return
    from rich.table import Table

    t = Table(show_header=False, box=None)
    for k in ("weights", "profile", "sha256", "parameters", "llha_version"):
        if k in d:
            t.add_row(k, f"{d[k]:,}" if isinstance(d[k], int) else str(d[k]))
    for k, v in d["config"].items():
        t.add_row(f"config.{k}", str(v))
    for k, v in d.get("metadata", {}).items():
        if k in ("recipe", "iterations", "wall_s", "llha_format", "data"):
            t.add_row(k, str(v))
    Console().print(t)


@data_app.command("build")
def data_build(
    out: Path = typer.Argument(..., help="Dataset folder (outside the repository)."),
    pairs: int = typer.Option(24000, help="Number of pairs (synthetic, rendered; sfm takes the co-visible pairs)."),
    source: str = typer.Option("synthetic", help="synthetic (geometric, simulated NN matching), rendered "
                               "(textured planar scenes, real SIFT + NN) or sfm (photo collections posed by "
                               "pycolmap, real SIFT + NN)."),
    textures: Optional[Path] = typer.Option(None, help="rendered: a folder of photos used as textures (recursive)."),
    scenes: Optional[Path] = typer.Option(None, help="sfm: a folder of scenes, each with images/ (and optionally "
                                          "meta/intrinsics_prior.json, meta/gt_cameras.json)."),
    max_images: int = typer.Option(0, help="sfm: images per scene, evenly spaced; 0 = all (matching is exhaustive)."),
    pairs_per_scene: int = typer.Option(1000, help="sfm: at most this many co-visible pairs per scene."),
    threads: int = typer.Option(2, help="sfm: pycolmap threads."),
    seed: int = typer.Option(0),
):
    """Generate and cache a dataset (resumable: finished shards are kept; seeded)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from .data.build import SOURCES, build_rendered, build_sfm, build_synthetic, statistics_of

    if source not in SOURCES:
        fail(f"unknown data source {source!r} (choose from {', '.join(SOURCES)})")
    if pairs <= 0:
        fail("--pairs must be positive")
    if source == "rendered" and (textures is None or not textures.is_dir()):
        fail(f"--textures {textures}: the rendered source needs a folder of photos")
    if source == "sfm" and (max_images == 1 or max_images < 0 or pairs_per_scene < 1 or threads < 1):
        fail("--max-images must be 0 (all) or at least 2, --pairs-per-scene and --threads at least 1")
    if source == "sfm" and (scenes is None or not scenes.is_dir()):
        fail(f"--scenes {scenes}: the sfm source needs a folder of scenes" if scenes else
             "the sfm source needs --scenes, a folder of scenes (each with images/)")
    try:
        with Progress(TextColumn(f"[bold]{source}"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), TimeRemainingColumn(), console=err) as prog:
            task = prog.add_task(source, total=None if source == "sfm" else pairs)

            def step(k):
                prog.advance(task, k)

            if source == "synthetic":
                build_synthetic(out, pairs, seed, progress=step)
            elif source == "rendered":
                build_rendered(out, pairs, textures, seed, progress=step)
            else:
                from .data.sfm import SfmConfig

                cfg = SfmConfig(max_images=max_images, pairs_per_scene=pairs_per_scene, threads=threads, seed=seed)
                build_sfm(out, scenes, cfg, progress=step, set_total=lambda n: prog.update(task, total=n),
                          log=lambda line: prog.console.print(line, highlight=False, soft_wrap=True))
    except (ValueError, OSError, RuntimeError) as e:  # RuntimeError: pycolmap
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
    from .data.build import statistics_of
    from .data.records import dataset_statistics

    try:
        if folder.suffix == ".jsonl":
            from .data.realpairs import FeatureCache, read_pairs_jsonl, record_from_gt_pair

            cache = FeatureCache(feature_cache)
            recs = [record_from_gt_pair(p, cache) for p in read_pairs_jsonl(folder)[:max_pairs]]
            print(json.dumps(dataset_statistics(recs, rule), indent=1))
        else:
            print(json.dumps(statistics_of(folder, max_pairs, rule), indent=1))
    except (ValueError, OSError) as e:
        fail(str(e))


@app.command()
def train(
    data: list[Path] = typer.Option(..., "--data", help="Dataset folder(s) built by `llha data build`."),
    out: Path = typer.Option(..., "--out", help="Run folder: checkpoints, log, resumable state."),
    val_data: Optional[Path] = typer.Option(None, help="Held-out generated dataset for validation."),
    val_pairs: list[Path] = typer.Option([], "--val-pairs", help="pairs.jsonl with GT for real-data validation."),
    val_max_pairs: int = typer.Option(60, help="At most this many pairs per validation file."),
    recipe: str = typer.Option("cpu", help="cpu (2-core recipe) or paper (the paper's hyper-parameters)."),
    recipe_id: Optional[str] = typer.Option(None, help="Name stored as the checkpoint's recipe id."),
    iterations: Optional[int] = typer.Option(None),
    side_info: Optional[str] = typer.Option(None, help="Override: none, ratio, ratio+mutual."),
    att_sigmoid: Optional[bool] = typer.Option(None, help="Override the HA sigmoid decision."),
    label_rule: Optional[str] = typer.Option(None, help="Override: spec, pixel, both."),
    validate_every: Optional[int] = typer.Option(None),
    essential_start: Optional[int] = typer.Option(None, help="Iteration at which the essential loss starts."),
    lr_decay_at: Optional[float] = typer.Option(None, help="Fraction of the iterations after which lr drops 10x (1 = never)."),
    seed: int = typer.Option(0),
    threads: int = typer.Option(2, help="Torch CPU threads (1 when the machine is shared)."),
    init: Optional[Path] = typer.Option(None, help="Start from this checkpoint's weights (fine-tuning)."),
    mix: str = typer.Option("proportional", help="proportional: every pair equally likely; equal: every --data folder equally likely."),
    feature_cache: Optional[Path] = typer.Option(None, help="Folder to cache SIFT features of validation images."),
):
    """Train LLHA-Net (resumes from OUT/last.* when present)."""
    import dataclasses

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from .data.records import load_cache
    from .training import TrainConfig, train as run_train

    cfg = TrainConfig.paper() if recipe == "paper" else TrainConfig() if recipe == "cpu" else None
    if cfg is None:
        fail(f"unknown recipe {recipe!r} (cpu, paper)")
    overrides = dict(cfg.model_overrides)
    if side_info is not None:
        overrides["side_info"] = side_info
    if att_sigmoid is not None:
        overrides["att_sigmoid"] = att_sigmoid
    changes = {"model_overrides": tuple(sorted(overrides.items())), "seed": seed, "threads": threads}
    if recipe_id:
        changes["recipe"] = recipe_id
    if iterations is not None:
        changes["iterations"] = iterations
    if label_rule is not None:
        changes["label_rule"] = label_rule
    if validate_every is not None:
        changes["validate_every"] = validate_every
    if essential_start is not None:
        changes["essential_start"] = essential_start
    if lr_decay_at is not None:
        changes["lr_decay_at"] = lr_decay_at
    cfg = dataclasses.replace(cfg, **changes)
    try:
        per_folder = [load_cache(d) for d in data]
        records = [r for recs in per_folder for r in recs]
        val_syn = load_cache(val_data, 300) if val_data else []
    except (FileNotFoundError, ValueError, OSError) as e:
        fail(str(e))
    if mix not in ("proportional", "equal"):
        fail(f"unknown --mix {mix!r} (proportional, equal)")
    weights = None
    if mix == "equal" and len(per_folder) > 1:
        import numpy as np

        weights = np.concatenate([np.full(len(r), 1.0 / (len(r) * len(per_folder))) for r in per_folder])
        weights /= weights.sum()
    err.print(f"training on {len(records)} pairs from {', '.join(map(str, data))}; recipe {cfg.recipe}; mix {mix}")
    val_real = {}
    if val_pairs:
        from .data.realpairs import FeatureCache, read_pairs_jsonl, record_from_gt_pair

        cache = FeatureCache(feature_cache)
        for vp in val_pairs:
            try:
                gt = read_pairs_jsonl(vp)
            except ValueError as e:
                fail(str(e))
            step = max(1, len(gt) // val_max_pairs)
            val_real[vp.parent.name] = [record_from_gt_pair(p, cache) for p in gt[::step][:val_max_pairs]]
            err.print(f"validation set {vp.parent.name}: {len(val_real[vp.parent.name])} pairs")

    from .training import validation_metrics

    def validate(model):
        return validation_metrics(model, val_syn, val_real)

    with Progress(TextColumn("[bold]train"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("loss {task.fields[loss]:.3f}"), TimeElapsedColumn(), TimeRemainingColumn(),
                  console=err) as prog:
        task = prog.add_task("train", total=cfg.iterations, loss=float("nan"))

        def on_step(it, stats):
            prog.update(task, completed=it, loss=stats["loss"])

        best = run_train(cfg, records, out, validate=validate, progress=on_step, init=init, sample_weights=weights,
                         data_note=", ".join(str(Path(d).name) for d in data) + f" (mix {mix})")
    err.print(f"best checkpoint: {best}")


def main():  # console-script entry point
    app()


from . import cli_match  # noqa: E402,F401  (registers match, batch)
from . import cli_eval  # noqa: E402,F401  (registers eval)

