"""Defaults shared by the library and the command line (torch- and OpenCV-free, so the
CLI can show them in ``--help`` without importing either)."""

ROBUST_METHODS = ("auto", "none", "network", "ransac", "magsac", "poselib")  # ``llha match --robust``
DEFAULT_ROBUST = "auto"  # PoseLib when installed, else MAGSAC (robust.resolve_robust)
# The pose's inlier threshold and the Cauchy scale of PoseLib's final refinement on the inliers: a wide band
# for the hypotheses and the inlier set, a tight loss for the fit (0.23; PoseLib's own scale is half the
# threshold). All 684 development pairs, 3 seeds (benchmarks/ransac_threshold_0.23.txt): 1 px / 0.5 (before
# 0.23) 61.2, 2 px / 0.25 61.8; the kitchen 32.8 -> 33.7, Middlebury 69.9 -> 69.2
DEFAULT_RANSAC_THRESHOLD_PX = 2.0
DEFAULT_REFINE_SCALE_PX = 0.25
# Every other fit keeps the 1 px it was measured with: OpenCV's RANSAC and MAGSAC (no separate refinement
# scale; at 2 px both lost about 4 AUC@10 points in a one-run `llha eval` while 0.23 was made), the fits
# for pairs without intrinsics and the pure-rotation fallback (`--uncalibrated auto` at 2 px 42.5 against
# 44.0 at 1 px: benchmarks/no_intrinsics_0.23.txt)
OTHER_FITS_THRESHOLD_PX = 1.0
# After the calibrated PoseLib pose on the kept matches, one more refinement (Cauchy, the refinement scale) on
# every candidate within the inlier threshold of it, kept or not: the true matches the network dropped. All 684
# development pairs, 3 seeds (benchmarks/postprocess_guided_0.24.txt): 61.8 -> 62.1, Middlebury 69.2 -> 70.9, every
# other set to the digit. Mapping keeps PoseLib's pose as it was (MAPPING_GUIDED_REFINEMENT)
GUIDED_REFINEMENT = True
MAPPING_GUIDED_REFINEMENT = False
NO_RANSAC_SCALE_PX = 2.0  # the Cauchy / truncation scale of the no-RANSAC poses (--robust none)
DEFAULT_MAX_KEYPOINTS = 2000
MAX_KEYPOINTS = 1_000_000  # SIFT's budget is a C int in OpenCV; no camera image holds more keypoints
# OpenCV SIFT's contrastThreshold: near zero, every image fills its keypoint budget (the strongest kept).
# Mapping keeps it too: 0.01 (COLMAP-like, texture-poor images keep fewer keypoints) halved buddha's
# database time but multiplied the lounge's pose error by 6 (bench_mapping.py, benchmarks/mapping_0.8.txt)
DEFAULT_SIFT_CONTRAST = 1e-5
# OpenCV SIFT doubles the image first with a resize that maps pixel x to 2x + 0.5, and reports keypoints
# at half their doubled-image position: every keypoint 0.25 px right of and below where it is, at every
# octave (opencv/opencv#23123; tests/test_features.py measures it). detect_sift subtracts it. OpenCV's own
# fix, enable_precise_upscale, detects other keypoints and mapped worse (0.15: the hall 0.289 -> 0.596 deg,
# fewer 3-D points on all seven GT scenes; RESULTS.md). Before llha 0.15 the keypoints kept the offset.
OPENCV_SIFT_OFFSET_PX = 0.25
COLMAP_PIXEL_SHIFT = 0.5  # COLMAP puts pixel centres at +0.5, llha (as OpenCV) at integers
FIGURE_SUFFIXES = (".png", ".jpg", ".jpeg")  # what --draw / --checkerboard write (io.drawing)
DESCRIPTOR_KINDS = ("sift", "rootsift")  # what nearest neighbours are searched on (matchers, FeatureCache)
DEFAULT_DESCRIPTORS = "sift"
DEGRADATIONS = ("none", "handheld")  # the sfm data source's image degradations (data.degrade)
# --colmap-db (mapping): COLMAP's own budget (8192) and all pairs up to this many images
# (benchmarks/bench_mapping.py: at 2000 keypoints and a window, COLMAP leaves images out; 4000 maps
# the seven GT sequences as well in 0.6x the time, but registered 7 of 25 wide-baseline
# south_building images where 8000 registered 14: benchmarks/mapping_0.9.txt)
MAPPING_MAX_KEYPOINTS = 8000
MAPPING_NN_SEARCH = "approximate"
# Which nearest-neighbour matches the network scores: "all", or "mutual-or-ratio" (mutual nearest
# neighbours and those with ratio < CANDIDATE_RATIO; at 8000 keypoints about half of them, holding
# 80-97% of the true matches). Mapping scores the latter: the database in about 0.7x the time with
# maps as accurate (bench_mapping.py, benchmarks/HISTORY.md, mapping)
CANDIDATE_RULES = ("all", "mutual-or-ratio")
CANDIDATE_RATIO = 0.9
MAPPING_CANDIDATES = "mutual-or-ratio"
# Images without intrinsics: E with the prior focal length, so every pair of an image writes the same
# camera (a per-pair shared-focal fit gave each pair its own, and the database refused them); COLMAP
# refines the focal length. "prior" over "fundamental" by bench_mapping.py --no-prior (benchmarks/HISTORY.md, mapping)
MAPPING_UNCALIBRATED = "prior"
# PoseLib's iteration cap per pair (20,000 otherwise): at 8000 keypoints most pairs of a scene
# ran to the cap, and 2000 verified as many pairs in a sixth of the time (benchmarks/HISTORY.md, mapping)
MAPPING_RANSAC_ITERATIONS = 2000
# The pairs --colmap-db matches in a folder of N images: the first tier with N <= its size, as (size, window,
# retrieval); window None = all pairs. Up to 20 images all pairs; up to 100 each image with the next 5 by name
# and its 10 most similar (llha_cli.retrieval): at 30 images of the seven GT scenes as many images registered
# as with all pairs, fox 0.252 against 0.238 deg, the others within 0.02 (desk_gum broken either way), the
# databases in 0.72x the time (benchmarks/HISTORY.md, mapping, 0.14); beyond, the next 10 and the 20 most similar (1000
# pooled images: benchmarks/HISTORY.md, mapping, 0.12)
MAPPING_PAIRING: tuple[tuple[int | None, int | None, int | None], ...] = (
    (20, None, None),
    (100, 5, 10),
    (None, 10, 20),
)


def mapping_pairing_text() -> str:
    """:data:`MAPPING_PAIRING` in words, for ``--help``."""
    parts, low = [], 0
    for size, window, retrieval in MAPPING_PAIRING:
        what = "all pairs" if window is None else f"each image with the next {window} and its {retrieval} most similar"
        parts.append(f"{what} {f'up to {size} images' if size is not None else f'above {low} images'}")
        low = size
    return "; ".join(parts)


MIN_MAPPING_INLIERS = 15  # a verified pair links two images of the scene graph (COLMAP's min_num_inliers)
# The two-view inliers --colmap-db writes: those of MAPPING_DATABASE_INLIERS whose network logit is above this (all of a
# pair's when fewer than MIN_MAPPING_INLIERS are), so the mapper triangulates the surest matches
# (io.colmap.database_inliers; measured with several mapper seeds: benchmarks/HISTORY.md, mapping, 0.11)
MAPPING_INLIER_LOGIT = 2.0
# Where a pair's database inliers come from (llha_cli.io.colmap.ColmapDatabase's inlier_source): "pose",
# the pose's E inliers; "fundamental", a fundamental matrix fitted to the network-kept matches, which needs
# no focal length (COLMAP's own verification of cameras without a focal prior; benchmarks/HISTORY.md, mapping, 0.29)
COLMAP_INLIER_SOURCES = ("pose", "fundamental")
MAPPING_DATABASE_INLIERS = "pose"
# --colmap-db verifies a pair only with at least this many pose inliers, on top of the learned verdict:
# at 8000 keypoints the verdict (fitted at 2000) verified 10.4% of a pooled run's cross-scene pairs, 30
# inliers with it 0.00% (98.2% of the correct pairs kept: benchmarks/mapping_verdict_0.12.txt); the GT
# maps with it: benchmarks/HISTORY.md, mapping, 0.13
MAPPING_MIN_VERIFIED_INLIERS = 30
# --colmap-db leaves out the verified pairs more of whose image triplets miss closing their rotation cycle by
# this many degrees than close it (llha_cli.rotation_cycles; benchmarks/bench_mapping_cycles.py: desk_gum's
# folded map 125.95 -> 0.300 deg, the other scenes level at 5 deg; benchmarks/HISTORY.md, mapping, 0.25)
MAPPING_CYCLE_TOLERANCE_DEG = 5.0
# Mapping keeps the pose settings its maps were measured with (1 px, PoseLib's own refinement scale): a
# 2 px database was no better on the lounge and worse on the hall (benchmarks/mapping_0.10.txt)
MAPPING_RANSAC_THRESHOLD_PX = 1.0
MAPPING_REFINE_SCALE_PX = None
# How --colmap-db writes a camera given without lens distortion (inline K, 3x3 K, EXIF or the prior):
# "radial" as COLMAP's own extractor does, SIMPLE_RADIAL with k1 = 0 that its bundle adjustment refines
# (fern's median rotation error vs GT 0.136 -> 0.058 deg, COLMAP's own 0.056: benchmarks/HISTORY.md, mapping);
# "as-given" writes PINHOLE. A camera read from a COLMAP file or with distortion is written as given.
COLMAP_CAMERA_MODELS = ("radial", "as-given")
DEFAULT_COLMAP_CAMERA_MODEL = "radial"
# --colmap-db on photos without intrinsics: each camera's focal length from shared-focal fits of this many
# pairs (llha_cli.self_calibration; --self-calibration-pairs). 16 since 0.35: on the seven GT scenes x seeds 1-3
# the pairs' estimate is 1.3% off GT at the median (max 4.3%) against 3.0% (8.3%) at 8, 12 refused the hall 3 times
# (benchmarks/self_calibration_pairs_0.35.txt), and the maps' medians moved buddha 0.197 -> 0.186, the hall
# 0.270 -> 0.242, fox 0.260 -> 0.234, the lounge 0.080 -> 0.075, saharov32 0.853 -> 0.873 deg
# (benchmarks/mapping_pairs16_0.35.txt)
SELF_CALIBRATION_PAIRS = 16
MIN_FOCAL_PAIRS, MAX_FOCAL_PAIRS = 3, 200  # --self-calibration-pairs (3: self_calibration.MIN_FOCAL_ESTIMATES)
MIN_MATCHES = 8
NN_SEARCHES = ("exact", "approximate")  # llha_cli.features / llha_cli.nn_index
PROFILE_NAMES = ("paper", "cpu", "wide", "fast", "tiny")  # llha_cli.model.PROFILES, by name
DEFAULT_MAX_LINES = 500  # match lines in a drawing (llha match --draw-max-lines)
UNCALIBRATED_MODELS = ("auto", "prior", "shared-focal", "fundamental")  # Matcher(uncalibrated=...)
UNCALIBRATED_DEFAULT = "shared-focal"  # what ``auto`` fits: benchmarks/bench_no_intrinsics.py, see the README
SHARED_FOCAL_MIN_ROTATION_DEG = 2.0  # ``auto``: below it, E with the prior focal instead (no focal without rotation)
REGISTRATION_MODELS = ("homography", "affine")  # llha_cli.registration.TRANSFORMS, by name
ENGINES = ("local", "ray")  # llha batch --engine
DEFAULT_REGISTER_THRESHOLD_PX = 3.0
