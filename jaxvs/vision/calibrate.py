"""Camera calibration from images of a board (checkerboard or ChArUco),
through OpenCV (``cv2.findChessboardCorners`` + ``cornerSubPix`` or
``cv2.aruco.CharucoDetector``, then ``cv2.calibrateCamera``).

The result is a :class:`jaxvs.camera.Camera` in jaxvs' conventions: pixels
are continuous (OpenCV's principal point + 0.5), the focal lengths are
OpenCV's (positive: the recorded, upright image), the distortion is
OpenCV's five coefficients (k1, k2, p1, p2, k3). ``jaxvs calibrate`` writes
it as a camera file (``jaxvs.io.save_camera``) that ``simulate``,
``evaluate``, ``tune`` and ``servo`` take with ``--camera``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from .._validate import check_int

__all__ = ["Calibration", "calibrate_camera", "read_images", "IMAGE_SUFFIXES", "MIN_VIEWS"]

#: Image files ``jaxvs calibrate --images DIR`` reads.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
#: Fewest views with the board found: five intrinsics and five distortion
#: coefficients need several board orientations (OpenCV's guides ask for 10-20).
MIN_VIEWS = 6


@dataclasses.dataclass(frozen=True)
class Calibration:
    """camera: the calibrated :class:`jaxvs.camera.Camera`; rms_px: OpenCV's
    RMS reprojection error [px]; per_view_rms_px; views (names of the images
    used) and rejected (those where the board was not found, or whose fit was an
    outlier); board (its spec)."""

    camera: object
    rms_px: float
    per_view_rms_px: list
    views: list
    rejected: list
    board: str

    def report(self) -> dict:
        """What the camera file records under ``calibration``."""
        return {"board": self.board, "rms_px": self.rms_px, "views": len(self.views), "rejected": list(self.rejected),
                "per_view_rms_px": list(self.per_view_rms_px), "view_names": list(self.views), "method": "cv2.calibrateCamera"}


def read_images(folder) -> list[tuple[str, np.ndarray]]:
    """(name, gray uint8 image) for every image file of ``folder``, sorted by name."""
    import cv2

    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"--images: {folder} is not a folder")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise ValueError(f"--images: no image files ({', '.join(IMAGE_SUFFIXES)}) in {folder}")
    out = []
    for p in files:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise ValueError(f"--images: cannot read {p} as an image")
        out.append((p.name, img))
    return out


def calibrate_camera(images, board, *, min_views: int = MIN_VIEWS, names=None) -> Calibration:
    """Calibrate from ``images`` (a sequence of (H, W) or (H, W, 3) uint8
    arrays, all the same size) of ``board`` (:class:`Checkerboard` or
    :class:`CharucoBoard`). Raises ValueError when the images differ in size
    or the board is found in fewer than ``min_views`` of them."""
    import cv2

    from ..camera import Camera

    check_int("min_views", min_views, minimum=3)
    images = list(images)
    names = [f"image {i}" for i in range(len(images))] if names is None else list(names)
    if not images:
        raise ValueError("images: none given")
    sizes = {np.asarray(im).shape[:2] for im in images}
    if len(sizes) != 1:
        raise ValueError(f"images: all images must have the same size, got {sorted((w, h) for h, w in sizes)} (W, H)")
    H, W = sizes.pop()
    obj_pts, img_pts, used, rejected = [], [], [], []
    for name, image in zip(names, images):
        found = board.detect(image)
        if found is None:
            rejected.append(name)
            continue
        img_pts.append(found[0].astype(np.float32).reshape(-1, 1, 2))
        obj_pts.append(found[1].astype(np.float32).reshape(-1, 1, 3))
        used.append(name)
    if len(used) < min_views:
        raise ValueError(f"images: the board ({board.spec()}) was found in {len(used)} of {len(images)} images; "
                         f"calibration needs at least {min_views} views (not found in: {', '.join(rejected[:10]) or 'none'})")
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)

    def solve(obj, img):
        rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, (W, H), None, None, criteria=criteria)
        per_view = []
        for o, i, r, t in zip(obj, img, rvecs, tvecs):
            proj, _ = cv2.projectPoints(o, r, t, K, dist)
            per_view.append(float(np.sqrt(np.mean(np.sum((proj - i) ** 2, -1)))))
        return rms, K, dist, np.asarray(per_view)

    rms, K, dist, per_view = solve(obj_pts, img_pts)
    # A view whose corners were mis-assigned (a ChArUco corner interpolated
    # from the wrong markers) fits far worse than the rest: drop such views
    # (RMS above 1 px and 3x the median) once and solve again.
    bad = (per_view > 1.0) & (per_view > 3.0 * np.median(per_view))
    if bad.any() and (~bad).sum() >= min_views:
        rejected += [f"{n} (reprojection RMS {e:.2f} px)" for n, e, b in zip(used, per_view, bad) if b]
        keep = np.flatnonzero(~bad)
        obj_pts, img_pts, used = [obj_pts[i] for i in keep], [img_pts[i] for i in keep], [used[i] for i in keep]
        rms, K, dist, per_view = solve(obj_pts, img_pts)
    per_view = per_view.tolist()
    d = np.asarray(dist, np.float64).reshape(-1)[:5]
    camera = Camera(fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]) + 0.5, cy=float(K[1, 2]) + 0.5,
                    width=int(W), height=int(H), dist_coeffs=d)
    return Calibration(camera=camera, rms_px=float(rms), per_view_rms_px=per_view, views=used, rejected=rejected,
                       board=board.spec())
