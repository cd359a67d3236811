"""llha_cli.batch_features: a batch's images SIFTed once, for retrieval and then for the pairs,
with the same results as SIFTing them for the pairs."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from conftest import random_texture, render_corner_pair
from helpers import batch_documents

from llha_cli import Matcher, MatcherConfig
from llha_cli.batch import folder_images, folder_pairs, run_batch
from llha_cli.batch_features import extract_images
from llha_cli.retrieval import strongest_root_sift


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """Three views of a textured corner, three unrelated textures and a broken file."""
    d = tmp_path_factory.mktemp("views")
    for i in range(3):
        a, b, *_ = render_corner_pair(seed=0, angle_deg=3.0 * i, centre2=(0.1 * i, 0.02 * i, 0.05 * i))
        cv2.imwrite(str(d / f"a{i}.png"), a if i == 0 else b)
        cv2.imwrite(str(d / f"b{i}.png"), random_texture(240, 320, seed=10 + i))
    (d / "c_broken.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    return d


def test_features_read_back_are_the_ones_sifted(folder, tmp_path):
    config = MatcherConfig(max_keypoints=400)
    images = folder_images(folder)
    with extract_images(images, config.extraction, workers=2, scratch=tmp_path) as ex:
        assert ex.extraction == config.extraction
        for path in images[:-1]:
            want = Matcher(config).extract(path, path.name, False)
            got = ex.features(path)
            np.testing.assert_array_equal(got.keypoints, want.keypoints)
            np.testing.assert_array_equal(got.descriptors, want.descriptors)
            assert got.original_size == want.original_size and got.name == path.name
            np.testing.assert_array_equal(ex.retrieval_descriptors([path])[0], strongest_root_sift(want.descriptors))
        broken = images[-1]
        assert ex.holds(broken) and ex.retrieval_descriptors([broken])[0].shape == (0, 128)
        with pytest.raises(Exception, match="c_broken.png"):
            ex.features(broken)
        assert any(tmp_path.iterdir())
    assert not any(tmp_path.iterdir())  # the scratch folder is gone


def test_retrieval_on_the_batch_sift_finds_the_views_of_one_scene(folder, tmp_path):
    images = folder_images(folder)
    with extract_images(images, MatcherConfig(max_keypoints=2000).extraction, scratch=tmp_path) as ex:
        pairs = folder_pairs(folder, retrieval=2, extracted=ex)
    corner = {(p.name1, p.name2) for p in pairs if p.name1[0] == p.name2[0] == "a"}
    assert corner == {("a0.png", "a1.png"), ("a0.png", "a2.png"), ("a1.png", "a2.png")}


def test_a_batch_on_extracted_features_matches_as_one_that_sifts(folder, tmp_path, test_weights, monkeypatch):
    config = MatcherConfig(max_keypoints=300, weights=str(test_weights), keep_logit=-1e9)
    pairs = folder_pairs(folder, window=2)
    for sub in ("plain", "reused", "other"):
        (tmp_path / sub).mkdir()
    plain = run_batch(Matcher(config), pairs, tmp_path / "plain", processes=False)
    with extract_images(folder_images(folder), config.extraction, scratch=tmp_path) as ex:
        sifted = []
        original = Matcher.extract

        def counting(self, img, name=None, keep_image=True):
            sifted.append(name)
            return original(self, img, name, keep_image)

        monkeypatch.setattr(Matcher, "extract", counting)
        reused = run_batch(Matcher(config), pairs, tmp_path / "reused", processes=False, extracted=ex)
        assert sifted == []  # every image read back, none SIFTed again
        other = MatcherConfig(max_keypoints=200, weights=str(test_weights))  # other SIFT settings: not used
        run_batch(Matcher(other), pairs[:1], tmp_path / "other", processes=False, extracted=ex)
        assert len(sifted) == 2
    assert (plain.ok, plain.failed) == (reused.ok, reused.failed) and plain.failed > 0  # the broken image's pairs
    a, b = batch_documents(tmp_path / "plain"), batch_documents(tmp_path / "reused")
    assert a.keys() == b.keys()
    for name in a:
        assert json.dumps(a[name], sort_keys=True) == json.dumps(b[name], sort_keys=True), name


def test_cli_retrieval_batch_sifts_once_and_leaves_no_scratch(run_cli, folder, tmp_path, test_weights, monkeypatch):
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    args = ("batch", folder, "--window", 1, "--retrieval", 2, "--weights", test_weights, "--max-keypoints", 300, "-q")
    r = run_cli(*args, "--out-dir", tmp_path / "out")
    assert r.returncode == 1 and "Traceback" not in r.stderr  # the broken image's pairs fail, the rest is ok
    lines = [json.loads(x) for x in (tmp_path / "out" / "summary.jsonl").read_text().splitlines()]
    assert sum(x["status"] == "ok" for x in lines) >= 5
    assert not any((tmp_path / "tmp").iterdir())
