"""The match figure: bounded size, a header, the line cap, rejected and epipolar lines."""

import numpy as np
import pytest

from llha_cli.extraction import extract_pair
from llha_cli.io.drawing import score_colours
from llha_cli.pipeline import Matcher


@pytest.fixture(scope="module")
def example_match(example_dir):
    f1, f2 = extract_pair(example_dir / "leuvenA.jpg", example_dir / "leuvenB.jpg", max_keypoints=800)
    return Matcher(max_keypoints=800).match_features(f1, f2, example_dir / "K.txt"), f1.image, f2.image


def _red(img):
    b, g, r = (img[..., i].astype(int) for i in range(3))
    return int(((r > 150) & (g < 110) & (b < 110)).sum())


def test_figure_has_a_header_and_stays_bounded(example_match):
    from llha_cli.io.drawing import draw_result

    result, im1, im2 = example_match
    fig = draw_result(result, im1, im2, max_width=1000)
    assert fig.dtype == np.uint8 and fig.shape[1] <= 1000
    photo_h = round(im1.color.shape[0] * fig.shape[1] / (im1.color.shape[1] + im2.color.shape[1]))
    assert fig.shape[0] > photo_h + 20  # the header band sits above the photos
    np.testing.assert_array_equal(fig, draw_result(result, im1, im2, max_width=1000))  # deterministic


def test_a_rerun_draws_the_same_figure(example_match):
    """Only the timings differ between two runs of one pair, and the figure does not show them."""
    import dataclasses

    from llha_cli.io.drawing import draw_result

    result, im1, im2 = example_match
    slower = dataclasses.replace(result, timings={k: 10 * v + 1 for k, v in result.timings.items()})
    np.testing.assert_array_equal(draw_result(result, im1, im2), draw_result(slower, im1, im2))


def test_line_cap_rejected_and_epipolar_lines_change_the_figure(example_match):
    from llha_cli.io.drawing import draw_result

    result, im1, im2 = example_match
    full = draw_result(result, im1, im2)
    capped = draw_result(result, im1, im2, max_lines=5)
    green = [int(((f[..., 1] > 180) & (f[..., 2] < 120)).sum()) for f in (full, capped)]
    assert green[1] < green[0] / 3
    assert _red(draw_result(result, im1, im2, draw_rejected=True)) > _red(full)
    assert (draw_result(result, im1, im2, epipolar=4) != full).sum() > 1000


def test_score_colours_run_from_red_to_green():
    c = score_colours(np.array([-10.0, 2.0, 10.0])).astype(int)  # BGR
    assert c[0, 2] > 200 and c[0, 1] < 60  # red
    assert c[2, 1] > 200 and c[2, 2] < 60  # green
    assert c[1, 1] > 150 and c[1, 2] > 150  # yellow in between
