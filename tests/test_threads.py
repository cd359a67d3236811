"""The same bits whatever the thread counts: the Python API in subprocesses under 1, 2
and 4 BLAS / OpenMP / torch threads, compared with each other."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from llha_cli.threads import single_threaded_kernels

# Prints one digest per mode of every array a user reads (scores, masks, E, R, t).
PROBE = r"""
import hashlib, json, sys
import numpy as np
from llha_cli import Matcher
example, weights, backend = sys.argv[1:4]
if backend == "torch":
    import torch
    torch.set_num_threads(int(sys.argv[4]))
out = {}
for robust, nn in (("auto", "exact"), ("none", "exact"), ("magsac", "exact"), ("auto", "approximate")):
    m = Matcher(weights=weights, robust=robust, backend=backend, nn_search=nn, max_keypoints=4000)
    r = m.match(f"{example}/leuvenA.jpg", f"{example}/leuvenB.jpg", K1=f"{example}/K.txt")
    h = hashlib.sha256()
    for a in (r.scores, r.network_inliers, r.inliers, r.E, r.R, r.t):
        h.update(np.ascontiguousarray(a).tobytes())
    out[robust + "/" + nn] = h.hexdigest()
print(json.dumps(out))
"""


def _probe(example_dir, weights, threads: int, backend: str = "numpy") -> dict:
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    env.update({"OPENBLAS_NUM_THREADS": str(threads), "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)})
    out = subprocess.run(
        [sys.executable, "-c", PROBE, str(example_dir), str(weights), backend, str(threads)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_python_api_is_bitwise_the_same_at_every_thread_count(example_dir, backend):
    from llha_cli.checkpoint import default_weights_path

    results = {n: _probe(example_dir, default_weights_path(), n, backend) for n in (1, 2, 4)}
    assert results[1] == results[2] == results[4], results


def test_the_limit_is_reference_counted_and_restored():
    from threadpoolctl import threadpool_info

    def blas_threads():
        return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]

    before = blas_threads()
    with single_threaded_kernels():
        with single_threaded_kernels():
            assert set(blas_threads()) == {1}
        assert set(blas_threads()) == {1}  # the inner exit does not lift it under the outer caller
    assert blas_threads() == before


def test_products_inside_the_limit_do_not_depend_on_the_callers_threads():
    from threadpoolctl import threadpool_limits

    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(300, 129)).astype(np.float32), rng.normal(size=(129, 3000)).astype(np.float32)
    digests = set()
    for n in (1, 2, 4):
        with threadpool_limits(n):
            with single_threaded_kernels():
                digests.add(hashlib.sha256((a @ b).tobytes()).hexdigest())
    assert len(digests) == 1


def test_the_kernels_run_on_one_blas_thread_in_any_python_thread():
    """The batch engine's threads enter the kernels too. threadpoolctl 3.8 ignores an
    OpenBLAS limit set by another Python thread than the first that set one (here the main
    thread), which left the engine's threads on every BLAS thread: a pair's scores then
    depended on the thread it ran in."""
    import threading

    from threadpoolctl import threadpool_info, threadpool_limits

    def blas_threads() -> list[int]:
        return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]

    with threadpool_limits(limits=2, user_api="blas"):  # the main thread now controls OpenBLAS
        with single_threaded_kernels():
            assert set(blas_threads()) == {1}
        seen: list[list[int]] = []

        def in_a_thread():
            with single_threaded_kernels():
                seen.append(blas_threads())
            seen.append(blas_threads())

        t = threading.Thread(target=in_a_thread)
        t.start()
        t.join()
        assert set(seen[0]) == {1}
        assert seen[1] == blas_threads()  # the user's setting back afterwards
