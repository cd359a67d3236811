"""Accuracy against time per pair at several SIFT keypoint budgets: llha (the user path,
``Matcher.match_features`` with GT K) and the best classical pipeline (PoseLib on
ratio-test matches, SIFT or RootSIFT descriptors), on the same images in one process.

    python benchmarks/bench_frontier.py [--per-set 40] [--budgets 2000 4000 8000] [--seeds 3] [--json F]
        [--plot FILE.png]
    python benchmarks/bench_frontier.py --from-json F --plot FILE.png   # the plot again, nothing measured

Pairs: evenly spaced from each development set of ``../shared/data/realpairs``. Time per
pair: llha's stage timings (load, SIFT, matching, network, pose); the classical pipeline's
SIFT + OpenCV brute-force kNN + ratio test + PoseLib on the same decoded images, with the
best classical settings measured (``bench_ransac_threshold.py``, 0.23: 2 px, refinement
scale 0.25 px, llha's own defaults; ``--classical-threshold`` / ``--classical-refine-scale``)
and, as extra rows, the same pose refined again on every nearest-neighbour match near it
(0.24's guided refinement, llha's default step, given to the classical side). AUC@10 of the
pose error, the mean over RANSAC seeds 0 .. ``--seeds`` - 1 (every pair with the same seed);
the time is seed 0's (features are extracted once a pair and method, the other seeds rerun
only the matching-to-pose part on them).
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
from llha_cli.defaults import DEFAULT_RANSAC_THRESHOLD_PX, DEFAULT_REFINE_SCALE_PX
from llha_cli.errors import LlhaError
from llha_cli.evaluation.metrics import pose_auc, pose_summary
from llha_cli.extraction import extract_pair
from llha_cli.features import RATIO_TEST_THRESHOLD, detect_sift, root_sift
from llha_cli.geometry import normalize_keypoints, rotation_error_deg, translation_error_deg
from llha_cli.images import load_image
from llha_cli.robust import estimate_pose, guided_refinement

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


def classical(pair, budget: int, rootsift: bool, seeds: int, threshold_px: float, refine_scale_px: float):
    """PoseLib on ratio-test matches, and that pose with guided refinement: for each, the pose
    errors over ``seeds`` RANSAC seeds and seed 0's seconds (the guided step's time added)."""
    t0 = time.perf_counter()
    f1, f2 = (detect_sift(load_image(p).gray, budget) for p in (pair.image1, pair.image2))
    d1, d2 = (root_sift(f.descriptors) if rootsift else f.descriptors for f in (f1, f2))
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
    nearest = [m[0] for m in knn if len(m) >= 1]
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < RATIO_TEST_THRESHOLD * m[1].distance]
    t_matched = time.perf_counter() - t0
    plain, guided, dt_plain, dt_guided = [], [], 0.0, 0.0
    if len(good) >= 5:

        def corr_of(matches):
            i1 = np.array([m.queryIdx for m in matches])
            i2 = np.array([m.trainIdx for m in matches])
            return np.c_[normalize_keypoints(f1.keypoints[i1], pair.K1), normalize_keypoints(f2.keypoints[i2], pair.K2)]

        corr, corr_all = corr_of(good), corr_of(nearest)
    for seed in range(seeds):
        t1 = time.perf_counter()
        est = None
        if len(good) >= 5:
            est = estimate_pose("poselib", corr, pair.K1, pair.K2, threshold_px, seed, refine_scale_px=refine_scale_px)
        t2 = time.perf_counter()
        est_g = None if est is None else guided_refinement(corr_all, est, pair.K1, pair.K2, threshold_px,
                                                          refine_scale_px)  # fmt: skip
        t3 = time.perf_counter()
        if seed == 0:
            dt_plain, dt_guided = t_matched + t2 - t1, t_matched + t3 - t1
        plain.append(pose_error(est, pair))
        guided.append(pose_error(est_g, pair))
    return (plain, dt_plain), (guided, dt_guided)


def pose_error(est, pair) -> tuple[float, float]:
    """(rotation, translation direction) error in degrees; :data:`FAIL` without a pose."""
    return FAIL if est is None else (rotation_error_deg(est.R, pair.R), translation_error_deg(est.t, pair.t))


def llha(matchers: list[Matcher], pair, rootsift: bool = False):
    """``llha match``'s path (both images extracted on two threads), once per matcher (one per
    RANSAC seed) on the same features: (pose errors, seconds of the first matcher).
    ``rootsift``: the nearest neighbours (and the network's ratio scores) from RootSIFT."""
    t0 = time.perf_counter()
    try:
        f1, f2 = extract_pair(pair.image1, pair.image2, max_keypoints=matchers[0].max_keypoints, keep_image=False)
    except LlhaError:
        return [FAIL] * len(matchers), time.perf_counter() - t0
    if rootsift:
        f1, f2 = (dataclasses.replace(f, descriptors=root_sift(f.descriptors)) for f in (f1, f2))
    errors, dt = [], 0.0
    for i, matcher in enumerate(matchers):
        try:
            r = matcher.match_features(f1, f2, pair.K1, pair.K2)
            err = (rotation_error_deg(r.R, pair.R), translation_error_deg(r.t, pair.t))
        except LlhaError:
            err = FAIL
        if i == 0:
            dt = time.perf_counter() - t0
        errors.append(err)
    return errors, dt


def plot_frontier(rows: list[dict], path: Path) -> None:
    """A PNG at ``path`` of each method's mean AUC@10 against its median time per pair, one point per budget."""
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
    fig.savefig(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-set", type=int, default=40)
    ap.add_argument("--budgets", type=int, nargs="+", default=[2000, 4000, 8000])
    ap.add_argument("--weights", type=Path, default=None, help="llha's checkpoint (default: the bundled one)")
    ap.add_argument("--llha-rootsift", action="store_true", help="also llha on RootSIFT nearest neighbours")
    ap.add_argument("--seeds", type=int, default=3, help="RANSAC seeds 0 .. N-1, every pair with each")
    ap.add_argument("--classical-threshold", type=float, default=DEFAULT_RANSAC_THRESHOLD_PX,
                    help="the classical inlier threshold, px (default: llha's, the best measured)")  # fmt: skip
    ap.add_argument("--classical-refine-scale", type=float, default=DEFAULT_REFINE_SCALE_PX,
                    help="its refinement's Cauchy scale, px (default: llha's, the best measured)")  # fmt: skip
    ap.add_argument("--json", type=Path)
    ap.add_argument("--plot", type=Path, help="PNG of AUC@10 against time per pair (needs matplotlib)")
    ap.add_argument("--from-json", type=Path, help="no measuring: plot (--plot) the rows an earlier run's --json wrote")
    args = ap.parse_args()
    if args.seeds < 1:
        ap.error("--seeds must be at least 1")
    if args.plot:
        try:  # before a run of half an hour, not after it
            import matplotlib  # noqa: F401
        except ImportError:
            raise SystemExit("--plot needs matplotlib: pip install matplotlib (or llha[plot])") from None
    if args.from_json:
        if not args.plot:
            raise SystemExit("--from-json needs --plot")
        plot_frontier(json.loads(args.from_json.read_text()), args.plot)
        return
    sets = {s: read_pairs_jsonl(ROOT / s / "pairs.jsonl") for s in SETS if (ROOT / s / "pairs.jsonl").is_file()}
    if not sets:
        raise SystemExit(f"no development sets under {ROOT}")
    th, sc = args.classical_threshold, args.classical_refine_scale
    rows = []
    for budget in args.budgets:
        matchers = [Matcher(max_keypoints=budget, weights=args.weights, seed=s) for s in range(args.seeds)]
        # pair -> {method: (pose errors per seed, seed 0's seconds)}; pairs outer, so host load hits all alike
        runs = [lambda p, m=matchers: {"llha (default)": llha(m, p)}]
        if args.llha_rootsift:
            runs.append(lambda p, m=matchers: {"llha, RootSIFT nearest neighbours": llha(m, p, rootsift=True)})
        for desc, rs in (("SIFT", False), ("RootSIFT", True)):
            runs.append(lambda p, d=desc, r=rs, b=budget: dict(zip(
                (f"PoseLib, ratio test, {d}", f"PoseLib, ratio test, {d}, guided"),
                classical(p, b, r, args.seeds, th, sc),
            )))  # fmt: skip
        per_set: dict[str, dict[str, float]] = {}
        times: dict[str, list[float]] = {}
        for set_name, pairs in sets.items():
            errs: dict[str, list[list]] = {}
            for pair in evenly_spaced(pairs, args.per_set):
                for run in runs:
                    for name, (e, dt) in run(pair).items():
                        errs.setdefault(name, []).append(e)
                        times.setdefault(name, []).append(dt)
            for name, e in errs.items():
                e = np.array(e)  # pairs x seeds x 2
                per_set.setdefault(name, {})[set_name] = float(
                    np.mean([pose_summary(e[:, k, 0], e[:, k, 1])["AUC@10"] for k in range(e.shape[1])])
                )
        for name, auc in per_set.items():
            row = {
                "budget": budget,
                "method": name,
                "auc10": auc,
                "mean": float(np.mean(list(auc.values()))),
                "seconds_per_pair": float(np.nanmedian(times[name])),
            }
            rows.append(row)
            print(
                f"{budget:5d} {name:40s} mean {row['mean']:.1f}  median {1000 * row['seconds_per_pair']:.0f} ms "
                + " ".join(f"{s} {v:.1f}" for s, v in auc.items()),
                flush=True,
            )
    names = list(sets)
    print(
        f"\nAUC@10 (%), {args.per_set} pairs per set, mean over {args.seeds} RANSAC seeds, median time per pair; "
        f"classical: {th:g} px, refinement scale {sc:g} px\n"
    )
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
        plot_frontier(rows, args.plot)


if __name__ == "__main__":
    main()
