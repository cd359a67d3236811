"""Rendered-scene data source: record shapes, labels, determinism, sharded build."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from llha_cli.data.build import build_rendered
from llha_cli.data.records import load_cache
from llha_cli.data.rendered import RenderConfig, TextureBank, generate_rendered_pair


@pytest.fixture(scope="module")
def texture_dir(tmp_path_factory):
    """A few textures: multi-scale noise with gradients, one in a subfolder."""
    root = tmp_path_factory.mktemp("textures")
    (root / "sub").mkdir()
    rng = np.random.default_rng(123)
    yy, xx = np.mgrid[0:300, 0:400].astype(np.float32)
    for i in range(5):
        img = np.zeros((300, 400), np.float32)
        for sigma, amp in ((1.0, 40), (3.0, 60), (8.0, 80)):
            img += amp * cv2.GaussianBlur(rng.standard_normal((300, 400)).astype(np.float32), (0, 0), sigma) * sigma
        img += 60 * np.sin(xx / rng.uniform(10, 60)) + yy * rng.uniform(-0.3, 0.3)
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
        cv2.imwrite(str((root / "sub" if i == 0 else root) / f"tex_{i}.png"), img)
    (root / "notes.txt").write_text("not an image")
    return root


@pytest.fixture(scope="module")
def pairs(texture_dir):
    bank = TextureBank(texture_dir)
    rng = np.random.default_rng(0)
    return [generate_rendered_pair(rng, bank) for _ in range(2)]


def test_texture_bank(texture_dir, tmp_path):
    bank = TextureBank(texture_dir, max_cached=2)
    assert len(bank) == 5  # recursive, images only
    pyr = bank.get(0)
    assert pyr[0].dtype == np.uint8 and pyr[0].ndim == 2
    assert pyr[1].shape[0] == (pyr[0].shape[0] + 1) // 2
    for i in range(4):
        bank.get(i)
    assert len(bank._cache) <= 2
    with pytest.raises(ValueError):
        TextureBank(tmp_path)  # no images


def test_record_shapes_and_values(pairs):
    for rec in pairs:
        n = len(rec)
        assert 50 <= n <= 2000
        assert rec.corr.shape == (n, 4) and rec.side.shape == (n, 5)
        assert rec.epi.shape == (n,) and rec.true_match.shape == (n,) and rec.true_match.dtype == bool
        assert np.all(np.isfinite(rec.corr)) and np.all(np.isfinite(rec.side)) and np.all(np.isfinite(rec.epi))
        assert np.all((rec.side[:, 0] >= 0) & (rec.side[:, 0] <= 1))
        assert set(np.unique(rec.side[:, 1])) <= {0.0, 1.0}
        assert np.allclose(rec.R @ rec.R.T, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(rec.R), 1)
        assert np.linalg.norm(rec.t) > 0
        assert rec.source == "rendered"
        assert rec.meta["scene"] in ("room", "facade", "boxes")
        assert rec.meta["width"] > 0 and rec.meta["height"] > 0


def test_true_matches_agree_with_epipolar_labels(pairs):
    tm = np.concatenate([r.true_match for r in pairs])
    spec = np.concatenate([r.labels("spec") for r in pairs])
    assert tm.sum() >= 10
    assert (tm & spec).sum() / tm.sum() > 0.9
    # true matches are geometrically tight in pixels too
    spx = np.concatenate([r.sampson_px for r in pairs])
    assert np.median(spx[tm]) < 1.5


def test_deterministic(texture_dir, pairs):
    rec = generate_rendered_pair(np.random.default_rng(0), TextureBank(texture_dir, max_cached=1))
    assert np.array_equal(rec.corr, pairs[0].corr)
    assert np.array_equal(rec.true_match, pairs[0].true_match)
    assert np.array_equal(rec.R, pairs[0].R)


def test_build_rendered_writes_and_resumes(texture_dir, tmp_path):
    out = tmp_path / "cache"
    small = RenderConfig(width_range=(320, 400))
    info = build_rendered(out, 3, texture_dir, seed=1, shard_size=2, cfg=small)
    assert info["source"] == "rendered" and info["texture_files"] == 5
    shards = sorted(out.glob("shard_*.npz"))
    assert len(shards) == 2
    stamps = {p.name: p.stat().st_mtime_ns for p in shards}
    recs = load_cache(out)
    assert len(recs) == 3 and all(r.source == "rendered" for r in recs)
    assert all(r.true_match is not None and r.true_match.any() for r in recs)
    seen = []
    build_rendered(out, 3, texture_dir, seed=1, shard_size=2, cfg=small, progress=seen.append)
    assert sum(seen) == 3
    assert {p.name: p.stat().st_mtime_ns for p in sorted(out.glob("shard_*.npz"))} == stamps
    with pytest.raises(ValueError):
        build_rendered(out, 3, texture_dir, seed=2, shard_size=2, cfg=small)
