import cv2
import numpy as np
import pytest

from llha_cli.features import detect_sift, match_nearest_neighbour, ratio_test


def test_nearest_neighbour_matches_brute_force():
    rng = np.random.default_rng(0)
    d1 = rng.random((300, 128)).astype(np.float32) * 100
    d2 = rng.random((250, 128)).astype(np.float32) * 100
    m = match_nearest_neighbour(d1, d2)
    dist = np.linalg.norm(d1[:, None].astype(np.float64) - d2[None], axis=2)
    order = np.argsort(dist, axis=1)
    np.testing.assert_array_equal(m.idx1, np.arange(300))
    np.testing.assert_array_equal(m.idx2, order[:, 0])
    ref_ratio = dist[np.arange(300), order[:, 0]] / dist[np.arange(300), order[:, 1]]
    np.testing.assert_allclose(m.ratio, ref_ratio, rtol=1e-4)
    back = np.argmin(dist, axis=0)
    np.testing.assert_array_equal(m.mutual, back[order[:, 0]] == np.arange(300))
    assert m.side_info().shape == (300, 2)
    np.testing.assert_array_equal(ratio_test(m.ratio, 0.8), m.ratio < 0.8)
    assert ratio_test(np.array([0.5, 0.79, 0.8, 0.95])).tolist() == [True, True, False, False]


def test_empty_and_single_descriptor_sets():
    assert len(match_nearest_neighbour(np.zeros((0, 128)), np.ones((5, 128)))) == 0
    m = match_nearest_neighbour(np.ones((3, 128)), np.ones((1, 128)))
    assert len(m) == 3 and np.all(m.idx2 == 0) and np.all(m.ratio == 1)


def test_sift_is_deterministic_and_capped():
    rng = np.random.default_rng(1)
    img = cv2.GaussianBlur((rng.random((240, 320)) * 255).astype(np.uint8), (0, 0), 1.5)
    a = detect_sift(img, 300)
    b = detect_sift(img, 300)
    assert 0 < len(a) <= 300 and a.descriptors.shape == (len(a), 128)
    np.testing.assert_array_equal(a.keypoints, b.keypoints)
    assert detect_sift(np.zeros((100, 100), np.uint8)).keypoints.shape == (0, 2)


def test_a_contrast_threshold_leaves_weak_keypoints_out():
    # a textured half and a faint half: at the default threshold the budget fills from both,
    # at a higher one the faint half gives (almost) none
    rng = np.random.default_rng(2)
    tex = cv2.GaussianBlur((rng.random((240, 320)) * 255).astype(np.uint8), (0, 0), 1.5)
    img = tex.copy()
    img[:, 160:] = 128 + (tex[:, 160:].astype(np.int16) - 128) // 32
    weak_allowed = detect_sift(img, 4000)
    strong_only = detect_sift(img, 4000, contrast_threshold=0.04)
    assert len(strong_only) < len(weak_allowed)
    assert np.mean(strong_only.keypoints[:, 0] > 170) < 0.5 * np.mean(weak_allowed.keypoints[:, 0] > 170)


def test_candidates_mutual_or_distinctive():
    from llha_cli.defaults import CANDIDATE_RATIO
    from llha_cli.features import Matches, candidate_mask

    m = Matches(np.arange(4), np.array([3, 2, 1, 0]), np.array([0.5, 0.95, 0.95, CANDIDATE_RATIO], np.float32),
                np.array([False, True, False, False]))  # fmt: skip
    assert candidate_mask(m.ratio, m.mutual).tolist() == [True] * 4
    keep = candidate_mask(m.ratio, m.mutual, "mutual-or-ratio")
    assert keep.tolist() == [True, True, False, False]  # distinctive, mutual, neither, at the threshold
    sub = m.subset(keep)
    assert sub.idx1.tolist() == [0, 1] and sub.idx2.tolist() == [3, 2] and sub.mutual.tolist() == [False, True]
    with pytest.raises(ValueError, match="candidate rule 'some'"):
        candidate_mask(m.ratio, m.mutual, "some")


BLOBS = [(100.0, 80.0, 3.0), (120.3, 90.7, 2.5), (60.0, 140.0, 1.6), (150.0, 60.0, 6.0)]  # centre x, y; sigma


@pytest.mark.parametrize("cx, cy, sigma", BLOBS)
def test_sift_keypoints_sit_on_the_blob_they_detect(cx, cy, sigma):
    """A Gaussian blob centred at (cx, cy) (pixel centres at integers) is found there, at the first
    octaves and beyond; OpenCV itself puts it 0.25 px right of and below (opencv/opencv#23123)."""
    from llha_cli.features import detect_sift

    yy, xx = np.mgrid[0:200, 0:240].astype(np.float64)
    img = np.round(40 + 180 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * sigma**2))).astype(np.uint8)

    def nearest(kp):
        kp = np.asarray(kp, np.float64)
        return kp[np.argmin(np.hypot(kp[:, 0] - cx, kp[:, 1] - cy))] - (cx, cy)

    assert np.abs(nearest(detect_sift(img, 50).keypoints)).max() < 0.05
    opencv = cv2.SIFT_create(nfeatures=50, contrastThreshold=1e-5).detect(img, None)
    np.testing.assert_allclose(nearest([k.pt for k in opencv]), [0.25, 0.25], atol=0.05)


def test_the_frame_change_of_true_matches_is_the_warp_between_the_images():
    # image 2 is image 1 turned a quarter turn and shrunk to half: every true match changes
    # its keypoint frame by a scale of 1/2 and by the same turn
    from conftest import random_texture

    from llha_cli.features import keypoint_frame_change, side_information

    img1 = random_texture(400, 400, seed=5)
    img2 = cv2.resize(cv2.rotate(img1, cv2.ROTATE_90_CLOCKWISE), (200, 200), interpolation=cv2.INTER_AREA)
    f1, f2 = detect_sift(img1, 1000), detect_sift(img2, 1000)
    m = match_nearest_neighbour(f1.descriptors, f2.descriptors)
    side = side_information(m, f1.scale_angle, f2.scale_angle)
    assert side.shape == (len(m), 5) and side.dtype == np.float32
    np.testing.assert_array_equal(side[:, :2], m.side_info())
    # the true position in image 2 of an image-1 point: x2 = (h - 1 - y1) / 2, y2 = x1 / 2 (pixel centres at integers)
    p1, p2 = f1.keypoints[m.idx1], f2.keypoints[m.idx2]
    want = np.stack([(399 - p1[:, 1] + 0.5) / 2 - 0.5, (p1[:, 0] + 0.5) / 2 - 0.5], 1)
    true = np.linalg.norm(p2 - want, axis=1) < 1.5
    assert true.sum() > 50 and (~true).sum() > 20
    log_ratio, cos, sin = side[:, 2], side[:, 3], side[:, 4]
    assert abs(np.median(log_ratio[true]) + 1) < 0.1
    turn = np.degrees(np.arctan2(sin[true], cos[true]))  # OpenCV's angles run clockwise on screen
    assert abs(np.median(turn) - (-90)) < 5 or abs(np.median(turn) - 90) < 5
    assert np.std(log_ratio[true]) < np.std(log_ratio[~true])
    # scales are floored and the ratio clipped: no inf or nan from a degenerate keypoint
    frames = keypoint_frame_change(np.array([[0.0, 10], [2, 0]]), np.array([[3.0, 10], [2e9, 90]]))
    assert np.isfinite(frames).all() and frames[1, 0] == 4 and abs(frames[1, 1]) < 1e-6 and frames[1, 2] == 1
    # without keypoint frames the side information is the ratio and the mutual flag
    assert side_information(m).shape == (len(m), 2)


def test_descriptor_bytes_store_rootsift_as_colmap_scales_its_own():
    from llha_cli.features import describe, descriptor_bytes

    rng = np.random.default_rng(2)
    img = cv2.GaussianBlur((rng.random((240, 320)) * 255).astype(np.uint8), (0, 0), 1.5)
    sift = detect_sift(img, 300).descriptors
    np.testing.assert_array_equal(descriptor_bytes(sift, "sift"), np.round(sift).astype(np.uint8))
    root = describe(sift, "rootsift")
    stored = descriptor_bytes(root, "rootsift")
    assert stored.dtype == np.uint8 and stored.max() > 64  # not rounded to 0 / 1
    np.testing.assert_array_equal(stored, np.clip(np.round(root * 512), 0, 255).astype(np.uint8))
    # the nearest neighbours of the stored bytes are those of the floats (COLMAP can match them again)
    m_float = match_nearest_neighbour(root[:150], root[150:])
    m_bytes = match_nearest_neighbour(stored[:150].astype(np.float32), stored[150:].astype(np.float32))
    assert np.mean(m_float.idx2 == m_bytes.idx2) > 0.95
