"""``llha batch --engine ray``: the same batch spread over a Ray cluster.

Work split: SIFT of each image is one Ray task (once per image, features kept in the
object store until the image's last pair is matched); pairs go to ``workers`` actors that
each hold a loaded :class:`~llha_cli.pipeline.Matcher` (the network is loaded once per
actor). Actors return :class:`~llha_cli.batch.PairOutcome` objects and the driver
(:func:`llha_cli.batch.run_batch`) writes every file, so result files, ``summary.jsonl``,
resume and the COLMAP database are those of the local engine, whatever the cluster's
file systems. A killed worker is restarted by Ray and its pairs retried (up to
:data:`RETRIES` times); a pair that still fails is recorded as failed.

Images must be readable at the same paths on every node (a shared file system); the
checkpoint travels through the object store when a node does not have it.
"""

from __future__ import annotations

import atexit
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from ..errors import first_line
from ..extraction import extract_features
from ..matcher_config import MatcherConfig
from ..nn_index import build_cell_index
from ..pipeline import Matcher
from .base import PAIR_ERRORS, EngineError, EngineJob, ImageUses, PairOutcome, PairSpec, PairTask, run_pair

try:
    import ray
except ImportError:  # the optional extra; ray_engine() says so in one line
    ray = None


def worker_env() -> dict:
    """One BLAS / OpenMP thread per task and actor: each holds one Ray CPU. (Results do not
    depend on it: llha's kernels run on one thread anyway, :mod:`llha_cli.threads`.)"""
    return {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


IN_FLIGHT_PER_ACTOR = 4  # pairs queued on each actor: keeps them busy, bounds object-store use
RETRIES = 3  # restarts of a dead actor / retries of its pairs and of SIFT tasks; then the pair fails


@dataclass
class _Failed:
    """An image whose features could not be extracted, with the one-line reason."""

    reason: str


def _extract(path: str, name: str, extraction: dict, approximate: bool = False):
    """One image's features, with their cell index when the search is approximate (built
    here once, not in every pair's actor call)."""
    import cv2

    cv2.setNumThreads(1)
    try:
        features = extract_features(Path(path), name=name, keep_image=False, **extraction)
    except PAIR_ERRORS as e:
        return _Failed(first_line(e))
    if approximate:
        features.cell_index = build_cell_index(features.descriptors)
    return features


class _PairWorker:
    """A Ray actor holding one loaded Matcher."""

    def __init__(self, options: dict, weights_path: str, weights_sha256: str, weights_bytes):
        import cv2

        from ..checkpoint import file_sha256

        cv2.setNumThreads(1)
        path = Path(weights_path)
        if not (path.is_file() and file_sha256(path) == weights_sha256):  # this node lacks the file
            blob = ray.get(weights_bytes[0])  # wrapped in a list so Ray does not fetch it unasked
            fd, tmp = tempfile.mkstemp(suffix=".safetensors")
            with os.fdopen(fd, "wb") as f:
                f.write(blob)
            atexit.register(os.unlink, tmp)
            path = Path(tmp)
        self.matcher = Matcher(MatcherConfig.from_dict({**options, "weights": str(path)}))
        self.matcher.weights = Path(weights_path)  # reported as on the driver

    def pid(self) -> int:
        return os.getpid()

    def run(self, index: int, pair: PairSpec, f1, f2, task: PairTask, want_descriptors: bool) -> PairOutcome:
        for f in (f1, f2):
            if isinstance(f, _Failed):
                return PairOutcome(index, reason=f.reason)
        return run_pair(self.matcher, task, index, pair, f1, f2, want_descriptors)


def connect(address: str | None, num_cpus: int | None = None) -> dict:
    """Join the Ray cluster at ``address`` (``auto``: the one started on this machine with
    ``ray start``), or start a local one on this machine's cores when None; returns the
    cluster's resources. Raises :class:`EngineError` with a one-line reason."""
    if ray is None:
        raise EngineError("--engine ray needs the optional extra: pip install 'llha[ray]'")
    if not ray.is_initialized():
        if address not in (None, "auto"):
            _check_reachable(address)
        kwargs = {"log_to_driver": False, "logging_level": "ERROR", "runtime_env": {"env_vars": worker_env()}}
        if address is None:
            kwargs.update(include_dashboard=False, num_cpus=num_cpus)
        try:
            ray.init(address=address, **kwargs)
        except Exception as e:  # ConnectionError, AuthenticationError, RuntimeError...: all one line
            where = f"the Ray cluster at {address}" if address else "a local Ray cluster"
            raise EngineError(f"cannot connect to {where}: {first_line(e)}") from None
    return ray.cluster_resources()


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail fast on a HOST:PORT nobody answers at (Ray itself retries for minutes)."""
    import socket

    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise EngineError(f"--address {address!r}: expected auto or HOST:PORT (e.g. 10.0.0.5:6379)")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise EngineError(f"cannot reach the Ray cluster at {address}: {e.strerror or e}") from None


def ray_engine(job: EngineJob) -> Iterator[PairOutcome]:
    """The job's pairs on Ray, outcomes in pair order (see the module doc).
    ``job.workers``: matcher actors (default: half the cluster's CPUs, the other half runs
    SIFT tasks). Connects and starts the actors before returning, so a cluster that
    cannot be used fails here (:class:`EngineError`), before any output is written."""
    matcher, workers = job.matcher, job.workers
    resources = connect(job.address)
    cpus = int(resources.get("CPU", 0))
    if cpus < 2:
        raise EngineError(
            f"the Ray cluster has {cpus} CPU(s): --engine ray needs at least 2 (one matcher actor, "
            "one for SIFT tasks); use the local engine"
        )
    # an actor holds a CPU for its lifetime: leave at least one for the SIFT tasks
    n_actors = min(max(1, workers if workers else cpus // 2), cpus - 1)
    gpus = 1 if str(matcher.device).startswith("cuda") else 0
    if gpus and resources.get("GPU", 0) < 1:
        raise EngineError(f"--device {matcher.device}: the Ray cluster has no GPU")
    from ..checkpoint import file_sha256

    extract = ray.remote(num_cpus=1, max_retries=RETRIES)(_extract)
    worker_cls = ray.remote(num_cpus=1, num_gpus=gpus, max_restarts=RETRIES, max_task_retries=RETRIES)(_PairWorker)
    weights_ref = ray.put(Path(matcher.weights).read_bytes())
    actors = [
        worker_cls.remote(matcher.config.to_dict(), str(matcher.weights), file_sha256(matcher.weights), [weights_ref])
        for _ in range(n_actors)
    ]
    return _outcomes(job, actors, extract)


def _outcomes(job: EngineJob, actors, extract) -> Iterator[PairOutcome]:
    matcher, indices, task, want_descriptors = job.matcher, job.indices, job.task, job.want_descriptors
    approximate = matcher.config.nn_search == "approximate"
    n_actors = len(actors)
    todo = job.todo
    uses = ImageUses(todo)
    features: dict[str, object] = {}
    in_flight: dict[int, object] = {}
    window = IN_FLIGHT_PER_ACTOR * n_actors

    def features_of(path: Path):
        key = str(path)
        if key not in features:
            features[key] = extract.remote(key, uses.names[key], matcher.config.extraction, approximate)
        return features[key]

    def submit(k: int) -> None:
        pair = todo[k]
        f1, f2 = features_of(pair.path1), features_of(pair.path2)
        actor = actors[k % n_actors]
        in_flight[k] = actor.run.remote(indices[k], pair, f1, f2, task, want_descriptors)

    submitted = 0
    try:
        for k, pair in enumerate(todo):
            while submitted < len(todo) and submitted < k + window:
                submit(submitted)
                submitted += 1
            try:
                outcome = ray.get(in_flight.pop(k))
            except ray.exceptions.RayError as e:
                outcome = PairOutcome(indices[k], reason=f"ray: {first_line(e)}")
            for key in uses.done_with(pair):
                features.pop(key, None)  # the object store frees it once no task holds it
            yield outcome
    finally:
        for ref in in_flight.values():
            ray.cancel(ref, force=False)
        for actor in actors:
            ray.kill(actor)
