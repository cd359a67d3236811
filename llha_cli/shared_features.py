"""Each image's SIFT computed once for a whole ``llha batch``: self-calibration reads the
strongest keypoints of the images it fits (:meth:`~llha_cli.scoring.ImageFeatures.strongest`)
and the pairs start from the same features instead of extracting those images again.

The features are exactly what the batch's own extraction gives (same settings, same names,
decoded image dropped), so a batch's results do not depend on whether they were shared.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from concurrent.futures import Future
from pathlib import Path
from typing import Any

from .extraction import extract_features
from .scoring import ImageFeatures


class SharedFeatures:
    """SIFT of the images of ``pairs`` with ``extraction``
    (:attr:`~llha_cli.matcher_config.MatcherConfig.extraction`), each computed once on first
    use; thread-safe. ``pairs``: objects with ``path1``, ``path2`` and, as a batch's
    :class:`~llha_cli.engines.base.PairSpec`, the names ``name1``, ``name2``. An image that
    fails raises its error on every use and is not handed on."""

    def __init__(self, pairs: Sequence, extraction: dict[str, Any]):
        self.extraction = dict(extraction)
        self.names = {str(p): getattr(q, n, None) for q in pairs for p, n in ((q.path1, "name1"), (q.path2, "name2"))}
        self._futures: dict[str, Future] = {}
        self._lock = threading.Lock()

    def __call__(self, path: str | Path) -> ImageFeatures:
        key = str(path)
        with self._lock:
            future = self._futures.get(key)
            owner = future is None
            if owner:
                future = self._futures[key] = Future()
        if owner:
            try:
                future.set_result(
                    extract_features(Path(key), name=self.names.get(key), keep_image=False, **self.extraction)
                )
            except BaseException as e:  # every caller of this image gets it (an interrupt too, then it goes on)
                future.set_exception(e)
                if not isinstance(e, Exception):
                    raise
        return future.result()

    def take(self) -> dict[str, ImageFeatures]:
        """The features extracted so far that succeeded, by path, handed over: this object
        forgets them all (the taker's memory policy applies from here on)."""
        with self._lock:
            done, self._futures = self._futures, {}
        return {k: f.result() for k, f in done.items() if f.done() and f.exception() is None}
