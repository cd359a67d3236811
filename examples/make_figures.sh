#!/usr/bin/env bash
# The README's figures, from the example pair (run from the repository root).
set -euo pipefail
E=examples/leuven
llha match $E/leuvenA.jpg $E/leuvenB.jpg --K $E/K.txt -q --draw examples/figures/match.jpg --draw-epipolar 6
# registration: leuvenA warped by a fixed homography (the truth), registered back
TMP="$(mktemp -d)"
python - "$TMP" <<'PY'
import sys, cv2, numpy as np
img = cv2.imread("examples/leuven/leuvenA.jpg")
H = np.array([[0.93, 0.16, -20.0], [-0.12, 1.0, 45.0], [-1.5e-4, 1e-4, 1.0]])
cv2.imwrite(f"{sys.argv[1]}/warped.png", cv2.warpPerspective(img, H, (img.shape[1], img.shape[0])))
PY
llha register $E/leuvenA.jpg "$TMP/warped.png" --model homography -q --checkerboard examples/figures/register_checkerboard.jpg --tile 64
rm -r "$TMP"
