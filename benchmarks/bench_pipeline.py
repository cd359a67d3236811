"""End-to-end speed: llha vs the OpenCV SIFT + USAC_MAGSAC pipeline, and batch throughput.

    python benchmarks/bench_pipeline.py [--threads 2] [--repeats 5] [--json benchmarks/pipeline_speed.json]

1. One ~1 MP pair (the Leuven example upscaled to 1155 x 866), warm, in one process:
   `Matcher.match` (SIFT 2000 + NN + LLHA-Net + the default robust mode, and MAGSAC) against OpenCV
   SIFT 2000 + ratio-test matching + USAC_MAGSAC + recoverPose on the same images.
2. Batch throughput on 50 consecutive pairs (51 frames of ../shared/data KITTI when
   present, else 51 warps of the example): features extracted once per image and
   reused (what `llha batch` does) vs extracted per pair.
The network forward time vs N is `benchmarks/bench_model.py`.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the llha command sets it (llha_cli.cli)

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "leuven"
KITTI = ROOT.parent / "shared" / "data" / "realpairs" / "kitti" / "orig" / "KITTI_sequence_1" / "image_l"


def opencv_pipeline(g1, g2, K, max_keypoints=2000):
    sift = cv2.SIFT_create(nfeatures=max_keypoints, contrastThreshold=1e-5)
    k1, d1 = sift.detectAndCompute(g1, None)
    k2, d2 = sift.detectAndCompute(g2, None)
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
    good = [m for m, n in knn if m.distance < 0.8 * n.distance]
    p1 = np.float64([k1[m.queryIdx].pt for m in good])
    p2 = np.float64([k2[m.trainIdx].pt for m in good])
    E, mask = cv2.findEssentialMat(p1, p2, K, method=cv2.USAC_MAGSAC, prob=0.999, threshold=1.0)
    if E is not None and E.shape == (3, 3):
        cv2.recoverPose(E, p1, p2, K, mask=mask)
    return len(good)


def timed(fn, repeats):
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    from llha_cli import Matcher
    from llha_cli.camera import load_intrinsics

    cv2.setNumThreads(args.threads)
    K = load_intrinsics(str(EXAMPLE / "K.txt")).K.copy()
    s = 1155 / 751
    imgs = [
        cv2.resize(cv2.imread(str(EXAMPLE / n)), None, fx=s, fy=s, interpolation=cv2.INTER_CUBIC)
        for n in ("leuvenA.jpg", "leuvenB.jpg")
    ]
    K[:2] *= s
    grays = [cv2.cvtColor(i, cv2.COLOR_BGR2GRAY) for i in imgs]
    matcher = Matcher(weights=args.weights)  # the default robust mode
    magsac = Matcher(weights=args.weights, robust="magsac")
    results: list = []
    t_llha = timed(lambda: results.append(matcher.match(imgs[0], imgs[1], K)), args.repeats)
    t_llha_magsac = timed(lambda: magsac.match(imgs[0], imgs[1], K), args.repeats)
    t_cv = timed(lambda: opencv_pipeline(grays[0], grays[1], K), args.repeats)
    stages = {k: round(1000 * statistics.median(r.timings[k] for r in results[1:]), 1) for k in results[0].timings}
    print(f"~1 MP pair ({imgs[0].shape[1]}x{imgs[0].shape[0]}), median of {args.repeats}, {args.threads} threads")
    print(f"  llha match, robust {matcher.robust:8} {1000 * t_llha:7.1f} ms   median stages (ms): {stages}")
    print(f"  llha match, robust magsac   {1000 * t_llha_magsac:7.1f} ms")
    print(f"  OpenCV SIFT+ratio+USAC_MAGSAC {1000 * t_cv:7.1f} ms")
    print(
        f"  ratio llha ({matcher.robust}) / OpenCV: {t_llha / t_cv:.2f};  "
        f"llha (magsac) / OpenCV: {t_llha_magsac / t_cv:.2f}"
    )

    # batch throughput
    if KITTI.is_dir():
        frames = sorted(KITTI.glob("*.png"))[:51]
        Kb = np.array([[707.0912, 0, 601.8873], [0, 707.0912, 183.1104], [0, 0, 1]])
        source = "KITTI_sequence_1 (1226x370)"
    else:
        rng = np.random.default_rng(0)
        base = imgs[0]
        frames = []
        for _ in range(51):
            H = np.eye(3) + np.r_[rng.normal(0, 0.02, 6), 0, 0, 0].reshape(3, 3) * [[1, 1, 30], [1, 1, 30], [0, 0, 0]]
            frames.append(cv2.warpPerspective(base, H, (base.shape[1], base.shape[0])))
        Kb = K
        source = "51 warps of the upscaled example"
    pairs = [(i, i + 1) for i in range(50)]
    t = time.perf_counter()
    feats = [matcher.extract(f if isinstance(f, np.ndarray) else str(f), keep_image=False) for f in frames]
    for i, j in pairs:
        matcher.match_features(feats[i], feats[j], Kb)
    t_reuse = time.perf_counter() - t
    t = time.perf_counter()
    for i, j in pairs:
        a = frames[i] if isinstance(frames[i], np.ndarray) else str(frames[i])
        b = frames[j] if isinstance(frames[j], np.ndarray) else str(frames[j])
        matcher.match(a, b, Kb)
    t_noreuse = time.perf_counter() - t
    print(f"batch, 50 consecutive pairs of {source}:")
    print(
        f"  features reused: {50 / t_reuse:5.2f} pairs/s   per pair: {50 / t_noreuse:5.2f} pairs/s"
        f"   speed-up {t_noreuse / t_reuse:.2f}x"
    )
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "threads": args.threads,
                    "pair_size": [imgs[0].shape[1], imgs[0].shape[0]],
                    "llha_robust": matcher.robust,
                    "llha_ms": 1000 * t_llha,
                    "llha_magsac_ms": 1000 * t_llha_magsac,
                    "opencv_ms": 1000 * t_cv,
                    "ratio": t_llha / t_cv,
                    "ratio_magsac": t_llha_magsac / t_cv,
                    "llha_stages_ms": stages,
                    "batch_source": source,
                    "batch_pairs_per_s_reuse": 50 / t_reuse,
                    "batch_pairs_per_s_no_reuse": 50 / t_noreuse,
                },
                indent=1,
            )
        )


if __name__ == "__main__":
    main()
