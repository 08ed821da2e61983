"""Camera calibration from images of a board (checkerboard or ChArUco),
through OpenCV (``cv2.findChessboardCorners`` + ``cornerSubPix`` or
``cv2.aruco.CharucoDetector``, then ``cv2.calibrateCamera``).

The result is a [`jaxvs.camera.Camera`][jaxvs.camera.Camera] in jaxvs' conventions: pixels
are continuous (OpenCV's principal point + 0.5), the focal lengths are
OpenCV's (positive: the recorded, upright image), the distortion is
OpenCV's five coefficients (k1, k2, p1, p2, k3). ``jaxvs calibrate`` writes
it as a camera file (``jaxvs.camera_file.save_camera``) that ``simulate``,
``evaluate``, ``tune`` and ``servo`` take with ``--camera``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from .._validate import check_int

__all__ = ["Calibration", "calibrate_camera", "read_images", "IMAGE_SUFFIXES", "MIN_VIEWS", "MAX_FOCAL_STD",
           "MAX_PRINCIPAL_STD", "MAX_CORNER_STD_PX", "MIN_TILT_SPREAD_DEG", "MIN_COVERAGE", "STD_NAMES", "DUPLICATE_VIEW_PX"]

#: Image files ``jaxvs calibrate --images DIR`` reads.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
#: Fewest views with the board found: five intrinsics and five distortion
#: coefficients need several board orientations (OpenCV's guides ask for 10-20).
MIN_VIEWS = 6
# When the views cannot determine the camera (``Calibration.problem``): the
# standard deviations are OpenCV's (``calibrateCameraExtended``), from the
# fit's Jacobian and residual. Measured on rendered checkerboard views
# (tests/test_real_camera.py, checkerboard 9x6 unless said): 13 good views
# give a focal std of 0.17 %, a principal point std of 0.3-0.4 px and at most
# 0.6 px at the corners from any distortion coefficient (ChArUco views of
# the same lens: 0.3-0.4 %, 1.3 px and 2-5 px, k1-k3 being correlated); 8
# copies of one view a focal std of 6.9 % and a principal point std of 20 px;
# central-only views (the board far and in the middle) 15 px (k1), 335 px
# (k2) and 2,300 px (k3) at the corners.
#: Largest standard deviation of fx or fy, relative to the value.
MAX_FOCAL_STD = 0.01
#: Largest standard deviation of cx or cy, relative to the image's width or height.
MAX_PRINCIPAL_STD = 0.02
#: Largest standard deviation [px] of the distortion's displacement at the
#: image corners from one coefficient (k1 r^3, k2 r^5, k3 r^7, p 3 r^2, times f).
MAX_CORNER_STD_PX = 10.0
#: Smallest spread [deg] of the board's normal over the views: parallel
#: views leave the focal length undetermined (fronto-parallel views gave
#: fx 293 for a true 380 with an OpenCV std of 0.05 px: the std alone cannot tell).
MIN_TILT_SPREAD_DEG = 10.0
#: Below this fraction of the image covered by the board corners (their
#: convex hull) the calibration is kept but warned about: the distortion
#: beyond the covered part is extrapolated.
MIN_COVERAGE = 0.3
#: The intrinsics OpenCV reports standard deviations for, in its order.
STD_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


@dataclasses.dataclass(frozen=True)
class Calibration:
    """camera: the calibrated [`jaxvs.camera.Camera`][jaxvs.camera.Camera]; rms_px: OpenCV's
    RMS reprojection error [px]; per_view_rms_px; views (names of the images
    used) and rejected (those where the board was not found, or whose fit was an
    outlier); board (its spec)."""

    camera: object
    rms_px: float
    per_view_rms_px: list
    views: list
    rejected: list
    board: str
    std: dict = dataclasses.field(default_factory=dict)
    coverage: float = float("nan")
    tilt_deg: tuple = (float("nan"), float("nan"))
    tilt_spread_deg: float = float("nan")
    fixed: tuple = ()

    def corner_std_px(self) -> dict:
        """Per distortion coefficient: the std [px] of its displacement at the image corners."""
        c = self.camera
        f = 0.5 * (abs(float(c.fx)) + abs(float(c.fy)))
        r = float(np.hypot(max(float(c.cx), c.width - float(c.cx)) / abs(float(c.fx)),
                           max(float(c.cy), c.height - float(c.cy)) / abs(float(c.fy))))
        power = {"k1": r**3, "k2": r**5, "k3": r**7, "p1": 3 * r**2, "p2": 3 * r**2}
        return {k: self.std[k] * p * f for k, p in power.items() if k in self.std}

    def problem(self) -> str | None:
        """Why these views cannot determine the camera (bounds above), or None."""
        from ..camera import plausibility_problem

        c, sd = self.camera, self.std
        if not self.tilt_spread_deg >= MIN_TILT_SPREAD_DEG:
            return (f"the board's orientation spans {self.tilt_spread_deg:.3g} deg over the views (at least "
                    f"{MIN_TILT_SPREAD_DEG:g}): tilt it, parallel views leave the focal length undetermined")
        for k in ("fx", "fy"):
            rel = sd.get(k, 0.0) / abs(float(getattr(c, k)))
            if not rel <= MAX_FOCAL_STD:
                return f"{k} = {float(getattr(c, k)):.1f} px has a std of {100 * rel:.2g} % (at most {100 * MAX_FOCAL_STD:g} %)"
        for k, size in (("cx", c.width), ("cy", c.height)):
            if not sd.get(k, 0.0) <= MAX_PRINCIPAL_STD * size:
                return f"{k} has a std of {sd[k]:.3g} px (at most {MAX_PRINCIPAL_STD * size:.3g} px, {100 * MAX_PRINCIPAL_STD:g} % of the image)"
        for k, px in self.corner_std_px().items():
            if not px <= MAX_CORNER_STD_PX:
                return (f"{k} = {float(c.dist_coeffs[STD_NAMES.index(k) - 4]):.4g} moves the image corners by {px:.3g} px (std; at most "
                        f"{MAX_CORNER_STD_PX:g} px)" + ("; try --fix-k3" if k == "k3" and "k3" not in self.fixed else ""))
        implausible = plausibility_problem(c)
        if implausible:
            hint = "" if "k3" in self.fixed or "dist_coeffs" not in implausible else (
                f" (the board's corners cover {100 * self.coverage:.0f} % of the image: add views near its corners, or --fix-k3)")
            return f"the result is no real camera: {implausible}{hint}"
        return None

    def warnings(self) -> list:
        """Things to know that do not void the calibration."""
        out = []
        if self.coverage < MIN_COVERAGE:
            out.append(f"the board's corners cover {100 * self.coverage:.0f} % of the image (below {100 * MIN_COVERAGE:g} %): "
                       f"the distortion beyond them is extrapolated; add views near the edges")
        return out

    def report(self) -> dict:
        """What the camera file records under ``calibration``."""
        return {"board": self.board, "rms_px": self.rms_px, "views": len(self.views), "rejected": list(self.rejected),
                "per_view_rms_px": list(self.per_view_rms_px), "view_names": list(self.views),
                "method": "cv2.calibrateCameraExtended", "std": dict(self.std), "corner_std_px": self.corner_std_px(),
                "coverage": self.coverage, "tilt_deg": list(self.tilt_deg), "tilt_spread_deg": self.tilt_spread_deg,
                "fixed": list(self.fixed), "warnings": self.warnings()}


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


#: Two views whose board corners all agree within this [px] are one view.
DUPLICATE_VIEW_PX = 0.5


def calibrate_camera(images, board, *, min_views: int = MIN_VIEWS, names=None, fix_k3: bool = False,
                     fix_tangential: bool = False, check: bool = True) -> Calibration:
    """Calibrate from ``images`` (a sequence of (H, W) or (H, W, 3) uint8
    arrays, all the same size) of ``board`` ([`Checkerboard`][jaxvs.vision.targets.Checkerboard] or
    [`CharucoBoard`][jaxvs.vision.targets.CharucoBoard]). Raises ValueError when the images differ in size,
    the board is found in fewer than ``min_views`` of them or, with
    ``check``, when the views cannot determine the camera
    ([`Calibration.problem`][jaxvs.vision.camera_calibration.Calibration.problem]: standard deviations above the module's
    bounds, parallel views, an implausible result). ``fix_k3``,
    ``fix_tangential``: hold k3, or p1 and p2, at zero (OpenCV's
    ``CALIB_FIX_K3``, ``CALIB_ZERO_TANGENT_DIST``)."""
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
    # A view whose corners all lie within DUPLICATE_VIEW_PX of an earlier one's
    # is that view again (a copied file): it adds no information, and counted
    # twice it would halve the reported deviations.
    distinct, copies = [], []
    for i, pts in enumerate(img_pts):
        same = next((j for j in distinct if img_pts[j].shape == pts.shape
                     and float(np.max(np.abs(img_pts[j] - pts))) <= DUPLICATE_VIEW_PX), None)
        (copies if same is not None else distinct).append(i)
    if copies:
        rejected += [f"{used[i]} (the same view as another)" for i in copies]
        obj_pts, img_pts, used = [obj_pts[i] for i in distinct], [img_pts[i] for i in distinct], [used[i] for i in distinct]
    if len(used) < min_views:
        raise ValueError(f"images: the board ({board.spec()}) was found in {len(used)} distinct views of {len(images)} "
                         f"images; calibration needs at least {min_views} views "
                         f"(not used: {', '.join(rejected[:10]) or 'none'})")
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    flags = (cv2.CALIB_FIX_K3 if fix_k3 else 0) | (cv2.CALIB_ZERO_TANGENT_DIST if fix_tangential else 0)
    fixed = (("k3",) if fix_k3 else ()) + (("p1", "p2") if fix_tangential else ())

    def solve(obj, img):
        rms, K, dist, rvecs, tvecs, std, _, _ = cv2.calibrateCameraExtended(obj, img, (W, H), None, None, flags=flags,
                                                                            criteria=criteria)
        per_view = []
        for o, i, r, t in zip(obj, img, rvecs, tvecs):
            proj, _ = cv2.projectPoints(o, r, t, K, dist)
            per_view.append(float(np.sqrt(np.mean(np.sum((proj - i) ** 2, -1)))))
        solve.std = {k: float(v) for k, v in zip(STD_NAMES, np.asarray(std, np.float64).reshape(-1)) if k not in fixed}
        solve.normals = np.stack([cv2.Rodrigues(r)[0][:, 2] for r in rvecs])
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
    normals = solve.normals  # the board's normal in the camera frame, per view
    tilt = np.degrees(np.arccos(np.clip(np.abs(normals[:, 2]), 0.0, 1.0)))
    spread = np.degrees(np.arccos(np.clip(np.abs(normals @ normals.T), 0.0, 1.0))).max()
    corners = np.concatenate([p.reshape(-1, 2) for p in img_pts]).astype(np.float32)
    coverage = float(cv2.contourArea(cv2.convexHull(corners)) / (W * H))
    result = Calibration(camera=camera, rms_px=float(rms), per_view_rms_px=per_view, views=used, rejected=rejected,
                         board=board.spec(), std=solve.std, coverage=coverage, tilt_deg=(float(tilt.min()), float(tilt.max())),
                         tilt_spread_deg=float(spread), fixed=fixed)
    problem = result.problem() if check else None
    if problem:
        raise ValueError(f"images: these {len(used)} views cannot determine the camera: {problem}")
    return result
