"""Training throughput: seconds per Adam step of the ``cpu`` profile on synthetic pairs,
by torch threads and the cap on matches per pair (batch 16, essential loss on).

    python benchmarks/bench_train_step.py [--steps 10] [--threads 1 2] [--max-matches 500 1000]

Prints one row per setting (median of ``--steps`` steps after 2 warm-up steps).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import numpy as np
import torch

from llha_cli.data.synthetic import generate_pair
from llha_cli.model import build_model
from llha_cli.training import TrainConfig, make_batch, train_step


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--max-matches", type=int, nargs="+", default=[500, 1000])
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    records = [generate_pair(rng) for _ in range(32)]
    print(f"{'threads':>7} {'max N':>6} {'s/step':>7} {'steps/min':>9}")
    for threads in args.threads:
        torch.set_num_threads(threads)
        for n in args.max_matches:
            cfg = dataclasses.replace(TrainConfig(), max_matches=n, threads=threads)
            torch.manual_seed(0)
            model = build_model("cpu")
            opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
            times = []
            for i in range(args.steps + 2):
                r = np.random.default_rng([0, i])
                batch = make_batch(records, r.choice(len(records), cfg.batch_size), cfg, r)
                t0 = time.perf_counter()
                train_step(model, opt, batch, alpha=0.1)
                if i >= 2:
                    times.append(time.perf_counter() - t0)
            s = statistics.median(times)
            print(f"{threads:>7} {n:>6} {s:>7.3f} {60 / s:>9.1f}", flush=True)


if __name__ == "__main__":
    main()
