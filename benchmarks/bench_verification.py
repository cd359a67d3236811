"""Does llha tell a good pair from a bad one? The verdict's signals on real positives and
on negatives built from them.

Positives: pairs of ``../shared/data/realpairs`` (the pose is correct when both the
rotation and the translation-direction error are under 10 deg). Negatives: image 1 of a
pair of one set with image 2 of a pair of another set (different scenes), each with its
own K; and (``--scene-negatives``) pairs of one scene of ``../shared/data/scenes`` that
share no view: ground-truth cameras whose optical axes are more than 120 deg apart
(opposite sides of an object, opposite walls of a hall), GT K's. Every pair goes through
``Matcher.match`` (the user path, default settings).
Prints, per signal, ROC-AUC for "a correct pose" over positives + negatives, and for
thresholds on it the share of negatives rejected and of correct positives kept.

    python benchmarks/bench_verification.py [--per-set 40] [--negatives 200] [--scene-negatives 150] [--out FILE.jsonl]
        [--max-keypoints 8000 --candidates mutual-or-ratio --nn-search approximate --ransac-iterations 2000]
        [--ransac-threshold 2 --refine-scale 0.25]

Rows of several runs (``--out``, one per keypoint budget) are read back together with
``--rows A.jsonl B.jsonl ...``: the held-out folds keep a pair in one fold at every budget,
and the rates are printed per budget too; ``--fit FILE`` writes the model fitted on all rows.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from llha_cli import Matcher
from llha_cli.data.realpairs import read_pairs_jsonl
from llha_cli.errors import LlhaError
from llha_cli.geometry import rotation_error_deg, translation_error_deg

SETS = ("kitti", "middlebury_mview", "scannet_samples", "sevenscenes_kitchen", "lund_door")
ROOT = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "realpairs"
SCENES = ROOT.parent / "scenes"
NO_SHARED_VIEW_DEG = 120.0  # optical axes further apart than this: the two views share nothing


def scene_negatives(count: int, seed: int) -> list[tuple[str, Path, Path, np.ndarray, np.ndarray]]:
    """``count`` pairs (scene, image 1, image 2, K1, K2) of images of one scene whose GT
    cameras look more than :data:`NO_SHARED_VIEW_DEG` apart, drawn evenly over the scenes
    that have such pairs (seeded)."""
    per_scene = {}
    for gt_path in sorted(SCENES.glob("*/meta/gt_cameras.json")):
        if gt_path.parents[1].name == "desk_gum":  # its GT cameras do not match its images (model card)
            continue
        cams = json.loads(gt_path.read_text())["images"]
        names = sorted(cams)
        axes = np.array([np.asarray(cams[n]["R"])[2] for n in names])  # optical axes in world coordinates
        angle = np.degrees(np.arccos(np.clip(axes @ axes.T, -1, 1)))
        i, j = np.nonzero(np.triu(angle > NO_SHARED_VIEW_DEG, 1))
        if len(i):
            scene = gt_path.parents[1]
            per_scene[scene] = [(names[a], names[b]) for a, b in zip(i, j)], cams
    rng = np.random.default_rng(seed)
    out = []
    scenes = list(per_scene)
    for k in range(count if scenes else 0):
        scene = scenes[k % len(scenes)]
        pairs, cams = per_scene[scene]
        a, b = pairs[rng.integers(len(pairs))]
        out.append((scene.name, scene / "images" / a, scene / "images" / b,
                    np.asarray(cams[a]["K"]), np.asarray(cams[b]["K"])))  # fmt: skip
    return out


def roc_auc(score: np.ndarray, label: np.ndarray) -> float:
    """Probability that a random positive scores above a random negative (ties count half)."""
    pos, neg = score[label], score[~label]
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    greater = (pos[:, None] > neg[None]).sum() + 0.5 * (pos[:, None] == neg[None]).sum()
    return float(greater / (len(pos) * len(neg)))


def fit_logistic(X: np.ndarray, y: np.ndarray, l2: float = 1e-2, iterations: int = 50):
    """L2-regularised logistic regression by Newton's method on standardised features:
    (weights, bias, mean, std)."""
    mean, std = X.mean(0), X.std(0) + 1e-9
    Z = np.c_[(X - mean) / std, np.ones(len(X))]
    w = np.zeros(Z.shape[1])
    reg = l2 * np.r_[np.ones(Z.shape[1] - 1), 0.0]
    for _ in range(iterations):
        p = 1 / (1 + np.exp(-Z @ w))
        g = Z.T @ (p - y) + reg * w
        H = (Z * (p * (1 - p))[:, None]).T @ Z + np.diag(reg + 1e-9)
        step = np.linalg.solve(H, g)
        w -= step
        if np.abs(step).max() < 1e-10:
            break
    return w[:-1], float(w[-1]), mean, std


def threshold_for_negatives(conf_neg: np.ndarray, reject: float) -> float:
    """The smallest confidence threshold that rejects at least ``reject`` of the negatives."""
    s = np.sort(conf_neg)
    k = int(np.ceil(reject * len(s))) - 1
    return float(min(max(s[k] + 1e-6, 0.05), 0.999)) if len(s) else 0.5


def percent(flags: np.ndarray) -> str:
    """The share of true ``flags`` as ``12.3%``; ``-`` when there are none to count."""
    return f"{100 * flags.mean():.1f}%" if flags.size else "-"


def reliability_table(conf: np.ndarray, correct: np.ndarray, groups: np.ndarray, names: list[str]) -> str:
    """Markdown: per confidence decile, pairs and the share with a correct pose, per group and in all."""
    edges = np.linspace(0, 1, 11)
    cols = [*names, "all"]
    lines = ["| confidence | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for lo, hi in zip(edges[:-1], edges[1:]):
        in_bin = (conf >= lo) & ((conf < hi) if hi < 1 else (conf <= hi))
        cells = []
        for g in cols:
            m = in_bin & ((groups == g) if g != "all" else True)
            cells.append(f"{int(m.sum())}: {100 * correct[m].mean():.0f}%" if m.any() else "-")
        lines.append(f"| {lo:.1f}-{hi:.1f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def signals(r) -> dict:
    top = np.sort(r.scores)[::-1]
    return {
        "matches": int(len(r.scores)),
        "inliers": r.num_inliers,
        "network_inliers": r.num_network_inliers,
        "top50_logit": float(top[:50].mean()) if len(top) else -1e9,
        "verified": bool(r.verified),
        "confidence": float(r.confidence) if r.confidence is not None else float("nan"),
        "features": r.geometry.verification_features if r.geometry else None,
        "config": r.geometry.config if r.geometry else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--per-set", type=int, default=40, help="positives per set (evenly spaced)")
    ap.add_argument("--negatives", type=int, default=200, help="pairs of images of different scenes")
    ap.add_argument("--scene-negatives", type=int, default=0, help="pairs of one scene that share no view")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--weights", type=Path, default=None, help="checkpoint (default: the bundled one)")
    ap.add_argument("--max-keypoints", type=int, default=2000)
    ap.add_argument("--candidates", default="all", help="all or mutual-or-ratio (batch --colmap-db)")
    ap.add_argument("--nn-search", default="exact", help="exact or approximate (batch --colmap-db)")
    ap.add_argument("--ransac-iterations", type=int, default=None)
    ap.add_argument("--ransac-threshold", type=float, default=None, help="pixels (default: llha match's)")
    ap.add_argument("--refine-scale", type=float, default=None, help="pixels (default: llha match's)")
    ap.add_argument("--out", type=Path, help="JSONL of every pair's signals")
    ap.add_argument("--rows", type=Path, nargs="+", help="read the signals from these JSONL (earlier --out) instead")
    ap.add_argument("--fit", type=Path, help="fit the verification model on every pair and write it here")
    ap.add_argument("--reject", type=float, default=0.99, help="the per-fold threshold: share of negatives to reject")
    ap.add_argument(
        "--threshold",
        type=float,
        default=0.2,
        help="--fit: the shipped model's confidence threshold (0.2: chosen by the held-out folds)",
    )
    args = ap.parse_args()
    if args.rows:
        rows = [json.loads(line) for path in args.rows for line in path.read_text().splitlines()]
        report(rows, args)
        return
    sets = {s: read_pairs_jsonl(ROOT / s / "pairs.jsonl") for s in SETS if (ROOT / s / "pairs.jsonl").is_file()}
    if len(sets) < 2 and args.negatives:
        raise SystemExit(f"needs at least two sets under {ROOT}")
    pose = {k: v for k, v in (("ransac_threshold_px", args.ransac_threshold), ("refine_scale_px", args.refine_scale))
            if v is not None}  # fmt: skip
    matcher = Matcher(weights=args.weights, max_keypoints=args.max_keypoints, candidates=args.candidates,
                      nn_search=args.nn_search, ransac_iterations=args.ransac_iterations, **pose)  # fmt: skip
    budget = f"{args.max_keypoints} keypoints, {args.candidates}, {args.nn_search}"
    if pose:
        budget += ", " + ", ".join(f"{k} {v:g}" for k, v in pose.items())
    rows = []
    for name, pairs in sets.items():
        for i in np.linspace(0, len(pairs) - 1, min(args.per_set, len(pairs))).round().astype(int):
            p = pairs[i]
            try:
                r = matcher.match(p.image1, p.image2, K1=p.K1, K2=p.K2)
            except LlhaError:
                rows.append({"kind": "positive", "set": name, "correct": False, "failed": True})
                continue
            err = max(rotation_error_deg(r.R, p.R), translation_error_deg(r.t, p.t))
            rows.append({"kind": "positive", "set": name, "correct": bool(err < 10), "err": err, **signals(r)})
    n_positives = len(rows)
    rng = np.random.default_rng(args.seed)
    names = list(sets)
    for _ in range(args.negatives):
        a, b = rng.choice(len(names), 2, replace=False)
        pa = sets[names[a]][rng.integers(len(sets[names[a]]))]
        pb = sets[names[b]][rng.integers(len(sets[names[b]]))]
        try:
            r = matcher.match(pa.image1, pb.image2, K1=pa.K1, K2=pb.K2)
        except LlhaError:
            rows.append({"kind": "negative", "set": f"{names[a]}+{names[b]}", "correct": False, "failed": True})
            continue
        rows.append({"kind": "negative", "set": f"{names[a]}+{names[b]}", "correct": False, **signals(r)})
    for scene, image1, image2, K1, K2 in scene_negatives(args.scene_negatives, args.seed):
        try:
            r = matcher.match(image1, image2, K1=K1, K2=K2)
        except LlhaError:
            rows.append({"kind": "negative", "set": f"scene:{scene}", "correct": False, "failed": True})
            continue
        rows.append({"kind": "negative", "set": f"scene:{scene}", "correct": False, **signals(r)})
    for i, r in enumerate(rows):  # the same pair has the same index in every run (seeded), so one fold
        r["index"], r["budget"] = i if i < n_positives else i - n_positives, budget
    if args.out:
        args.out.write_text("".join(json.dumps(r) + "\n" for r in rows))
    report(rows, args)


def report(rows: list[dict], args) -> None:
    from llha_cli.verification import FEATURES, VerificationModel, load_verification_model

    ok = [r for r in rows if not r.get("failed")]
    label = np.array([r["correct"] for r in ok])
    neg = np.array([r["kind"] == "negative" for r in ok])
    budgets = np.array([r.get("budget", "2000 keypoints, all, exact") for r in ok])
    budget_names = sorted(set(budgets), key=lambda b: (int(b.split()[0]), b))  # by keypoint count
    missing = sorted({f for r in ok for f in FEATURES if f not in r["features"]})
    if missing:
        raise SystemExit(f"rows without the features {missing}: rerun them with this llha (--out)")
    X = np.array([[r["features"][f] for f in FEATURES] for r in ok])
    print(
        f"{int((~neg).sum())} positives ({int(label.sum())} with a correct pose), {int(neg.sum())} negatives; "
        f"{len(rows) - len(ok)} pairs failed outright (no pose: counted as rejected)"
    )
    for key in ("inliers", "network_inliers", "top50_logit"):  # the pooled run's rows have no top50_logit
        has = np.array([key in r for r in ok])
        s = np.array([r.get(key, np.nan) for r in ok], float)
        print(f"{key:16s} ROC-AUC {roc_auc(s[has], label[has]):.3f} ({int(has.sum())} pairs)")
    s = np.array([r["inliers"] for r in ok], float)
    for th in (15, 30, 50, 80):
        acc = s >= th
        print(
            f"  inliers >= {th}: negatives rejected {100 * (~acc[neg]).mean():.1f}%, "
            f"correct positives kept {100 * acc[label].mean():.1f}%"
        )
    v = np.array([r["verified"] for r in ok])
    print(
        f"verified (this llha's verdict): negatives rejected {100 * (~v[neg]).mean():.1f}%, correct positives "
        f"kept {100 * v[label].mean():.1f}%"
    )
    same_scene = np.array([r["set"].startswith("scene:") for r in ok])
    for name, m in (("different scenes", neg & ~same_scene), ("same scene, no shared view", neg & same_scene)):
        if m.any():
            print(f"  negatives from {name}: {int(m.sum())}, rejected by the verdict {100 * (~v[m]).mean():.1f}%,"
                  f" by inliers >= 15 {100 * (s[m] < 15).mean():.1f}%,"
                  f" by inliers >= 50 {100 * (s[m] < 50).mean():.1f}%")  # fmt: skip
    shipped = load_verification_model()
    if shipped is not None:  # the shipped verdict on these rows, with the inlier floors a MatcherConfig can set
        c = np.array([shipped.confidence(x) for x in X])
        print(f"  shipped confidence ROC-AUC {roc_auc(c, label):.3f} ({len(c)} pairs)")
        for name in budget_names:
            m = budgets == name
            for floor in (15, 30):
                v = (c >= shipped.threshold) & (s >= floor)
                rates = f"{percent(v[m & neg])} / {percent(v[m & label])}"
                print(f"  shipped verdict, {name}, at least {floor} inliers: negatives / correct positives "
                      f"verified {rates}")  # fmt: skip
        print("  shipped confidence, calibration (issue 20: of pairs given 0.9, about 90% with a correct pose):")
        print(reliability_table(c, label, budgets, budget_names))
        sets = np.array([r["set"] for r in ok])
        sure = (c >= 0.8) & ~neg
        wrong = {n: (int((sure & ~label & (sets == n)).sum()), int((sure & (sets == n)).sum()))
                 for n in set(sets[sure])}  # fmt: skip
        print("  positives given >= 0.8 with a pose error of 10 deg or more, by set: " + ", ".join(
            f"{n} {w} of {t}" for n, (w, t) in sorted(wrong.items(), key=lambda x: -x[1][0]) if w))  # fmt: skip
    # held out: two folds by pair index within each kind (a pair in one fold at every budget),
    # fitted on one, measured on the other
    order = np.array([r["index"] % 2 for r in ok])
    conf = np.zeros(len(ok))
    ths = []
    for fold in (0, 1):
        train, test = order != fold, order == fold
        w, b, mu, sd = fit_logistic(X[train], label[train].astype(float))
        z = ((X - mu) / sd) @ w + b
        conf[test] = 1 / (1 + np.exp(-z[test]))
        conf_train = 1 / (1 + np.exp(-z[train]))
        ths.append(threshold_for_negatives(conf_train[neg[train]], args.reject))
    th_test = np.array([ths[f] for f in order])
    acc = conf >= th_test
    held_out = {
        "roc_auc": roc_auc(conf, label),
        "negatives_rejected": float((~acc[neg]).mean()),
        "correct_positives_kept": float(acc[label].mean()),
        "thresholds": ths,
    }
    print(
        f"learned verdict, held out (2 folds): ROC-AUC {held_out['roc_auc']:.3f}, negatives rejected "
        f"{100 * held_out['negatives_rejected']:.1f}%, correct positives kept "
        f"{100 * held_out['correct_positives_kept']:.1f}% (thresholds {ths[0]:.2f} / {ths[1]:.2f})"
    )
    for fixed in (0.1, 0.2, 0.3, 0.4, 0.5):
        acc = conf >= fixed
        print(
            f"  held out at confidence >= {fixed:.1f}: negatives rejected {percent(~acc[neg])}, "
            f"correct positives kept {percent(acc[label])}"
        )
    acc = conf >= args.threshold
    for name in budget_names:
        m = budgets == name
        print(
            f"  {name}: held-out ROC-AUC {roc_auc(conf[m], label[m]):.3f}; at confidence >= {args.threshold:g} "
            f"negatives rejected {percent(~acc[m & neg])}, correct positives kept "
            f"{percent(acc[m & label])}; inliers >= 30: {percent(s[m & neg] < 30)} / "
            f"{percent(s[m & label] >= 30)}"
        )
    bins = np.linspace(0, 1, 6)
    for lo, hi in zip(bins[:-1], bins[1:]):
        m = (conf >= lo) & (conf < hi if hi < 1 else conf <= hi)
        if m.any():
            print(f"  confidence {lo:.1f}-{hi:.1f}: {int(m.sum())} pairs, {100 * label[m].mean():.0f}% correct")
    if args.fit:
        w, b, mu, sd = fit_logistic(X, label.astype(float))
        conf_all = 1 / (1 + np.exp(-(((X - mu) / sd) @ w + b)))
        th = args.threshold
        fit_rates = {"negatives_rejected": float((conf_all[neg] < th).mean()),
                     "correct_positives_kept": float((conf_all[label] >= th).mean())}  # fmt: skip
        fit = {"command": "python benchmarks/bench_verification.py --rows " + " ".join(map(str, args.rows or []))
                          + f" --threshold {args.threshold:g} --fit {args.fit}" if args.rows else
                          f"python benchmarks/bench_verification.py --per-set {args.per_set} --negatives "
                          f"{args.negatives} --scene-negatives {args.scene_negatives} --fit {args.fit}",
               "budgets": sorted(budget_names),
               "held_out_sweep": {f"{t:.1f}": [float((conf[neg] < t).mean()), float((conf[label] >= t).mean())]
                                  for t in (0.1, 0.2, 0.3, 0.4, 0.5)},
               "positives": int((~neg).sum()), "correct_positives": int(label.sum()), "negatives": int(neg.sum()),
               "held_out": held_out, "threshold_rule": "fixed by the held-out folds' sweep",
               "on_the_fit_data": fit_rates}  # fmt: skip
        model = VerificationModel(tuple(map(float, w)), b, tuple(map(float, mu)), tuple(map(float, sd)), th, fit)
        args.fit.write_text(json.dumps(model.to_dict(), indent=1) + "\n")
        print(f"wrote {args.fit}: threshold {th:.3f}")


if __name__ == "__main__":
    main()
