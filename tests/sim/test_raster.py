"""The compiled rasteriser fills what OpenCV's LINE_8 fills would, up to edge pixels."""
from __future__ import annotations

import cv2
import numpy as np

from eta_bench.sim import raster


def _random_convex(rng, n):
    c = rng.uniform([-20, -20], [276, 148])
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    r = rng.uniform(0.3, 60.0)
    return ((c + np.stack([np.cos(ang), np.sin(ang)], 1) * r) * 16).round().astype(np.int32)


def test_fill_matches_opencv_inside_and_keeps_thin_shapes():
    rng = np.random.default_rng(0)
    same, total = 0, 0
    for _ in range(200):
        p = _random_convex(rng, int(rng.integers(3, 9)))
        a = np.zeros((128, 256, 3), np.uint8)
        b = a.copy()
        cv2.fillConvexPoly(a, p, (255, 255, 255), cv2.LINE_8, raster.SHIFT)
        raster.fill(b, p, np.array([0]), np.array([len(p)]), np.full((1, 3), 255, np.uint8), np.array([0]))
        ca, cb = a[..., 0] > 0, b[..., 0] > 0
        if ca.any():
            assert cb.any()  # never drops a shape OpenCV draws
        same += int((ca & cb).sum())
        total += int((ca | cb).sum())
    assert same / total > 0.97
    # Later items cover earlier ones; a disc is drawn around its centre.
    img = np.zeros((16, 16, 3), np.uint8)
    sq = np.array([[0, 0], [15 * 16, 0], [15 * 16, 15 * 16], [0, 15 * 16]], np.int32)
    pts = np.vstack([sq, [[8 * 16, 8 * 16], [2 * 16, 0]]]).astype(np.int32)
    cols = np.array([[10, 10, 10], [200, 0, 0]], np.uint8)
    raster.fill(img, pts, np.array([0, 4]), np.array([4, 0]), cols, np.array([0, 1]))
    assert tuple(img[8, 8]) == (200, 0, 0) and tuple(img[0, 0]) == (10, 10, 10)
    ref = np.zeros_like(img)
    cv2.circle(ref, (8 * 16, 8 * 16), 2 * 16, (200, 0, 0), -1, cv2.LINE_8, raster.SHIFT)
    mine, theirs = img[..., 0] == 200, ref[..., 0] == 200
    # OpenCV's disc and at most its four row ends more (this disc is the LINE_8 span rule's).
    assert (theirs <= mine).all() and mine.sum() <= theirs.sum() + 4
