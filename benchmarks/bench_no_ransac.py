"""No RANSAC (``--robust none``): the deterministic ranked pose from the network's scores,
with and without its five-point starts, against OpenCV RANSAC on the same raw NN matches
(issue 20, target 3). Every development pair is scored once by the network; then each
variant runs on the same scores. Prints AUC@10, pairs under 10 deg and pose milliseconds
per pair, per set and the mean over sets.

    python benchmarks/bench_no_ransac.py [--weights W] [--minimal-top 0 8 10] [--feature-cache DIR]

Needs ``../shared/data/realpairs``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from llha_cli.checkpoint import default_weights_path, load_network
from llha_cli.data.realpairs import read_pairs_jsonl, record_from_gt_pair
from llha_cli.data.records import network_side
from llha_cli.evaluation.methods import pose_error, run_method
from llha_cli.evaluation.metrics import pose_auc
from llha_cli.feature_cache import FeatureCache
from llha_cli.robust import pose_from_network_ranked
from llha_cli.robust.no_ransac import RANKED_MINIMAL_TOP

ROOT = Path(__file__).resolve().parents[2] / "shared" / "data" / "realpairs"
SETS = ("kitti", "middlebury_mview", "scannet_samples", "sevenscenes_kitchen", "lund_door")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--sets", nargs="+", default=list(SETS))
    ap.add_argument(
        "--minimal-top",
        type=int,
        nargs="+",
        default=[0, RANKED_MINIMAL_TOP],
        help="five-point starts from this many best-ranked matches (0: eight-point starts only)",
    )
    ap.add_argument("--feature-cache", type=Path, default=None)
    ap.add_argument("--max-keypoints", type=int, default=2000)
    args = ap.parse_args()
    weights = args.weights or default_weights_path()
    model = load_network(weights, backend="numpy")
    cache = FeatureCache(args.feature_cache, args.max_keypoints)
    names = ["opencv-ransac (raw NN)"] + [f"llha:none, five-point starts from the top {m}" for m in args.minimal_top]
    print(f"weights {weights}, SIFT {args.max_keypoints}; AUC@10 (%), pairs under 10 deg, pose ms per pair")
    table = {n: [] for n in names}
    for s in args.sets:
        records = [record_from_gt_pair(p, cache) for p in read_pairs_jsonl(ROOT / s / "pairs.jsonl")]
        scored = [model.score(r.corr, network_side(r, model.config.side_channels)) for r in records]
        for name in names:
            errors, t0 = [], time.perf_counter()
            for i, (rec, (logits, E)) in enumerate(zip(records, scored)):
                logits = np.asarray(logits, np.float64)
                if name.startswith("opencv"):
                    est, _ = run_method("opencv-ransac", rec, logits, E, seed=i)
                else:
                    m = args.minimal_top[names.index(name) - 1]
                    K1, K2 = np.asarray(rec.K1, float), np.asarray(rec.K2, float)
                    est = pose_from_network_ranked(rec.corr.astype(np.float64), logits, K1, K2, minimal_top=m)
                rot, trans, _ = pose_error(est, rec)
                errors.append(max(rot, trans))
            ms = 1000 * (time.perf_counter() - t0) / len(records)
            e = np.asarray(errors)
            auc = 100 * pose_auc(e, 10)
            table[name].append(auc)
            print(f"{s:20s} {name:48s} {auc:5.1f}  {int(np.sum(e < 10)):3d}/{len(e):3d}  {ms:5.0f} ms", flush=True)
    print("mean over sets:")
    for name, aucs in table.items():
        print(f"  {name:48s} {np.mean(aucs):5.1f}  ({' / '.join(f'{a:.1f}' for a in aucs)})")


if __name__ == "__main__":
    main()
