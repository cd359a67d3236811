"""Evaluation sets in, tables and plots out: what ``llha eval`` prints and writes."""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from ..atomic import atomic_write_bytes

METRIC_COLUMNS = (
    "AUC@5",
    "AUC@10",
    "AUC@20",
    "mAP@5",
    "mAP@10",
    "mAP@20",
    "median_rot_deg",
    "median_trans_deg",
    "failure_rate",
    "estimator_ms",
)


def eval_set_pairs(path: Path, max_pairs: int | None) -> list:
    """The ground-truth pairs of a ``pairs.jsonl`` that an evaluation uses: at most
    ``max_pairs``, evenly spaced; raises ``ValueError`` naming the file and line of a bad
    line or of a used pair whose image is missing (cheap: no image is read)."""
    from ..data.realpairs import read_pairs_jsonl

    pairs = read_pairs_jsonl(path)
    if max_pairs:
        step = max(1, len(pairs) // max_pairs)
        pairs = pairs[::step][:max_pairs]
    missing = next((m for m in (p.missing_image() for p in pairs) if m), None)
    if missing:
        raise ValueError(missing)
    return pairs


def load_eval_set(path: Path, cache, max_pairs: int | None, pairs: list | None = None):
    """Records of a ``pairs.jsonl`` (:func:`eval_set_pairs`, or ``pairs`` when the caller has
    them already; SIFT + NN computed, features cached in ``cache``, a
    :class:`~llha_cli.data.realpairs.FeatureCache`) or of a dataset folder built by ``llha data
    build``; at most ``max_pairs``, evenly spaced."""
    from ..data.realpairs import record_from_gt_pair
    from ..data.records import load_cache

    if path.is_dir():
        return load_cache(path, max_pairs)
    return [record_from_gt_pair(p, cache) for p in (pairs if pairs is not None else eval_set_pairs(path, max_pairs))]


def set_name(path: Path) -> str:
    """``kitti`` for ``.../kitti/pairs.jsonl``, the folder name for a dataset folder."""
    return path.name if path.is_dir() else path.parent.name if path.name == "pairs.jsonl" else path.stem


def evaluate_set(model, records, methods: Sequence[str], progress: Callable[[int], None] | None = None) -> dict:
    """:func:`~llha_cli.evaluation.methods.evaluate_records` on one set, plus the SIFT and
    matching times its records carry. Returns ``{"metrics", "errors", "per_pair"}``:
    ``errors`` maps method to the pose errors (max of rotation and translation, deg)."""
    from .methods import evaluate_records

    per_pair: list = []
    r = evaluate_records(model, records, methods, progress=progress, per_pair=per_pair)
    sift = [x.meta.get("sift_s", math.nan) for x in records]
    r["_timing"] = {
        **r.get("_timing", {}),
        "sift_ms_per_pair": 1000 * float(np.nanmean(sift)) if np.isfinite(sift).any() else None,
        "matching_ms": 1000 * float(np.mean([x.meta.get("match_s", 0.0) for x in records])),
    }
    errors = {}
    for m in methods:
        e = [max(q["rot_err"], q["trans_err"]) for q in per_pair if q["method"] == m]
        if e:
            errors[m] = np.array(e)
    return {"metrics": r, "errors": errors, "per_pair": per_pair}


def mean_over_sets(results: dict[str, dict]) -> dict:
    """Mean of every metric over the evaluated sets (each set weighs the same); keys
    starting with ``_`` (P / R / F, timings) are left out."""
    out: dict = {}
    methods = {m for r in results.values() for m in r if not m.startswith("_")}
    for m in sorted(methods):
        rows = [r[m] for r in results.values() if m in r]
        keys = {k for row in rows for k in row}
        out[m] = {k: float(np.mean([row[k] for row in rows if k in row])) for k in keys}
    return out


def markdown_table(results: dict[str, dict], methods: list[str], metric: str = "AUC@10") -> str:
    """One row per method, one column per set: ``metric`` with one decimal."""
    sets = list(results)
    lines = ["| method | " + " | ".join(sets) + " |", "|---" * (len(sets) + 1) + "|"]
    for m in methods:
        cells = [f"{results[s][m][metric]:.1f}" if m in results[s] else "-" for s in sets]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown_report(results: dict[str, dict], mean: dict, methods: list[str]) -> str:
    """AUC@10 per set, then every metric per set and for the mean."""
    md = ["AUC@10 (%) per set:", "", markdown_table({**results, "mean": mean}, methods), ""]
    for name, r in list(results.items()) + [("mean", mean)]:
        md += [
            f"**{name}**",
            "",
            "| method | " + " | ".join(METRIC_COLUMNS) + " |",
            "|---" * (len(METRIC_COLUMNS) + 1) + "|",
        ]
        md += [
            f"| {m} | " + " | ".join(f"{r[m].get(c, float('nan')):.1f}" for c in METRIC_COLUMNS) + " |"
            for m in methods
            if m in r
        ]
        if "_prf" in r:
            md += ["", f"P / R / F: {r['_prf']['P']:.1f} / {r['_prf']['R']:.1f} / {r['_prf']['F']:.1f}"]
        md.append("")
    return "\n".join(md)


def write_plot(path: Path, errors: dict[str, dict[str, np.ndarray]]) -> None:
    """PNG of the cumulative pose-error curves, one panel per set. Raises ImportError
    without matplotlib (the ``plot`` extra)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
