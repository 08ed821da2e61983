"""The paper's loop (Fig. 4) as one pure step and a ``lax.scan`` rollout.

Per frame (T = 1/30 s):

1. true relative pose: the target (world pose from the trajectory) in the
   camera frame of the robot's current joints (forward kinematics);
2. camera: project the markers, add Gaussian pixel noise, visibility mask
   (optionally a dropped frame);
3. estimator: UKO -> KF, told the pose rate the last command caused;
4. controller: error e = (estimated pose - desired) on (x, y, z, A, B), the
   KF's estimate of the target's own motion v_t, SMC command u;
5. camera twist: nu = -u_xyz - omega x p_hat (the camera turns about the
   target, so rotating does not drag x), omega_z = -u_A, omega_y = -u_B;
6. robot: one resolved-rate IK step; the arm follows it at once (the ideal
   arm, the default) or through its servo ([`jaxvs.sim.actuator`][jaxvs.sim.actuator]).

The settings are in [`jaxvs.sim.config`][jaxvs.sim.config], the state and records in
[`jaxvs.sim.records`][jaxvs.sim.records], the task geometry in [`jaxvs.sim.posture`][jaxvs.sim.posture].
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .._carry import tie
from .._validate import check_shape
from ..control import PAPER_SURFACE_SCALE, Gains, controller_surface, hold_state, lyapunov, lyapunov_dot_fd, sliding_surface
from ..estimation import cascade
from ..estimation.gate import NON_FINITE_COMMAND
from ..robot import camera_jacobian, ik_step
from ..robot.kinematics import link_frames
from ..robot.mjx import make_forward_kinematics
from . import actuator, sensor
from .config import SimConfig
from .posture import camera_twist, error_from_pose, pose_rate_from_twist, relative_pose
from .records import Commanded, Estimated, Sensed, SimState, StepRecord, Trace
from .scenarios import Trajectory
from .sensor import Faults
from .._precision import as_default_float, full_precision

__all__ = ["rollout", "step", "sense", "estimate", "control", "actuate", "init", "init_from_pixels", "step_from_pixels",
           "lead_estimate", "trace_from_records", "with_faults", "rollout_batch"]


def _observe(config: SimConfig, rel_pose, key, drop: bool = True, k=0):
    """The simulated camera ([`jaxvs.sim.sensor.observe`][jaxvs.sim.sensor.observe]) with this config's sensor settings."""
    return sensor.observe(config.estimator.camera, config.estimator.points_obj, config.faults, config.pixel_sigma,
                          config.frame_drop_prob, rel_pose, key, drop=drop, k=k)


def with_faults(config: SimConfig, faults: Faults | None) -> SimConfig:
    """``config`` with its ``faults`` replaced (None: unchanged). Works on
    traced values (inside jit / vmap: a batch of fault levels is a vmap of
    this over a stacked [`Faults`][jaxvs.sim.sensor.Faults])."""
    if faults is None:
        return config
    if not isinstance(faults, Faults):
        raise ValueError(f"faults must be a jaxvs.sim.Faults, got {type(faults).__name__}")
    return dataclasses.replace(config, faults=faults)


@full_precision
def init(params, config: SimConfig, trajectory: Trajectory, key, q0=None) -> SimState:
    """Robot at HOME (or q0), estimator cold-started on the first frame (never
    dropped), the controller's state its ``init(params)``. Float inputs are
    cast to the default dtype (float64 under ``jax_enable_x64``)."""
    params, config, trajectory = as_default_float((params, config, trajectory))
    dtype = jnp.asarray(trajectory.world_poses).dtype
    q = jnp.asarray(np.asarray(config.robot.home) if q0 is None else q0, dtype)
    k_obs, key = jax.random.split(key)
    rel = relative_pose(_kinematics(config, q)[0], trajectory.world_poses[0])
    # The loop starts on the first frame in which the target is detected: that
    # frame is never dropped (a cold start without markers has no pose).
    pixels, visible = _observe(config, rel, k_obs, drop=False)
    # Tied to the gains and the trajectory: scan's differentiation and batching rules then process the frame
    # step about once instead of once per carry reached through another (tracing the tuner's gradient 8.1 -> 5.7 s).
    return tie(init_from_pixels(params, config, q, pixels, visible, key), params, trajectory.world_poses)


@full_precision
def init_from_pixels(params, config: SimConfig, q, pixels, visible, key) -> SimState:
    """The loop's state at joints q (6,) with the estimator cold-started on
    the first frame's measured ``pixels`` (n, 2) [px], ``visible`` (n,) and
    the controller's state its ``init(params)``; ``key`` seeds the later
    frames. ([`init`][jaxvs.sim.closed_loop.init] draws the frame from the model
    camera; ``jaxvs.vision`` and ``Servo`` pass measured features.)"""
    q = jnp.asarray(q)
    dtype = q.dtype
    est = cascade.init(config.estimator, jnp.asarray(pixels, dtype), visible)
    pending = jnp.zeros((max(config.latency + config.max_fault_latency, 1), 5), dtype)
    return SimState(q=q, estimator=est, pending=pending, pose_rate=jnp.zeros(6, dtype), key=key, k=jnp.int32(0),
                    e_true_prev=jnp.zeros(5, dtype), joint_velocity=jnp.zeros(6, dtype), stop=actuator.stop_init(dtype),
                    halted=jnp.asarray(False), controller=config.controller.init(params))


def _kinematics(config: SimConfig, q):
    """(T_world_camera (4, 4), camera Jacobian (6, 6)) at q: the DH chain
    evaluated once for both (the MJX backend gives T, the DH chain J)."""
    robot = config.robot
    if config.fk_backend == "dh":
        frames = link_frames(q, robot)
        return frames[-1], camera_jacobian(q, frames, robot)
    return make_forward_kinematics(config.fk_backend, robot.mjcf)(q), camera_jacobian(q, robot=robot)


def camera_motion(config: SimConfig, q, pose, qdot):
    """The rate (6,) of the target's relative pose that joint rates ``qdot``
    at joints ``q`` make, seen from the estimated relative ``pose``: what the
    Kalman prediction is told of the camera's motion (`actuate` computes it
    with the frame's Jacobian; `jaxvs.runtime.Servo` from the measured joints)."""
    return pose_rate_from_twist(pose, _kinematics(config, q)[1] @ qdot)


def sense(config: SimConfig, state: SimState, world_pose) -> Sensed:
    """Steps 1-2 of the frame: the true relative pose from the robot's joints
    (forward kinematics, once) and the target's ``world_pose`` (6,), then the
    simulated camera ([`jaxvs.sim.sensor`][jaxvs.sim.sensor]: noise, faults, drops)."""
    key, k_obs = jax.random.split(state.key)
    T_wc, J_cam = _kinematics(config, state.q)
    rel = relative_pose(T_wc, world_pose)
    pixels, visible = _observe(config, rel, k_obs, k=state.k)
    return Sensed(pixels=pixels, visible=visible, true_relative=rel, camera_jacobian=J_cam, key=key)


def estimate(config: SimConfig, state: SimState, sensed: Sensed, dt=None) -> Estimated:
    """Step 3: the UKO -> KF cascade on the frame's pixels, told the pose rate
    the last executed command caused. ``dt`` [s]: the time since the last
    frame, data (default the nominal ``config.dt``, static: the simulator's
    program).

    With ``config.estimator_gradient == "straight-through"`` the values are
    the same, but derivatives see the estimator as the identity on the pose
    (d pose_est = d true pose; the velocity and the filter's state carry no
    derivative): reverse mode then skips the UKO and KF, the costly part of
    the loop's backward pass (a surrogate gradient, like a straight-through
    estimator; "exact", the default, differentiates through the filter)."""
    dtype = state.q.dtype
    est_state_in, pose_rate = state.estimator, state.pose_rate
    pixels, visible = jnp.asarray(sensed.pixels, dtype), jnp.asarray(sensed.visible, bool)
    if config.estimator_gradient == "straight-through":
        sg = jax.lax.stop_gradient
        est_state_in, pose_rate, pixels = sg(est_state_in), sg(pose_rate), sg(pixels)
    est_state, est = cascade.step(config.estimator, est_state_in, pixels, visible, control=pose_rate, dt=dt)
    if config.estimator_gradient == "straight-through":
        true = jnp.asarray(sensed.true_relative, dtype)
        est = dataclasses.replace(est, pose=est.pose + (true - jax.lax.stop_gradient(true)))  # the value: est.pose, bit for bit
    return Estimated(state=est_state, output=est)


def control(params, config: SimConfig, state: SimState, estimated: Estimated) -> Commanded:
    """Step 4: the error, the configured law's command, the safe stop (no
    motion on a pose never measured or older than ``config.stop_after_lost``
    frames) and the latency queue."""
    est_state, est = estimated.state, estimated.output
    e_est = error_from_pose(est.pose, config.desired_pose)
    v_target = est.velocity[:5]
    relative_velocity = v_target + state.pose_rate[:5]  # the KF's e-dot: target motion + the last command's effect
    ctrl_state, out = config.controller.command(params, state.controller, e_est, v_target,
                                                relative_velocity=relative_velocity,
                                                target_acceleration=est.acceleration[:5])
    if config.command_limit is not None:  # a bound on every controller's command (the runtime's robot limits)
        limit = jnp.asarray(config.command_limit, out.u.dtype)
        clipped = jnp.clip(out.u, -limit, limit)
        out = dataclasses.replace(out, u=clipped, limited=jnp.asarray(out.limited) | (clipped != out.u))
    # The safe stop latches once the target has gone unmeasured for more than
    # stop_after_lost frames, and lets go after reacquire_frames measured ones in a row.
    halted = (est_state.frames_lost > config.stop_after_lost) | (
        jnp.asarray(state.halted) & (jnp.asarray(est_state.streak) < config.reacquire_frames))
    blind = ~jnp.asarray(est_state.measured_once) | halted
    non_finite = ~jnp.all(jnp.isfinite(out.u))  # never executed, never queued
    stop = state.stop if state.stop is not None else actuator.stop_init(e_est.dtype)
    if config.stop_band is None:
        held = jnp.zeros(5, bool)
    else:  # the paper's stop condition: no motion on noise near the desired pose
        stop, held = actuator.stop_step(stop, jnp.where(jnp.isfinite(e_est), e_est, jnp.inf), est.measured,
                                        band=config.stop_band, release=config.stop_release,
                                        filter_time=config.stop_filter, dt=config.dt)
        held = held & ~blind
    u_now = jnp.where(blind | non_finite | held, 0.0, out.u)
    # The controller's state moves only on frames whose command can run (no wind-up).
    ctrl_state = hold_state(state.controller, ctrl_state, blind | non_finite | ~jnp.asarray(est.measured, bool), held)
    if config.max_fault_latency:  # the delay is data: latency + faults.latency frames, a queue of the largest
        n_queue = state.pending.shape[0]
        delay = config.latency + jnp.clip(jnp.asarray(config.faults.latency, jnp.int32), 0, config.max_fault_latency)
        queue = jnp.concatenate([state.pending, u_now[None]])  # queue[n_queue - d]: the command of d frames ago
        u_apply, pending = jnp.take(queue, n_queue - delay, axis=0), queue[1:]
        u_apply, pending = jnp.where(blind, 0.0, u_apply), jnp.where(blind, 0.0, pending)
    elif config.latency == 0:
        u_apply, pending = u_now, state.pending
    else:  # a FIFO of `latency` frames: execute the oldest, queue the new one
        u_apply, pending = state.pending[0], jnp.concatenate([state.pending[1:], u_now[None]])
        # A stop overrides the queue: nothing computed before the loss runs after it.
        u_apply, pending = jnp.where(blind, 0.0, u_apply), jnp.where(blind, 0.0, pending)
    return Commanded(e_est=e_est, v_target=v_target, relative_velocity=relative_velocity, law=out, stopped=blind,
                     u=u_apply, pending=pending, non_finite=non_finite, held=held, stop=stop, halted=halted,
                     controller=ctrl_state)


def actuate(params, config: SimConfig, state: SimState, sensed: Sensed, estimated: Estimated,
            commanded: Commanded) -> tuple[SimState, StepRecord]:
    """Steps 5-6: the camera twist of the command, one resolved-rate IK step
    (the robot holds still while stopped), the motion the robot really made
    (told to the KF next frame); then the frame's record. Returns (state, record)."""
    est, J_cam, blind = estimated.output, sensed.camera_jacobian, commanded.stopped
    twist = camera_twist(commanded.u, est.pose[:3])
    q_ideal, qdot_cmd, ik_info = ik_step(state.q, twist[jnp.array([0, 1, 2, 5, 4])], config.dt, config.ik, camera_jac=J_cam,
                                   robot=config.robot)
    # Stopped, the robot is commanded to stand still (no null-space motion
    # either); so it is once the stop condition holds every axis and no
    # command is left to run (the null space would otherwise keep turning
    # the joints with the camera at rest). A law's command or joint rates
    # that are not finite stop it at once (the last check before motion).
    bad_rates = ~jnp.all(jnp.isfinite(qdot_cmd))
    halt = commanded.non_finite | bad_rates
    at_rest = (jnp.all(commanded.held) & jnp.all(commanded.u == 0)) if commanded.held is not None else False
    qdot_cmd = jnp.where(blind | halt | at_rest, 0.0, qdot_cmd)
    if config.servo_time_constant > 0 or config.acceleration_time > 0:
        q_next, qdot = _servo(config, state, qdot_cmd)
    else:  # the ideal arm: the IK's (speed- and position-limited) step, exactly
        q_next, qdot = jnp.where(blind, state.q, q_ideal), qdot_cmd
    q_next, qdot = jnp.where(halt, state.q, q_next), jnp.where(halt, 0.0, qdot)
    robot_limited = (ik_info.speed_scale < 1.0) | jnp.any(ik_info.at_limit)
    # The camera motion the robot actually made (after speed / joint limits).
    pose_rate = pose_rate_from_twist(est.pose, J_cam @ qdot)  # camera_motion's, with this frame's J_cam
    rel = sensed.true_relative
    e_true = error_from_pose(rel, config.desired_pose)
    # The controller's surface (the paper's S = c (e_dot + lambda e) for SMC):
    # estimated, from the KF's relative velocity, and true, from the true
    # error's rate over the last frame.
    e_prev = e_true if state.e_true_prev is None else state.e_true_prev  # a SimState built without it
    e_dot_true = jnp.where(state.k > 0, (e_true - e_prev) / config.dt, 0.0)
    S_paper = _surface(params, config, commanded.e_est, commanded.relative_velocity)
    S_true = _surface(params, config, e_true, e_dot_true)
    record = StepRecord(
        true_relative=rel,
        est_pose=est.pose,
        est_velocity=est.velocity,
        e_true=e_true,
        e_est=commanded.e_est,
        S=S_paper,
        S_true=S_true,
        S_control=commanded.law.S,
        u=commanded.u,
        limited=commanded.law.limited | robot_limited,
        q=state.q,
        qdot=qdot,
        visible=jnp.asarray(sensed.visible, bool),
        measured=est.measured,
        stopped=blind,
        rejected=jnp.where(commanded.non_finite | bad_rates, NON_FINITE_COMMAND,
                           jnp.asarray(est.rejected, jnp.int32)).astype(jnp.int32),
        held=jnp.zeros(5, bool) if commanded.held is None else commanded.held,
        qdot_command=qdot_cmd,
        controller_state=commanded.controller,
    )
    new_state = SimState(q=q_next, estimator=estimated.state, pending=commanded.pending, pose_rate=pose_rate,
                         key=sensed.key, k=state.k + 1, e_true_prev=e_true, joint_velocity=qdot,
                         stop=commanded.stop if commanded.stop is not None else state.stop, halted=commanded.halted,
                         controller=commanded.controller)
    return new_state, record


def _surface(params, config: SimConfig, e, e_dot):
    """The controller's sliding surface (5,) of (e, e_dot); for a law without
    one, the per-axis signal c (e_dot + e) at the paper's scale c."""
    dtype = jnp.result_type(e)
    S = controller_surface(config.controller, params, e, e_dot)
    if S is None:
        return sliding_surface(e, e_dot, jnp.ones(5, dtype), jnp.asarray(PAPER_SURFACE_SCALE, dtype))
    return jnp.asarray(S, dtype)


def _servo(config: SimConfig, state: SimState, qdot_command):
    """(q_next, qdot): the arm one frame later, its joint rates following the
    command through the servo model ([`jaxvs.sim.actuator.servo_step`][jaxvs.sim.actuator.servo_step];
    the real lag is ``servo_time_constant * faults.servo_lag_scale``),
    never past a position limit."""
    robot, dt = config.robot, config.dt
    dtype = state.q.dtype
    v = jnp.zeros(6, dtype) if state.joint_velocity is None else state.joint_velocity
    tau = jnp.asarray(config.servo_time_constant, dtype) * jnp.asarray(config.faults.servo_lag_scale, dtype)
    v = actuator.servo_step(v, qdot_command, dt, tau, np.asarray(robot.speed) * config.ik.speed_limit_scale,
                            config.acceleration_time)
    lo = jnp.asarray(np.asarray(robot.lower), dtype) + config.ik.limit_margin
    hi = jnp.asarray(np.asarray(robot.upper), dtype) - config.ik.limit_margin
    q_next = jnp.clip(state.q + dt * v, jnp.minimum(lo, state.q), jnp.maximum(hi, state.q))
    return q_next, (q_next - state.q) / dt


@full_precision
def step(params, config: SimConfig, state: SimState, world_pose):
    """One frame of the loop: sense, estimate, control, actuate.

    Args:
        params: the controller's parameters (as for [`rollout`][jaxvs.sim.closed_loop.rollout]).
        config: the loop's [`SimConfig`][jaxvs.sim.config.SimConfig].
        state: the loop's [`SimState`][jaxvs.sim.records.SimState] before the frame
            ([`init`][jaxvs.sim.closed_loop.init] for the first).
        world_pose: the target's world pose (6,) [m, rad] at this frame.

    Returns:
        ``(state, record)``: the state after the frame and its
            [`StepRecord`][jaxvs.sim.records.StepRecord].
    """
    sensed = sense(config, state, world_pose)
    estimated = estimate(config, state, sensed)
    commanded = control(params, config, state, estimated)
    return actuate(params, config, state, sensed, estimated, commanded)


def lead_estimate(estimated: Estimated, lead, motion=None) -> Estimated:
    """The estimate predicted ``lead`` [s] ahead, to the time a command
    computed now will run (a known command latency): the KF's target
    motion (velocity, acceleration) over ``lead`` plus ``motion`` (6,)
    [m, rad], the relative-pose change the commands still in flight until
    then make. The filter's state is unchanged (only the controller sees
    the lead)."""
    est = estimated.output
    lead = jnp.asarray(lead, est.pose.dtype)
    pose = est.pose + est.velocity * lead + 0.5 * est.acceleration * lead**2
    if motion is not None:
        pose = pose + jnp.asarray(motion, est.pose.dtype)
    return dataclasses.replace(estimated, output=dataclasses.replace(est, pose=pose))


@full_precision
def step_from_pixels(params, config: SimConfig, state: SimState, world_pose, pixels, visible, dt=None, lead=None,
                     lead_motion=None):
    """Steps 3-6 of one frame (estimate, control, robot) on measured
    ``pixels`` (n, 2) [px] with ``visible`` (n,) bool: the loop's frame
    after the camera, for features from a real or rendered image. Masked
    pixels must be finite (their value is not used). ``dt`` [s]: the
    measured time since the last frame for the Kalman prediction (data;
    None: the nominal ``config.dt``, the simulator's own program). ``lead``
    [s], ``lead_motion`` (6,): the command latency to compensate and the
    relative-pose change of the commands in flight meanwhile (data; None:
    none): the law acts on the estimate predicted to when its command will
    run ([`lead_estimate`][jaxvs.sim.closed_loop.lead_estimate]); the record's ``est_pose`` stays the frame's.
    Returns (state, record)."""
    T_wc, J_cam = _kinematics(config, state.q)
    sensed = Sensed(pixels=pixels, visible=visible, true_relative=relative_pose(T_wc, world_pose), camera_jacobian=J_cam,
                    key=state.key)
    estimated = estimate(config, state, sensed, dt=dt)
    ahead = estimated if lead is None else lead_estimate(estimated, lead, lead_motion)
    commanded = control(params, config, state, ahead)
    return actuate(params, config, state, sensed, estimated, commanded)


@full_precision
def rollout(params: Gains, config: SimConfig, trajectory: Trajectory, key) -> Trace:
    """Run the loop over the whole trajectory (one ``lax.scan``).

    Pure in its arguments: batch it with ``jax.vmap``, differentiate it with
    ``jax.grad``. Float inputs are cast to the default dtype: float32, or
    float64 under ``jax_enable_x64`` (then the whole loop runs in float64).

    Args:
        params: the controller's parameters ([`Gains`][jaxvs.control.smc.Gains]
            for SMC, [`PBVSGains`][jaxvs.control.pbvs.PBVSGains] for PBVS, a
            user's pytree for a user's controller).
        config: the loop's settings ([`SimConfig`][jaxvs.sim.config.SimConfig],
            e.g. from [`default_sim_config`][jaxvs.sim.config.default_sim_config]).
        trajectory: the target's world poses (N, 6) [m, rad], N >= 2
            ([`jaxvs.sim.scenarios`][jaxvs.sim.scenarios]).
        key: a PRNG key: the pixel noise and dropped frames of this run.

    Returns:
        The run's [`Trace`][jaxvs.sim.records.Trace]: every frame's true and
            estimated pose, errors, surface, command and joints (leading axis N).

    Raises:
        ValueError: ``trajectory.world_poses`` is not (N, 6) with N >= 2.
    """
    check_shape("trajectory.world_poses", trajectory.world_poses, (None, 6))
    if np.shape(trajectory.world_poses)[0] < 2:
        raise ValueError("trajectory.world_poses must hold at least one frame, and 2 for the trace's Lyapunov rate "
                         f"(a finite difference), got {np.shape(trajectory.world_poses)[0]}")
    params, config, trajectory = as_default_float((params, config, trajectory))
    state = init(params, config, trajectory, key)
    _, rec = jax.lax.scan(lambda s, wp: step(params, config, s, wp), state, trajectory.world_poses)
    return trace_from_records(config, rec)


@full_precision
def rollout_batch(params, config: SimConfig, trajectories: Trajectory, keys, faults: Faults | None = None) -> Trace:
    """B runs of the loop, ``jax.vmap(rollout)`` computed as one ``lax.scan``
    over frames of the vmapped frame step: the same values (each run's
    trace is its `rollout`'s, to float rounding), in a program XLA compiles
    a little faster (the tuner's forward program of 16 runs x 120 frames:
    15.3 s against 18.3 s on 2 cores; its gradient program did not gain).

    Args:
        params: the controller's parameters, shared by every run.
        config: the loop's [`SimConfig`][jaxvs.sim.config.SimConfig].
        trajectories: a batched [`Trajectory`][jaxvs.sim.scenarios.Trajectory]
            (world_poses (B, N, 6)).
        keys: (B,) PRNG keys, one per run.
        faults: one [`Faults`][jaxvs.sim.sensor.Faults] per run (leaves with a
            leading axis B), or None for ``config.faults`` in every run.

    Returns:
        The runs' [`Trace`][jaxvs.sim.records.Trace] (leading axes (B, N)).
    """
    check_shape("trajectories.world_poses", trajectories.world_poses, (None, None, 6))
    params, config, trajectories = as_default_float((params, config, trajectories))
    if faults is None:
        configs, axis = config, None
    else:
        configs, axis = jax.vmap(lambda f: with_faults(config, f))(faults), 0
    states = jax.vmap(init, in_axes=(None, axis, 0, 0))(params, configs, trajectories, keys)
    frame = jax.vmap(step, in_axes=(None, axis, 0, 0))
    _, rec = jax.lax.scan(lambda s, wp: frame(params, configs, s, wp), states, jnp.swapaxes(trajectories.world_poses, 0, 1))
    rec = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), rec)
    return jax.vmap(lambda r: trace_from_records(config, r))(rec)


def trace_from_records(config: SimConfig, records: StepRecord) -> Trace:
    """A [`Trace`][jaxvs.sim.records.Trace] from stacked per-step records (a [`StepRecord`][jaxvs.sim.records.StepRecord]
    whose fields have the leading axis N): adds V, V-dot."""
    fields = {f.name: getattr(records, f.name) for f in dataclasses.fields(StepRecord)}
    return Trace(V=lyapunov(records.S), V_dot=lyapunov_dot_fd(records.S, config.dt), **fields)
