"""``llha match``: one pair, a thin layer over :class:`llha_cli.pipeline.Matcher`."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ..defaults import DEFAULT_COLMAP_CAMERA_MODEL, DEFAULT_MAX_LINES
from . import options as o
from .common import (
    check_at_least,
    check_input_image,
    check_not_an_input,
    fail,
    intrinsics_options,
    load_matcher,
    open_colmap,
    print_fields,
    warn,
    write_stdout,
)


def print_summary(result, image1: Path, image2: Path) -> None:
    """The human summary of a :class:`~llha_cli.pipeline.MatchResult` on stderr."""
    for w in result.warnings:
        warn(w)
    c = result.counts()
    i1, i2 = result.intrinsics1, result.intrinsics2
    fallback = f" (fallback: {result.pose_fallback})" if result.pose_fallback else ""
    ax, t, g, tm = result.rotation_axis, result.t, result.geometry, result.timings
    undetermined = "" if g is None or g.translation_determined else " (undetermined)"
    rows = [
        ("images", f"{image1.name} ({result.image_size1[0]}x{result.image_size1[1]}) -> "
                   f"{image2.name} ({result.image_size2[0]}x{result.image_size2[1]})"),
        ("intrinsics", f"{i1.source} ({i1.origin})" + ("" if i2 is i1 else f" / {i2.source} ({i2.origin})")),
        ("keypoints", f"{c['keypoints1']} / {c['keypoints2']}"),
        ("matches", f"{c['matches']} nearest-neighbour, {c['network_inliers']} kept by the network, "
                    f"{c['inliers']} inliers ({100 * c['inlier_ratio']:.1f}%)"),
        ("pose", result.pose_method + fallback),
        ("rotation", f"{result.rotation_angle_deg:.2f} deg about ({ax[0]:+.3f}, {ax[1]:+.3f}, {ax[2]:+.3f})"),
        ("translation", f"({t[0]:+.3f}, {t[1]:+.3f}, {t[2]:+.3f}) (unit length){undetermined}"),
    ]  # fmt: skip
    if g is not None:
        rows.append(("geometry", f"{g.config}: median triangulation angle {g.median_triangulation_angle_deg:.2f} deg, "
                                 f"homography explains {g.num_H_inliers} / {g.num_E_inliers} inliers"))  # fmt: skip
    stages = ("load", "sift", "matching", "network", "pose", "total")
    rows.append(("timings", ", ".join(f"{k} {1000 * tm[k]:.0f} ms" for k in stages)))
    print_fields(rows)


def colmap_names(image1: Path, image2: Path) -> tuple[str, str]:
    """Image names for the COLMAP database: file names, or whole paths when they clash."""
    if image1.name != image2.name:
        return image1.name, image2.name
    return image1.as_posix(), image2.as_posix()


@o.with_matcher_options()
def match(
    image1: Path = typer.Argument(..., help="First image."),
    image2: Path = typer.Argument(..., help="Second image."),
    K: o.KOption = None,
    K2: o.K2Option = None,
    camera_id: o.CameraId = None,
    camera_id2: o.CameraId2 = None,
    as_json: o.AsJson = False,
    out: Optional[Path] = typer.Option(None, "--out", help="Write the result to FILE.json or FILE.npz."),
    draw: Optional[Path] = typer.Option(None, "--draw", help="Write the match figure (PNG or JPEG by the suffix)."),
    draw_rejected: bool = typer.Option(False, "--draw-rejected", help="Also draw rejected matches (faint red)."),
    draw_max_lines: int = typer.Option(
        DEFAULT_MAX_LINES,
        "--draw-max-lines",
        help="At most this many match lines in the drawing (a fixed random subset beyond).",
    ),
    draw_epipolar: int = typer.Option(0, "--draw-epipolar", help="Draw the epipolar lines of this many inliers."),
    colmap_db: Optional[Path] = typer.Option(
        None, "--colmap-db", help="Add keypoints, matches and geometry to a COLMAP database."
    ),
    colmap_camera: o.ColmapCamera = DEFAULT_COLMAP_CAMERA_MODEL,
    quiet: o.Quiet = False,
    config=None,
):
    """Match two photos: SIFT, LLHA-Net scores, relative pose (E, F, R, t)."""
    import cv2

    from ..camera import IntrinsicsError
    from ..checkpoint import resolve_backend
    from ..defaults import FIGURE_SUFFIXES
    from ..errors import PipelineError, first_line
    from ..extraction import ExtractionSkipped, extract_pair_async
    from ..images import ImageError
    from ..io.results import RESULT_SUFFIXES, check_writable, dumps_json, result_document, write_result
    from .prefetch import take_prefetched

    check_not_an_input((out, draw, colmap_db), (image1, image2))
    o.check_colmap_camera(colmap_camera)
    if out is not None and out.suffix.lower() not in RESULT_SUFFIXES:
        fail(f"{out}: unsupported output type {out.suffix or '(none)'} (use .json or .npz)")
    if draw is not None and draw.suffix.lower() not in FIGURE_SUFFIXES:
        fail(f"{draw}: --draw writes PNG or JPEG, name it .png or .jpg")
    if (draw_rejected or draw_epipolar) and draw is None:
        fail("--draw-rejected / --draw-epipolar need --draw FILE.png")
    check_at_least("--draw-max-lines", draw_max_lines, 1)
    check_at_least("--draw-epipolar", draw_epipolar, 0)
    try:
        for path, what in ((out, "result"), (draw, "drawing"), (colmap_db, "COLMAP database")):
            if path is not None:
                check_writable(path, what)
    except OSError as e:
        fail(str(e))
    intr1, intr2 = intrinsics_options(K, K2, camera_id, camera_id2)
    for path in (image1, image2):
        check_input_image(path)
    try:
        numpy_backend = resolve_backend(config.backend, config.device) == "numpy"
    except ValueError as e:
        fail(str(e))

    # Both images are decoded and SIFTed on a background thread (from before the command line
    # was parsed, when main() could read it: prefetch.py); the numpy network loads meanwhile.
    # The torch backend waits for them: bad inputs fail without importing torch.
    def extract():
        return extract_pair_async(image1, image2, names=(str(image1), str(image2)), **config.extraction)

    pending = take_prefetched(image1, image2, config.extraction) or extract()
    matcher = None
    if numpy_backend:
        matcher = load_matcher(config)
    try:
        try:
            f1, f2 = pending.result()
        except ExtractionSkipped:  # too large to prefetch: extracted now
            f1, f2 = extract().result()
    except (ImageError, PipelineError, OSError) as e:
        fail(str(e))
    except cv2.error as e:
        fail(f"{image1} / {image2}: {first_line(e)}")
    if matcher is None:
        matcher = load_matcher(config)
    try:
        result = matcher.match_features(f1, f2, intr1, intr2)
    except (ImageError, IntrinsicsError, PipelineError) as e:
        fail(str(e))
    except (cv2.error, RuntimeError) as e:
        fail(f"{image1} / {image2}: {first_line(e)}")
    db = None
    try:
        if out is not None:
            write_result(out, result)
        if draw is not None:
            from ..io.drawing import draw_result, write_image  # OpenCV drawing code, only for --draw

            write_image(draw, draw_result(result, f1.image, f2.image, draw_rejected, draw_max_lines, draw_epipolar))
        db = open_colmap(colmap_db, colmap_camera)
        if db is not None:
            db.add_result(result, *colmap_names(image1, image2), f1.descriptor_bytes(), f2.descriptor_bytes())
            db.close()
    except (OSError, ValueError) as e:
        fail(str(e))
    if not quiet:
        print_summary(result, image1, image2)
    for note in db.notes if db is not None else ():  # even with -q: it is about an existing file's contents
        warn(note)
    if as_json:
        write_stdout(dumps_json(result_document(result)) + "\n")
