"""llha_cli.feature_cache: SIFT once per image, on disk, handed out as SIFT or RootSIFT."""

import cv2
import numpy as np
import pytest
from conftest import random_texture

from llha_cli.feature_cache import FeatureCache
from llha_cli.features import describe, root_sift


def test_rootsift_is_l1_normalised_square_roots():
    d = np.random.default_rng(0).random((5, 128)).astype(np.float32) * 100
    r = root_sift(d)
    np.testing.assert_allclose((r * r).sum(1), 1.0, rtol=1e-5)  # unit L2 norm: sqrt of an L1-unit vector
    assert describe(d, "sift") is d
    with pytest.raises(ValueError, match="descriptors 'orb'"):
        describe(d, "orb")


def test_the_disk_keeps_sift_and_each_cache_hands_out_its_kind(tmp_path):
    img = tmp_path / "a.png"
    cv2.imwrite(str(img), random_texture(240, 320, seed=3))
    folder = tmp_path / "cache"
    sift = FeatureCache(folder, 500).get(img)
    assert len(list(folder.glob("*.npz"))) == 1
    rs = FeatureCache(folder, 500, "rootsift").get(img)  # read from the same file
    np.testing.assert_array_equal(rs.keypoints, sift.keypoints)
    np.testing.assert_allclose(rs.descriptors, root_sift(sift.descriptors))
    again = FeatureCache(folder, 500).get(img)
    np.testing.assert_array_equal(again.descriptors, sift.descriptors)  # the file was not overwritten
    with pytest.raises(ValueError, match="descriptors 'orb'"):
        FeatureCache(folder, 500, "orb")


def test_a_file_from_before_keypoint_frames_is_sifted_again(tmp_path):
    img = tmp_path / "a.png"
    cv2.imwrite(str(img), random_texture(240, 320, seed=4))
    folder = tmp_path / "cache"
    want = FeatureCache(folder, 500).get(img)
    assert want.scale_angle.shape == (len(want), 2)
    (file,) = folder.glob("*.npz")
    np.savez(file, kp=want.keypoints, desc=want.descriptors, scores=want.scores, size=np.array(want.image_size))
    again = FeatureCache(folder, 500).get(img)  # 0.17's file: no scale_angle, so SIFT runs again and rewrites it
    np.testing.assert_array_equal(again.scale_angle, want.scale_angle)
    with np.load(file) as z:
        np.testing.assert_array_equal(z["scale_angle"], want.scale_angle)


def test_a_degrading_cache_keeps_its_own_files_at_the_copies_size(tmp_path):
    img = tmp_path / "frame.png"
    cv2.imwrite(str(img), random_texture(900, 1200, seed=4))
    folder = tmp_path / "cache"
    plain = FeatureCache(folder, 500).get(img)
    degraded = FeatureCache(folder, 500, degrade="handheld").get(img)
    assert plain.image_size == (1200, 900) and max(degraded.image_size) <= 800
    assert len(list(folder.glob("*.npz"))) == 2  # neither overwrote the other
    again = FeatureCache(folder, 500, degrade="handheld").get(img)
    np.testing.assert_array_equal(again.keypoints, degraded.keypoints)
    with pytest.raises(ValueError, match="degrade 'blur'"):
        FeatureCache(folder, 500, degrade="blur")
