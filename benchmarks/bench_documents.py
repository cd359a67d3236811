"""What writing one pair's result document costs: ``json.dumps`` over ``to_dict()``'s lists
(llha before 0.12) against :func:`llha_cli.io.results.dumps_json` over
:func:`~llha_cli.io.results.result_document` (orjson, numpy arrays as they are), on the same
result, in one process.

    python benchmarks/bench_documents.py [--keypoints 8000] [--repeats 20]

The pair: the first two lounge images of ``../shared/data/scenes`` when present (the mapping
budget fills there), else the bundled example pair. Prints milliseconds per document (median
of ``--repeats``), the bytes of each, and whether both read back to the same values (the
float32 arrays compared as float32).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from llha_cli import Matcher
from llha_cli.io.results import dumps_json, result_document

ROOT = Path(__file__).resolve().parents[1]
LOUNGE = ROOT.parent / "shared" / "data" / "scenes" / "scodive_lounge" / "images"
FLOAT32 = ("keypoints1", "keypoints2", "scores")


def timed(fn, repeats: int) -> tuple[float, object]:
    out = fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keypoints", type=int, default=8000)
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    if LOUNGE.is_dir():
        a, b = sorted(LOUNGE.glob("*.jpg"))[:2]
    else:
        a, b = ROOT / "examples" / "leuven" / "leuvenA.jpg", ROOT / "examples" / "leuven" / "leuvenB.jpg"
    result = Matcher(max_keypoints=args.keypoints).match(a, b)
    old_ms, old = timed(lambda: json.dumps(result.to_dict()), args.repeats)
    new_ms, new = timed(lambda: dumps_json(result_document(result)), args.repeats)
    d_old, d_new = json.loads(old), json.loads(new)
    same = all(
        np.array_equal(np.asarray(d_old[k], np.float32), np.asarray(d_new[k], np.float32))
        if k in FLOAT32
        else d_old[k] == d_new[k]
        for k in d_old
        if k != "timings"
    )
    print(f"{a.name} / {b.name}: {result.counts()['keypoints1']} and {result.counts()['keypoints2']} keypoints, "
          f"{result.num_matches} matches")  # fmt: skip
    print(f"json.dumps(result.to_dict()):             {old_ms:6.1f} ms, {len(old.encode()):8d} bytes")
    print(f"dumps_json(result_document(result)):      {new_ms:6.1f} ms, {len(new.encode()):8d} bytes")
    print(f"same values: {same}; {old_ms / new_ms:.0f}x faster")


if __name__ == "__main__":
    main()
