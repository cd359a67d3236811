"""Shared fixtures: an untrained test checkpoint, generated images, a CLI runner.

Tests never depend on the trained checkpoint's accuracy: they use ``test_weights`` (a
freshly initialised tiny network, seed 0) unless a test says otherwise.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parent.parent
EXAMPLE_DIR = REPO / "examples" / "leuven"


@pytest.fixture(scope="session")
def test_weights(tmp_path_factory) -> Path:
    """An untrained ``tiny`` checkpoint with ratio+mutual side information."""
    from llha_cli.checkpoint import save_model
    from llha_cli.model import build_model

    torch.manual_seed(0)
    model = build_model("tiny", side_info="ratio+mutual")
    return save_model(model, tmp_path_factory.mktemp("weights") / "w.safetensors", recipe="test")


@pytest.fixture(scope="session")
def example_dir() -> Path:
    return EXAMPLE_DIR


def _cli_env() -> dict:
    env = dict(os.environ)
    env.pop("LLHA_WEIGHTS", None)
    # One intra-op thread: on small shared machines torch's thread pool spins against the
    # other jobs and a tiny network's forward gets 10-50x slower.
    env.update({"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore", "COLUMNS": "200"})
    return env


@pytest.fixture(scope="session")
def run_cli():
    """``run_cli(*args)``: the real ``llha`` command in a subprocess -> CompletedProcess (text)."""

    def run(*args, timeout: float = 120, cwd: Path | None = None) -> subprocess.CompletedProcess:
        cmd = [sys.executable, "-m", "llha_cli", *map(str, args)]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=_cli_env(), cwd=cwd or REPO)

    return run


# ------------------------------------------------------------ generated images ---


def random_texture(height: int, width: int, seed: int) -> np.ndarray:
    """Multi-scale blurred noise, uint8: plenty of SIFT blobs at several scales."""
    rng = np.random.default_rng(seed)
    img = np.zeros((height, width))
    for sigma, amp in ((1.5, 0.6), (4.0, 1.0), (10.0, 1.0)):
        n = cv2.GaussianBlur(rng.normal(size=(height, width)), (0, 0), sigma)
        img += amp * n / n.std()
    img = (img - img.min()) / (img.max() - img.min())
    return (img * 255).astype(np.uint8)


def render_corner_pair(
    seed: int = 0,
    width: int = 480,
    height: int = 360,
    focal: float = 400.0,
    angle_deg: float = 8.0,
    centre2=(0.7, 0.1, 0.2),
):
    """Two views of a textured room corner (walls ``z = 6 + x`` and ``z = 6 - x``, so the
    scene has depth and E is well defined). Camera 1 is at the origin and sees the
    texture as its image; camera 2 sits at ``centre2``, rotated by ``angle_deg``, and is
    ray-cast (concave corner: no occlusion). Returns ``(img1, img2, K, R, t)`` with
    ``x2 ~ K (R X1 + t)``."""
    K = np.array([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1.0]])
    axis = np.array([0.2, 1.0, 0.1])
    R = cv2.Rodrigues(axis / np.linalg.norm(axis) * np.radians(angle_deg))[0]
    C = np.asarray(centre2, float)
    t = -R @ C
    img1 = random_texture(height, width, seed)
    xs, ys = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    rays = np.stack([xs, ys, np.ones_like(xs)], -1) @ np.linalg.inv(K).T @ R  # world directions R^T K^-1 x
    depth = np.full((height, width), np.inf)
    for normal in (np.array([-1.0, 0, 1]), np.array([1.0, 0, 1])):
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (6.0 - normal @ C) / (rays @ normal)
        s[~(s > 0)] = np.inf
        depth = np.minimum(depth, s)
    X = C + rays * depth[..., None]
    p = X @ K.T
    map_x = (p[..., 0] / p[..., 2]).astype(np.float32)
    map_y = (p[..., 1] / p[..., 2]).astype(np.float32)
    img2 = cv2.remap(img1, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=128)
    return img1, img2, K, R, t


@pytest.fixture(scope="session")
def corner_pair(tmp_path_factory):
    """The known-motion pair on disk: dict with paths ``a``, ``b``, and ``K``, ``R``, ``t``."""
    folder = tmp_path_factory.mktemp("corner")
    img1, img2, K, R, t = render_corner_pair()
    cv2.imwrite(str(folder / "a.png"), img1)
    cv2.imwrite(str(folder / "b.png"), img2)
    return {"a": folder / "a.png", "b": folder / "b.png", "K": K, "R": R, "t": t, "dir": folder}


def blob_image(n_blobs: int = 1, size: int = 120) -> np.ndarray:
    """Black image with ``n_blobs`` blurred dots: about 6 SIFT keypoints per dot."""
    img = np.zeros((size, size), np.uint8)
    for i in range(n_blobs):
        cv2.circle(img, (20 + 25 * i, 30 + 20 * i), 4, 255, -1)
    return cv2.GaussianBlur(img, (0, 0), 1.5)


@pytest.fixture(scope="session")
def bad_inputs(tmp_path_factory) -> dict[str, Path]:
    """Files for the error cases, by name."""
    d = tmp_path_factory.mktemp("bad")
    out = {}
    ok, png = cv2.imencode(".png", random_texture(100, 100, 3))
    (d / "truncated.png").write_bytes(png.tobytes()[: len(png) // 2])
    out["truncated"] = d / "truncated.png"
    (d / "notimage.jpg").write_text("this is not an image\n")
    out["notimage"] = d / "notimage.jpg"
    (d / "empty.png").write_bytes(b"")
    out["empty"] = d / "empty.png"
    cv2.imwrite(str(d / "tiny.png"), random_texture(8, 8, 4))
    out["tiny"] = d / "tiny.png"
    cv2.imwrite(str(d / "black.png"), np.zeros((200, 200), np.uint8))
    out["black"] = d / "black.png"
    cv2.imwrite(str(d / "oneblob.png"), blob_image(1))
    out["oneblob"] = d / "oneblob.png"
    (d / "folder.png").mkdir()
    out["folder"] = d / "folder.png"
    (d / "K_garbage.txt").write_text("focal length is about five hundred\n")
    out["K_garbage"] = d / "K_garbage.txt"
    (d / "K_singular.txt").write_text("500 0 320\n0 500 240\n0 0 0\n")
    out["K_singular"] = d / "K_singular.txt"
    (d / "K_negative.txt").write_text("-500 0 320\n0 500 240\n0 0 1\n")
    out["K_negative"] = d / "K_negative.txt"
    (d / "cameras_fisheye.txt").write_text("# Camera list\n1 OPENCV_FISHEYE 480 360 400 400 240 180 0.1 0 0 0\n")
    out["cameras_fisheye"] = d / "cameras_fisheye.txt"
    (d / "cameras.txt").write_text("1 PINHOLE 480 360 400 400 240 180\n")
    out["cameras"] = d / "cameras.txt"
    (d / "garbage.safetensors").write_bytes(b"\x00garbage" * 10)
    out["bad_weights"] = d / "garbage.safetensors"
    (d / "afile").write_text("a regular file\n")
    out["afile"] = d / "afile"
    return out


@pytest.fixture(scope="module")
def single_thread_torch():
    """One torch thread for the module (see ``_cli_env``), restored afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
