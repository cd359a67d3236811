"""Camera intrinsics: parsing every accepted format, EXIF focal length, the prior.

All intrinsics here use OpenCV's pixel convention (the centre of the top-left pixel is
(0, 0)), the same as the SIFT keypoints. COLMAP puts that centre at (0.5, 0.5), so its
principal points are shifted by -0.5 on reading (and +0.5 when writing a COLMAP database).

Accepted ``--K`` values (:func:`load_intrinsics`):

- inline numbers: ``fx,fy,cx,cy``, ``f,cx,cy`` or 9 numbers of a row-major 3 x 3 matrix;
- a text file with a 3 x 3 matrix, or the 9 (or 4) numbers on one line (``#`` comments);
- an OpenCV FileStorage YAML / XML file with a ``camera_matrix`` (or ``K``,
  ``cameraMatrix``) node and optionally ``distortion_coefficients``;
- a COLMAP ``cameras.txt`` (SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV),
  one camera chosen by id (default: the first).

Without a K the focal length comes from EXIF (35 mm equivalent, or focal length and
focal-plane resolution) when present, else the prior ``f = 1.2 max(w, h)``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from .errors import LlhaError, first_line
from .exif import read_exif_focal
from .geometry import camera_matrix_to_size

PRIOR_FOCAL_FACTOR = 1.2
# COLMAP models supported: name -> (model id, parameter names). Distortion parameters map
# onto OpenCV's (k1, k2, p1, p2).
COLMAP_MODELS: dict[str, tuple[int, tuple[str, ...]]] = {
    "SIMPLE_PINHOLE": (0, ("f", "cx", "cy")),
    "PINHOLE": (1, ("fx", "fy", "cx", "cy")),
    "SIMPLE_RADIAL": (2, ("f", "cx", "cy", "k")),
    "RADIAL": (3, ("f", "cx", "cy", "k1", "k2")),
    "OPENCV": (4, ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")),
}
YAML_MATRIX_NODES = ("camera_matrix", "K", "cameraMatrix")
YAML_DISTORTION_NODES = ("distortion_coefficients", "dist_coeffs", "distCoeffs", "D")
INTRINSICS_SOURCES = ("file", "inline", "exif", "prior", "estimated")  # estimated: the shared-focal fit
_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


# Intrinsics are in pixels: a focal length under 1 px sees 180 degrees through any image, and entries
# beyond 1e7 px (a 0.006-degree field of view on a 1000 px image) are a unit or typing mistake
MIN_FOCAL_PX = 1.0
MAX_INTRINSICS_PX = 1e7
PRINCIPAL_POINT_MARGIN = 0.25  # fraction of the image size beyond its border that still looks like a crop


class IntrinsicsError(LlhaError, ValueError):
    """Intrinsics that cannot be parsed or used; the message names the file or option."""


@dataclass(frozen=True, eq=False)
class Intrinsics:
    """A pinhole camera, optionally with lens distortion.

    ``K``: 3 x 3 float64 (OpenCV pixel convention); ``source``: one of
    :data:`INTRINSICS_SOURCES`; ``origin``: where it came from (a file name, ``--K``,
    "EXIF of a.jpg"...); ``distortion``: OpenCV coefficients (k1, k2, p1, p2[, k3...])
    or None; ``model``: the COLMAP model the parameters fit; ``size``: (width, height)
    the calibration is for, when the format says; ``camera_id``: COLMAP camera id.
    """

    K: np.ndarray
    source: str
    origin: str
    distortion: np.ndarray | None = None
    model: str = "PINHOLE"
    size: tuple[int, int] | None = None
    camera_id: int | None = None
    notes: tuple[str, ...] = field(default=())

    @property
    def has_distortion(self) -> bool:
        return self.distortion is not None and bool(np.any(self.distortion != 0))

    def undistort(self, kpts: np.ndarray) -> np.ndarray:
        """Remove lens distortion from pixel keypoints: N x 2 -> N x 2 (still pixels)."""
        kpts = np.asarray(kpts, np.float64).reshape(-1, 2)
        if not self.has_distortion or len(kpts) == 0:
            return kpts
        # cv2.undistortPoints with more iterations than its default 5, which leaves ~1e-3 px
        # near the corners under strong distortion (OpenCV 4 names this variant ...Iter)
        src = np.ascontiguousarray(kpts.reshape(-1, 1, 2))
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
        if hasattr(cv2, "undistortPointsIter"):
            out = cv2.undistortPointsIter(src, self.K, self.distortion, None, self.K, criteria)
        else:
            out = cv2.undistortPoints(src, self.K, self.distortion, None, None, self.K, criteria)
        return out.reshape(-1, 2)

    def for_image_size(self, width: int, height: int) -> "Intrinsics":
        """These intrinsics for an image of ``width`` x ``height``: scaled when the
        calibration was for another size of the same aspect ratio, with a note either way,
        and a note when the principal point lies far outside the image."""
        return self._scaled_to(width, height)._checked_principal_point(width, height)

    def _scaled_to(self, width: int, height: int) -> "Intrinsics":
        if self.size is None or tuple(self.size) == (width, height):
            return self
        cw, ch = self.size
        sx, sy = width / cw, height / ch
        if abs(sx / sy - 1) > 0.01:
            note = f"{self.origin}: calibrated for {cw}x{ch}, image is {width}x{height} (aspect differs; K used as is)"
            return replace(self, notes=self.notes + (note,))
        K = camera_matrix_to_size(self.K, (cw, ch), (width, height))
        note = f"{self.origin}: calibrated for {cw}x{ch}, scaled to the {width}x{height} image"
        return replace(self, K=K, size=(width, height), notes=self.notes + (note,))

    def _checked_principal_point(self, width: int, height: int) -> "Intrinsics":
        cx, cy = float(self.K[0, 2]), float(self.K[1, 2])
        margin = PRINCIPAL_POINT_MARGIN
        if -margin * width <= cx <= (1 + margin) * width and -margin * height <= cy <= (1 + margin) * height:
            return self
        note = (
            f"{self.origin}: principal point ({cx:.0f}, {cy:.0f}) lies far outside the {width}x{height} image: "
            "check the intrinsics (fx, fy, cx, cy order, or K for another image size)"
        )
        return replace(self, notes=self.notes + (note,))

    def to_dict(self) -> dict:
        return {
            "K": self.K.tolist(),
            "source": self.source,
            "origin": self.origin,
            "distortion": None if self.distortion is None else self.distortion.ravel().tolist(),
            "model": self.model,
            "camera_id": self.camera_id,
        }


def validate_K(K: np.ndarray, origin: str) -> np.ndarray:
    """Check a 3 x 3 intrinsics matrix; returns it as float64. Raises IntrinsicsError."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise IntrinsicsError(f"{origin}: intrinsics must be a 3x3 matrix, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise IntrinsicsError(f"{origin}: intrinsics contain non-finite numbers")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise IntrinsicsError(f"{origin}: non-positive focal length (fx={K[0, 0]:g}, fy={K[1, 1]:g})")
    if min(K[0, 0], K[1, 1]) < MIN_FOCAL_PX or np.abs(K).max() > MAX_INTRINSICS_PX:
        raise IntrinsicsError(
            f"{origin}: implausible intrinsics (fx={K[0, 0]:g}, fy={K[1, 1]:g}, cx={K[0, 2]:g}, cy={K[1, 2]:g}):"
            f" in pixels, the focal lengths at least {MIN_FOCAL_PX:g} and every entry at most {MAX_INTRINSICS_PX:g}"
        )
    if np.any(np.abs(K[[1, 2, 2], [0, 0, 1]]) > 1e-9) or abs(K[2, 2] - 1) > 1e-9:
        raise IntrinsicsError(f"{origin}: not an intrinsics matrix (need zeros below the diagonal and K[2,2] = 1)")
    return K  # upper triangular with fx, fy > 0: invertible


def K_from_numbers(values: list[float], origin: str) -> np.ndarray:
    """``fx,fy,cx,cy`` (4), ``f,cx,cy`` (3) or a row-major 3 x 3 (9) -> validated K."""
    if len(values) == 9:
        K = np.array(values, np.float64).reshape(3, 3)
    elif len(values) == 4:
        fx, fy, cx, cy = values
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    elif len(values) == 3:
        f, cx, cy = values
        K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
    else:
        raise IntrinsicsError(
            f"{origin}: expected 9 numbers (3x3 matrix), 4 (fx,fy,cx,cy) or 3 (f,cx,cy), got {len(values)}"
        )
    return validate_K(K, origin)


def _numbers(text: str) -> list[float] | None:
    """All whitespace / comma / semicolon separated tokens as floats, or None if any is not a number."""
    tokens = [t for t in re.split(r"[\s,;\[\]]+", text) if t]
    if not tokens or not all(_NUMBER.match(t) for t in tokens):
        return None
    return [float(t) for t in tokens]


# ------------------------------------------------------------------- COLMAP ---


@dataclass(frozen=True)
class ColmapCamera:
    """One line of a COLMAP ``cameras.txt``; ``params`` in COLMAP's pixel convention."""

    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]


def read_colmap_cameras(path: str | Path) -> list[ColmapCamera]:
    """Every camera line of a COLMAP ``cameras.txt`` (models not checked here)."""
    path = Path(path)
    cams = []
    for lineno, line in enumerate(_read_text(path).splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        tok = line.split()
        try:
            cams.append(ColmapCamera(int(tok[0]), tok[1], int(tok[2]), int(tok[3]), tuple(float(v) for v in tok[4:])))
        except (ValueError, IndexError):
            raise IntrinsicsError(
                f"{path}: line {lineno} is not a COLMAP camera (CAMERA_ID MODEL WIDTH HEIGHT PARAMS[])"
            ) from None
    if not cams:
        raise IntrinsicsError(f"{path}: no camera in COLMAP cameras file")
    return cams


def intrinsics_from_colmap(cam: ColmapCamera, origin: str) -> Intrinsics:
    """A COLMAP camera as :class:`Intrinsics` (principal point shifted to OpenCV's convention)."""
    if cam.model not in COLMAP_MODELS:
        raise IntrinsicsError(
            f"{origin}: unsupported COLMAP camera model {cam.model!r} for camera {cam.camera_id} "
            f"(supported: {', '.join(COLMAP_MODELS)})"
        )
    names = COLMAP_MODELS[cam.model][1]
    if len(cam.params) != len(names):
        raise IntrinsicsError(
            f"{origin}: COLMAP {cam.model} camera {cam.camera_id} needs {len(names)} parameters "
            f"({', '.join(names)}), got {len(cam.params)}"
        )
    p = dict(zip(names, cam.params))
    fx, fy = p.get("fx", p.get("f")), p.get("fy", p.get("f"))
    K = validate_K(np.array([[fx, 0, p["cx"] - 0.5], [0, fy, p["cy"] - 0.5], [0, 0, 1.0]]), origin)
    dist = None
    if cam.model != "PINHOLE" and cam.model != "SIMPLE_PINHOLE":
        dist = np.array([p.get("k1", p.get("k", 0.0)), p.get("k2", 0.0), p.get("p1", 0.0), p.get("p2", 0.0)])
    return Intrinsics(K, "file", origin, dist, cam.model, (cam.width, cam.height), cam.camera_id)


def _looks_like_colmap(text: str) -> bool:
    for line in text.splitlines():
        tok = line.split("#", 1)[0].split()
        if len(tok) >= 4:
            return tok[0].isdigit() and bool(re.match(r"^[A-Z][A-Z0-9_]*$", tok[1]))
    return False


# ---------------------------------------------------------------- files ---


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise IntrinsicsError(f"{path}: cannot read ({e.strerror or e})") from None


def _file_storage_node(fs: "cv2.FileStorage", names: tuple[str, ...]) -> np.ndarray | None:
    root = fs.root()
    keys = set(root.keys()) if root.isMap() else set()
    for name in names:
        if name not in keys:
            continue
        node = root.getNode(name)
        # .mat() asserts on a plain sequence, so read those element by element
        if node.isSeq():
            return np.array([node.at(i).real() for i in range(node.size())], np.float64)
        if node.isMap():
            m = node.mat()
            if m is not None:
                return np.asarray(m, np.float64)
        if node.isReal() or node.isInt():
            return np.array([node.real()], np.float64)
    return None


def read_file_storage(path: Path) -> Intrinsics:
    """An OpenCV FileStorage YAML / XML calibration file."""
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError):
        raise IntrinsicsError(f"{path}: not a readable OpenCV YAML/XML file (syntax error or truncated)") from None
    try:
        if not fs.isOpened():
            raise IntrinsicsError(f"{path}: not a readable OpenCV YAML/XML file")
        try:
            K = _file_storage_node(fs, YAML_MATRIX_NODES)
            dist = _file_storage_node(fs, YAML_DISTORTION_NODES)
        except (cv2.error, SystemError) as e:
            raise IntrinsicsError(f"{path}: unreadable node ({first_line(e)})") from None
    finally:
        fs.release()
    if K is None:
        raise IntrinsicsError(f"{path}: no {' / '.join(YAML_MATRIX_NODES)} node")
    if K.size != 9:
        raise IntrinsicsError(f"{path}: camera matrix has {K.size} numbers, need 9 (3x3)")
    K = validate_K(K.reshape(3, 3), str(path))
    if dist is not None:
        dist = dist.ravel()
        if dist.size not in (4, 5, 8, 12, 14):
            raise IntrinsicsError(f"{path}: distortion has {dist.size} coefficients (OpenCV takes 4, 5, 8, 12 or 14)")
        if not np.any(dist != 0):
            dist = None
    return Intrinsics(K, "file", str(path), dist, "OPENCV" if dist is not None else "PINHOLE")


def read_intrinsics_file(path: str | Path, camera_id: int | None = None) -> Intrinsics:
    """Any of the accepted intrinsics files (format detected from the extension and content)."""
    path = Path(path)
    if not path.exists():
        raise IntrinsicsError(f"{path}: intrinsics file not found")
    if path.is_dir():
        raise IntrinsicsError(f"{path}: is a directory, not an intrinsics file")
    head = path.read_bytes()[:64].lstrip()
    if path.suffix.lower() in (".yml", ".yaml", ".xml") or head.startswith((b"%YAML", b"<?xml", b"<opencv_storage")):
        if camera_id is not None:
            raise IntrinsicsError(f"{path}: --camera-id applies to COLMAP cameras.txt files only")
        return read_file_storage(path)
    text = _read_text(path)
    if _looks_like_colmap(text):
        cams = read_colmap_cameras(path)
        if camera_id is None:
            cam = cams[0]
        else:
            by_id = {c.camera_id: c for c in cams}
            if camera_id not in by_id:
                ids = ", ".join(str(c) for c in sorted(by_id))
                raise IntrinsicsError(f"{path}: no camera with id {camera_id} (ids: {ids})")
            cam = by_id[camera_id]
        intr = intrinsics_from_colmap(cam, str(path))
        if camera_id is None and len(cams) > 1:
            intr = replace(
                intr,
                notes=(
                    f"{path}: {len(cams)} cameras, using the first (id {cam.camera_id}); choose one with --camera-id",
                ),
            )
        return intr
    if camera_id is not None:
        raise IntrinsicsError(f"{path}: --camera-id applies to COLMAP cameras.txt files only")
    body = "\n".join(line.split("#", 1)[0] for line in text.splitlines())
    values = _numbers(body)
    if values is None:
        raise IntrinsicsError(
            f"{path}: not an intrinsics file (expected a 3x3 matrix, 9 numbers, "
            "OpenCV YAML/XML or a COLMAP cameras.txt)"
        )
    rows = [line for line in body.splitlines() if line.strip()]
    if len(values) != 9 and len(rows) > 1:  # 4 numbers on two lines are a 2 x 2 matrix, not fx,fy,cx,cy
        raise IntrinsicsError(
            f"{path}: a {len(rows)}-row matrix of {len(values)} numbers; a K file holds a 3x3 "
            "matrix (or fx fy cx cy on one line)"
        )
    return Intrinsics(K_from_numbers(values, str(path)), "file", str(path))


def load_intrinsics(
    spec: "str | Path | np.ndarray | Intrinsics", camera_id: int | None = None, what: str = "--K"
) -> Intrinsics:
    """Intrinsics from a file path, inline numbers, a 3 x 3 array or an :class:`Intrinsics`.

    ``what`` names the option in messages about inline values."""
    if isinstance(spec, Intrinsics):
        return spec
    if isinstance(spec, np.ndarray) or isinstance(spec, (list, tuple)):
        try:
            arr = np.asarray(spec, np.float64)
        except (ValueError, TypeError):  # strings, ragged rows
            raise IntrinsicsError(f"{what}: intrinsics must be numbers (3, 4 or a 3x3 matrix of them)") from None
        if arr.size in (3, 4) and arr.ndim == 1:
            return Intrinsics(K_from_numbers(arr.tolist(), what), "inline", what)
        return Intrinsics(validate_K(arr, what), "inline", what)
    text = str(spec).strip()
    if not text:
        raise IntrinsicsError(f"{what}: empty intrinsics")
    path = Path(text)
    if path.exists():
        return read_intrinsics_file(path, camera_id)
    values = _numbers(text)
    if values is not None:
        if camera_id is not None:
            raise IntrinsicsError(f"{what}: --camera-id applies to COLMAP cameras.txt files only")
        return Intrinsics(K_from_numbers(values, f"{what} {text!r}"), "inline", what)
    raise IntrinsicsError(f"{text}: intrinsics file not found (and not inline numbers fx,fy,cx,cy)")


# ------------------------------------------------------------------- prior ---


def prior_intrinsics(
    width: int, height: int, origin: str = "image size", focal_factor: float = PRIOR_FOCAL_FACTOR
) -> Intrinsics:
    """``f = focal_factor max(w, h)`` (1.2 unless a folder's self-calibration measured
    another, :mod:`llha_cli.self_calibration`), principal point at the image centre."""
    f = focal_factor * max(width, height)
    K = np.array([[f, 0, (width - 1) / 2.0], [0, f, (height - 1) / 2.0], [0, 0, 1.0]])
    return Intrinsics(K, "prior", origin, size=(width, height))


def default_intrinsics(path: str | Path | None, width: int, height: int) -> Intrinsics:
    """EXIF focal length when the file has a plausible one, else the prior."""
    name = str(path) if path is not None else "<array>"
    if path is not None:
        exif = read_exif_focal(path)
        f = exif.focal_pixels(width, height) if exif else None
        if f is not None and 0.1 * max(width, height) <= f <= 20 * max(width, height):
            K = np.array([[f, 0, (width - 1) / 2.0], [0, f, (height - 1) / 2.0], [0, 0, 1.0]])
            return Intrinsics(
                K,
                "exif",
                f"EXIF of {name}",
                size=(width, height),
                notes=(
                    f"{name}: no intrinsics given, focal length {f:.1f} px from EXIF, principal point at the centre",
                ),
            )
    return noted_prior_intrinsics(name, width, height)


def noted_prior_intrinsics(name: str, width: int, height: int, focal_factor: float = PRIOR_FOCAL_FACTOR) -> Intrinsics:
    """:func:`prior_intrinsics` of the image ``name``, with the note that says so."""
    intr = prior_intrinsics(width, height, f"prior for {name}", focal_factor)
    return replace(
        intr,
        notes=(
            f"{name}: no intrinsics given (and no EXIF focal length): assuming f = "
            f"{focal_factor:g} x max(w, h) = {intr.K[0, 0]:.0f} px, principal point at "
            "the centre; pass --K for an accurate pose",
        ),
    )
