"""llha_cli.data.degrade: hand-held degradations of photos for the sfm data source."""

import numpy as np
from conftest import random_texture

from llha_cli.data.degrade import DEGRADE_IMAGE, HandheldDegradation, degrade_handheld, motion_blur_kernel
from llha_cli.defaults import DEGRADATIONS


def _differ(a, b) -> bool:
    return a.shape != b.shape or not np.array_equal(a, b)


def test_one_degradation_per_scene_image_and_seed_wherever_the_scenes_are():
    img = random_texture(600, 900, seed=1)
    a = degrade_handheld(img, "/x/kitchen/images/0001.jpg")
    assert a.dtype == np.uint8
    np.testing.assert_array_equal(a, degrade_handheld(img, "/elsewhere/kitchen/images/0001.jpg"))
    assert _differ(a, degrade_handheld(img, "/x/kitchen/images/0002.jpg"))  # another frame
    assert _differ(a, degrade_handheld(img, "/x/office/images/0001.jpg"))  # the same name in another scene
    assert _differ(a, degrade_handheld(img, "/x/kitchen/images/0001.jpg", seed=1))  # another build seed


def test_every_named_degradation_has_a_function():
    assert set(DEGRADE_IMAGE) == set(DEGRADATIONS) - {"none"}


def test_downscaled_to_the_long_side_range_keeping_the_aspect_and_never_upscaled():
    cfg = HandheldDegradation()
    big = random_texture(900, 1200, seed=2)
    for i in range(8):
        out = degrade_handheld(big, f"im{i}.png", cfg=cfg)
        assert cfg.long_side[0] - 1 <= max(out.shape) <= cfg.long_side[1] + 1
        assert abs(out.shape[0] / out.shape[1] - 0.75) * min(out.shape) <= 1.0
    small = random_texture(240, 320, seed=3)
    assert degrade_handheld(small, "a.png", cfg=cfg).shape == small.shape


def test_motion_blur_kernel_is_a_normalised_streak_of_the_asked_length():
    k = motion_blur_kernel(7.0, 0.0)
    assert k.shape == (7, 7) and abs(k.sum() - 1) < 1e-6
    rows = np.nonzero(k.sum(1) > 1e-3)[0]
    assert len(rows) == 1  # horizontal: one row
    vertical = motion_blur_kernel(5.0, np.pi / 2)
    assert len(np.nonzero(vertical.sum(0) > 1e-3)[0]) == 1
