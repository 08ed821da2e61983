"""The closed loop on rendered images: MuJoCo renders the camera view, OpenCV
extracts the markers, and the unchanged JAX estimator, controller and robot
step (``jaxvs.sim.closed_loop.step_from_pixels``, jit-compiled once) run on
the detected features. One trajectory, frame by frame in Python (rendering is
not batched and not differentiable); the analytic loop (``jaxvs.sim.rollout``)
is the fast, batched model of it.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from pathlib import Path

import jax
import numpy as np

from .. import camera as camera_mod
from .. import geometry
from ..robot import rv2aj
from ..sim import closed_loop
from ..sim.config import SimConfig
from ..sim.records import Trace
from ..sim.sensor import Faults
from ..files import temp_file_beside
from ..sim.scenarios import Trajectory
from .features import Detection, detect_markers
from .render import SceneRenderer, model_to_image_pixels

__all__ = ["RenderedRun", "rollout_rendered", "VideoWriter", "draw_overlay", "occlusion_schedule", "compiled_frame_step"]


@dataclasses.dataclass(frozen=True)
class RenderedRun:
    """trace: the [`jaxvs.sim.Trace`][jaxvs.sim.records.Trace] (same fields as the analytic loop);
    detected_pixels (N, n, 2) [px] (NaN where not detected), detected_visible
    (N, n), ambiguous (N, n): the features the estimator was given."""

    trace: Trace
    detected_pixels: np.ndarray
    detected_visible: np.ndarray
    ambiguous: np.ndarray


def occlusion_schedule(faults: Faults, n_markers: int):
    """Frame index -> marker indices hidden by ``faults``' occlusion stretch
    (the same markers and frames the analytic loop masks)."""
    start, length = int(np.asarray(faults.occlusion_start)), int(np.asarray(faults.occlusion_length))
    hidden = tuple(range(min(int(np.asarray(faults.occluded_markers)), n_markers)))

    def at(k: int):
        return hidden if start <= k < start + length else ()

    return at


def _check_render_faults(config: SimConfig) -> None:
    f = config.faults
    unsupported = []
    if float(np.asarray(f.outlier_prob)) > 0:
        unsupported.append("outlier_prob")
    if float(np.asarray(f.focal_error)) != 0:
        unsupported.append("focal_error")
    if np.any(np.asarray(f.mount_error) != 0):
        unsupported.append("mount_error")
    if float(np.asarray(config.frame_drop_prob)) > 0:
        unsupported.append("frame_drop_prob")
    if unsupported:
        raise ValueError(f"config: {', '.join(unsupported)} not modelled with rendered images (only occlusion is: the discs are hidden)")


def rollout_rendered(params, config: SimConfig, trajectory: Trajectory, key, *,
                     renderer: SceneRenderer | None = None, on_frame=None, progress: bool = False,
                     target=None) -> RenderedRun:
    """Run the loop on rendered images over the whole trajectory.

    params: the controller's gains (as [`jaxvs.sim.rollout`][jaxvs.sim.closed_loop.rollout]); config: a
    SimConfig whose estimator camera and markers the images are rendered at
    (``pixel_sigma`` is not used: the noise is in the image; occlusion faults
    hide discs); trajectory: one target trajectory (N, 6); key: seeds the loop.
    renderer: a [`SceneRenderer`][jaxvs.vision.render.SceneRenderer] for ``config``'s camera (default: a new
    one for the config's camera and markers, its image noise seeded from
    ``key``, closed at the end); on_frame(k, image, detection, record): called
    after every frame (e.g. to write a video). Raises ValueError if the first
    frame does not show every marker (the estimator cold-starts on it).
    target: a printed target ([`jaxvs.vision.ArucoTarget`][jaxvs.vision.targets.ArucoTarget]) instead of
    the colour discs: rendered as a texture and found by its own detector;
    its points must be the config's markers (an occlusion then hides it whole)."""
    import jax.numpy as jnp

    world = np.asarray(trajectory.world_poses)
    if world.ndim != 2 or world.shape[1] != 6:
        raise ValueError(f"trajectory.world_poses must have shape (N, 6) (one trajectory), got {world.shape}")
    _check_render_faults(config)
    if config.robot.name != "rv2aj_gantry":
        raise ValueError(f"config.robot: the rendered scene is the RV-2AJ's (jaxvs/robot/assets/rv2aj_gantry.xml); "
                         f"{config.robot.name!r} runs in the analytic loop only")
    cam = config.estimator.camera
    points = np.asarray(config.estimator.points_obj)
    n = points.shape[0]
    if target is None and renderer is not None:
        target = renderer.target
    if target is not None:
        if target.points_obj.shape != points.shape or not np.allclose(target.points_obj, points, atol=1e-9):
            raise ValueError("target: its points must be the config's markers (config.estimator.points_obj)")
        occluded = int(np.asarray(config.faults.occluded_markers))
        if int(np.asarray(config.faults.occlusion_length)) > 0 and 0 < occluded < n:
            raise ValueError(f"config.faults.occluded_markers: a printed target is hidden whole (0 or {n}), got {occluded}")
    own = renderer is None
    if own:  # the image noise is drawn from the run's key: a run is a function of (params, config, key)
        seed = int(np.asarray(jax.random.randint(jax.random.fold_in(key, 0x1A6E), (), 0, 2**31 - 1, jnp.int32)))
        renderer = SceneRenderer(cam, None if target is not None else points, target=target, seed=seed)
    elif renderer.camera.size != cam.size or not np.allclose(renderer.target_points, points):
        raise ValueError("renderer: its camera size and target points must be the config's")
    detector = None if target is None else target.detector()

    def detect(image):
        return detect_markers(image, n, cam) if target is None else target.detect(image, cam, detector=detector)

    hidden_at = occlusion_schedule(config.faults, n)
    step, init = _jitted()
    dtype = world.dtype
    bar = None
    if progress:
        from ..progress import progress_bar as tqdm

        bar = tqdm(total=world.shape[0], desc="rendered loop", unit="frame")
    try:
        q0 = np.asarray(rv2aj.HOME, dtype)
        first_image = renderer.render(q0, world[0])
        first = detect(first_image)
        if not first.visible.all():
            raise ValueError(f"trajectory: the first frame shows {first.n_visible} of {n} markers; the estimator "
                             "cold-starts on a frame with every marker visible")
        state = init(params, config, q0, first.pixels, first.visible, key)
        records, pixels_log, visible_log, ambiguous_log = [], [], [], []
        for k in range(world.shape[0]):
            if k == 0 and not hidden_at(0):
                # The frame the estimator cold-started on is also the first
                # frame of the loop (what a camera gives, and what
                # jaxvs.runtime.Servo does with its first frame).
                image, det = first_image, first
            else:
                image = renderer.render(np.asarray(state.q, np.float64), world[k], hidden=hidden_at(k))
                det = detect(image)
            finite = np.where(det.visible[:, None], det.pixels, np.array([cam.cx, cam.cy], float))
            state, rec = step(params, config, state, world[k], finite.astype(dtype), det.visible)
            rec = jax.device_get(rec)
            records.append(rec)
            pixels_log.append(det.pixels)
            visible_log.append(det.visible)
            ambiguous_log.append(det.ambiguous)
            if on_frame is not None:
                on_frame(k, image, det, rec)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        if own:
            renderer.close()
    stacked = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *records)
    trace = closed_loop.trace_from_records(config, stacked)
    return RenderedRun(trace=jax.device_get(trace), detected_pixels=np.stack(pixels_log),
                       detected_visible=np.stack(visible_log), ambiguous=np.stack(ambiguous_log))


def compiled_frame_step():
    """(jit(step_from_pixels), jit(init_from_pixels)): the loop's frame step
    and cold start on measured features, the compiled programs the rendered
    loop and ``jaxvs.runtime.Servo`` share (one compile per config and shape)."""
    return _jitted()


@functools.lru_cache(maxsize=1)
def _jitted():
    """The loop's jitted frame step and cold start, shared by every run (one compile per config and shape)."""
    return jax.jit(closed_loop.step_from_pixels), jax.jit(closed_loop.init_from_pixels)


def draw_overlay(image, detection: Detection, camera, points_obj, est_pose, *, text: str = "") -> np.ndarray:
    """The image (RGB) with the detected features (circles, marker index), the
    markers re-projected from the estimated pose (crosses) and a text line."""
    import cv2

    from ..robot.mjcf import MARKER_COLORS

    out = np.ascontiguousarray(image.copy())
    if out.ndim == 2:
        out = cv2.cvtColor(out, cv2.COLOR_GRAY2RGB)
    scale = max(1, int(round(camera.width / 320)))
    # project_points, not project: a NaN estimate marks the markers invisible instead of raising mid-video.
    T = geometry.pose_to_transform(np.asarray(est_pose, np.float32))
    proj, vis = camera_mod.project_points(camera, geometry.transform_points(T, np.asarray(points_obj, np.float32)))
    proj_img = model_to_image_pixels(camera, np.asarray(proj))
    for k in range(len(detection.visible)):
        color = tuple(int(255 * c) for c in MARKER_COLORS[k % len(MARKER_COLORS)])
        if detection.visible[k]:
            c = tuple(int(round(v - 0.5)) for v in detection.pixels_image[k])
            cv2.circle(out, c, 6 * scale, (255, 255, 255), 1, cv2.LINE_AA)
            cv2.putText(out, str(k), (c[0] + 7 * scale, c[1] - 7 * scale), cv2.FONT_HERSHEY_SIMPLEX, 0.35 * scale, color, 1, cv2.LINE_AA)
        else:
            cv2.putText(out, f"marker {k} not detected", (5, out.shape[0] - 8 - 12 * scale * k), cv2.FONT_HERSHEY_SIMPLEX, 0.35 * scale, color, 1, cv2.LINE_AA)
        if bool(vis[k]):
            p = tuple(int(round(v - 0.5)) for v in proj_img[k])
            cv2.drawMarker(out, p, (255, 255, 0), cv2.MARKER_CROSS, 10 * scale, 1, cv2.LINE_AA)
    if text:
        cv2.putText(out, text, (5, 14 * scale), cv2.FONT_HERSHEY_SIMPLEX, 0.4 * scale, (255, 255, 255), 1, cv2.LINE_AA)
    return out


class VideoWriter:
    """Frames (RGB, H x W) to an MP4 (OpenCV, ``mp4v``, lossy), an MKV or AVI
    (OpenCV, FFV1: lossless, what a replay through ``jaxvs servo`` should
    read) or a GIF (Pillow) by the path's suffix, written to a temporary
    file next to it and moved into place on `close` (a crash leaves no
    half-written video)."""

    def __init__(self, path, fps: float, size: tuple[int, int]):
        self.path = Path(path)
        self.fps, self.size = float(fps), tuple(size)
        suffix = self.path.suffix.lower()
        if suffix not in (".mp4", ".mkv", ".avi", ".gif"):
            raise ValueError(f"video path must end in .mp4, .mkv, .avi or .gif, got {self.path}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = temp_file_beside(self.path, suffix)  # the encoder picks its container by the suffix
        self._frames = []
        self._cv = None
        if suffix != ".gif":
            import cv2

            codec = "mp4v" if suffix == ".mp4" else "FFV1"
            self._cv = cv2.VideoWriter(self._tmp, cv2.VideoWriter_fourcc(*codec), self.fps, self.size)
            if not self._cv.isOpened():
                os.unlink(self._tmp)
                raise RuntimeError(f"OpenCV cannot write {suffix} ({codec}) here; use a .gif path instead of {self.path}")

    def write(self, frame_rgb) -> None:
        frame = np.asarray(frame_rgb, np.uint8)
        if frame.shape[:2] != (self.size[1], self.size[0]):
            raise ValueError(f"frame is {frame.shape[1]}x{frame.shape[0]}, the video {self.size[0]}x{self.size[1]}")
        if self._cv is not None:
            self._cv.write(np.ascontiguousarray(frame[:, :, ::-1]))
        else:
            self._frames.append(frame)

    def close(self, *, keep: bool = True) -> Path | None:
        try:
            if self._cv is not None:
                self._cv.release()
            elif keep and self._frames:
                from PIL import Image

                images = [Image.fromarray(f) for f in self._frames]
                images[0].save(self._tmp, save_all=True, append_images=images[1:], duration=1000.0 / self.fps, loop=0)
            if keep:
                os.replace(self._tmp, self.path)
                return self.path
        finally:
            if os.path.exists(self._tmp):
                os.unlink(self._tmp)
        return None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close(keep=exc_type is None)
        return False
