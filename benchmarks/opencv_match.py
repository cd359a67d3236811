"""The plain OpenCV script `benchmarks/bench_process.py` times `llha match` against:
SIFT 2000 + ratio test + USAC_MAGSAC + recoverPose, the JSON written to a file.

    python benchmarks/opencv_match.py a.jpg b.jpg K.txt out.json
"""

import json
import sys

import cv2
import numpy as np

img1, img2, k_file, out = sys.argv[1:5]
K = np.loadtxt(k_file).reshape(3, 3)
sift = cv2.SIFT_create(nfeatures=2000, contrastThreshold=1e-5)  # llha's budget and contrast; OpenCV's default upscale
k1, d1 = sift.detectAndCompute(cv2.imread(img1, cv2.IMREAD_GRAYSCALE), None)
k2, d2 = sift.detectAndCompute(cv2.imread(img2, cv2.IMREAD_GRAYSCALE), None)
good = [m for m, n in cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2) if m.distance < 0.8 * n.distance]
p1 = np.float64([k1[m.queryIdx].pt for m in good])
p2 = np.float64([k2[m.trainIdx].pt for m in good])
E, mask = cv2.findEssentialMat(p1, p2, K, method=cv2.USAC_MAGSAC, prob=0.999, threshold=1.0)
_, R, t, mask = cv2.recoverPose(E[:3], p1, p2, K, mask=mask)
with open(out, "w") as f:
    json.dump(
        {
            "matches": len(good),
            "inliers": int(mask.sum() > 0 and (mask > 0).sum()),
            "R": R.tolist(),
            "t": t.ravel().tolist(),
        },
        f,
    )
