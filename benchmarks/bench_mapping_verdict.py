"""Does the verdict hold at the mapping settings? Negatives and positives from one pooled
``llha batch --colmap-db`` run (``bench_mapping.py --pooled N --keep DIR``).

    python benchmarks/bench_mapping_verdict.py DIR/pairs [--model llha_cli/verification_model.json] [--out ROWS]

Negatives: the pairs of images of two different scenes (the pooled run pairs them by
retrieval, so they are the look-alikes). Positives: the pairs within a scene that has
``meta/gt_cameras.json`` whose pose error (the larger of rotation and translation-direction
error against GT) is under 10 deg. Prints, as issue 20's second target asks, the share of
negatives verified and of correct positives verified: the run's own ``verified``, the learned
confidence at several thresholds and the inlier count at several minimums, with the ROC-AUC
of both signals. With ``--model``, the confidence is that model's, recomputed from the
features each result file keeps, so a refitted verdict is measured on the run without matching
again (``benchmarks/mapping_verdict_0.13.txt`` was made at commit 6eb4022, whose verdict had a
seventh feature, ``log_matches``, filled in from the files' match counts). ``--out`` writes the
labelled pairs as ``bench_verification.py`` rows, so ``--rows`` reports and refits on them beside
the development rows (``benchmarks/verification_pooled_0.14.txt``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from bench_mapping import ROOT

from llha_cli.data.sfm import relative_pose
from llha_cli.geometry import rotation_error_deg, translation_error_deg
from llha_cli.verification import FEATURES, VerificationModel

POSE_OK_DEG = 10.0


def roc_auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """P(score of a positive > score of a negative), ties counted by rank order."""
    s = np.concatenate([pos, neg])
    ranks = np.empty(len(s))
    ranks[np.argsort(s, kind="stable")] = np.arange(1, len(s) + 1)
    return float((ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def pooled_rows(pairs: Path) -> list[dict]:
    """The pooled run's labelled pairs as ``bench_verification.py`` rows: ``negative`` for
    two scenes, ``positive`` (with ``err``, ``correct`` below :data:`POSE_OK_DEG`) for two
    images of a scene with GT cameras; pairs of other scenes are left out. ``index`` is the
    position of the first image's scene among the scenes, so ``bench_verification.py``'s
    two folds (``index % 2``) split the run by scene; ``set`` names the scene(s)."""
    rows = [json.loads(x) for x in (pairs / "summary.jsonl").read_text().splitlines()]
    scenes = sorted({r["image1"].split("__", 1)[0] for r in rows} | {r["image2"].split("__", 1)[0] for r in rows})
    gt: dict[str, dict] = {}
    out = []
    for r in rows:
        if r["status"] != "ok":
            continue
        (s1, n1), (s2, n2) = r["image1"].split("__", 1), r["image2"].split("__", 1)
        if s1 == s2:
            if s1 not in gt:
                f = ROOT / s1 / "meta" / "gt_cameras.json"
                gt[s1] = json.loads(f.read_text())["images"] if f.is_file() else {}
            if n1 not in gt[s1] or n2 not in gt[s1]:
                continue
        d = json.loads((pairs / r["result"]).read_text())
        row = {"kind": "negative", "set": f"{s1}+{s2}", "correct": False}
        if d.get("pose") is None or d.get("geometry") is None:  # no pose: never verified
            row.update(kind="positive" if s1 == s2 else "negative", set=s1 if s1 == s2 else row["set"], failed=True,
                       index=scenes.index(s1))  # fmt: skip
            out.append(row)
            continue
        if s1 == s2:
            a, b = gt[s1][n1], gt[s1][n2]
            R, t = relative_pose(np.array(a["R"]), np.ravel(a["t"]), np.array(b["R"]), np.ravel(b["t"]))
            err = max(rotation_error_deg(np.array(d["pose"]["R"]), R),
                      translation_error_deg(np.array(d["pose"]["t"]), t))  # fmt: skip
            row = {"kind": "positive", "set": s1, "correct": bool(err < POSE_OK_DEG), "err": float(err)}
        row.update(matches=d["counts"]["matches"], inliers=d["counts"]["inliers"],
                   network_inliers=d["counts"]["network_inliers"], verified=r["verified"],
                   confidence=d["confidence"], features=d["geometry"]["verification_features"],
                   index=scenes.index(s1), budget="8000 keypoints, pooled mapping run")  # fmt: skip
        out.append(row)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", type=Path, help="the pooled batch's --out-dir (summary.jsonl and the result files)")
    ap.add_argument("--model", type=Path, help="a verification model file: its confidence instead of the run's")
    ap.add_argument("--out", type=Path, help="the pairs as bench_verification.py rows (JSONL), for --rows")
    args = ap.parse_args()
    model = VerificationModel.from_dict(json.loads(args.model.read_text())) if args.model else None

    def confidence(r: dict) -> float:
        if model is None:
            return r["confidence"]
        return model.confidence(np.array([r["features"][k] for k in FEATURES]))

    rows = pooled_rows(args.pairs)
    if args.out:
        args.out.write_text("".join(json.dumps(r) + "\n" for r in rows))
    scored = [r for r in rows if not r.get("failed")]  # a pair without a pose is never verified
    neg = [(confidence(r), r["inliers"], r["verified"]) for r in scored if r["kind"] == "negative"]
    neg += [(0.0, 0, False)] * sum(r["kind"] == "negative" and bool(r.get("failed")) for r in rows)
    pos = [(confidence(r), r["inliers"], r["verified"], r["err"]) for r in scored if r["kind"] == "positive"]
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
