"""`llha batch` throughput: the engine behind the command on 50 consecutive pairs.

    python benchmarks/bench_batch.py [--workers 1 2 3] [--repeats 2] [--engine local]

51 frames of ../shared/data KITTI_sequence_1 when present (1226 x 370), else 51 warps of
the example; consecutive pairs, so each pair brings one new image (SIFT once per image,
reused). For each --workers value: pairs/s over the whole run (median of --repeats), and
whether every per-pair result equals the first configuration's (timings aside). The
first configuration is the reference: --workers 1 is the sequential engine.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the llha command sets it

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
KITTI = ROOT.parent / "shared" / "data" / "realpairs" / "kitti" / "orig" / "KITTI_sequence_1" / "image_l"
KITTI_K = np.array([[707.0912, 0, 601.8873], [0, 707.0912, 183.1104], [0, 0, 1]])


def frames(folder: Path) -> tuple[list[Path], np.ndarray, str]:
    if KITTI.is_dir():
        return sorted(KITTI.glob("*.png"))[:51], KITTI_K, "KITTI_sequence_1 (1226x370)"
    from llha_cli.camera import load_intrinsics

    base = cv2.imread(str(ROOT / "examples" / "leuven" / "leuvenA.jpg"))
    rng = np.random.default_rng(0)
    out = []
    for i in range(51):
        H = np.eye(3) + np.r_[rng.normal(0, 0.02, 6), 0, 0, 0].reshape(3, 3) * [[1, 1, 30], [1, 1, 30], [0, 0, 0]]
        p = folder / f"{i:03d}.png"
        cv2.imwrite(str(p), cv2.warpPerspective(base, H, (base.shape[1], base.shape[0])))
        out.append(p)
    return out, load_intrinsics(str(ROOT / "examples" / "leuven" / "K.txt")).K, "51 warps of the example"


def comparable(doc: dict) -> dict:
    doc = dict(doc)
    doc.pop("timings", None)
    return doc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--engine", default="local", help="local or ray")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    from llha_cli import Matcher
    from llha_cli.batch import PairSpec, run_batch
    from llha_cli.camera import load_intrinsics

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        paths, K, source = frames(tmp)
        pairs = [PairSpec(a.name, b.name, a, b) for a, b in zip(paths, paths[1:])]
        intr = load_intrinsics(K)
        matcher = Matcher()
        reference = None
        rows = []
        for workers in args.workers:
            rates = []
            for r in range(args.repeats):
                out = tmp / f"out_{workers}_{r}"
                out.mkdir()
                t = time.perf_counter()
                report = run_batch(matcher, pairs, out, intr, workers=workers, engine=args.engine)
                rates.append(len(pairs) / (time.perf_counter() - t))
                assert report.ok == len(pairs), report.failures
                docs = {p.name: comparable(json.loads(p.read_text())) for p in sorted(out.glob("*__*.json"))}
                if reference is None:
                    reference = docs
                    same = True
                else:
                    same = docs == reference
            rows.append({"workers": workers, "pairs_per_s": statistics.median(rates), "identical": same})
            print(f"workers {workers}: {statistics.median(rates):5.2f} pairs/s  (runs: "
                  f"{', '.join(f'{x:.2f}' for x in rates)})  results identical to the first: {same}", flush=True)
    print(f"{len(pairs)} consecutive pairs of {source}, engine {args.engine}, {os.cpu_count()} cores, "
          f"Python {sys.version.split()[0]}")
    if args.json:
        args.json.write_text(json.dumps({"source": source, "engine": args.engine, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
