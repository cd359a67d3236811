"""Rendered piecewise-planar scenes seen through the real SIFT + nearest-neighbour pipeline.

A scene is a set of textured planar quads (a room interior, building facades over a
ground plane, or cuboids on a ground plane inside a distant environment box), textured
with real photos. Two random pinhole cameras render it with a per-pixel depth buffer;
each image gets its own photometric changes (exposure, gamma, blur, noise, JPEG). Then
the real pipeline runs: OpenCV SIFT (:func:`~llha_cli.features.detect_sift`) and
brute-force nearest-neighbour matching. Records carry the true pose, so the epipolar
labels come from :func:`~llha_cli.data.records.make_record`, and an occlusion-aware
``true_match``: the image-1 keypoint's 3-D point (ray cast into the scene) reprojects
within ``true_match_px`` of the matched image-2 keypoint and is the surface image 2 sees
there (depth within ``occlusion_rel``).

Geometry: world frame x right, y down (ground at y = 0, "up" is -y), z forward; a camera
maps world points by ``x_cam = Rw X + tw``; the record's (R, t) take camera 1 to camera 2.
Pixel centres are at integer coordinates (OpenCV). Everything random comes from the
generator passed in, so a seed gives the same records.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..defaults import DEFAULT_MAX_KEYPOINTS
from ..features import detect_sift, match_nearest_neighbour, side_information
from ..geometry import normalize_keypoints
from .cameras import look_at_rotation, random_intrinsics, roll_rotation
from .degrade import reencode_jpeg
from .records import PairRecord, make_record

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png")
_NEAR = 0.05
_UP = np.array([0.0, -1.0, 0.0])


@dataclass(frozen=True)
class RenderConfig:
    max_keypoints: int = DEFAULT_MAX_KEYPOINTS
    width_range: tuple[int, int] = (480, 800)
    aspect_range: tuple[float, float] = (0.6, 0.8)  # height / width
    portrait_prob: float = 0.15
    focal_range: tuple[float, float] = (0.5, 3.0)  # x image width, log-uniform
    max_view_angle_deg: float = 60.0  # angle between the optical axes
    full_roll_prob: float = 0.35  # pairs with an in-plane rotation anywhere in [-180, 180)
    baseline_range: tuple[float, float] = (0.03, 1.0)  # x median scene depth, log-uniform
    look_jitter: float = 0.15  # camera 2 aims at a point seen by camera 1, plus this x depth
    min_overlap: float = 0.25  # of camera-1 pixels whose surface point camera 2 sees
    scenes: tuple[str, ...] = ("room", "facade", "boxes")
    scene_weights: tuple[float, ...] = (0.35, 0.35, 0.3)
    tile_prob: float = 0.5  # a quad repeats its texture crop (tiles, windows, wallpaper)
    palette_size: tuple[int, int] = (1, 6)  # photos per scene; quads draw crops of them
    true_match_px: float = 3.0
    occlusion_rel: float = 0.02
    exposure_range: tuple[float, float] = (0.6, 1.5)  # gain, log-uniform
    gamma_range: tuple[float, float] = (0.75, 1.35)  # log-uniform
    base_blur_sigma: tuple[float, float] = (0.3, 0.9)  # always (optics, anti-aliasing)
    strong_blur_prob: float = 0.15
    strong_blur_sigma: tuple[float, float] = (1.0, 2.0)
    noise_sigma: tuple[float, float] = (0.0, 4.0)  # grey levels
    jpeg_prob: float = 0.7
    jpeg_quality: tuple[int, int] = (40, 95)
    max_attempts: int = 200


# ------------------------------------------------------------------- textures ---


class TextureBank:
    """Photos under ``folder`` (recursively, ``*.jpg *.jpeg *.png``, any case) as grey
    texture pyramids, loaded on demand at long side ``long_side`` and kept in a small
    LRU cache. Which texture is drawn depends only on the generator, never on the
    cache, so results are reproducible."""

    def __init__(self, folder: str | Path, max_cached: int = 48, long_side: int = 512, levels: int = 6):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise ValueError(f"{self.folder}: texture folder not found")
        self.files = sorted(p for p in self.folder.rglob("*") if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file())
        if not self.files:
            raise ValueError(f"{self.folder}: no images (*.jpg, *.png) to use as textures")
        self.max_cached = max_cached
        self.long_side = long_side
        self.levels = levels
        self._cache: OrderedDict[int, list[np.ndarray]] = OrderedDict()

    def __len__(self) -> int:
        return len(self.files)

    def get(self, i: int) -> list[np.ndarray]:
        """Pyramid (level 0 first, each half the size) of texture ``i``."""
        if i in self._cache:
            self._cache.move_to_end(i)
            return self._cache[i]
        img = cv2.imread(str(self.files[i]), cv2.IMREAD_GRAYSCALE)
        if img is None or min(img.shape) < 16:
            img = np.full((64, 64), 128, np.uint8)  # unreadable file: a flat texture
        s = self.long_side / max(img.shape)
        if s < 1:
            img = cv2.resize(
                img, (max(16, round(img.shape[1] * s)), max(16, round(img.shape[0] * s))), interpolation=cv2.INTER_AREA
            )
        pyr = [np.ascontiguousarray(img)]
        for _ in range(self.levels - 1):
            if min(pyr[-1].shape) < 16:
                break
            pyr.append(cv2.pyrDown(pyr[-1]))
        self._cache[i] = pyr
        if len(self._cache) > self.max_cached:
            self._cache.popitem(last=False)
        return pyr

    def sample(self, rng: np.random.Generator) -> list[np.ndarray]:
        return self.get(int(rng.integers(len(self.files))))


# ---------------------------------------------------------------------- scene ---


@dataclass
class _Quad:
    """Planar quad ``O + u A + v B`` for u, v in [0, 1]. ``cull``: seen only from the
    side ``A x B`` points to (faces of closed boxes)."""

    O: np.ndarray
    A: np.ndarray
    B: np.ndarray
    cull: bool
    crops: list  # texture pyramid crop, one array per level
    reps: tuple[float, float]  # texture repeats along A and B
    border: int  # cv2 border mode for the repeats
    shade: float


class _Texturer:
    """Draws a texture (crop, repeats, shading) for a quad of a given physical size."""

    def __init__(self, rng, bank: TextureBank, cfg: RenderConfig):
        self.rng, self.bank, self.cfg = rng, bank, cfg
        n_textures = int(rng.integers(cfg.palette_size[0], cfg.palette_size[1] + 1))
        self.palette = [bank.sample(rng) for _ in range(n_textures)]
        light = rng.normal(size=3)
        light[1] = -abs(light[1]) - 0.5  # mostly from above
        self.light = light / np.linalg.norm(light)
        self.ambient = rng.uniform(0.25, 0.7)

    def __call__(self, size_a: float, size_b: float, normal: np.ndarray, density: float, tile=None, tex=None):
        """``density``: nominal texels per metre (level 0), so textures look about as
        detailed as a photo at the scene's viewing distances; tiling repeats the crop
        where the quad is larger than the crop, otherwise the crop is stretched."""
        rng = self.rng
        if tex is None:
            tex = self.palette[int(rng.integers(len(self.palette)))]
        h0, w0 = tex[0].shape
        cw = int(rng.uniform(0.3, 1.0) * w0)
        ch = int(rng.uniform(0.3, 1.0) * h0)
        x0 = int(rng.integers(0, w0 - cw + 1))
        y0 = int(rng.integers(0, h0 - ch + 1))
        crops = []
        for lvl, im in enumerate(tex):
            f = 2**lvl
            c = im[y0 // f : (y0 + ch) // f, x0 // f : (x0 + cw) // f]
            if min(c.shape) < 4:
                break
            crops.append(c)
        if tile is None:
            tile = rng.random() < self.cfg.tile_prob
        rho = density * np.exp(rng.normal(0, 0.4))
        reps = (size_a * rho / max(cw, 1), size_b * rho / max(ch, 1))
        if not tile:
            reps = (min(reps[0], 1.0), min(reps[1], 1.0))
        border = cv2.BORDER_WRAP if rng.random() < 0.5 else cv2.BORDER_REFLECT_101
        n = normal / (np.linalg.norm(normal) + 1e-12)
        shade = self.ambient + (1 - self.ambient) * abs(float(n @ self.light))
        return crops, (float(reps[0]), float(reps[1])), border, shade * rng.uniform(0.85, 1.15)


def _box_quads(center, size, yaw, texturer, inward: bool, density, skip=(), tex_per_face=None) -> list[_Quad]:
    """The six faces of an axis-aligned (then yawed about the vertical) box as quads,
    normals (A x B) pointing out of the box, or into it when ``inward``. ``skip``:
    face names among x-, x+, y-, y+, z-, z+ (y+ is the bottom, as y points down);
    ``density``: texels per metre, a number or a dict by face name."""
    c, s = np.cos(yaw), np.sin(yaw)
    Ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    half = np.asarray(size, float) / 2
    out = []
    for axis in range(3):
        for sign in (-1, 1):
            name = "xyz"[axis] + ("-" if sign < 0 else "+")
            if name in skip:
                continue
            a1, a2 = [k for k in range(3) if k != axis]
            n_loc = np.zeros(3)
            n_loc[axis] = sign
            O = np.zeros(3)
            O[axis] = sign * half[axis]
            O[a1], O[a2] = -half[a1], -half[a2]
            A = np.zeros(3)
            A[a1] = 2 * half[a1]
            B = np.zeros(3)
            B[a2] = 2 * half[a2]
            want = -n_loc if inward else n_loc
            if np.cross(A, B) @ want < 0:
                A, B = B, A
            Ow, Aw, Bw = Ry @ O + center, Ry @ A, Ry @ B
            tex = None if tex_per_face is None else tex_per_face.get(name)
            floor = inward and name == "y+"  # y points down: y+ is the floor of a room
            dens = density.get(name, density["*"]) if isinstance(density, dict) else density
            crops, reps, border, shade = texturer(
                np.linalg.norm(Aw), np.linalg.norm(Bw), Ry @ want, dens, tile=True if floor else None, tex=tex
            )
            out.append(_Quad(Ow, Aw, Bw, True, crops, reps, border, shade))
    return out


def _inside_box(C, center, size, yaw, margin=0.0) -> bool:
    c, s = np.cos(yaw), np.sin(yaw)
    Ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    loc = Ry.T @ (np.asarray(C) - center)
    return bool(np.all(np.abs(loc) < np.asarray(size) / 2 + margin))


def _scene_room(rng, bank, cfg):
    tx = _Texturer(rng, bank, cfg)
    W, D, H = rng.uniform(3, 9), rng.uniform(3, 10), rng.uniform(2.4, 3.6)
    center = np.array([0.0, -H / 2, 0.0])
    walls = tx.palette[int(rng.integers(len(tx.palette)))] if rng.random() < 0.5 else None
    faces = {"x-": walls, "x+": walls, "z-": walls, "z+": walls}
    quads = _box_quads(center, (W, H, D), 0.0, tx, inward=True, density=250.0, tex_per_face=faces)
    boxes = []
    for _ in range(int(rng.integers(0, 5))):
        size = np.array([rng.uniform(0.4, 2.0), rng.uniform(0.3, 2.0), rng.uniform(0.4, 2.0)])
        size[1] = min(size[1], H - 0.4)
        c = np.array([rng.uniform(-W / 2 + 0.5, W / 2 - 0.5), -size[1] / 2, rng.uniform(-D / 2 + 0.5, D / 2 - 0.5)])
        yaw = rng.uniform(0, np.pi)
        quads += _box_quads(c, size, yaw, tx, inward=False, density=250.0, skip=("y+",))
        boxes.append((c, size, yaw))

    def free(C):
        if not _inside_box(C, center, (W, H, D), 0.0, margin=-0.15):
            return False
        return not any(_inside_box(C, c, s, y, 0.15) for c, s, y in boxes)

    def camera1():
        C = np.array(
            [rng.uniform(-W / 2 + 0.3, W / 2 - 0.3), -rng.uniform(0.4, H - 0.3), rng.uniform(-D / 2 + 0.3, D / 2 - 0.3)]
        )
        yaw, pitch = rng.uniform(0, 2 * np.pi), np.clip(rng.normal(0, 0.4), -1.3, 1.3)
        d = np.array([np.sin(yaw) * np.cos(pitch), -np.sin(pitch), np.cos(yaw) * np.cos(pitch)])
        return C, C + d

    return quads, free, camera1


def _scene_facade(rng, bank, cfg):
    tx = _Texturer(rng, bank, cfg)
    quads, zmin = [], np.inf
    for _ in range(int(rng.integers(2, 6))):
        width, height = rng.uniform(4, 25), rng.uniform(3, 20)
        z, xc, yaw = rng.uniform(6, 30), rng.uniform(-15, 15), rng.normal(0, 0.35)
        A = np.array([np.cos(yaw), 0.0, -np.sin(yaw)]) * width
        B = np.array([0.0, height, 0.0])  # downwards, so texture rows run top to bottom
        O = np.array([xc, -height, z]) - A / 2
        crops, reps, border, shade = tx(width, height, np.cross(A, B), 40.0)
        quads.append(_Quad(O, A, B, False, crops, reps, border, shade))
        zmin = min(zmin, O[2], O[2] + A[2])
    env_c, env_s = np.array([0.0, -40.0, 40.0]), np.array([260.0, 80.0, 260.0])
    quads += _box_quads(env_c, env_s, 0.0, tx, inward=True, density={"*": 10.0, "y+": 60.0, "y-": 5.0})

    def free(C):
        return C[1] < -0.3 and C[2] < zmin - 1.0 and _inside_box(C, env_c, env_s, 0.0, margin=-2.0)

    def camera1():
        high = rng.random() < 0.3
        C = np.array(
            [
                rng.uniform(-10, 10),
                -(rng.uniform(4, 25) if high else rng.uniform(1.2, 3.0)),
                rng.uniform(min(-15.0, zmin - 20), zmin - 3),
            ]
        )
        q = quads[int(rng.integers(0, len(quads) - 6))]
        return C, q.O + rng.uniform(0.15, 0.85) * q.A + rng.uniform(0.15, 0.85) * q.B

    return quads, free, camera1


def _scene_boxes(rng, bank, cfg):
    tx = _Texturer(rng, bank, cfg)
    S, Hs = rng.uniform(15, 40), rng.uniform(8, 20)
    env_c, env_s = np.array([0.0, -Hs / 2, 0.0]), np.array([2 * S, Hs, 2 * S])
    quads = _box_quads(env_c, env_s, 0.0, tx, inward=True, density={"*": 25.0, "y+": 100.0})
    boxes = []
    for _ in range(int(rng.integers(2, 8))):
        size = rng.uniform(0.3, 2.5, 3)
        r, a = 3.0 * np.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
        c = np.array([r * np.cos(a), -size[1] / 2, r * np.sin(a)])
        yaw = rng.uniform(0, np.pi)
        quads += _box_quads(c, size, yaw, tx, inward=False, density=200.0, skip=("y+",))
        boxes.append((c, size, yaw))

    def free(C):
        if not (C[1] < -0.2 and _inside_box(C, env_c, env_s, 0.0, margin=-1.0)):
            return False
        return not any(_inside_box(C, c, s, y, 0.2) for c, s, y in boxes)

    def camera1():
        r, a = rng.uniform(2.5, 10), rng.uniform(0, 2 * np.pi)
        C = np.array([r * np.cos(a), -rng.uniform(0.3, 5.0), r * np.sin(a)])
        return C, np.array([rng.normal(0, 1), -rng.uniform(0, 1.0), rng.normal(0, 1)])

    return quads, free, camera1


_SCENES = {"room": _scene_room, "facade": _scene_facade, "boxes": _scene_boxes}


# ------------------------------------------------------------------ rendering ---


class _View:
    """The scene's quads in one camera: per quad the homography ``M = K [A B O]`` from
    quad coordinates (u, v, 1) to pixels and its inverse. For a pixel p, ``q = M^-1 p``
    gives (u, v) = q[:2] / q[2] and depth z = 1 / q[2]."""

    def __init__(self, quads: list[_Quad], Rw, tw, K, w, h):
        self.K, self.w, self.h = K, w, h
        self.Rw, self.tw = Rw, tw
        C = -Rw.T @ tw
        self.items = []  # (quad index, Hinv, pixel bbox x0, y0, x1, y1)
        for i, q in enumerate(quads):
            if q.cull and np.cross(q.A, q.B) @ (C - q.O) <= 0:
                continue
            Oc, Ac, Bc = Rw @ q.O + tw, Rw @ q.A, Rw @ q.B
            corners = np.stack([Oc, Oc + Ac, Oc + Bc, Oc + Ac + Bc])
            if np.all(corners[:, 2] <= _NEAR):
                continue
            M = K @ np.stack([Ac, Bc, Oc], 1)
            if abs(np.linalg.det(M)) < 1e-12 * np.abs(M).max() ** 3:
                continue  # seen edge-on
            Hinv = np.linalg.inv(M)
            if np.all(corners[:, 2] > _NEAR):
                p = corners @ K.T
                p = p[:, :2] / p[:, 2:]
                x0, y0 = np.floor(p.min(0)).astype(int)
                x1, y1 = np.ceil(p.max(0)).astype(int) + 1
                x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
                if x1 <= x0 or y1 <= y0:
                    continue
                box = (x0, y0, x1, y1)
            else:
                box = (0, 0, w, h)
            self.items.append((i, Hinv, box))

    def cast(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Depth (inf: nothing) and quad index (-1) of the nearest surface at pixels ``pts``."""
        n = len(pts)
        depth = np.full(n, np.inf)
        ids = np.full(n, -1)
        if n == 0:
            return depth, ids
        ph = np.concatenate([np.asarray(pts, float), np.ones((n, 1))], 1)
        for i, Hinv, _ in self.items:
            q = ph @ Hinv.T
            wq = q[:, 2]
            ok = (wq > 0) & (q[:, 0] >= 0) & (q[:, 0] <= wq) & (q[:, 1] >= 0) & (q[:, 1] <= wq)
            with np.errstate(divide="ignore"):
                d = np.where(ok, 1.0 / np.where(ok, wq, 1.0), np.inf)
            better = (d > _NEAR) & (d < depth)
            depth[better] = d[better]
            ids[better] = i
        return depth, ids

    def render(self, quads: list[_Quad], rng) -> np.ndarray:
        """Float32 grey image (0-255 scale) with a z-buffer and per-pixel mip levels."""
        w, h = self.w, self.h
        zbuf = np.full((h, w), np.inf, np.float32)
        idbuf = np.full((h, w), -1, np.int32)
        for i, Hinv, (x0, y0, x1, y1) in self.items:
            xs = np.arange(x0, x1, dtype=np.float32)[None, :]
            ys = np.arange(y0, y1, dtype=np.float32)[:, None]
            H32 = Hinv.astype(np.float32)
            wq = H32[2, 0] * xs + H32[2, 1] * ys + H32[2, 2]
            U = H32[0, 0] * xs + H32[0, 1] * ys + H32[0, 2]
            V = H32[1, 0] * xs + H32[1, 1] * ys + H32[1, 2]
            ok = (wq > 1.0 / 1e6) & (U >= 0) & (U <= wq) & (V >= 0) & (V <= wq) & (wq < 1.0 / _NEAR)
            with np.errstate(divide="ignore"):
                d = 1.0 / np.where(ok, wq, np.float32(1e-30))
            zb = zbuf[y0:y1, x0:x1]
            closer = ok & (d < zb)
            zb[closer] = d[closer]
            idbuf[y0:y1, x0:x1][closer] = i
        img = self._background(rng)
        for i, Hinv, (x0, y0, x1, y1) in self.items:
            mask = idbuf[y0:y1, x0:x1] == i
            if not mask.any():
                continue
            rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
            y0b, y1b, x0b, x1b = y0 + rows[0], y0 + rows[-1] + 1, x0 + cols[0], x0 + cols[-1] + 1
            mask = mask[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]
            q = quads[i]
            c0 = q.crops[0]
            T0 = np.diag([q.reps[0] * c0.shape[1], q.reps[1] * c0.shape[0], 1.0])
            lvl = self._mip_levels(T0 @ Hinv, x0b, x1b, y0b, y1b, len(q.crops))
            shift = np.array([[1.0, 0, x0b], [0, 1.0, y0b], [0, 0, 1.0]])
            target = img[y0b:y1b, x0b:x1b]
            for L in np.unique(lvl[mask]):
                c = q.crops[L]
                T = np.diag([q.reps[0] * c.shape[1], q.reps[1] * c.shape[0], 1.0])
                Mw = T @ Hinv @ shift
                if not np.all(np.isfinite(Mw)):
                    continue
                warped = cv2.warpPerspective(
                    c, Mw, (x1b - x0b, y1b - y0b), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=q.border
                )
                sel = mask & (lvl == L)
                target[sel] = warped[sel].astype(np.float32) * q.shade
        return img

    @staticmethod
    def _mip_levels(M, x0, x1, y0, y1, n_levels):
        """Per-pixel pyramid level for the pixel -> texel homography ``M``: log2 of the
        geometric mean of the largest stretch and the isotropic (area) scale of its
        Jacobian, so oblique surfaces neither alias much nor blur much."""
        M = M.astype(np.float64)
        xs = np.arange(x0, x1, dtype=np.float64)[None, :]
        ys = np.arange(y0, y1, dtype=np.float64)[:, None]
        wq = M[2, 0] * xs + M[2, 1] * ys + M[2, 2]
        wq = np.where(np.abs(wq) < 1e-30, 1e-30, wq)
        sx = (M[0, 0] * xs + M[0, 1] * ys + M[0, 2]) / wq
        sy = (M[1, 0] * xs + M[1, 1] * ys + M[1, 2]) / wq
        a, b = (M[0, 0] - sx * M[2, 0]) / wq, (M[0, 1] - sx * M[2, 1]) / wq
        c, d = (M[1, 0] - sy * M[2, 0]) / wq, (M[1, 1] - sy * M[2, 1]) / wq
        det = np.abs(a * d - b * c)
        S = a * a + b * b + c * c + d * d
        smax2 = 0.5 * (S + np.sqrt(np.maximum(S * S - 4 * det * det, 0)))
        log_scale = 0.25 * np.log2(np.maximum(smax2, 1e-12)) + 0.25 * np.log2(np.maximum(det, 1e-12))
        return np.clip(np.floor(log_scale + 0.5), 0, n_levels - 1).astype(np.int32)

    def _background(self, rng):
        """Featureless sky gradient for pixels no quad covers."""
        w, h = self.w, self.h
        g = np.linspace(rng.uniform(120, 230), rng.uniform(90, 200), h, dtype=np.float32)[:, None]
        return np.repeat(g, w, 1)


def _photometric(img: np.ndarray, rng, cfg: RenderConfig) -> np.ndarray:
    """Exposure, gamma, vignetting, blur, noise and JPEG re-encoding -> uint8."""
    h, w = img.shape
    gain = np.exp(rng.uniform(*np.log(cfg.exposure_range)))
    gamma = np.exp(rng.uniform(*np.log(cfg.gamma_range)))
    # auto exposure to a mid-grey mean, then the exposure error
    gain = gain * rng.uniform(90, 140) / max(float(img.mean()), 1.0)
    x = np.clip(img * np.float32(gain / 255.0), 0, 1) ** np.float32(gamma)
    if rng.random() < 0.3:
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / np.float32((w / 2) ** 2 + (h / 2) ** 2)
        x = x * (1 - np.float32(rng.uniform(0.1, 0.5)) * r2)
    sigma = rng.uniform(*cfg.base_blur_sigma)
    if rng.random() < cfg.strong_blur_prob:
        sigma = rng.uniform(*cfg.strong_blur_sigma)
    x = cv2.GaussianBlur(x * np.float32(255.0), (0, 0), sigma)
    noise = rng.uniform(*cfg.noise_sigma)
    if noise > 0:
        x = x + rng.standard_normal((h, w), dtype=np.float32) * np.float32(noise)
    out = np.clip(x + 0.5, 0, 255).astype(np.uint8)
    if rng.random() < cfg.jpeg_prob:
        q = int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1))
        out = reencode_jpeg(out, q)
    return out


# ----------------------------------------------------------------------- pairs ---


def generate_rendered_pair(
    rng: np.random.Generator, textures: TextureBank, cfg: RenderConfig = RenderConfig()
) -> PairRecord:
    """One rendered pair through SIFT + NN matching as a :class:`PairRecord`
    (``source="rendered"``). Bad samples (little overlap, too few keypoints) are redrawn."""
    for _ in range(cfg.max_attempts):
        rec = _try_generate(rng, textures, cfg)
        if rec is not None:
            return rec
    raise RuntimeError(f"no usable rendered pair in {cfg.max_attempts} attempts (textures: {textures.folder})")


def _pose(C, target, roll):
    R = roll_rotation(roll) @ look_at_rotation(C, np.asarray(target, float), _UP)
    return R, -R @ C


def _try_generate(rng, bank: TextureBank, cfg: RenderConfig):
    w = int(rng.integers(cfg.width_range[0], cfg.width_range[1] + 1))
    h = int(round(w * rng.uniform(*cfg.aspect_range)))
    if rng.random() < cfg.portrait_prob:
        w, h = h, w
    K1 = random_intrinsics(rng, w, h, cfg.focal_range)
    K2 = K1.copy() if rng.random() < 0.5 else random_intrinsics(rng, w, h, cfg.focal_range)
    kind = cfg.scenes[int(rng.choice(len(cfg.scenes), p=np.asarray(cfg.scene_weights) / sum(cfg.scene_weights)))]
    quads, free, camera1 = _SCENES[kind](rng, bank, cfg)

    for _ in range(20):
        C1, target1 = camera1()
        if free(C1):
            break
    else:
        return None
    R1w, t1w = _pose(C1, target1, rng.normal(0, 0.08))
    view1 = _View(quads, R1w, t1w, K1, w, h)
    gx, gy = np.meshgrid(np.linspace(0, w - 1, 32), np.linspace(0, h - 1, 24))
    grid = np.stack([gx.ravel(), gy.ravel()], 1)
    d1, _ = view1.cast(grid)
    hit = np.isfinite(d1)
    if hit.mean() < 0.5:
        return None
    depth_med = float(np.median(d1[hit]))
    Xw = ((np.concatenate([grid, np.ones((len(grid), 1))], 1) @ np.linalg.inv(K1).T) * d1[:, None] - t1w) @ R1w
    central = hit & (np.abs(grid[:, 0] - w / 2) < w / 3) & (np.abs(grid[:, 1] - h / 2) < h / 3)
    if not central.any():
        return None

    for _ in range(30):
        baseline = depth_med * np.exp(rng.uniform(*np.log(cfg.baseline_range)))
        direction = rng.normal(size=3)
        C2 = C1 + baseline * direction / np.linalg.norm(direction)
        if not free(C2):
            continue
        target2 = Xw[rng.choice(np.flatnonzero(central))] + rng.normal(0, cfg.look_jitter * depth_med, 3)
        roll = rng.uniform(-np.pi, np.pi) if rng.random() < cfg.full_roll_prob else rng.normal(0, 0.15)
        R2w, t2w = _pose(C2, target2, roll)
        R = R2w @ R1w.T
        view_angle = np.degrees(np.arccos(np.clip(R[2, 2], -1, 1)))
        if view_angle <= cfg.max_view_angle_deg:
            break
    else:
        return None
    t = t2w - R @ t1w
    view2 = _View(quads, R2w, t2w, K2, w, h)

    def transfer(pts, depth):
        """Camera-1 pixels with depths -> camera-2 pixels, and whether camera 2 sees them."""
        X1 = (np.concatenate([pts, np.ones((len(pts), 1))], 1) @ np.linalg.inv(K1).T) * np.where(
            np.isfinite(depth), depth, 1.0
        )[:, None]
        X2 = X1 @ R.T + t
        z = X2[:, 2]
        front = np.isfinite(depth) & (z > _NEAR)
        p = X2 @ K2.T
        p2 = p[:, :2] / np.where(front, p[:, 2], 1.0)[:, None]
        inb = front & (p2[:, 0] >= -0.5) & (p2[:, 0] <= w - 0.5) & (p2[:, 1] >= -0.5) & (p2[:, 1] <= h - 0.5)
        d2, _ = view2.cast(np.where(inb[:, None], p2, 0.0))
        vis = inb & (np.abs(d2 - z) <= cfg.occlusion_rel * np.abs(z))
        return p2, vis

    _, vis_grid = transfer(grid, d1)
    overlap = float(vis_grid.mean())
    if overlap < cfg.min_overlap:
        return None

    img1 = _photometric(view1.render(quads, rng), rng, cfg)
    img2 = _photometric(view2.render(quads, rng), rng, cfg)
    f1 = detect_sift(img1, cfg.max_keypoints)
    f2 = detect_sift(img2, cfg.max_keypoints)
    if len(f1) < 50 or len(f2) < 50:
        return None
    m = match_nearest_neighbour(f1.descriptors, f2.descriptors)
    kp1 = f1.keypoints[m.idx1].astype(np.float64)
    kp2 = f2.keypoints[m.idx2].astype(np.float64)
    dk, _ = view1.cast(kp1)
    p2, vis = transfer(kp1, dk)
    err = np.linalg.norm(p2 - kp2, axis=1)
    true_match = vis & (err < cfg.true_match_px)
    corr = np.concatenate([normalize_keypoints(kp1, K1), normalize_keypoints(kp2, K2)], 1)
    meta = {
        "scene": kind,
        "width": w,
        "height": h,
        "view_angle": float(view_angle),
        "roll_deg": float(np.degrees(roll)),
        "overlap": round(overlap, 4),
        "baseline_over_depth": round(float(np.linalg.norm(C2 - C1) / depth_med), 4),
        "keypoints": [len(f1), len(f2)],
    }
    return make_record(
        corr,
        side_information(m, f1.scale_angle, f2.scale_angle),
        R,
        t,
        K1,
        K2,
        true_match=true_match,
        source="rendered",
        meta=meta,
    )
