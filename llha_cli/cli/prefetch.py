"""``llha match`` starts SIFT before its command line is parsed.

Importing typer and the command's modules takes about 70 ms that a plain OpenCV script does
not spend (``benchmarks/process_speed.txt``). :func:`start_match_prefetch` reads the two
image paths and the SIFT settings straight from ``argv`` and starts
:func:`~llha_cli.extraction.extract_pair_async` on them, so both images are decoded and SIFTed
while those imports run (OpenCV's SIFT releases the GIL). The command then takes the
prefetched pair with :func:`take_prefetched` only when its parsed paths and SIFT settings
are exactly the ones the prefetch used: the prefetch can make ``llha match`` faster, never
different. A command line this scan does not fully understand (an unknown option, ``--help``,
``--``, a missing value) or SIFT settings the command refuses start nothing; neither do image
files larger than :data:`PREFETCH_MAX_BYTES` together, and a pair that decodes to more than
:data:`PREFETCH_MAX_PIXELS` is not SIFTed (the command then extracts it itself): for large
images the imports are a small share of the command, and a command line that fails on another
option would wait for their SIFT before the process could exit.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

# ``llha match``'s options that take no value, and those that take one value but leave the
# SIFT settings alone (tests/test_cli_prefetch.py checks both sets against the command's own).
MATCH_FLAGS = frozenset({"--json", "--draw-rejected", "--quiet", "-q", "--guided-refinement", "--no-guided-refinement"})
MATCH_VALUE_OPTIONS = frozenset({
    "--K", "--K2", "--camera-id", "--camera-id2", "--out", "--draw", "--draw-max-lines", "--draw-epipolar",
    "--colmap-db", "--colmap-camera", "--weights", "--device", "--backend", "--uncalibrated", "--nn-search",
    "--candidates", "--robust", "--keep-logit", "--threshold", "--ransac-threshold", "--refine-scale",
    "--ransac-iterations", "--min-verified-inliers", "--seed",
})  # fmt: skip
# the options that set the SIFT settings: option -> (keyword of extract_pair_async, type)
MATCH_EXTRACTION_OPTIONS = {
    "--max-keypoints": ("max_keypoints", int),
    "--max-size": ("max_size", int),
    "--sift-contrast": ("contrast_threshold", float),
    "--descriptors": ("descriptors", str),
}

PREFETCH_MAX_BYTES = 4 << 20  # the two files, checked before decoding
PREFETCH_MAX_PIXELS = 4_200_000  # the two decoded images (two 2 MP photos): SIFT in about a second

_prefetched: tuple[tuple, Any] | None = None  # (key, PendingPair) of the one prefetch a process makes


def scan_match_args(args: list[str]) -> tuple[Path, Path, dict[str, Any]] | None:
    """The two images and the SIFT options (only those given) of ``llha match``'s arguments
    ``args`` (after ``match``), or None when the scan cannot be sure of them."""
    positional: list[str] = []
    extraction: dict[str, Any] = {}
    i = 0
    while i < len(args):
        token = args[i]
        if not token.startswith("-") or token == "-":
            positional.append(token)
            i += 1
            continue
        name, eq, value = token.partition("=")
        if name in MATCH_FLAGS and not eq:
            i += 1
            continue
        if name not in MATCH_VALUE_OPTIONS and name not in MATCH_EXTRACTION_OPTIONS:
            return None  # --help, --, a typo, a short option cluster: leave it to the parser
        if not eq:
            if i + 1 >= len(args):
                return None
            value = args[i + 1]
            i += 1
        i += 1
        if name in MATCH_EXTRACTION_OPTIONS:
            keyword, kind = MATCH_EXTRACTION_OPTIONS[name]
            try:
                extraction[keyword] = kind(value)
            except ValueError:
                return None
    if len(positional) != 2:
        return None
    return Path(positional[0]), Path(positional[1]), extraction


def _key(image1: Path, image2: Path, extraction: dict[str, Any]) -> tuple:
    return str(image1), str(image2), tuple(sorted(extraction.items()))


def start_match_prefetch(args: list[str]) -> bool:
    """Start SIFT of ``llha match``'s two images (``args``: its arguments after ``match``)
    with the settings the command line gives; False when it starts nothing."""
    global _prefetched
    _prefetched = None  # a prefetch belongs to one command line
    scanned = scan_match_args(args)
    if scanned is None:
        return False
    image1, image2, given = scanned
    from ..errors import ConfigError
    from ..extraction import extract_pair_async
    from ..matcher_config import MatcherConfig

    fields = {"contrast_threshold": "sift_contrast"}  # extraction keyword -> MatcherConfig field
    try:
        extraction = MatcherConfig(**{fields.get(k, k): v for k, v in given.items()}).extraction
    except (ConfigError, TypeError, ValueError):
        return False  # the command refuses these settings; nothing to start
    try:
        if not (image1.is_file() and image2.is_file()):
            return False  # the command's own checks report it
        if image1.stat().st_size + image2.stat().st_size > PREFETCH_MAX_BYTES:
            return False
    except OSError:
        return False
    names = (str(image1), str(image2))
    pending = extract_pair_async(image1, image2, names=names, max_pixels=PREFETCH_MAX_PIXELS, **extraction)
    _prefetched = (_key(image1, image2, extraction), pending)
    return True


def discard_prefetch() -> None:
    """Forget an untaken prefetch (``main`` calls it when the command ends)."""
    global _prefetched
    _prefetched = None


def take_prefetched(image1: Path, image2: Path, extraction: dict[str, Any]):
    """The prefetched :class:`~llha_cli.extraction.PendingPair` when it was started on exactly
    these images and SIFT settings (``extraction``: ``MatcherConfig.extraction``), else None.
    A prefetch is handed out once. Its results raise :class:`~llha_cli.extraction.ExtractionSkipped`
    when the pair was too large to prefetch."""
    global _prefetched
    if _prefetched is None:
        return None
    key, pending = _prefetched
    _prefetched = None
    return pending if key == _key(image1, image2, extraction) else None
