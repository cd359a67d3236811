"""llha_cli.matcher_config: every matcher setting checked at construction, torch-free."""

from __future__ import annotations

import subprocess
import sys

import pytest

from llha_cli.errors import ConfigError, LlhaError
from llha_cli.matcher_config import MatcherConfig


@pytest.mark.parametrize(
    "field, value, needle",
    [
        ("robust", "foo", "robust method 'foo'"),
        ("keep_logit", float("nan"), "keep_logit nan"),
        ("keep_logit", float("inf"), "keep_logit inf"),
        ("ransac_threshold_px", 0.0, "ransac_threshold_px 0.0"),
        ("ransac_threshold_px", float("nan"), "ransac_threshold_px nan"),
        ("seed", 2**31, "seed 2147483648"),
        ("seed", -1, "seed -1"),
        ("max_keypoints", 3, "max_keypoints 3"),
        ("max_keypoints", 2**31, "max_keypoints 2147483648: must be between 8 and 1000000"),
        ("max_size", 4, "max_size 4"),
        ("device", "tpu", "device 'tpu'"),
        ("device", "cuda:x", "device 'cuda:x'"),
        ("uncalibrated", "guess", "uncalibrated model 'guess'"),
        ("backend", "jax", "backend 'jax'"),
        ("nn_search", "fast", "nn_search 'fast'"),
        ("ransac_iterations", 0, "ransac_iterations 0"),
        ("ransac_iterations", 2.5, "ransac_iterations 2.5"),
        ("sift_contrast", 0.0, "sift_contrast 0.0"),
        ("sift_contrast", 1.0, "sift_contrast 1.0"),
        ("sift_contrast", float("nan"), "sift_contrast nan"),
        ("sift_contrast", True, "sift_contrast True"),
        ("candidates", "some", "candidates 'some'"),
        ("descriptors", "orb", "descriptors 'orb'"),
        ("refine_scale_px", 0.0, "refine_scale_px 0.0"),
        ("guided_refinement", "yes", "guided_refinement 'yes'"),
        ("refine_scale_px", float("inf"), "refine_scale_px inf"),
        ("camera_focal_factors", [(640, 480, 0.01)], "camera_focal_factors entry"),
        ("camera_focal_factors", [(0, 640, 0.8)], "camera_focal_factors entry"),
        ("camera_focal_factors", [(640, 480, 0.8), (640, 480, 0.9)], "one entry a size"),
        ("camera_focal_factors", [(640.5, 480, 0.8)], "camera_focal_factors entry"),
        ("camera_focal_factors", [(640, 480)], "camera_focal_factors entry"),
        ("camera_focal_factors", None, "camera_focal_factors None"),
    ],
)
def test_bad_values_fail_at_construction(field, value, needle):
    with pytest.raises(ConfigError, match=needle) as e:
        MatcherConfig(**{field: value})
    assert isinstance(e.value, LlhaError) and isinstance(e.value, ValueError)


def test_round_trips_through_a_dict():
    cfg = MatcherConfig(weights="w.safetensors", max_keypoints=4000, robust="none", keep_logit=-1.5, seed=7)
    assert MatcherConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match="unknown matcher option"):
        MatcherConfig.from_dict({**cfg.to_dict(), "threads": 2})


def test_camera_focal_factors_pick_the_focal_length_by_image_size():
    cfg = MatcherConfig(prior_focal_factor=1.1, camera_focal_factors=[[1024, 576, 0.68], (576, 1024, 0.56)])
    assert cfg.camera_focal_factors == ((576, 1024, 0.56), (1024, 576, 0.68))  # as a JSON document gives them
    assert cfg.focal_factor_of((1024, 576)) == 0.68 and cfg.focal_factor_of((576, 1024)) == 0.56
    assert cfg.focal_factor_of((800, 600)) == 1.1  # a size without an entry: prior_focal_factor
    assert MatcherConfig.from_dict(cfg.to_dict()) == cfg
    assert MatcherConfig().focal_factor_of((640, 480)) is None  # the prior's 1.2


def test_the_public_configs_import_without_torch():
    code = (
        "import sys\nfrom llha_cli import LLHAConfig, MatcherConfig, LlhaError\nMatcherConfig()\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


def test_the_inlier_threshold_is_the_estimators_own_unless_given():
    from llha_cli.robust import poselib_available

    if poselib_available():
        assert MatcherConfig().inlier_threshold_px == 2.0  # PoseLib: 2 px, refined at 0.25 px
        assert MatcherConfig().refine_scale_px == 0.25
    assert MatcherConfig(robust="magsac").inlier_threshold_px == 1.0  # OpenCV's keep 1 px
    assert MatcherConfig().replace(robust="ransac").inlier_threshold_px == 1.0  # resolved when read, not stored
    assert MatcherConfig(robust="magsac", ransac_threshold_px=3).inlier_threshold_px == 3.0
