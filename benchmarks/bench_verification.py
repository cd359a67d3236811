"""Does llha tell a good pair from a bad one? The verdict's signals on real positives and
on negatives built from them.

Positives: pairs of ``../shared/data/realpairs`` (the pose is correct when both the
rotation and the translation-direction error are under 10 deg). Negatives: image 1 of a
pair of one set with image 2 of a pair of another set (different scenes), each with its
own K. Every pair goes through ``Matcher.match`` (the user path, default settings).
Prints, per signal, ROC-AUC for "a correct pose" over positives + negatives, and for
thresholds on it the share of negatives rejected and of correct positives kept.

    python benchmarks/bench_verification.py [--per-set 40] [--negatives 200] [--out FILE.jsonl]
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


def roc_auc(score: np.ndarray, label: np.ndarray) -> float:
    """Probability that a random positive scores above a random negative (ties count half)."""
    pos, neg = score[label], score[~label]
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    greater = (pos[:, None] > neg[None]).sum() + 0.5 * (pos[:, None] == neg[None]).sum()
    return float(greater / (len(pos) * len(neg)))


def signals(r) -> dict:
    top = np.sort(r.scores)[::-1]
    return {
        "inliers": r.num_inliers,
        "network_inliers": r.num_network_inliers,
        "top50_logit": float(top[:50].mean()) if len(top) else -1e9,
        "verified": bool(getattr(r, "verified", True)),
        "confidence": float(getattr(r, "confidence", 0.0)),
        "config": r.geometry.config if r.geometry else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--per-set", type=int, default=40, help="positives per set (evenly spaced)")
    ap.add_argument("--negatives", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, help="JSONL of every pair's signals")
    args = ap.parse_args()
    sets = {s: read_pairs_jsonl(ROOT / s / "pairs.jsonl") for s in SETS if (ROOT / s / "pairs.jsonl").is_file()}
    if len(sets) < 2:
        raise SystemExit(f"needs at least two sets under {ROOT}")
    matcher = Matcher()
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
    if args.out:
        args.out.write_text("".join(json.dumps(r) + "\n" for r in rows))
    ok = [r for r in rows if not r.get("failed")]
    label = np.array([r["correct"] for r in ok])
    neg = np.array([r["kind"] == "negative" for r in ok])
    print(
        f"{int((~neg).sum())} positives ({int(label.sum())} with a correct pose), {int(neg.sum())} negatives; "
        f"{len(rows) - len(ok)} pairs failed outright (no pose: counted as rejected)"
    )
    for key in ("inliers", "network_inliers", "top50_logit", "confidence"):
        s = np.array([r[key] for r in ok], float)
        print(f"{key:16s} ROC-AUC {roc_auc(s, label):.3f}")
    for key, ths in (("inliers", (15, 30, 50, 80)), ("confidence", (0.5,))):
        s = np.array([r[key] for r in ok], float)
        for th in ths:
            acc = s >= th
            print(
                f"  {key} >= {th}: negatives rejected {100 * (~acc[neg]).mean():.1f}%, "
                f"correct positives kept {100 * acc[label].mean():.1f}%"
            )
    v = np.array([r["verified"] for r in ok])
    print(
        f"  verified: negatives rejected {100 * (~v[neg]).mean():.1f}%, correct positives kept "
        f"{100 * v[label].mean():.1f}%"
    )


if __name__ == "__main__":
    main()
