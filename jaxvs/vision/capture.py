"""Frames and their times for the servo: a recorded video (times from its
frame rate or a timestamps file) or a live ``cv2.VideoCapture`` device
(times from the clock when each frame arrives)."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

__all__ = ["FrameSource", "read_timestamps", "MAX_FPS"]

#: The largest frame rate [frames/s] a source may have (containers hold it; cameras run far below).
MAX_FPS = 1000.0


def read_timestamps(path, n_frames: int | None = None) -> np.ndarray:
    """Per-frame times [s] from ``path``: a text / CSV file of one number a
    line (``#`` comments; the first column of a CSV) or an ``.npz`` with an
    array ``t``. They must be finite and strictly increasing, and at least
    ``n_frames`` of them when given. ValueError naming the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"--timestamps: no such file {path}")
    try:
        if path.suffix.lower() == ".npz":
            with np.load(path, allow_pickle=False) as data:
                if "t" not in data:
                    raise ValueError(f"--timestamps: {path} has no array 't'")
                t = np.asarray(data["t"], np.float64).reshape(-1)
        else:
            t = np.loadtxt(path, delimiter=",", ndmin=2, comments="#", usecols=0).reshape(-1)
    except (OSError, ValueError) as exc:
        if str(exc).startswith("--timestamps"):
            raise
        raise ValueError(f"--timestamps: cannot read {path}: {' '.join(str(exc).split())[:200]}") from None
    if t.size == 0 or not np.all(np.isfinite(t)):
        raise ValueError(f"--timestamps: {path} must hold finite times [s], one a frame")
    if np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0))
        raise ValueError(f"--timestamps: times must increase, but frame {i + 1} is at {t[i + 1]:g} s after {t[i]:g} s")
    if n_frames is not None and t.size < n_frames:
        raise ValueError(f"--timestamps: {t.size} times in {path} for a video of {n_frames} frames")
    return t


class FrameSource:
    """BGR frames with their times [s]: ``for bgr, t in source``.

    video: a video file (times k / fps, from ``fps`` or the file's own rate,
    or ``timestamps``: per-frame times, [`read_timestamps`][jaxvs.vision.capture.read_timestamps]); capture: a
    live device (an index, as ``cv2.VideoCapture(0)``, or a device path or
    stream address; times from ``time.monotonic`` when each frame arrives,
    ``fps`` the rate asked of the device). ``max_frames``: stop after so
    many. ``n_frames``: the video's frame count (None for a live device)."""

    def __init__(self, *, video=None, capture=None, fps: float | None = None, timestamps=None,
                 max_frames: int | None = None):
        import cv2

        if (video is None) == (capture is None):
            raise ValueError("give one of a video file (--video) or a capture device (--capture)")
        if fps is not None and not (math.isfinite(fps) and 0 < fps <= MAX_FPS):
            raise ValueError(f"--fps must be a frame rate in (0, {MAX_FPS:g}] frames/s, got {fps!r}")
        self.live = capture is not None
        if self.live:
            if timestamps is not None:
                raise ValueError("--timestamps: a live device's frames are timed by the clock; use it with --video")
            device = int(capture) if str(capture).isdigit() else str(capture)
            self.name = f"capture {capture}"
            self._cap = cv2.VideoCapture(device)
            if not self._cap.isOpened():
                raise ValueError(f"--capture: cannot open {capture!r} as a video device")
            if fps is not None:
                self._cap.set(cv2.CAP_PROP_FPS, fps)
            self.n_frames = None
        else:
            video = Path(video)
            self.name = video.name
            self._cap = cv2.VideoCapture(str(video)) if video.is_file() else None
            if self._cap is None or not self._cap.isOpened():
                raise ValueError(f"--video: cannot open {video} as a video")
            self.n_frames = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None
        own = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = fps if fps is not None else own
        self._times = None if timestamps is None else read_timestamps(timestamps, self.n_frames)
        if self._times is None and not self.live and not 0 < self.fps <= MAX_FPS:  # NaN, inf or none from the container
            self.release()
            raise ValueError(f"--video: {video} does not say a usable frame rate ({self.fps:g}); pass --fps or --timestamps")
        self.max_frames = max_frames
        self._t0 = None

    def __iter__(self):
        k = 0
        while self.max_frames is None or k < self.max_frames:
            ok, bgr = self._cap.read()
            if not ok or bgr is None:
                return
            if self.live:
                now = time.monotonic()
                self._t0 = now if self._t0 is None else self._t0
                t = now - self._t0
            elif self._times is not None:
                if k >= self._times.size:
                    raise ValueError(f"--timestamps: {self._times.size} times for a video of more frames")
                t = float(self._times[k])
            else:
                t = k / self.fps
            yield bgr, t
            k += 1

    def release(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()
        return False
