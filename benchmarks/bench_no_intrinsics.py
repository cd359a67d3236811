"""Pairs without intrinsics: which model should `llha match` fit when no --K is given?

    python benchmarks/bench_no_intrinsics.py [--seeds 2] [--feature-cache DIR] [--json FILE]

Every development pair (../shared/data/realpairs) with its K withheld: the network scores
matches normalised with the prior f = 1.2 max(w, h), principal point at the centre (what
`llha match` assumes without --K or EXIF), then on the network-kept matches, PROSAC order:

- `E, prior focal`: PoseLib's calibrated relative pose with the prior K (llha 0.2's behaviour);
- `shared focal`: PoseLib's relative pose with one unknown focal length shared by both
  images (principal points at the centres), which also estimates the focal length;
- `F -> E with prior K`: PoseLib's fundamental matrix, then E = K^T F K and the pose;
- `E, true K` (reference): the calibrated pose with the withheld K;
- `shared focal if m x the inliers`: both fits, the shared-focal one kept when it has at
  least m times the inliers of E with the prior focal (model selection);
- `shared focal unless it rotates less than a deg`: the shared-focal fit unless its
  rotation is below a degrees (the focal length is not observable without rotation),
  then E with the prior focal;
- `llha --uncalibrated X` (the user path): :func:`llha_cli.pose_policy.estimate_pair_pose`,
  the function ``llha match`` runs, with the prior intrinsics and ``--uncalibrated X``.
  The README's table comes from these rows; the others are the ablations that chose them.

Prints AUC@10 of the pose (max of rotation and translation-direction error) per set,
mean over seeds, the median relative focal error of the shared-focal fit and the median
estimator time.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

SELECTION_MARGINS = (0.0, 0.1, 0.25, 0.5)
MIN_ROTATION_DEG = (2.0, 5.0, 10.0)  # a focal length is not observable from a (near) pure translation
SETS = ("kitti", "middlebury_mview", "scannet_samples", "sevenscenes_kitchen", "lund_door")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--realpairs", type=Path, default=Path(__file__).resolve().parents[2] / "shared/data/realpairs")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--feature-cache", type=Path, default=None)
    ap.add_argument("--max-pairs", type=int, default=None)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    from llha_cli.camera import prior_intrinsics
    from llha_cli.checkpoint import load_network
    from llha_cli.data.realpairs import read_pairs_jsonl
    from llha_cli.defaults import UNCALIBRATED_MODELS
    from llha_cli.errors import PipelineError
    from llha_cli.evaluation.metrics import pose_summary
    from llha_cli.feature_cache import FeatureCache
    from llha_cli.features import match_nearest_neighbour
    from llha_cli.geometry import normalize_keypoints, rotation_error_deg, translation_error_deg
    from llha_cli.matcher_config import MatcherConfig
    from llha_cli.pose_policy import estimate_pair_pose
    from llha_cli.robust import ESTIMATORS, PROSAC_OPTIONS, poselib_prosac

    net = load_network()
    cache = FeatureCache(args.feature_cache)
    table: dict[str, dict[str, float]] = {}
    focal_err: list[float] = []
    times: dict[str, list[float]] = {}
    for name in SETS:
        path = args.realpairs / name / "pairs.jsonl"
        if not path.exists():
            continue
        pairs = read_pairs_jsonl(path)[: args.max_pairs]
        errs: dict[str, list[list]] = {}
        for i, p in enumerate(pairs):
            f1, f2 = cache.get(p.image1), cache.get(p.image2)
            m = match_nearest_neighbour(f1.descriptors, f2.descriptors)
            px1, px2 = f1.keypoints[m.idx1].astype(np.float64), f2.keypoints[m.idx2].astype(np.float64)
            intr1p, intr2p = prior_intrinsics(*f1.image_size), prior_intrinsics(*f2.image_size)
            K1p, K2p = intr1p.K, intr2p.K
            corr_p = np.c_[normalize_keypoints(px1, K1p), normalize_keypoints(px2, K2p)]
            logits, E_net = net.score(corr_p, m.side_info())
            keep = logits > 0
            if keep.sum() < 8:
                keep = np.ones(len(keep), bool)
            corr_true = np.c_[normalize_keypoints(px1, p.K1), normalize_keypoints(px2, p.K2)]
            for seed in range(args.seeds):
                s = 1000 * seed + i
                runs = {
                    "E, prior focal": (poselib_prosac, (corr_p[keep], K1p, K2p, 1.0, s, logits[keep], PROSAC_OPTIONS)),
                    "E, true K (reference)": (
                        poselib_prosac,
                        (corr_true[keep], p.K1, p.K2, 1.0, s, logits[keep], PROSAC_OPTIONS),
                    ),
                    **{
                        name: (ESTIMATORS[name], (corr_p[keep], K1p, K2p, 1.0, s, logits[keep]))
                        for name in ("shared-focal", "fundamental")
                    },
                }
                ests = {}
                for method, (fn, fn_args) in runs.items():
                    t0 = time.perf_counter()
                    ests[method] = fn(*fn_args)
                    times.setdefault(method, []).append(time.perf_counter() - t0)
                # model selection between the two: the shared-focal fit when it explains clearly more
                # matches than E with the prior focal (it has one more degree of freedom)
                prior, shared = ests["E, prior focal"], ests["shared-focal"]
                n_prior = 0 if prior is None else int(prior.inliers.sum())
                n_shared = 0 if shared is None else int(shared.inliers.sum())
                shared_angle = 0.0 if shared is None else rotation_error_deg(shared.R, np.eye(3))
                for min_angle in MIN_ROTATION_DEG:
                    ests[f"shared focal unless it rotates less than {min_angle:g} deg"] = (
                        shared if shared_angle >= min_angle else prior
                    )
                for margin in SELECTION_MARGINS:
                    ests[f"shared focal if {1 + margin:g}x the inliers of E, prior focal"] = (
                        shared if n_shared >= (1 + margin) * max(n_prior, 1) else prior
                    )
                for model in UNCALIBRATED_MODELS:  # the user path
                    config = MatcherConfig(uncalibrated=model, seed=s)
                    t0 = time.perf_counter()
                    try:
                        est = estimate_pair_pose(corr_p, logits, E_net, intr1p, intr2p, config).estimate
                    except PipelineError:
                        est = None
                    times.setdefault(f"llha --uncalibrated {model}", []).append(time.perf_counter() - t0)
                    ests[f"llha --uncalibrated {model}"] = est
                for method, est in ests.items():
                    e = (
                        (180.0, 90.0)
                        if est is None
                        else (rotation_error_deg(est.R, p.R), translation_error_deg(est.t, p.t))
                    )
                    errs.setdefault(method, [[] for _ in range(args.seeds)])[seed].append(e)
                    if method == "shared-focal" and est is not None and seed == 0 and est.focal_px:
                        focal_err.append(abs(est.focal_px - p.K1[0, 0]) / p.K1[0, 0])
        for method, per_seed in errs.items():
            aucs = [pose_summary([e[0] for e in s], [e[1] for e in s])["AUC@10"] for s in per_seed]
            table.setdefault(method, {})[name] = float(np.mean(aucs))
        print(f"{name}: {len(pairs)} pairs", flush=True)
    sets = [s for s in SETS if any(s in row for row in table.values())]
    print(f"\nAUC@10 %, K withheld, mean over {args.seeds} seeds\n")
    print("| method | " + " | ".join(sets) + " | mean | median ms |")
    print("|---|" + "---|" * (len(sets) + 2))
    for method, row in table.items():
        vals = [row[s] for s in sets]
        timing = f"{1000 * np.median(times[method]):.1f}" if method in times else "(both fits)"
        print(f"| {method} | " + " | ".join(f"{v:.1f}" for v in vals) + f" | {np.mean(vals):.1f} | {timing} |")
    if focal_err:
        print(
            f"\nshared focal: median relative focal error {100 * np.median(focal_err):.1f} % over {len(focal_err)} "
            "pairs (seed 0)"
        )
    if args.json:
        args.json.write_text(json.dumps({"auc10": table, "focal_rel_err": focal_err}, indent=1) + "\n")


if __name__ == "__main__":
    main()
