"""Files a robot program or a user keeps, in versioned JSON: gains files
([`save_gains`][jaxvs.gains_file.save_gains] / [`load_gains`][jaxvs.gains_file.load_gains], defined in
[`jaxvs.gains_file`][jaxvs.gains_file]), camera files (intrinsics and lens distortion,
[`save_camera`][jaxvs.io.save_camera] / [`load_camera`][jaxvs.io.load_camera], written by ``jaxvs calibrate``)
and camera mount files ([`save_mount`][jaxvs.io.save_mount] / [`load_mount`][jaxvs.io.load_mount], ``jaxvs calibrate --hand-eye``).

Writes are atomic (temp file + rename): an interrupted write leaves the
previous file intact.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import __version__
from .files import atomic_write_json, read_json
from .gains_file import (MAX_GAIN, SCHEMA, SCHEMA_VERSION, UNITS, gains_controller, load_gains, read_gains_file, save_gains,
                         tuned_robot)

__all__ = ["SCHEMA", "SCHEMA_VERSION", "save_gains", "load_gains", "read_gains_file", "gains_controller", "UNITS", "tuned_robot",
           "MAX_GAIN", "CAMERA_SCHEMA", "CAMERA_SCHEMA_VERSION", "save_camera", "load_camera", "read_camera_file",
           "MOUNT_SCHEMA", "save_mount", "load_mount", "read_mount_file"]

# -- camera files ---------------------------------------------------------
CAMERA_SCHEMA = "jaxvs.camera"
CAMERA_SCHEMA_VERSION = 1
_CAMERA_REQUIRED = {"schema", "schema_version", "jaxvs_version", "width", "height", "fx", "fy", "cx", "cy", "dist_coeffs",
                    "pixel_convention"}
_CAMERA_OPTIONAL = {"calibration", "notes"}
#: The pixel coordinates a camera file is in (``jaxvs.camera``): continuous,
#: OpenCV's index coordinates + 0.5.
PIXEL_CONVENTION = "continuous: pixel column i covers [i, i + 1) (OpenCV index coordinates + 0.5)"


def _camera_fail(path, message):
    raise ValueError(f"invalid camera file {path}: {message}")


def camera_fields(camera) -> dict:
    """A camera's intrinsics, size and distortion as a camera file holds them
    (width, height, fx, fy, cx, cy [px], dist_coeffs (5,): zeros for a pinhole camera)."""
    dist = np.zeros(5) if camera.dist_coeffs is None else np.asarray(camera.dist_coeffs, np.float64)
    return {"width": int(camera.width), "height": int(camera.height),
            **{k: float(np.asarray(getattr(camera, k))) for k in ("fx", "fy", "cx", "cy")},
            "dist_coeffs": [float(v) for v in dist]}


def camera_from_fields(data: dict):
    """The [`jaxvs.camera.Camera`][jaxvs.camera.Camera] of [`camera_fields`][jaxvs.io.camera_fields]' dict (all-zero
    distortion coefficients: the pinhole camera, ``dist_coeffs=None``)."""
    from .camera import Camera

    d = data.get("dist_coeffs")
    dist = None if d is None or not np.any(np.asarray(d, float)) else np.asarray(d, np.float64)
    return Camera(fx=float(data["fx"]), fy=float(data["fy"]), cx=float(data["cx"]), cy=float(data["cy"]),
                  width=int(data["width"]), height=int(data["height"]), dist_coeffs=dist)


def save_camera(path, camera, *, calibration: dict | None = None, notes: str | None = None) -> Path:
    """Write a camera file (schema ``jaxvs.camera`` version 1, atomic):
    intrinsics [px], size [px], OpenCV distortion (k1, k2, p1, p2, k3; zeros
    for a pinhole camera) and, optionally, the calibration's report.

    ``{"schema": "jaxvs.camera", "schema_version": 1, "jaxvs_version": "...",
    "width": 640, "height": 480, "fx": ..., "fy": ..., "cx": ..., "cy": ...,
    "dist_coeffs": [5], "pixel_convention": "...", "calibration": {...}, "notes": "..."}``"""
    from .files import jsonable

    payload = {"schema": CAMERA_SCHEMA, "schema_version": CAMERA_SCHEMA_VERSION, "jaxvs_version": __version__,
               **camera_fields(camera), "pixel_convention": PIXEL_CONVENTION}
    if calibration is not None:
        payload["calibration"] = jsonable(calibration)
    if notes is not None:
        payload["notes"] = str(notes)
    return atomic_write_json(path, payload)


def read_camera_file(path) -> dict:
    """Parse and validate a camera file; returns the JSON dict. A camera
    that no real sensor has ([`jaxvs.camera.plausibility_problem`][jaxvs.camera.plausibility_problem]: a
    field of view outside 10-170 deg, a focal length in metres, a principal
    point off the image, a distortion that folds the image) is refused."""
    path = Path(path)
    data = read_json(path, "camera file")
    if not isinstance(data, dict):
        _camera_fail(path, "top level must be an object")
    if data.get("schema") != CAMERA_SCHEMA:
        _camera_fail(path, f"schema must be {CAMERA_SCHEMA!r}, got {data.get('schema')!r}")
    unknown = set(data) - _CAMERA_REQUIRED - _CAMERA_OPTIONAL
    if unknown:
        _camera_fail(path, f"unknown keys {sorted(unknown)}")
    missing = _CAMERA_REQUIRED - set(data)
    if missing:
        _camera_fail(path, f"missing keys {sorted(missing)}")
    if type(data["schema_version"]) is not int or data["schema_version"] != CAMERA_SCHEMA_VERSION:
        _camera_fail(path, f"schema_version {data['schema_version']!r} is not supported (this jaxvs reads {CAMERA_SCHEMA_VERSION})")
    for k in ("width", "height"):
        v = data[k]
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 16384:
            _camera_fail(path, f"{k} must be an integer in 1..16384, got {v!r}")
    for k in ("fx", "fy", "cx", "cy"):
        v = data[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            _camera_fail(path, f"{k} must be a finite number, got {v!r}")
    for k in ("fx", "fy"):
        if data[k] == 0:
            _camera_fail(path, f"{k} must be non-zero")
    d = data["dist_coeffs"]
    if not (isinstance(d, list) and len(d) == 5 and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in d)):
        _camera_fail(path, f"dist_coeffs must be 5 finite numbers (k1, k2, p1, p2, k3), got {d!r}")
    if data["pixel_convention"] != PIXEL_CONVENTION:
        _camera_fail(path, f"pixel_convention must be {PIXEL_CONVENTION!r}")
    from .camera import Camera, plausibility_problem

    problem = plausibility_problem(Camera(fx=float(data["fx"]), fy=float(data["fy"]), cx=float(data["cx"]),
                                          cy=float(data["cy"]), width=data["width"], height=data["height"],
                                          dist_coeffs=np.asarray(d, np.float64) if any(d) else None))
    if problem:
        _camera_fail(path, f"implausible camera: {problem}")
    return data


def load_camera(path):
    """A [`jaxvs.camera.Camera`][jaxvs.camera.Camera] from a camera file ([`save_camera`][jaxvs.io.save_camera]).
    All-zero distortion coefficients load as the pinhole camera
    (``dist_coeffs=None``: the same program and numbers as the built-in cameras)."""
    return camera_from_fields(read_camera_file(path))


# -- camera mount files (jaxvs calibrate --hand-eye) ------------------------
MOUNT_SCHEMA = "jaxvs.mount"
MOUNT_SCHEMA_VERSION = 1
_MOUNT_REQUIRED = {"schema", "schema_version", "jaxvs_version", "flange_camera"}
_MOUNT_OPTIONAL = {"robot_name", "mount_error", "calibration", "notes"}
#: Largest camera offset from the flange [m] a mount file may hold.
MAX_MOUNT_OFFSET = 1.0


def save_mount(path, flange_camera, *, robot_name: str | None = None, mount_error=None, calibration: dict | None = None,
               notes: str | None = None) -> Path:
    """Write a camera-mount file (schema ``jaxvs.mount`` version 1, atomic):
    ``flange_camera`` (4, 4), the camera's pose in the flange frame [m];
    optionally the robot it was measured on, the ``mount_error`` (6,)
    against that robot's nominal mount and the calibration's report."""
    from .files import jsonable

    T = np.asarray(flange_camera, np.float64)
    problem = _mount_problem(T)
    if problem:
        raise ValueError(f"save_mount: {problem}")
    payload = {"schema": MOUNT_SCHEMA, "schema_version": MOUNT_SCHEMA_VERSION, "jaxvs_version": __version__,
               "flange_camera": T.tolist()}
    for key, value in (("robot_name", robot_name), ("mount_error", None if mount_error is None else
                                                    [float(v) for v in np.asarray(mount_error)]),
                       ("calibration", None if calibration is None else jsonable(calibration)), ("notes", notes)):
        if value is not None:
            payload[key] = value
    return atomic_write_json(path, payload)


def _mount_problem(T) -> str | None:
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return f"flange_camera must be a finite 4x4 transform, got shape {T.shape}"
    R = T[:3, :3]
    if not (np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0 and np.allclose(T[3], [0, 0, 0, 1])):
        return "flange_camera must be a rigid transform (orthonormal rotation, last row 0 0 0 1)"
    if np.linalg.norm(T[:3, 3]) > MAX_MOUNT_OFFSET:
        return f"flange_camera puts the camera {np.linalg.norm(T[:3, 3]):.3g} m from the flange (at most {MAX_MOUNT_OFFSET:g})"
    return None


def read_mount_file(path) -> dict:
    """Parse and validate a camera-mount file; returns the JSON dict."""
    path = Path(path)
    data = read_json(path, "mount file")
    fail = lambda m: (_ for _ in ()).throw(ValueError(f"invalid mount file {path}: {m}"))  # noqa: E731
    if not isinstance(data, dict) or data.get("schema") != MOUNT_SCHEMA:
        fail(f"schema must be {MOUNT_SCHEMA!r}")
    unknown, missing = set(data) - _MOUNT_REQUIRED - _MOUNT_OPTIONAL, _MOUNT_REQUIRED - set(data)
    if unknown or missing:
        fail(f"unknown keys {sorted(unknown)}" if unknown else f"missing keys {sorted(missing)}")
    if type(data["schema_version"]) is not int or data["schema_version"] != MOUNT_SCHEMA_VERSION:
        fail(f"schema_version {data['schema_version']!r} is not supported (this jaxvs reads {MOUNT_SCHEMA_VERSION})")
    try:
        T = np.asarray(data["flange_camera"], np.float64)
    except (TypeError, ValueError):
        fail("flange_camera must be 4 rows of 4 numbers")
    problem = _mount_problem(T)
    if problem:
        fail(problem)
    return data


def load_mount(path) -> np.ndarray:
    """The camera's pose in the flange frame (4, 4) [m] from a mount file
    (``Robot(..., flange_camera=...)`` takes it)."""
    return np.asarray(read_mount_file(path)["flange_camera"], np.float64)
