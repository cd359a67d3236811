"""What both batch engines share: the pair and task types, the outcome an engine returns,
the errors a pair may fail with, and the per-image bookkeeping (how many of an image's
pairs are still to come, so that its features are dropped after the last one)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..camera import Intrinsics
from ..defaults import DEFAULT_REGISTER_THRESHOLD_PX, MAPPING_DATABASE_INLIERS
from ..errors import LlhaError, first_line
from ..pipeline import Matcher, MatchResult

# What a pair can fail with and the batch still go on (all one-line messages): llha's own
# errors, I/O, OpenCV on a degenerate input and numpy's LinAlgError on degenerate
# geometry. Anything else is a bug and is raised.
PAIR_ERRORS = (LlhaError, OSError, cv2.error, np.linalg.LinAlgError)


@dataclass
class PairSpec:
    """One pair of a batch: names (relative to the image root, posix), paths, optional K."""

    name1: str
    name2: str
    path1: Path
    path2: Path
    K1: Intrinsics | None = None
    K2: Intrinsics | None = None
    line: int | None = None


@dataclass(frozen=True)
class PairTask:
    """What to do with each pair: ``match`` (relative pose, with ``K1`` / ``K2`` unless the
    pair has its own) or ``register`` (a 2D ``model``, ``threshold_px``)."""

    kind: str = "match"
    K1: Intrinsics | None = None
    K2: Intrinsics | None = None
    model: str = "homography"
    threshold_px: float = DEFAULT_REGISTER_THRESHOLD_PX
    # a COLMAP database's inlier source (llha_cli.io.colmap.pair_inliers): other than "pose", the verified
    # pairs' inliers are computed where the pair ran, in parallel, as PairOutcome.database_inliers
    database_inlier_source: str = MAPPING_DATABASE_INLIERS

    def settings(self, matcher: Matcher) -> dict:
        """The ``settings`` a result of this task records (what resume compares)."""
        if self.kind == "register":
            return {**matcher.settings, "transform_threshold_px": self.threshold_px}
        return matcher.settings

    def run(self, matcher: Matcher, pair: PairSpec, f1, f2):
        if self.kind == "register":
            return matcher.register_features(f1, f2, self.model, self.threshold_px)
        return matcher.match_features(f1, f2, pair.K1 or self.K1, pair.K2 or self.K2)


@dataclass
class PairOutcome:
    """What an engine returns for one pair: the result, or the one-line reason it failed;
    the two images' descriptors when a COLMAP database wants them."""

    index: int
    result: MatchResult | None = None
    reason: str | None = None
    descriptors: tuple[np.ndarray, np.ndarray] | None = None
    database_inliers: np.ndarray | None = None  # M bool: PairTask.database_inlier_source's, when not "pose"


@dataclass
class EngineJob:
    """What an engine is asked to run: ``pairs[i]`` for every ``i`` of ``indices`` (in
    order) with ``matcher`` and ``task``; ``workers``: SIFT threads (local) or matcher
    actors (Ray), None for the engine's default; ``want_descriptors``: return the images'
    descriptors too (for a COLMAP database); ``address``: the Ray cluster, None for a local one;
    ``processes``: the local engine matches pairs in worker processes (True), on threads
    (False) or decides by the batch's size (None); ``ready``: images already extracted with
    the matcher's SIFT settings and the pairs' names, by path (the local engine starts from them)."""

    matcher: Matcher
    pairs: list[PairSpec]
    indices: list[int]
    task: PairTask
    workers: int | None = None
    want_descriptors: bool = False
    address: str | None = None
    processes: bool | None = None
    ready: dict = field(default_factory=dict)

    @property
    def todo(self) -> list[PairSpec]:
        return [self.pairs[i] for i in self.indices]


def run_pair(
    matcher: Matcher, task: PairTask, index: int, pair: PairSpec, f1, f2, want_descriptors: bool
) -> PairOutcome:
    """One pair on extracted features: its outcome, a failure recorded as one line."""
    try:
        result = task.run(matcher, pair, f1, f2)
    except PAIR_ERRORS as e:
        return PairOutcome(index, reason=first_line(e))
    inliers = None
    if task.database_inlier_source != "pose" and isinstance(result, MatchResult) and result.verified:
        from ..io.colmap import pair_inliers

        inliers = pair_inliers(result, task.database_inlier_source)
    return PairOutcome(
        index,
        result,
        descriptors=(f1.descriptor_bytes(), f2.descriptor_bytes()) if want_descriptors else None,
        database_inliers=inliers,
    )


class ImageUses:
    """Per image of a list of pairs: its name, and how many of its pairs are still to come."""

    def __init__(self, pairs: list[PairSpec]):
        self.remaining = Counter(str(p) for q in pairs for p in (q.path1, q.path2))
        self.names = {str(p): n for q in pairs for p, n in ((q.path1, q.name1), (q.path2, q.name2))}

    def done_with(self, pair: PairSpec) -> list[str]:
        """Count ``pair`` as done; returns the images (path keys) it was the last pair of."""
        last = []
        for p in (str(pair.path1), str(pair.path2)):
            self.remaining[p] -= 1
            if self.remaining[p] <= 0:
                last.append(p)
        return last


class EngineError(LlhaError, RuntimeError):
    """A batch engine that cannot run (Ray missing, cluster unreachable); one line."""
