"""The servo runtime's checks of what it is told: the gains (or gains
file) it is given, joint readings no arm gives, gains whose commands the
robot cannot execute, and images that do not follow the commands (a replay).

[`jaxvs.runtime.Servo`][jaxvs.runtime.Servo] runs both on every frame: a
joint reading with a problem (`joint_problem`) gives a zero "rejected"
command; the `ResponseCheck` warns, once, when the estimated pose does not
move the way the commands move the camera.
"""

from __future__ import annotations

import functools
import warnings
from pathlib import Path

import numpy as np

__all__ = ["JOINT_LIMIT_TOLERANCE", "JOINT_JUMP_FACTOR", "RESPONSE_WINDOW_S", "RESPONSE_MIN_VARIATION", "RESPONSE_WARN",
           "RESPONSE_MAX_LAG", "load_params", "joint_problem", "trusted_limits", "arm_motion_program", "ResponseCheck"]

#: A joint reading may lie this far outside the robot's limits [rad, m]
#: (encoder noise at a limit) before it is refused.
JOINT_LIMIT_TOLERANCE = 0.02
#: A joint reading may change by the joint's top speed times the frame
#: interval times this, plus `JOINT_LIMIT_TOLERANCE`, before it is refused
#: as a jump no joint makes.
JOINT_JUMP_FACTOR = 1.5
#: The replay check: its window [s], the least spread [m] of the commanded
#: per-frame position change over it (root of the sum of squares about its
#: mean) for a fit, and the slope below which it warns.
RESPONSE_WINDOW_S = 0.5
RESPONSE_MIN_VARIATION = 0.002
RESPONSE_WARN = 0.3
#: The image may answer a command up to this many frames late (a latency
#: the servo was not told): the slope is the largest over those lags.
RESPONSE_MAX_LAG = 3


def load_params(params, controller, allow_unlimited: bool = False):
    """(gains, the controller object they are for, file metadata or None)
    from gains or a gains file: a file names its controller and settings
    ([`jaxvs.io.gains_controller`][jaxvs.io.gains_controller]); parameters alone name theirs by their
    class ([`jaxvs.control.controller_for_params`][jaxvs.control.registry.controller_for_params]). Both resolve through
    the registry."""
    import jax

    from . import io
    from .control import controller_for_params, make_controller

    meta = None
    if isinstance(params, (str, Path)):
        try:
            meta, gains = io.read_gains(params)
            name, settings = io.gains_controller(meta)
        except (FileNotFoundError, ValueError) as exc:
            raise ValueError(f"params: {exc}") from exc
        if io.command_bound(gains) is not None and "limits" not in meta and not allow_unlimited:
            raise ValueError(f"params: {params} carries no command limits (its 'limits'): nothing bounds what its gains "
                             f"command; tune it with jaxvs tune, or pass allow_unlimited=True")
    else:
        gains = params
        entry = controller_for_params(gains)
        if entry is None:
            raise ValueError(f"params must be a registered controller's parameters (Gains, PBVSGains, ...) or a gains "
                             f"file's path, got {type(params).__name__}")
        name, settings = entry.name, {}
    leaves = [np.asarray(v, np.float64) for v in jax.tree_util.tree_leaves(gains)]
    if not all(np.all(np.isfinite(v)) for v in leaves):
        raise ValueError("params: the gains hold non-finite values (a pytree operation skips the checks Gains(...) makes)")
    if controller is not None and controller != name:
        raise ValueError(f"params: {'the file ' + str(params) if meta else 'these gains'} are for the controller "
                         f"{name!r}, but the servo was asked for controller={controller!r}")
    try:
        return gains, make_controller(name, **settings), meta
    except ValueError as exc:
        raise ValueError(f"params: {exc}") from exc


def joint_problem(robot, q, last, t: float, timeout: float) -> str:
    """Why the joint reading ``q`` (n,) at time ``t`` [s] cannot be trusted
    ("" if it can): not finite, outside ``robot``'s limits by more than
    `JOINT_LIMIT_TOLERANCE`, or moved since ``last`` (the last trusted
    ``(q, t)``, or None) farther than the joints can: their top speed times
    `JOINT_JUMP_FACTOR` over the interval, and at most over one ``timeout``
    (a command runs no longer: after a refusal the arm stands, so a lie that
    holds is refused until the readings come back)."""
    if not np.all(np.isfinite(q)):
        return "joint reading not finite"
    lo, hi = np.asarray(robot.lower, np.float64), np.asarray(robot.upper, np.float64)
    out = (q < lo - JOINT_LIMIT_TOLERANCE) | (q > hi + JOINT_LIMIT_TOLERANCE)
    if np.any(out):
        return f"joint reading outside the robot's limits (joint {int(np.flatnonzero(out)[0])})"
    if last is not None:
        q0, t0 = last
        reach = np.asarray(robot.speed, np.float64) * min(t - t0, timeout) * JOINT_JUMP_FACTOR + JOINT_LIMIT_TOLERANCE
        jump = np.abs(q - q0) > reach
        if np.any(jump):
            return f"joint reading jumps faster than the joints move (joint {int(np.flatnonzero(jump)[0])})"
    return ""


@functools.lru_cache(maxsize=1)
def arm_motion_program():
    """The compiled ``(config, q, pose, qdot) -> pose rate (6,)``: the target's
    relative-pose rate that the joint rates ``qdot`` at joints ``q`` make,
    seen from the estimated ``pose`` (``pose_rate_from_twist(pose, J_cam(q)
    @ qdot)``, the simulator's own input to the Kalman prediction). One
    program per process and config."""
    import jax

    from .sim.closed_loop import camera_motion

    return jax.jit(camera_motion)


def trusted_limits(gains, config):
    """The command limits of ``config``'s robot and camera
    ([`jaxvs.sim.task_limits.command_limits`][jaxvs.sim.task_limits.command_limits]), checked against
    the gains: a switching gain beta above them on any axis is refused (the
    robot could not execute the commands the Lyapunov condition is about)."""
    from .io import command_bound
    from .sim.task_limits import command_limits

    limits = command_limits(config)
    beta = command_bound(gains)  # a sliding-mode law's switching gain (the adaptive law's beta_max)
    if beta is not None:
        beta_max = np.asarray(limits.beta_max, np.float64)
        over = beta > beta_max * (1.0 + 1e-9)
        if np.any(over):
            from .control import AXES

            raise ValueError(f"params: beta exceeds what {config.robot.name!r} and this camera can execute on axes "
                             f"{[AXES[i] for i in np.flatnonzero(over)]} (beta {np.round(beta, 4).tolist()}, beta_max "
                             f"{np.round(beta_max, 4).tolist()}): tune for this robot, or pass allow_unlimited=True")
    return limits


def servo_camera(camera):
    """The camera a servo runs with: a Camera, a camera file's path (loaded),
    or None (the paper's); refused unless plausible (a ValueError naming ``camera``)."""
    from . import camera as camera_mod
    from .camera_file import load_camera

    if isinstance(camera, (str, Path)):
        try:
            camera = load_camera(camera)
        except (FileNotFoundError, ValueError) as exc:
            raise ValueError(f"camera: {exc}") from exc
    camera = camera_mod.paper_camera() if camera is None else camera
    if not isinstance(camera, camera_mod.Camera):
        raise ValueError(f"camera must be a jaxvs Camera or a camera file's path, got {type(camera).__name__}")
    camera_mod.check_plausible(camera)
    return camera


def check_tuned_robot(params, meta, robot_name: str, robot_given: bool, allow_unlimited: bool) -> None:
    """Refuse a gains file (its validated dict ``meta``; None for parameters
    given as objects) whose command limits were computed for another robot
    than ``robot_name``, or name no robot while none was given."""
    if not meta:
        return
    from .io import tuned_robot

    tuned_for = tuned_robot(meta)
    if tuned_for is not None and tuned_for != robot_name:
        raise ValueError(f"params: {params} was tuned for the robot {tuned_for!r} (its command limits); "
                         f"this servo drives {robot_name!r}")
    if tuned_for is None and "limits" in meta and not robot_given and not allow_unlimited:
        raise ValueError(f"params: {params}'s command limits name no robot (given by hand, or written before "
                         f"jaxvs 0.2): pass robot= (the robot it drives, whose limits are then checked) or "
                         f"allow_unlimited=True")


class ResponseCheck:
    """The replay check: over the last `RESPONSE_WINDOW_S`, the slope of the
    measured frame-to-frame change of the estimated position against the
    change the running commands should cause (the largest over lags of up to
    `RESPONSE_MAX_LAG` frames; the intercept absorbs a steady target motion).
    ``response`` holds it (None until the commands varied enough); below
    `RESPONSE_WARN` it warns, once per check."""

    def __init__(self, period: float):
        self.window = max(2, int(round(RESPONSE_WINDOW_S / period)))
        self.warned = False
        self.clear()

    def clear(self) -> None:
        """Forget the motion seen (a reset of the estimator)."""
        self.motion = []  # (measured, commanded) changes of the estimated position (3,) over the last frames
        self.last_pose = None
        self.response = None

    def update(self, position, commanded, measured: bool) -> None:
        """One frame: the estimated ``position`` (3,) [m] and the position
        change ``commanded`` (3,) [m] the command that ran over the interval
        should cause; ``measured``: the frame was a measurement (else the
        series restarts)."""
        if not measured:
            self.motion.clear()
            return
        position = np.asarray(position, np.float64)
        if self.last_pose is not None:
            keep = self.window + RESPONSE_MAX_LAG
            self.motion = (self.motion + [(position - self.last_pose, np.asarray(commanded, np.float64))])[-keep:]
        self.last_pose = position
        if len(self.motion) < self.window + RESPONSE_MAX_LAG:
            return
        measured_all, cmd_all = (np.stack([m[i] for m in self.motion]) for i in (0, 1))
        slopes = []
        for lag in range(RESPONSE_MAX_LAG + 1):  # the image answers a command `lag` frames later (a latency)
            got = measured_all[len(measured_all) - self.window:]
            cmd = cmd_all[len(cmd_all) - self.window - lag:len(cmd_all) - lag]
            got, cmd = got - got.mean(0), cmd - cmd.mean(0)  # the intercept: a steady target motion
            spread = float(np.sum(cmd * cmd))
            if spread >= RESPONSE_MIN_VARIATION**2:  # else the commands have not varied enough to tell
                slopes.append(float(np.sum(got * cmd) / spread))
        if not slopes:
            return
        self.response = max(slopes)
        if self.response < RESPONSE_WARN and not self.warned:
            self.warned = True
            warnings.warn(f"the image does not follow the commands: over the last {RESPONSE_WINDOW_S:g} s the target's "
                          f"image moved {100 * self.response:.0f} % of the way the commands moved the camera (a recording "
                          f"replayed open loop, or a camera that is not on the robot?)", RuntimeWarning, stacklevel=3)
