"""A checkpoint's training-validation numbers (``select`` and the per-set table that
``llha train`` logs) without training: the baseline row of a fine-tune's curve.

    python benchmarks/bench_validation.py [--weights W] [--max-keypoints 4000] [--feature-cache DIR]
        [--descriptors rootsift] [--candidates mutual-or-ratio]

The same development pairs as the model card's runs (``--val-max-pairs 60`` of each of the
five sets of ``../shared/data/realpairs``) and the same code (``llha_cli.training``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench_frontier import ROOT, SETS  # the development sets

from llha_cli.checkpoint import load_model
from llha_cli.defaults import CANDIDATE_RULES, DEFAULT_MAX_KEYPOINTS, DESCRIPTOR_KINDS
from llha_cli.feature_cache import FeatureCache
from llha_cli.training import load_validation_pairs, validation_metrics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None, help="checkpoint (default: the bundled one)")
    ap.add_argument("--max-keypoints", type=int, default=DEFAULT_MAX_KEYPOINTS, help="SIFT keypoints per image")
    ap.add_argument("--max-pairs", type=int, default=60, help="pairs per set, as train's --val-max-pairs")
    ap.add_argument("--feature-cache", type=Path, default=None)
    ap.add_argument("--descriptors", choices=DESCRIPTOR_KINDS, default="sift", help="as train's --val-descriptors")
    ap.add_argument("--candidates", choices=CANDIDATE_RULES, default="all", help="as train's --candidates")
    args = ap.parse_args()
    paths = [ROOT / s / "pairs.jsonl" for s in SETS if (ROOT / s / "pairs.jsonl").is_file()]
    if not paths:
        raise SystemExit(f"no development sets under {ROOT}")
    cache = FeatureCache(args.feature_cache, args.max_keypoints, args.descriptors)
    real = load_validation_pairs(paths, args.max_pairs, cache, print, args.candidates)
    metrics = validation_metrics(load_model(args.weights), [], real)
    print(json.dumps(metrics))
    print(f"select {metrics['select']:.2f}")


if __name__ == "__main__":
    main()
