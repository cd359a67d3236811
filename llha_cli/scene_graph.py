"""The scene graph of a batch: images linked by verified pairs, and its connected parts.

COLMAP's incremental mapper grows one model through verified two-view geometries; images
in another part of this graph cannot join it, so a graph that falls apart means a map
that leaves images out (or several models)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from .defaults import MIN_MAPPING_INLIERS


@dataclass(frozen=True)
class SceneGraph:
    """``components``: the connected parts (image names sorted; largest part first, ties
    by first name), every image of the batch in exactly one, isolated images as parts of one."""

    components: tuple[tuple[str, ...], ...]

    @property
    def images(self) -> int:
        return sum(len(c) for c in self.components)

    @property
    def connected(self) -> bool:
        return len(self.components) <= 1

    @property
    def largest(self) -> tuple[str, ...]:
        return self.components[0] if self.components else ()

    @property
    def isolated(self) -> list[str]:
        """Images without any verified pair."""
        return [c[0] for c in self.components if len(c) == 1]


def scene_graph(images: Iterable[str], links: Iterable[tuple[str, str]]) -> SceneGraph:
    """Connected parts of the graph on ``images`` with an edge per pair in ``links``
    (names not in ``images`` are added)."""
    parent: dict[str, str] = {}

    def root(x: str) -> str:
        parent.setdefault(x, x)
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for name in images:
        root(name)
    for a, b in links:
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    parts: dict[str, list[str]] = {}
    for name in parent:
        parts.setdefault(root(name), []).append(name)
    components = sorted((tuple(sorted(p)) for p in parts.values()), key=lambda c: (-len(c), c[0]))
    return SceneGraph(tuple(components))


def mapping_link(line: dict, min_inliers: int = MIN_MAPPING_INLIERS) -> bool:
    """Whether a batch summary line links its two images: an ok, verified pair with at
    least ``min_inliers`` inliers (what COLMAP's mapper can use)."""
    counts = line.get("counts") or {}
    return line.get("status") == "ok" and bool(line.get("verified")) and counts.get("inliers", 0) >= min_inliers
