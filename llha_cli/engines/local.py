"""``llha batch --engine local``: this machine. SIFT on threads of this process a few pairs
ahead; the pairs matched in ``workers`` worker processes (or, for a handful of pairs, on
threads of this process).

Why processes: the per-pair work (the cell search, the numpy network, the pose) is many
small array operations between which Python holds the GIL, so two pair threads do not
keep two cores busy. Measured in 0.11 with the mapping settings on 2 cores
(``benchmarks/batch_lounge_0.11.txt``, ``python benchmarks/bench_batch.py --mapping --folder
... --local-modes threads processes``): 435 pairs of 30 lounge images, 148 ms a pair on two
threads against 101 ms in two processes, identical results; on KITTI frames, whose pairs
hold fewer matches, 95 against 92 ms (``batch_mapping_0.11.txt``). OpenCV's SIFT releases
the GIL, so it stays on threads here, and each image's features go to the workers once,
through a scratch file (its cell index built before it is written).
"""

from __future__ import annotations

import itertools
import multiprocessing
import os
import shutil
import tempfile
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import cv2

from ..matcher_config import MatcherConfig
from ..nn_index import build_cell_index
from ..pipeline import Matcher
from ..scoring import load_image_features, save_image_features
from .base import PAIR_ERRORS, EngineJob, ImageUses, PairOutcome, PairSpec, PairTask, first_line, run_pair

PROCESS_MIN_PAIRS = 16  # fewer pairs than this run on threads: starting workers (~1 s) would cost more
WORKER_FEATURE_CACHE = 16  # images a worker keeps loaded (an exhaustive batch reuses image 1 for a run of pairs)


class FeatureStore:
    """SIFT of each image computed once, on ``workers`` threads, a few pairs ahead of use,
    and dropped after the image's last pair (memory stays bounded for long sequences);
    ``ready``: images already extracted (by path), taken as they are (the dict is emptied; those
    not in ``pairs`` are dropped)."""

    def __init__(self, matcher: Matcher, pairs: list[PairSpec], workers: int, lookahead: int, ready=None):
        self.matcher = matcher
        self.pairs = pairs
        self.uses = ImageUses(pairs)
        self.pool = ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="llha-sift")
        self.futures: dict[str, Future] = {}
        self.submitted: set[str] = set()
        self.lookahead = max(1, lookahead)
        self.lock = threading.Lock()  # pairs on several threads get and release images
        while ready:  # emptied: the store alone holds them, and drops each after its image's last pair
            key, features = ready.popitem()
            if self.uses.names.get(key, object()) == features.name:
                self.submitted.add(key)
                self.futures[key] = done = Future()
                done.set_result(features)

    def _submit(self, key: str) -> None:
        with self.lock:
            if key not in self.submitted:
                self.submitted.add(key)
                self.futures[key] = self.pool.submit(self.matcher.extract, Path(key), self.uses.names[key], False)

    def prefetch(self, index: int) -> None:
        for q in self.pairs[index : index + self.lookahead]:
            for p in (q.path1, q.path2):
                self._submit(str(p))

    def get(self, path: Path):
        key = str(path)
        self._submit(key)
        with self.lock:
            future = self.futures[key]
        return future.result()

    def release(self, pair: PairSpec) -> list[str]:
        """Count ``pair`` as done; the images (path keys) it was the last pair of are dropped and returned."""
        with self.lock:
            keys = self.uses.done_with(pair)
            for key in keys:
                self.futures.pop(key, None)
        return keys

    def drop(self, key: str) -> None:
        """Forget an image's features (:class:`FeatureFiles` wrote them out)."""
        with self.lock:
            self.futures.pop(key, None)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


def local_engine(job: EngineJob) -> Iterator[PairOutcome]:
    """The pairs ``indices`` (in order) on this machine: SIFT on ``workers`` threads (default
    2) a few pairs ahead (:class:`FeatureStore`), pairs matched in ``workers`` processes
    (:func:`process_outcomes`) when ``job.processes`` says so or, when it is None, there are
    at least :data:`PROCESS_MIN_PAIRS` and the matcher runs on the CPU, else on ``workers``
    threads (:func:`thread_outcomes`); outcomes
    in pair order (``job.address`` is the Ray engine's and is ignored here). Each pair's
    result depends only on its two images and the settings, not on where it ran."""
    workers = job.workers or 2
    processes = job.processes
    if processes is None:
        processes = workers > 1 and len(job.indices) >= PROCESS_MIN_PAIRS and str(job.matcher.device) == "cpu"
    if processes:
        return process_outcomes(job, workers)
    return thread_outcomes(job)


def thread_outcomes(job: EngineJob) -> Iterator[PairOutcome]:
    """:func:`local_engine` with the pairs on ``workers`` threads of this process.

    Every stage runs single-threaded meanwhile (OpenCV, the NN search, BLAS): the pairs
    themselves keep the cores busy, and nested thread pools only fought over them
    (50 KITTI pairs on 2 cores: 6.8 against 6.4 pairs/s). Matching on one thread left a
    core idle once every image's SIFT was done, which is most of an exhaustive batch.
    Each pair's result depends only on its two images and the settings, not on the thread."""
    matcher, task, workers = job.matcher, job.task, job.workers or 2
    todo = job.todo
    store = FeatureStore(matcher, todo, workers, lookahead=2 * workers + 2, ready=job.ready)
    cv_threads, match_threads = cv2.getNumThreads(), matcher.match_threads
    if workers > 1:
        cv2.setNumThreads(1)
        matcher.match_threads = 1

    def one_pair(i: int, pair: PairSpec) -> PairOutcome:
        try:
            f1, f2 = store.get(pair.path1), store.get(pair.path2)
        except PAIR_ERRORS as e:
            return PairOutcome(i, reason=first_line(e))
        else:
            return run_pair(matcher, task, i, pair, f1, f2, job.want_descriptors)
        finally:
            store.release(pair)

    pairs_pool = ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="llha-pair")
    in_flight: deque[Future] = deque()
    try:
        for k, (i, pair) in enumerate(zip(job.indices, todo)):
            store.prefetch(k)
            in_flight.append(pairs_pool.submit(one_pair, i, pair))
            if len(in_flight) > workers:
                yield in_flight.popleft().result()
        while in_flight:
            yield in_flight.popleft().result()
    finally:
        pairs_pool.shutdown(wait=True, cancel_futures=True)
        store.close()
        cv2.setNumThreads(cv_threads)
        matcher.match_threads = match_threads


# -- pairs in worker processes ---------------------------------------------------------
_WORKER: dict = {}  # in a worker process: its Matcher and its loaded features


PARENT_CHECK_S = 1.0  # how often a worker looks whether the batch that started it still runs


def _exit_with_parent(parent: int) -> None:
    """A worker's watch: when the batch process is gone (killed: no shutdown reached the
    pool), exit instead of idling on, holding a matcher's memory."""
    while os.getppid() == parent:
        time.sleep(PARENT_CHECK_S)
    os._exit(1)


def _init_worker(options: dict, parent: int) -> None:
    """A worker's start: ``parent`` is the batch process's id, passed in (a worker that
    starts after the batch was killed already has another parent)."""
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True, name="llha-parent-watch").start()
    cv2.setNumThreads(1)
    matcher = Matcher(MatcherConfig.from_dict(options))
    matcher.match_threads = 1
    _WORKER.update(matcher=matcher, features=OrderedDict())


def _worker_features(path: str):
    cache = _WORKER["features"]
    if path in cache:
        cache.move_to_end(path)
        return cache[path]
    features = load_image_features(path)
    cache[path] = features
    while len(cache) > WORKER_FEATURE_CACHE:
        cache.popitem(last=False)
    return features


def _worker_pair(index: int, pair: PairSpec, file1: str, file2: str, task: PairTask) -> PairOutcome:
    matcher = _WORKER["matcher"]
    try:
        features1, features2 = _worker_features(file1), _worker_features(file2)
    except (OSError, ValueError) as e:  # a scratch file gone or damaged (a full or cleaned $TMPDIR): this pair fails
        return PairOutcome(index, reason=f"{pair.name1} / {pair.name2}: scratch features unreadable: {first_line(e)}")
    return run_pair(matcher, task, index, pair, features1, features2, False)


class FeatureFiles:
    """Each image's features (:class:`FeatureStore`) written once into a scratch folder for
    the worker processes (under ``$TMPDIR``; about 8 MB an image at 8000 keypoints), with
    their cell index when the search is approximate; a file is removed after the image's
    last pair. Unless ``keep`` (a COLMAP database wants the descriptors), this process then
    drops its copy."""

    def __init__(self, store: FeatureStore, approximate: bool, keep: bool):
        self.store = store
        self.approximate = approximate
        self.keep = keep
        self.dir = Path(tempfile.mkdtemp(prefix="llha-features-"))
        self.files: dict[str, Future] = {}
        # file names never reused: a worker caches features by file name, and an image released
        # while later ones are still being written must not hand its name to a new image
        self.numbers = itertools.count()
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="llha-feature-file")
        self.lock = threading.Lock()

    def _write(self, key: str, number: int) -> str:
        features = self.store.get(Path(key))  # raises the image's error, recorded by the pair
        if self.approximate and features.cell_index is None:
            features.cell_index = build_cell_index(features.descriptors)
        path = self.dir / f"{number}.npy"
        save_image_features(path, features)
        if not self.keep:
            self.store.drop(key)
        return str(path)

    def file_of(self, path: Path) -> Future:
        key = str(path)
        with self.lock:
            if key not in self.files:
                self.files[key] = self.pool.submit(self._write, key, next(self.numbers))
            return self.files[key]

    def release(self, pair: PairSpec) -> None:
        for key in self.store.release(pair):
            with self.lock:
                done = self.files.pop(key, None)
            if done is not None and done.done() and done.exception() is None:
                Path(done.result()).unlink(missing_ok=True)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)
        shutil.rmtree(self.dir, ignore_errors=True)


def _pair_future(pool: ProcessPoolExecutor, files: FeatureFiles, index: int, pair: PairSpec, task: PairTask):
    """Once both images' feature files are written, the pair submitted to a worker (its
    future); the pair's outcome at once when an image failed."""
    try:
        file1, file2 = files.file_of(pair.path1).result(), files.file_of(pair.path2).result()
    except PAIR_ERRORS as e:
        return PairOutcome(index, reason=first_line(e))
    return pool.submit(_worker_pair, index, pair, file1, file2, task)


def _outcome_of(submitted: Future, index: int) -> PairOutcome:
    try:
        inner = submitted.result()
        return inner if isinstance(inner, PairOutcome) else inner.result()
    except BrokenProcessPool as e:  # a worker was killed (out of memory, a signal): the rest fail too
        return PairOutcome(index, reason=f"worker process died: {first_line(e)}")


def process_outcomes(job: EngineJob, workers: int) -> Iterator[PairOutcome]:
    """:func:`local_engine` with the pairs in ``workers`` processes (spawned: this process
    runs threads), each holding a :class:`~llha_cli.pipeline.Matcher` built from the job's
    config; the descriptors a COLMAP database wants are attached here, not sent back."""
    matcher, task, todo = job.matcher, job.task, job.todo
    store = FeatureStore(matcher, todo, workers, lookahead=2 * workers + 2, ready=job.ready)
    files = FeatureFiles(store, matcher.config.nn_search == "approximate", job.want_descriptors)
    options = {**matcher.config.to_dict(), "weights": str(matcher.weights)}
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_init_worker, initargs=(options, os.getpid()))  # fmt: skip
    submitter = ThreadPoolExecutor(max_workers=1, thread_name_prefix="llha-submit")  # waits for SIFT, in order
    cv_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # SIFT on `workers` threads here, beside the worker processes
    window = 4 * workers  # pairs submitted ahead: keeps the workers busy, bounds the feature files
    in_flight: dict[int, Future] = {}
    try:
        submitted = 0
        for k, pair in enumerate(todo):
            store.prefetch(k)
            while submitted < min(len(todo), k + window):
                in_flight[submitted] = submitter.submit(_pair_future, pool, files, job.indices[submitted],
                                                        todo[submitted], task)  # fmt: skip
                submitted += 1
            outcome = _outcome_of(in_flight.pop(k), job.indices[k])
            if job.want_descriptors and outcome.result is not None:
                outcome.descriptors = (
                    store.get(pair.path1).descriptor_bytes(),
                    store.get(pair.path2).descriptor_bytes(),
                )
            files.release(pair)
            yield outcome
    finally:
        submitter.shutdown(wait=True, cancel_futures=True)
        pool.shutdown(wait=True, cancel_futures=True)
        files.close()
        store.close()
        cv2.setNumThreads(cv_threads)
