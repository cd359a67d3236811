"""What every command shares: the error console, one-line failures, option checks, and
the glue that turns library errors into them. torch-free: a command that fails on its
options or inputs never loads the network."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn, Optional

import typer

from ..defaults import DEFAULT_COLMAP_CAMERA_MODEL, MAPPING_DATABASE_INLIERS

if TYPE_CHECKING:
    from rich.console import Console


@functools.cache
def err() -> Console:
    """The stderr console, made on first use: a quiet run that prints nothing (``llha match -q``)
    never imports rich (about 30 ms of a small pair's whole process, ``benchmarks/bench_process.py``)."""
    from rich.console import Console

    return Console(stderr=True)


def escape(text: str) -> str:
    """``text`` with rich markup escaped (file names may contain ``[x]``)."""
    from rich.markup import escape as rich_escape

    return rich_escape(text)


K_HELP = (
    "Intrinsics of both images: a file (3x3 text matrix, 9 numbers, OpenCV YAML/XML with camera_matrix, "
    "COLMAP cameras.txt) or inline fx,fy,cx,cy. Default: the EXIF focal length, else --uncalibrated decides."
)
ROBUST_HELP = (
    "Pose from the network-kept matches: auto (poselib when installed, else magsac), none (no "
    "RANSAC: a deterministic pose from the network's scores), network (the paper's: the network's own "
    "E), ransac, magsac or poselib (samples the matches best-first by network score)."
)
BACKEND_HELP = "The network's forward: auto (numpy on the CPU, no torch import; torch on a GPU), numpy or torch."
UNCALIBRATED_HELP = (
    "Without intrinsics (no --K, no EXIF focal length): auto (shared-focal when the pose rotates "
    "at least 2 deg, else prior), prior (E with f = 1.2 max(w, h)), shared-focal (estimate one "
    "focal length for both images) or fundamental (F, then the pose with the prior f)."
)
WEIGHTS_HELP = "Checkpoint (default: $LLHA_WEIGHTS or the bundled one)."


def fail(message: str, code: int = 2) -> NoReturn:
    """Print ``error: message`` (taken literally: file names may contain rich markup such
    as ``[x]``) on stderr and exit with ``code``."""
    err().print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def warn(message: str) -> None:
    err().print(f"[yellow]warning:[/] {escape(message)}", highlight=False, soft_wrap=True)


def print_fields(rows: list[tuple[str, str]]) -> None:
    """``name  value`` lines on stderr, the names bold and aligned, the values literal
    (file names may contain rich markup). Plain lines, not a rich Table: its import costs
    about 25 ms, a tenth of a small pair's whole ``llha match``."""
    import textwrap

    width = max((len(name) for name, _ in rows), default=0)
    indent = " " * (width + 2)
    for name, value in rows:
        lines = textwrap.wrap(value, max(20, err().width - len(indent)), break_on_hyphens=False) or [""]
        err().print(f"[bold]{name:<{width}}[/]  {escape(lines[0])}", highlight=False, soft_wrap=True)
        for line in lines[1:]:
            err().print(indent + escape(line), highlight=False, soft_wrap=True)


def check_at_least(option: str, value: Optional[float], minimum: float, maximum: Optional[float] = None) -> None:
    """Fail unless ``value`` (when given) is at least ``minimum`` (and at most ``maximum``)."""
    if value is not None and value < minimum:
        fail(f"{option} {value}: must be at least {minimum}")
    if value is not None and maximum is not None and value > maximum:
        fail(f"{option} {value}: must be at most {maximum}")


def check_positive(option: str, value: Optional[float]) -> None:
    if value is not None and not value > 0:
        fail(f"{option} {value}: must be positive")


def intrinsics_options(K: Optional[str], K2: Optional[str], camera_id: Optional[int], camera_id2: Optional[int]):
    """--K / --K2 / --camera-id / --camera-id2 -> (K1, K2) :class:`~llha_cli.camera.Intrinsics`,
    None where not given."""
    from ..camera import IntrinsicsError, load_intrinsics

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


def load_matcher(config):
    """A :class:`~llha_cli.pipeline.Matcher` of a checked ``config``, or a one-line failure
    (bad checkpoint, unavailable device, torch missing)."""
    from ..errors import LlhaError, first_line
    from ..pipeline import Matcher

    try:
        return Matcher(config)
    except LlhaError as e:
        fail(str(e))
    except (RuntimeError, OSError) as e:
        fail(f"cannot load the model on device {config.device!r}: {first_line(e)}")


def check_weights_file(weights: Optional[Path]) -> None:
    """A ``--weights`` file that is not there fails before torch is imported."""
    if weights is not None and not weights.is_file():
        fail(f"{weights}: weights file not found" if not weights.exists() else f"{weights}: not a file")


def check_input_image(path: Path) -> None:
    if not path.exists():
        fail(f"{path}: file not found")
    if path.is_dir():
        fail(f"{path}: is a directory, not an image")


def check_output_files(*paths: Optional[Path]) -> None:
    """Before a long run: every output file (when given) can be written where it goes
    (:func:`~llha_cli.io.results.check_writable`: its folder is made and takes files, it is no
    folder itself), so the run does not end in a failed write."""
    from ..io.results import check_writable

    for p in paths:
        if p is not None:
            try:
                check_writable(p)
            except OSError as e:
                fail(str(e))


def check_folder_option(option: str, folder: Optional[Path]) -> None:
    """A folder the command creates or reuses (when given): if it exists, it must be a folder
    (``option``: how the user gave it, or "" for an argument)."""
    if folder is None:
        return
    existing = next((p for p in (folder, *folder.parents) if p.exists()), None)  # the folder or its nearest ancestor
    if existing is not None and not existing.is_dir():
        why = "exists and is not a folder" if existing == folder else f"cannot be a folder ({existing} is a file)"
        fail(f"{option + ' ' if option else ''}{folder}: {why}")


def check_not_an_input(outputs, inputs) -> None:
    """No output file may be one of the input images (``--draw A.jpg`` of ``A.jpg``)."""
    for out in outputs:
        if out is None or not out.exists():
            continue
        for image in inputs:
            try:
                same = out.samefile(image)
            except OSError:
                same = False
            if same:
                fail(f"{out}: is an input image; choose another output file name")


def write_stdout(text: str) -> None:
    """Write to stdout, a full disk or closed pipe as one line (stdout is not a file we name)."""
    import sys

    try:
        sys.stdout.write(text)
        sys.stdout.flush()
    except BrokenPipeError:
        raise typer.Exit(1) from None
    except OSError as e:
        fail(f"cannot write the result to stdout: {e.strerror or e}", code=1)


def open_colmap(
    path: Optional[Path],
    camera_model: str = DEFAULT_COLMAP_CAMERA_MODEL,
    inlier_min_logit: Optional[float] = None,
    inlier_source: str = MAPPING_DATABASE_INLIERS,
):
    if path is None:
        return None
    from ..io.colmap import ColmapDatabase

    try:
        return ColmapDatabase(path, camera_model, inlier_min_logit, inlier_source)
    except OSError as e:
        fail(str(e))


def progress_bar(label: str, *columns, disable: bool = False, transient: bool = False):
    """A rich progress bar on stderr: ``label``, bar, done / total, elapsed, ``columns``, eta."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn(f"[bold]{escape(label)}"),
        BarColumn(),
        MofNCompleteColumn(),
        *columns,
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err(),
        disable=disable,
        transient=transient,
    )
