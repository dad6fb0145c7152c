#!/usr/bin/env python3
"""Reference perspective views from py360convert, for Huginn's projection tests and benchmark.

usage: e2p_reference.py PANO OUT_DIR SPEC...   where SPEC is yaw,pitch,roll,fov,size
It writes OUT_DIR/pano.png, the panorama as PIL decoded it (JPEG decoders differ by a few
levels, so comparisons must start from the same pixels), and for each SPEC i
OUT_DIR/view_i.png (py360convert.e2p, bilinear) and
OUT_DIR/coords_i.f32 (float64 source column and row per output pixel, row-major, as
little-endian float32 pairs), computed with py360convert's own geometry helpers.

usage: e2p_reference.py --bench PANO REPEATS SIZE
prints the mean seconds for cutting the four yaw 0/90/180/270 views (90° FOV) of PANO.
"""
import sys
import time

import numpy as np
from PIL import Image

# py360convert resamples with OpenCV's fixed-point remap when cv2 can be imported and with
# SciPy's map_coordinates otherwise; the two differ by a level or more in a few pixels. The
# reference is the SciPy path on every machine, so that the tests' tolerances and the
# benchmark's peer do not depend on whether opencv-python happens to be installed.
sys.modules["cv2"] = None  # makes `import cv2` raise ImportError
import py360convert  # noqa: E402
from py360convert import utils  # noqa: E402


def coords(h, w, yaw, pitch, roll, fov, size):
    # The same steps e2p takes (its u is the negated yaw), in float64.
    xyz = utils.xyzpers(np.deg2rad(fov), np.deg2rad(fov), -np.deg2rad(yaw), np.deg2rad(pitch), (size, size), np.deg2rad(roll))
    u, v = utils.xyz2uv(xyz.astype(np.float64))
    x, y = utils.uv2coor(u, v, h, w)
    return np.stack([x[..., 0], y[..., 0]], -1).astype("<f4")


def main():
    if sys.argv[1] == "--bench":
        pano = np.asarray(Image.open(sys.argv[2]).convert("RGB"))
        repeats, size = int(sys.argv[3]), int(sys.argv[4])
        for yaw in (0, 90, 180, 270):  # warm py360convert's sampler cache, as a long run would
            py360convert.e2p(pano, 90, yaw, 0, (size, size))
        start = time.perf_counter()
        for _ in range(repeats):
            for yaw in (0, 90, 180, 270):
                py360convert.e2p(pano, 90, yaw, 0, (size, size))
        print((time.perf_counter() - start) / repeats)
        return
    pano = np.asarray(Image.open(sys.argv[1]).convert("RGB"))
    out = sys.argv[2]
    h, w = pano.shape[:2]
    Image.fromarray(pano).save(f"{out}/pano.png")
    for i, spec in enumerate(sys.argv[3:]):
        yaw, pitch, roll, fov, size = (float(x) for x in spec.split(","))
        size = int(size)
        view = py360convert.e2p(pano, fov, yaw, pitch, (size, size), in_rot_deg=roll)
        Image.fromarray(view.astype(np.uint8)).save(f"{out}/view_{i}.png")
        coords(h, w, yaw, pitch, roll, fov, size).tofile(f"{out}/coords_{i}.f32")


if __name__ == "__main__":
    main()
