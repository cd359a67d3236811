"""Which robust post-processing of the network's output gives the best pose?

Scores every realpairs pair once with the network, then runs PoseLib (and MAGSAC) on
different subsets / orderings of the NN matches, over several RANSAC seeds (Middlebury
is seed-noisy), next to PoseLib on ratio-test matches, the strongest classical baseline.
Prints AUC@10 per set and the mean over sets.

    python benchmarks/bench_postprocess.py [--weights W] [--seeds 3] [--feature-cache DIR] [--descriptors rootsift]
        [--max-keypoints 8000] [--candidates mutual-or-ratio] [--ensemble W2 | --swap-ensemble]

``--candidates``: the network scores only the matches of that rule (``llha match --candidates``);
the ratio-test baseline is unchanged by ``mutual-or-ratio``, whose matches hold every ratio-test match.

Needs ``../shared/data/realpairs`` and the poselib extra.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from bench_ransac_threshold import guided_ratio_test_pose

from llha_cli.checkpoint import default_weights_path, load_network
from llha_cli.data.realpairs import read_pairs_jsonl, record_from_gt_pair
from llha_cli.data.records import network_side
from llha_cli.defaults import (
    CANDIDATE_RATIO,
    CANDIDATE_RULES,
    DEFAULT_MAX_KEYPOINTS,
    DEFAULT_RANSAC_THRESHOLD_PX,
    DEFAULT_REFINE_SCALE_PX,
    DESCRIPTOR_KINDS,
)
from llha_cli.evaluation.methods import PIXEL_THRESHOLD, pose_error, run_method, run_user_mode
from llha_cli.evaluation.metrics import pose_summary
from llha_cli.feature_cache import FeatureCache
from llha_cli.features import RATIO_TEST_THRESHOLD, ratio_test
from llha_cli.geometry import sampson_distance_px
from llha_cli.matcher_config import MatcherConfig
from llha_cli.robust import estimate_pose, guided_refinement, poselib_prosac


def guided_pose(rec, logits, E_net, seed: int, kind: str):
    """The guided-refinement variants: ``off`` (``--no-guided-refinement``), ``band B`` (that pose
    refined on every candidate within B px of it, as the default does at its 2 px threshold) or
    ``again`` (the default pose, already guided, refined so once more)."""
    config = MatcherConfig(seed=seed, guided_refinement=kind == "again")
    est = run_user_mode(config, rec, logits, E_net)[0]
    if est is None or kind == "off":
        return est
    band = DEFAULT_RANSAC_THRESHOLD_PX if kind == "again" else float(kind.split()[1])
    return guided_refinement(rec.corr.astype(np.float64), est, rec.K1, rec.K2, band, DEFAULT_REFINE_SCALE_PX)


def support(corr: np.ndarray, logits: np.ndarray, est, K1, K2, rule: str) -> float:
    """How well all candidates back a pose: ``weighted``, the network's probability summed over the
    candidates within the threshold of it; ``msac``, the same with a truncated quadratic kernel;
    ``count``, the candidates within it, unweighted."""
    if est is None:
        return -np.inf
    d = sampson_distance_px(corr, est.E, K1, K2)
    d = np.where(np.isfinite(d), d, np.inf)
    p = 1 / (1 + np.exp(-logits))
    near = d < DEFAULT_RANSAC_THRESHOLD_PX
    if rule == "count":
        return float(near.sum())
    if rule == "msac":
        return float(np.sum(p * np.clip(1 - (d / DEFAULT_RANSAC_THRESHOLD_PX) ** 2, 0, None)))
    return float(np.sum(p * near))


def selected_pose(rec, logits, E_net, seed: int, rule: str):
    """Two hypotheses, llha's default pose and the ratio test's (PoseLib at the default's threshold and
    scale, guided as the default is), and the one ``rule`` prefers: :func:`support`'s rules, or
    ``oracle`` (the one nearer the ground truth: the bound of any selection)."""
    est_l = run_user_mode(MatcherConfig(seed=seed), rec, logits, E_net)[0]
    est_r = guided_ratio_test_pose(rec, DEFAULT_RANSAC_THRESHOLD_PX, seed, DEFAULT_REFINE_SCALE_PX)
    corr = rec.corr.astype(np.float64)
    if est_l is None or est_r is None:
        return est_l if est_r is None else est_r
    if rule == "oracle":
        score = [-max(pose_error(e, rec)[:2]) for e in (est_l, est_r)]
    else:
        score = [support(corr, logits, e, rec.K1, rec.K2, rule) for e in (est_l, est_r)]
    return est_l if score[0] >= score[1] else est_r


SETS = ("kitti", "middlebury_mview", "scannet_samples", "sevenscenes_kitchen", "lund_door")


def variants(rec, logits):
    """name -> (mask of matches given to the estimator, estimator, scores for PROSAC or None).
    An estimator may be a dict: PoseLib PROSAC with those RANSAC options."""
    ratio_ok = ratio_test(rec.side[:, 0])
    return {
        **{
            f"llha keep>0 + poselib PROSAC, min_iterations {n}": (logits > 0, {"min_iterations": n}, logits)
            for n in (1000, 200, 100, 50)
        },
        **{
            f"llha keep>0 + poselib PROSAC, min_iterations 100, max_iterations {m}": (
                logits > 0,
                {"min_iterations": 100, "max_iterations": m},
                logits,
            )
            for m in (1000, 2000, 5000, 10000, 20000)
        },
        "llha keep>0 + poselib PROSAC, min_iterations 100, success_prob 0.999": (
            logits > 0,
            {"min_iterations": 100, "success_prob": 0.999},
            logits,
        ),
        "poselib, ratio test (baseline)": (ratio_ok, "poselib", None),
        "llha keep>0 + poselib, uniform sampling": (logits > 0, "poselib", None),
        "llha --robust auto (default), llha match's pose policy": (None, "llha:auto", None),
        "llha --no-guided-refinement (0.23's default)": (None, "guided off", None),
        "llha, guided refinement band 1.5 px": (None, "guided band 1.5", None),
        "llha, guided refinement band 3 px": (None, "guided band 3", None),
        "llha default, then guided refinement again": (None, "guided again", None),
        **{f"llha default, --keep-logit {k:g}": (None, f"keep {k:g}", None) for k in (-1.0, 1.0, 2.0)},
        **{
            f"llha default or the ratio test's pose, by {r}": (None, f"select {r}", None)
            for r in ("weighted", "msac", "count", "oracle")
        },  # fmt: skip
        "llha keep>-1 + poselib PROSAC": (logits > -1, "poselib", logits),
        "llha keep>-2 + poselib PROSAC": (logits > -2, "poselib", logits),
        "llha (keep>0 or ratio) + poselib PROSAC": ((logits > 0) | ratio_ok, "poselib", logits),
        "llha keep>0 + magsac": (logits > 0, "magsac", None),
    }


class LogitEnsemble:
    """Two networks as one: ``score`` gives the mean of their logits and the first's E.
    ``second`` None: the first network again on the pair with its images swapped (``corr``
    columns 3-4 before 1-2, the same side information), a test-time augmentation."""

    def __init__(self, first, second=None):
        if second is not None and first.config.side_channels != second.config.side_channels:
            raise SystemExit("--ensemble: the two checkpoints read different side information")
        self.first, self.second, self.config = first, second, first.config

    def score(self, corr: np.ndarray, side: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        logits, E = self.first.score(corr, side)
        if self.second is None:
            return 0.5 * (logits + self.first.score(corr[:, [2, 3, 0, 1]], side)[0]), E
        return 0.5 * (logits + self.second.score(corr, side)[0]), E


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--realpairs", type=Path, default=Path(__file__).resolve().parents[2] / "shared/data/realpairs")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--feature-cache", type=Path, default=None)
    ap.add_argument("--descriptors", choices=DESCRIPTOR_KINDS, default="sift",
                    help="nearest neighbours (and the ratio test) on SIFT or RootSIFT")  # fmt: skip
    ap.add_argument("--max-keypoints", type=int, default=DEFAULT_MAX_KEYPOINTS)
    ap.add_argument("--candidates", choices=CANDIDATE_RULES, default="all", help="as llha match --candidates")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--sets", nargs="+", default=list(SETS), help="realpairs folders to use")
    ap.add_argument("--max-pairs", type=int, default=None, help="at most this many pairs per set")
    ap.add_argument("--only", nargs="+", default=None, help="run only the variants whose name contains one of these")
    ap.add_argument("--ensemble", type=Path, default=None,
                    help="a second checkpoint: every pair is scored with the mean of both networks' logits "
                    "(E from --weights'), a test-time ensemble")  # fmt: skip
    ap.add_argument("--swap-ensemble", action="store_true",
                    help="score every pair also with its images swapped and take the mean of the logits")  # fmt: skip
    args = ap.parse_args()
    model = load_network(args.weights or default_weights_path())
    if args.ensemble is not None:
        model = LogitEnsemble(model, load_network(args.ensemble))
    elif args.swap_ensemble:
        model = LogitEnsemble(model)
    assert RATIO_TEST_THRESHOLD <= CANDIDATE_RATIO  # the ratio test's matches are all candidates
    cache = FeatureCache(args.feature_cache, args.max_keypoints, descriptors=args.descriptors)
    table: dict[str, dict[str, float]] = {}
    times: dict[str, list[float]] = {}  # seconds per estimator call, every set and seed
    for name in args.sets:
        path = args.realpairs / name / "pairs.jsonl"
        if not path.exists():
            print(f"skip {name}: {path} not found")
            continue
        recs = [record_from_gt_pair(p, cache).candidates(args.candidates) for p in read_pairs_jsonl(path)]
        errs: dict[str, list] = {}
        for i, rec in enumerate(recs):
            if args.max_pairs and i >= args.max_pairs:
                break
            logits, E_net = model.score(rec.corr, network_side(rec, model.config.side_channels))
            corr = rec.corr.astype(np.float64)
            for v, (mask, method, scores) in variants(rec, logits).items():
                if args.only and not any(o in v for o in args.only):
                    continue
                for seed in range(args.seeds):
                    t0 = time.perf_counter()
                    if isinstance(method, str) and method.startswith("llha:"):  # the user path itself
                        est = run_method(method, rec, logits, E_net, seed=1000 * seed + i)[0]
                    elif isinstance(method, str) and method.startswith("select "):
                        est = selected_pose(rec, logits, E_net, 1000 * seed + i, method.removeprefix("select "))
                    elif isinstance(method, str) and method.startswith("keep "):  # the default at another cut
                        config = MatcherConfig(seed=1000 * seed + i, keep_logit=float(method.removeprefix("keep ")))
                        est = run_user_mode(config, rec, logits, E_net)[0]
                    elif isinstance(method, str) and method.startswith("guided "):
                        est = guided_pose(rec, logits, E_net, 1000 * seed + i, method.removeprefix("guided "))
                    elif isinstance(method, dict):
                        est = (
                            poselib_prosac(
                                corr[mask], rec.K1, rec.K2, PIXEL_THRESHOLD, 1000 * seed + i, scores[mask], method
                            )
                            if mask.sum() >= 5
                            else None
                        )
                    else:
                        est = estimate_pose(
                            method,
                            corr[mask],
                            rec.K1,
                            rec.K2,
                            PIXEL_THRESHOLD,
                            seed=1000 * seed + i,
                            scores=None if scores is None else scores[mask],
                        )
                    times.setdefault(v, []).append(time.perf_counter() - t0)
                    errs.setdefault(v, [[] for _ in range(args.seeds)])[seed].append(pose_error(est, rec))
            # deterministic, no RANSAC: the same for every seed
            for v, estimator, px in (
                ("no RANSAC: network E (spec)", "network", 1.0),
                ("no RANSAC: IRLS", "irls", 2.0),
                ("no RANSAC: IRLS + PoseLib refine", "refine", 2.0),
                ("no RANSAC: --robust none (llha match's pose policy)", "llha:none", 2.0),
            ):
                if args.only and not any(o in v for o in args.only):
                    continue
                if estimator.startswith("llha:"):
                    est = run_method(estimator, rec, logits, E_net)[0]
                else:
                    est = estimate_pose(estimator, corr, rec.K1, rec.K2, px, scores=logits, E_net=E_net)
                errs.setdefault(v, [[] for _ in range(args.seeds)])
                for s in range(args.seeds):
                    errs[v][s].append(pose_error(est, rec))
        for v, per_seed in errs.items():
            aucs = [pose_summary([e[0] for e in s], [e[1] for e in s])["AUC@10"] for s in per_seed]
            table.setdefault(v, {})[name] = float(np.mean(aucs))
        print(f"{name}: {len(recs)} pairs", flush=True)
    sets = [s for s in args.sets if any(s in row for row in table.values())]
    print(f"\nAUC@10 %, mean over {args.seeds} RANSAC seeds, weights {args.weights or default_weights_path()}\n")
    print("| variant | " + " | ".join(sets) + " | mean | pose ms, median / mean |")
    print("|---|" + "---|" * (len(sets) + 2))
    for v, row in table.items():
        vals = [row[s] for s in sets]
        t = times.get(v)
        timing = f"{1000 * np.median(t):.1f} / {1000 * np.mean(t):.1f}" if t else "-"
        print(f"| {v} | " + " | ".join(f"{x:.1f}" for x in vals) + f" | {np.mean(vals):.1f} | {timing} |")
    if args.json:
        args.json.write_text(json.dumps({"auc10": table, "pose_s": times}, indent=1))


if __name__ == "__main__":
    main()
