"""Accuracy against time per pair at several SIFT keypoint budgets: llha (the user path,
``Matcher.match_features`` with GT K) and the best classical pipeline (PoseLib on
ratio-test matches, SIFT or RootSIFT descriptors), on the same images in one process.

    python benchmarks/bench_frontier.py [--per-set 40] [--budgets 2000 4000 8000] [--plot FILE.png]

Pairs: evenly spaced from each development set of ``../shared/data/realpairs``. Time per
pair: llha's stage timings (load, SIFT, matching, network, pose); the classical pipeline's
SIFT + OpenCV brute-force kNN + ratio test + PoseLib on the same decoded images. AUC@10 of
the pose error, RANSAC seed 0 (the default) everywhere.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import cv2
import numpy as np

from llha_cli import Matcher
from llha_cli.data.realpairs import read_pairs_jsonl
from llha_cli.errors import LlhaError
from llha_cli.evaluation.metrics import pose_auc, pose_summary
from llha_cli.extraction import extract_pair
from llha_cli.features import RATIO_TEST_THRESHOLD, detect_sift, root_sift
from llha_cli.geometry import normalize_keypoints, rotation_error_deg, translation_error_deg
from llha_cli.images import load_image
from llha_cli.robust import estimate_pose

SETS = ("kitti", "middlebury_mview", "scannet_samples", "sevenscenes_kitchen", "lund_door")
ROOT = Path(__file__).resolve().parents[2] / "shared" / "data" / "realpairs"
FAIL = (180.0, 90.0)


def evenly_spaced(pairs: list, per_set: int) -> list:
    """At most ``per_set`` of a set's pairs, evenly spaced (the selection every benchmark here uses)."""
    idx = np.linspace(0, len(pairs) - 1, min(per_set, len(pairs))).round().astype(int)
    return [pairs[i] for i in idx]


def development_sets(sets: list[str], max_pairs: int | None = None):
    """``(name, pairs)`` of each of ``sets`` found under :data:`ROOT`, at most ``max_pairs`` of a
    set (:func:`evenly_spaced`); the sets not found are left out."""
    for name in sets:
        path = ROOT / name / "pairs.jsonl"
        if path.is_file():
            pairs = read_pairs_jsonl(path)
            yield name, evenly_spaced(pairs, max_pairs) if max_pairs else pairs


def seed_mean_auc(errors: dict[str, dict[int, list[float]]]) -> dict[str, float]:
    """Per variant, the mean over RANSAC seeds of AUC@10 (%) of its pose errors (deg)."""
    return {n: float(np.mean([100 * pose_auc(np.array(v), 10) for v in d.values()])) for n, d in errors.items()}


def print_variant_table(table: dict[str, dict[str, float]]) -> None:
    """A markdown table of ``table[set][variant]`` AUC@10, the variants as rows, and the mean over sets."""
    sets = list(table)
    print("\n| variant | " + " | ".join(sets) + " | mean |")
    print("|---|" + "---|" * (len(sets) + 1))
    for n in table[sets[0]]:
        vals = [table[s][n] for s in sets]
        print(f"| {n} | " + " | ".join(f"{v:.1f}" for v in vals) + f" | {np.mean(vals):.1f} |")


def classical(pair, budget: int, rootsift: bool, seed: int):
    """PoseLib on ratio-test matches: (pose error, seconds)."""
    t0 = time.perf_counter()
    f1, f2 = (detect_sift(load_image(p).gray, budget) for p in (pair.image1, pair.image2))
    d1, d2 = (root_sift(f.descriptors) if rootsift else f.descriptors for f in (f1, f2))
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < RATIO_TEST_THRESHOLD * m[1].distance]
    est = None
    if len(good) >= 5:
        i1 = np.array([m.queryIdx for m in good])
        i2 = np.array([m.trainIdx for m in good])
        corr = np.c_[normalize_keypoints(f1.keypoints[i1], pair.K1), normalize_keypoints(f2.keypoints[i2], pair.K2)]
        est = estimate_pose("poselib", corr, pair.K1, pair.K2, 1.0, seed)
    dt = time.perf_counter() - t0
    err = FAIL if est is None else (rotation_error_deg(est.R, pair.R), translation_error_deg(est.t, pair.t))
    return err, dt


def llha(matcher: Matcher, pair, rootsift: bool = False):
    """``llha match``'s path (both images extracted on two threads): (pose error, seconds).
    ``rootsift``: the nearest neighbours (and the network's ratio scores) from RootSIFT."""
    t0 = time.perf_counter()
    try:
        f1, f2 = extract_pair(pair.image1, pair.image2, max_keypoints=matcher.max_keypoints, keep_image=False)
        if rootsift:
            f1, f2 = (dataclasses.replace(f, descriptors=root_sift(f.descriptors)) for f in (f1, f2))
        r = matcher.match_features(f1, f2, pair.K1, pair.K2)
    except LlhaError:
        return FAIL, time.perf_counter() - t0
    return (rotation_error_deg(r.R, pair.R), translation_error_deg(r.t, pair.t)), time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-set", type=int, default=40)
    ap.add_argument("--budgets", type=int, nargs="+", default=[2000, 4000, 8000])
    ap.add_argument("--weights", type=Path, default=None, help="llha's checkpoint (default: the bundled one)")
    ap.add_argument("--llha-rootsift", action="store_true", help="also llha on RootSIFT nearest neighbours")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--plot", type=Path, help="PNG of AUC@10 against time per pair (needs matplotlib)")
    args = ap.parse_args()
    sets = {s: read_pairs_jsonl(ROOT / s / "pairs.jsonl") for s in SETS if (ROOT / s / "pairs.jsonl").is_file()}
    if not sets:
        raise SystemExit(f"no development sets under {ROOT}")
    rows = []
    for budget in args.budgets:
        base = Matcher(max_keypoints=budget, weights=args.weights)
        # each method: pair -> (pose error, seconds); seed 0 for every estimator, what a user gets by default
        methods = {"llha (default)": lambda p, m=base: llha(m, p)}
        if args.llha_rootsift:
            methods["llha, RootSIFT nearest neighbours"] = lambda p, m=base: llha(m, p, rootsift=True)
        methods["PoseLib, ratio test, SIFT"] = lambda p, b=budget: classical(p, b, False, 0)
        methods["PoseLib, ratio test, RootSIFT"] = lambda p, b=budget: classical(p, b, True, 0)
        for name, run in methods.items():
            per_set, times = {}, []
            for set_name, pairs in sets.items():
                errs = []
                for pair in evenly_spaced(pairs, args.per_set):
                    e, dt = run(pair)
                    errs.append(e)
                    times.append(dt)
                e = np.array(errs)
                per_set[set_name] = pose_summary(e[:, 0], e[:, 1])["AUC@10"]
            row = {
                "budget": budget,
                "method": name,
                "auc10": per_set,
                "mean": float(np.mean(list(per_set.values()))),
                "seconds_per_pair": float(np.nanmedian(times)),
            }
            rows.append(row)
            print(
                f"{budget:5d} {name:32s} mean {row['mean']:.1f}  median {1000 * row['seconds_per_pair']:.0f} ms "
                + " ".join(f"{s} {v:.1f}" for s, v in per_set.items()),
                flush=True,
            )
    names = list(sets)
    print(f"\nAUC@10 (%), {args.per_set} pairs per set, median time per pair\n")
    print("| keypoints | method | " + " | ".join(names) + " | mean | ms per pair |")
    print("|---|---|" + "---|" * (len(names) + 2))
    for r in rows:
        print(
            f"| {r['budget']} | {r['method']} | "
            + " | ".join(f"{r['auc10'][s]:.1f}" for s in names)
            + f" | {r['mean']:.1f} | {1000 * r['seconds_per_pair']:.0f} |"
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
        for name in dict.fromkeys(r["method"] for r in rows):
            rs = [r for r in rows if r["method"] == name]
            ax.plot([1000 * r["seconds_per_pair"] for r in rs], [r["mean"] for r in rs], "o-", label=name)
            for r in rs:
                ax.annotate(
                    str(r["budget"]),
                    (1000 * r["seconds_per_pair"], r["mean"]),
                    fontsize=7,
                    textcoords="offset points",
                    xytext=(4, -8),
                )
        ax.set_xlabel("median time per pair, ms (2 CPU cores)")
        ax.set_ylabel("mean AUC@10 over the sets, %")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(args.plot)


if __name__ == "__main__":
    main()
