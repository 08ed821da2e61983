"""Offscreen rendering of the end-effector camera's view with MuJoCo.

[`SceneRenderer`][jaxvs.vision.render.SceneRenderer] loads the robot + target scene (``jaxvs.robot.mjcf``,
built for the estimator's marker points), sets the MuJoCo camera ``eye`` to
the jaxvs camera's field of view, poses the robot (joints q) and the target
(a mocap body, its world pose), and renders an RGB image with ``mujoco.Renderer``.

Pixel conventions. The rendered image is an ordinary (upright) image of the
camera's optical frame: ``u_img = |f| x / z + W / 2`` in *continuous*
coordinates, where pixel (column i, row j) covers [i, i + 1) x [j, j + 1)
(OpenCV index coordinates are continuous minus 0.5). The jaxvs camera's pixels
are ``u = fx x / z + cx``; with the paper's negative fx, fy the model image is
the rendered one turned 180 deg (a sensor behind the pinhole).
[`image_to_model_pixels`][jaxvs.vision.render.image_to_model_pixels] and [`model_to_image_pixels`][jaxvs.vision.render.model_to_image_pixels] convert.
MuJoCo cameras have square pixels and a centred principal point. A camera
like that (and without lens distortion) is rendered directly; any other
(``fx != fy``, an off-centre principal point, ``dist_coeffs``: a calibrated
camera) is rendered as a pinhole image large enough to hold its rays and
remapped (bilinear, ``cv2.remap``) through its projection, distortion
included, so the image is what that camera would record.

Headless use needs an offscreen OpenGL: ``MUJOCO_GL=egl`` (set by
``import jaxvs`` on Linux when unset; it works on CPU through Mesa's llvmpipe
and on NVIDIA GPUs) or ``osmesa``.
"""

from __future__ import annotations

import math

import jax
import numpy as np

from .. import camera as camera_mod
from .. import geometry
from .._validate import check_finite, check_positive, check_shape
from ..robot import forward_kinematics, rv2aj
from ..robot.mjcf import MARKER_COLORS, TEXTURE_ASSET, build_mjcf, fovy_degrees

__all__ = [
    "SceneRenderer",
    "image_to_model_pixels",
    "model_to_image_pixels",
    "check_render_camera",
    "lens_map",
    "DEFAULT_SENSOR_NOISE",
    "DEFAULT_BLUR",
]

#: Default image-sensor noise [8-bit digital numbers]: the temporal noise of a
#: VGA CMOS sensor at mid exposure (shot noise of ~5,000 e- in a ~10,000 e-
#: well is ~70 e-, i.e. ~1.8 DN of 255).
DEFAULT_SENSOR_NOISE = 2.0
#: Default optical blur: Gaussian point-spread sigma [px] of a small lens.
DEFAULT_BLUR = 0.7


def check_render_camera(camera) -> None:
    """Raise ValueError unless MuJoCo can render this camera directly (square
    pixels, principal point at the image centre). [`SceneRenderer`][jaxvs.vision.render.SceneRenderer]
    renders any other camera through [`lens_map`][jaxvs.vision.render.lens_map]."""
    fx, fy, cx, cy = (float(np.asarray(v)) for v in (camera.fx, camera.fy, camera.cx, camera.cy))
    if not math.isclose(abs(fx), abs(fy), rel_tol=1e-9):
        raise ValueError(f"camera: rendering needs square pixels (|fx| == |fy|), got fx={fx}, fy={fy}")
    if not (math.isclose(cx, camera.width / 2.0, abs_tol=1e-6) and math.isclose(cy, camera.height / 2.0, abs_tol=1e-6)):
        raise ValueError(
            f"camera: rendering needs the principal point at the image centre ({camera.width / 2}, {camera.height / 2}), got ({cx}, {cy})")


def _centred(camera) -> bool:
    cx, cy = float(np.asarray(camera.cx)), float(np.asarray(camera.cy))
    return cx == camera.width / 2.0 and cy == camera.height / 2.0


def image_to_model_pixels(camera, uv_image):
    """Continuous rendered-image coordinates (..., 2) -> the jaxvs camera's
    pixels (..., 2): the same for a positive focal length, the image turned
    180 deg (``W - u``, ``H - v``) for the paper's negative one."""
    uv = np.asarray(uv_image, dtype=np.float64)
    fx, fy, cx, cy = (float(np.asarray(v)) for v in (camera.fx, camera.fy, camera.cx, camera.cy))
    if _centred(camera):  # the form the centred cameras always had (same bits)
        u = math.copysign(1.0, fx) * (uv[..., 0] - camera.width / 2.0) + cx
        v = math.copysign(1.0, fy) * (uv[..., 1] - camera.height / 2.0) + cy
    else:
        u = uv[..., 0] if fx > 0 else camera.width - uv[..., 0]
        v = uv[..., 1] if fy > 0 else camera.height - uv[..., 1]
    return np.stack([u, v], -1)


def model_to_image_pixels(camera, uv_model):
    """The jaxvs camera's pixels (..., 2) -> continuous rendered-image coordinates (..., 2)."""
    uv = np.asarray(uv_model, dtype=np.float64)
    fx, fy, cx, cy = (float(np.asarray(v)) for v in (camera.fx, camera.fy, camera.cx, camera.cy))
    if _centred(camera):
        u = math.copysign(1.0, fx) * (uv[..., 0] - cx) + camera.width / 2.0
        v = math.copysign(1.0, fy) * (uv[..., 1] - cy) + camera.height / 2.0
    else:
        u = uv[..., 0] if fx > 0 else camera.width - uv[..., 0]
        v = uv[..., 1] if fy > 0 else camera.height - uv[..., 1]
    return np.stack([u, v], -1)


def _direct(camera) -> bool:
    """Whether MuJoCo renders this camera as it is (square pixels, centred, no distortion)."""
    fx, fy = float(np.asarray(camera.fx)), float(np.asarray(camera.fy))
    return camera.dist_coeffs is None and math.isclose(abs(fx), abs(fy), rel_tol=1e-9) and _centred(camera)


def lens_map(camera):
    """(source size (W', H'), |f'| [px], map_x, map_y): the pinhole render that
    holds every ray of ``camera`` and, for each of ``camera``'s image pixels,
    where it lies in that render (OpenCV index coordinates, for ``cv2.remap``)."""
    fx, fy, cx, cy = (float(np.asarray(v)) for v in (camera.fx, camera.fy, camera.cx, camera.cy))
    W, H = camera.width, camera.height
    cols, rows = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    model = image_to_model_pixels(camera, np.stack([cols, rows], -1))
    xd, yd = (model[..., 0] - cx) / fx, (model[..., 1] - cy) / fy
    x, y = xd, yd  # the rays' normalized coordinates
    if camera.dist_coeffs is not None:  # the loop's own inverse of the lens model, in float64
        with jax.enable_x64(True):
            xy = np.asarray(camera_mod.undistort_normalized(np.asarray(camera.dist_coeffs, np.float64),
                                                            np.stack([xd, yd], -1).astype(np.float64)))
        x, y = xy[..., 0], xy[..., 1]
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("camera: its distortion cannot be inverted over the whole image (the lens model folds back)")
    f_src = max(abs(fx), abs(fy))
    Ws = 2 * int(math.ceil(np.max(np.abs(x)) * f_src + 2.0))
    Hs = 2 * int(math.ceil(np.max(np.abs(y)) * f_src + 2.0))
    if Ws > 8192 or Hs > 8192:
        raise ValueError(f"camera: its rays need a {Ws}x{Hs} pinhole render (distortion too strong to render)")
    map_x = (f_src * x + Ws / 2.0 - 0.5).astype(np.float32)
    map_y = (f_src * y + Hs / 2.0 - 0.5).astype(np.float32)
    return (Ws, Hs), f_src, map_x, map_y


def _import_mujoco():
    try:
        import mujoco
    except Exception as exc:  # e.g. an invalid MUJOCO_GL value
        raise RuntimeError(f"cannot import mujoco for rendering: {exc}") from exc
    return mujoco


class SceneRenderer:
    """Render the camera view of the target at the jaxvs camera's intrinsics.

    camera: a [`jaxvs.Camera`][jaxvs.camera.Camera] (default the paper camera, 640 x 480;
    any other camera, distortion included, through [`lens_map`][jaxvs.vision.render.lens_map]);
    target_points: (n, 3) [m] marker points, n <= 6 (default the 8 cm square),
    drawn as coloured discs; target: instead, a printed target
    ([`jaxvs.vision.ArucoTarget`][jaxvs.vision.targets.ArucoTarget], a calibration board) drawn as a
    textured quad (its points are then ``target.points_obj``);
    sensor_noise: Gaussian image noise std [DN of 255] (0 for none);
    blur: Gaussian optical blur sigma [px] (0 for none); seed: the noise stream.

    Use as a context manager (or call `close`) to free the GL context.
    """

    def __init__(self, camera=None, target_points=None, *, target=None, sensor_noise: float = DEFAULT_SENSOR_NOISE,
                 blur: float = DEFAULT_BLUR, seed: int = 0):
        self.camera = camera_mod.paper_camera() if camera is None else camera
        self.target = target
        if target is not None:
            if not hasattr(target, "texture_png") or not hasattr(target, "texture_half_size"):
                raise ValueError(f"target must be a printed target (ArucoTarget, Checkerboard, CharucoBoard), got {type(target).__name__}")
            if target_points is not None:
                raise ValueError("pass target_points or target, not both")
            pts = target.points_obj
        else:
            pts = camera_mod.default_target() if target_points is None else target_points
        check_shape("target_points", pts, (None, 3))
        check_finite("target_points", pts)
        self.target_points = np.asarray(pts, dtype=np.float64)
        if target is None and self.target_points.shape[0] > len(MARKER_COLORS):
            raise ValueError(f"target_points: at most {len(MARKER_COLORS)} markers can be rendered (one colour each), got {self.target_points.shape[0]}")
        check_positive("sensor_noise", sensor_noise, allow_zero=True)
        check_positive("blur", blur, allow_zero=True)
        self.sensor_noise = float(sensor_noise)
        self.blur = float(blur)
        self._rng = np.random.default_rng(seed)
        # The image MuJoCo renders: the camera itself, or a pinhole one remapped through the camera's lens.
        if _direct(self.camera):
            self._lens = None
            size, fovy = self.camera.size, fovy_degrees(self.camera)
        else:
            size, f_src, map_x, map_y = lens_map(self.camera)
            self._lens = (map_x, map_y)
            fovy = math.degrees(2.0 * math.atan(size[1] / 2.0 / f_src))
        mujoco = _import_mujoco()
        self._mujoco = mujoco
        if target is None:
            self.model = mujoco.MjModel.from_xml_string(build_mjcf(self.target_points, self.camera))
        else:
            xml = build_mjcf(self.target_points, self.camera, texture=target.texture_half_size)
            self.model = mujoco.MjModel.from_xml_string(xml, {TEXTURE_ASSET: target.texture_png()})
        self.model.vis.global_.offwidth = max(size[0], int(self.model.vis.global_.offwidth))
        self.model.vis.global_.offheight = max(size[1], int(self.model.vis.global_.offheight))
        self.data = mujoco.MjData(self.model)
        self._camera_id = self.model.camera("eye").id
        self.model.cam_fovy[self._camera_id] = fovy
        self._mocap = int(self.model.body("target").mocapid[0])
        if target is None:
            self._discs = [self.model.geom(f"marker{k}_disc").id for k in range(self.target_points.shape[0])]
        else:  # one print: hiding any of its points hides it all
            self._discs = [self.model.geom("target_print").id]
        self._disc_rgba = self.model.geom_rgba[self._discs].copy()
        # Sites (the marker points, the flange, the optical frame) are
        # kinematic markers, not scenery: the marker sites would cover the discs.
        self._scene_option = mujoco.MjvOption()
        self._scene_option.sitegroup[:] = 0
        try:
            self._renderer = mujoco.Renderer(self.model, height=size[1], width=size[0])
        except Exception as exc:
            raise RuntimeError(
                f"cannot create an offscreen OpenGL context ({exc}); on a machine without a display set "
                "MUJOCO_GL=egl (or osmesa) before Python starts") from exc

    # -- posing -----------------------------------------------------------
    def _set_state(self, q, T_world_target) -> None:
        mujoco = self._mujoco
        self.data.qpos[:] = np.asarray(q, np.float64)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, np.asarray(T_world_target[:3, :3], np.float64).reshape(-1))
        self.data.mocap_pos[self._mocap] = T_world_target[:3, 3]
        self.data.mocap_quat[self._mocap] = quat
        mujoco.mj_forward(self.model, self.data)  # kinematics + camera and light poses

    def _render(self, q, T_world_target, hidden, rng) -> np.ndarray:
        self._set_state(q, T_world_target)
        rgba = self._disc_rgba.copy()
        for k in hidden:
            if not 0 <= int(k) < self.target_points.shape[0]:
                raise ValueError(f"hidden: marker index {k} out of range 0..{self.target_points.shape[0] - 1}")
            rgba[min(int(k), len(self._discs) - 1), 3] = 0.0
        self.model.geom_rgba[self._discs] = rgba
        try:
            self._renderer.update_scene(self.data, camera=self._camera_id, scene_option=self._scene_option)
            image = self._renderer.render()
        finally:
            self.model.geom_rgba[self._discs] = self._disc_rgba
        if self._lens is not None:
            import cv2

            image = cv2.remap(image, self._lens[0], self._lens[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return self._camera_effects(image, self._rng if rng is None else rng)

    def render(self, q, target_world_pose, *, hidden=(), rng: np.random.Generator | None = None) -> np.ndarray:
        """RGB image (H, W, 3) uint8, upright, of the camera at joints q (6,)
        [m, rad] viewing the target at its world pose (6,) [m, rad].
        ``hidden``: marker indices covered (their disc is not drawn; a
        printed target is hidden whole).
        ``rng``: the sensor-noise stream (default the renderer's own, seeded
        at construction)."""
        check_shape("q", q, (6,))
        check_shape("target_world_pose", target_world_pose, (6,))
        check_finite("q", q)
        check_finite("target_world_pose", target_world_pose)
        T = np.asarray(geometry.pose_to_transform(np.asarray(target_world_pose, np.float32)), np.float64)
        return self._render(q, T, hidden, rng)

    def render_relative(self, relative_pose, *, q=None, hidden=(), rng=None) -> np.ndarray:
        """Image with the target at ``relative_pose`` (6,) [m, rad] in the
        camera frame of joints q (default HOME)."""
        check_shape("relative_pose", relative_pose, (6,))
        check_finite("relative_pose", relative_pose)
        q = np.asarray(rv2aj.HOME if q is None else q, np.float64)
        check_shape("q", q, (6,))
        T_wc = np.asarray(forward_kinematics(np.asarray(q, np.float32)), np.float64)
        T_ct = np.asarray(geometry.pose_to_transform(np.asarray(relative_pose, np.float32)), np.float64)
        return self._render(q, T_wc @ T_ct, hidden, rng)

    def _camera_effects(self, image: np.ndarray, rng) -> np.ndarray:
        if self.blur == 0.0 and self.sensor_noise == 0.0:
            return image
        import cv2

        out = image.astype(np.float32)
        if self.blur > 0.0:
            out = cv2.GaussianBlur(out, (0, 0), sigmaX=self.blur, sigmaY=self.blur, borderType=cv2.BORDER_REPLICATE)
        if self.sensor_noise > 0.0:
            out = out + rng.normal(0.0, self.sensor_noise, out.shape).astype(np.float32)
        return np.clip(np.rint(out), 0, 255).astype(np.uint8)

    # -- lifetime ---------------------------------------------------------
    def close(self) -> None:
        renderer = getattr(self, "_renderer", None)
        if renderer is not None:
            renderer.close()
            self._renderer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __del__(self):  # pragma: no cover - best effort at interpreter exit
        try:
            self.close()
        except Exception:
            pass
