"""Camera files (schema ``jaxvs.camera`` version 1): what ``jaxvs calibrate``
writes and every command's ``--camera`` reads (intrinsics [px], size, OpenCV
distortion, the calibration's report), and OpenCV / ROS files by their
suffix ([`jaxvs.camera_formats`][jaxvs.camera_formats]). Writes are atomic. Gains files
are [`jaxvs.io`][jaxvs.io]'s, mount files [`jaxvs.mount_file`][jaxvs.mount_file]'s."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import __version__
from .files import atomic_write_json, read_schema_json

__all__ = ["CAMERA_SCHEMA", "CAMERA_SCHEMA_VERSION", "PIXEL_CONVENTION", "save_camera", "load_camera", "read_camera_file",
           "camera_fields", "camera_from_fields", "camera_file_fields"]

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
    """A camera's intrinsics, size and distortion as a camera file holds them.

    Args:
        camera: a [`jaxvs.camera.Camera`][jaxvs.camera.Camera].

    Returns:
        {width, height [px], fx, fy, cx, cy [px], dist_coeffs (5,): OpenCV's
            k1, k2, p1, p2, k3, zeros for a pinhole camera}.
    """
    dist = np.zeros(5) if camera.dist_coeffs is None else np.asarray(camera.dist_coeffs, np.float64)
    return {"width": int(camera.width), "height": int(camera.height),
            **{k: float(np.asarray(getattr(camera, k))) for k in ("fx", "fy", "cx", "cy")},
            "dist_coeffs": [float(v) for v in dist]}


def camera_from_fields(data: dict):
    """The camera of a [`camera_fields`][jaxvs.camera_file.camera_fields] dict.

    Args:
        data: a dict with width, height, fx, fy, cx, cy and dist_coeffs
            (all-zero or absent coefficients: the pinhole camera, ``dist_coeffs=None``).

    Returns:
        A [`jaxvs.camera.Camera`][jaxvs.camera.Camera].

    Raises:
        ValueError: a camera the Camera class refuses (its own checks).
    """
    from .camera import Camera

    d = data.get("dist_coeffs")
    dist = None if d is None or not np.any(np.asarray(d, float)) else np.asarray(d, np.float64)
    return Camera(fx=float(data["fx"]), fy=float(data["fy"]), cx=float(data["cx"]), cy=float(data["cy"]),
                  width=int(data["width"]), height=int(data["height"]), dist_coeffs=dist)


def save_camera(path, camera, *, calibration: dict | None = None, notes: str | None = None, format: str | None = None) -> Path:
    """Write a camera file, atomically.

    Schema ``jaxvs.camera`` version 1 by default: ``{"schema": "jaxvs.camera",
    "schema_version": 1, "jaxvs_version": "...", "width": 640, "height": 480,
    "fx": ..., "fy": ..., "cx": ..., "cy": ..., "dist_coeffs": [5],
    "pixel_convention": "...", "calibration": {...}, "notes": "..."}``.
    OpenCV's calibration YAML / XML and a ROS CameraInfo YAML are written by
    [`jaxvs.camera_formats`][jaxvs.camera_formats] (their principal point is ours - 0.5; the
    calibration report and notes are left out).

    Args:
        path: the file to write. Without ``format`` its suffix decides:
            ``.yaml``, ``.yml``, ``.xml`` write OpenCV's, anything else jaxvs' JSON.
        camera: the [`jaxvs.camera.Camera`][jaxvs.camera.Camera].
        calibration: the calibration's report (JSON values), or None.
        notes: free text, or None.
        format: ``"jaxvs"``, ``"opencv"`` or ``"ros"``, or None (by the suffix).

    Returns:
        The path written.

    Raises:
        ValueError: a JSON file named ``.yaml`` / ``.xml``, an unknown format,
            or a negative focal length for OpenCV / ROS.
    """
    from .files import jsonable

    from .camera_formats import FILE_SUFFIXES, write_camera

    if format is None:
        format = "opencv" if Path(path).suffix.lower() in FILE_SUFFIXES else "jaxvs"
    if format != "jaxvs":
        return write_camera(path, camera, format)
    if Path(path).suffix.lower() in FILE_SUFFIXES:
        raise ValueError(f"save_camera: a jaxvs camera file is JSON, got {Path(path).name} (format='opencv' or 'ros' for YAML)")
    payload = {"schema": CAMERA_SCHEMA, "schema_version": CAMERA_SCHEMA_VERSION, "jaxvs_version": __version__,
               **camera_fields(camera), "pixel_convention": PIXEL_CONVENTION}
    if calibration is not None:
        payload["calibration"] = jsonable(calibration)
    if notes is not None:
        payload["notes"] = str(notes)
    return atomic_write_json(path, payload)


def read_camera_file(path) -> dict:
    """Parse and validate a jaxvs camera file.

    A camera that no real sensor has ([`jaxvs.camera.plausibility_problem`][jaxvs.camera.plausibility_problem]:
    a field of view outside 10-170 deg, a focal length in metres, a principal
    point off the image, a distortion that folds the image) is refused.

    Args:
        path: the camera file (JSON).

    Returns:
        The file's JSON dict.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: a missing, unknown or non-finite field, another schema or
            version, or an implausible camera (the message names the file).
    """
    path = Path(path)
    data = read_schema_json(path, "camera file", CAMERA_SCHEMA)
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


def camera_file_fields(path) -> dict:
    """A camera file's intrinsics, size and distortion as a dict (what configs hash).

    Args:
        path: a jaxvs camera file (its own fields as stored), or an OpenCV /
            ROS file (converted, [`camera_fields`][jaxvs.camera_file.camera_fields]).

    Returns:
        The fields dict.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: as [`load_camera`][jaxvs.camera_file.load_camera].
    """
    from .camera_formats import FILE_SUFFIXES

    if Path(path).suffix.lower() in FILE_SUFFIXES:
        return camera_fields(load_camera(path))
    return read_camera_file(path)


def load_camera(path):
    """A camera from a camera file.

    Args:
        path: a jaxvs camera file ([`save_camera`][jaxvs.camera_file.save_camera]), or
            OpenCV's calibration YAML / XML or a ROS CameraInfo YAML (by the
            suffix ``.yaml``, ``.yml``, ``.xml``: [`jaxvs.camera_formats`][jaxvs.camera_formats]).

    Returns:
        A [`jaxvs.camera.Camera`][jaxvs.camera.Camera]; all-zero distortion
            coefficients load as the pinhole camera (``dist_coeffs=None``: the same
            program and numbers as the built-in cameras).

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: an invalid or implausible camera file (the message names it).
    """
    from .camera_formats import FILE_SUFFIXES, read_camera

    if Path(path).suffix.lower() in FILE_SUFFIXES:
        return read_camera(path)
    return camera_from_fields(read_camera_file(path))
