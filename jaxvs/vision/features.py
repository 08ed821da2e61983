"""Marker feature extraction with OpenCV: colour segmentation, sub-pixel
centroids, marker identity from colour, a visible mask.

Each marker disc has its own saturated colour (``jaxvs.robot.mjcf.MARKER_COLORS``),
so a single image identifies every marker (no tracking, no ordering
heuristic). For a colour with channels ``on`` (value 1) and ``off`` (value 0)
the per-pixel score ``min(on) - max(off)`` is the disc's coverage of the pixel
times 255 where the disc blends with the dark plate (anti-aliasing, blur)
and ~0 for grey, white or other-coloured pixels. A marker is:

* found: one connected blob of score > `DEFAULT_THRESHOLD` with at least
  ``min_area`` pixels, not touching the image border; its centroid is the
  score-weighted mean over the blob's neighbourhood (sub-pixel);
* missing (``visible`` False, pixel NaN): no such blob, a blob cut by the image
  border (its centroid would be biased), or
* ambiguous (``visible`` False, ``ambiguous`` True): a second blob of the same
  colour at least ``ambiguity_ratio`` times the largest one.

A missing marker never gets a guessed pixel.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._validate import check_int, check_positive
from ..robot.mjcf import MARKER_COLORS
from .render import image_to_model_pixels

__all__ = ["Detection", "detect_markers", "DEFAULT_THRESHOLD", "DEFAULT_MIN_AREA"]

#: Blob threshold on the colour score [DN of 255]: half coverage.
DEFAULT_THRESHOLD = 128.0
#: Smallest blob [px] taken as a marker (a 6 mm disc at 1 m is ~9 px at 640 x 480).
DEFAULT_MIN_AREA = 4
#: Scores below this floor [DN] are left out of the centroid (sensor noise on the plate).
_WEIGHT_FLOOR = 20.0


@dataclasses.dataclass(frozen=True)
class Detection:
    """Detected markers in one image (n markers, marker order).

    pixels (n, 2): the jaxvs camera's pixel coordinates (NaN where not visible);
    pixels_image (n, 2): the same in continuous rendered-image coordinates;
    visible (n,) bool; ambiguous (n,) bool; area (n,) blob size [px] (0 if none)."""

    pixels: np.ndarray
    pixels_image: np.ndarray
    visible: np.ndarray
    ambiguous: np.ndarray
    area: np.ndarray

    @property
    def n_visible(self) -> int:
        return int(np.sum(self.visible))


def _scores(image: np.ndarray, color) -> np.ndarray:
    rgb = image.astype(np.float32)
    on = [rgb[..., c] for c in range(3) if color[c] > 0.5]
    off = [rgb[..., c] for c in range(3) if color[c] <= 0.5]
    score = np.minimum.reduce(on) if len(on) > 1 else on[0]
    if off:
        score = score - (np.maximum.reduce(off) if len(off) > 1 else off[0])
    return np.clip(score, 0.0, None)


def detect_markers(image, n_markers: int, camera, *, threshold: float = DEFAULT_THRESHOLD,
                   min_area: int = DEFAULT_MIN_AREA, ambiguity_ratio: float = 0.25) -> Detection:
    """Find the ``n_markers`` colour-coded marker discs in an RGB image.

    image: (H, W, 3) uint8 RGB (the renderer's upright image, H x W = the
    camera's size); camera: the jaxvs camera the pixels are reported in.
    Returns a [`Detection`][jaxvs.vision.features.Detection] (sub-pixel centroids, visible mask)."""
    import cv2

    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image must be an (H, W, 3) uint8 RGB array, got shape {image.shape} dtype {image.dtype}")
    if image.shape[:2] != (camera.height, camera.width):
        raise ValueError(f"image is {image.shape[1]}x{image.shape[0]} but the camera is {camera.width}x{camera.height}")
    check_int("n_markers", n_markers, minimum=1)
    if n_markers > len(MARKER_COLORS):
        raise ValueError(f"n_markers must be <= {len(MARKER_COLORS)} (one colour each), got {n_markers}")
    check_positive("threshold", threshold)
    check_int("min_area", min_area, minimum=1)
    check_positive("ambiguity_ratio", ambiguity_ratio)
    H, W = image.shape[:2]
    pix = np.full((n_markers, 2), np.nan)
    visible = np.zeros(n_markers, bool)
    ambiguous = np.zeros(n_markers, bool)
    area = np.zeros(n_markers)
    for k in range(n_markers):
        score = _scores(image, MARKER_COLORS[k])
        binary = (score > threshold).astype(np.uint8)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
        if count <= 1:
            continue
        areas = stats[1:, cv2.CC_STAT_AREA]
        order = np.argsort(areas)[::-1]
        best = int(order[0]) + 1
        area[k] = float(areas[order[0]])
        if area[k] < min_area:
            continue
        if len(order) > 1 and areas[order[1]] >= max(min_area, ambiguity_ratio * areas[order[0]]):
            ambiguous[k] = True
            continue
        x, y, w, h = (int(stats[best, c]) for c in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT))
        if x == 0 or y == 0 or x + w == W or y + h == H:
            continue  # cut by the border: the centroid would be biased
        # Weighted centroid over the blob grown by 2 px (its anti-aliased rim),
        # excluding any other blob of the same colour.
        x0, y0, x1, y1 = max(x - 2, 0), max(y - 2, 0), min(x + w + 2, W), min(y + h + 2, H)
        lab = labels[y0:y1, x0:x1]
        near = cv2.dilate((lab == best).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        near &= (lab == 0) | (lab == best)
        weight = np.where(near, np.clip(score[y0:y1, x0:x1] - _WEIGHT_FLOOR, 0.0, None), 0.0)
        total = weight.sum()
        if not total > 0:
            continue
        rows, cols = np.mgrid[y0:y1, x0:x1]
        # +0.5: index coordinates -> continuous (pixel i covers [i, i + 1)).
        pix[k] = ((weight * cols).sum() / total + 0.5, (weight * rows).sum() / total + 0.5)
        visible[k] = True
    model = image_to_model_pixels(camera, pix)
    return Detection(pixels=model, pixels_image=pix, visible=visible, ambiguous=ambiguous, area=area)
