"""Identification: the real camera and arm, from an ordinary servo log.

>>> from jaxvs.servo_log import ServoLog                         # doctest: +SKIP
>>> model = identify(ServoLog.load("runs/servo/servo_log.npz"))   # doctest: +SKIP
>>> print(model.table())                                          # doctest: +SKIP
>>> faults = model.to_faults()   # the same cell in the simulator  # doctest: +SKIP

[`identify`][jaxvs.identify.identify] fits, from a [`jaxvs.servo_log.ServoLog`][jaxvs.servo_log.ServoLog]:

* the focal error and the hand-eye error ``mount_error`` (6,), from the
  measured joints and pixels through the project's projection, with the
  target's pose at rest estimated jointly (each stretch between its moves
  gets its own; `jaxvs.identify._camera`);
* the command latency [frames] and the servo's time constant [s], from the
  commands sent against the joints read (`jaxvs.identify._servo`);
* the pixel noise sigma [px], from the camera fit's residuals.

Each value has a 95 % interval (Laplace's for the camera, from the
Gauss-Newton Hessian; least squares' for the lag; chi-square's for sigma).
A parameter whose interval is wider than `IDENTIFIABLE_HALF_WIDTH`
(the log does not excite it: the camera never turned, the commands never
varied) is reported as not identifiable, with the reason, and its value is
left out; a log that identifies nothing but the noise is an error.
"""

from __future__ import annotations

import math

import numpy as np

from ..servo_log import ServoLog
from . import _camera, _servo
from .model import MOUNT, PARAMETERS, IdentifiedModel, Parameter

__all__ = ["identify", "IdentifiedModel", "Parameter", "IdentificationError", "IDENTIFIABLE_HALF_WIDTH",
           "MIN_IDENTIFY_FRAMES", "PARAMETERS"]

#: A parameter is identifiable when its 95 % interval's half-width is below
#: this [SI units]: 1 % of focal length, 2 mm, 0.5 deg, and for the servo's
#: time constant 50 % of its value.
IDENTIFIABLE_HALF_WIDTH = {"focal_error": 0.01, "mount_translation": 0.002, "mount_rotation": math.radians(0.5),
                           "servo_time_constant": 0.5}
#: The fewest frames identification runs on (1 s at 30 fps).
MIN_IDENTIFY_FRAMES = 30
_Z95 = 1.959964


class IdentificationError(ValueError):
    """The log cannot identify the model; a ValueError whose message says what
    is wrong (too few frames at rest, a log no camera could have recorded, ...).

    Attributes:
        args: the message.
    """


def _robot_of(log, robot):
    from ..robot import RV2AJ, UR5E

    if robot is not None:
        if robot.name != log.robot:
            raise IdentificationError(f"robot: the log was recorded on {log.robot!r}, not {robot.name!r}")
        return robot
    known = {r.name: r for r in (RV2AJ, UR5E)}
    if log.robot not in known:
        raise IdentificationError(f"robot: the log's robot {log.robot!r} is not built in ({sorted(known)}); pass robot=")
    return known[log.robot]


def _excitation(T_wc, seg):
    """(largest camera rotation [deg] between used frames about each camera
    axis, range of the camera's travel [m]), for the reasons."""
    used = np.flatnonzero(seg >= 0)
    R0 = T_wc[used[0], :3, :3]
    rot = np.array([R0.T @ T_wc[k, :3, :3] for k in used])
    w = np.stack([rot[:, 2, 1] - rot[:, 1, 2], rot[:, 0, 2] - rot[:, 2, 0], rot[:, 1, 0] - rot[:, 0, 1]], 1) / 2
    angles = np.degrees(np.ptp(np.arcsin(np.clip(w, -1, 1)), axis=0))
    travel = np.ptp(T_wc[used, :3, 3], axis=0)
    return angles, travel


#: The farthest a known target may stand from the world origin [m]: the robot's workspace, generously.
MAX_TARGET_DISTANCE = 10.0
#: How far [px] a detected feature may lie outside the image (sub-pixel corners at the border).
EDGE_TOLERANCE = 1.0


def _check_physical(log: ServoLog, cam, robot, target) -> None:
    """A log no camera and robot could have recorded is refused in one line
    (IdentificationError naming what): a camera no real sensor has, a
    feature detected outside the image, joints beyond the robot's limits, a
    frame interval far from the log's frame period, a target out of reach."""
    from ..camera import plausibility_problem
    from ..servo_checks import JOINT_LIMIT_TOLERANCE

    problem = plausibility_problem(cam)
    if problem:
        raise IdentificationError(f"log: its camera is not a real camera ({problem})")
    px = log.pixels[log.visible]
    outside = (px[:, 0] < -EDGE_TOLERANCE) | (px[:, 0] > cam.width + EDGE_TOLERANCE) | (px[:, 1] < -EDGE_TOLERANCE) | (
        px[:, 1] > cam.height + EDGE_TOLERANCE)
    if np.any(outside):
        worst = px[np.argmax(np.max(np.abs(px - [cam.width / 2, cam.height / 2]), 1))]
        raise IdentificationError(f"log: {int(outside.sum())} visible features lie outside the {cam.width}x{cam.height} "
                                  f"image (e.g. at {worst[0]:.4g}, {worst[1]:.4g} px): no camera detected them there")
    lo, hi = np.asarray(robot.lower) - JOINT_LIMIT_TOLERANCE, np.asarray(robot.upper) + JOINT_LIMIT_TOLERANCE
    beyond = np.any((log.joints < lo) | (log.joints > hi), axis=0)
    if np.any(beyond):
        names = [robot.joint_names[j] for j in np.flatnonzero(beyond)]
        raise IdentificationError(f"log: the joints {names} leave {robot.name!r}'s limits: not this robot's readings")
    step = float(np.median(np.diff(log.t)))
    if not log.dt / 3 <= step <= 3 * log.dt:
        raise IdentificationError(f"log: frames come every {step:.4g} s (median) against its frame period {log.dt:.4g} s: "
                                  f"the timestamps are not in seconds, or the period is wrong")
    pose = None if target is None else np.asarray(target, np.float64)
    if pose is not None and pose.shape == (6,) and np.all(np.isfinite(pose)) and np.linalg.norm(pose[:3]) > MAX_TARGET_DISTANCE:
        raise IdentificationError(f"target: {np.linalg.norm(pose[:3]):.3g} m from the world origin is out of any robot's "
                                  f"reach (at most {MAX_TARGET_DISTANCE:g} m)")


def _check_camera_against_log(log: ServoLog, camera, override: bool):
    """``camera`` where it is the log's header camera (or ``override``); else an IdentificationError naming the fields."""
    fields, header = ServoLog.camera_fields(camera), log.camera
    differ = [k for k in ("width", "height", "fx", "fy", "cx", "cy")
              if not np.isclose(float(fields[k]), float(header[k]), rtol=1e-9, atol=1e-9)]
    if not np.allclose(fields["dist_coeffs"], np.asarray(header.get("dist_coeffs", np.zeros(5)), float), rtol=1e-9, atol=1e-12):
        differ.append("dist_coeffs")
    if differ and not override:
        shown = ", ".join(f"{k} {fields[k]:g} against {float(header[k]):g}" for k in differ if k != "dist_coeffs")
        raise IdentificationError(
            f"camera: not the camera the log's pixels were measured with ({shown or 'dist_coeffs'}; the log's header "
            f"holds the runtime's); the fit would read the difference as a camera error. Leave it out, or pass "
            f"camera_override=True (jaxvs identify --camera-override) for a header known to be wrong")
    return camera


def identify(log: ServoLog, *, robot=None, camera=None, target=None, acceleration_time: float | None = None,
             camera_override: bool = False) -> IdentifiedModel:
    """Identify the camera and arm a [`ServoLog`][jaxvs.servo_log.ServoLog] was recorded with.

    Args:
        log: the servo log (``ServoLog.load(path)``).
        robot: the [`jaxvs.robot.Robot`][jaxvs.robot.description.Robot]
            (default the built-in of the log's robot name).
        camera: the model [`jaxvs.Camera`][jaxvs.camera.Camera] the pixels
            are in (default the log's: its header holds the camera the
            runtime used on them). One that differs from the header's is
            refused: the fit reads the difference as a confident focal or
            principal-point error.
        target: the target's world pose (6,) [m, rad] when it is known and at
            rest for the whole log (default: unknown, estimated per stretch at rest).
        acceleration_time: the arm's [s] (default
            ``jaxvs.sim.actuator.ACCELERATION_TIME``), only to leave out
            frames it may have cut.
        camera_override: take ``camera`` even where it differs from the
            log's header (a header known to be wrong); the errors found are
            then relative to ``camera``.

    Returns:
        An [`IdentifiedModel`][jaxvs.identify.model.IdentifiedModel]: each
            parameter's value and 95 % interval, or why the log does not
            identify it.

    Raises:
        IdentificationError: a log that cannot identify anything (too few
            frames, the target never seen whole or at rest, no motion), or
            one no camera and robot could have recorded (a camera no real
            sensor has, features outside the image, joints beyond the
            limits, timestamps far from the frame period, a target out of
            reach), or a ``camera`` other than the log's without
            ``camera_override``.
    """
    from ..sim.actuator import ACCELERATION_TIME

    if not isinstance(log, ServoLog):
        raise IdentificationError(f"log must be a jaxvs ServoLog (ServoLog.load(path)), got {type(log).__name__}")
    if log.n_frames < MIN_IDENTIFY_FRAMES:
        raise IdentificationError(f"log: too few frames ({log.n_frames}; identification needs at least "
                                  f"{MIN_IDENTIFY_FRAMES}, {MIN_IDENTIFY_FRAMES * log.dt:g} s)")
    robot = _robot_of(log, robot)
    if log.joints.shape[1] != robot.n_joints:
        raise IdentificationError(f"log: {log.joints.shape[1]} joints per frame, {robot.name!r} has {robot.n_joints}")
    cam = log.model_camera() if camera is None else _check_camera_against_log(log, camera, camera_override)
    _check_physical(log, cam, robot, target)
    full = log.visible.all(1)
    if not full.any():
        raise IdentificationError("log: the target is never seen whole (no frame with all its markers visible)")
    world, T_wc = _camera.nominal_poses(log, cam, robot)
    if target is None:
        seg, n_seg = _camera.rest_segments(world, log.dt)
        if n_seg == 0:
            raise IdentificationError(f"log: the target is never at rest and seen whole for {_camera.MIN_SEGMENT} frames "
                                      f"in a row (seen whole in {int(full.sum())} of {log.n_frames} frames)")
        pose0 = np.array([np.median(world[seg == s], 0) for s in range(n_seg)])
    else:
        target = np.asarray(target, np.float64)
        if target.shape != (6,) or not np.all(np.isfinite(target)):
            raise IdentificationError(f"target must be the target's world pose (6,) [m, rad], got shape {target.shape}")
        seg, n_seg, pose0 = np.where(np.isfinite(world).all(1), 0, -1), 1, target[None]
    use = seg >= 0
    problem = _camera.Problem(cam, log.points_obj, T_wc[use], np.nan_to_num(log.pixels[use]), log.visible[use],
                              np.maximum(seg[use], 0), pose0, n_seg, target is not None)
    x, r = _camera.fit(problem)
    n_obs = 2 * int(log.visible[use].sum())
    cov, sigma, dof = _camera.laplace(problem, x, n_obs)
    angles, travel = _excitation(T_wc, seg)
    hint = (f" (the camera turned {angles[0]:.1f}, {angles[1]:.1f}, {angles[2]:.1f} deg about its x, y, z and travelled "
            f"{travel[0] * 100:.1f}, {travel[1] * 100:.1f}, {travel[2] * 100:.1f} cm over the frames used)")
    params = {}
    limits = [IDENTIFIABLE_HALF_WIDTH["focal_error"]] + [IDENTIFIABLE_HALF_WIDTH["mount_translation"]] * 3 \
        + [IDENTIFIABLE_HALF_WIDTH["mount_rotation"]] * 3
    checks = _camera.residual_checks(problem, r, np.flatnonzero(use))
    for i, name in enumerate(("focal_error",) + MOUNT):
        scale = _camera.SI_SCALE[i]
        value, half = x[i] * scale, _Z95 * math.sqrt(max(cov[i, i], 0.0)) * scale
        if "reason" in checks:  # the intervals assume white Gaussian residuals
            params[name] = Parameter(None, None, None, False, checks["reason"])
        elif half <= limits[i]:
            params[name] = Parameter(value, value - half, value + half, True)
        else:
            shown = PARAMETERS[name][2]
            params[name] = Parameter(None, None, None, False,
                                     f"its 95 % interval would be +-{half * shown:.3g} {PARAMETERS[name][1]} "
                                     f"(identifiable below +-{limits[i] * shown:.3g}): the motion does not separate it"
                                     + hint)
    # sigma: chi-square interval on RSS / dof, by the normal approximation (dof in the thousands)
    s_lo, s_hi = sigma / math.sqrt(1 + _Z95 * math.sqrt(2 / dof)), sigma / math.sqrt(max(1 - _Z95 * math.sqrt(2 / dof), 1e-6))
    params["pixel_sigma"] = (Parameter(None, None, None, False, checks["reason"]) if "reason" in checks
                             else Parameter(sigma, s_lo, s_hi, True))
    servo = _servo.fit_servo(log, robot, ACCELERATION_TIME if acceleration_time is None else float(acceleration_time))
    if servo["latency"] is None:
        params["latency"] = Parameter(None, None, None, False, servo["latency_reason"])
    else:
        params["latency"] = Parameter(float(servo["latency"]), float(servo["latency"]), float(servo["latency"]), True)
    tau, interval = servo["tau"], servo["tau_interval"]
    if tau is not None and servo["latency"] is not None and math.isfinite(interval[1]) \
            and 0.5 * (interval[1] - interval[0]) <= IDENTIFIABLE_HALF_WIDTH["servo_time_constant"] * max(tau, 1e-3):
        params["servo_time_constant"] = Parameter(tau, interval[0], interval[1], True)
    else:
        why = servo["tau_reason"] or (
            "it depends on the latency, which is not identified" if servo["latency"] is None else
            f"its 95 % interval [{interval[0] * 1e3:.3g}, {interval[1] * 1e3:.3g}] ms is wider than +-50 % of its value")
        params["servo_time_constant"] = Parameter(None, None, None, False, why)
    model = IdentifiedModel(parameters={k: params[k] for k in PARAMETERS}, robot=robot.name, frames=int(use.sum()),
                            segments=n_seg, residual_rms=float(np.sqrt(np.sum(r * r) / max(n_obs, 1))), source=log.source)
    if set(model.unidentifiable()) >= set(PARAMETERS) - {"pixel_sigma"}:
        raise IdentificationError("log: no motion to excite any parameter; not identifiable: "
                                  + "; ".join(f"{k} ({model[k].reason})" for k in model.unidentifiable()))
    return model
