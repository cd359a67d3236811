"""One record format for every data source, and the on-disk cache of records.

A :class:`PairRecord` is one image pair after SIFT + nearest-neighbour matching:
normalised correspondences, side information, ground-truth pose and the distances
that labels are made from. A cache is a folder of ``shard_XXXXX.npz`` files (each a
few hundred records, written atomically) plus ``info.json``; a build is resumable
because finished shards are skipped.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..config import PRIOR_COLUMN
from ..errors import first_line
from ..features import candidate_mask
from ..geometry import essential_from_pose, sampson_distance_px, symmetric_epipolar_distance

SPEC_LABEL_THRESHOLD = 1e-4  # symmetric epipolar distance, normalised coordinates
PIXEL_LABEL_THRESHOLD_PX = 3.0  # Sampson distance of the ``pixel`` label rule (and of training)


@dataclass
class PairRecord:
    """``corr``: N x 4 normalised (x1, y1, x2, y2); ``side``: N x 2 (ratio, mutual);
    ``epi``: N spec symmetric epipolar distance under the true E; ``sampson_px``: N
    Sampson distance in pixels; ``true_match``: N bool where the source knows which
    matches are the same scene point (synthetic), else all False; R, t, K1, K2."""

    corr: np.ndarray
    side: np.ndarray
    epi: np.ndarray
    sampson_px: np.ndarray
    R: np.ndarray
    t: np.ndarray
    K1: np.ndarray
    K2: np.ndarray
    true_match: np.ndarray | None = None
    source: str = ""
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.corr)

    def labels(self, rule: str = "spec", pixel_threshold: float = PIXEL_LABEL_THRESHOLD_PX) -> np.ndarray:
        """Inlier labels: ``spec`` is the paper's 1e-4 rule; ``pixel`` a Sampson distance
        below ``pixel_threshold`` px (tighter for long focal lengths); ``both`` requires both."""
        if rule == "spec":
            return self.epi < SPEC_LABEL_THRESHOLD
        if rule == "pixel":
            return self.sampson_px < pixel_threshold
        if rule == "both":
            return (self.epi < SPEC_LABEL_THRESHOLD) & (self.sampson_px < pixel_threshold)
        raise ValueError(f"unknown label rule {rule!r} (spec, pixel, both)")

    def subset(self, keep: np.ndarray) -> "PairRecord":
        """The record with only the matches where ``keep`` (N bool) is set, in order."""
        per_match = {k: getattr(self, k)[keep] for k in _PER_MATCH if getattr(self, k) is not None}
        return dataclasses.replace(self, **per_match)

    def candidates(self, rule: str = "all") -> "PairRecord":
        """The matches the candidate ``rule`` (:func:`~llha_cli.features.candidate_mask`) hands
        to the network, from the side information's ratio and mutual flag. Shards written before
        0.15 store it in float16, which rounds every ratio in [0.9, 0.90015) below
        ``CANDIDATE_RATIO``: a record read from one keeps those matches where ``llha match`` does not."""
        if rule == "all":
            return self
        keep = candidate_mask(self.side[:, 0], self.side[:, 1] > 0.5, rule)
        return self if keep.all() else self.subset(keep)


FALSE_PRIOR_COLUMN = 6  # training data only: the residual under the false matches' pose (prior_pose)
FALSE_PRIOR_LABEL_PX = 4.0  # a ratio-test match this far (Sampson) off the true geometry counts as false


def with_prior_residual(record: PairRecord, false_prior: bool = False) -> PairRecord:
    """``record`` with the prior pose's residual (:func:`llha_cli.prior_pose.prior_residual`) as
    side column :data:`~llha_cli.config.PRIOR_COLUMN`, replacing one already there; with
    ``false_prior`` (training data) also the residual under the pose of the false ratio-test matches
    (``prior_residual(..., among=false)``) as column :data:`FALSE_PRIOR_COLUMN`. Its side information
    must carry the keypoint frame change (data version 3)."""
    from ..prior_pose import prior_residual

    if record.side.shape[1] < PRIOR_COLUMN:
        have = record.side.shape[1]
        raise ValueError(f"its side information has {have} columns, the prior needs {PRIOR_COLUMN} before it")
    columns = [record.side[:, :PRIOR_COLUMN], prior_residual(record.corr, record.side[:, 0], record.K1, record.K2)]
    if false_prior:
        false = record.sampson_px > FALSE_PRIOR_LABEL_PX
        columns.append(prior_residual(record.corr, record.side[:, 0], record.K1, record.K2, among=false))
    side = np.concatenate([c.reshape(len(record), -1) for c in columns], 1).astype(np.float32)
    return dataclasses.replace(record, side=side)


def network_side(record: PairRecord, channels: int) -> np.ndarray:
    """The side information a model reading ``channels`` columns takes for ``record``: its own,
    with the prior pose's residual added where the model reads it and the record lacks it."""

    if channels > PRIOR_COLUMN and record.side.shape[1] <= PRIOR_COLUMN:
        return with_prior_residual(record).side
    return record.side


def side_channels_problem(records: list[PairRecord], channels: int) -> str | None:
    """Why ``records`` cannot feed a model reading ``channels`` side channels (None: they can).
    Records built before llha 0.18 carry two (ratio, mutual), not the keypoint frame change."""
    have = min((r.side.shape[1] for r in records), default=channels)
    if have >= channels:
        return None
    if have == FALSE_PRIOR_COLUMN:
        return "its records carry no false prior (--prior-swap): copy it with `llha data prior --false-prior`"
    return f"its records carry {have} side channels and the model reads {channels}; " + (
        "add the prior pose's residual with `llha data prior`"
        if have == PRIOR_COLUMN
        else "rebuild it with llha 0.18 or later (the keypoint frame change: SfM data version 3)"
    )


def make_record(corr, side, R, t, K1, K2, true_match=None, source="", meta=None) -> PairRecord:
    """Build a record and compute its label distances from the true pose."""
    corr = np.asarray(corr, np.float32).reshape(-1, 4)
    E = essential_from_pose(R, t)
    epi = symmetric_epipolar_distance(corr, E).astype(np.float32)
    spx = sampson_distance_px(corr.astype(np.float64), E, K1, K2).astype(np.float32)
    return PairRecord(
        corr=corr,
        side=np.asarray(side, np.float32).reshape(len(corr), -1),
        epi=np.nan_to_num(epi, nan=1e9, posinf=1e9),
        sampson_px=np.nan_to_num(spx, nan=1e9, posinf=1e9),
        R=np.asarray(R, np.float64),
        t=np.asarray(t, np.float64).reshape(3),
        K1=np.asarray(K1, np.float64),
        K2=np.asarray(K2, np.float64),
        true_match=None if true_match is None else np.asarray(true_match, bool),
        source=source,
        meta=dict(meta or {}),
    )


_PER_MATCH = ("corr", "side", "epi", "sampson_px", "true_match")
_PER_PAIR = ("R", "t", "K1", "K2")


def save_shard(records: list[PairRecord], path: str | Path) -> None:
    """Write records as one compact npz (temp file, then rename)."""
    path = Path(path)
    counts = np.array([len(r) for r in records], np.int64)
    arrays = {"counts": counts}
    for k in _PER_MATCH:
        parts = []
        for r in records:
            v = getattr(r, k)
            if v is None:
                v = np.zeros(len(r), bool)
            parts.append(v)
        arrays[k] = np.concatenate(parts, 0) if parts else np.zeros(0)
    arrays["corr"] = arrays["corr"].astype(np.float32)
    arrays["side"] = arrays["side"].astype(np.float32)  # float16 before 0.15: see PairRecord.candidates
    for k in _PER_PAIR:
        arrays[k] = np.stack([getattr(r, k) for r in records])
    arrays["source"] = np.array([r.source for r in records])
    arrays["meta"] = np.array([json.dumps(r.meta) for r in records])
    with atomic_path(path, suffix=".tmp.npz") as tmp:  # np.savez appends .npz to other names
        np.savez(tmp, **arrays)


SHARD_KEYS = ("counts", "corr", "side", "epi", "sampson_px", "true_match", "R", "t", "K1", "K2", "source", "meta")


def load_shard(path: str | Path) -> list[PairRecord]:
    """The records of one shard (:func:`save_shard`); raises ``ValueError`` naming the file
    when it is not one."""
    if not zipfile.is_zipfile(path):  # numpy would take it for a pickle and suggest allow_pickle
        raise ValueError(f"{path}: not a readable dataset shard (not an .npz archive)")
    try:
        with np.load(path) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, EOFError, zipfile.BadZipFile, ValueError) as e:
        raise ValueError(f"{path}: not a readable dataset shard ({first_line(e)})") from None
    missing = [k for k in SHARD_KEYS if k not in data]
    if missing:
        raise ValueError(f"{path}: not an llha dataset shard (no {', '.join(repr(k) for k in missing)})")
    counts = data["counts"]
    offs = np.concatenate([[0], np.cumsum(counts)])
    out = []
    for i in range(len(counts)):
        s = slice(offs[i], offs[i + 1])
        out.append(
            PairRecord(
                corr=data["corr"][s].astype(np.float32),
                side=data["side"][s].astype(np.float32),
                epi=data["epi"][s],
                sampson_px=data["sampson_px"][s],
                true_match=data["true_match"][s],
                R=data["R"][i],
                t=data["t"][i],
                K1=data["K1"][i],
                K2=data["K2"][i],
                source=str(data["source"][i]),
                meta=json.loads(str(data["meta"][i])),
            )
        )
    return out


def load_cache(folder: str | Path, max_pairs: int | None = None) -> list[PairRecord]:
    """Every record of a cache folder, shards in name order."""
    folder = Path(folder)
    shards = sorted(folder.glob("shard_*.npz"))
    if not shards:
        raise FileNotFoundError(f"{folder}: no dataset shards (build one with `llha data build`)")
    out: list[PairRecord] = []
    for s in shards:
        out.extend(load_shard(s))
        if max_pairs is not None and len(out) >= max_pairs:
            return out[:max_pairs]
    return out


def dataset_statistics(records: list[PairRecord], rule: str = "spec") -> dict:
    """Pairs, matches per pair, inlier-ratio and motion-angle distributions."""
    from ..geometry import rotation_error_deg

    if not records:
        return {"pairs": 0}
    n = np.array([len(r) for r in records])
    ratio = np.array([r.labels(rule).mean() if len(r) else 0.0 for r in records])
    rot = np.array([rotation_error_deg(r.R, np.eye(3)) for r in records])
    q = [5, 25, 50, 75, 95]

    def pct(a):
        return {f"p{k}": round(float(v), 4) for k, v in zip(q, np.percentile(a, q))}

    return {
        "pairs": len(records),
        "matches_per_pair": pct(n),
        "inlier_ratio": pct(ratio) | {"mean": round(float(ratio.mean()), 4)},
        "rotation_deg": pct(rot),
        "fraction_inlier_ratio_below_10pct": round(float(np.mean(ratio < 0.1)), 4),
    }
