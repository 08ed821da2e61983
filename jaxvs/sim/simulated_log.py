"""A simulated run logged as the servo runtime logs a real one ([`jaxvs.servo_log.ServoLog`][jaxvs.servo_log.ServoLog])."""

from __future__ import annotations

import numpy as np

import jax
import jax.numpy as jnp

from .._precision import as_default_float, full_precision
from ..estimation import gate
from ..robot import ik_step
from ..servo_log import STATUSES, ServoLog
from . import closed_loop as cl
from .posture import camera_twist
from .config import SimConfig
from .scenarios import Trajectory
from .sensor import Faults

__all__ = ["record_log"]


def _sent_command(config: SimConfig, state, sensed, estimated, commanded):
    """The joint velocities (6,) a runtime sends after this frame: the IK of
    the command computed now (before the arm's latency), at the joints the
    frame was taken at; zero while stopped, held at rest or not finite."""
    n_queue = config.latency + config.max_fault_latency
    u_now = commanded.pending[-1] if n_queue else commanded.u
    twist = camera_twist(u_now, estimated.output.pose[:3])
    _, qdot, _ = ik_step(state.q, twist[jnp.array([0, 1, 2, 5, 4])], config.dt, config.ik,
                         camera_jac=sensed.camera_jacobian, robot=config.robot)
    at_rest = jnp.all(commanded.held) & jnp.all(u_now == 0) if commanded.held is not None else False
    zero = commanded.stopped | commanded.non_finite | at_rest | ~jnp.all(jnp.isfinite(qdot))
    return jnp.where(zero, 0.0, qdot)


@full_precision
def _record(params, config: SimConfig, trajectory: Trajectory, key):
    params, config, trajectory = as_default_float((params, config, trajectory))
    state = cl.init(params, config, trajectory, key)

    def frame(s, wp):
        sensed = cl.sense(config, s, wp)
        estimated = cl.estimate(config, s, sensed)
        commanded = cl.control(params, config, s, estimated)
        sent = _sent_command(config, s, sensed, estimated, commanded)
        new, rec = cl.actuate(params, config, s, sensed, estimated, commanded)
        return new, (sensed.pixels, sensed.visible, s.q, sent, rec.qdot_command, rec.stopped, rec.rejected)

    _, out = jax.lax.scan(frame, state, trajectory.world_poses)
    return out


_record_jit = jax.jit(_record)


def record_log(params, config: SimConfig, trajectory: Trajectory, key, faults: Faults | None = None) -> ServoLog:
    """One simulated run (``params``, ``config`` with ``faults``, the target
    on ``trajectory``, noise from ``key``) as a [`ServoLog`][jaxvs.servo_log.ServoLog]: per frame
    the pixels the (real, faulty) camera saw, the joints at the frame, the
    joint velocities sent after it (the IK of the law's command at that
    frame, as the arm ran it ``config.latency + faults.latency`` frames
    later, before its servo lag) and the runtime's status. ``faults`` holds
    one run's values (scalars). Timestamps are
    ``k * config.dt``; the camera, markers and robot are the model's."""
    config = cl.with_faults(config, faults)
    if faults is not None and int(np.max(np.asarray(faults.latency))) > config.max_fault_latency:
        raise ValueError(f"faults.latency ({faults.latency}) exceeds config.max_fault_latency ({config.max_fault_latency}): "
                         f"the command queue is sized by it")
    pixels, visible, q, sent, ran, stopped, rejected = jax.device_get(_record_jit(params, config, trajectory, key))
    # The command computed after frame k runs `delay` frames later; a real arm
    # runs the joint velocities it was sent, so the log holds those the
    # simulated arm ran then (its task-space queue takes the IK at the joints
    # it runs at); the last `delay` frames' commands never ran: their IK at
    # the frame's joints.
    delay = int(config.latency) + int(np.asarray(config.faults.latency))
    sent = np.concatenate([np.asarray(ran)[delay:], np.asarray(sent)[len(sent) - delay:]]) if delay else np.asarray(ran)
    refused = np.isin(np.asarray(rejected), np.asarray(gate.REFUSED))
    unseen = np.asarray(rejected) == gate.TOO_FEW_FEATURES
    status = np.where(refused, STATUSES[3], np.where(np.asarray(stopped), STATUSES[1],
                                                     np.where(unseen, STATUSES[4], STATUSES[0])))
    n = np.asarray(pixels).shape[0]
    return ServoLog(t=np.arange(n) * float(config.dt), pixels=np.asarray(pixels, np.float64),
                    visible=np.asarray(visible, bool), joints=np.asarray(q, np.float64),
                    commands=np.asarray(sent, np.float64), camera=ServoLog.camera_fields(config.estimator.camera),
                    points_obj=np.asarray(config.estimator.points_obj, np.float64), robot=config.robot.name,
                    dt=float(config.dt), status=status, source="jaxvs.sim.record_log")
