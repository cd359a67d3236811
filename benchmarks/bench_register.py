"""Registration accuracy: llha register (network-kept matches + USAC_MAGSAC) against
OpenCV USAC_MAGSAC on ratio-test matches, on the same SIFT features, HPatches style.

    python benchmarks/bench_register.py [--images 30] [--warps 2] [--seed 0] [--json FILE]

Pairs: real aerial photos of ../shared/data/scenes/odm_testdata_aerial (falls back to the
bundled example when absent), each warped by seeded random transforms with photometric
changes (gain, gamma, blur, noise): a `homography` set (corners moved up to 20 % of the
size, rotation up to 30 deg), a `homography-hard` set (40 %, 90 deg), both fitted with
homographies, and an `affine` set (rotation up to 180 deg, scale 0.6-1.4, shear) fitted
with affinities. The truth is exact. Prints, per set
and method, corner-error AUC@3/5/10 px (mean distance of the four warped image corners to
the truth), success (corner error < 5 px) and the fit's median time.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the llha command sets it

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
AERIAL = ROOT.parent / "shared" / "data" / "scenes" / "odm_testdata_aerial" / "images"


def random_homography(rng, w, h, corner=0.2, angle=30):
    c = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    a = np.radians(rng.uniform(-angle, angle))
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    centre = np.array([w / 2, h / 2])
    moved = (c - centre) @ R.T + centre + rng.uniform(-corner, corner, (4, 2)) * [w, h] * 0.5
    return cv2.getPerspectiveTransform(c, np.float32(moved)).astype(np.float64)


def random_homography_hard(rng, w, h):
    return random_homography(rng, w, h, corner=0.4, angle=90)


def random_affine(rng, w, h):
    a = np.radians(rng.uniform(-180, 180))
    s = rng.uniform(0.6, 1.4)
    sh = rng.uniform(-0.15, 0.15)
    A = s * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) @ np.array([[1, sh], [0, 1]])
    centre = np.array([w / 2, h / 2])
    t = centre - A @ centre + rng.uniform(-0.1, 0.1, 2) * [w, h]
    return np.vstack([np.c_[A, t], [0, 0, 1]])


def photometric(rng, img):
    out = img.astype(np.float32) * rng.uniform(0.6, 1.4) + rng.uniform(-25, 25)
    out = 255 * (np.clip(out, 0, 255) / 255) ** rng.uniform(0.7, 1.4)
    if rng.random() < 0.5:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(0.5, 1.5))
    out += rng.normal(0, rng.uniform(1, 6), out.shape)
    return np.clip(out, 0, 255).astype(np.uint8)


def auc(errors, tau):
    from llha_cli.evaluation.metrics import pose_auc

    return 100 * pose_auc(np.minimum(errors, 1e6), tau)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--images", type=int, default=30)
    ap.add_argument("--warps", type=int, default=2, help="warps per image and set")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    from llha_cli import Matcher
    from llha_cli.extraction import extract_features
    from llha_cli.features import ratio_test
    from llha_cli.registration import TRANSFORMS, corner_error

    paths = (
        sorted(AERIAL.glob("*.jpg"))[: args.images]
        if AERIAL.is_dir()
        else [ROOT / "examples" / "leuven" / "leuvenA.jpg"]
    )
    source = "odm_testdata_aerial" if AERIAL.is_dir() else "the bundled example"
    matcher = Matcher()
    rng = np.random.default_rng(args.seed)
    rows: dict[str, dict[str, list]] = {}
    for path in paths:
        img = cv2.imread(str(path))
        h, w = img.shape[:2]
        f1 = extract_features(img, matcher.max_keypoints, name=path.name)
        for set_name, make in (
            ("homography", random_homography),
            ("homography-hard", random_homography_hard),
            ("affine", random_affine),
        ):
            for _ in range(args.warps):
                H = make(rng, w, h)
                warped = photometric(rng, cv2.warpPerspective(img, H, (w, h), borderValue=(0, 0, 0)))
                f2 = extract_features(warped, matcher.max_keypoints, name="warped")
                intr1 = f1.default_intrinsics.for_image_size(w, h)
                scored = matcher.score_matches(f1, f2, intr1, intr1)
                sets = {
                    "llha (network-kept) + USAC_MAGSAC": scored.logits > matcher.threshold,
                    "OpenCV USAC_MAGSAC, ratio test": ratio_test(scored.matches.ratio),
                }
                for method, keep in sets.items():
                    t0 = time.perf_counter()
                    fit = (
                        TRANSFORMS[set_name.split("-")[0]](scored.points1[keep], scored.points2[keep], 3.0)
                        if keep.sum() >= 8
                        else None
                    )
                    dt = time.perf_counter() - t0
                    err = corner_error(fit[0], H, w, h) if fit is not None else float("inf")
                    r = rows.setdefault(set_name, {}).setdefault(method, [])
                    r.append((err, dt, int(keep.sum())))
    print(f"{len(paths)} images of {source}, {args.warps} warps each per set, seed {args.seed}\n")
    print("| set | method | AUC@3 px | AUC@5 px | AUC@10 px | success (< 5 px) | fit ms (median) | matches fitted |")
    print("|---|---|---|---|---|---|---|---|")
    out = {}
    for set_name, methods in rows.items():
        for method, r in methods.items():
            e = np.array([x[0] for x in r])
            t = np.array([x[1] for x in r])
            n = np.array([x[2] for x in r])
            res = {
                "auc3": auc(e, 3),
                "auc5": auc(e, 5),
                "auc10": auc(e, 10),
                "success": 100 * float(np.mean(e < 5)),
                "fit_ms": 1000 * float(np.median(t)),
                "matches": float(np.median(n)),
                "pairs": len(r),
            }
            out.setdefault(set_name, {})[method] = res
            print(
                f"| {set_name} ({len(r)} pairs) | {method} | {res['auc3']:.1f} | {res['auc5']:.1f} | "
                f"{res['auc10']:.1f} | {res['success']:.1f} % | {res['fit_ms']:.1f} | {res['matches']:.0f} |"
            )
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
