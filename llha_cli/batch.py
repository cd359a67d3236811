"""Many pairs in one run: pair lists, SIFT computed once per image, one result file per
pair, a ``summary.jsonl`` line per pair, failures recorded while the rest goes on.

The library behind ``llha batch``:

>>> from llha_cli import Matcher                                  # doctest: +SKIP
>>> from llha_cli.batch import folder_pairs, run_batch            # doctest: +SKIP
>>> report = run_batch(Matcher(), folder_pairs(Path("photos")), Path("results"))  # doctest: +SKIP
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shlex
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .atomic import exclusive_lock
from .camera import Intrinsics, load_intrinsics
from .defaults import (
    DEFAULT_REGISTER_THRESHOLD_PX,
    DEFAULT_SIFT_CONTRAST,
    MAPPING_PAIRING,
)
from .engines import get_engine
from .engines.base import PAIR_ERRORS, EngineError, EngineJob, PairOutcome, PairSpec, PairTask
from .errors import first_line
from .images import IMAGE_SUFFIXES
from .io.results import dumps_json, result_document, write_json
from .pipeline import Matcher
from .scene_graph import SceneGraph, mapping_link, scene_graph

__all__ = [
    "PAIR_ERRORS",
    "BatchReport",
    "EngineError",
    "PairOutcome",
    "PairSpec",
    "PairTask",
    "folder_images",
    "folder_pairs",
    "mapping_pairing",
    "mapping_pairs",
    "read_pairs_file",
    "run_batch",
]


def folder_images(folder: Path) -> list[Path]:
    """The images of ``folder`` (by suffix, no hidden files), sorted by name; at least two."""
    images = sorted(
        p
        for p in folder.iterdir()
        if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".") and not p.is_dir()
    )
    if len(images) < 2:
        raise ValueError(f"{folder}: fewer than 2 images ({', '.join(IMAGE_SUFFIXES)})")
    return images


def folder_pairs(
    folder: Path, exhaustive: bool = False, window: int | None = None, retrieval: int | None = None, workers: int = 2
) -> list[PairSpec]:
    """Pairs of the images in ``folder`` sorted by name: consecutive, within ``window``, or
    all; with ``retrieval`` also each image with its ``retrieval`` most similar images
    (:mod:`llha_cli.retrieval`, small SIFT on ``workers`` threads). In name order."""
    return _image_pairs(folder_images(folder), exhaustive, window, retrieval, workers)


def _image_pairs(images: list[Path], exhaustive: bool = False, window: int | None = None,
                 retrieval: int | None = None, workers: int = 2) -> list[PairSpec]:  # fmt: skip
    """:func:`folder_pairs` of a listed folder."""
    n = len(images)
    reach = n if exhaustive else (window if window is not None else (0 if retrieval else 1))
    pairs = {(i, j) for i in range(n) for j in range(i + 1, min(n, i + reach + 1))}
    if retrieval and not exhaustive:
        from .retrieval import global_descriptors, retrieval_neighbours

        pairs.update(retrieval_neighbours(global_descriptors(images, workers), retrieval))
    return [PairSpec(images[i].name, images[j].name, images[i], images[j]) for i, j in sorted(pairs)]


def mapping_pairing(n_images: int) -> tuple[int | None, int | None]:
    """``(window, retrieval)`` of the :data:`MAPPING_PAIRING` tier of a folder of
    ``n_images``; ``(None, None)``: all pairs."""
    for size, window, retrieval in MAPPING_PAIRING:
        if size is None or n_images <= size:
            return window, retrieval
    raise AssertionError("MAPPING_PAIRING ends with an unbounded tier")


def mapping_pairs(folder: Path) -> list[PairSpec]:
    """The pairs ``--colmap-db`` matches by default (:func:`mapping_pairing`): all of them in
    small folders, else each image with the next images by name and its most similar."""
    images = folder_images(folder)
    window, retrieval = mapping_pairing(len(images))
    if window is None:
        return _image_pairs(images, exhaustive=True)
    return _image_pairs(images, window=window, retrieval=retrieval)


def pair_line_fields(line: str) -> list[str]:
    """The whitespace-separated fields of a pairs-file line, up to a ``#`` comment; a name with
    spaces or ``#`` in double quotes (``"my photo.jpg" b.jpg``); backslashes and apostrophes are
    literal (Windows paths, ``O'Brien.jpg``). Raises ``ValueError`` on an unclosed quote or an
    empty quoted name."""
    if '"' not in line:  # the common case, as before quoting existed (any whitespace separates)
        return line.split("#", 1)[0].split()
    lex = shlex.shlex(line, posix=True)
    lex.whitespace_split, lex.escape, lex.quotes, lex.commenters = True, "", '"', "#"
    try:
        fields = list(lex)
    except ValueError:
        raise ValueError("unclosed double quote") from None
    if "" in fields:
        raise ValueError('an empty name ("")')
    return fields


def read_pairs_file(path: Path, image_dir: Path | None = None) -> list[PairSpec]:
    """``img1 img2 [K1 (9 numbers) K2 (9 numbers)]`` per line (:func:`pair_line_fields`: names
    with spaces in double quotes); ``#`` comments. Paths are relative to ``image_dir`` (default:
    the pairs file's folder)."""
    root = image_dir if image_dir is not None else path.parent
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"{path}: pairs file not found") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: is a directory, not a pairs file") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text (byte {e.start}); a pairs file is text") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot read pairs file ({e.strerror or e})") from None
    pairs = []
    for lineno, line in enumerate(text.splitlines(), 1):
        where = f"{path} line {lineno}"
        try:
            tok = pair_line_fields(line)
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None
        if not tok:
            continue
        if len(tok) not in (2, 20):
            raise ValueError(
                f"{where}: expected 'img1 img2' or 'img1 img2' + 9 + 9 numbers (K1, K2), got {len(tok)} fields"
            )
        K1 = K2 = None
        if len(tok) == 20:
            try:
                nums = [float(v) for v in tok[2:]]
            except ValueError:
                raise ValueError(f"{where}: K1 / K2 must be 9 numbers each") from None
            K1 = load_intrinsics(np.reshape(nums[:9], (3, 3)), what=f"{where} K1")
            K2 = load_intrinsics(np.reshape(nums[9:], (3, 3)), what=f"{where} K2")
        p1, p2 = Path(tok[0]), Path(tok[1])
        pairs.append(
            PairSpec(
                tok[0],
                tok[1],
                p1 if p1.is_absolute() else root / p1,
                p2 if p2.is_absolute() else root / p2,
                K1,
                K2,
                lineno,
            )
        )
    if not pairs:
        raise ValueError(f"{path}: no pairs")
    return pairs


def result_file_name(name1: str, name2: str) -> str:
    """A readable, file-system-safe result name for a pair."""

    def safe(s: str) -> str:
        return re.sub(r"[^A-Za-z0-9._-]+", "_", s).strip("._") or "image"

    return f"{safe(name1)}__{safe(name2)}.json"


def unique_result_names(pairs: list[PairSpec]) -> list[str]:
    """:func:`result_file_name` of every pair, disambiguated where two collide."""
    names = [result_file_name(p.name1, p.name2) for p in pairs]
    counts = Counter(names)
    out = []
    for p, n in zip(pairs, names):
        if counts[n] > 1:  # names that differ only in unsafe characters: disambiguate
            h = hashlib.sha1(f"{p.name1}\0{p.name2}".encode()).hexdigest()[:8]
            n = n[:-5] + f"__{h}.json"
        out.append(n)
    return out


def summary_line(
    pair: PairSpec, result_name: str, doc: dict | None = None, reason: str | None = None, resumed: bool = False
) -> dict:
    line = {
        "image1": pair.name1,
        "image2": pair.name2,
        "status": "ok" if doc is not None else "failed",
        "reason": reason,
        "result": result_name if doc is not None else None,
        "resumed": resumed,
        "verified": bool(doc.get("verified", True)) if doc is not None else False,
    }
    if doc is not None and doc.get("kind", "register" if "transform" in doc else "match") == "register":
        line.update(
            {
                "counts": doc["counts"],
                "model": doc["transform"]["model"],
                "H": doc["transform"]["H"],
                "timing": doc["timings"],
            }
        )
    elif doc is not None:
        line.update(
            {
                "counts": doc["counts"],
                "pose_method": doc["pose"]["method"],
                "R": doc["pose"]["R"],
                "t": doc["pose"]["t"],
                "rotation_angle_deg": doc["pose"]["rotation_angle_deg"],
                "geometry": (doc.get("geometry") or {}).get("config"),
                "timing": doc["timings"],
            }
        )
    return line


def load_existing_result(path: Path, kind: str = "match") -> dict | None:
    """A complete result document of ``kind`` (``match``: a pose, ``register``: a
    transform) at ``path``, or None (missing, unreadable, incomplete or of the other kind)."""
    try:
        doc = json.loads(path.read_text())
        payload = "pose" if kind == "match" else "transform"
        doc["counts"], doc[payload], doc["timings"]  # noqa: B018  (complete)
    except (OSError, ValueError, KeyError, TypeError):
        return None
    # 0.3's documents had no "kind": their payload key tells
    return doc if doc.get("kind", kind) == kind else None


LOCK_NAME = ".llha-batch.lock"
PARTIAL_SUFFIX = ".part"  # the summary being written


def batch_folder_lock(out_dir: Path):
    """The exclusive lock of a batch output folder (:func:`~llha_cli.atomic.exclusive_lock`, a
    context manager; the folder must exist): one batch writes a folder at a time."""
    return exclusive_lock(Path(out_dir) / LOCK_NAME, f"{out_dir} (an llha batch output folder)")


CYCLE_CHECK_FILE = "cycle_check.json"  # run_batch with cycle_tolerance_deg: the pairs it took out of the database


def result_matches_run(doc: dict, settings: dict, weights_sha256: str, task: "PairTask", pair: PairSpec) -> bool:
    """Whether a result file was made by this run's options: the same ``settings`` (as
    JSON stores them), weights and, where this run gives intrinsics (``--K`` or the pairs
    file), the same K's."""
    stored = doc.get("settings")
    if isinstance(stored, dict):  # 0.4's results: the exact search; before 0.6 the estimator's own iterations;
        # before 0.7 the prior focal factor 1.2 (None); before 0.8 every SIFT at the default contrast threshold
        # and every candidate scored; before 0.13 the verdict's own inlier floor; before 0.15 OpenCV's keypoints
        # as it gives them; before 0.23 SIFT descriptors and PoseLib's own refinement scale; before 0.24 no
        # guided refinement; before 0.26 the approximate search probed 8 cells; before 0.33 one focal factor a folder
        probes = 8 if stored.get("nn_search") == "approximate" else None
        stored = {"nn_search": "exact", "nn_probes": probes, "ransac_iterations": None, "prior_focal_factor": None,
                  "camera_focal_factors": [],
                  "sift_contrast": DEFAULT_SIFT_CONTRAST, "candidates": "all", "min_verified_inliers": None,
                  "sift_offset_px": 0.0, "descriptors": "sift", "refine_scale_px": None,
                  "guided_refinement": False, **stored}  # fmt: skip
    if stored != settings:
        return False
    if (doc.get("weights") or {}).get("sha256", weights_sha256) != weights_sha256:
        return False
    if task.kind != "match":
        return True
    try:
        for which, given in (("1", pair.K1 or task.K1), ("2", pair.K2 or task.K2 or (pair.K1 or task.K1))):
            stored = doc["intrinsics"][f"K{which}"]
            if given is None:
                if stored["source"] in ("file", "inline"):
                    return False  # made with a K this run does not give
                continue
            size = doc[f"image{which}"]["size"]
            if not np.allclose(np.asarray(stored["K"]), given.for_image_size(*size).K, rtol=1e-12, atol=1e-9):
                return False
    except (KeyError, TypeError, ValueError):
        return False
    return True


@dataclass
class BatchReport:
    """What a :func:`run_batch` did: counts, the failures (``"name1 / name2: reason"``),
    wall seconds and where the summary is."""

    pairs: int
    ok: int = 0
    failed: int = 0
    resumed: int = 0
    unverified: list[str] = field(default_factory=list)  # "name1 / name2" of ok pairs that failed verification
    recomputed: int = 0  # result files found but made with other settings
    readded: int = 0  # results recomputed because the COLMAP database lacked them
    rewritten: int = 0  # ... because its inliers were written with other inlier settings
    failures: list[str] = field(default_factory=list)
    seconds: float = 0.0
    summary_path: Path | None = None
    engine: str = "local"
    graph: SceneGraph | None = None  # match batches: the images linked by verified pairs (scene_graph)
    # --colmap-db with the rotation-cycle check: the verified pairs it took out of the database
    cycle_unlinked: list[str] = field(default_factory=list)  # "name1 / name2"
    cycle_checked: int = 0  # verified pairs the check read
    cycle_unmeasured: int = 0  # verified pairs it did not read: an image at the unmeasured 1.2 x prior (focal_measured)

    @property
    def pairs_per_s(self) -> float:
        return (self.ok + self.failed - self.resumed) / self.seconds if self.seconds > 0 else 0.0


def run_batch(
    matcher: Matcher,
    pairs: list[PairSpec],
    out_dir: Path,
    K1: Intrinsics | None = None,
    K2: Intrinsics | None = None,
    resume: bool = False,
    workers: int | None = 2,
    colmap_db=None,
    on_pair: Callable[[BatchReport], None] | None = None,
    engine: str = "local",
    address: str | None = None,
    processes: bool | None = None,
    register: str | None = None,
    register_threshold_px: float = DEFAULT_REGISTER_THRESHOLD_PX,
    cycle_tolerance_deg: float | None = None,
    features=None,
) -> BatchReport:
    """Match every pair, writing ``out_dir/<result name>.json`` and ``out_dir/summary.jsonl``
    (one line per pair, in pair order; written as it goes to ``summary.jsonl.part``, renamed
    to ``summary.jsonl`` when the last pair is in, so an interrupted run leaves the previous
    summary whole). Pair-file intrinsics take
    precedence over ``K1`` / ``K2``. With ``resume``, pairs whose complete result file
    exists are not recomputed (their summary line is rebuilt from it). A failing pair is
    recorded and the batch goes on. ``colmap_db``: a
    :class:`~llha_cli.io.colmap.ColmapDatabase` that receives every ok pair.
    ``on_pair(report)`` is called after each pair.

    ``engine``: ``local`` (this machine: ``workers`` SIFT threads, and the pairs in ``workers``
    processes, or on threads for fewer than 16 pairs or with ``processes=False``; the workers
    are spawned, so a script calling this needs the usual ``if __name__ == "__main__":``
    guard) or ``ray``
    (:mod:`llha_cli.engines.ray_cluster`: SIFT tasks and ``workers`` matcher actors on the Ray
    cluster at ``address``, a local one when None). Either way this process writes every
    file, so the outputs are the same. Raises ``OSError`` when the summary cannot be
    written, :class:`EngineError` when the engine cannot start.

    ``register``: ``homography`` or ``affine`` registers each pair instead
    (:meth:`~llha_cli.pipeline.Matcher.register_features`, ``register_threshold_px``).

    ``cycle_tolerance_deg`` (with ``colmap_db``): after the pairs, the verified pairs more of
    whose image triplets miss closing their rotation cycle by this many degrees than close it
    (:func:`~llha_cli.rotation_cycles.contradicted_pairs`) are taken out of the database
    (:meth:`~llha_cli.io.colmap.ColmapDatabase.set_unlinked`) and of the scene graph, and
    listed in ``out_dir/`` :data:`CYCLE_CHECK_FILE`; their result files stay as matched.

    ``features``: a :class:`~llha_cli.shared_features.SharedFeatures` of ``pairs`` (e.g. the
    self-calibration's): the images it has extracted, with the matcher's SIFT settings, are not
    extracted again (the local engine)."""
    if register is not None and colmap_db is not None:
        raise ValueError("a COLMAP database takes relative poses: registration writes none")
    task = (
        PairTask("register", model=register, threshold_px=register_threshold_px)
        if register
        else PairTask("match", K1, K2, database_inlier_source=getattr(colmap_db, "inlier_source", "pose"))
    )
    run_engine = get_engine(engine)
    names = unique_result_names(pairs)
    report = BatchReport(len(pairs), summary_path=out_dir / "summary.jsonl", engine=engine)
    # the lock before the resume scan: another run must not write what this one decides on
    with batch_folder_lock(out_dir):
        done = _reusable_results(matcher, pairs, names, task, out_dir, colmap_db, report) if resume else {}
        todo = [i for i in range(len(pairs)) if i not in done]
        t_start = time.perf_counter()
        links, rotations, unmeasured = [], {}, set()
        ready = {} if features is None else features.take()  # handed over: this call holds none of them
        if engine != "local" or (features is not None and features.extraction != matcher.config.extraction):
            ready = {}  # else the local engine's store takes them (and empties the dict)
        job = EngineJob(matcher, pairs, todo, task, workers, colmap_db is not None, address, processes, ready)
        outcomes = run_engine(job)
        partial = report.summary_path.with_name(report.summary_path.name + PARTIAL_SUFFIX)
        try:
            with open(partial, "w", encoding="utf-8") as summary:
                for i, (pair, name) in enumerate(zip(pairs, names)):
                    if i in done:
                        doc = done[i]
                        line = summary_line(pair, name, doc, resumed=True)
                        report.resumed += 1
                        report.ok += 1
                    else:
                        outcome = next(outcomes)
                        assert outcome.index == i, "engines return outcomes in pair order"
                        line, doc = _record(outcome, pair, name, out_dir, colmap_db, report)
                    if line["status"] == "ok" and not line["verified"]:
                        report.unverified.append(f"{pair.name1} / {pair.name2}")
                    if mapping_link(line):
                        links.append((pair.name1, pair.name2))
                        if task.kind == "match":  # a pair listed twice: the last result, as the database holds
                            rotations.pop((pair.name2, pair.name1), None)
                            unmeasured.discard(frozenset((pair.name1, pair.name2)))
                            if focal_measured(doc, matcher.config):
                                rotations[(pair.name1, pair.name2)] = np.asarray(doc["pose"]["R"], np.float64)
                            else:
                                rotations.pop((pair.name1, pair.name2), None)
                                unmeasured.add(frozenset((pair.name1, pair.name2)))
                    summary.write(dumps_json(line) + "\n")
                    summary.flush()
                    report.seconds = time.perf_counter() - t_start
                    if on_pair:
                        on_pair(report)
                os.fsync(summary.fileno())
            os.replace(partial, report.summary_path)  # whole: an interrupted rerun leaves the last one in place
        finally:
            outcomes.close()
        if colmap_db is not None and cycle_tolerance_deg is not None:
            checked = _cycle_check(rotations, cycle_tolerance_deg, colmap_db, out_dir, len(unmeasured))
            unlinked = {frozenset(p) for p in checked}
            report.cycle_checked = len(rotations)
            report.cycle_unmeasured = len(unmeasured)
            report.cycle_unlinked = [f"{a} / {b}" for a, b in rotations if frozenset((a, b)) in unlinked]
            links = [p for p in links if frozenset(p) not in unlinked]
        elif colmap_db is not None and task.kind == "match":  # no check: what an earlier one took out comes back
            colmap_db.set_unlinked([])
            (out_dir / CYCLE_CHECK_FILE).unlink(missing_ok=True)
    if task.kind == "match":
        report.graph = scene_graph([n for p in pairs for n in (p.name1, p.name2)], links)
    return report


def focal_measured(doc: dict, config) -> bool:
    """Whether both images of a pair's result ``doc`` have a focal length that was given or
    measured (``--K``, EXIF, a camera's self-calibration: ``config``'s
    :meth:`~llha_cli.matcher_config.MatcherConfig.focal_factor_of`), not the 1.2 x long-side
    guess. The rotation-cycle check reads only those pairs: a wrong focal length bends every
    rotation, so right pairs miss closing their triplets (fox at 1.2: 10 of 30 images lost, 0.25)."""
    try:
        for which in ("1", "2"):
            intr = doc["intrinsics"][f"K{which}"]
            if intr["source"] == "prior" and config.focal_factor_of(tuple(doc[f"image{which}"]["size"])) is None:
                return False
    except (KeyError, TypeError):
        return False
    return True


def _cycle_check(
    rotations: dict, tolerance_deg: float, colmap_db, out_dir: Path, unmeasured: int = 0
) -> list[tuple[str, str]]:
    """The rotation-cycle check of :func:`run_batch`: the contradicted pairs, out of the
    database and written to :data:`CYCLE_CHECK_FILE`."""
    from .atomic import atomic_write_text
    from .rotation_cycles import contradicted_pairs, triplets

    unlinked = contradicted_pairs(rotations, tolerance_deg)
    colmap_db.set_unlinked(unlinked)
    doc = {
        "tolerance_deg": tolerance_deg,
        "verified_pairs": len(rotations),  # those read: given or measured focal lengths (focal_measured)
        "unmeasured_pairs": unmeasured,  # verified pairs not read: an image at the 1.2 x guess
        "triplets": len(triplets(rotations)),
        "unlinked": [list(p) for p in unlinked],
    }
    atomic_write_text(out_dir / CYCLE_CHECK_FILE, json.dumps(doc, indent=1) + "\n")
    return unlinked


def _reusable_results(matcher, pairs, names, task, out_dir: Path, colmap_db, report: BatchReport) -> dict[int, dict]:
    """``--resume``: the result documents (by pair index) that this run can keep; counts
    in ``report`` those made with other options and those the COLMAP database lacks."""
    settings = json.loads(dumps_json(task.settings(matcher)))  # as the documents store them
    done = {}
    for i, n in enumerate(names):
        doc = load_existing_result(out_dir / n, task.kind)
        if doc is None:
            continue
        if not result_matches_run(doc, settings, matcher.weights_sha256, task, pairs[i]):
            report.recomputed += 1  # made with other options, weights or intrinsics
        elif colmap_db is not None and not colmap_db.has_pair(pairs[i].name1, pairs[i].name2):
            report.readded += 1  # the database lacks it (a new database, or a run cut short)
        elif colmap_db is not None and colmap_db.inlier_settings_changed(pairs[i].name1, pairs[i].name2):
            report.rewritten += 1  # its database row holds the inliers of other --colmap-inliers / -logit settings
        else:
            done[i] = doc
    return done


def _record(
    outcome: PairOutcome, pair: PairSpec, name: str, out_dir: Path, colmap_db, report: BatchReport
) -> tuple[dict, dict | None]:
    """Write one pair's result file (and COLMAP rows); its summary line and result document
    (None for a failed pair)."""
    reason = outcome.reason
    if outcome.result is not None:
        try:
            doc = result_document(outcome.result)
            if colmap_db is not None:  # first: a pair the database refuses leaves no result file to resume from
                colmap_db.add_result(
                    outcome.result, pair.name1, pair.name2, *outcome.descriptors, inliers=outcome.database_inliers
                )
            write_json(out_dir / name, doc)
            report.ok += 1
            return summary_line(pair, name, doc), doc
        except PAIR_ERRORS as e:
            reason = first_line(e)
    report.failures.append(f"{pair.name1} / {pair.name2}: {reason}")
    report.failed += 1
    return summary_line(pair, name, reason=reason), None
