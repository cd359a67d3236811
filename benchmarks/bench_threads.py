"""Does the step before the network slow the network down? (thread-pool contention)

Times the network forward (cpu profile, N = 2000) right after each of: nothing, the NN
descriptor product in numpy (OpenBLAS threads), the same product in torch (what
``match_nearest_neighbour`` does), and OpenCV SIFT on a ~1 MP image. Rounds alternate
between the cases; medians are printed. Run it on an otherwise idle machine.

    python benchmarks/bench_threads.py [--threads 2] [--rounds 20]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from llha_cli.checkpoint import default_weights_path, load_model
from llha_cli.features import detect_sift

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "leuven" / "leuvenA.jpg"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=20)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    model = load_model(default_weights_path()).eval()
    rng = np.random.default_rng(0)
    n = 2000
    corr = torch.from_numpy(rng.uniform(-1, 1, (1, n, 4)).astype(np.float32))
    side = torch.from_numpy(np.c_[rng.uniform(0.3, 1, n), rng.random(n) < 0.5].astype(np.float32))[None]
    d1 = rng.random((n, 128), dtype=np.float32)
    d2 = rng.random((n, 128), dtype=np.float32)
    gray = cv2.resize(cv2.imread(str(EXAMPLE), cv2.IMREAD_GRAYSCALE), (1224, 816))

    def numpy_product():
        return d1 @ d2.T

    def torch_product():
        with torch.inference_mode():
            return torch.from_numpy(d1) @ torch.from_numpy(d2).T

    cases = {
        "nothing": lambda: None,
        "numpy NN product": numpy_product,
        "torch NN product": torch_product,
        "OpenCV SIFT": lambda: detect_sift(gray, 2000),
    }
    times = {k: [] for k in cases}
    with torch.inference_mode():
        for _ in range(3):
            model(corr, side)
        for _ in range(args.rounds):
            for name, before in cases.items():
                before()
                t0 = time.perf_counter()
                model(corr, side)
                times[name].append(1000 * (time.perf_counter() - t0))
                time.sleep(0.3)  # let every pool go idle before the next case
    print(f"network forward (cpu profile, N = {n}), {args.threads} threads, median of {args.rounds} rounds")
    for name, t in times.items():
        print(f"  after {name:18s} {np.median(t):7.1f} ms   (p90 {np.percentile(t, 90):.1f})")


if __name__ == "__main__":
    main()
