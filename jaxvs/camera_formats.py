"""Camera files of the field: OpenCV's calibration YAML / XML
(``cv2.FileStorage``: ``camera_matrix``, ``distortion_coefficients``,
``image_width``, ``image_height``, as OpenCV's calibration sample writes
them) and ROS ``sensor_msgs/CameraInfo`` YAML (``camera_calibration``'s
``ost.yaml``: the same names, matrices as ``rows`` / ``cols`` / ``data``).

[`jaxvs.camera_file.load_camera`][jaxvs.camera_file.load_camera] reads them by suffix
(``.yaml``, ``.yml``, ``.xml``) and [`jaxvs.camera_file.save_camera`][jaxvs.camera_file.save_camera]
writes them (``format="opencv"`` or ``"ros"``). Two conventions differ
from jaxvs' own camera file:

- **The principal point.** OpenCV and ROS give pixel *indices* (the first
  pixel's centre is 0); jaxvs' pixels are continuous (the first pixel
  covers [0, 1)), so ``cx = cx_opencv + 0.5`` on reading and ``- 0.5`` on
  writing, as ``jaxvs calibrate`` does.
- **The focal lengths' sign.** OpenCV's and ROS's are positive (the image
  as recorded). The paper's camera has ``fx = fy = -375 px`` (eq. 2's sign:
  the image turned by 180°); writing it to either format is refused in one
  line rather than converted, since a robot program that reads the file
  would see a different image than the one jaxvs modelled.

Only the five-coefficient OpenCV / ROS ``plumb_bob`` distortion (k1, k2,
p1, p2, k3) is read; other models are refused.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["FORMATS", "FILE_SUFFIXES", "read_camera", "write_camera"]

#: The formats `write_camera` writes (``jaxvs.camera_file.save_camera(format=)``; "jaxvs" is the JSON camera file).
FORMATS = ("jaxvs", "opencv", "ros")
#: The suffixes `jaxvs.camera_file.load_camera` reads with `read_camera` (OpenCV's cv2.FileStorage).
FILE_SUFFIXES = (".yaml", ".yml", ".xml")


def _fail(path, message):
    raise ValueError(f"invalid camera file {path}: {message}")


def _matrix(fs, name, path):
    """A node as a float64 array: an OpenCV matrix (``!!opencv-matrix``) or a
    ROS matrix (``rows``, ``cols``, ``data``); None if absent."""
    node = fs.getNode(name)
    if node.empty():
        return None
    if node.isMap() and not node.getNode("data").empty():  # ROS's {rows, cols, data}
        rows, cols, data = (node.getNode(k) for k in ("rows", "cols", "data"))
        values = np.array([data.at(i).real() for i in range(data.size())], np.float64)
        r, c = int(rows.real()), int(cols.real())
        if r * c != values.size:
            _fail(path, f"{name} has {values.size} values for {r}x{c}")
        return values.reshape(r, c)
    mat = node.mat()
    if mat is None:
        _fail(path, f"{name} is not a matrix")
    return np.asarray(mat, np.float64)


def read_camera(path):
    """The [`jaxvs.camera.Camera`][jaxvs.camera.Camera] of an OpenCV or ROS camera
    file (the module docstring's conventions), checked for plausibility
    (`jaxvs.camera.plausibility_problem`). ValueError naming the file and
    the field on anything else."""
    import cv2

    from .camera import Camera, plausibility_problem

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"camera file not found: {path}")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # a parse error comes as either, by OpenCV build
        _fail(path, f"OpenCV cannot parse it as YAML or XML ({' '.join(str(exc).split())[-200:]})")
    try:
        if not fs.isOpened():
            _fail(path, "OpenCV cannot open it as YAML or XML")
        K = _matrix(fs, "camera_matrix", path)
        if K is None:
            K = _matrix(fs, "cameraMatrix", path)
        if K is None or K.shape != (3, 3):
            _fail(path, "camera_matrix must be a 3x3 matrix")
        dist = _matrix(fs, "distortion_coefficients", path)
        if dist is None:
            dist = _matrix(fs, "dist_coeffs", path)
        dist = np.zeros(5) if dist is None else dist.ravel()
        model = fs.getNode("distortion_model")
        if not model.empty() and model.string() not in ("plumb_bob", "radtan", ""):
            _fail(path, f"distortion_model {model.string()!r} is not read (only plumb_bob: k1, k2, p1, p2, k3)")
        if dist.size > 5 and np.any(dist[5:] != 0):
            _fail(path, f"{dist.size} distortion coefficients: only OpenCV's first five (k1, k2, p1, p2, k3) are read")
        dist = np.concatenate([dist[:5], np.zeros(max(0, 5 - dist.size))])
        size = []
        for name in ("image_width", "image_height"):
            node = fs.getNode(name)
            if node.empty() or not node.isInt() and not node.isReal():
                _fail(path, f"{name} must be a number of pixels")
            size.append(node.real())
    finally:
        fs.release()
    if not np.all(np.isfinite(K)) or not np.all(np.isfinite(dist)):
        _fail(path, "camera_matrix and distortion_coefficients must be finite")
    if K[0, 1] != 0 or np.any(K[2] != [0, 0, 1]) or K[1, 0] != 0:
        _fail(path, "camera_matrix must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)")
    width, height = size
    if width != int(width) or height != int(height) or not (1 <= width <= 16384 and 1 <= height <= 16384):
        _fail(path, f"image_width and image_height must be whole numbers of pixels in 1..16384, got {width:g}, {height:g}")
    camera = Camera(fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]) + 0.5, cy=float(K[1, 2]) + 0.5,
                    width=int(width), height=int(height), dist_coeffs=dist if np.any(dist) else None)
    problem = plausibility_problem(camera)
    if problem:
        _fail(path, f"implausible camera: {problem}")
    return camera


def write_camera(path, camera, fmt: str) -> Path:
    """Write ``camera`` as an OpenCV (``fmt="opencv"``: ``cv2.FileStorage``,
    YAML or XML by suffix) or ROS CameraInfo (``"ros"``, YAML) file, atomically.
    A camera with negative focal lengths (the paper's) is refused."""
    import cv2

    from .files import atomic_write_text

    if fmt not in FORMATS[1:]:
        raise ValueError(f"save_camera: format must be one of {FORMATS}, got {fmt!r}")
    fx, fy = float(np.asarray(camera.fx)), float(np.asarray(camera.fy))
    if fx <= 0 or fy <= 0:
        raise ValueError(f"save_camera: fx = {fx:g}, fy = {fy:g}: {fmt} camera files have positive focal lengths; this "
                         f"camera's negative ones (the paper's flipped image) have no {fmt} equivalent")
    K = np.array([[fx, 0.0, float(np.asarray(camera.cx)) - 0.5], [0.0, fy, float(np.asarray(camera.cy)) - 0.5],
                  [0.0, 0.0, 1.0]])
    dist = np.zeros(5) if camera.dist_coeffs is None else np.asarray(camera.dist_coeffs, np.float64)
    path = Path(path)
    if fmt == "ros":
        if path.suffix.lower() not in (".yaml", ".yml"):
            raise ValueError(f"save_camera: a ROS camera file is YAML (.yaml), got {path.name}")
        P = np.hstack([K, np.zeros((3, 1))])

        def mat(name, m):
            return (f"{name}:\n  rows: {m.shape[0]}\n  cols: {m.shape[1]}\n  data: ["
                    + ", ".join(repr(float(v)) for v in m.ravel()) + "]\n")

        text = (f"image_width: {int(camera.width)}\nimage_height: {int(camera.height)}\ncamera_name: jaxvs\n"
                + mat("camera_matrix", K) + "distortion_model: plumb_bob\n" + mat("distortion_coefficients", dist[None])
                + mat("rectification_matrix", np.eye(3)) + mat("projection_matrix", P))
        return atomic_write_text(path, text)
    if path.suffix.lower() not in FILE_SUFFIXES:
        raise ValueError(f"save_camera: an OpenCV camera file is .yaml, .yml or .xml, got {path.name}")
    fs = cv2.FileStorage(f".{path.suffix.lstrip('.')}", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    fs.write("image_width", int(camera.width))
    fs.write("image_height", int(camera.height))
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", dist[None])
    return atomic_write_text(path, fs.releaseAndGetString())
