"""The tuning run's data: run sets, the loop and limits a config implies, and the [`TuningProblem`][tuning.TuningProblem]."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxvs import control as C
from jaxvs import sim
from jaxvs.names import PAPER_FRAME_RATE
from jaxvs.camera_file import load_camera
from jaxvs.sim import scenarios as S
from jaxvs.sim.posture import DESIRED_POSE
from jaxvs.sim.mismatch import NO_MISMATCH, PEAK_SPEED, Mismatch, come_to_rest, frames_needed, speed_up

from ._objective import NORM_FLOOR, objective_jit, physical, run_outcomes_jit, saturate, tail_mean, weighted

from ._config import TuneConfig, rest_frames

__all__ = ["held_out", "outcomes", "exp1_errors", "make_dataset", "initial_gains", "fault_capacity", "sim_config_for", "gain_limits", "concrete_gains", "make_sets",
           "take_runs", "TuningProblem", "make_problem", "SET_CHUNK"]


#: Trajectories per call of the scenario generator: every run set is built
#: in calls of this size (the last one padded), so one compile serves them all.
SET_CHUNK = 16


def make_dataset(n: int, seed: int, duration: float, dtype=np.float32, robot=None):
    """Random smooth trajectories and noise keys from a seed, built in calls of
    `SET_CHUNK` trajectories (each trajectory is a function of its own key only).

    Args:
        n: the number of runs.
        seed: the seed of the trajectories and the keys.
        duration: each run's horizon [s].
        dtype: the trajectories' float type.
        robot: place them for this robot's camera at its HOME
            ([`jaxvs.sim.scenarios.for_robot`][jaxvs.sim.scenarios.for_robot]); None: the paper's arm.

    Returns:
        (trajectories, keys): a batched [`Trajectory`][jaxvs.sim.scenarios.Trajectory] of n runs and (n,) PRNG keys.
    """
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


def resolve_tuned(config: "TuneConfig", controller=None):
    """The controller object the tuner passes around: ``controller`` if
    given, else None for a built-in law by name (whose parameter classes
    `physical` maps, inside the config's gain limits), else the registered
    controller ``config.controller`` names (a user's, registered in this
    process: its own ``from_raw`` / ``to_raw``)."""
    if controller is not None or isinstance(config.tuned_controller().initial_params(),
                                            (C.Gains, C.AdaptiveGains, C.PBVSGains)):
        return controller
    return config.tuned_controller()


def initial_gains(config: "TuneConfig", controller=None):
    """Where tuning starts.

    Args:
        config: the [`TuneConfig`][tuning.TuneConfig].
        controller: a controller object to start from its ``initial_params()``;
            None: the config's controller.

    Returns:
        The controller's ``initial_params()``: Table 1 for SMC, ViSP's adaptive gain for PBVS.
    """
    return (config.tuned_controller() if controller is None else controller).initial_params()


def fault_capacity(config: "TuneConfig") -> int:
    return max(config.mismatch.max_latency, config.test_mismatch.max_latency)


def sim_config_for(config: "TuneConfig", dtype=np.float32, controller=None, robot=None):
    """The loop a config tunes: its controller, sensing, arm, camera file and
    robot, the queue its mismatch's latency needs, and its gradient path
    (``SimConfig.estimator_gradient``).

    Args:
        config: the [`TuneConfig`][tuning.TuneConfig].
        dtype: the loop's float type.
        controller: a controller object replacing the config's.
        robot: a [`Robot`][jaxvs.robot.description.Robot] replacing the paper's arm.

    Returns:
        The [`SimConfig`][jaxvs.sim.config.SimConfig].
    """
    extra = {} if robot is None else {"robot": robot}
    if config.camera is not None:
        extra["camera"] = load_camera(config.camera)
    return sim.default_sim_config(controller=config.tuned_controller() if controller is None else controller,
                                  sensing=config.sensing, arm=config.arm, desired_pose=DESIRED_POSE.astype(dtype),
                                  max_fault_latency=fault_capacity(config), estimator_gradient=config.gradient, **extra)


def gain_limits(config: "TuneConfig", controller=None, robot=None):
    """The command limits the switching gain stays under, for the sliding-mode
    laws (fixed or adaptive gain): beta_max from ``config.beta_max`` or the
    robot's and camera's command limits, with the sampled-data cap for the sat switch.

    Args:
        config: the [`TuneConfig`][tuning.TuneConfig].
        controller: a controller object replacing the config's.
        robot: a [`Robot`][jaxvs.robot.description.Robot] replacing the paper's arm.

    Returns:
        (GainLimits, CommandLimits or None); (None, None) for PBVS and custom
            controllers (no switching gain).

    Raises:
        ValueError: naming ``beta_max``, where phi + beta0 cannot fit under it.
    """
    if controller is not None or not isinstance(initial_gains(config), (C.Gains, C.AdaptiveGains)):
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


def _mismatch_data(mismatch: Mismatch, n: int, seed: int, duration: float, dtype, robot=None, top_speed=None, rest_frames=0):
    """(trajectories, keys, one Faults per run) of a run set: random smooth
    trajectories played at the drawn target speeds ([`speed_up`][jaxvs.sim.mismatch.speed_up]).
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
    """The four run sets of a config, all disjoint: "train" and "val" (seeds
    ``seed``, ``seed + 1000``) with the training mismatch drawn per run,
    "test" (``seed + 2000``) nominal and "test_mismatch" (``seed + 3000``)
    with ``config.test_mismatch``.

    Args:
        config: the [`TuneConfig`][tuning.TuneConfig].
        dtype: the trajectories' float type.
        robot: place the runs for this robot's camera; None: the paper's arm.

    Returns:
        A dict: set name -> (trajectories, keys, faults).
    """
    out = {}
    top = max(config.mismatch.target_speed[1] / PEAK_SPEED, config.test_mismatch.target_speed[1] / PEAK_SPEED, 1.0)
    for name, n, offset, mm in (("train", config.train_runs, 0, config.mismatch), ("val", config.val_runs, 1000, config.mismatch),
                                ("test", config.test_runs, 2000, NO_MISMATCH),
                                ("test_mismatch", config.test_runs, 3000, config.test_mismatch)):
        out[name] = _mismatch_data(mm, n, config.seed + offset, config.duration, dtype, robot, top, rest_frames(config))
    return out


def take_runs(data, idx):
    """Some runs of a run set.

    Args:
        data: a run set's pytree (trajectories, keys or faults, batched).
        idx: indices or a slice.

    Returns:
        Every leaf's runs ``idx``.
    """
    return jax.tree_util.tree_map(lambda x: x[idx], data)


@dataclasses.dataclass
class TuningProblem:
    """One config's tuning problem, shared by the gradient tuner and the
    gradient-free baselines ([`make_problem`][tuning.make_problem] builds it).

    Attributes:
        config: the [`TuneConfig`][tuning.TuneConfig].
        dtype: the float type of the run sets and gains.
        sim_config: the simulated loop ([`SimConfig`][jaxvs.sim.config.SimConfig]).
        controller: the controller tuned (None: the config's built-in law).
        limits: the parametrization ([`GainLimits`][jaxvs.control.gain_limits.GainLimits]), or None.
        command_limits: the robot's and camera's command limits they came from, or None.
        initial: the initial gains.
        start: the initial gains brought inside ``limits`` (where the optimizer starts).
        norm: the terms' normalization (6,), or None.
        run_objective: a per-run objective replacing the weighted one, or None.
        robot: the robot tuned for (None: the paper's arm).
    """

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
        """The run sets ([`make_sets`][tuning.make_sets]), built on first use (so a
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
        """Each run's raw terms (n, 6) of raw gains on run set ``name``
        ([`outcomes`][tuning.outcomes]: validation-sized chunks, the one
        compiled forward program). ``limits``: the parametrization (default
        this problem's)."""
        limits = self.limits if limits is TuningProblem._DEFAULT else limits
        return self.gains_run_terms(physical(raw, self.config.phi, self.controller, limits), name)

    def terms(self, raw, name: str, limits=_DEFAULT, form: str | None = None) -> np.ndarray:
        """Mean terms (6,) of raw gains on run set ``name``, each run's terms
        counted as the objective counts them ([`saturate`][tuning.saturate] with this
        problem's normalization; ``form`` default ``config.objective``)."""
        return np.mean(self.count(self.run_terms(raw, name, limits), form), 0)

    def count(self, run_terms, form: str | None = None) -> np.ndarray:
        """Per-run raw terms as the objective ``form`` (default ``config.objective``) counts them."""
        return np.asarray(saturate(run_terms, self.norm, self.config.objective if form is None else form), np.float64)

    def run_losses(self, raw, name: str) -> np.ndarray:
        """Each run's objective (n,) of raw gains on run set ``name`` (their
        mean is [`loss`][tuning.TuningProblem.loss]; what the intervals and paired tests resample)."""
        return self.losses_of(self.run_terms(raw, name))

    def loss(self, raw, name: str = "val") -> float:
        """The objective of raw gains on run set ``name`` ("val" for validation):
        the mean over its runs, or with ``config.cvar`` the mean of the worst
        fraction (what training minimizes, so validation selects on it)."""
        if self.run_objective is not None:
            trajs, keys, faults = self.sets[name]
            return float(objective_jit(raw, self.sim_config, trajs, keys, self.config.weights, self.config.phi,
                                       self.run_objective, faults=faults, limits=self.limits, cvar=self.config.cvar))
        if self.config.cvar is not None:
            return float(tail_mean(self.run_losses(raw, name), self.config.cvar))
        return float(weighted(self.terms(raw, name), self.config.weights, self.norm))

    def gains_run_terms(self, gains, name: str) -> np.ndarray:
        """Each run's raw terms (n, 6) of physical gains (any: Table 1's
        explicit-law eps may lie outside the limits) on run set ``name``."""
        return np.asarray(outcomes(gains, self.sim_config, self.sets[name], self.config.val_runs)["terms"], np.float64)

    def held_out(self, gains, name: str):
        """``(aggregate, EvalResult, per-run objective (n,))`` of physical gains
        on run set ``name``, from one pass of [`outcomes`][tuning.outcomes]:
        the held-out table's metrics (as [`held_out`][tuning.held_out]) and
        the losses [`gains_run_losses`][tuning.TuningProblem.gains_run_losses] gives."""
        o = outcomes(gains, self.sim_config, self.sets[name], self.config.val_runs)
        res = sim.EvalResult.of_runs(o["metrics"])
        return _with_success(res), res, self.losses_of(o["terms"])

    def gains_terms(self, gains, name: str) -> np.ndarray:
        """The mean terms (6,) of physical gains on run set ``name`` (as [`terms`][tuning.TuningProblem.terms] counts them)."""
        return np.mean(self.count(self.gains_run_terms(gains, name)), 0)

    def gains_run_losses(self, gains, name: str) -> np.ndarray:
        """Each run's objective (n,) of physical gains on run set ``name``."""
        return self.losses_of(self.gains_run_terms(gains, name))

    def losses_of(self, run_terms) -> np.ndarray:
        """Each run's objective (n,) from its raw terms (n, 6), as the objective counts and weighs them."""
        return np.asarray(weighted(self.count(np.asarray(run_terms, np.float64)), self.config.weights, self.norm), np.float64)

    def gains_loss(self, gains, name: str) -> float:
        """[`gains_terms`][tuning.TuningProblem.gains_terms] weighted with this problem's normalization."""
        return float(weighted(self.gains_terms(gains, name), self.config.weights, self.norm))

    @property
    def normalized(self) -> bool:
        """Whether the objective divides its terms by their starting values."""
        return self.config.normalize and self.run_objective is None

    def normalize(self):
        """Compute ``norm``: each term at the start on the training set
        (floored at `NORM_FLOOR`; 1 for a term that is 0 there, e.g.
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
    """The [`TuningProblem`][tuning.TuningProblem] of a config: run sets, limits,
    start and the normalization. Call inside ``jax.enable_x64(config.float64)``.

    Args:
        config: the [`TuneConfig`][tuning.TuneConfig].
        initial: the gains to start from (default: the controller's initial ones).
        controller: a controller object replacing the config's.
        robot: a [`Robot`][jaxvs.robot.description.Robot] replacing the paper's arm.
        run_objective: ``run_objective(trace, gains, sim_config) -> scalar`` replacing the weighted objective.
        normalize: compute the normalization now (one forward pass of the start
            on the training set); False leaves it to
            [`TuningProblem.normalize`][tuning.TuningProblem.normalize].

    Returns:
        The problem.

    Raises:
        ValueError: limits the start cannot fit (see [`gain_limits`][tuning.gain_limits]).
    """
    dtype = np.float64 if config.float64 else np.float32
    controller = resolve_tuned(config, controller)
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


def outcomes(gains, sim_config, data, chunk: int) -> dict:
    """[`run_outcomes`][tuning.run_outcomes] of physical gains on a run set, in
    calls of ``chunk`` runs when they divide the set (else one call).

    Args:
        gains: physical gains.
        sim_config: the loop ([`SimConfig`][jaxvs.sim.config.SimConfig]).
        data: the run set, (trajectories, keys, faults).
        chunk: runs per call (the validation set's size, so that one program serves).

    Returns:
        The dict of [`run_outcomes`][tuning.run_outcomes] as NumPy arrays, the runs in order.
    """
    trajs, keys, faults = data
    n = int(keys.shape[0])
    chunks = [(i, i + chunk) for i in range(0, n, chunk)] if chunk > 0 and n % chunk == 0 else [(0, n)]
    parts = [jax.device_get(run_outcomes_jit(gains, sim_config, take_runs(trajs, slice(a, b)), keys[a:b],
                                             take_runs(faults, slice(a, b)))) for a, b in chunks]
    return jax.tree_util.tree_map(lambda *x: np.concatenate([np.asarray(v) for v in x]), *parts)


def held_out(gains, config, data, result: bool = False):
    """The held-out table's numbers of gains on a run set, as ``jaxvs tune``
    computes them: from the rollouts of [`outcomes`][tuning.outcomes]
    (validation-sized chunks, the program validation compiled).

    Args:
        gains: physical gains.
        config: the [`TuneConfig`][tuning.TuneConfig].
        data: a run set of [`make_sets`][tuning.make_sets], (trajectories, keys, faults).
        result: also return the [`EvalResult`][jaxvs.sim.monte_carlo.EvalResult].

    Returns:
        The aggregate metrics plus the success rate (valid and the final error
            inside the settle tolerance on every axis) and its Wilson interval;
            with ``result``, (aggregate, EvalResult).
    """
    trajs, keys, faults = data
    res = sim.EvalResult.of_runs(outcomes(gains, sim_config_for(config), (trajs, keys, _as32(faults)), config.val_runs)["metrics"])
    out = _with_success(res)
    return (out, res) if result else out


def _with_success(res) -> dict:
    """The aggregate of an EvalResult with its success rate and Wilson interval."""
    out = dict(res.aggregate)
    iv = res.success_interval()
    out["success_rate"], out["success_interval"] = iv.value, [iv.lo, iv.hi]
    return out


def exp1_errors(gains, config, data) -> np.ndarray:
    """The true error of gains on the paper's Exp. I over the run set's
    duration, run in a validation-sized call (the program validation
    compiled) of copies, with the key and faults of the set's first run.

    Args:
        gains: physical gains.
        config: the [`TuneConfig`][tuning.TuneConfig].
        data: a run set (pass the nominal "test" set for the nominal cell).

    Returns:
        The true error (N, 5) [cm | deg].
    """
    trajs, keys, faults = data
    n = int(keys.shape[0])
    k = config.val_runs if n % config.val_runs == 0 else n
    n_steps = int(np.shape(trajs.world_poses)[-2])
    exp1 = S.exp1(n_steps / PAPER_FRAME_RATE)
    dtype = np.asarray(trajs.world_poses).dtype
    batch = S.Trajectory(world_poses=np.repeat(np.asarray(exp1.world_poses, dtype)[None], k, 0),
                         initial_relative=np.repeat(np.asarray(exp1.initial_relative, dtype)[None], k, 0))
    first = jax.tree_util.tree_map(lambda x: np.repeat(np.asarray(x)[:1], k, 0), faults)
    # The set's own dtype (float64 for a float64 config): the program validation compiled.
    return outcomes(gains, sim_config_for(config, dtype), (batch, jnp.repeat(keys[:1], k, 0), first), k)["e_true"][0]


def _as32(tree):
    return jax.tree_util.tree_map(lambda x: np.asarray(x, np.float32) if np.issubdtype(np.asarray(x).dtype, np.floating)
                                  else np.asarray(x), tree)
