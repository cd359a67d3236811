"""Decoding and SIFT of a pair in the background (llha_cli/extraction.py)."""

import subprocess
import sys

import numpy as np
import pytest

from llha_cli.extraction import ExtractionSkipped, extract_features, extract_pair_async
from llha_cli.images import ImageError


def same_features(f, g):
    assert (f.name, f.original_size, f.processed_size) == (g.name, g.original_size, g.processed_size)
    np.testing.assert_array_equal(f.keypoints, g.keypoints)
    np.testing.assert_array_equal(f.descriptors, g.descriptors)
    np.testing.assert_array_equal(f.scale_angle, g.scale_angle)


def test_a_pair_in_the_background_is_each_image_on_its_own(corner_pair):
    a, b = corner_pair["a"], corner_pair["b"]
    f1, f2 = extract_pair_async(a, b, max_keypoints=500, names=("a", "b")).result()
    same_features(f1, extract_features(a, max_keypoints=500, name="a"))
    same_features(f2, extract_features(b, max_keypoints=500, name="b"))


def test_the_two_sifts_of_a_pair_run_one_after_the_other(corner_pair, monkeypatch):
    """Not on two threads: OpenCV's SIFT keeps the cores busy itself, and two at once raise the peak memory."""
    import threading
    import time

    from llha_cli import extraction

    spans, real = [], extraction.detect_features

    def timed(*args, **kwargs):
        t0 = time.perf_counter()
        out = real(*args, **kwargs)
        spans.append((t0, time.perf_counter(), threading.current_thread().name))
        return out

    monkeypatch.setattr(extraction, "detect_features", timed)
    extract_pair_async(corner_pair["a"], corner_pair["b"], max_keypoints=500).result()
    (s1, e1, t1), (s2, e2, t2) = sorted(spans)
    assert e1 <= s2 and t1 == t2


def test_when_the_first_sift_fails_the_second_image_is_not_sifted(corner_pair, monkeypatch):
    from llha_cli import extraction
    from llha_cli.errors import PipelineError

    calls = []

    def failing(*args, **kwargs):
        calls.append(1)
        raise PipelineError("a.png: no SIFT keypoints")

    monkeypatch.setattr(extraction, "detect_features", failing)
    pending = extract_pair_async(corner_pair["a"], corner_pair["b"])
    for future in pending.futures:
        with pytest.raises(PipelineError, match="no SIFT keypoints"):
            future.result()
    assert calls == [1]


def test_an_unreadable_image_fails_both_halves_with_its_error(corner_pair, bad_inputs):
    pending = extract_pair_async(corner_pair["a"], bad_inputs["notimage"])
    for future in pending.futures:
        with pytest.raises(ImageError, match="notimage.jpg"):
            future.result()


def test_a_pair_over_max_pixels_is_decoded_but_not_sifted(corner_pair):
    with pytest.raises(ExtractionSkipped, match="more than 100"):
        extract_pair_async(corner_pair["a"], corner_pair["b"], max_pixels=100).result()


def test_the_module_starts_sift_without_the_pipeline_network_or_command_line():
    """``llha match`` imports this module, starts SIFT, then imports the rest (prefetch.py)."""
    probe = "import sys, llha_cli.extraction; print(' '.join(sorted(sys.modules)))"
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    loaded = set(run.stdout.split())
    heavy = {"llha_cli.pipeline", "llha_cli.numpy_model", "llha_cli.checkpoint", "poselib", "typer", "torch"}
    assert not loaded & heavy


def test_the_strongest_keypoints_are_those_an_extraction_at_that_budget_finds(example_dir):
    # self-calibration fits the batch's features at fewer keypoints (llha_cli.shared_features)
    image = sorted(example_dir.glob("*.jpg"))[0]
    full = extract_features(image, max_keypoints=2000, keep_image=False)
    few = extract_features(image, max_keypoints=500, keep_image=False)
    top = full.strongest(500)
    assert len(top) == 500 and top.cell_index is None and full.strongest(5000) is full
    np.testing.assert_array_equal(top.keypoints, few.keypoints)  # sorted by response, then position

    def rows(f):  # keypoints at one position (several orientations) come in OpenCV's order: compare as sets
        return np.unique(np.hstack([f.keypoints, f.scale_angle, f.descriptors]), axis=0)

    np.testing.assert_array_equal(rows(top), rows(few))
