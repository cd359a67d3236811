"""``llha match`` and ``llha batch``: thin command-line layers over :mod:`llha_cli.pipeline`.

Registered on the main ``app`` by the import at the end of :mod:`llha_cli.cli`.
"""

from __future__ import annotations

import hashlib
import sys
import json
import re
import time
from collections import Counter
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import cv2
import numpy as np
import typer
from rich.markup import escape

from .camera import Intrinsics, IntrinsicsError, load_intrinsics
from .cli import app, err
from .cli import fail as _cli_fail
from .images import ImageError
from .pipeline import (  # torch-free at import; torch comes with the Matcher
    DEFAULT_RANSAC_THRESHOLD_PX,
    DEFAULT_ROBUST,
    Matcher,
    MatchResult,
    PipelineError,
    extract_features,
)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".webp", ".pgm", ".ppm", ".pnm", ".jp2")
# What a pair can fail with and the batch still go on (all one-line messages).
PAIR_ERRORS = (ImageError, IntrinsicsError, PipelineError, OSError, cv2.error, RuntimeError)



def fail(message: str, code: int = 2):
    """cli.fail with the message taken literally (file names may contain rich markup like ``[x]``)."""
    _cli_fail(escape(message), code)


# ------------------------------------------------------------ shared options ---

_K_HELP = ("Intrinsics of both images: a file (3x3 text matrix, 9 numbers, OpenCV YAML/XML with camera_matrix, "
           "COLMAP cameras.txt) or inline fx,fy,cx,cy. Default: EXIF focal length, else f = 1.2 max(w, h).")
_ROBUST_HELP = ("Pose from the network-kept matches: auto (poselib when installed, else magsac), none (the "
                "network's own E), ransac, magsac or poselib (optional extra; samples the matches best-first "
                "by network score).")


def _check_robust(robust: str) -> None:
    from .robust import ROBUST_METHODS, poselib_available

    if robust not in ROBUST_METHODS:
        fail(f"--robust {robust!r}: unknown method (choose from {', '.join(ROBUST_METHODS)})")
    if robust == "poselib" and not poselib_available():
        fail("--robust poselib needs the optional extra: pip install 'llha[poselib]'")


def _check_flags(max_keypoints: int, max_size: Optional[int], ransac_threshold: float) -> None:
    if max_keypoints < 8:
        fail(f"--max-keypoints {max_keypoints}: must be at least 8")
    if max_size is not None and max_size < 16:
        fail(f"--max-size {max_size}: must be at least 16 pixels")
    if not ransac_threshold > 0:
        fail(f"--ransac-threshold {ransac_threshold}: must be positive")


def _intrinsics_options(K: Optional[str], K2: Optional[str], camera_id: Optional[int],
                        camera_id2: Optional[int]) -> tuple[Optional[Intrinsics], Optional[Intrinsics]]:
    """--K / --K2 / --camera-id / --camera-id2 -> (K1, K2); None where not given."""
    if K is None and camera_id is not None:
        fail("--camera-id needs --K (a COLMAP cameras.txt)")
    if K is None and K2 is None and camera_id2 is not None:
        fail("--camera-id2 needs --K or --K2 (a COLMAP cameras.txt)")
    try:
        intr1 = load_intrinsics(K, camera_id, "--K") if K is not None else None
        if K2 is not None:
            intr2 = load_intrinsics(K2, camera_id2, "--K2")
        elif camera_id2 is not None:
            intr2 = load_intrinsics(K, camera_id2, "--K")
        else:
            intr2 = None
    except IntrinsicsError as e:
        fail(str(e))
    return intr1, intr2


def _make_matcher(weights, device, max_keypoints, robust, threshold, max_size, ransac_threshold, seed) -> Matcher:
    from .checkpoint import CheckpointError

    _check_robust(robust)
    try:
        return Matcher(weights=weights, device=device, max_keypoints=max_keypoints, robust=robust,
                       threshold=threshold, max_size=max_size, ransac_threshold_px=ransac_threshold, seed=seed)
    except (CheckpointError, PipelineError) as e:
        fail(str(e))
    except (RuntimeError, OSError) as e:
        fail(f"cannot load the model on device {device!r}: {_first_line(e)}")


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[-1 if isinstance(e, cv2.error) else 0][:300] if text else type(e).__name__


def _check_input_image(path: Path) -> None:
    if not path.exists():
        fail(f"{path}: file not found")
    if path.is_dir():
        fail(f"{path}: is a directory, not an image")


def _open_colmap(path: Optional[Path]):
    if path is None:
        return None
    from .outputs import ColmapDatabase

    try:
        return ColmapDatabase(path)
    except OSError as e:
        fail(str(e))


# ------------------------------------------------------------------ match ---


def _print_summary(result: MatchResult, image1: Path, image2: Path) -> None:
    from rich.table import Table

    for w in result.warnings:
        err.print(f"[yellow]warning:[/] {escape(w)}", highlight=False, soft_wrap=True)
    c = result.counts()
    table = Table(show_header=False, box=None, pad_edge=False)
    table.add_column(style="bold")
    table.add_column()
    table.add_row("images", escape(f"{image1.name} ({result.image_size1[0]}x{result.image_size1[1]}) -> "
                                   f"{image2.name} ({result.image_size2[0]}x{result.image_size2[1]})"))
    i1, i2 = result.intrinsics1, result.intrinsics2
    table.add_row("intrinsics", escape(f"{i1.source} ({i1.origin})"
                                       + ("" if i2 is i1 else f" / {i2.source} ({i2.origin})")))
    table.add_row("keypoints", f"{c['keypoints1']} / {c['keypoints2']}")
    table.add_row("matches", f"{c['matches']} nearest-neighbour, {c['network_inliers']} kept by the network, "
                             f"{c['inliers']} inliers ({100 * c['inlier_ratio']:.1f}%)")
    table.add_row("pose", escape(result.pose_method + (f" (fallback: {result.pose_fallback})" if result.pose_fallback else "")))
    ax = result.rotation_axis
    table.add_row("rotation", f"{result.rotation_angle_deg:.2f} deg about ({ax[0]:+.3f}, {ax[1]:+.3f}, {ax[2]:+.3f})")
    t = result.t
    table.add_row("translation", f"({t[0]:+.3f}, {t[1]:+.3f}, {t[2]:+.3f}) (unit length)")
    tm = result.timings
    table.add_row("timings", ", ".join(f"{k} {1000 * tm[k]:.0f} ms" for k in ("load", "sift", "matching", "network",
                                                                            "pose", "total")))
    err.print(table)


def _colmap_names(image1: Path, image2: Path) -> tuple[str, str]:
    if image1.name != image2.name:
        return image1.name, image2.name
    return image1.as_posix(), image2.as_posix()


@app.command()
def match(
    image1: Path = typer.Argument(..., help="First image."),
    image2: Path = typer.Argument(..., help="Second image."),
    K: Optional[str] = typer.Option(None, "--K", help=_K_HELP),
    K2: Optional[str] = typer.Option(None, "--K2", help="Intrinsics of the second image when they differ (same forms)."),
    camera_id: Optional[int] = typer.Option(None, "--camera-id", help="COLMAP camera id in --K (default: the first)."),
    camera_id2: Optional[int] = typer.Option(None, "--camera-id2", help="COLMAP camera id of the second image."),
    weights: Optional[Path] = typer.Option(None, "--weights", help="Checkpoint (default: $LLHA_WEIGHTS or the bundled one)."),
    device: str = typer.Option("cpu", help="Torch device for the network."),
    max_keypoints: int = typer.Option(2000, help="SIFT keypoints per image."),
    max_size: Optional[int] = typer.Option(None, help="Downscale images whose long side is larger (results stay in original pixels)."),
    robust: str = typer.Option(DEFAULT_ROBUST, help=_ROBUST_HELP),
    threshold: float = typer.Option(0.0, help="The network keeps a match when its logit is above this."),
    ransac_threshold: float = typer.Option(DEFAULT_RANSAC_THRESHOLD_PX, help="Robust estimator inlier threshold, pixels."),
    seed: int = typer.Option(0, help="Robust estimator seed."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as one JSON document on stdout."),
    out: Optional[Path] = typer.Option(None, "--out", help="Write the result to FILE.json or FILE.npz."),
    draw: Optional[Path] = typer.Option(None, "--draw", help="Write a side-by-side PNG of the inlier matches."),
    draw_rejected: bool = typer.Option(False, "--draw-rejected", help="Also draw rejected matches (thin red)."),
    colmap_db: Optional[Path] = typer.Option(None, "--colmap-db", help="Add keypoints, matches and geometry to a COLMAP database."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No human summary on stderr."),
):
    """Match two photos: SIFT, LLHA-Net scores, relative pose (E, F, R, t)."""
    from .outputs import RESULT_SUFFIXES, check_writable, draw_result, write_png, write_result

    _check_flags(max_keypoints, max_size, ransac_threshold)
    if out is not None and out.suffix.lower() not in RESULT_SUFFIXES:
        fail(f"{out}: unsupported output type {out.suffix or '(none)'} (use .json or .npz)")
    if draw is not None and draw.suffix.lower() != ".png":
        fail(f"{draw}: --draw writes PNG, name it .png")
    if draw_rejected and draw is None:
        fail("--draw-rejected needs --draw FILE.png")
    try:
        for path, what in ((out, "result"), (draw, "drawing"), (colmap_db, "COLMAP database")):
            if path is not None:
                check_writable(path, what)
    except OSError as e:
        fail(str(e))
    intr1, intr2 = _intrinsics_options(K, K2, camera_id, camera_id2)
    for path in (image1, image2):
        _check_input_image(path)
    try:  # images and SIFT before the network: bad inputs fail without loading torch
        f1 = extract_features(image1, max_keypoints, max_size, str(image1))
        f2 = extract_features(image2, max_keypoints, max_size, str(image2))
    except (ImageError, PipelineError) as e:
        fail(str(e))
    except cv2.error as e:
        fail(f"{image1} / {image2}: {_first_line(e)}")
    matcher = _make_matcher(weights, device, max_keypoints, robust, threshold, max_size, ransac_threshold, seed)
    try:
        result = matcher.match_features(f1, f2, intr1, intr2)
    except (ImageError, IntrinsicsError, PipelineError) as e:
        fail(str(e))
    except (cv2.error, RuntimeError) as e:
        fail(f"{image1} / {image2}: {_first_line(e)}")
    try:
        if out is not None:
            write_result(out, result)
        if draw is not None:
            write_png(draw, draw_result(result, f1.image, f2.image, draw_rejected))
        db = _open_colmap(colmap_db)
        if db is not None:
            db.add_result(result, *_colmap_names(image1, image2), f1.descriptors, f2.descriptors)
            db.close()
    except (OSError, ValueError) as e:
        fail(str(e))
    if not quiet:
        _print_summary(result, image1, image2)
        if db is not None:
            for note in db.notes:
                err.print(f"[yellow]warning:[/] {escape(note)}", highlight=False, soft_wrap=True)
    if as_json:
        sys.stdout.write(json.dumps(result.to_dict()) + "\n")
        sys.stdout.flush()


# ------------------------------------------------------------------ batch ---


@dataclass
class PairSpec:
    """One pair of a batch: names (relative to the image root, posix), paths, optional K."""

    name1: str
    name2: str
    path1: Path
    path2: Path
    K1: Optional[Intrinsics] = None
    K2: Optional[Intrinsics] = None
    line: Optional[int] = None


def folder_pairs(folder: Path, exhaustive: bool = False, window: Optional[int] = None) -> list[PairSpec]:
    """Pairs of the images in ``folder`` sorted by name: consecutive, within ``window``, or all."""
    images = sorted(p for p in folder.iterdir()
                    if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".") and not p.is_dir())
    if len(images) < 2:
        raise ValueError(f"{folder}: fewer than 2 images ({', '.join(IMAGE_SUFFIXES)})")
    n = len(images)
    reach = n if exhaustive else (window or 1)
    return [PairSpec(images[i].name, images[j].name, images[i], images[j])
            for i in range(n) for j in range(i + 1, min(n, i + reach + 1))]


def read_pairs_file(path: Path, image_dir: Optional[Path] = None) -> list[PairSpec]:
    """``img1 img2 [K1 (9 numbers) K2 (9 numbers)]`` per line; ``#`` comments. Paths are
    relative to ``image_dir`` (default: the pairs file's folder)."""
    root = image_dir if image_dir is not None else path.parent
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"{path}: pairs file not found") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: is a directory, not a pairs file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: cannot read pairs file ({e})") from None
    pairs = []
    for lineno, line in enumerate(text.splitlines(), 1):
        tok = line.split("#", 1)[0].split()
        if not tok:
            continue
        where = f"{path} line {lineno}"
        if len(tok) not in (2, 20):
            raise ValueError(f"{where}: expected 'img1 img2' or 'img1 img2' + 9 + 9 numbers (K1, K2), got {len(tok)} fields")
        K1 = K2 = None
        if len(tok) == 20:
            try:
                nums = [float(v) for v in tok[2:]]
            except ValueError:
                raise ValueError(f"{where}: K1 / K2 must be 9 numbers each") from None
            K1 = load_intrinsics(np.reshape(nums[:9], (3, 3)), what=f"{where} K1")
            K2 = load_intrinsics(np.reshape(nums[9:], (3, 3)), what=f"{where} K2")
        p1, p2 = Path(tok[0]), Path(tok[1])
        pairs.append(PairSpec(tok[0], tok[1], p1 if p1.is_absolute() else root / p1,
                              p2 if p2.is_absolute() else root / p2, K1, K2, lineno))
    if not pairs:
        raise ValueError(f"{path}: no pairs")
    return pairs


def result_file_name(name1: str, name2: str) -> str:
    """A readable, file-system-safe result name for a pair."""
    def safe(s: str) -> str:
        return re.sub(r"[^A-Za-z0-9._-]+", "_", s).strip("._") or "image"

    return f"{safe(name1)}__{safe(name2)}.json"


def _unique_result_names(pairs: list[PairSpec]) -> list[str]:
    names = [result_file_name(p.name1, p.name2) for p in pairs]
    counts = Counter(names)
    out = []
    for p, n in zip(pairs, names):
        if counts[n] > 1:  # names that differ only in unsafe characters: disambiguate
            h = hashlib.sha1(f"{p.name1}\0{p.name2}".encode()).hexdigest()[:8]
            n = n[:-5] + f"__{h}.json"
        out.append(n)
    return out


class FeatureStore:
    """SIFT of each image computed once, on ``workers`` threads, a few pairs ahead of use,
    and dropped after the image's last pair (memory stays bounded for long sequences)."""

    def __init__(self, matcher: Matcher, pairs: list[PairSpec], workers: int, lookahead: int):
        self.matcher = matcher
        self.pairs = pairs
        self.remaining = Counter(str(p) for q in pairs for p in (q.path1, q.path2))
        self.names = {str(p): n for q in pairs for p, n in ((q.path1, q.name1), (q.path2, q.name2))}
        self.pool = ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="llha-sift")
        self.futures: dict[str, Future] = {}
        self.submitted: set[str] = set()
        self.lookahead = max(1, lookahead)

    def _submit(self, key: str) -> None:
        if key not in self.submitted:
            self.submitted.add(key)
            self.futures[key] = self.pool.submit(self.matcher.extract, Path(key), self.names[key], False)

    def prefetch(self, index: int) -> None:
        for q in self.pairs[index : index + self.lookahead]:
            for p in (q.path1, q.path2):
                self._submit(str(p))

    def get(self, path: Path):
        key = str(path)
        self._submit(key)
        return self.futures[key].result()

    def release(self, path: Path) -> None:
        key = str(path)
        self.remaining[key] -= 1
        if self.remaining[key] <= 0:
            self.futures.pop(key, None)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


def _summary_line(pair: PairSpec, result_name: str, doc: Optional[dict] = None, reason: Optional[str] = None,
                  resumed: bool = False) -> dict:
    line = {"image1": pair.name1, "image2": pair.name2, "status": "ok" if doc is not None else "failed",
            "reason": reason, "result": result_name if doc is not None else None, "resumed": resumed}
    if doc is not None:
        line.update({
            "counts": doc["counts"],
            "pose_method": doc["pose"]["method"],
            "R": doc["pose"]["R"],
            "t": doc["pose"]["t"],
            "rotation_angle_deg": doc["pose"]["rotation_angle_deg"],
            "timing": doc["timings"],
        })
    return line


def _load_existing(path: Path) -> Optional[dict]:
    try:
        doc = json.loads(path.read_text())
        doc["counts"], doc["pose"], doc["timings"]  # noqa: B018 - a complete llha result
        return doc
    except (OSError, ValueError, KeyError, TypeError):
        return None


@app.command()
def batch(
    folder: Optional[Path] = typer.Argument(None, help="A folder of images (default pairs: consecutive by sorted name)."),
    pairs_file: Optional[Path] = typer.Option(None, "--pairs", help="Pairs file: 'img1 img2 [K1 (9 numbers) K2 (9 numbers)]' per line."),
    image_dir: Optional[Path] = typer.Option(None, "--image-dir", help="Root of the pairs file's image paths (default: its folder)."),
    exhaustive: bool = typer.Option(False, "--exhaustive", help="All pairs of the folder's images."),
    window: Optional[int] = typer.Option(None, "--window", help="Pair each image with the next W images by name."),
    out_dir: Path = typer.Option(..., "--out-dir", help="Folder for one result JSON per pair and summary.jsonl."),
    resume: bool = typer.Option(False, "--resume", help="Skip pairs whose result file exists."),
    workers: int = typer.Option(2, "--workers", help="Threads for SIFT extraction."),
    K: Optional[str] = typer.Option(None, "--K", help=_K_HELP + " Pairs-file K's take precedence."),
    K2: Optional[str] = typer.Option(None, "--K2", help="Intrinsics of every pair's second image."),
    camera_id: Optional[int] = typer.Option(None, "--camera-id", help="COLMAP camera id in --K (default: the first)."),
    camera_id2: Optional[int] = typer.Option(None, "--camera-id2", help="COLMAP camera id of the second images."),
    weights: Optional[Path] = typer.Option(None, "--weights", help="Checkpoint (default: $LLHA_WEIGHTS or the bundled one)."),
    device: str = typer.Option("cpu", help="Torch device for the network."),
    max_keypoints: int = typer.Option(2000, help="SIFT keypoints per image."),
    max_size: Optional[int] = typer.Option(None, help="Downscale images whose long side is larger."),
    robust: str = typer.Option(DEFAULT_ROBUST, help=_ROBUST_HELP),
    threshold: float = typer.Option(0.0, help="The network keeps a match when its logit is above this."),
    ransac_threshold: float = typer.Option(DEFAULT_RANSAC_THRESHOLD_PX, help="Robust estimator inlier threshold, pixels."),
    seed: int = typer.Option(0, help="Robust estimator seed."),
    colmap_db: Optional[Path] = typer.Option(None, "--colmap-db", help="Add every ok pair to a COLMAP database."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar or summary on stderr."),
):
    """Match many pairs (a folder or a pairs file), SIFT once per image; exit 1 if any pair failed."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from .outputs import check_directory_writable, check_writable, write_json

    _check_flags(max_keypoints, max_size, ransac_threshold)
    if (folder is None) == (pairs_file is None):
        fail("give either a folder of images or --pairs FILE")
    if image_dir is not None and pairs_file is None:
        fail("--image-dir applies to --pairs only")
    if exhaustive and window is not None:
        fail("--exhaustive and --window exclude each other")
    if window is not None and window < 1:
        fail(f"--window {window}: must be at least 1")
    if workers < 1:
        fail(f"--workers {workers}: must be at least 1")
    intr1, intr2 = _intrinsics_options(K, K2, camera_id, camera_id2)
    try:
        if folder is not None:
            if not folder.exists():
                fail(f"{folder}: folder not found")
            if not folder.is_dir():
                fail(f"{folder}: not a folder (for a pairs file use --pairs)")
            pairs = folder_pairs(folder, exhaustive, window)
        else:
            if exhaustive or window is not None:
                fail("--exhaustive / --window apply to a folder, not to --pairs")
            if image_dir is not None and not image_dir.is_dir():
                fail(f"{image_dir}: image folder not found")
            pairs = read_pairs_file(pairs_file, image_dir)
    except ValueError as e:  # includes IntrinsicsError of pairs-file K's
        fail(str(e))
    try:
        check_directory_writable(out_dir)
        if colmap_db is not None:
            check_writable(colmap_db, "COLMAP database")
    except OSError as e:
        fail(str(e))
    matcher = _make_matcher(weights, device, max_keypoints, robust, threshold, max_size, ransac_threshold, seed)
    db = _open_colmap(colmap_db)

    names = _unique_result_names(pairs)
    done = {i: doc for i, n in enumerate(names) if resume and (doc := _load_existing(out_dir / n)) is not None}
    todo = [i for i in range(len(pairs)) if i not in done]
    store = FeatureStore(matcher, [pairs[i] for i in todo], workers, lookahead=2 * workers + 2)
    n_ok = n_failed = n_resumed = 0
    failures: list[str] = []
    t_start = time.perf_counter()
    progress = Progress(TextColumn("[bold]batch"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("{task.fields[status]}"), TimeElapsedColumn(), TextColumn("eta"),
                        TimeRemainingColumn(), console=err, disable=quiet)
    summary_path = out_dir / "summary.jsonl"
    try:
        with open(summary_path, "w", encoding="utf-8") as summary, progress:
            task = progress.add_task("batch", total=len(pairs), status="")
            k = 0  # index into the store's pair list
            for i, (pair, name) in enumerate(zip(pairs, names)):
                if i in done:
                    line = _summary_line(pair, name, done[i], resumed=True)
                    n_resumed += 1
                    n_ok += 1
                else:
                    store.prefetch(k)
                    k += 1
                    try:
                        f1 = store.get(pair.path1)
                        f2 = store.get(pair.path2)
                        result = matcher.match_features(f1, f2, pair.K1 or intr1, pair.K2 or intr2)
                        doc = result.to_dict()
                        write_json(out_dir / name, doc)
                        if db is not None:
                            db.add_result(result, pair.name1, pair.name2, f1.descriptors, f2.descriptors)
                        line = _summary_line(pair, name, doc)
                        n_ok += 1
                    except PAIR_ERRORS as e:
                        reason = _first_line(e)
                        line = _summary_line(pair, name, reason=reason)
                        failures.append(f"{pair.name1} / {pair.name2}: {reason}")
                        n_failed += 1
                    finally:
                        store.release(pair.path1)
                        store.release(pair.path2)
                summary.write(json.dumps(line) + "\n")
                summary.flush()
                progress.update(task, advance=1, status=f"ok {n_ok} failed {n_failed}")
    except OSError as e:
        fail(f"{summary_path}: {e.strerror or e}")
    finally:
        store.close()
        if db is not None:
            db.close()
    if not quiet:
        for f in failures[:20]:
            err.print(f"[red]failed:[/] {escape(f)}", highlight=False, soft_wrap=True)
        if len(failures) > 20:
            err.print(escape(f"... and {len(failures) - 20} more failures (see {summary_path})"), highlight=False)
        err.print(escape(f"{len(pairs)} pairs: {n_ok} ok ({n_resumed} resumed), {n_failed} failed in "
                         f"{time.perf_counter() - t_start:.1f} s; results in {out_dir}, summary {summary_path}"),
                  highlight=False, soft_wrap=True)
    if n_failed:
        raise typer.Exit(1)
