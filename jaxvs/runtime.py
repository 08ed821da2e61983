"""The servo runtime: the tuned estimator and controller as a stateful object
a robot program calls once per camera frame.

>>> servo = Servo("tuned_gains.json", camera="camera.json")      # doctest: +SKIP
>>> while robot.ok():                                             # doctest: +SKIP
...     frame, t = camera.read()              # RGB (H, W, 3) uint8, its timestamp [s]
...     cmd = servo.update(frame, robot.joint_positions(), t)
...     robot.send_joint_velocities(cmd.joint_velocities, until=cmd.valid_until)

What [`Servo.update`][jaxvs.runtime.Servo.update] guarantees:

* Units and frames. ``twist`` is the commanded camera velocity (6,) in the
  camera's optical frame: [vx, vy, vz] m/s, [wx, wy, wz] rad/s.
  ``joint_velocities`` (6,) are the robot's joint rates that make it
  (gantry m/s, joints rad/s; resolved-rate IK with the joint speed and
  position limits). ``u`` (5,) is the law's output on the task axes
  (x, y, z [m/s], A, B [rad/s]); ``pose`` (6,) the estimated target pose in
  the camera frame [m, rad]; ``error`` (5,) its error to the desired pose.
* The stop rule. The command is zero, with ``status`` "target lost", until
  the target has been seen whole once and whenever it has not been measured
  for more than ``config.stop_after_lost`` frames (the simulator's safe
  stop). A frame that comes more than ``timeout`` seconds after the
  previous one (the robot has stopped on the last command's time-out)
  restarts the estimator: that frame's command is zero, ``status``
  "stopped". [`stop`][jaxvs.runtime.Servo.stop] does the same on demand.
* Time-out. Every command holds until ``valid_until`` = its timestamp +
  ``timeout``; [`command_at`][jaxvs.runtime.Servo.command_at] returns it before then and a zero
  "stopped" command after. A robot program must not run a command past it.
* Irregular frames. The Kalman filter predicts over the measured interval
  between timestamps (not the nominal 1/30 s); timestamps must be finite
  numbers and increase.
* Latency. With ``latency`` [s] (the time from a frame's exposure to its
  command running on the robot; d = round(latency / frame period) frames,
  at least 1), the servo keeps the commands in flight: the Kalman filter is
  told the motion of the command that really ran over the last interval
  (the one sent d frames before), and the law acts on the estimate
  predicted to when its command will run
  ([`jaxvs.sim.closed_loop.lead_estimate`][jaxvs.sim.closed_loop.lead_estimate]: the target's estimated
  motion over the latency plus the in-flight commands' motion); ``error``
  is that predicted error, ``pose`` the frame's estimate. It must be
  shorter than ``timeout``.
* Replay check. When the image does not follow the commands (a recording
  played open loop, a camera that is not on the robot), a warning says so,
  once. `Servo.response` is the slope of the measured frame-to-frame
  change of the estimated position on the change the running commands
  cause, fitted with an intercept over the last `jaxvs.servo_checks.RESPONSE_WINDOW_S` (the
  intercept takes a target moving at a steady speed, so a well-tracked
  moving target, whose image stands still, is not taken for a replay):
  about 1 in a real loop, 0 open loop (the largest over the lags an unknown
  delay of up to `jaxvs.servo_checks.RESPONSE_MAX_LAG` frames may put between a command and
  its image); it is fitted only once the commands have varied enough to
  tell (`jaxvs.servo_checks.RESPONSE_MIN_VARIATION`), and warned about below `jaxvs.servo_checks.RESPONSE_WARN`.
* The frame gate. Features or a pose the target cannot produce
  ([`jaxvs.estimation.gate`][jaxvs.estimation.gate]: markers outside the image, coincident,
  collinear, swapped or mirrored markers, a pose behind the camera, a
  reprojection residual far above the pixel noise, a jump no target makes
  in one frame) give a zero command with ``status`` "rejected" and the
  reason in ``reason``; the estimator counts the frame as lost. The last
  check before a command leaves: one that is not finite is zeroed, "rejected".
  Every command is finite, always (``tests/test_gate.py`` fuzzes it).
* Trusted inputs. A gains file must carry the command limits it was tuned
  inside (``limits``; ``allow_unlimited=True`` overrides) and, when they
  name a robot, be this servo's robot's; gains must be finite; the camera
  must be a plausible one ([`jaxvs.camera.plausibility_problem`][jaxvs.camera.plausibility_problem]).

The frame step is the simulator's own (``jaxvs.sim.closed_loop``: the
cascade with the measured interval, the controller, the safe stop, the
IK), the rendered loop's compiled program; with regular timestamps and the same
features it gives the simulated loop's commands (``tests/test_real_camera.py``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import camera as camera_mod
from ._validate import check_finite, check_positive, check_shape
from .estimation import gate as gate_mod
from .names import CAMERA_MOTIONS
from .servo_checks import (ResponseCheck, arm_motion_program, check_tuned_robot, joint_problem, load_params, servo_camera,
                           trusted_limits)
from .vision.loop import compiled_frame_step

__all__ = ["Servo", "Command", "DEFAULT_TIMEOUT_FRAMES", "MAX_TIMEOUT", "MAX_PIXEL_SIGMA", "CAMERA_MOTIONS"]

#: Default command time-out: three nominal frame periods (0.1 s at 30 fps).
DEFAULT_TIMEOUT_FRAMES = 3
#: The longest command time-out [s] a servo takes: a command is never
#: valid for longer (a robot that stops hearing from the servo stops).
MAX_TIMEOUT = 1.0
#: The largest feature noise [px] a servo's estimator may assume: the frame
#: gate's residual limit is 25 times it, and above this it stops refusing
#: views no target produces (a rectangle for the square).
MAX_PIXEL_SIGMA = 5.0
#: Feature pixels are clipped to +-this [px] before the float32 step.
_FAR_PX = 1e30


@dataclasses.dataclass(frozen=True)
class Command:
    """One frame's command (the module's guarantees give units and frames).

    Attributes:
        timestamp: the frame's time [s].
        status: "tracking", "coasting" (no features this frame: the last motion,
            briefly), "target lost", "rejected" or "stopped"; every status but
            the first two comes with a zero command.
        twist: the commanded camera velocity (6,) in the optical frame
            [m/s, rad/s].
        joint_velocities: the joint rates (6,) that make it [m/s gantry, rad/s].
        u: the law's output (5,) on x, y, z [m/s], A, B [rad/s].
        pose: the estimated target pose (6,) in the camera frame [m, rad]
            (NaN before the first estimate).
        error: its error (5,) to the desired pose [m, rad] (NaN likewise).
        n_visible: the features seen this frame.
        valid_until: the time [s] past which the robot must not run this command.
        frame: the frame's index since the servo started.
        reason: why a command is zero ("rejected": the gate's reason), else "".
    """

    timestamp: float
    status: str
    twist: np.ndarray
    joint_velocities: np.ndarray
    u: np.ndarray
    pose: np.ndarray
    error: np.ndarray
    n_visible: int
    valid_until: float
    frame: int
    reason: str = ""

    def as_dict(self) -> dict:
        """The command as JSON values (arrays as lists).

        Returns:
            A dict with every field.
        """
        return {"frame": self.frame, "timestamp": self.timestamp, "status": self.status, "reason": self.reason,
                "valid_until": self.valid_until,
                "n_visible": self.n_visible, **{k: np.asarray(getattr(self, k), float).tolist()
                                                for k in ("twist", "joint_velocities", "u", "pose", "error")}}


def _zero_command(t, status, frame, pose=None, error=None, n_visible=0, valid_until=None, reason="") -> Command:
    nan6, nan5 = np.full(6, np.nan), np.full(5, np.nan)
    return Command(timestamp=float(t), status=status, twist=np.zeros(6), joint_velocities=np.zeros(6), u=np.zeros(5),
                   pose=nan6 if pose is None else pose, error=nan5 if error is None else error, n_visible=int(n_visible),
                   valid_until=float(t) if valid_until is None else float(valid_until), frame=int(frame), reason=reason)


def _time(name: str, value) -> float:
    """A finite time [s] from ``value``, else a ValueError naming ``name``."""
    try:
        t = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number of seconds, got {value!r}") from None
    if not math.isfinite(t):
        raise ValueError(f"{name} must be a finite number of seconds, got {value!r}")
    return t


class Servo:
    """The tuned loop for a robot program (see the module docstring).

    Args:
        params: [`jaxvs.control.Gains`][jaxvs.control.smc.Gains] / ``PBVSGains``
            or a gains file's path (its law and switch are used).
        camera: a [`jaxvs.Camera`][jaxvs.camera.Camera] or a camera file's
            path (default the paper camera).
        target: a [`jaxvs.vision.ArucoTarget`][jaxvs.vision.targets.ArucoTarget]
            (default: DICT_4X4_50 id 0, 8 cm) or an (n, 3) array of
            colour-disc marker points [m].
        robot: a [`jaxvs.robot.Robot`][jaxvs.robot.description.Robot]
            (default the RV-2AJ on its gantry).
        config: a [`jaxvs.sim.SimConfig`][jaxvs.sim.config.SimConfig] to take
            the estimator, the desired pose, the IK and the stop rule from
            (default ``default_sim_config`` for this law, camera, target and robot).
        timeout: the command time-out [s] (default three nominal frame periods).
        controller: a registered controller's name ("smc", "pbvs", ...) to
            insist on (gains for another controller are refused).
        pixel_sigma: the feature noise [px] the estimator assumes (default
            0.5 px: the rendered discs' and ArUco corners' measured errors
            are 0.11 and ~0.3 px), at most `MAX_PIXEL_SIGMA`.
        allow_unlimited: accept gains without command limits, or beyond
            this robot's, and commands up to any size (default: every
            command is clipped to the robot's and camera's limits,
            [`jaxvs.sim.command_limits`][jaxvs.sim.task_limits.command_limits], and gains whose
            switching gain exceeds them are refused).
        latency: the known command latency [s] to compensate (default 0;
            at most `jaxvs.sim.MAX_LATENCY` frames, and below ``timeout``).
        camera_motion: what the Kalman prediction is told of the camera's
            motion over the last interval: "measured" (default), from the
            joints read at this frame and the last (``J_cam(q) q̇``, as the
            simulator tells it the lagged arm's motion), or "commanded",
            the motion the last command asked for (an ideal arm's). On a
            lagging or late arm the commanded motion is wrong by the lag,
            and the estimator takes the difference for target motion
            (docs/real-camera.md measures it).
        mount: the camera's pose on the flange: a mount file's path
            (``jaxvs calibrate --hand-eye``) or a 4x4 transform [m], in place
            of ``robot``'s ``flange_camera``
            ([`with_mount`][jaxvs.mount_file.with_mount]; a file measured on
            another robot is refused).

    Raises:
        ValueError: an implausible camera or gains file, gains without
            command limits or beyond this robot's (unless
            ``allow_unlimited``), or a setting out of its range (the message
            names the argument).
    """

    def __init__(self, params, camera=None, target=None, robot=None, *, config=None, timeout: float | None = None,
                 controller: str | None = None, pixel_sigma: float = camera_mod.DEFAULT_ASSUMED_PIXEL_SIGMA,
                 allow_unlimited: bool = False, latency: float = 0.0, mount=None, camera_motion: str = "measured"):
        from .mount_file import with_mount
        from .sim import default_sim_config

        self.gains, law_controller, meta = load_params(params, controller, allow_unlimited)
        if camera_motion not in CAMERA_MOTIONS:
            raise ValueError(f"camera_motion must be one of {CAMERA_MOTIONS}, got {camera_motion!r}")
        #: What the Kalman prediction is told of the camera's motion: "measured" (from the joints read back) or
        #: "commanded" (the command sent).
        self.camera_motion = camera_motion
        if mount is not None:
            if config is not None:
                raise ValueError("mount: pass the mount or a config whose robot has it, not both")
            robot = with_mount(robot, mount, "mount")
        self.camera = servo_camera(camera)
        self.target, points = self._target(target)
        if config is None:
            from .estimation import default_estimator_config

            check_positive("pixel_sigma", pixel_sigma)
            if float(pixel_sigma) > MAX_PIXEL_SIGMA:
                raise ValueError(f"pixel_sigma must be at most {MAX_PIXEL_SIGMA:g} px (the frame gate's residual limit is "
                                 f"25 times it: above that it refuses no view), got {pixel_sigma!r}")
            extra = {} if robot is None else {"robot": robot}
            estimator = default_estimator_config(camera=self.camera, points_obj=points, pixel_sigma=float(pixel_sigma))
            # The real arm is the servo and the latency: the frame step sends
            # the command it computes now (the stop condition stays).
            config = default_sim_config(controller=law_controller, estimator=estimator, arm="runtime", **extra)
        elif robot is not None and robot is not config.robot:
            raise ValueError("robot: pass the robot or a config that has it, not both")
        self.config = config
        self.robot = config.robot
        check_tuned_robot(params, meta, self.robot.name, robot is not None, allow_unlimited)
        #: The robot's and camera's command limits ([`jaxvs.sim.command_limits`][jaxvs.sim.task_limits.command_limits]):
        #: every command is clipped to them, and gains whose switching gain exceeds them are refused.
        self.command_limits = None
        if not allow_unlimited:
            self.command_limits = trusted_limits(self.gains, self.config)
            self.config = config = dataclasses.replace(config, command_limit=self.command_limits.beta_max)
        period = float(config.dt)
        self.timeout = DEFAULT_TIMEOUT_FRAMES * period if timeout is None else timeout
        check_positive("timeout", self.timeout)
        if not self.timeout <= MAX_TIMEOUT:
            raise ValueError(f"timeout must be at most {MAX_TIMEOUT:g} s (a command is never valid for longer), got {timeout!r}")
        self.latency = _time("latency", latency)
        if not 0.0 <= self.latency < self.timeout:
            raise ValueError(f"latency must be in [0, timeout = {self.timeout:g} s): a command that runs after its "
                             f"time-out never runs; got {latency!r}")
        self._response = ResponseCheck(period)  # the replay check (module docstring)
        #: Frames from sending a command to its running (0: none modelled).
        self.latency_frames = 0 if self.latency == 0 else max(1, int(round(self.latency / period)))
        from .sim.config import MAX_LATENCY

        if self.latency_frames > MAX_LATENCY:
            raise ValueError(f"latency must be at most {MAX_LATENCY} frame periods ({MAX_LATENCY * period:.3g} s), got {latency!r}")
        #: The ArUco detector frames go through (None for colour discs).
        self.detector = self.target.detector() if self.target is not None else None
        # The rendered loop's compiled frame step and cold start; a measured
        # interval (step_from_pixels' dt) is a second trace of the same step.
        self._step, self._init = compiled_frame_step()
        self._arm_motion = arm_motion_program()
        self.frames = 0
        self.reset()

    # -- set-up -----------------------------------------------------------
    def _target(self, target):
        from .vision.targets import ArucoTarget

        if target is None:
            target = ArucoTarget()
        if isinstance(target, ArucoTarget):
            return target, target.points_obj
        pts = np.asarray(target, np.float64)
        check_shape("target", pts, (None, 3))
        check_finite("target", pts)
        return None, pts

    def reset(self) -> None:
        """Forget the estimate: the next frame with the whole target cold-starts the estimator."""
        self._state = None  # the loop's SimState (its joints replaced by the measured ones each frame)
        self._last_t = None  # the last frame's time (the time-out counts from it)
        self._step_t = None  # the last frame the estimator stepped on (its interval counts from it)
        self._last = None
        self._inflight = []  # the relative-pose rates (6,) of the commands sent and not yet run, oldest first
        self._last_q = None  # the last trusted joint reading and its time
        self._stepped = None  # (joints, estimated pose) at the last frame the estimator stepped on
        self._response.clear()

    def stop(self, timestamp: float | None = None) -> Command:
        """Stop now: a zero "stopped" command, and the estimator restarts on the next frame."""
        t = self._last_t if timestamp is None else _time("timestamp", timestamp)
        self.reset()
        self._last = _zero_command(0.0 if t is None else t, "stopped", self.frames)
        return self._last

    # -- inputs -----------------------------------------------------------
    def detect(self, frame):
        """The target's [`jaxvs.vision.Detection`][jaxvs.vision.features.Detection] in an RGB (H, W, 3)
        (or, for ArUco, gray (H, W)) uint8 frame of the camera's size."""
        from .vision.features import detect_markers

        arr = np.asarray(frame)
        if arr.shape[:2] != (self.camera.height, self.camera.width):
            raise ValueError(f"frame_or_features: the frame is {arr.shape[1]}x{arr.shape[0]}, the camera "
                             f"{self.camera.width}x{self.camera.height}")
        if self.target is not None:
            return self.target.detect(arr, self.camera, detector=self.detector)
        if arr.ndim != 3:
            raise ValueError("frame_or_features: colour-disc targets need an RGB (H, W, 3) frame")
        return detect_markers(arr, int(np.shape(self.config.estimator.points_obj)[0]), self.camera)

    def _features(self, frame_or_features):
        """(pixels (n, 2) finite, visible (n,)) from an image or features."""
        from .vision.features import Detection

        n = int(np.shape(self.config.estimator.points_obj)[0])
        x = frame_or_features
        if isinstance(x, Detection):
            pixels, visible = np.asarray(x.pixels, np.float64), np.asarray(x.visible, bool)
        elif isinstance(x, tuple) and len(x) == 2:
            pixels, visible = np.asarray(x[0], np.float64), np.asarray(x[1], bool)
        else:
            arr = np.asarray(x)
            if arr.dtype == np.uint8 and arr.ndim in (2, 3):
                det = self.detect(arr)
                pixels, visible = det.pixels, det.visible
            elif arr.shape == (n, 2) and np.issubdtype(arr.dtype, np.floating):
                pixels = arr.astype(np.float64)
                visible = np.all(np.isfinite(pixels), -1)
            else:
                raise ValueError(f"frame_or_features must be an (H, W[, 3]) uint8 image, a Detection, (pixels, visible) "
                                 f"or ({n}, 2) pixels with NaN where not seen; got shape {arr.shape} dtype {arr.dtype}")
        if pixels.shape != (n, 2) or visible.shape != (n,):
            raise ValueError(f"frame_or_features: expected {n} features (pixels ({n}, 2), visible ({n},)), got "
                             f"{pixels.shape} and {visible.shape}")
        visible = visible & np.all(np.isfinite(pixels), -1)
        fill = np.array([float(np.asarray(self.camera.cx)), float(np.asarray(self.camera.cy))])
        # Far off the image stays far off in float32 (the frame gate refuses it), never inf.
        return np.where(visible[:, None], np.clip(pixels, -_FAR_PX, _FAR_PX), fill), visible

    # -- the frame --------------------------------------------------------
    def update(self, frame_or_features, joint_positions, timestamp) -> Command:
        """One camera frame -> the [`Command`][jaxvs.runtime.Command] to run until its ``valid_until``.

        Args:
            frame_or_features: an RGB (H, W, 3) or gray (H, W) uint8 image of
                the camera's size, a [`jaxvs.vision.Detection`][jaxvs.vision.features.Detection],
                (pixels (n, 2), visible (n,)) or (n, 2) pixels with NaN where
                not seen [the jaxvs camera's pixels].
            joint_positions: the joints (6,) [m, rad] measured when the frame was taken.
            timestamp: the frame's time [s] (increasing).

        Returns:
            The [`Command`][jaxvs.runtime.Command]: joint velocities and the
                status (a stop, with the reason, whenever the frame cannot be
                trusted: nothing found, a feature that cannot come from the
                target, a non-finite value).

        Raises:
            ValueError: a timestamp that does not increase, or joints of the
                wrong shape or not finite.
        """
        import jax
        import jax.numpy as jnp

        from .sim.posture import camera_twist

        t = _time("timestamp", timestamp)
        if self._last_t is not None and t <= self._last_t:
            raise ValueError(f"timestamp must increase: {t} after {self._last_t}")
        q = np.asarray(joint_positions, np.float64)
        if q.shape != (self.robot.n_joints,):
            raise ValueError(f"joint_positions must be {self.robot.n_joints} values [m, rad] of {self.robot.name!r}, "
                             f"got shape {np.asarray(joint_positions).shape}")
        pixels, visible = self._features(frame_or_features)
        frame = self.frames
        self.frames += 1
        untrusted = joint_problem(self.robot, q, self._last_q, t, self.timeout)
        if untrusted:  # a reading no joint gives: nothing is computed on this frame, and the arm is sent zero
            if self._state is not None:
                # The estimator skips the frame as one the gate refused: the target was seen, so the jump
                # allowance grows at the refused speed only, and the interval is not one the target moved
                # unseen (the next prediction spans one frame; the arm stood over this one).
                st, est = self._state, self._state.estimator
                est = dataclasses.replace(est, refusals=jnp.asarray(est.refusals) + 1, streak=jnp.zeros_like(est.streak))
                self._state = dataclasses.replace(st, pending=jnp.zeros_like(st.pending), pose_rate=jnp.zeros_like(st.pose_rate),
                                                  estimator=est)
                self._inflight = []
                self._stepped = None
                self._step_t = t
            self._last_t = t
            self._last = _zero_command(t, "rejected", frame, n_visible=int(visible.sum()), reason=untrusted)
            return self._last
        self._last_q = (q, t)
        timed_out = self._last_t is not None and t - self._last_t > self.timeout
        self._last_t = t
        if timed_out:
            self.reset()
        dtype = np.dtype(jnp.zeros(()).dtype)  # float32, or float64 under jax_enable_x64
        q_j = np.asarray(q, dtype)
        pix_j = np.asarray(pixels, dtype)
        cold = self._state is None
        if cold:
            if not visible.all():  # cold start needs the whole target
                self._last = _zero_command(t, "stopped" if timed_out else "target lost", frame, n_visible=int(visible.sum()))
                return self._last
            self._state = self._init(self.gains, self.config, jnp.asarray(q_j), pix_j, visible, jax.random.key(0))
            dt = float(self.config.dt)  # the cold start's frame is the loop's first: no interval before it
        else:
            dt = t - self._step_t
        self._step_t = t
        state = dataclasses.replace(self._state, q=jnp.asarray(q_j))
        extra = {}
        if self.latency_frames:  # the command that ran over the last interval was sent latency_frames ago
            flight = self._inflight + [np.asarray(state.pose_rate, np.float64)]  # the last one sent, too
            flight = [np.zeros(6)] * (self.latency_frames + 1 - len(flight)) + flight[-(self.latency_frames + 1):]
            self._inflight = flight[1:]
            state = dataclasses.replace(state, pose_rate=jnp.asarray(flight[0], dtype))
            extra = {"lead": jnp.asarray(self.latency, dtype),
                     "lead_motion": jnp.asarray(np.sum(self._inflight, 0) * float(self.config.dt), dtype)}
        commanded_rate = np.asarray(state.pose_rate, np.float64)  # what the command that ran should have done
        if not cold and self._stepped is not None and self.camera_motion == "measured":
            # The Kalman prediction is told the motion the arm made, from its joint readings (as the simulator
            # tells it the lagged arm's J_cam @ qdot), not the motion commanded: on a lagging or late arm the two
            # differ, and the difference would read as target motion.
            q_prev, pose_prev = self._stepped
            state = dataclasses.replace(state, pose_rate=self._arm_motion(self.config, jnp.asarray(q_prev, dtype),
                                                                          jnp.asarray(pose_prev, dtype),
                                                                          jnp.asarray((q - q_prev) / dt, dtype)))
        world = np.zeros(6, dtype)  # the true target pose is unknown here: only the record's "true" fields use it
        # The nominal interval runs the simulator's own compiled frame step
        # (the numbers of the simulated loop, bit for bit); any other
        # interval is data to the Kalman prediction (a second compile, the
        # first time one comes).
        if abs(dt - float(self.config.dt)) <= 1e-6 * float(self.config.dt):
            new, rec = self._step(self.gains, self.config, state, world, pix_j, visible, **extra)
        else:
            new, rec = self._step(self.gains, self.config, state, world, pix_j, visible, dt=jnp.asarray(dt, dtype), **extra)
        self._response.update(np.asarray(rec.est_pose, np.float64)[:3], commanded_rate[:3] * dt,
                              not cold and bool(np.asarray(rec.measured)))
        self._state = new
        u, qdot, pose, error = (np.asarray(v, np.float64) for v in (rec.u, rec.qdot_command, rec.est_pose, rec.e_est))
        self._stepped = (q, pose)
        n_visible = int(np.sum(np.asarray(rec.visible)))
        code = int(np.asarray(rec.rejected))
        held = dataclasses.replace(new, pending=jnp.zeros_like(new.pending), pose_rate=jnp.zeros_like(new.pose_rate))
        if code in gate_mod.REFUSED:  # impossible features or pose: no motion, and a cold start is undone
            self._state = None if cold else held
            self._last = _zero_command(t, "rejected", frame, pose, error, n_visible, t + self.timeout, gate_mod.reason(code))
            return self._last
        if timed_out:  # the robot stood still: nothing of this frame's command ran
            self._state = held
            self._last = _zero_command(t, "stopped", frame, pose, error, n_visible, t + self.timeout)
            return self._last
        reason = "" if code == gate_mod.ACCEPTED else gate_mod.reason(code)
        if bool(np.asarray(rec.stopped)):
            self._last = _zero_command(t, "target lost", frame, pose, error, n_visible, t + self.timeout, reason)
            return self._last
        status = "coasting" if code == gate_mod.TOO_FEW_FEATURES else "tracking"  # no features: the last motion, briefly
        twist = np.asarray(camera_twist(np.asarray(u, dtype), np.asarray(pose[:3], dtype)), np.float64)
        if not (np.all(np.isfinite(twist)) and np.all(np.isfinite(qdot)) and np.all(np.isfinite(u))):
            self._state = dataclasses.replace(held, controller=state.controller)  # the last check before a command leaves
            self._last = _zero_command(t, "rejected", frame, pose, error, n_visible, t + self.timeout,
                                       gate_mod.reason(gate_mod.NON_FINITE_COMMAND))
            return self._last
        self._last = Command(timestamp=t, status=status, twist=twist, joint_velocities=qdot, u=u, pose=pose,
                             error=error, n_visible=n_visible, valid_until=t + self.timeout, frame=frame, reason=reason)
        return self._last

    @property
    def response(self):
        """The replay check's slope (module docstring; None until the commands varied enough)."""
        return self._response.response

    def command_at(self, now: float) -> Command:
        """The last command while it is valid (``now <= valid_until``), else a zero "stopped" one."""
        now = _time("now", now)
        if self._last is None or now > self._last.valid_until:
            return _zero_command(now, "stopped", self.frames)
        return self._last
