"""Rotation cycles: the relative rotations of an image triplet compose to the identity.

For images ``a, b, c`` with relative rotations ``R_ab`` (``x_b ~ R_ab x_a + t``), ``R_bc``
and ``R_ac``, ``R_bc R_ab R_ac^T = I`` when all three are right. The angle of that product
(the cycle error) is what a wrong pair, or a wrong focal length under every pair, leaves
behind. Pure functions over ``{(a, b): R}`` maps, whatever the images are named.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from .geometry import rotation_angle_deg

Pair = tuple[str, str]
Triplet = tuple[str, str, str]


def relative_rotation(rotations: Mapping[Pair, np.ndarray], a: str, b: str) -> np.ndarray | None:
    """``R_ab`` from a map holding ``(a, b)`` or ``(b, a)`` (transposed); None when neither."""
    if (a, b) in rotations:
        return rotations[(a, b)]
    if (b, a) in rotations:
        return np.asarray(rotations[(b, a)]).T
    return None


def cycle_error_deg(R_ab: np.ndarray, R_bc: np.ndarray, R_ac: np.ndarray) -> float:
    """Angle (degrees) of ``R_bc R_ab R_ac^T``: 0 when the three rotations agree."""
    return rotation_angle_deg(np.asarray(R_bc) @ np.asarray(R_ab) @ np.asarray(R_ac).T)


def triplets(pairs: Iterable[Pair]) -> list[Triplet]:
    """Every image triplet ``(a, b, c)``, names in sorted order, all three of whose pairs
    are in ``pairs`` (either order)."""
    linked: dict[str, set[str]] = {}
    for a, b in pairs:
        linked.setdefault(a, set()).add(b)
        linked.setdefault(b, set()).add(a)
    out = []
    for a in sorted(linked):
        for b, c in itertools.combinations(sorted(n for n in linked[a] if n > a), 2):
            if c in linked[b]:
                out.append((a, b, c))
    return out


def cycle_errors_deg(rotations: Mapping[Pair, np.ndarray], among: Sequence[Triplet]) -> np.ndarray:
    """The cycle error of each triplet of ``among`` whose three rotations ``rotations``
    holds (K,), in the order of ``among``; triplets with a missing pair are left out."""
    errors = []
    for a, b, c in among:
        R_ab, R_bc, R_ac = (relative_rotation(rotations, *p) for p in ((a, b), (b, c), (a, c)))
        if R_ab is not None and R_bc is not None and R_ac is not None:
            errors.append(cycle_error_deg(R_ab, R_bc, R_ac))
    return np.asarray(errors, np.float64)


CYCLE_RULES = ("votes", "greedy", "corroborated")  # contradicted_pairs(rule=...)


def contradicted_pairs(rotations: Mapping[Pair, np.ndarray], tolerance_deg: float, rule: str = "votes") -> list[Pair]:
    """The pairs of ``rotations`` (keys as given; one key per unordered pair) that their
    image triplets contradict. A triplet closes when its cycle error is within
    ``tolerance_deg`` and breaks otherwise (also when not finite): a wrong two-view rotation
    breaks every triplet it is in, a right one among right ones closes them. Pairs in no
    triplet are kept (nothing contradicts them).

    ``rule``: ``votes``, every pair more of whose triplets break than close, all at once (a
    right pair whose only triplets hold a wrong one goes with it); ``greedy``, the pairs
    with the most breaks over closes first (all that tie: a lone broken triplet cannot say
    which of its pairs is wrong), then their triplets no longer count for the others, until
    no pair has more breaks than closes; ``corroborated``, ``votes`` and then every pair left
    in no triplet of the pairs left (nothing confirms it either). Returned in the order of
    ``rotations``."""
    if rule not in CYCLE_RULES:
        raise ValueError(f"rule {rule!r}: choose from {', '.join(CYCLE_RULES)}")
    key = {frozenset(p): p for p in rotations}
    among = triplets(rotations)  # every pair of these is in ``rotations``: one error each
    broken = [not e <= tolerance_deg for e in cycle_errors_deg(rotations, among)]
    members = [tuple(key[frozenset(p)] for p in ((a, b), (b, c), (a, c))) for a, b, c in among]
    closes = dict.fromkeys(rotations, 0)
    breaks = dict.fromkeys(rotations, 0)
    of_pair: dict[Pair, list[int]] = {p: [] for p in rotations}
    for t, (pairs, bad) in enumerate(zip(members, broken)):
        for p in pairs:
            (breaks if bad else closes)[p] += 1
            of_pair[p].append(t)
    if rule in ("votes", "corroborated"):
        out = [p for p in rotations if breaks[p] > closes[p]]
        if rule == "votes":
            return out
        dropped = set(out)
        left = {p: R for p, R in rotations.items() if p not in dropped}
        confirmed = {frozenset(q) for t in triplets(left) for q in itertools.combinations(t, 2)}
        return [p for p in rotations if p in dropped or frozenset(p) not in confirmed]
    out: set[Pair] = set()
    active = [True] * len(members)
    while True:
        margin = {p: breaks[p] - closes[p] for p in rotations if p not in out and breaks[p] > closes[p]}
        if not margin:
            return [p for p in rotations if p in out]
        worst = max(margin.values())
        for p in [q for q, m in margin.items() if m == worst]:
            out.add(p)
            for t in of_pair[p]:
                if active[t]:
                    active[t] = False
                    for q in members[t]:
                        (breaks if broken[t] else closes)[q] -= 1
