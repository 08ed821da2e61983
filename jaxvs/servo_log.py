"""The servo log: per frame, what the camera saw, what the robot read back
and what was sent to it.

A [`ServoLog`][jaxvs.servo_log.ServoLog] is the data identification needs ([`jaxvs.identify`][jaxvs.identify]):
the frame timestamps [s], the detected marker pixels [px, the jaxvs camera's
pixels] and their visibility, the joint positions read from the robot when
the frame was taken [m, rad] and the joint-velocity command sent after it
[m/s, rad/s]. ``jaxvs servo`` writes one (``servo_log.npz``) and
[`jaxvs.sim.record_log`][jaxvs.sim.simulated_log.record_log] logs a simulated run into the same fields, units
and file. The file is a NumPy ``.npz`` (no pickles) with a JSON header
(``schema`` ``jaxvs.servo_log``, ``schema_version``, the model camera, the
target's marker points, the robot's name, the nominal frame period),
written atomically and validated on load.
"""

from __future__ import annotations

import dataclasses
import json
import math
import zipfile
from pathlib import Path

import numpy as np

from .files import atomic_savez

__all__ = ["ServoLog", "LogRecorder", "STATUSES", "LOG_SCHEMA", "LOG_SCHEMA_VERSION", "LOG_COLUMNS", "MIN_LOG_FRAMES"]

LOG_SCHEMA = "jaxvs.servo_log"
LOG_SCHEMA_VERSION = 1
#: The per-frame arrays of a log file, with their units.
LOG_COLUMNS = {"t": "s", "pixels": "px", "visible": "bool", "joints": "m (gantry), rad", "commands": "m/s (gantry), rad/s",
               "status": "text"}
#: The statuses of a `Command` ("rejected": the frame gate refused
#: the frame, its joint reading or the command could not be trusted,
#: ``Command.reason`` says which; "coasting": no features this frame, the
#: last motion continues for at most ``SimConfig.stop_after_lost`` frames).
STATUSES = ("tracking", "target lost", "stopped", "rejected", "coasting")
#: The fewest frames a log may hold (a second at 30 fps: identification needs more, and says so).
MIN_LOG_FRAMES = 2
_MAX_HEADER = 2**20


def _fail(where, message):
    raise ValueError(f"{where}: {message}")


@dataclasses.dataclass(frozen=True)
class ServoLog:
    """One servo run, frame by frame (N frames, n markers, J joints).

    t (N,) [s] increasing timestamps; pixels (N, n, 2) [px] the detected
    markers (NaN where not seen); visible (N, n) bool; joints (N, J) [m, rad]
    read from the robot at the frame; commands (N, J) [m/s, rad/s] the joint
    velocities sent after the frame (zero while stopped); status (N,) the
    runtime's status per frame (`STATUSES`). camera: the
    model camera's file fields ([`jaxvs.camera_file.save_camera`][jaxvs.camera_file.save_camera]'s keys
    width, height, fx, fy, cx, cy, dist_coeffs); points_obj (n, 3) [m] the
    target's markers in its own frame; robot: the robot's name; dt [s] the
    nominal frame period; source: who wrote it."""

    t: np.ndarray
    pixels: np.ndarray
    visible: np.ndarray
    joints: np.ndarray
    commands: np.ndarray
    camera: dict
    points_obj: np.ndarray
    robot: str
    dt: float
    status: np.ndarray | None = None
    source: str = ""

    def __post_init__(self):
        self._check("ServoLog")

    @property
    def n_frames(self) -> int:
        return int(self.t.shape[0])

    def _check(self, where):
        cast = {"t": np.float64, "pixels": np.float64, "visible": bool, "joints": np.float64, "commands": np.float64}
        for name, dtype in cast.items():
            try:
                object.__setattr__(self, name, np.asarray(getattr(self, name), dtype))
            except (TypeError, ValueError):
                _fail(where, f"{name} must be numeric, got {type(getattr(self, name)).__name__}")
        t, px, vis, q, c = self.t, self.pixels, self.visible, self.joints, self.commands
        if t.ndim != 1:
            _fail(where, f"t must be one timestamp per frame (N,), got shape {t.shape}")
        n = t.shape[0]
        if n < MIN_LOG_FRAMES:
            _fail(where, f"too few frames: {n} (at least {MIN_LOG_FRAMES})")
        if px.ndim != 3 or px.shape[0] != n or px.shape[2] != 2 or px.shape[1] < 1:
            _fail(where, f"pixels must be (N={n}, n, 2), got shape {px.shape}")
        if vis.shape != px.shape[:2]:
            _fail(where, f"visible must be (N, n) = {px.shape[:2]}, got shape {vis.shape}")
        if q.ndim != 2 or q.shape[0] != n or q.shape[1] < 1:
            _fail(where, f"joints must be (N={n}, J), got shape {q.shape}")
        if c.shape != q.shape:
            _fail(where, f"commands must be (N, J) = {q.shape} like joints, got shape {c.shape}")
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            _fail(where, "t must hold finite, increasing timestamps")
        if not np.all(np.isfinite(q)):
            _fail(where, "joints must be finite (every frame reads the robot's joints)")
        if not np.all(np.isfinite(c)):
            _fail(where, "commands must be finite (a stopped frame sends zeros)")
        if not np.all(np.isfinite(px[vis])):
            _fail(where, "pixels must be finite where visible")
        object.__setattr__(self, "pixels", np.where(vis[..., None], px, np.nan))
        pts = np.asarray(self.points_obj, np.float64)
        if pts.shape != (px.shape[1], 3) or not np.all(np.isfinite(pts)):
            _fail(where, f"points_obj must be {px.shape[1]} finite marker points (n, 3), got shape {pts.shape}")
        object.__setattr__(self, "points_obj", pts)
        if not isinstance(self.camera, dict) or not {"width", "height", "fx", "fy", "cx", "cy"} <= set(self.camera):
            _fail(where, "camera must be a camera file's fields (width, height, fx, fy, cx, cy, dist_coeffs)")
        if not isinstance(self.robot, str) or not self.robot:
            _fail(where, f"robot must be the robot's name, got {self.robot!r}")
        if isinstance(self.dt, bool) or not isinstance(self.dt, (int, float)) or not math.isfinite(self.dt) or self.dt <= 0:
            _fail(where, f"dt must be the nominal frame period in seconds (> 0), got {self.dt!r}")
        object.__setattr__(self, "dt", float(self.dt))
        if self.status is not None:
            s = np.asarray(self.status).astype(str)
            if s.shape != (n,):
                _fail(where, f"status must be one text per frame (N,), got shape {s.shape}")
            object.__setattr__(self, "status", s)

    # -- the model camera ---------------------------------------------------
    def model_camera(self):
        """The [`jaxvs.camera.Camera`][jaxvs.camera.Camera] the log's pixels are in."""
        from .camera_file import camera_from_fields

        return camera_from_fields(self.camera)

    @staticmethod
    def camera_fields(camera) -> dict:
        """A camera's fields as a log stores them ([`jaxvs.camera_file.camera_fields`][jaxvs.camera_file.camera_fields])."""
        from .camera_file import camera_fields

        return camera_fields(camera)

    # -- files ----------------------------------------------------------------
    def save(self, path) -> Path:
        """Write the log (``.npz``, atomic: a crash leaves the old file or none)."""
        from . import __version__

        header = {"schema": LOG_SCHEMA, "schema_version": LOG_SCHEMA_VERSION, "jaxvs_version": __version__,
                  "camera": self.camera, "robot": self.robot, "dt": self.dt, "source": self.source,
                  "units": LOG_COLUMNS}
        arrays = dict(t=self.t, pixels=self.pixels, visible=self.visible, joints=self.joints, commands=self.commands,
                      points_obj=self.points_obj, header=np.array(json.dumps(header)))
        if self.status is not None:
            arrays["status"] = self.status
        return atomic_savez(path, **arrays)

    @classmethod
    def load(cls, path) -> "ServoLog":
        """Read and validate a log file (``.npz``, or the ``.jsonl`` stream a
        run leaves as it goes, `LogRecorder`); a bad file is a ValueError
        naming what is wrong."""
        path = Path(path)
        where = f"servo log {path}"
        if not path.is_file():
            raise FileNotFoundError(f"{where}: no such file")
        if path.suffix == ".jsonl":
            return cls._load_stream(path, where)
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            _fail(where, f"not a servo log (.npz): {exc}")
        if "header" not in arrays:
            _fail(where, "no header: not a jaxvs servo log")
        text = str(arrays.pop("header"))
        if len(text) > _MAX_HEADER:
            _fail(where, "header too large")
        try:
            header = json.loads(text)
        except ValueError as exc:
            _fail(where, f"header is not JSON: {exc}")
        if not isinstance(header, dict) or header.get("schema") != LOG_SCHEMA:
            _fail(where, f"schema must be {LOG_SCHEMA!r}, got {header.get('schema') if isinstance(header, dict) else header!r}")
        if header.get("schema_version") != LOG_SCHEMA_VERSION:
            _fail(where, f"schema_version {header.get('schema_version')!r} is not supported (this jaxvs reads {LOG_SCHEMA_VERSION})")
        missing = [k for k in ("t", "pixels", "visible", "joints", "commands", "points_obj") if k not in arrays]
        missing += [k for k in ("camera", "robot", "dt") if k not in header]
        if missing:
            _fail(where, f"missing columns {missing}")
        for k in ("t", "pixels", "joints", "commands", "points_obj"):
            if not np.issubdtype(arrays[k].dtype, np.number):
                _fail(where, f"{k} must be numeric, got dtype {arrays[k].dtype}")
        return cls(t=arrays["t"], pixels=arrays["pixels"], visible=arrays["visible"], joints=arrays["joints"],
                   commands=arrays["commands"], camera=header["camera"], points_obj=arrays["points_obj"],
                   robot=header["robot"], dt=header["dt"], status=arrays.get("status"), source=str(header.get("source", "")))


    @classmethod
    def _load_stream(cls, path, where) -> "ServoLog":
        """A log from its ``.jsonl`` stream: a header line, then a line per frame
        (a last line cut short by a crash is dropped)."""
        from .files import MAX_JSON_BYTES

        if path.stat().st_size > 64 * MAX_JSON_BYTES:
            _fail(where, "stream too large")
        lines = path.read_text(errors="replace").splitlines()
        try:
            header = json.loads(lines[0]) if lines else None
        except ValueError as exc:
            _fail(where, f"the first line is not a JSON header: {exc}")
        if not isinstance(header, dict) or header.get("schema") != LOG_SCHEMA + ".stream":
            _fail(where, f"not a jaxvs servo log stream (schema {LOG_SCHEMA + '.stream'!r})")
        if header.get("schema_version") != LOG_SCHEMA_VERSION:
            _fail(where, f"schema_version {header.get('schema_version')!r} is not supported (this jaxvs reads {LOG_SCHEMA_VERSION})")
        rec = LogRecorder.from_header(header)
        for i, line in enumerate(lines[1:], 2):
            try:
                row = json.loads(line)
                rec.add(row["t"], row["pixels"], row["visible"], row["joints"], row["command"], row.get("status", ""))
            except (ValueError, KeyError, TypeError) as exc:
                if i == len(lines):  # the line a crash cut short
                    break
                _fail(where, f"line {i}: {exc}")
        return rec.log()


class LogRecorder:
    """Collects a [`ServoLog`][jaxvs.servo_log.ServoLog] frame by frame (what ``jaxvs servo`` does
    around [`jaxvs.runtime.Servo.update`][jaxvs.runtime.Servo.update]). With ``stream``, each frame
    is also appended to that ``.jsonl`` file as it comes (flushed: a crash
    leaves every frame up to it readable, [`ServoLog.load`][jaxvs.servo_log.ServoLog.load])."""

    def __init__(self, camera, points_obj, robot: str, dt: float, source: str = "", *, stream=None):
        self._fixed = dict(camera=ServoLog.camera_fields(camera), points_obj=np.asarray(points_obj, np.float64),
                           robot=robot, dt=float(dt), source=source)
        self._rows = []
        self._stream = None
        if stream is not None:
            from . import __version__

            self._stream = open(stream, "w")
            header = {"schema": LOG_SCHEMA + ".stream", "schema_version": LOG_SCHEMA_VERSION, "jaxvs_version": __version__,
                      **{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self._fixed.items()}}
            self._stream.write(json.dumps(header) + "\n")
            self._stream.flush()

    @classmethod
    def from_header(cls, header: dict) -> "LogRecorder":
        rec = cls.__new__(cls)
        rec._fixed = dict(camera=header["camera"], points_obj=np.asarray(header["points_obj"], np.float64),
                          robot=header["robot"], dt=float(header["dt"]), source=str(header.get("source", "")))
        rec._rows, rec._stream = [], None
        return rec

    def add(self, t, pixels, visible, joints, command, status: str = "") -> None:
        row = (float(t), np.asarray(pixels, np.float64), np.asarray(visible, bool),
               np.asarray(joints, np.float64), np.asarray(command, np.float64), str(status))
        self._rows.append(row)
        if self._stream is not None:
            self._stream.write(json.dumps({"t": row[0], "pixels": np.where(np.isfinite(row[1]), row[1], 0.0).tolist(),
                                           "visible": row[2].tolist(), "joints": row[3].tolist(),
                                           "command": row[4].tolist(), "status": row[5]}) + "\n")
            self._stream.flush()

    def close(self) -> None:
        """Close the stream (the rows stay for `log`)."""
        if self._stream is not None:
            self._stream.close()
            self._stream = None

    def __len__(self) -> int:
        return len(self._rows)

    def log(self) -> ServoLog:
        cols = list(zip(*self._rows)) if self._rows else [[]] * 6
        return ServoLog(t=np.array(cols[0]), pixels=np.array(cols[1]), visible=np.array(cols[2]), joints=np.array(cols[3]),
                        commands=np.array(cols[4]), status=np.array(cols[5]), **self._fixed)
