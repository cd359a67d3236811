"""``llha eval``: the paper's metrics for llha and classical baselines, one run, same matches."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from ..defaults import DEFAULT_MAX_KEYPOINTS, MAX_KEYPOINTS
from .common import check_at_least, check_folder_option, check_output_files, check_weights_file, err, fail, warn


def _print_tables(results: dict, mean: dict, methods: list[str], to_stderr: bool) -> None:
    from rich.console import Console
    from rich.table import Table

    from ..evaluation.report import METRIC_COLUMNS

    con = Console(stderr=to_stderr)
    if not con.is_terminal:
        con.width = 160  # logs and pipes: no terminal width to fit, keep every column readable
    for name, r in list(results.items()) + [("mean over sets", mean)]:
        t = Table(title=name, title_justify="left")
        t.add_column("method", no_wrap=True)
        for c in METRIC_COLUMNS:
            t.add_column(c.replace("_deg", "°").replace("median_", "med "), justify="right")
        for m in methods:
            if m in r:
                t.add_row(m, *[f"{r[m].get(c, float('nan')):.1f}" for c in METRIC_COLUMNS])
        con.print(t)
        if "_prf" in r:
            prf = r["_prf"]
            con.print(
                f"llha P / R / F (1e-4 label): {prf['P']:.1f} / {prf['R']:.1f} / {prf['F']:.1f};"
                f" network {r['_timing']['network_ms']:.1f} ms/pair"
            )


def evaluate(
    sets: list[Path] = typer.Argument(..., help="pairs.jsonl files with ground truth, or dataset folders."),
    weights: Optional[Path] = typer.Option(None, help="Checkpoint (default: the bundled one)."),
    methods: str = typer.Option("all", help="Comma-separated methods, or 'all'. See `llha eval --help`."),
    max_pairs: Optional[int] = typer.Option(None, help="At most this many pairs per set (evenly spaced)."),
    feature_cache: Optional[Path] = typer.Option(None, help="Folder caching SIFT features per image."),
    max_keypoints: int = typer.Option(DEFAULT_MAX_KEYPOINTS),
    as_json: bool = typer.Option(False, "--json", help="Print the results as JSON to stdout."),
    out: Optional[Path] = typer.Option(None, help="Write the JSON results here."),
    markdown: Optional[Path] = typer.Option(None, help="Write a Markdown table (AUC@10 and all metrics)."),
    plot: Optional[Path] = typer.Option(None, help="PNG of cumulative pose-error curves (needs matplotlib)."),
    per_pair: Optional[Path] = typer.Option(None, help="JSONL with every pair's errors per method."),
):
    """Evaluate llha (with and without robust post-processing) and classical baselines.

    Methods: llha's modes, each exactly what `llha match --robust MODE` runs (the same
    pose policy): llha:auto (the default), llha:none (no RANSAC), llha:network (the
    paper's network E), llha:magsac, llha:ransac; then spec:ransac (the spec's "with
    RANSAC": logit>=0, OpenCV RANSAC 1e-3), opencv-ransac (raw NN, 1e-3, the paper's
    baseline), opencv-magsac and poselib (ratio test 0.8, 1 px)."""
    from ..atomic import atomic_write_text
    from ..evaluation.methods import ALL_METHODS, available_methods, needs_network

    chosen = list(ALL_METHODS) if methods == "all" else [m.strip() for m in methods.split(",") if m.strip()]
    unknown = [m for m in chosen if m not in ALL_METHODS]
    if unknown or not chosen:
        fail(f"unknown method(s) {', '.join(unknown) or '(none given)'} (choose from {', '.join(ALL_METHODS)})")
    check_at_least("--max-pairs", max_pairs, 1)
    check_at_least("--max-keypoints", max_keypoints, 8, MAX_KEYPOINTS)
    dropped = [m for m in chosen if m not in available_methods(chosen)]
    if dropped:
        warn(f"skipping {', '.join(dropped)}: poselib not installed (pip install poselib)")
        chosen = available_methods(chosen)
    for s in sets:
        if not s.exists():
            fail(f"{s}: not found")
    check_output_files(out, markdown, plot, per_pair)
    check_folder_option("--feature-cache", feature_cache)
    check_weights_file(weights)
    if plot is not None:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            fail("--plot needs matplotlib: pip install 'llha[plot]'")

    from rich.progress import Progress

    from ..checkpoint import CheckpointError, default_weights_path, file_sha256, load_network
    from ..evaluation.report import (
        eval_set_pairs,
        evaluate_set,
        load_eval_set,
        markdown_report,
        mean_over_sets,
        set_name,
        write_plot,
    )
    from ..feature_cache import FeatureCache

    checked = {}  # every pairs file read and checked before hours of evaluation: a bad line in the last set fails now
    for s in sets:
        if not s.is_dir():
            try:
                checked[s] = eval_set_pairs(s, max_pairs)
            except (ValueError, OSError) as e:
                fail(str(e))
    model = None
    wpath = weights or default_weights_path()
    if any(needs_network(m) for m in chosen):
        try:
            model = load_network(wpath)  # the numpy forward users run on the CPU
        except CheckpointError as e:
            fail(str(e))
    cache = FeatureCache(feature_cache, max_keypoints)
    results: dict[str, dict] = {}
    errors: dict[str, dict] = {}
    rows: list[dict] = []
    problem = None
    console = err()
    # a transient display only on a terminal: elsewhere (a log, a pipe) it leaves a blank line behind
    with Progress(console=console, transient=True, disable=not console.is_terminal) as prog:
        for s in sets:
            name = set_name(s)
            task = prog.add_task(f"{name}: features", total=None)
            try:
                recs = load_eval_set(s, cache, max_pairs, checked.get(s))
            except (ValueError, OSError) as e:  # reported once the progress display is gone
                problem = str(e)
                break
            prog.update(task, description=f"{name}: methods", total=len(recs), completed=0)
            r = evaluate_set(model, recs, chosen, progress=lambda k, task=task: prog.advance(task, k))
            results[name], errors[name] = r["metrics"], r["errors"]
            rows += [{"set": name, **q} for q in r["per_pair"]]
            prog.remove_task(task)
    if problem is not None:
        fail(problem)
    mean = mean_over_sets(results)
    summary = {
        "sets": results,
        "mean": mean,
        "methods": chosen,
        "weights": str(wpath) if model else None,
        "weights_sha256": file_sha256(wpath) if model else None,
        "max_keypoints": max_keypoints,
    }
    _print_tables(results, mean, chosen, to_stderr=as_json)
    text = json.dumps(summary, indent=1, default=float)
    if as_json:
        print(text)
    try:
        if out:
            atomic_write_text(out, text)
        if markdown:
            atomic_write_text(markdown, markdown_report(results, mean, chosen))
        if per_pair:
            atomic_write_text(per_pair, "".join(json.dumps(r, default=float) + "\n" for r in rows))
        if plot:
            write_plot(plot, errors)
    except OSError as e:  # the disk filled up meanwhile: the files written so far are whole
        fail(str(e))
