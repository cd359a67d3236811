"""Focal lengths for a folder of photos without intrinsics, one per camera, measured on a few of its pairs.

Without ``--K`` or EXIF, every pair is fitted with the prior focal length (1.2 x the long
side, :data:`~llha_cli.camera.PRIOR_FOCAL_FACTOR`) so that all pairs of an image write one
camera to a COLMAP database. When the true focal length is far from it (a video frame at
0.6 x the long side), the essential matrices fitted with the wrong focal length keep a
biased set of inliers, and COLMAP's map from them is less accurate than its own
(``benchmarks/bench_mapping.py --no-prior``). So ``llha batch --colmap-db`` first fits the
shared-focal model (:mod:`llha_cli.robust`, PoseLib's 6-point solver) on a few pairs
spread over the pair list and takes the median focal length of those that verify and
rotate enough to determine it, as a multiple of the long side; every pair then uses it
(:attr:`~llha_cli.matcher_config.MatcherConfig.prior_focal_factor`).

A folder of several cameras is calibrated per camera, the images told apart by their size
(:func:`camera_key`): each camera's pairs within it give its focal length
(:attr:`~llha_cli.matcher_config.MatcherConfig.camera_focal_factors`). One estimate for a
folder of 23 scenes took a fit from each of three of them, which disagreed, and every image
fell back to the prior (``benchmarks/bench_mapping.py --pooled 1000``, ``pooled_1000_0.32.txt``).

When the pairs do not determine it (too few estimates, or estimates that disagree: cameras
orbiting one point), the focal length is measured from **rotation cycles**
(:mod:`llha_cli.rotation_cycles`): on a few groups of consecutive images all of whose pairs
are in the list, one fundamental matrix per pair (no focal length needed), then for each
candidate focal length the relative rotations ``K^T F K`` give and how far they are from
composing to the identity over the image triplets. A wrong focal length bends every
rotation, so the triplets stop closing; the focal length with the smallest median cycle
error is taken when the minimum is clear (:data:`MIN_CYCLE_CONTRAST`). Two views of an
orbit cannot tell the focal length, three can (a fox-head orbit: 0.731-0.751 x the long
side against the GT's 0.716, where the pairs' fits spread 17-21%).
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .defaults import DEFAULT_SIFT_CONTRAST, SELF_CALIBRATION_PAIRS, SHARED_FOCAL_MIN_ROTATION_DEG
from .matcher_config import MAX_FOCAL_FACTOR, MIN_FOCAL_FACTOR, MatcherConfig

if TYPE_CHECKING:
    from .scoring import ImageFeatures

SELF_CALIBRATION_KEYPOINTS = 2000  # enough matches for a focal length, at a quarter of the mapping SIFT
MIN_FOCAL_ESTIMATES = 3  # fewer pairs that determine a focal length: keep the prior
# The estimates must agree: when cameras orbit one point (their optical axes meet) the focal length
# is not determined by two views (Bougnoux's critical configuration) and the fits scatter (a rendered
# orbit: 0.29-2.6 x the long side, spread 25%; 30 video frames of a lounge: 0.52-0.61, spread 4%)
MAX_FOCAL_SPREAD = 0.15
# A pair's estimate outside this range (focal length over the long side: a 110-degree to a 11-degree
# field of view) is taken as undetermined: on an orbit the fits can also agree on a degenerate short
# focal length (a fox-head orbit, 30 frames, at SIFT contrast 0.01: 0.15 against the GT's 0.72)
SELF_CALIBRATION_FACTOR_RANGE = (0.35, 5.0)
# Kept beside a batch's results: a rerun or --resume into the folder reuses the focal length (a new
# estimate from other pairs would give the images another camera than the database already holds)
SELF_CALIBRATION_FILE = "self_calibration.json"
LEGACY_CALIBRATION_PAIRS = 8  # the pairs a camera of llha 0.34 and before: their files are reused (folder_calibration)

# Rotation cycles (measured on the seven mapping scenes, benchmarks/bench_self_calibration.py):
CYCLE_GROUP_SIZE = 4  # consecutive images whose 6 pairs are all in the list: 4 triplets a group
CYCLE_GROUPS = 4  # groups spread over the image order
CYCLE_FACTOR_GRID = (0.25, 6.0)  # the candidate focal lengths over the long side, log-spaced by
CYCLE_FACTOR_STEP = 1.5 ** (1 / 8)  # ... this ratio (a 1.5x step is 8 grid steps)
CYCLE_FUNDAMENTAL_THRESHOLD_PX = 1.5
MIN_CYCLE_TRIPLETS = 6
# The median cycle error a factor of 1.5 either side of the minimum must be at least this many times
# the minimum's: where the rotations are small or the motion forward-facing, the cycles barely depend
# on the focal length and the curve is flat or falls to the grid's end (fern 1.2; the hall and saharov32
# at the grid's end; a fox-head orbit 1.9-2.3, a rendered orbit 2.3; the lounge 1.7-2.5 but 8% short,
# which is why the cycles are only the fallback)
MIN_CYCLE_CONTRAST = 1.5
# One image size can be several cameras (1000 images of 23 scenes: a 576 x 1024 size of four phone
# videos, whose joint minimum, 0.37, was right for none; benchmarks/bench_mapping.py --pooled 1000).
# So at least two of the image groups must find a minimum on their own (the median over the group's
# triplets, not within a 1.5x step of the grid's ends, where the triplets close: at most
# MAPPING_CYCLE_TOLERANCE_DEG), and those minima and the joint one must agree within MAX_CYCLE_GROUP_RATIO
# (largest over smallest). With few images the groups overlap (6 images: windows 0-3, 1-4, 2-5) and share
# some fits, so there the check is weaker.
# On the seven mapping scenes (seeds 1-3) this refuses none of the cycles' estimates: the groups'
# minima 0.59-0.72 for the fox-head orbit (GT 0.72), 0.38-0.53 for the lounge (GT 0.59), 0.44 for desk_gum
# (GT 0.46); the 576 x 1024 size of the pool has one such group (0.46; of the others two close at no focal
# length, one has no triplet)
MIN_CYCLE_GROUPS = 2
MAX_CYCLE_GROUP_RATIO = 1.5


@dataclass(frozen=True)
class FocalEstimate:
    """``factor``: the focal length over the long side, the median of the pairs' fits
    (``method`` "pairs") or, where those refuse, the rotation cycles' (``method`` "rotation
    cycles", ``cycles`` the measurement); None when neither determines it. ``estimates``:
    each determined pair's factor; ``tried``: pairs matched."""

    factor: float | None
    estimates: tuple[float, ...]
    tried: int
    method: str = "pairs"  # "pairs" (the median of the pairs' fits) or "rotation cycles"
    cycles: CycleFocal | None = None  # the rotation-cycle measurement, when the pairs did not tell

    @property
    def spread(self) -> float:
        """Median absolute deviation of the estimates over their median (0 when fewer than 2)."""
        if len(self.estimates) < 2:
            return 0.0
        median = float(np.median(self.estimates))
        return float(np.median(np.abs(np.asarray(self.estimates) - median)) / median)

    @property
    def pairs_refusal(self) -> str:
        """Why the pairs' fits gave no focal length ('' when they did)."""
        if len(self.estimates) < MIN_FOCAL_ESTIMATES:
            return f"only {len(self.estimates)} of {self.tried} pairs determined a focal length"
        if self.spread > MAX_FOCAL_SPREAD:
            return (
                f"the {len(self.estimates)} pairs' focal lengths disagree (spread {100 * self.spread:.0f}%; cameras "
                "orbiting one point do not determine it)"
            )
        return ""

    @property
    def summary(self) -> str:
        """One line on how the focal length was found, or why it was not."""
        if self.method == "rotation cycles" and self.cycles is not None:
            return (
                f"focal length {self.factor:.3f} x the long side from the rotation cycles of {self.cycles.triplets} "
                f"image triplets (contrast {self.cycles.contrast:.1f}; {self.pairs_refusal})"
            )
        if self.factor is not None:
            return (
                f"focal length {self.factor:.3f} x the long side (median of {len(self.estimates)} of {self.tried} "
                f"pairs, spread {100 * self.spread:.0f}%)"
            )
        why = self.pairs_refusal
        if self.cycles is not None:
            why += f", and the rotation cycles did not ({self.cycles.refusal})"
        return why


@dataclass(frozen=True)
class CycleFocal:
    """The rotation-cycle measurement: ``factor`` (None: not determined), the grid of
    factors tried and the median cycle error (degrees) at each (nan where fewer than
    :data:`MIN_CYCLE_TRIPLETS` triplets closed), ``triplets`` at the minimum and its
    ``contrast`` (:data:`MIN_CYCLE_CONTRAST`); ``group_factors``: the minima of the image
    groups that find one on their own (:data:`MIN_CYCLE_GROUPS`, :data:`MAX_CYCLE_GROUP_RATIO`)."""

    factor: float | None
    grid: tuple[float, ...] = ()
    errors: tuple[float, ...] = ()
    triplets: int = 0
    contrast: float = 0.0
    group_factors: tuple[float, ...] = ()

    @property
    def group_ratio(self) -> float:
        """The largest of :attr:`group_factors` and :attr:`factor` (when there is one) over the
        smallest (1 with fewer than two)."""
        g = self.group_factors + (() if self.factor is None else (self.factor,))
        return max(g) / min(g) if len(g) >= 2 else 1.0

    @property
    def refusal(self) -> str:
        """Why no factor ('' when there is one)."""
        if self.factor is not None:
            return ""
        if self.triplets < MIN_CYCLE_TRIPLETS:
            return f"{self.triplets} image triplets, need {MIN_CYCLE_TRIPLETS}"
        if self.contrast == 0.0:
            return "the cycle error is smallest near an end of the focal range (or too few triplets close beside it)"
        if self.contrast < MIN_CYCLE_CONTRAST:
            return f"the minimum is not clear: contrast {self.contrast:.2f} < {MIN_CYCLE_CONTRAST}"
        lo, hi = SELF_CALIBRATION_FACTOR_RANGE
        joint = float(self.grid[int(np.nanargmin(self.errors))]) if np.any(np.isfinite(self.errors)) else None
        if joint is not None and not lo <= joint <= hi:
            return f"the minimum lies outside {lo}-{hi} x the long side"
        if len(self.group_factors) < MIN_CYCLE_GROUPS:
            return (
                f"{len(self.group_factors)} image group(s) close their triplets at a focal length of their own"
                f"{''.join(f' ({g:.2f})' for g in self.group_factors)}, need {MIN_CYCLE_GROUPS} (several cameras of "
                "one size?)"
            )
        spread = ", ".join(f"{g:.2f}" for g in self.group_factors)
        return (
            f"the image groups' minima ({spread}) and the joint one ({joint or float('nan'):.2f}) are more than "
            f"{MAX_CYCLE_GROUP_RATIO}x apart (several cameras of one size?)"
        )


CameraKey = tuple[int, int]  # an image size, (width, height) in pixels: a camera (camera_key)


@dataclass(frozen=True)
class CameraFocal:
    """One camera's self-calibration: its size (:func:`camera_key`), how many of the batch's
    images without intrinsics have it, and its :class:`FocalEstimate`."""

    camera: CameraKey
    images: int
    estimate: FocalEstimate

    @property
    def name(self) -> str:
        return f"{self.camera[0]} x {self.camera[1]} px ({self.images} image{'s' if self.images != 1 else ''})"


@dataclass(frozen=True)
class FolderCalibration:
    """A batch's self-calibration: one :class:`CameraFocal` per camera that has pairs within it;
    ``images``: the batch's images without intrinsics (those of cameras without a pair
    within them included: they keep the prior)."""

    cameras: tuple[CameraFocal, ...]
    images: int

    @property
    def single_camera(self) -> bool:
        """Whether every image is of the one camera calibrated."""
        return len(self.cameras) == 1 and self.cameras[0].images == self.images

    def apply(self, config: MatcherConfig) -> MatcherConfig:
        """``config`` with the measured focal factors: one camera for every image,
        :attr:`~llha_cli.matcher_config.MatcherConfig.prior_focal_factor` (as before llha 0.33:
        the same settings); several,
        :attr:`~llha_cli.matcher_config.MatcherConfig.camera_focal_factors` of those determined
        (the others keep the prior)."""
        if self.single_camera:
            factor = self.cameras[0].estimate.factor
            return config if factor is None else config.replace(prior_focal_factor=round(factor, 6))
        table = tuple((*c.camera, round(c.estimate.factor, 6)) for c in self.cameras if c.estimate.factor is not None)
        return config.replace(camera_focal_factors=table) if table else config


def spread_pairs(pairs: Sequence, n: int = SELF_CALIBRATION_PAIRS) -> list:
    """At most ``n`` pairs, evenly spaced over ``pairs`` (the first and last included)."""
    if len(pairs) <= n:
        return list(pairs)
    idx = np.unique(np.linspace(0, len(pairs) - 1, n).round().astype(int))
    return [pairs[i] for i in idx]


def pairs_without_intrinsics(pairs: Sequence) -> list:
    """The pairs of ``pairs`` without intrinsics of their own (a pairs file's K1 / K2)."""
    return [p for p in pairs if getattr(p, "K1", None) is None and getattr(p, "K2", None) is None]


def calibration_pairs(pairs: Sequence, n: int = SELF_CALIBRATION_PAIRS) -> list:
    """The pairs self-calibration would fit (of one camera, :func:`folder_cameras`): of those
    without intrinsics of their own (a pairs file's K) and whose images carry no EXIF focal
    length, ``n`` spread over the list;
    empty when any chosen image has an EXIF focal length (each image keeps its own then)."""
    from .exif import read_exif_focal

    chosen = spread_pairs(pairs_without_intrinsics(pairs), n)
    for pair in chosen:
        for path in (pair.path1, pair.path2):
            exif = read_exif_focal(path)
            if exif is not None and exif.has_focal:
                return []
    return chosen


def estimate_inputs(config: MatcherConfig, chosen: Mapping[CameraKey, Sequence]) -> dict:
    """What a folder's calibration depends on: the batch's settings and, per camera, the pairs
    fitted (by name)."""
    cameras = [[list(key), [[p.name1, p.name2] for p in ps]] for key, ps in sorted(chosen.items())]
    return json.loads(json.dumps({"settings": config.to_dict(), "cameras": cameras}))


def _estimate_to_dict(est: FocalEstimate) -> dict:
    d = asdict(est)
    if d["cycles"] is not None:  # a cycle error that is nan is written as null (standard JSON)
        d["cycles"]["errors"] = [None if not np.isfinite(e) else e for e in d["cycles"]["errors"]]
    return d


def _estimate_from_dict(d: dict) -> FocalEstimate:
    """A :class:`FocalEstimate` as :func:`_estimate_to_dict` wrote it (ValueError, KeyError or
    TypeError when it is not one, or its factor is out of range)."""
    factor = d["factor"]
    if factor is not None and not (MIN_FOCAL_FACTOR <= float(factor) <= MAX_FOCAL_FACTOR):
        raise ValueError(f"focal factor {factor} out of range")
    c = d.get("cycles")
    cycles = None
    if c is not None:
        cf = None if c["factor"] is None else float(c["factor"])
        errors = tuple(np.nan if e is None else float(e) for e in c["errors"])
        groups = tuple(map(float, c.get("group_factors", ())))  # absent before llha 0.34
        cycles = CycleFocal(cf, tuple(map(float, c["grid"])), errors, int(c["triplets"]), float(c["contrast"]), groups)
    return FocalEstimate(
        None if factor is None else float(factor),
        tuple(map(float, d["estimates"])),
        int(d["tried"]),
        str(d.get("method", "pairs")),
        cycles,
    )


def save_folder_calibration(folder: str | Path, cal: FolderCalibration, made_with: dict | None = None) -> Path:
    """Write ``cal`` to :data:`SELF_CALIBRATION_FILE` in ``folder`` (atomically), with
    ``made_with`` (:func:`estimate_inputs`)."""
    from .atomic import atomic_write_text

    d = {
        "cameras": [
            {"camera": list(c.camera), "images": c.images, **_estimate_to_dict(c.estimate)} for c in cal.cameras
        ],
        "images": cal.images,
        "made_with": made_with,
    }
    return atomic_write_text(Path(folder) / SELF_CALIBRATION_FILE, json.dumps(d, indent=1, allow_nan=False) + "\n")


def load_folder_calibration(folder: str | Path, made_with: dict | None = None) -> FolderCalibration | None:
    """The calibration a previous batch saved in ``folder``, or None (absent, unreadable, or,
    given ``made_with``, made from other settings or pairs: then it is measured again). A file
    of llha 0.32 or before (one estimate for the folder) reads as one camera when its settings
    and pairs are ``made_with``'s one camera's."""
    try:
        d = json.loads((Path(folder) / SELF_CALIBRATION_FILE).read_text())
        if "cameras" not in d:  # one estimate for the folder: it names no camera, so only made_with's one
            cams = (made_with or {}).get("cameras") or []
            if len(cams) != 1:
                return None
            settings = {k: v for k, v in made_with["settings"].items() if k != "camera_focal_factors"}  # 0.33's
            if d.get("made_with") != {"settings": settings, "pairs": cams[0][1]}:
                return None
            n = len({name for pair in cams[0][1] for name in pair})
            return FolderCalibration((CameraFocal(tuple(cams[0][0]), n, _estimate_from_dict(d)),), n)
        if made_with is not None and d.get("made_with") != made_with:
            return None
        cameras = tuple(
            CameraFocal((int(c["camera"][0]), int(c["camera"][1])), int(c["images"]), _estimate_from_dict(c))
            for c in d["cameras"]
        )
        return FolderCalibration(cameras, int(d["images"]))
    except (OSError, ValueError, KeyError, TypeError, IndexError, AttributeError):
        return None


def _calibration_extraction(config: MatcherConfig) -> dict:
    """The fits' SIFT settings (:attr:`~llha_cli.matcher_config.MatcherConfig.extraction`): the batch's
    at :data:`SELF_CALIBRATION_KEYPOINTS` at most and the default contrast threshold (what the
    estimates above were measured with). A plain dict, so checking it builds no config (that needs PoseLib)."""
    return {
        **config.extraction,
        "max_keypoints": min(config.max_keypoints, SELF_CALIBRATION_KEYPOINTS),
        "contrast_threshold": DEFAULT_SIFT_CONTRAST,
    }


def _calibration_config(config: MatcherConfig) -> MatcherConfig:
    """The batch's settings for the self-calibration fits (see :func:`estimate_focal_factor`)."""
    sift = _calibration_extraction(config)
    return config.replace(
        robust="poselib",  # the shared-focal fit is PoseLib's, whatever the batch's estimator
        uncalibrated="shared-focal",
        max_keypoints=sift["max_keypoints"],
        sift_contrast=sift["contrast_threshold"],
        candidates="all",
        nn_search="exact",
        ransac_iterations=None,
        prior_focal_factor=None,
        camera_focal_factors=(),
    )


def shares_batch_features(config: MatcherConfig) -> bool:
    """Whether the fits' SIFT is the batch's (``config``) at fewer keypoints: then the fits take
    the strongest keypoints of the batch's own features (:func:`fit_features`)."""
    sift = _calibration_extraction(config)
    return sift == {**config.extraction, "max_keypoints": sift["max_keypoints"]}


FeaturesOf = Callable[[Path], "ImageFeatures"]  # an image's features, e.g. a SharedFeatures


def fit_features(config: MatcherConfig, pairs: Sequence, features: FeaturesOf | None = None) -> FeaturesOf:
    """The features the fits use, by image path: the strongest :data:`SELF_CALIBRATION_KEYPOINTS`
    of ``features`` (the batch's own, with ``config``'s SIFT settings; extracted here when None)
    when :func:`shares_batch_features`, else a SIFT at the fits' settings. The fits see the same
    features whether or not the batch shares its own (a SIFT at fewer keypoints finds the same
    keypoints, but orders those at one position by OpenCV's internal order), so without
    ``features`` an image is extracted at the batch's budget even where nothing reuses it."""
    from .shared_features import SharedFeatures

    sift = _calibration_extraction(config)
    if not shares_batch_features(config):
        return SharedFeatures(pairs, sift)
    source = features if features is not None else SharedFeatures(pairs, config.extraction)
    return lambda path: source(Path(path)).strongest(sift["max_keypoints"])


def estimate_focal_factor(
    config: MatcherConfig,
    pairs: Sequence,
    n_pairs: int = SELF_CALIBRATION_PAIRS,
    on_pair: Callable[[int], None] | None = None,
    workers: int = 2,
    features: FeaturesOf | None = None,
) -> FocalEstimate:
    """The folder's focal length over the long side, from the shared-focal fit of up to
    ``n_pairs`` of ``pairs`` (objects with ``path1`` and ``path2``, e.g.
    :class:`~llha_cli.batch.PairSpec`). ``config``: the batch's matcher settings (weights,
    backend, seed); the fit itself runs at :data:`SELF_CALIBRATION_KEYPOINTS`, the default
    SIFT contrast threshold, every candidate, exact NN search, PoseLib's default iterations. A pair counts
    when it is verified, its fit reports an estimated focal length within
    :data:`SELF_CALIBRATION_FACTOR_RANGE` and it rotates at least
    :data:`~llha_cli.defaults.SHARED_FOCAL_MIN_ROTATION_DEG`; a pair that fails is skipped.
    ``features``: the batch's features of an image, shared with its pairs (:func:`fit_features`).
    The estimate is refused (``factor`` None) below :data:`MIN_FOCAL_ESTIMATES` pairs or
    above :data:`MAX_FOCAL_SPREAD`. The pairs run on ``workers`` threads."""
    from concurrent.futures import ThreadPoolExecutor, as_completed

    from .engines.base import PAIR_ERRORS
    from .pipeline import Matcher

    matcher = Matcher(_calibration_config(config))
    chosen = spread_pairs(pairs, n_pairs)
    features_of = fit_features(config, chosen, features)

    def factor_of(pair) -> float | None:
        try:
            r = matcher.match_features(features_of(pair.path1), features_of(pair.path2))
        except (*PAIR_ERRORS, ValueError):  # an unreadable image or a pair without a pose: the batch reports it
            return None
        if not (r.verified and r.intrinsics1.source == "estimated"):
            return None
        if r.rotation_angle_deg < SHARED_FOCAL_MIN_ROTATION_DEG:
            return None
        factor = float(r.intrinsics1.K[0, 0]) / max(r.image_size1)
        return factor if SELF_CALIBRATION_FACTOR_RANGE[0] <= factor <= SELF_CALIBRATION_FACTOR_RANGE[1] else None

    # the pairs on `workers` threads (SIFT and the fit release the GIL for most of a pair);
    # each pair's factor depends only on its images, and they are kept in pair order
    with ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="llha-self-calibration") as pool:
        futures = [pool.submit(factor_of, pair) for pair in chosen]
        for i, _ in enumerate(as_completed(futures)):
            if on_pair is not None:
                on_pair(i + 1)
    factors = [f for f in (fut.result() for fut in futures) if f is not None]
    if len(factors) < MIN_FOCAL_ESTIMATES:
        return FocalEstimate(None, tuple(factors), len(chosen))
    est = FocalEstimate(float(np.median(factors)), tuple(factors), len(chosen))
    if est.spread > MAX_FOCAL_SPREAD:
        return FocalEstimate(None, tuple(factors), len(chosen))
    return est


def cycle_groups(pairs: Sequence, size: int = CYCLE_GROUP_SIZE, n: int = CYCLE_GROUPS) -> list[tuple[Path, ...]]:
    """At most ``n`` groups of ``size`` images consecutive by path (a folder's order by
    name, a video's frame order) all of whose pairs are in ``pairs`` (objects with
    ``path1``, ``path2``), spread over that order (the first and last that qualify included)."""
    linked = {frozenset((Path(p.path1), Path(p.path2))) for p in pairs}
    images = sorted({x for ab in linked for x in ab}, key=str)
    windows = [
        tuple(images[i : i + size])
        for i in range(len(images) - size + 1)
        if all(frozenset(ab) in linked for ab in itertools.combinations(images[i : i + size], 2))
    ]
    return spread_pairs(windows, n)


def focal_from_rotation_cycles(
    fits: Mapping[tuple[str, str], tuple[np.ndarray, np.ndarray, np.ndarray]],
    among: Sequence[tuple[str, str, str]],
    image_size: tuple[int, int],
    groups: Sequence[Sequence[str]] = (),
) -> CycleFocal:
    """The shared focal length (over the long side) under which the pairs' rotations close
    best over the triplets ``among``. ``fits``: ``(a, b) -> (F, x1, x2)``, the pair's
    fundamental matrix (``x2^T F x1 = 0``) and its inlier pixels (N x 2 each);
    ``image_size``: ``(w, h)`` of every image (principal point at the centre). The median
    cycle error is taken on the grid :data:`CYCLE_FACTOR_GRID` / :data:`CYCLE_FACTOR_STEP`,
    its minimum refined by a parabola in log focal length; the factor is None when the
    minimum has fewer than :data:`MIN_CYCLE_TRIPLETS` triplets, lies within a 1.5x step of
    the grid's ends or outside :data:`SELF_CALIBRATION_FACTOR_RANGE`, is not
    :data:`MIN_CYCLE_CONTRAST` times below the errors 1.5x either side, or when ``groups``
    (the images of each :func:`cycle_groups` group) do not corroborate it: fewer than
    :data:`MIN_CYCLE_GROUPS` groups with a minimum of their own (the grid factor of least
    median error over the triplets of ``among`` within the group, not within a 1.5x step of
    the grid's ends, that error at most
    :data:`~llha_cli.defaults.MAPPING_CYCLE_TOLERANCE_DEG`), or their minima and the joint
    one more than :data:`MAX_CYCLE_GROUP_RATIO` apart. ``groups`` empty: no group check."""
    from .camera import prior_intrinsics
    from .robust import pose_from_fundamental
    from .rotation_cycles import cycle_errors_deg

    lo, hi = CYCLE_FACTOR_GRID
    grid = lo * CYCLE_FACTOR_STEP ** np.arange(int(np.floor(np.log(hi / lo) / np.log(CYCLE_FACTOR_STEP))) + 1)
    within = [w for g in groups if (w := [t for t in among if set(t) <= set(g)])]  # each group's triplets
    errors, counts, group_errors = [], [], []
    for factor in grid:
        K = prior_intrinsics(*image_size, focal_factor=float(factor)).K
        rotations = {}
        for pair, (F, x1, x2) in fits.items():
            pose = pose_from_fundamental(F, x1, x2, K, K)
            if pose is not None:
                rotations[pair] = pose[0]
        e = cycle_errors_deg(rotations, among)
        counts.append(len(e))
        errors.append(float(np.median(e)) if len(e) >= MIN_CYCLE_TRIPLETS else np.nan)
        group_errors.append([_median_or_nan(cycle_errors_deg(rotations, w)) for w in within])
    err = np.asarray(errors)
    group_err = np.asarray(group_errors, np.float64).reshape(len(grid), len(within))
    k = int(round(np.log(1.5) / np.log(CYCLE_FACTOR_STEP)))  # grid steps in a factor of 1.5
    group_factors = tuple(float(grid[j]) for j in (_own_minimum(col, k) for col in group_err.T) if j is not None)
    grid_t, err_t = tuple(map(float, grid)), tuple(map(float, err))
    if not np.any(np.isfinite(err)):
        return CycleFocal(None, grid_t, err_t, int(max(counts, default=0)), group_factors=group_factors)
    i = int(np.nanargmin(err))
    if not _bracketed(err, i, k):
        return CycleFocal(None, grid_t, err_t, counts[i], group_factors=group_factors)
    contrast = float(min(err[i - k], err[i + k]) / max(err[i], 1e-12))
    y0, y1, y2 = err[i - 1], err[i], err[i + 1]  # the vertex of the parabola through the three
    curvature = y0 - 2 * y1 + y2
    shift = 0.5 * (y0 - y2) / curvature if np.isfinite(curvature) and curvature > 0 else 0.0
    factor = float(grid[i] * CYCLE_FACTOR_STEP ** float(np.clip(shift, -0.5, 0.5)))
    lo_ok, hi_ok = SELF_CALIBRATION_FACTOR_RANGE
    found = CycleFocal(factor, grid_t, err_t, counts[i], contrast, group_factors)
    corroborated = not groups or (len(group_factors) >= MIN_CYCLE_GROUPS and found.group_ratio <= MAX_CYCLE_GROUP_RATIO)
    # group_ratio includes the joint factor: two agreeing groups must also agree with the value taken
    ok = contrast >= MIN_CYCLE_CONTRAST and corroborated and lo_ok <= factor <= hi_ok
    return found if ok else replace(found, factor=None)


def _own_minimum(errors: np.ndarray, k: int) -> int | None:
    """The grid index of a group's least median cycle error (G,), or None when it lies within
    ``k`` steps of the grid's ends, is not bracketed by finite errors ``k`` steps either side
    (as the joint minimum must be) or its triplets do not close there."""
    from .defaults import MAPPING_CYCLE_TOLERANCE_DEG

    if not np.any(np.isfinite(errors)):
        return None
    j = int(np.nanargmin(errors))
    return j if _bracketed(errors, j, k) and errors[j] <= MAPPING_CYCLE_TOLERANCE_DEG else None


def _bracketed(errors: np.ndarray, i: int, k: int) -> bool:
    """Whether grid index ``i`` of ``errors`` (G,) lies at least ``k`` steps from the grid's ends
    with finite errors ``k`` steps either side: a minimum that the curve rises from both ways."""
    return k <= i < len(errors) - k and bool(np.isfinite(errors[i - k]) and np.isfinite(errors[i + k]))


def _median_or_nan(x: np.ndarray) -> float:
    return float(np.median(x)) if len(x) else np.nan


def estimate_focal_by_cycles(
    config: MatcherConfig,
    pairs: Sequence,
    on_pair: Callable[[int, int], None] | None = None,
    workers: int = 2,
    features: FeaturesOf | None = None,
) -> CycleFocal | None:
    """:func:`focal_from_rotation_cycles` on the :func:`cycle_groups` of ``pairs``: each
    group image's SIFT at :data:`SELF_CALIBRATION_KEYPOINTS` (as the pairs' fits), the
    network-kept matches of each pair, PoseLib's fundamental matrix on them. None when no
    group qualifies or the images differ in size; pairs that fail are left out. ``features``:
    as in :func:`estimate_focal_factor`."""
    from concurrent.futures import ThreadPoolExecutor

    from .engines.base import PAIR_ERRORS
    from .pipeline import Matcher
    from .robust import fundamental_matrix
    from .rotation_cycles import triplets
    from .two_view import VERDICT_MIN_INLIERS  # a fundamental matrix on fewer inliers does not take part

    groups = cycle_groups(pairs)
    if not groups:
        return None
    matcher = Matcher(_calibration_config(config))
    images = sorted({p for g in groups for p in g}, key=str)
    features_of = fit_features(config, pairs, features)
    group_pairs = sorted({(str(a), str(b)) for g in groups for a, b in itertools.combinations(g, 2)})

    def extract(path):
        try:
            return features_of(path)
        except (*PAIR_ERRORS, ValueError):
            return None

    with ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="llha-self-calibration") as pool:
        feats = dict(zip(map(str, images), pool.map(extract, images)))
    sizes = {tuple(f.original_size) for f in feats.values() if f is not None}
    if len(sizes) != 1:
        return None
    (size,) = sizes

    def fit(pair):
        f1, f2 = feats[pair[0]], feats[pair[1]]
        if f1 is None or f2 is None:
            return None
        try:
            intr1, intr2 = matcher.default_intrinsics(f1, f2)
            s = matcher.score_matches(f1, f2, intr1, intr2)
        except (*PAIR_ERRORS, ValueError):
            return None
        keep = s.logits > config.keep_logit
        x1, x2 = s.points1[keep], s.points2[keep]
        fitted = fundamental_matrix(x1, x2, CYCLE_FUNDAMENTAL_THRESHOLD_PX, config.seed)
        if fitted is None or fitted[1].sum() < VERDICT_MIN_INLIERS:
            return None
        F, inl = fitted
        return F, x1[inl], x2[inl]

    fits = {}
    with ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="llha-self-calibration") as pool:
        for k, (pair, result) in enumerate(zip(group_pairs, pool.map(fit, group_pairs))):
            if result is not None:
                fits[pair] = result
            if on_pair is not None:
                on_pair(k + 1, len(group_pairs))
    return focal_from_rotation_cycles(fits, triplets(fits), size, [tuple(map(str, g)) for g in groups])


def camera_key(path: str | Path) -> CameraKey | None:
    """The camera an image without intrinsics is taken to come from: its size ``(width,
    height)`` as decoded (EXIF orientation applied, as :attr:`~llha_cli.scoring.ImageFeatures.original_size`),
    read from the file's header (other formats than JPEG and PNG are decoded); None when it
    cannot be read (the batch reports the file). The size, not the EXIF make and model: a
    photo that names its camera nearly always gives its focal length too, so the photos that
    need self-calibration are told apart by size. Portrait and landscape frames are two
    cameras: a folder of several phones' videos holds both, at different focal lengths."""
    from .exif import EXIF_READ_BYTES, exif_from_bytes
    from .image_files import PNG_SIGNATURE, header_size

    try:
        with open(path, "rb") as f:
            head = f.read(EXIF_READ_BYTES)  # one read for the size and the orientation
            size = header_size(head)
            if size is None and head[:3] == b"\xff\xd8\xff":  # metadata segments longer than the first read
                size = header_size(head + f.read())
    except OSError:
        return None
    if size is None or (head[:8] == PNG_SIGNATURE and b"eXIf" in head):  # the decoder applies a PNG's orientation
        return _decoded_size(path)
    exif = exif_from_bytes(head) if head[:3] == b"\xff\xd8\xff" else None
    if exif is not None and exif.orientation in (5, 6, 7, 8):
        size = size[::-1]
    return size


def _decoded_size(path: str | Path) -> CameraKey | None:
    """``(width, height)`` of the image as :func:`~llha_cli.images.load_image` decodes it; None
    when it does not (the batch reports the file)."""
    import cv2

    from .errors import LlhaError
    from .images import load_image

    try:
        return tuple(load_image(path).size)
    except (LlhaError, OSError, ValueError, cv2.error):
        return None


def folder_cameras(pairs: Sequence) -> tuple[dict[CameraKey, list], dict[CameraKey, int]]:
    """The pairs without intrinsics of their own whose two images share a camera
    (:func:`camera_key`), by camera (sorted by size, each in pair order), and the number of
    those pairs' images of each camera (cameras without such a pair included)."""
    keys: dict[Path, CameraKey | None] = {}

    def key_of(path) -> CameraKey | None:
        path = Path(path)
        if path not in keys:
            keys[path] = camera_key(path)
        return keys[path]

    by_camera: dict[CameraKey, list] = {}
    for pair in pairs_without_intrinsics(pairs):
        k1, k2 = key_of(pair.path1), key_of(pair.path2)
        if k1 is not None and k1 == k2:
            by_camera.setdefault(k1, []).append(pair)
    images: dict[CameraKey, int] = {}
    for key in keys.values():
        if key is not None:
            images[key] = images.get(key, 0) + 1
    return dict(sorted(by_camera.items())), dict(sorted(images.items()))


def camera_focal_estimate(
    config: MatcherConfig,
    chosen: Sequence,
    pairs: Sequence,
    on_pair: Callable[[int, int], None] | None = None,
    features: FeaturesOf | None = None,
) -> FocalEstimate:
    """One camera's focal estimate: :func:`estimate_focal_factor` on ``chosen`` (its
    :func:`calibration_pairs`) and, when that is refused, :func:`estimate_focal_by_cycles`
    on ``pairs`` (all of its pairs). ``on_pair(done, total)`` reports progress."""
    report = None if on_pair is None else (lambda k: on_pair(k, len(chosen)))
    est = estimate_focal_factor(config, chosen, len(chosen), report, features=features)
    if est.factor is None:
        cycles = estimate_focal_by_cycles(config, pairs, on_pair, features=features)
        if cycles is not None:
            est = replace(est, cycles=cycles)
            if cycles.factor is not None:
                est = replace(est, factor=cycles.factor, method="rotation cycles")
    return est


def folder_calibration(
    config: MatcherConfig,
    pairs: Sequence,
    out_dir: str | Path,
    on_camera: Callable[[int, int, CameraKey], None] | None = None,
    on_pair: Callable[[int, int], None] | None = None,
    features: FeaturesOf | None = None,
    n_pairs: int = SELF_CALIBRATION_PAIRS,
) -> tuple[FolderCalibration | None, bool]:
    """A batch's focal lengths, one per camera (:func:`folder_cameras`): the calibration saved
    in ``out_dir`` by an earlier run into it with the same settings and pairs (``reused``
    True: the same values, without the work), else :func:`camera_focal_estimate` of each
    camera on its :func:`calibration_pairs` (``n_pairs`` of them; at the default, a file of llha 0.34 or before,
    made with :data:`LEGACY_CALIBRATION_PAIRS`, is reused too); saved there. ``(None, False)`` when no camera
    qualifies (EXIF focal lengths or K's of their own, or no pair within one camera).
    ``on_camera(i, n, camera)`` announces each camera, ``on_pair(done, total)`` its progress;
    ``features``: as in :func:`estimate_focal_factor`."""
    by_camera, images = folder_cameras(pairs)

    def chosen_pairs(n: int) -> dict:
        return {key: c for key, ps in by_camera.items() if (c := calibration_pairs(ps, n))}

    chosen = chosen_pairs(n_pairs)
    if not chosen:
        return None, False
    made_with = estimate_inputs(config, chosen)
    saved = load_folder_calibration(out_dir, made_with)
    legacy = n_pairs == SELF_CALIBRATION_PAIRS and (Path(out_dir) / SELF_CALIBRATION_FILE).is_file()
    if saved is None and legacy:  # a folder of llha 0.34 or before, whose database holds its 8-pair cameras
        saved = load_folder_calibration(out_dir, estimate_inputs(config, chosen_pairs(LEGACY_CALIBRATION_PAIRS)))
    if saved is not None:  # the images of each camera as the folder holds them now (one may have joined)
        cameras = tuple(replace(c, images=images.get(c.camera, c.images)) for c in saved.cameras)
        return FolderCalibration(cameras, sum(images.values())), True
    cameras = []
    for i, (key, c) in enumerate(chosen.items()):
        if on_camera is not None:
            on_camera(i + 1, len(chosen), key)
        est = camera_focal_estimate(config, c, by_camera[key], on_pair, features)
        cameras.append(CameraFocal(key, images[key], est))
    cal = FolderCalibration(tuple(cameras), sum(images.values()))
    save_folder_calibration(out_dir, cal, made_with)
    return cal, False
