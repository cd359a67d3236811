"""A second look at weak pairs: llha's default at 2000 keypoints, and at 8000 only where the 2000
result looks weak (few pose inliers, or a low verdict confidence).

    python benchmarks/bench_adaptive_budget.py [--seeds 3] [--feature-cache DIR] [--budgets 2000 8000]

Every development pair of ``../shared/data/realpairs`` is scored at both budgets (the same
features a user's ``--max-keypoints`` gives, from the cache), llha's pose policy at its defaults
on each over ``--seeds`` RANSAC seeds (pair i, seed s: 1000 s + i, as ``bench_postprocess.py``).
A rule "at most T inliers" (or "confidence below C") takes the second budget's pose for the pairs it
flags. Prints AUC@10 per set and the mean for each rule, and the share of pairs flagged: the extra
cost is that share times the second budget's whole match (the frontier's times,
``bench_frontier.py``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from llha_cli.checkpoint import default_weights_path, load_network
from llha_cli.data.realpairs import read_pairs_jsonl, record_from_gt_pair
from llha_cli.data.records import network_side
from llha_cli.evaluation.methods import pose_error, run_user_mode
from llha_cli.evaluation.metrics import pose_summary
from llha_cli.feature_cache import FeatureCache
from llha_cli.matcher_config import MatcherConfig
from llha_cli.verification import load_verification_model, verification_features

SETS = ("kitti", "middlebury_mview", "scannet_samples", "sevenscenes_kitchen", "lund_door")
INLIER_RULES = (0, 50, 100, 150, 200, 300, 10**9)  # "at most T inliers at the first budget"
CONFIDENCE_RULES = (0.5, 0.8, 0.9, 0.95)  # "confidence below C"


def pair_results(model, rec, seeds: int, index: int) -> list[tuple[float, float, int, float]]:
    """Per seed: (rotation error, translation error, pose inliers, verdict confidence) of the default."""
    logits, E_net = model.score(rec.corr, network_side(rec, model.config.side_channels))
    verdict = load_verification_model()
    out = []
    for s in range(seeds):
        config = MatcherConfig(seed=1000 * s + index)
        est, n_inliers = run_user_mode(config, rec, logits, E_net)
        rot, trans, _ = pose_error(est, rec)
        conf = 0.0
        if est is not None and verdict is not None:
            feats = verification_features(logits, rec.side[:, 0], rec.side[:, 1] > 0.5, logits > 0, est.inliers)
            conf = verdict.confidence(feats)
        out.append((rot, trans, n_inliers, conf))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--realpairs", type=Path, default=Path(__file__).resolve().parents[2] / "shared/data/realpairs")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--feature-cache", type=Path, default=None)
    ap.add_argument("--budgets", type=int, nargs=2, default=[2000, 8000], help="the first and the second budget")
    ap.add_argument("--max-pairs", type=int, default=None, help="at most this many pairs per set")
    args = ap.parse_args()
    model = load_network(args.weights or default_weights_path())
    first, second = args.budgets
    caches = [FeatureCache(args.feature_cache, b) for b in (first, second)]
    rules = [("never (first budget only)", None)] + [
        (f"at most {t} inliers" if t < 10**9 else "always (second budget only)", ("inliers", t)) for t in INLIER_RULES
    ] + [(f"confidence below {c:g}", ("confidence", c)) for c in CONFIDENCE_RULES]  # fmt: skip
    table: dict[str, dict[str, float]] = {}
    flagged: dict[str, list[bool]] = {}
    for name in SETS:
        path = args.realpairs / name / "pairs.jsonl"
        if not path.exists():
            print(f"skip {name}: {path} not found")
            continue
        pairs = read_pairs_jsonl(path)[: args.max_pairs]
        res = {b: [] for b in (first, second)}  # budget -> pairs x seeds x 4
        for i, p in enumerate(pairs):
            for b, cache in zip((first, second), caches):
                res[b].append(pair_results(model, record_from_gt_pair(p, cache), args.seeds, i))
        a, b = np.array(res[first]), np.array(res[second])
        for rule, how in rules:
            if how is None:
                take = np.zeros(a.shape[:2], bool)
            elif how[0] == "inliers":
                take = a[:, :, 2] <= how[1]
            else:
                take = a[:, :, 3] < how[1]
            e = np.where(take[..., None], b[:, :, :2], a[:, :, :2])
            aucs = [pose_summary(e[:, s, 0], e[:, s, 1])["AUC@10"] for s in range(args.seeds)]
            table.setdefault(rule, {})[name] = float(np.mean(aucs))
            flagged.setdefault(rule, []).extend(take.ravel().tolist())
        print(f"{name}: {len(pairs)} pairs", flush=True)
    sets = [s for s in SETS if s in next(iter(table.values()))]
    print(
        f"\nAUC@10 %, mean over {args.seeds} RANSAC seeds; the second budget's pose where the rule flags the first's\n"
    )
    print(f"| rule ({first} -> {second}) | " + " | ".join(sets) + " | mean | pairs flagged |")
    print("|---|" + "---|" * (len(sets) + 2))
    for rule, row in table.items():
        vals = [row[s] for s in sets]
        share = 100 * np.mean(flagged[rule])
        print(f"| {rule} | " + " | ".join(f"{v:.1f}" for v in vals) + f" | {np.mean(vals):.1f} | {share:.0f}% |")


if __name__ == "__main__":
    main()
