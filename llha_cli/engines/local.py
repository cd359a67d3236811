"""``llha batch --engine local``: this process, SIFT on threads a few pairs ahead, pairs
matched on as many threads."""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import cv2

from ..pipeline import Matcher
from .base import PAIR_ERRORS, EngineJob, ImageUses, PairOutcome, PairSpec, first_line, run_pair


class FeatureStore:
    """SIFT of each image computed once, on ``workers`` threads, a few pairs ahead of use,
    and dropped after the image's last pair (memory stays bounded for long sequences)."""

    def __init__(self, matcher: Matcher, pairs: list[PairSpec], workers: int, lookahead: int):
        self.matcher = matcher
        self.pairs = pairs
        self.uses = ImageUses(pairs)
        self.pool = ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="llha-sift")
        self.futures: dict[str, Future] = {}
        self.submitted: set[str] = set()
        self.lookahead = max(1, lookahead)
        self.lock = threading.Lock()  # pairs on several threads get and release images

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

    def release(self, pair: PairSpec) -> None:
        with self.lock:
            for key in self.uses.done_with(pair):
                self.futures.pop(key, None)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


def local_engine(job: EngineJob) -> Iterator[PairOutcome]:
    """The pairs ``indices`` (in order) on this machine: SIFT on ``workers`` threads (default
    2) a few pairs ahead (:class:`FeatureStore`), pairs matched on ``workers`` threads too,
    outcomes in pair order (``job.address`` is the Ray engine's and is ignored here).

    Every stage runs single-threaded meanwhile (OpenCV, the NN search, BLAS): the pairs
    themselves keep the cores busy, and nested thread pools only fought over them
    (50 KITTI pairs on 2 cores: 6.8 against 6.4 pairs/s). Matching on one thread left a
    core idle once every image's SIFT was done, which is most of an exhaustive batch.
    Each pair's result depends only on its two images and the settings, not on the thread."""
    matcher, task, workers = job.matcher, job.task, job.workers or 2
    todo = job.todo
    store = FeatureStore(matcher, todo, workers, lookahead=2 * workers + 2)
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
