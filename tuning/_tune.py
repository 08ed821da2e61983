"""Gradient tuning of per-axis (lambda, beta0, eps) through the batched closed loop.

The optimizer sees only :class:`jaxvs.control.RawGains` (softplus), so every
iterate satisfies beta = phi + beta0 + margin >= phi + beta0; phi is fixed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxvs import control as C
from jaxvs import sim
from jaxvs.camera import PAPER_FRAME_RATE
from jaxvs.io import MAX_GAIN, load_camera, read_camera_file
from jaxvs.sim import scenarios as S
from jaxvs.sim.monte_carlo import batch_mesh, shard_batch
from jaxvs.sim import limits as command_limits_mod
from jaxvs.sim.mismatch import (NO_MISMATCH, PEAK_SPEED, REST_RAMP, TEST_MISMATCH, TRAIN_MISMATCH, Mismatch, come_to_rest,
                                frames_needed, speed_up)

from ._checkpoint import (CAMERA_HASH_KEYS, CHECKPOINT_VERSION, checkpoint_identity, identity_differences,  # noqa: F401
                          load_checkpoint, save_checkpoint)
from ._objective import (FAILURE_WINDOW, NORM_FLOOR, OBJECTIVES, RUN_CAP, TERMS, U_REF, ObjectiveWeights,  # noqa: F401
                         objective, objective_jit, objective_run_terms, objective_run_terms_jit, objective_terms,
                         objective_terms_jit, physical, run_cost_bound, saturate, weighted)

# The names these had when they lived here (kept importable).
_CAMERA_HASH_KEYS, _checkpoint_identity, _differences = CAMERA_HASH_KEYS, checkpoint_identity, identity_differences
_load_checkpoint, _save_checkpoint = load_checkpoint, save_checkpoint

#: Which command limits bound beta (TuneConfig.command_bound).
COMMAND_BOUNDS = ("robot+camera", "robot", "camera")

__all__ = ["ObjectiveWeights", "TuneConfig", "objective", "objective_jit", "objective_terms", "objective_terms_jit", "make_dataset",
           "objective_run_terms", "saturate", "run_cost_bound", "OBJECTIVES", "RUN_CAP", "TuningWarning",
           "make_problem", "TuningProblem", "gain_limits", "tune", "TuneResult", "TuneStep", "config_hash", "concrete_gains",
           "TERMS", "take_runs", "make_sets", "NO_MISMATCH", "TRAIN_MISMATCH", "TEST_MISMATCH"]



#: The target's rest at the end of each run by default (``TuneConfig.final_rest``
#: None) [s]: 1 s to converge after it stops, then the 0.5 s the success band
#: is judged on (``MetricsConfig.final_window``).
DEFAULT_FINAL_REST = 1.5
#: Runs shorter than this [s] keep the target moving to the end by default.
MIN_RESTING_DURATION = 3.0

#: Largest seed a TuneConfig takes (the validation and test sets use seed +
#: 1000 and + 2000; JAX keys take 32-bit seeds without x64).
MAX_SEED = 2**30


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """Everything a tuning run depends on (hashed into the exported file).

    Training, validation and held-out test sets are random smooth target
    trajectories (Exp. I-like starts, then motion within 0.8 phi) with
    independent keys; each run has its own noise seed. ``duration`` [s] is the
    horizon; ``batch`` trajectories per optimizer step; Adam with global-norm
    clipping and a cosine learning-rate schedule; validation every
    ``validate_every`` steps with early stop after ``patience`` validations
    without improvement; a checkpoint every ``checkpoint_every`` steps.
    ``controller="pbvs"`` tunes the classical PBVS gains (lambda_0,
    lambda_inf, lambda_slope from ViSP's adaptive defaults) with the same
    objective (no Lyapunov term: PBVS has no sliding surface) and budget.
    ``sensing``: the sensing preset trained on (:data:`jaxvs.sim.SENSING`); ``arm``: the
    simulated arm (:data:`jaxvs.sim.ARMS`; the paper's by default, whatever the law).
    ``devices``: shard each minibatch over that many local devices (the
    gradient's mean is all-reduced by XLA); None: the default device.
    ``float64``: run the loop and its gradient in float64 (default float32:
    the same runs, the simulator draws its noise in float32 in both, and the
    gradients agree in direction to a cosine of >= 0.99; docs/numerics.md).

    Robust tuning: ``mismatch`` (a :class:`jaxvs.sim.Mismatch`; default
    :data:`~jaxvs.sim.mismatch.TRAIN_MISMATCH`, whose ranges
    ``TRAIN_MISMATCH.describe()`` gives in words)
    is drawn once per training and validation run; ``NO_MISMATCH`` tunes on
    the nominal model. ``test_mismatch`` is the held-out mismatch set's
    (wider and shifted, never trained on).

    Executable gains: every iterate keeps phi + beta0 <= beta <= beta_max;
    ``beta_max`` (5 numbers, m/s and rad/s) or, if None, the command limits
    of the robot and camera (:func:`jaxvs.sim.command_limits` with
    ``robot_margin`` and ``max_image_motion`` [px per frame];
    ``command_bound`` "robot+camera", "robot" or "camera" picks which). With
    ``discrete_condition`` (sat switch) the sampled-data margin at 30 Hz
    stays >= ``min_discrete_margin`` (:class:`jaxvs.control.GainLimits`).
    ``normalize``: divide each objective term by its Table-1 value on the
    training set (:class:`ObjectiveWeights`). ``gradient``: how the
    optimizer's derivatives pass the estimator (``SimConfig.estimator_gradient``):
    "straight-through" (default: the estimate's derivative is the true
    pose's, so the backward pass skips the UKO and KF; a surrogate gradient,
    1.6x a forward pass instead of 4.9x) or "exact"; objective values are
    the same either way. ``camera``: a camera file (``jaxvs calibrate``,
    :func:`jaxvs.io.load_camera`) the loop's camera and estimator use
    instead of the paper camera (None). ``objective``: "bounded" (default:
    each run's normalized terms saturate at :data:`RUN_CAP` times Table 1's
    mean, so a lost or diverged run adds at most :func:`run_cost_bound` / n
    to the mean; :func:`saturate`) or "mean-square" (the plain means of the
    terms, the objective before the bounded one: one 30 cm divergence
    outweighs every other run). ``final_rest``: seconds at the end of every
    run (training, validation and held-out) with the target at rest
    (:func:`jaxvs.sim.mismatch.come_to_rest`: it slows to a stop over
    :data:`~jaxvs.sim.mismatch.REST_RAMP` s first), so that the success band,
    Exp. I's acceptance bounds for a target at rest, is judged at rest; None
    (default): :data:`DEFAULT_FINAL_REST` on runs of at least
    :data:`MIN_RESTING_DURATION` s, none on shorter ones (:attr:`rest`); 0:
    moving to the end (the runs before the rest existed). ``model``: an
    identified model's file (``jaxvs identify``,
    :class:`jaxvs.identify.IdentifiedModel`): the training and held-out
    mismatch are centred on it, with widths from its intervals
    (:meth:`~jaxvs.identify.IdentifiedModel.to_mismatch`; what it did not
    identify keeps ``mismatch``'s / ``test_mismatch``'s range)."""

    train_runs: int = 48
    val_runs: int = 16
    test_runs: int = 64
    duration: float = 4.0
    batch: int = 12
    steps: int = 60
    learning_rate: float = 0.4
    clip_norm: float = 1.0
    validate_every: int = 10
    patience: int = 4
    checkpoint_every: int = 20
    seed: int = 0
    phi: float = 0.1
    law: str = "implicit"
    switch: str = "sat"
    float64: bool = False
    controller: str = "smc"
    devices: int | None = None
    weights: ObjectiveWeights = ObjectiveWeights()
    sensing: str = sim.DEFAULT_SENSING
    arm: str = sim.DEFAULT_ARM
    mismatch: Mismatch = TRAIN_MISMATCH
    test_mismatch: Mismatch = TEST_MISMATCH
    beta_max: tuple | None = None
    command_bound: str = "robot+camera"
    robot_margin: float = command_limits_mod.ROBOT_MARGIN
    max_image_motion: float = command_limits_mod.MAX_IMAGE_MOTION
    discrete_condition: bool = True
    min_discrete_margin: float = 0.5
    normalize: bool = True
    gradient: str = "straight-through"
    camera: str | None = None
    objective: str = "bounded"
    final_rest: float | None = None
    model: str | None = None

    @property
    def rest(self) -> float:
        """Seconds at the end of each run with the target at rest: ``final_rest``,
        or with None :data:`DEFAULT_FINAL_REST` on runs of at least
        :data:`MIN_RESTING_DURATION` s and none on shorter ones."""
        if self.final_rest is not None:
            return float(self.final_rest)
        return DEFAULT_FINAL_REST if self.duration >= MIN_RESTING_DURATION else 0.0

    def __post_init__(self):
        for name in ("train_runs", "val_runs", "test_runs", "batch", "steps", "validate_every", "patience", "checkpoint_every"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"TuneConfig.{name} must be an integer >= 1, got {v!r}")
        for name in ("duration", "learning_rate", "clip_norm", "phi"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
                raise ValueError(f"TuneConfig.{name} must be a positive finite number, got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed <= MAX_SEED:
            raise ValueError(f"TuneConfig.seed must be an integer in [0, {MAX_SEED}], got {self.seed!r}")
        v = self.final_rest
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0):
            raise ValueError(f"TuneConfig.final_rest must be None or a finite number of seconds >= 0, got {v!r}")
        if v and _rest_frames(self) + round(REST_RAMP * PAPER_FRAME_RATE) > round(self.duration * PAPER_FRAME_RATE) - 2:
            raise ValueError(f"TuneConfig.final_rest ({v} s) plus the {REST_RAMP} s the target takes to stop must leave "
                             f"part of the duration ({self.duration} s) moving")
        if round(self.duration * PAPER_FRAME_RATE) < 2 or self.duration > 3600:
            raise ValueError(f"TuneConfig.duration must give at least 2 frames at 30 fps and at most an hour, got {self.duration!r} s")
        for name, most in (("train_runs", 10**6), ("val_runs", 10**6), ("test_runs", 10**6), ("steps", 10**6), ("batch", 10**6)):
            if getattr(self, name) > most:
                raise ValueError(f"TuneConfig.{name} must be at most {most}, got {getattr(self, name)!r}")
        if not isinstance(self.float64, bool):
            raise ValueError(f"TuneConfig.float64 must be true or false, got {self.float64!r}")
        for name in ("law", "switch", "controller", "sensing", "arm"):
            if not isinstance(getattr(self, name), str):
                raise ValueError(f"TuneConfig.{name} must be a string, got {getattr(self, name)!r}")
        if not isinstance(self.weights, ObjectiveWeights):
            raise ValueError(f"TuneConfig.weights must be ObjectiveWeights, got {self.weights!r}")
        if self.devices is not None:
            if isinstance(self.devices, bool) or not isinstance(self.devices, int) or self.devices < 1:
                raise ValueError(f"TuneConfig.devices must be None or an integer >= 1, got {self.devices!r}")
            if self.batch % self.devices:
                raise ValueError(f"TuneConfig.batch ({self.batch}) must be a multiple of devices ({self.devices})")
        if self.batch > self.train_runs:
            raise ValueError(f"TuneConfig.batch ({self.batch}) cannot exceed train_runs ({self.train_runs})")
        C.SMCConfig(law=self.law, switch=self.switch)  # validates the names
        if self.controller not in sim.closed_loop.CONTROLLERS:
            raise ValueError(f"TuneConfig.controller must be one of {sim.closed_loop.CONTROLLERS}, got {self.controller!r}")
        if self.sensing not in sim.SENSING:
            raise ValueError(f"TuneConfig.sensing must be one of {tuple(sim.SENSING)}, got {self.sensing!r}")
        if self.arm not in sim.ARMS:
            raise ValueError(f"TuneConfig.arm must be one of {tuple(sim.ARMS)}, got {self.arm!r}")
        for name in ("mismatch", "test_mismatch"):
            if not isinstance(getattr(self, name), Mismatch):
                raise ValueError(f"TuneConfig.{name} must be a jaxvs.sim.Mismatch, got {getattr(self, name)!r}")
        if self.command_bound not in COMMAND_BOUNDS:
            raise ValueError(f"TuneConfig.command_bound must be one of {COMMAND_BOUNDS}, got {self.command_bound!r}")
        for name, hi in (("robot_margin", 1.0), ("max_image_motion", 1e4)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or not 0 < v <= hi:
                raise ValueError(f"TuneConfig.{name} must be in (0, {hi}], got {v!r}")
        for name in ("discrete_condition", "normalize"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"TuneConfig.{name} must be true or false, got {getattr(self, name)!r}")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"TuneConfig.objective must be one of {OBJECTIVES}, got {self.objective!r}")
        if self.gradient not in sim.closed_loop.ESTIMATOR_GRADIENTS:
            raise ValueError(f"TuneConfig.gradient must be one of {sim.closed_loop.ESTIMATOR_GRADIENTS}, got {self.gradient!r}")
        if self.camera is not None:
            if not isinstance(self.camera, str):
                raise ValueError(f"TuneConfig.camera must be None or a camera file's path, got {self.camera!r}")
            try:
                load_camera(self.camera)
            except (OSError, ValueError) as exc:
                raise ValueError(f"TuneConfig.camera: {exc}") from exc
        if self.model is not None:
            if not isinstance(self.model, str):
                raise ValueError(f"TuneConfig.model must be None or an identified model file's path, got {self.model!r}")
            from jaxvs.identify import IdentifiedModel

            try:
                identified = IdentifiedModel.load(self.model)
            except (OSError, ValueError) as exc:
                raise ValueError(f"TuneConfig.model: {exc}") from exc
            loop = sim.default_sim_config(sensing=self.sensing, arm=self.arm)
            try:  # idempotent: a mismatch centred on the model stays so under dataclasses.replace
                object.__setattr__(self, "mismatch", identified.to_mismatch(self.mismatch, loop))
                object.__setattr__(self, "test_mismatch", identified.to_mismatch(self.test_mismatch, loop))
            except ValueError as exc:
                raise ValueError(f"TuneConfig.model: {self.model}: its ranges do not fit a mismatch: {exc}") from exc
        v = self.min_discrete_margin
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or not 0 <= v < 1:
            raise ValueError(f"TuneConfig.min_discrete_margin must be in [0, 1), got {v!r}")
        if self.beta_max is not None:
            bm = self.beta_max
            if (not isinstance(bm, (tuple, list)) or len(bm) != 5
                    or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not np.isfinite(x) or x <= 0 for x in bm)):
                raise ValueError(f"TuneConfig.beta_max must be None or 5 positive finite numbers (x, y, z, A, B), got {bm!r}")
            if any(x > MAX_GAIN for x in bm):  # the gains file could not hold the gains tuned inside it
                raise ValueError(f"TuneConfig.beta_max must be at most {MAX_GAIN:g} on every axis (what a gains file "
                                 f"holds, jaxvs.io.MAX_GAIN), got {bm!r}")
            object.__setattr__(self, "beta_max", tuple(float(x) for x in bm))
            if self.controller == "smc":
                C.GainLimits(beta_max=self.beta_max).check(self.phi, name="TuneConfig.beta_max")


def config_hash(config: TuneConfig) -> str:
    """sha256 of the config's JSON (first 16 hex digits)."""
    fields = dataclasses.asdict(config)
    fields.pop("devices")  # where it runs does not change the result
    for name in ("mismatch", "test_mismatch"):  # no servo-lag range: the hash configs had before it existed
        if tuple(fields[name].get("servo_lag", (1.0, 1.0))) == (1.0, 1.0):
            fields[name].pop("servo_lag", None)
        if not fields[name].get("focal_centre"):  # no centres: the hash configs had before they existed
            fields[name].pop("focal_centre", None)
        if not any(fields[name].get("mount_centre", ())):
            fields[name].pop("mount_centre", None)
    if config.objective == "mean-square":
        fields.pop("objective")  # the objective configs had before the bounded one existed
    fields["final_rest"] = config.rest
    if not config.rest:
        fields.pop("final_rest")  # targets moving to the end: the runs configs had before the rest existed
    if config.model is None:
        fields.pop("model")  # the hash configs had before identified models existed
    else:  # the model's values (the mismatch they centre is hashed too), not the file's name
        from jaxvs.identify import IdentifiedModel

        fields["model"] = IdentifiedModel.load(config.model).as_dict()["parameters"]
    if config.camera is None:
        fields.pop("camera")  # the paper camera: the hash configs had before camera files existed
    else:  # the camera's parameters, not the file's name
        fields["camera"] = {k: v for k, v in read_camera_file(config.camera).items() if k in CAMERA_HASH_KEYS}
    text = json.dumps(fields, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


#: Trajectories per call of the scenario generator: every run set is built
#: in calls of this size (the last one padded), so one compile serves them all.
SET_CHUNK = 16


def make_dataset(n: int, seed: int, duration: float, dtype=np.float32, robot=None):
    """n random smooth trajectories and n noise keys from ``seed`` (placed
    for ``robot``'s camera at its HOME, :func:`jaxvs.sim.scenarios.for_robot`).
    Built in calls of :data:`SET_CHUNK` trajectories (each trajectory is a
    function of its own key only)."""
    k_traj, k_noise = jax.random.split(jax.random.key(seed))
    steps = int(round(duration * PAPER_FRAME_RATE))
    keys = jax.random.split(k_traj, n)
    parts = []
    for a in range(0, n, SET_CHUNK):
        idx = np.arange(a, a + SET_CHUNK)
        real = int(np.sum(idx < n))
        idx[real:] = 0  # the last call is padded with the first key's trajectory, dropped below
        parts.append(jax.tree_util.tree_map(lambda x: np.asarray(x)[:real], S.random_smooth_batch(keys[idx], steps)))
    trajs = jax.tree_util.tree_map(lambda *x: np.concatenate(x), *parts)
    if robot is not None:
        trajs = S.for_robot(trajs, robot)
    trajs = jax.tree_util.tree_map(lambda x: np.asarray(x, dtype), trajs)
    return trajs, jax.random.split(k_noise, n)


def initial_gains(config: "TuneConfig", controller=None):
    """Where tuning starts: Table 1 (SMC), ViSP's adaptive gain (PBVS), or a
    controller object's ``initial_params()``."""
    if controller is not None:
        return controller.initial_params()
    return C.VISP_ADAPTIVE if config.controller == "pbvs" else C.paper_gains(config.switch)


def _fault_capacity(config: "TuneConfig") -> int:
    return max(config.mismatch.max_latency, config.test_mismatch.max_latency)


def sim_config_for(config: "TuneConfig", dtype=np.float32, controller=None, robot=None):
    extra = {} if robot is None else {"robot": robot}
    if config.camera is not None:
        extra["camera"] = load_camera(config.camera)
    return sim.default_sim_config(law=config.law, switch=config.switch,
                                  controller=config.controller if controller is None else controller,
                                  sensing=config.sensing, arm=config.arm, desired_pose=S.DESIRED_POSE.astype(dtype),
                                  max_fault_latency=_fault_capacity(config), estimator_gradient=config.gradient, **extra)


def gain_limits(config: "TuneConfig", controller=None, robot=None):
    """(GainLimits, CommandLimits or None) of a config: beta_max from
    ``config.beta_max`` or the robot's and camera's command limits, the
    sampled-data cap for the sat switch; (None, None) for PBVS and custom
    controllers (no switching gain). ValueError naming ``beta_max`` where
    phi + beta0 cannot fit under it."""
    if controller is not None or config.controller != "smc":
        return None, None
    cmd = None
    sim_config = sim_config_for(config, robot=robot)
    if config.beta_max is not None:
        beta_max = config.beta_max
    else:
        cmd = sim.command_limits(sim_config, robot_margin=config.robot_margin, max_image_motion=config.max_image_motion)
        beta_max = {"robot+camera": cmd.beta_max, "robot": cmd.robot, "camera": cmd.camera}[config.command_bound]
    dt = 1.0 / PAPER_FRAME_RATE if (config.discrete_condition and config.switch == "sat") else None
    # The condition allows for the simulated arm's own latency and servo lag
    # (config.arm: the paper's by default, for every law).
    limits = C.GainLimits(beta_max=beta_max, dt=dt, law=config.law, min_margin=config.min_discrete_margin,
                          latency=sim_config.latency, servo_time_constant=sim_config.servo_time_constant)
    limits.check(config.phi, name="beta_max (TuneConfig.beta_max or the robot's and camera's command limits)")
    return limits, cmd


def concrete_gains(gains):
    """The same gains (any parameter pytree) with float64 NumPy leaves (exact export)."""
    return jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), gains)


class TuningWarning(UserWarning):
    """Tuning ran but did not do what it is for (validation never improved)."""


@dataclasses.dataclass
class TuneResult:
    """gains: the best (by validation) physical gains; history: per-step
    training loss ("train"), (step, validation loss) pairs ("val") and
    (step, min over axes of beta - phi - beta0) at each validation
    ("condition": the Lyapunov condition's slack, >= 0 throughout); steps_run
    (optimizer steps taken in all, resumed ones included); stopped_early
    (patience ran out); diverged (the loss or the updated raw gains became
    non-finite: the run stopped there, that step was discarded, and gains
    are the best validated before it). normalization: each term's value at
    the starting gains on the training set (what the objective divides by;
    None without ``normalize``); limits: the :class:`~jaxvs.control.GainLimits`
    the gains were kept in (None for PBVS), command_limits: the robot's and
    camera's :class:`~jaxvs.sim.CommandLimits` they came from (None if
    ``beta_max`` was given). improved: whether any validation beat the
    start's (False: ``gains`` are the starting gains, and ``warnings``
    says so; a :class:`TuningWarning` was issued)."""

    gains: C.Gains
    initial_gains: C.Gains
    history: dict
    steps_run: int
    stopped_early: bool
    diverged: bool = False
    normalization: dict | None = None
    limits: object = None
    command_limits: object = None
    problem: object = dataclasses.field(default=None, repr=False)
    improved: bool = True
    warnings: tuple = ()


def _finite(raw, phi, controller=None, limits=None) -> bool:
    """Whether raw gains and the physical gains they map to are all finite."""
    leaves = jax.tree_util.tree_leaves(raw)
    if not all(np.all(np.isfinite(np.asarray(x))) for x in leaves):
        return False
    try:
        g = physical(jax.tree_util.tree_map(np.asarray, raw), phi, controller, limits)
    except ValueError:  # the gains' own validation: a value overflowed
        return False
    return all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(g))


def _condition_margin(raw, phi, controller=None, limits=None) -> float:
    """min over axes of beta - (phi + beta0) for the current iterate (>= 0 by
    construction; NaN for gains without that condition, PBVS's)."""
    g = physical(raw, phi, controller, limits)
    if not isinstance(g, C.Gains):
        return float("nan")
    return float(np.min(np.asarray(g.beta) - (np.asarray(g.phi) + np.asarray(g.beta0))))


def _discrete_margin(raw, phi, limits) -> float:
    """min over axes of the sampled-data margin of the iterate (NaN without a discrete cap)."""
    if limits is None or limits.dt is None:
        return float("nan")
    return float(np.min(limits.margin(physical(jax.tree_util.tree_map(np.asarray, raw), phi, None, limits))))


def _rest_frames(config: "TuneConfig") -> int:
    """Frames at the end of each run with the target still (``TuneConfig.rest``)."""
    return int(round(config.rest * PAPER_FRAME_RATE))


def _mismatch_data(mismatch: Mismatch, n: int, seed: int, duration: float, dtype, robot=None, top_speed=None, rest_frames=0):
    """(trajectories, keys, one Faults per run) of a run set: random smooth
    trajectories played at the drawn target speeds (:func:`~jaxvs.sim.speed_up`).
    ``top_speed``: the fastest speed factor of any set built alongside (the
    source trajectories' length depends on it only, so every set and seed
    has the same source shapes: one compile of the generator)."""
    faults, speed = mismatch.sample(jax.random.key(seed + 7919), n, dtype)
    n_steps = int(round(duration * PAPER_FRAME_RATE))
    top = max(mismatch.target_speed[1] / PEAK_SPEED, 1.0) if top_speed is None else top_speed
    long_duration = frames_needed(n_steps, top) / PAPER_FRAME_RATE
    trajs, keys = make_dataset(n, seed, long_duration, dtype, robot)
    return come_to_rest(speed_up(trajs, speed, n_steps), rest_frames), keys, faults


def make_sets(config: TuneConfig, dtype=np.float32, robot=None) -> dict:
    """The four run sets of a config, each (trajectories, keys, faults):
    "train" and "val" (seeds ``seed``, ``seed + 1000``) with the training
    mismatch drawn per run, "test" (``seed + 2000``) nominal and
    "test_mismatch" (``seed + 3000``) with ``config.test_mismatch``; all
    disjoint."""
    out = {}
    top = max(config.mismatch.target_speed[1] / PEAK_SPEED, config.test_mismatch.target_speed[1] / PEAK_SPEED, 1.0)
    for name, n, offset, mm in (("train", config.train_runs, 0, config.mismatch), ("val", config.val_runs, 1000, config.mismatch),
                                ("test", config.test_runs, 2000, NO_MISMATCH),
                                ("test_mismatch", config.test_runs, 3000, config.test_mismatch)):
        out[name] = _mismatch_data(mm, n, config.seed + offset, config.duration, dtype, robot, top, _rest_frames(config))
    return out


def take_runs(data, idx):
    """Runs ``idx`` (indices or a slice) of every leaf of a run set's pytree."""
    return jax.tree_util.tree_map(lambda x: x[idx], data)


@dataclasses.dataclass
class TuningProblem:
    """One config's tuning problem, shared by the gradient tuner and the
    gradient-free baselines: the simulation (``sim_config``), the
    parametrization (``limits``, ``controller``), the run sets
    (:func:`make_sets`), the starting gains (``start``: the initial gains
    brought inside ``limits``) and the terms' normalization (``norm``)."""

    config: TuneConfig
    dtype: type
    sim_config: object
    controller: object
    limits: object
    command_limits: object
    initial: object
    start: object
    norm: np.ndarray | None
    run_objective: object = None
    robot: object = None
    _sets: dict | None = None

    @property
    def sets(self) -> dict:
        """The run sets (:func:`make_sets`), built on first use (so a
        checkpoint from another run is refused before anything compiles)."""
        if self._sets is None:
            self._sets = make_sets(self.config, self.dtype, self.robot)
        return self._sets

    def physical(self, raw):
        return physical(raw, self.config.phi, self.controller, self.limits)

    def to_raw(self, gains):
        if self.limits is not None:
            return self.limits.to_raw(gains)
        return gains.to_raw() if self.controller is None else self.controller.to_raw(gains)

    def raw0(self):
        return self.raw_of(self.start)

    _DEFAULT = object()

    def run_terms(self, raw, name: str, limits=_DEFAULT) -> np.ndarray:
        """Each run's raw terms (n, 6) of raw gains on run set ``name``, in
        validation-sized chunks (the validation's compiled program).
        ``limits``: the parametrization (default this problem's)."""
        limits = self.limits if limits is TuningProblem._DEFAULT else limits
        trajs, keys, faults = self.sets[name]
        n, step = int(keys.shape[0]), self.config.val_runs
        chunks = [(i, i + step) for i in range(0, n, step)] if n % step == 0 else [(0, n)]
        return np.concatenate([np.asarray(objective_run_terms_jit(raw, self.sim_config, take_runs(trajs, slice(a, b)), keys[a:b],
                                                                  self.config.phi, faults=take_runs(faults, slice(a, b)),
                                                                  limits=limits), np.float64) for a, b in chunks])

    def terms(self, raw, name: str, limits=_DEFAULT, form: str | None = None) -> np.ndarray:
        """Mean terms (6,) of raw gains on run set ``name``, each run's terms
        counted as the objective counts them (:func:`saturate` with this
        problem's normalization; ``form`` default ``config.objective``)."""
        return np.mean(self.count(self.run_terms(raw, name, limits), form), 0)

    def count(self, run_terms, form: str | None = None) -> np.ndarray:
        """Per-run raw terms as the objective ``form`` (default ``config.objective``) counts them."""
        return np.asarray(saturate(run_terms, self.norm, self.config.objective if form is None else form), np.float64)

    def run_losses(self, raw, name: str) -> np.ndarray:
        """Each run's objective (n,) of raw gains on run set ``name`` (their
        mean is :meth:`loss`; what the intervals and paired tests resample)."""
        return np.asarray(weighted(self.count(self.run_terms(raw, name)), self.config.weights, self.norm), np.float64)

    def loss(self, raw, name: str = "val") -> float:
        """The objective of raw gains on run set ``name`` ("val" for validation)."""
        if self.run_objective is not None:
            trajs, keys, faults = self.sets[name]
            return float(objective_jit(raw, self.sim_config, trajs, keys, self.config.weights, self.config.phi,
                                       self.run_objective, faults=faults, limits=self.limits))
        return float(weighted(self.terms(raw, name), self.config.weights, self.norm))

    def gains_run_terms(self, gains, name: str) -> np.ndarray:
        """Each run's raw terms (n, 6) of physical gains (any: Table 1's
        explicit-law eps may lie outside the limits) on run set ``name``."""
        try:
            return self.run_terms(self.raw_of(gains), name)
        except ValueError:  # outside the limits (GainLimits.to_raw refuses): the plain map
            pass
        raw = jax.tree_util.tree_map(lambda x: jnp.asarray(x, self.dtype),
                                     gains.to_raw() if self.controller is None else self.controller.to_raw(gains))
        return self.run_terms(raw, name, limits=None)

    def gains_terms(self, gains, name: str) -> np.ndarray:
        """The mean terms (6,) of physical gains on run set ``name`` (as :meth:`terms` counts them)."""
        return np.mean(self.count(self.gains_run_terms(gains, name)), 0)

    def gains_run_losses(self, gains, name: str) -> np.ndarray:
        """Each run's objective (n,) of physical gains on run set ``name``."""
        return np.asarray(weighted(self.count(self.gains_run_terms(gains, name)), self.config.weights, self.norm), np.float64)

    def gains_loss(self, gains, name: str) -> float:
        """:meth:`gains_terms` weighted with this problem's normalization."""
        return float(weighted(self.gains_terms(gains, name), self.config.weights, self.norm))

    @property
    def normalized(self) -> bool:
        """Whether the objective divides its terms by their starting values."""
        return self.config.normalize and self.run_objective is None

    def normalize(self):
        """Compute ``norm``: each term at the start on the training set
        (floored at :data:`NORM_FLOOR`; 1 for a term that is 0 there, e.g.
        PBVS's Lyapunov term)."""
        if self.normalized:
            raw_terms = np.mean(self.run_terms(self.raw0(), "train"), 0)
            norm = np.where(raw_terms > np.asarray(NORM_FLOOR), raw_terms, np.asarray(NORM_FLOOR))
            self.norm = np.where(raw_terms == 0, 1.0, norm)
        return self.norm

    def raw_of(self, gains):
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x, self.dtype), self.to_raw(gains))


def make_problem(config: TuneConfig, initial=None, *, controller=None, robot=None, run_objective=None,
                 normalize: bool = True) -> TuningProblem:
    """The :class:`TuningProblem` of a config (call inside
    ``jax.enable_x64(config.float64)``): run sets, limits, start and the
    normalization (one forward pass of the start on the training set;
    ``normalize=False`` leaves it to :meth:`TuningProblem.normalize`)."""
    dtype = np.float64 if config.float64 else np.float32
    sim_config = sim_config_for(config, dtype, controller, robot)
    limits, cmd = gain_limits(config, controller, robot)
    initial = initial_gains(config, controller) if initial is None else initial
    start = initial if limits is None else limits.project(initial)
    problem = TuningProblem(config=config, dtype=dtype, sim_config=sim_config, controller=controller, limits=limits,
                            command_limits=cmd, initial=initial, start=start, norm=None, run_objective=run_objective,
                            robot=robot)
    if normalize:
        problem.normalize()
    return problem


def make_train_step(config: TuneConfig, initial: C.Gains | None = None, *, optimizer=None, run_objective=None,
                    controller=None, robot=None, problem: TuningProblem | None = None):
    """The jitted optimizer step and its starting point: returns
    ``(train_step, raw, opt_state, train, train_keys)`` where
    ``train_step(raw, opt_state, trajs, keys[, faults]) -> (raw, opt_state, loss)``
    (``faults`` defaults to the training set's per-run mismatch, indexed
    like ``trajs`` when ``trajs`` is ``train`` or a subset taken with
    ``train_step.subset``). ``optimizer`` (an ``optax.GradientTransformation``)
    replaces the config's Adam; ``run_objective`` the weighted objective
    (see :func:`tune`). Call inside ``jax.enable_x64(config.float64)``."""
    if problem is None:
        problem = make_problem(config, initial, controller=controller, robot=robot, run_objective=run_objective)
    train, train_keys, faults = problem.sets["train"]
    raw = problem.raw0()
    opt = _optimizer(config) if optimizer is None else optimizer
    opt_state = opt.init(raw)
    step = _train_step_for(config, optimizer, run_objective, controller, robot, problem.limits)
    return TrainStep(step.jitted, step.hyper, problem.norm, faults), raw, opt_state, train, train_keys


def _optimizer(config: TuneConfig, hyper=None):
    """Adam on a cosine-decayed learning rate (to 0.1 of ``learning_rate`` at
    ``steps``; optax's ``cosine_decay_schedule``, written out so that the
    rate, the step count and ``clip_norm`` can be traced values: ``hyper``,
    from :func:`_hyper`) after clipping the gradient's global norm."""
    lr, clip, steps = _hyper(config) if hyper is None else hyper

    def schedule(count):
        t = jnp.minimum(count, steps)
        return lr * (0.9 * (0.5 * (1.0 + jnp.cos(jnp.pi * t / steps))) + 0.1)

    return optax.chain(optax.clip_by_global_norm(clip), optax.adam(schedule))


def _hyper(config: TuneConfig):
    """The optimizer's settings as arrays (data of the jitted step, not constants of it)."""
    dtype = np.float64 if config.float64 else np.float32
    return (np.asarray(config.learning_rate, dtype), np.asarray(config.clip_norm, dtype), np.asarray(config.steps, dtype))


#: One jitted optimizer step per distinct (simulation, objective) setting;
#: the optimizer's learning rate, clip norm and step count, the per-run
#: mismatch and the terms' normalization are arguments, so another seed,
#: dataset, start, mismatch or optimizer setting reuses the compile
#: (a learning-rate sweep, nominal and robust tuning compile once).
_TRAIN_STEPS: dict = {}


def _train_step_for(config: TuneConfig, optimizer=None, run_objective=None, controller=None, robot=None, limits=None):
    dtype = np.float64 if config.float64 else np.float32
    key = (config.law, config.switch, config.controller if controller is None else controller, config.sensing,
           config.float64, config.weights, config.phi, optimizer, run_objective, robot, limits, _fault_capacity(config),
           config.gradient, config.objective)
    if key not in _TRAIN_STEPS:
        sim_config, w, phi = sim_config_for(config, dtype, controller, robot), config.weights, config.phi
        form = config.objective

        @jax.jit
        def train_step(raw, opt_state, trajs, keys, faults, norm, hyper):
            loss, grads = jax.value_and_grad(objective)(raw, sim_config, trajs, keys, w, phi, run_objective,
                                                        faults=faults, limits=limits, norm=norm, form=form)
            opt = _optimizer(config, hyper) if optimizer is None else optimizer
            updates, opt_state = opt.update(grads, opt_state, raw)
            return optax.apply_updates(raw, updates), opt_state, loss

        _TRAIN_STEPS[key] = train_step
    return TrainStep(_TRAIN_STEPS[key], _hyper(config))


class TrainStep:
    """``step(raw, opt_state, trajs, keys, faults=None) -> (raw, opt_state,
    loss)``: the jitted optimizer step (``jitted``, shared by every config of
    the same simulation setting) with this config's optimizer settings
    (``hyper``: learning rate, clip norm, step count) and normalization
    bound; ``faults`` one Faults per run of ``trajs`` (default: the training
    set's, when ``trajs`` is the whole training set; else no mismatch).
    ``lower(...)`` lowers the shared program."""

    def __init__(self, jitted, hyper, norm=None, faults=None):
        self.jitted, self.hyper, self.norm, self.faults = jitted, hyper, norm, faults

    def _faults(self, keys, faults):
        if faults is not None:
            return faults
        if self.faults is not None and np.shape(self.faults.latency)[0] == keys.shape[0]:
            return self.faults
        n = keys.shape[0]
        return NO_MISMATCH.sample(jax.random.key(0), n, jnp.result_type(float))[0]

    def __call__(self, raw, opt_state, trajs, keys, faults=None):
        return self.jitted(raw, opt_state, trajs, keys, self._faults(keys, faults), self.norm, self.hyper)

    def extra_args(self, keys, faults=None) -> tuple:
        """What the lowered program takes after ``(raw, opt_state, trajs,
        keys)``: ``(faults, norm, hyper)``."""
        return self._faults(keys, faults), self.norm, self.hyper

    def lower(self, raw, opt_state, trajs, keys, faults=None):
        """The shared program lowered; its compiled form is called with
        ``(raw, opt_state, trajs, keys, *step.extra_args(keys))``."""
        return self.jitted.lower(raw, opt_state, trajs, keys, *self.extra_args(keys, faults))


class _Compiled(TrainStep):
    """A TrainStep whose program was compiled ahead of time (same call)."""

    def __init__(self, step: TrainStep, compiled):
        super().__init__(step.jitted, step.hyper, step.norm, step.faults)
        self.compiled = compiled

    def __call__(self, raw, opt_state, trajs, keys, faults=None):
        return self.compiled(raw, opt_state, trajs, keys, *self.extra_args(keys, faults))


def _minibatch_like(config: TuneConfig, dtype):
    """A training minibatch's (trajectories, keys, faults) with the shapes
    and dtypes of the real ones (:func:`make_sets`), zeros for values: what
    the optimizer step's program is compiled for before the sets are built."""
    n_steps, b = int(round(config.duration * PAPER_FRAME_RATE)), config.batch
    trajs = S.Trajectory(world_poses=np.zeros((b, n_steps, 6), dtype), initial_relative=np.zeros((b, 6), dtype))
    return trajs, jax.random.split(jax.random.key(0), b), config.mismatch.sample(jax.random.key(0), b, dtype)[0]


#: Ahead-of-time compiled optimizer steps, per (jitted step, argument shapes).
_COMPILED: dict = {}


def _compile_in_background(step: TrainStep, raw, opt_state, batch, norm_like, float64: bool):
    """A future of ``step``'s program compiled for one minibatch's shapes (in a
    thread; from :data:`_COMPILED` when these shapes compiled before)."""
    from concurrent.futures import Future, ThreadPoolExecutor

    trajs, keys, faults = batch
    args = (raw, opt_state, trajs, keys, faults, norm_like, step.hyper)
    shapes = tuple((np.shape(x), str(getattr(x, "dtype", None))) for x in jax.tree_util.tree_leaves(args))
    key = (id(step.jitted), jax.tree_util.tree_structure(args), shapes)
    if key in _COMPILED:
        done = Future()
        done.set_result(_COMPILED[key])
        return done

    def work():
        with jax.enable_x64(float64):
            _COMPILED[key] = step.jitted.lower(*args).compile()
        return _COMPILED[key]

    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="jaxvs-compile")
    future = pool.submit(work)
    pool.shutdown(wait=False)
    return future




@dataclasses.dataclass(frozen=True)
class TuneStep:
    """What a :func:`tune` callback sees after each optimizer step: step (1,
    2, ...), loss (the training minibatch's objective before the step),
    val_loss (the validation objective after it, on validation steps; else
    None), best_val, gains (the physical gains after the step, NumPy) and
    raw (the optimizer's parameters)."""

    step: int
    loss: float
    val_loss: float | None
    best_val: float
    gains: object
    raw: object


def _check_hooks(optimizer, run_objective, callbacks):
    if optimizer is not None and not (callable(getattr(optimizer, "init", None)) and callable(getattr(optimizer, "update", None))):
        raise ValueError(f"optimizer must be an optax.GradientTransformation (with init and update), got {type(optimizer).__name__}")
    if run_objective is not None and not callable(run_objective):
        raise ValueError(f"run_objective must be a function (trace, gains, sim_config) -> scalar, got {type(run_objective).__name__}")
    callbacks = tuple(callbacks or ())
    for i, cb in enumerate(callbacks):
        if not callable(cb):
            raise ValueError(f"callbacks[{i}] must be callable (called with a TuneStep; return True to stop), got {type(cb).__name__}")
    return callbacks


def _hook_name(fn) -> str | None:
    return None if fn is None else f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', type(fn).__name__)}"


def tune(config: TuneConfig = TuneConfig(), *, checkpoint: str | Path | None = None, resume: bool = False,
         progress: bool = True, initial: C.Gains | None = None, optimizer=None, run_objective=None,
         callbacks=(), controller=None, robot=None) -> TuneResult:
    """Run the gradient tuner; returns the best gains by validation objective.

    The tuner as a library: ``optimizer``, any ``optax.GradientTransformation``
    (default: the config's Adam with global-norm clipping and a cosine
    schedule), updates the raw parameters; ``run_objective(trace, gains,
    sim_config) -> scalar`` replaces the weighted objective of one run (the
    batch mean is minimized, on training and validation runs; it must be
    differentiable in the gains and hashable, e.g. a module-level function);
    each of ``callbacks`` is called with a :class:`TuneStep` after every step
    (logging, plotting, early stop: a callback that returns True ends the
    run, as patience does); ``controller``, an object implementing
    :class:`jaxvs.control.Controller`, replaces ``config.controller`` (the
    tuner moves its ``to_raw`` parameters and starts from ``initial`` or its
    ``initial_params()``); ``robot`` (a :class:`jaxvs.robot.Robot`) tunes
    the loop of another robot (its trajectories placed for its camera at
    HOME). ``TuneConfig`` keeps working as before."""
    from jaxvs._progress import progress_bar as tqdm

    callbacks = _check_hooks(optimizer, run_objective, callbacks)
    if controller is not None:
        C.check_controller(controller)
    mesh = None if config.devices is None else batch_mesh(config.devices)  # fails before any compile
    ctx = jax.enable_x64(True) if config.float64 else jax.enable_x64(False)
    with ctx:
        problem = make_problem(config, initial, controller=controller, robot=robot, run_objective=run_objective,
                               normalize=False)
        initial, limits, phi = problem.initial, problem.limits, config.phi
        raw = problem.raw0()
        opt_state = (_optimizer(config) if optimizer is None else optimizer).init(raw)

        def val_loss_fn(r):
            return problem.loss(r, "val")
        identity = checkpoint_identity(config, (raw, opt_state, raw))
        if optimizer is not None or run_objective is not None or controller is not None or robot is not None:  # a resume must use the same hooks
            identity["config"] = dict(identity["config"], optimizer=None if optimizer is None else "custom",
                                      run_objective=_hook_name(run_objective))
            if controller is not None:
                identity["controller"] = identity["config"]["controller"] = controller.name
            if robot is not None:
                identity["config"] = dict(identity["config"], robot=robot.name)
        start, stopped, diverged = 0, False, False
        resuming = resume and checkpoint is not None and Path(checkpoint).is_file()
        if resuming:  # refused before any compile if it is another run's
            start, raw, opt_state, best_raw, best_val, history, bad, stopped, diverged = load_checkpoint(
                checkpoint, (raw, opt_state, raw), identity)  # a diverged run stays diverged on resume
        # The optimizer step compiles in a thread (for a minibatch's shapes,
        # before the run sets exist) while the sets are built and the
        # normalization and the first validation compile and run here (XLA
        # compiles outside the GIL: on 2 cores the compiles overlap).
        pending = None if (mesh is not None or stopped) else _compile_in_background(
            _train_step_for(config, optimizer, run_objective, controller, robot, limits), raw, opt_state,
            _minibatch_like(config, problem.dtype), None if not problem.normalized else np.ones(len(TERMS), problem.dtype),
            config.float64)
        train_step, _, _, train, train_keys = make_train_step(config, initial, optimizer=optimizer, run_objective=run_objective,
                                                              controller=controller, robot=robot, problem=problem)
        train_faults = problem.sets["train"][2]
        train_step.norm = problem.normalize()
        if not resuming:
            best_raw, best_val, bad = raw, float(val_loss_fn(raw)), 0
            history = {"train": [], "val": [(0, best_val)], "condition": [(0, _condition_margin(raw, phi, controller, limits))],
                       "discrete": [(0, _discrete_margin(raw, phi, limits))]}
            if not np.isfinite(best_val):
                raise ValueError(f"the objective of the starting gains is not finite ({best_val}); check the config")
        rng = np.random.default_rng(config.seed)
        batches = [rng.choice(config.train_runs, config.batch, replace=False) for _ in range(config.steps)]
        done = start  # optimizer steps taken
        todo = range(start, config.steps) if not stopped else range(0)  # a finished run stays finished
        bar = tqdm(todo, initial=start, total=config.steps, disable=not progress, desc="jaxvs tune", unit="step")
        for step in bar:
            idx = batches[step]
            sub, sub_keys, sub_faults = take_runs(train, idx), train_keys[idx], take_runs(train_faults, idx)
            if mesh is not None:
                sub, sub_keys, sub_faults = shard_batch((sub, sub_keys, sub_faults), mesh)
            if pending is not None:  # the normalization is set by now: _Compiled takes it from train_step
                train_step, pending = _Compiled(train_step, pending.result()), None
            new_raw, new_opt_state, loss = train_step(raw, opt_state, sub, sub_keys, sub_faults)
            loss = float(loss)
            if not (np.isfinite(loss) and _finite(new_raw, phi, controller, limits)):
                diverged = True  # discard the step; keep the last finite iterate and the best validated gains
                break
            raw, opt_state, done = new_raw, new_opt_state, step + 1
            history["train"].append(loss)
            v = None
            if (step + 1) % config.validate_every == 0 or step + 1 == config.steps:
                v = float(val_loss_fn(raw))
                history["val"].append((step + 1, v))
                history["condition"].append((step + 1, _condition_margin(raw, phi, controller, limits)))
                history.setdefault("discrete", []).append((step + 1, _discrete_margin(raw, phi, limits)))
                if np.isfinite(v) and v < best_val:
                    best_val, best_raw, bad = v, raw, 0
                else:
                    bad += 1
                bar.set_postfix(loss=f"{loss:.3f}", val=f"{v:.3f}", best=f"{best_val:.3f}")
                if bad >= config.patience:
                    stopped = True
            else:
                bar.set_postfix(loss=f"{loss:.3f}", best=f"{best_val:.3f}")
            if callbacks:
                info = TuneStep(step=step + 1, loss=loss, val_loss=v, best_val=best_val,
                                gains=concrete_gains(physical(jax.tree_util.tree_map(np.asarray, raw), phi, controller, limits)),
                                raw=raw)
                if any([cb(info) is True for cb in callbacks]):  # every callback sees the step
                    stopped = True
            if checkpoint is not None and ((step + 1) % config.checkpoint_every == 0 or stopped or step + 1 == config.steps):
                save_checkpoint(checkpoint, identity, step + 1, raw, opt_state, best_raw, best_val, history, bad, stopped)
            if stopped:
                break
        bar.close()
        if diverged and checkpoint is not None:  # the last finite state, so a resume does not redo the bad step blindly
            save_checkpoint(checkpoint, identity, done, raw, opt_state, best_raw, best_val, history, bad, True, diverged=True)
        best = concrete_gains(physical(jax.tree_util.tree_map(np.asarray, best_raw), phi, controller, limits))
        improved, notes = True, []
        if all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(jax.tree_util.tree_leaves(best_raw),
                                                                          jax.tree_util.tree_leaves(problem.raw0()))):
            best = concrete_gains(problem.start)  # no improvement: the start itself, not its float32 round trip
            improved = False
            vals = [v for _, v in history["val"][1:]]
            notes.append(f"validation never improved on the start ({history['val'][0][1]:.3f}; "
                         + (f"{len(vals)} later validations, best {min(vals):.3f}" if vals else "no later validation")
                         + "): the result is the starting gains; try fewer steps or a smaller learning_rate, "
                         "more train_runs, or other weights")
            warnings.warn(notes[-1], TuningWarning, stacklevel=2)
        normalization = None if problem.norm is None else dict(zip(TERMS, (float(v) for v in problem.norm)))
        return TuneResult(gains=best, initial_gains=initial, history=history, steps_run=done, stopped_early=stopped and not diverged,
                          diverged=diverged, normalization=normalization, limits=limits, command_limits=problem.command_limits,
                          problem=problem, improved=improved, warnings=tuple(notes))
