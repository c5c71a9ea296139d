#!/usr/bin/env python3
"""Write the bundled demo sample from scikit-image's copy of Middlebury 2014
"Motorcycle" (quarter resolution): samples/motorcycle/{left,right}.png and
disp.pfm (ground truth, inf = unknown). Evaluation only: never trained or tuned on.
"""

import os
import sys

import numpy as np
import skimage.data
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from synthetic_stereo import write_pfm  # noqa: E402


def main():
    out = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "samples", "motorcycle")
    os.makedirs(out, exist_ok=True)
    left, right, disp = skimage.data.stereo_motorcycle()
    Image.fromarray(left).save(os.path.join(out, "left.png"), optimize=True)
    Image.fromarray(right).save(os.path.join(out, "right.png"), optimize=True)
    write_pfm(os.path.join(out, "disp.pfm"), disp.astype(np.float32))
    finite = disp[np.isfinite(disp)]
    print(f"{left.shape[1]}x{left.shape[0]}, disparity {finite.min():.1f}..{finite.max():.1f}, {np.isinf(disp).mean() * 100:.1f} % unknown")


if __name__ == "__main__":
    main()
