"""``llha eval``: the paper's metrics for llha and classical baselines, one run, same matches."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from .cli import app, err, fail
from .outputs import atomic_write


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda f: f.write(text.encode()))

METRIC_COLUMNS = ("AUC@5", "AUC@10", "AUC@20", "mAP@5", "mAP@10", "mAP@20", "median_rot_deg", "median_trans_deg",
                  "failure_rate", "estimator_ms")


def load_eval_set(path: Path, cache, max_pairs: Optional[int]):
    """Records of a ``pairs.jsonl`` (SIFT + NN computed, features cached) or of a
    dataset folder built by ``llha data build``."""
    from .data.realpairs import read_pairs_jsonl, record_from_gt_pair
    from .data.records import load_cache

    if path.is_dir():
        return load_cache(path, max_pairs)
    pairs = read_pairs_jsonl(path)
    if max_pairs:
        step = max(1, len(pairs) // max_pairs)
        pairs = pairs[::step][:max_pairs]
    return [record_from_gt_pair(p, cache) for p in pairs]


def set_name(path: Path) -> str:
    return path.name if path.is_dir() else path.parent.name if path.name == "pairs.jsonl" else path.stem


def mean_over_sets(results: dict[str, dict]) -> dict:
    """Mean of every metric over the evaluated sets (each set weighs the same)."""
    out: dict = {}
    methods = {m for r in results.values() for m in r}
    for m in sorted(methods):
        rows = [r[m] for r in results.values() if m in r]
        keys = {k for row in rows for k in row}
        out[m] = {k: float(np.mean([row[k] for row in rows if k in row])) for k in keys}
    return out


def markdown_table(results: dict[str, dict], methods: list[str], metric: str = "AUC@10") -> str:
    sets = list(results)
    lines = ["| method | " + " | ".join(sets) + " |", "|---" * (len(sets) + 1) + "|"]
    for m in methods:
        cells = [f"{results[s][m][metric]:.1f}" if m in results[s] else "-" for s in sets]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_plot(path: Path, errors: dict[str, dict[str, np.ndarray]]) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        fail("--plot needs matplotlib: pip install 'llha[plot]'")
    sets = list(errors)
    fig, axes = plt.subplots(1, len(sets), figsize=(5 * len(sets), 4), squeeze=False)
    for ax, s in zip(axes[0], sets):
        for m, e in errors[s].items():
            e = np.sort(e)
            ax.plot(np.r_[0, e], np.r_[0, np.arange(1, len(e) + 1) / len(e)] * 100, label=m)
        ax.set_xlim(0, 20)
        ax.set_ylim(0, 100)
        ax.set_title(s)
        ax.set_xlabel("pose error (deg)")
        ax.set_ylabel("pairs (%)")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    atomic_write(path, lambda f: f.write(buf.getvalue()))


@app.command("eval")
def evaluate(
    sets: list[Path] = typer.Argument(..., help="pairs.jsonl files with ground truth, or dataset folders."),
    weights: Optional[Path] = typer.Option(None, help="Checkpoint (default: the bundled one)."),
    methods: str = typer.Option("all", help="Comma-separated methods, or 'all'. See `llha eval --help`."),
    max_pairs: Optional[int] = typer.Option(None, help="At most this many pairs per set (evenly spaced)."),
    feature_cache: Optional[Path] = typer.Option(None, help="Folder caching SIFT features per image."),
    max_keypoints: int = typer.Option(2000),
    as_json: bool = typer.Option(False, "--json", help="Print the results as JSON to stdout."),
    out: Optional[Path] = typer.Option(None, help="Write the JSON results here."),
    markdown: Optional[Path] = typer.Option(None, help="Write a Markdown table (AUC@10 and all metrics)."),
    plot: Optional[Path] = typer.Option(None, help="PNG of cumulative pose-error curves (needs matplotlib)."),
    per_pair: Optional[Path] = typer.Option(None, help="JSONL with every pair's errors per method."),
):
    """Evaluate llha (with and without robust post-processing) and classical baselines.

    Methods: llha (weighted eight-point, no RANSAC), llha+irls (no RANSAC, IRLS on the
    network weights), llha+refine (no RANSAC: IRLS, then PoseLib's robust non-linear
    refinement on logit>0), llha+ransac (spec: logit>=0, OpenCV RANSAC 1e-3),
    llha+magsac, llha+poselib (logit>0, PROSAC ordered by logit, 1 px), opencv-ransac
    (raw NN, 1e-3, the paper's baseline), opencv-magsac and poselib (ratio test 0.8, 1 px)."""
    from rich.console import Console
    from rich.progress import Progress
    from rich.table import Table

    from .checkpoint import CheckpointError, default_weights_path, file_sha256, load_model
    from .data.realpairs import FeatureCache
    from .evaluation import ALL_METHODS, available_methods, evaluate_records

    chosen = list(ALL_METHODS) if methods == "all" else [m.strip() for m in methods.split(",") if m.strip()]
    unknown = [m for m in chosen if m not in ALL_METHODS]
    if unknown:
        fail(f"unknown method(s) {', '.join(unknown)} (choose from {', '.join(ALL_METHODS)})")
    dropped = [m for m in chosen if m not in available_methods(chosen)]
    if dropped:
        err.print(f"[yellow]warning:[/] skipping {', '.join(dropped)}: poselib not installed (pip install 'llha[poselib]')")
        chosen = available_methods(chosen)
    for s in sets:
        if not s.exists():
            fail(f"{s}: not found")
    for p in (out, markdown, plot, per_pair):
        if p is not None and not p.parent.exists():
            fail(f"{p}: output directory {p.parent} does not exist")
    model = None
    wpath = weights or default_weights_path()
    if any(m.startswith("llha") for m in chosen):
        try:
            model = load_model(wpath)
        except CheckpointError as e:
            fail(str(e))
    cache = FeatureCache(feature_cache, max_keypoints)
    results: dict[str, dict] = {}
    errors: dict[str, dict[str, np.ndarray]] = {}
    rows: list[dict] = []
    with Progress(console=err, transient=True) as prog:
        for s in sets:
            name = set_name(s)
            try:
                task = prog.add_task(f"{name}: features", total=None)
                recs = load_eval_set(s, cache, max_pairs)
            except (ValueError, FileNotFoundError, OSError) as e:
                fail(str(e))
            prog.update(task, description=f"{name}: methods", total=len(recs), completed=0)
            pp: list = []
            r = evaluate_records(model, recs, chosen, progress=lambda k: prog.advance(task, k), per_pair=pp)
            sift = [x.meta.get("sift_s", math.nan) for x in recs]
            r["_timing"] = {**r.get("_timing", {}),
                            "sift_ms_per_pair": 1000 * float(np.nanmean(sift)) if np.isfinite(sift).any() else None,
                            "matching_ms": 1000 * float(np.mean([x.meta.get("match_s", 0.0) for x in recs]))}
            results[name] = r
            errors[name] = {}
            for m in chosen:
                e = [max(q["rot_err"], q["trans_err"]) for q in pp if q["method"] == m]
                if e:
                    errors[name][m] = np.array(e)
            for q in pp:
                rows.append({"set": name, **q})
            prog.remove_task(task)
    summary = {"sets": results, "mean": mean_over_sets({k: {m: v for m, v in r.items() if not m.startswith("_")}
                                                        for k, r in results.items()}),
               "methods": chosen, "weights": str(wpath) if model else None,
               "weights_sha256": file_sha256(wpath) if model else None, "max_keypoints": max_keypoints}
    con = Console(stderr=as_json)
    if not con.is_terminal:
        con.width = 160  # logs and pipes: no terminal width to fit, keep every column readable
    for name, r in list(results.items()) + [("mean over sets", summary["mean"])]:
        t = Table(title=name, title_justify="left")
        t.add_column("method", no_wrap=True)
        for c in METRIC_COLUMNS:
            t.add_column(c.replace("_deg", "°").replace("median_", "med "), justify="right")
        for m in chosen:
            if m in r:
                t.add_row(m, *[f"{r[m].get(c, float('nan')):.1f}" for c in METRIC_COLUMNS])
        con.print(t)
        if "_prf" in r:
            prf = r["_prf"]
            con.print(f"llha P / R / F (1e-4 label): {prf['P']:.1f} / {prf['R']:.1f} / {prf['F']:.1f};"
                      f" network {r['_timing']['network_ms']:.1f} ms/pair")
    text = json.dumps(summary, indent=1, default=float)
    if as_json:
        print(text)
    if out:
        atomic_write_text(out, text)
    if markdown:
        md = ["AUC@10 (%) per set:", "", markdown_table({**results, "mean": summary["mean"]}, chosen), ""]
        for name, r in list(results.items()) + [("mean", summary["mean"])]:
            md += [f"**{name}**", "", "| method | " + " | ".join(METRIC_COLUMNS) + " |",
                   "|---" * (len(METRIC_COLUMNS) + 1) + "|"]
            md += [f"| {m} | " + " | ".join(f"{r[m].get(c, float('nan')):.1f}" for c in METRIC_COLUMNS) + " |"
                   for m in chosen if m in r]
            if "_prf" in r:
                md += ["", f"P / R / F: {r['_prf']['P']:.1f} / {r['_prf']['R']:.1f} / {r['_prf']['F']:.1f}"]
            md.append("")
        atomic_write_text(markdown, "\n".join(md))
    if per_pair:
        atomic_write_text(per_pair, "".join(json.dumps(r, default=float) + "\n" for r in rows))
    if plot:
        write_plot(plot, errors)
