"""Result documents: JSON / npz files of a :class:`~llha_cli.pipeline.MatchResult`, and
the checks that an output location takes files before any work starts.

Every file is written atomically (:mod:`llha_cli.atomic`), so an interrupted run never
leaves a half-written result.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import orjson

from ..atomic import atomic_write, atomic_write_bytes
from ..scoring import MATCH_ARRAYS

RESULT_SUFFIXES = (".json", ".npz")


def dumps_json(obj) -> str:
    """The one JSON encoder of llha's documents and lines (orjson): numpy arrays and scalars
    written as they are, a float32 array in float32's shortest form (it reads back to the
    same float32 values), NaN and infinity as null. Tens of times faster than ``json.dumps``
    over ``tolist()`` on an 8000-keypoint result, whose encoding bounded ``llha batch``
    (``benchmarks/bench_documents.py``)."""
    return _json_bytes(obj).decode()


def _json_bytes(obj, newline: bool = False) -> bytes:
    """:func:`dumps_json`'s bytes (UTF-8, as orjson makes them), a newline appended if asked."""
    return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY | (orjson.OPT_APPEND_NEWLINE if newline else 0))


def result_document(result) -> dict:
    """A result's whole document: :meth:`~llha_cli.scoring.PairResult.to_dict` with its
    per-keypoint and per-match arrays as numpy arrays, for :func:`dumps_json`."""
    doc = result.to_dict(arrays=False)
    doc.update({name: np.ascontiguousarray(getattr(result, name)) for name in MATCH_ARRAYS})
    return doc


def write_json(path: str | Path, doc: dict) -> Path:
    return atomic_write_bytes(path, _json_bytes(doc, newline=True))  # no str round trip: documents run to 1 MB


def write_npz(path: str | Path, result) -> Path:
    """Arrays as npz members; everything else as the JSON string member ``meta``
    (loadable with ``np.load(path, allow_pickle=False)``)."""
    arrays = {
        "keypoints1": result.keypoints1,
        "keypoints2": result.keypoints2,
        "matches": result.matches,
        "scores": result.scores,
        "network_inliers": result.network_inliers,
        "inliers": result.inliers,
        "E": result.E,
        "F": result.F,
        "R": result.R,
        "t": result.t,
        "K1": result.intrinsics1.K,
        "K2": result.intrinsics2.K,
        "image_size1": np.array(result.image_size1),
        "image_size2": np.array(result.image_size2),
        "meta": np.array(dumps_json(result.to_dict(arrays=False))),
    }
    return atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def write_result(path: str | Path, result) -> Path:
    """``.json`` (the full document) or ``.npz`` by the file's suffix."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".json":
        return write_json(path, result_document(result))
    if suffix == ".npz":
        return write_npz(path, result)
    raise ValueError(f"{path}: unsupported output type {path.suffix or '(none)'} (use .json or .npz)")


def check_writable(path: str | Path, what: str = "output") -> Path:
    """Create the parent folder if needed and check it takes files; raises OSError with a
    one-line message naming the path."""
    path = Path(path)
    if path.is_dir():
        raise OSError(f"{path}: is a directory (need a file name for the {what})")
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OSError(f"{path}: cannot create output directory {parent} ({e.strerror or e})") from None
    check_directory_writable(parent, str(path))
    return path


def check_directory_writable(folder: str | Path, name: str | None = None) -> Path:
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".llha-write-test.")
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        raise OSError(f"{name or folder}: output directory {folder} is not writable ({e.strerror or e})") from None
    return folder
