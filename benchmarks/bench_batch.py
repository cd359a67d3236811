"""`llha batch` throughput: the engine behind the command on 50 consecutive pairs.

    python benchmarks/bench_batch.py [--workers 1 2 3] [--repeats 2] [--engines local ray]
        [--local-modes threads processes] [--mapping [--images 16] [--folder DIR --K fx,fy,cx,cy]]

51 frames of ../shared/data KITTI_sequence_1 when present (1226 x 370), else 51 warps of
the example; consecutive pairs, so each pair brings one new image (SIFT once per image,
reused). For each engine and --workers value: pairs/s over the whole run (median of
--repeats), and whether every per-pair result equals the reference's (timings aside):
`Matcher.match` on each pair, one after the other, no overlap. For Ray, --workers is the
number of matcher actors (capped at the cluster's CPUs - 1: the rest run SIFT tasks), the
local cluster is started once before the timed runs (its start time is printed), and the
overhead per pair is the difference of seconds per pair against the best local run.

The local engine matches the pairs on threads of its process or in worker processes
(``--local-modes``; by default it picks processes from 16 pairs on). ``--mapping``: the
settings `llha batch --colmap-db` uses (8000 keypoints, approximate search, mutual-or-ratio
candidates, 2000 PoseLib iterations) on every pair of the first ``--images`` frames; there
the reference is the local engine on one thread (a sequential pass would take too long).
"""

from __future__ import annotations

import argparse
import json
import os
import re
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
    """A result without timings, images named by file name (the batch names them relative
    to the folder, Matcher.match by path)."""
    doc = {k: v for k, v in doc.items() if k != "timings"}
    for k in ("image1", "image2"):
        doc[k] = {**doc[k], "name": Path(doc[k]["name"]).name}
    doc["warnings"] = [re.sub(r"\S*/", "", w) for w in doc["warnings"]]  # warnings name the images too
    return doc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--engines", nargs="+", default=["local"], help="local and / or ray")
    ap.add_argument("--local-modes", nargs="+", default=["threads", "processes"], choices=["threads", "processes"])
    ap.add_argument("--mapping", action="store_true", help="the mapping settings, every pair of --images frames")
    ap.add_argument("--images", type=int, default=16, help="frames for --mapping (all pairs among them)")
    ap.add_argument("--folder", type=Path, default=None, help="images to use instead of the KITTI frames")
    ap.add_argument("--K", default=None, help="their intrinsics, fx,fy,cx,cy (with --folder)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    from llha_cli import Matcher
    from llha_cli.batch import PairSpec, run_batch
    from llha_cli.camera import load_intrinsics

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.folder is not None:
            from llha_cli.batch import folder_images

            if args.K is None:
                ap.error("--folder needs --K")
            paths, K, source = folder_images(args.folder), args.K, str(args.folder)
        else:
            paths, K, source = frames(tmp)
        if args.mapping:
            from itertools import combinations

            from llha_cli.defaults import (
                MAPPING_CANDIDATES,
                MAPPING_MAX_KEYPOINTS,
                MAPPING_NN_SEARCH,
                MAPPING_RANSAC_ITERATIONS,
            )

            paths = paths[: args.images]
            pairs = [PairSpec(a.name, b.name, a, b) for a, b in combinations(paths, 2)]
            matcher = Matcher(max_keypoints=MAPPING_MAX_KEYPOINTS, nn_search=MAPPING_NN_SEARCH,
                              candidates=MAPPING_CANDIDATES, ransac_iterations=MAPPING_RANSAC_ITERATIONS)  # fmt: skip
            source += f", the first {len(paths)}, every pair, mapping settings"
        else:
            pairs = [PairSpec(a.name, b.name, a, b) for a, b in zip(paths, paths[1:])]
            matcher = Matcher()
        intr = load_intrinsics(K)
        reference = {}
        sequential = None
        if not args.mapping:
            t = time.perf_counter()
            for p in pairs:  # the sequential reference, through the public one-pair API
                doc = comparable(matcher.match(p.path1, p.path2, intr).to_dict())
                reference[doc["image1"]["name"], doc["image2"]["name"]] = doc
            sequential = len(pairs) / (time.perf_counter() - t)
            print(f"sequential Matcher.match: {sequential:5.2f} pairs/s (each image extracted twice, no overlap)")
        runs = [(engine, mode, w) for engine in args.engines for w in args.workers
                for mode in (args.local_modes if engine == "local" else ["actors"])]  # fmt: skip
        if args.mapping:  # the reference: one thread, first
            runs = [("local", "threads", 1)] + [r for r in runs if r != ("local", "threads", 1)]
        ray_started = False
        for engine, mode, workers in runs:
            if engine == "ray" and not ray_started:
                from llha_cli.engines.ray_cluster import connect

                t = time.perf_counter()
                cpus = int(connect(None).get("CPU", 0))
                print(f"ray: local cluster of {cpus} CPUs started in {time.perf_counter() - t:.1f} s")
                ray_started = True
            rates = []
            same = True
            for r in range(args.repeats):
                out = tmp / f"out_{engine}_{mode}_{workers}_{r}"
                out.mkdir()
                t = time.perf_counter()
                report = run_batch(matcher, pairs, out, intr, workers=workers, engine=engine,
                                   processes=None if engine == "ray" else mode == "processes")  # fmt: skip
                rates.append(len(pairs) / (time.perf_counter() - t))
                assert report.ok == len(pairs), report.failures
                docs = [comparable(json.loads(f.read_text())) for f in sorted(out.glob("*__*.json"))]
                if args.mapping and not reference:
                    reference = {(d["image1"]["name"], d["image2"]["name"]): d for d in docs}
                for doc in docs:
                    ref = reference.get((doc["image1"]["name"], doc["image2"]["name"]), {})
                    if doc != ref:
                        if same:
                            print(
                                f"  {doc['image1']['name']} differs in: {[k for k in doc if doc.get(k) != ref.get(k)]}"
                            )
                        same = False
            row = {"engine": engine, "mode": mode, "workers": workers, "pairs_per_s": statistics.median(rates),
                   "runs": rates, "identical_to_reference": same}  # fmt: skip
            rows.append(row)
            print(
                f"{engine} {mode} workers {workers}: {row['pairs_per_s']:5.2f} pairs/s, "
                f"{1000 / row['pairs_per_s']:4.0f} ms per pair  (runs: {', '.join(f'{x:.2f}' for x in rates)})  "
                f"results identical to the reference: {same}",
                flush=True,
            )
    local = [r["pairs_per_s"] for r in rows if r["engine"] == "local"]
    remote = [r["pairs_per_s"] for r in rows if r["engine"] == "ray"]
    if local and remote:
        print(
            f"ray overhead per pair on this machine: {1000 * (1 / max(remote) - 1 / max(local)):.0f} ms "
            f"(best ray {max(remote):.2f} vs best local {max(local):.2f} pairs/s)"
        )
    print(f"{len(pairs)} pairs of {source}, {os.cpu_count()} cores, Python {sys.version.split()[0]}")
    if args.json:
        args.json.write_text(
            json.dumps({"source": source, "sequential_pairs_per_s": sequential, "rows": rows}, indent=1) + "\n"
        )


if __name__ == "__main__":
    main()
