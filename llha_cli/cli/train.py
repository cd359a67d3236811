"""``llha train``: a thin layer over :func:`llha_cli.training.train`."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import typer

from ..defaults import (
    CANDIDATE_RULES,
    DEFAULT_MAX_KEYPOINTS,
    DESCRIPTOR_KINDS,
    MAX_KEYPOINTS,
    MIN_MATCHES,
    PROFILE_NAMES,
)
from .common import check_at_least, check_folder_option, err, fail, progress_bar


def train(
    data: list[Path] = typer.Option(..., "--data", help="Dataset folder(s) built by `llha data build`."),
    out: Path = typer.Option(..., "--out", help="Run folder: checkpoints, log, resumable state."),
    val_data: Optional[Path] = typer.Option(None, help="Held-out generated dataset for validation."),
    val_pairs: list[Path] = typer.Option([], "--val-pairs", help="pairs.jsonl with GT for real-data validation."),
    val_max_pairs: int = typer.Option(60, help="At most this many pairs per validation file."),
    recipe: str = typer.Option("cpu", help="cpu (2-core recipe) or paper (the paper's hyper-parameters)."),
    recipe_id: Optional[str] = typer.Option(None, help="Name stored as the checkpoint's recipe id."),
    profile: Optional[str] = typer.Option(
        None, help=f"Network size: {', '.join(PROFILE_NAMES)} (default: the recipe's)."
    ),
    teacher: Optional[Path] = typer.Option(
        None, help="Checkpoint whose scores the network also learns (distillation; needs --distill-weight)."
    ),
    distill_weight: Optional[float] = typer.Option(None, help="Weight of the loss against --teacher's scores."),
    iterations: Optional[int] = typer.Option(None),
    batch_size: Optional[int] = typer.Option(None, help="Pairs per training step (default: the recipe's, cpu 16)."),
    max_matches: Optional[int] = typer.Option(
        None, help="Matches per training pair (a batch is subsampled to the smallest pair, at most this many)."
    ),
    candidates: str = typer.Option(
        "all",
        help=f"Which nearest-neighbour matches of a pair the network sees, in training and validation:"
        f" {', '.join(CANDIDATE_RULES)} (as `llha match --candidates`).",
    ),
    side_info: Optional[str] = typer.Option(
        None,
        help="Override: none, ratio, ratio+mutual, ratio+mutual+frame, ratio+mutual+frame+prior (a checkpoint "
        "with fewer side channels as --init is grown: the new ones start at zero weights).",
    ),
    stages: Optional[int] = typer.Option(
        None,
        help="Override the number of stages. With --init from a checkpoint with fewer, the added stages"
        " start so the network computes exactly what the checkpoint does (llha_cli/training/grow.py).",
    ),
    att_sigmoid: Optional[bool] = typer.Option(None, help="Override the HA sigmoid decision."),
    label_rule: Optional[str] = typer.Option(None, help="Override: spec, pixel, both."),
    label_threshold_px: Optional[float] = typer.Option(
        None, help="Sampson distance (pixels) below which the pixel rule labels a match an inlier (default 3)."
    ),
    validate_every: Optional[int] = typer.Option(None),
    essential_start: Optional[int] = typer.Option(None, help="Iteration at which the essential loss starts."),
    essential_weight: Optional[float] = typer.Option(None, help="Weight of the essential loss (alpha)."),
    rank_weight: Optional[float] = typer.Option(
        None, help="Weight of the listwise loss on the top of the ranking (0: the spec's losses only)."
    ),
    precision_weight: Optional[float] = typer.Option(
        None, help="Weight of the loss on the precision of the kept set, logit > 0 (0: off)."
    ),
    prior_swap: Optional[float] = typer.Option(
        None,
        help="Fraction of pairs trained with the false matches' prior pose (data from `llha data prior "
        "--false-prior`; side_info ...+prior).",
    ),
    rotate_in_plane: Optional[bool] = typer.Option(
        None, help="Augment by rolling both cameras by random angles (default: the recipe's; cpu on, paper off)."
    ),
    lr: Optional[float] = typer.Option(None, help="Adam learning rate."),
    lr_decay_at: Optional[float] = typer.Option(
        None, help="Fraction of the iterations after which lr drops 10x (1 = never)."
    ),
    seed: int = typer.Option(0),
    threads: int = typer.Option(2, help="Torch CPU threads (1 when the machine is shared)."),
    init: Optional[Path] = typer.Option(None, help="Start from this checkpoint's weights (fine-tuning)."),
    mix: str = typer.Option(
        "proportional", help="proportional: every pair equally likely; equal: every --data folder equally likely."
    ),
    hard_pair_power: float = typer.Option(
        0.0,
        help="Draw a pair with inlier fraction f (at the training labels) max(f, 0.01)^-POWER times as often (0: off).",
    ),
    feature_cache: Optional[Path] = typer.Option(None, help="Folder to cache SIFT features of validation images."),
    val_max_keypoints: int = typer.Option(
        DEFAULT_MAX_KEYPOINTS, help="SIFT keypoints per validation image (validate at the N the model will run)."
    ),
    val_descriptors: str = typer.Option(
        "sift", help="Validation nearest neighbours on sift or rootsift (as the --data was built)."
    ),
):
    """Train LLHA-Net (resumes from OUT/state.safetensors when present)."""
    check_at_least("--val-max-pairs", val_max_pairs, 1)
    check_folder_option("--feature-cache", feature_cache)
    check_folder_option("--out", out)
    check_at_least("--val-max-keypoints", val_max_keypoints, 8, MAX_KEYPOINTS)
    if val_descriptors not in DESCRIPTOR_KINDS:
        fail(f"--val-descriptors {val_descriptors!r}: choose from {', '.join(DESCRIPTOR_KINDS)}")
    if not math.isfinite(hard_pair_power) or hard_pair_power < 0:
        fail(f"--hard-pair-power {hard_pair_power}: must be >= 0")
    if mix not in ("proportional", "equal"):
        fail(f"unknown --mix {mix!r} (proportional, equal)")
    for p in [*data, *([val_data] if val_data else []), *val_pairs]:
        if not p.exists():
            fail(f"{p}: not found")
    if init is not None and not init.is_file():
        fail(f"--init {init}: weights file not found")
    if teacher is not None and not teacher.is_file():
        fail(f"--teacher {teacher}: weights file not found")
    if (teacher is None) != (distill_weight is None):
        fail("--teacher and --distill-weight go together")
    if profile is not None and profile not in PROFILE_NAMES:
        fail(f"unknown --profile {profile!r} (choose from {', '.join(PROFILE_NAMES)})")

    from ..training import (
        hard_pair_weights,
        load_validation_pairs,
        mix_weights,
        recipe_config,
        restrict_to_candidates,
        validation_metrics,
    )
    from ..training import train as run_train

    try:
        cfg = recipe_config(
            recipe,
            recipe=recipe_id,
            iterations=iterations,
            batch_size=batch_size,
            side_info=side_info,
            stages=stages,
            att_sigmoid=att_sigmoid,
            label_rule=label_rule,
            pixel_threshold=label_threshold_px,
            validate_every=validate_every,
            essential_start=essential_start,
            essential_weight=essential_weight,
            rank_weight=rank_weight,
            distill_weight=distill_weight,
            precision_weight=precision_weight,
            prior_swap=prior_swap,
            rotate_in_plane=rotate_in_plane,
            profile=profile,
            lr=lr,
            lr_decay_at=lr_decay_at,
            seed=seed,
            threads=threads,
            max_matches=max_matches,
            candidates=candidates,
        )
    except ValueError as e:
        fail(str(e))
    if init is not None:  # before the data loads: a checkpoint that cannot start this model fails at once
        from ..checkpoint import load_state
        from ..training.grow import growth_problem

        try:
            problem = growth_problem(load_state(init)[1], cfg.model_config())
        except ValueError as e:  # not a checkpoint
            fail(f"--init {init}: {e}")
        if problem:
            fail(f"--init {init}: cannot start from it: {problem}")
    from ..data.records import load_cache, side_channels_problem
    from ..feature_cache import FeatureCache

    try:
        per_folder = [load_cache(d) for d in data]
        val_syn = [r.candidates(cfg.candidates) for r in load_cache(val_data, 300)] if val_data else []
        val_cache = FeatureCache(feature_cache, val_max_keypoints, val_descriptors)
        val_real = load_validation_pairs(
            val_pairs,
            val_max_pairs,
            val_cache,
            log=lambda line: err().print(line, highlight=False),
            candidates=cfg.candidates,
            prior=cfg.model_config().reads_prior,
        )
    except (FileNotFoundError, ValueError, OSError) as e:
        fail(str(e))
    side_channels = cfg.side_columns()
    for folder, recs in zip(data, per_folder):
        if problem := side_channels_problem(recs, side_channels):
            fail(f"{folder}: {problem}")
    records = [r for recs in per_folder for r in recs]
    weights = mix_weights([len(r) for r in per_folder], mix)
    del per_folder
    if cfg.candidates != "all":  # here, so the full records are freed before training
        n_all = len(records)
        try:
            records, weights = restrict_to_candidates(records, cfg.candidates, weights)
        except ValueError as e:
            fail(str(e))
        if len(records) < n_all:
            err().print(
                f"{n_all - len(records)} pairs left out: fewer than {MIN_MATCHES} candidate matches", highlight=False
            )
    if hard_pair_power > 0:
        fractions = [r.labels(cfg.label_rule, cfg.pixel_threshold).mean() if len(r) else 0.0 for r in records]
        weights = hard_pair_weights(fractions, hard_pair_power, weights)
    err().print(
        f"training on {len(records)} pairs from {', '.join(map(str, data))}; recipe {cfg.recipe}; mix {mix}",
        highlight=False,
    )
    from rich.progress import TextColumn  # here: every other command starts without rich.progress

    with progress_bar("train", TextColumn("loss {task.fields[loss]:.3f}")) as prog:
        task = prog.add_task("train", total=cfg.iterations, loss=float("nan"))
        try:
            best = run_train(
                cfg,
                records,
                out,
                validate=lambda model: validation_metrics(model, val_syn, val_real),
                progress=lambda it, stats: prog.update(task, completed=it, loss=stats["loss"]),
                init=init,
                teacher=teacher,
                sample_weights=weights,
                data_note=", ".join(str(Path(d).name) for d in data)
                + f" (mix {mix}"
                + (f", hard-pair power {hard_pair_power:g})" if hard_pair_power > 0 else ")")
                + ("" if val_descriptors == "sift" else f"; validated on {val_descriptors} nearest neighbours"),
            )
        except ValueError as e:  # e.g. --init with another model config
            fail(str(e))
    err().print(f"best checkpoint: {best}", highlight=False)
