"""Does the verdict hold at the mapping settings? Negatives and positives from one pooled
``llha batch --colmap-db`` run (``bench_mapping.py --pooled N --keep DIR``).

    python benchmarks/bench_mapping_verdict.py DIR/pairs [--model llha_cli/verification_model.json]

Negatives: the pairs of images of two different scenes (the pooled run pairs them by
retrieval, so they are the look-alikes). Positives: the pairs within a scene that has
``meta/gt_cameras.json`` whose pose error (the larger of rotation and translation-direction
error against GT) is under 10 deg. Prints, as issue 20's second target asks, the share of
negatives verified and of correct positives verified: the run's own ``verified``, the learned
confidence at several thresholds and the inlier count at several minimums, with the ROC-AUC
of both signals. With ``--model``, the confidence is that model's, recomputed from the
features each result file keeps, so a refitted verdict is measured on the run without matching
again (``benchmarks/mapping_verdict_0.13.txt`` was made at commit 6eb4022, whose verdict had a
seventh feature, ``log_matches``, filled in from the files' match counts).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from bench_mapping import ROOT

from llha_cli.geometry import rotation_error_deg, translation_error_deg
from llha_cli.verification import FEATURES, VerificationModel

POSE_OK_DEG = 10.0


def roc_auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """P(score of a positive > score of a negative), ties counted by rank order."""
    s = np.concatenate([pos, neg])
    ranks = np.empty(len(s))
    ranks[np.argsort(s, kind="stable")] = np.arange(1, len(s) + 1)
    return float((ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", type=Path, help="the pooled batch's --out-dir (summary.jsonl and the result files)")
    ap.add_argument("--model", type=Path, help="a verification model file: its confidence instead of the run's")
    args = ap.parse_args()
    model = VerificationModel.from_dict(json.loads(args.model.read_text())) if args.model else None

    def confidence(d: dict) -> float:
        if model is None:
            return d["confidence"]
        f = d["geometry"]["verification_features"]
        return model.confidence(np.array([f[k] for k in FEATURES]))

    rows = [json.loads(x) for x in (args.pairs / "summary.jsonl").read_text().splitlines()]
    gt: dict[str, dict] = {}
    neg, pos = [], []  # (confidence, inliers, verified[, pose error])
    for r in rows:
        if r["status"] != "ok":
            continue
        (s1, n1), (s2, n2) = r["image1"].split("__", 1), r["image2"].split("__", 1)
        if s1 != s2:
            d = json.loads((args.pairs / r["result"]).read_text())
            neg.append((confidence(d), d["counts"]["inliers"], r["verified"]))
            continue
        if s1 not in gt:
            f = ROOT / s1 / "meta" / "gt_cameras.json"
            gt[s1] = json.loads(f.read_text())["images"] if f.is_file() else {}
        if n1 not in gt[s1] or n2 not in gt[s1]:
            continue
        a, b = gt[s1][n1], gt[s1][n2]
        R = np.array(b["R"]) @ np.array(a["R"]).T
        t = np.ravel(b["t"]) - R @ np.ravel(a["t"])
        d = json.loads((args.pairs / r["result"]).read_text())
        err = max(rotation_error_deg(np.array(d["pose"]["R"]), R), translation_error_deg(np.array(d["pose"]["t"]), t))
        pos.append((confidence(d), d["counts"]["inliers"], r["verified"], err))
    neg_a, pos_a = np.array(neg, float), np.array(pos, float)
    good = pos_a[pos_a[:, 3] < POSE_OK_DEG]
    print(f"negatives (pairs of two scenes): {len(neg_a)}; pairs of GT scenes: {len(pos_a)}, "
          f"{len(good)} with a pose error under {POSE_OK_DEG:g} deg (the positives)")  # fmt: skip
    auc_confidence, auc_inliers = roc_auc(good[:, 0], neg_a[:, 0]), roc_auc(good[:, 1], neg_a[:, 1])
    print(f"ROC-AUC: confidence{' (' + str(args.model) + ')' if model else ''} {auc_confidence:.4f}, "
          f"inlier count {auc_inliers:.4f}")  # fmt: skip
    print("| rule | negatives verified % | positives verified % |")
    print("|---|---|---|")
    print(f"| the run's `verified` | {100 * neg_a[:, 2].mean():.2f} | {100 * good[:, 2].mean():.1f} |")
    for t in sorted({0.2, 0.3, 0.35, 0.4, 0.5} | ({model.threshold} if model else set())):
        print(f"| confidence >= {t:g} | {100 * (neg_a[:, 0] >= t).mean():.2f} | {100 * (good[:, 0] >= t).mean():.1f} |")
    for k in (15, 30, 50, 80):
        print(f"| inliers >= {k} | {100 * (neg_a[:, 1] >= k).mean():.2f} | {100 * (good[:, 1] >= k).mean():.1f} |")
    for t, k in sorted({(0.2, 30), (0.3, 30)} | ({(model.threshold, 15), (model.threshold, 30)} if model else set())):
        both_n = (neg_a[:, 0] >= t) & (neg_a[:, 1] >= k)
        both_p = (good[:, 0] >= t) & (good[:, 1] >= k)
        print(f"| confidence >= {t:g} and inliers >= {k} | {100 * both_n.mean():.2f} | {100 * both_p.mean():.1f} |")


if __name__ == "__main__":
    main()
