"""``llha register``: align one photo onto another with an affine or homography transform,
a thin layer over :meth:`llha_cli.pipeline.Matcher.register`."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ..defaults import DEFAULT_REGISTER_THRESHOLD_PX, REGISTRATION_MODELS
from . import options as o
from .common import (
    check_at_least,
    check_input_image,
    check_not_an_input,
    check_positive,
    err,
    escape,
    fail,
    load_matcher,
    warn,
    write_stdout,
)


@o.with_matcher_options(pose=False)
def register(
    source: Path = typer.Argument(..., help="The image to align."),
    target: Path = typer.Argument(..., help="The image it is aligned onto."),
    model: str = typer.Option("homography", "--model", help="Transform: homography or affine."),
    transform_threshold: o.TransformThreshold = DEFAULT_REGISTER_THRESHOLD_PX,
    threshold_px: o.DeprecatedTransformThreshold = None,
    as_json: o.AsJson = False,
    out: Optional[Path] = typer.Option(None, "--out", help="Write the result to FILE.json."),
    warp: Optional[Path] = typer.Option(None, "--warp", help="Write the source warped onto the target (PNG / JPEG)."),
    checkerboard: Optional[Path] = typer.Option(
        None, "--checkerboard", help="Write a checkerboard of the warped source and the target (PNG / JPEG)."
    ),
    tile: int = typer.Option(64, "--tile", help="Checkerboard square size, pixels of the target."),
    quiet: o.Quiet = False,
    config=None,
):
    """Register two photos (aerial, satellite, documents, planar scenes): SIFT, LLHA-Net
    scores, a robust affine or homography fit."""
    import cv2

    from ..checkpoint import resolve_backend
    from ..defaults import FIGURE_SUFFIXES
    from ..errors import PipelineError, first_line
    from ..extraction import extract_pair
    from ..images import ImageError
    from ..io.drawing import write_image
    from ..io.results import check_writable, dumps_json, result_document, write_json
    from ..registration import render_overlays

    if model not in REGISTRATION_MODELS:
        fail(f"--model {model!r}: choose from {', '.join(REGISTRATION_MODELS)}")
    threshold_px = o.transform_threshold(transform_threshold, threshold_px)
    check_positive("--transform-threshold", threshold_px)
    check_at_least("--tile", tile, 2)
    try:
        resolve_backend(config.backend, config.device)
    except ValueError as e:
        fail(str(e))
    check_not_an_input((out, warp, checkerboard), (source, target))
    if out is not None and out.suffix.lower() != ".json":
        fail(f"{out}: --out writes JSON, name it .json")
    for path in (warp, checkerboard):
        if path is not None and path.suffix.lower() not in FIGURE_SUFFIXES:
            fail(f"{path}: images are written as PNG or JPEG, name it .png or .jpg")
    try:
        for path in (out, warp, checkerboard):
            if path is not None:
                check_writable(path)
    except OSError as e:
        fail(str(e))
    for path in (source, target):
        check_input_image(path)
    try:  # before the network: bad images fail fast
        f1, f2 = extract_pair(source, target, names=(str(source), str(target)), **config.extraction)
    except (ImageError, PipelineError, OSError) as e:
        fail(str(e))
    except cv2.error as e:
        fail(f"{source} / {target}: {first_line(e)}")
    matcher = load_matcher(config)
    try:
        result = matcher.register_features(f1, f2, model, threshold_px)
    except (PipelineError, cv2.error, RuntimeError) as e:
        fail(first_line(e))
    try:
        if out is not None:
            write_json(out, result_document(result))
        if warp is not None or checkerboard is not None:
            warped, board = render_overlays(result, source, target, tile)
            if warp is not None:
                write_image(warp, warped)
            if checkerboard is not None:
                write_image(checkerboard, board)
    except (OSError, ValueError) as e:  # ImageError is a ValueError
        fail(str(e))
    except cv2.error as e:
        fail(f"{source} / {target}: {first_line(e)}")
    if not quiet:
        for w in result.warnings:
            warn(w)
        c = result.counts()
        err().print(
            escape(
                f"{source.name} -> {target.name}: {result.model}, {c['matches']} matches, "
                f"{c['network_inliers']} kept by the network, {c['inliers']} inliers"
            ),
            highlight=False,
        )
        H = result.H
        err().print("\n".join("  [" + "  ".join(f"{v:+.6g}" for v in row) + "]" for row in H), highlight=False)
    if as_json:
        write_stdout(dumps_json(result_document(result)) + "\n")
