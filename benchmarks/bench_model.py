"""Network forward time and peak memory per profile and N (batch 1, CPU).

    python benchmarks/bench_model.py [--profiles paper cpu] [--n 1000 2000 4000 8000]
                                     [--threads 2] [--json benchmarks/model_speed.json]

Each (profile, N) runs in a fresh subprocess so that the peak resident-memory delta
(``ru_maxrss`` after the forward minus before it) belongs to that forward alone. Time
is the median of ``--repeats`` forwards after two warm-ups, eight-point included.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

CHILD = r"""
import json, resource, statistics, sys, time
import torch
from llha_cli.model import build_model, count_parameters
profile, n, threads, repeats = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
torch.set_num_threads(threads)
torch.manual_seed(0)
model = build_model(profile).eval()
s = model.config.side_channels
corr = torch.rand(1, n, 4) * 2 - 1
side = torch.rand(1, n, s) if s else None
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
times = []
with torch.inference_mode():
    for i in range(repeats + 2):
        t = time.perf_counter()
        model(corr, side)
        if i >= 2:
            times.append(time.perf_counter() - t)
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"profile": profile, "n": n, "parameters": count_parameters(model),
                  "forward_ms": 1000 * statistics.median(times), "peak_mem_mb": (after - before) / 1024}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profiles", nargs="+", default=["paper", "cpu"])
    ap.add_argument("--n", nargs="+", type=int, default=[1000, 2000, 4000, 8000])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    rows = []
    print(f"{'profile':8} {'params':>10} {'N':>6} {'forward ms':>11} {'peak MB':>8}")
    for p in args.profiles:
        for n in args.n:
            out = subprocess.run(
                [sys.executable, "-c", CHILD, p, str(n), str(args.threads), str(args.repeats)],
                capture_output=True,
                text=True,
                check=True,
            )
            row = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append(row)
            print(
                f"{p:8} {row['parameters']:>10,} {n:>6} {row['forward_ms']:>11.1f} {row['peak_mem_mb']:>8.0f}",
                flush=True,
            )
    if args.json:
        args.json.write_text(json.dumps({"threads": args.threads, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
