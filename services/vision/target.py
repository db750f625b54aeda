"""The target: the brightest blob of an eye's image and its sub-pixel centroid.

The stimulus (a pin-point light, a bright disc) is brighter than anything in the
textured background, so the search starts at the image's brightest pixel
(``cv2.minMaxLoc``, ~0.05 ms on 480²): if it is below ``threshold`` nothing is seen.
Otherwise a small window around it is thresholded and the 8-connected component
holding the peak is the blob; the window doubles while the blob touches its edge, so
a large disc costs more only when there is one. The centroid is the mean of the
blob's pixel positions weighted by ``intensity − (threshold − soft)``: the ``soft``
margin gives the pixels just above threshold a small, non-zero weight, so the
centroid moves continuously with the light instead of in steps as pixels cross the
threshold. Positions are in the lens's convention (integer values at pixel centres).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Blob:
    """A detected target: sub-pixel centroid (x, y), size and brightness."""

    x: float
    y: float
    area: int  # pixels at or above threshold
    radius: float  # half the larger side of the blob's bounding box, px
    peak: int  # brightest grey value


def find_target(
    image: np.ndarray,
    threshold: int,
    *,
    min_area: int = 1,
    window: int = 16,
    soft: float = 8.0,
) -> Blob | None:
    """The brightest blob of a grey ``image`` (uint8, H × W), or None if none reaches ``threshold``.

    ``window`` is the half-size of the first search window around the peak, ``min_area``
    the fewest pixels a blob must have (against single hot pixels on a real camera).
    """
    _, peak, _, (px, py) = cv2.minMaxLoc(image)
    if peak < threshold:
        return None
    h, w = image.shape
    half = max(2, window)
    while True:
        x0, x1 = max(0, px - half), min(w, px + half + 1)
        y0, y1 = max(0, py - half), min(h, py + half + 1)
        sub = image[y0:y1, x0:x1]
        mask = (sub >= threshold).astype(np.uint8)
        _, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        label = labels[py - y0, px - x0]
        bx, by, bw, bh, area = (int(s) for s in stats[label])
        touches = (bx == 0 and x0 > 0) or (by == 0 and y0 > 0) or \
                  (bx + bw == x1 - x0 and x1 < w) or (by + bh == y1 - y0 and y1 < h)
        if not touches or (x0 == 0 and y0 == 0 and x1 == w and y1 == h):
            break
        half *= 2
    if area < min_area:
        return None
    comp = labels[by : by + bh, bx : bx + bw] == label
    weights = np.where(comp, sub[by : by + bh, bx : bx + bw].astype(np.float64) - (threshold - soft), 0.0)
    total = float(weights.sum())
    ys, xs = np.mgrid[y0 + by : y0 + by + bh, x0 + bx : x0 + bx + bw]
    cx = float((weights * xs).sum()) / total
    cy = float((weights * ys).sum()) / total
    return Blob(cx, cy, area, 0.5 * max(bw, bh), int(peak))
