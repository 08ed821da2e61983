"""Gradient tuning of per-axis (lambda, beta0, eps) through the batched closed loop.

The optimizer sees only :class:`jaxvs.control.RawGains` (softplus), so every
iterate satisfies beta = phi + beta0 + margin >= phi + beta0; phi is fixed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxvs import control as C
from jaxvs import sim
from jaxvs._io_util import atomic_savez
from jaxvs.camera import PAPER_FRAME_RATE
from jaxvs.sim import scenarios as S
from jaxvs.sim.monte_carlo import batch_mesh, shard_batch
from jaxvs.sim.metrics import REPORT_SCALE

__all__ = ["ObjectiveWeights", "TuneConfig", "objective", "objective_jit", "make_dataset", "tune", "TuneResult", "TuneStep", "config_hash", "concrete_gains"]


@dataclasses.dataclass(frozen=True)
class ObjectiveWeights:
    """Weights of the objective terms (each term is normalized to ~1 for Table-1 gains).

    tracking: mean squared true error / tolerance^2 (0.5 cm, 1.5 deg A, 2 deg B);
    settling: the same weighted by t / horizon (a smooth settling-time surrogate);
    chattering: total variation of u per second / U_REF; effort: mean (u / U_REF)^2;
    lyapunov: mean positive part of V-dot - bound outside the layer, scaled.
    U_REF is a fixed 0.23 (Table 1's beta): normalizing by the tuned beta would
    reward a larger beta with a smaller chattering term."""

    tracking: float = 1.0
    settling: float = 2.0
    chattering: float = 0.5
    effort: float = 0.05
    lyapunov: float = 0.01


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
    ``sensing``: the sensing preset trained on (:data:`jaxvs.sim.SENSING`).
    ``devices``: shard each minibatch over that many local devices (the
    gradient's mean is all-reduced by XLA); None: the default device."""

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
    float64: bool = True
    controller: str = "smc"
    devices: int | None = None
    weights: ObjectiveWeights = ObjectiveWeights()
    sensing: str = sim.DEFAULT_SENSING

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
        if round(self.duration * PAPER_FRAME_RATE) < 2 or self.duration > 3600:
            raise ValueError(f"TuneConfig.duration must give at least 2 frames at 30 fps and at most an hour, got {self.duration!r} s")
        for name, most in (("train_runs", 10**6), ("val_runs", 10**6), ("test_runs", 10**6), ("steps", 10**6), ("batch", 10**6)):
            if getattr(self, name) > most:
                raise ValueError(f"TuneConfig.{name} must be at most {most}, got {getattr(self, name)!r}")
        if not isinstance(self.float64, bool):
            raise ValueError(f"TuneConfig.float64 must be true or false, got {self.float64!r}")
        for name in ("law", "switch", "controller", "sensing"):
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


def config_hash(config: TuneConfig) -> str:
    """sha256 of the config's JSON (first 16 hex digits)."""
    fields = dataclasses.asdict(config)
    fields.pop("devices")  # where it runs does not change the result
    text = json.dumps(fields, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def make_dataset(n: int, seed: int, duration: float, dtype=np.float32, robot=None):
    """n random smooth trajectories and n noise keys from ``seed`` (placed
    for ``robot``'s camera at its HOME, :func:`jaxvs.sim.scenarios.for_robot`)."""
    k_traj, k_noise = jax.random.split(jax.random.key(seed))
    steps = int(round(duration * PAPER_FRAME_RATE))
    trajs = S.random_smooth_batch(jax.random.split(k_traj, n), steps)
    if robot is not None:
        trajs = S.for_robot(trajs, robot)
    trajs = jax.tree_util.tree_map(lambda x: np.asarray(x, dtype), trajs)
    return trajs, jax.random.split(k_noise, n)


_TOL = np.array([0.5, 0.5, 0.5, 1.5, 2.0])  # cm, deg
U_REF = 0.23  # [m/s | rad/s], fixed normalization of command terms


def _run_objective(trace, gains, weights: ObjectiveWeights, dt, scale, has_surface=True):
    e = trace.e_true * jnp.asarray(REPORT_SCALE / _TOL, trace.e_true.dtype)  # in tolerances
    n = e.shape[0]
    t = jnp.arange(n, dtype=e.dtype) / n
    tracking = jnp.mean(jnp.sum(e**2, -1))
    settling = jnp.mean(t * jnp.sum(e**2, -1))
    tv = jnp.sum(jnp.abs(jnp.diff(trace.u, axis=0)), 0) / (n * dt)  # per second
    chattering = jnp.sum(tv) / U_REF
    effort = jnp.mean(jnp.sum((trace.u / U_REF) ** 2, -1))
    if not has_surface:
        lyap = 0.0  # no sliding surface, no Lyapunov bound to violate
    else:
        bound = C.lyapunov_bound(trace.S, gains.lambda_, gains.beta0, scale)
        outside = jax.nn.sigmoid((jnp.abs(trace.S) - gains.eps) / (0.1 * gains.eps))
        lyap = jnp.mean(jnp.sum(outside * jax.nn.relu(trace.V_dot - bound), -1)) / 1e3
    return (weights.tracking * tracking + weights.settling * settling + weights.chattering * chattering
            + weights.effort * effort + weights.lyapunov * lyap)


def physical(raw, phi: float, controller=None):
    """Physical gains from raw ones: ``controller.from_raw(raw, phi=phi)``, or
    without a controller Gains for RawGains, PBVSGains for RawPBVSGains."""
    if controller is not None:
        return controller.from_raw(raw, phi=phi)
    if isinstance(raw, C.RawPBVSGains):
        return C.PBVSGains.from_raw(raw)
    return C.Gains.from_raw(raw, phi=phi)


def initial_gains(config: "TuneConfig", controller=None):
    """Where tuning starts: Table 1 (SMC), ViSP's adaptive gain (PBVS), or a
    controller object's ``initial_params()``."""
    if controller is not None:
        return controller.initial_params()
    return C.VISP_ADAPTIVE if config.controller == "pbvs" else C.paper_gains(config.switch)


def sim_config_for(config: "TuneConfig", dtype=np.float32, controller=None, robot=None):
    extra = {} if robot is None else {"robot": robot}
    return sim.default_sim_config(law=config.law, switch=config.switch,
                                  controller=config.controller if controller is None else controller,
                                  sensing=config.sensing, desired_pose=S.DESIRED_POSE.astype(dtype), **extra)


def objective(raw, sim_config, trajectories, keys, weights: ObjectiveWeights, phi: float, run_objective=None):
    """Mean objective over a batch of (trajectory, key) runs for raw gains
    (:class:`~jaxvs.control.RawGains`, or RawPBVSGains with a PBVS sim_config).
    ``run_objective(trace, gains, sim_config) -> scalar``, if given, replaces
    the weighted default for each run (``weights`` is then unused)."""
    controller = sim.closed_loop.controller_of(sim_config)
    gains = controller.from_raw(raw, phi=phi)
    scale = jnp.asarray(sim_config.smc.surface_scale)

    def one(traj, key):
        trace = sim.rollout(gains, sim_config, traj, key)
        if run_objective is not None:
            return jnp.asarray(run_objective(trace, gains, sim_config)).reshape(())
        return _run_objective(trace, gains, weights, sim_config.dt, scale, controller.has_surface)

    return jnp.mean(jax.vmap(one)(trajectories, keys))


def concrete_gains(gains):
    """The same gains (any parameter pytree) with float64 NumPy leaves (exact export)."""
    return jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), gains)


@dataclasses.dataclass
class TuneResult:
    """gains: the best (by validation) physical gains; history: per-step
    training loss ("train"), (step, validation loss) pairs ("val") and
    (step, min over axes of beta - phi - beta0) at each validation
    ("condition": the Lyapunov condition's slack, >= 0 throughout); steps_run
    (optimizer steps taken in all, resumed ones included); stopped_early
    (patience ran out); diverged (the loss or the updated raw gains became
    non-finite: the run stopped there, that step was discarded, and gains
    are the best validated before it)."""

    gains: C.Gains
    initial_gains: C.Gains
    history: dict
    steps_run: int
    stopped_early: bool
    diverged: bool = False


def _finite(raw, phi, controller=None) -> bool:
    """Whether raw gains and the physical gains they map to are all finite."""
    leaves = jax.tree_util.tree_leaves(raw)
    if not all(np.all(np.isfinite(np.asarray(x))) for x in leaves):
        return False
    try:
        g = physical(jax.tree_util.tree_map(np.asarray, raw), phi, controller)
    except ValueError:  # the gains' own validation: a value overflowed
        return False
    return all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(g))


def _condition_margin(raw, phi, controller=None) -> float:
    """min over axes of beta - (phi + beta0) for the current iterate (>= 0 by
    construction; NaN for gains without that condition, PBVS's)."""
    g = physical(raw, phi, controller)
    if not isinstance(g, C.Gains):
        return float("nan")
    return float(np.min(np.asarray(g.beta) - (np.asarray(g.phi) + np.asarray(g.beta0))))


CHECKPOINT_VERSION = 2


def _checkpoint_identity(config: TuneConfig, template) -> dict:
    """What a checkpoint must match to be resumed: the config (all but
    ``devices``), the controller, and the tree structure and shapes of the
    optimizer state."""
    fields = dataclasses.asdict(config)
    fields.pop("devices")
    leaves, treedef = jax.tree_util.tree_flatten(template)
    return {"config": fields, "controller": config.controller, "treedef": str(treedef),
            "shapes": [list(np.shape(x)) for x in leaves]}


def _save_checkpoint(path, identity, step, raw, opt_state, best_raw, best_val, history, bad, stopped):
    leaves = jax.tree_util.tree_leaves((raw, opt_state, best_raw))
    if not all(np.all(np.isfinite(np.asarray(x))) for x in leaves if np.issubdtype(np.asarray(x).dtype, np.floating)):
        raise ValueError("refusing to checkpoint non-finite raw gains or optimizer state")
    arrays = {f"leaf{i}": np.asarray(x) for i, x in enumerate(leaves)}
    arrays.update(version=np.asarray(CHECKPOINT_VERSION), identity=np.asarray(json.dumps(identity, sort_keys=True)),
                  config_hash=np.asarray(_hash_text(identity["config"])),
                  step=np.asarray(step), best_val=np.asarray(best_val), bad=np.asarray(bad), stopped=np.asarray(bool(stopped)),
                  train_loss=np.asarray(history["train"], float), val_steps=np.asarray([s for s, _ in history["val"]], float),
                  val_loss=np.asarray([v for _, v in history["val"]], float),
                  cond_steps=np.asarray([s for s, _ in history.get("condition", [])], float),
                  cond_margin=np.asarray([v for _, v in history.get("condition", [])], float))
    atomic_savez(path, **arrays)


def _hash_text(fields) -> str:
    return hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:16]


def _differences(stored: dict, current: dict) -> list:
    """Human-readable differences between two checkpoint identities."""
    out = []
    for key in sorted(set(stored["config"]) | set(current["config"])):
        a, b = stored["config"].get(key, "<absent>"), current["config"].get(key, "<absent>")
        if a != b:
            out.append(f"{key}: checkpoint {a!r}, this run {b!r}")
    for key in ("controller", "treedef", "shapes"):
        if stored.get(key) != current.get(key) and not any(d.startswith("controller") for d in out):
            out.append(f"{key} differs")
    return out


class _Refused(ValueError):
    """A readable checkpoint that must not be resumed."""


def _load_checkpoint(path, template, identity):
    """(step, raw, opt_state, best_raw, best_val, history, bad, stopped) from
    ``path``; ValueError naming the file if it is unreadable, of an older
    format, or written by a run whose config or structure differs."""
    import zipfile

    try:
        with np.load(path, allow_pickle=False) as data:
            files = set(data.files)
            if "identity" not in files:
                raise _Refused(f"checkpoint {path} has no config record (written by an older jaxvs or another program); "
                                 f"start afresh without --resume or use another --out")
            stored = json.loads(str(data["identity"]))
            diff = _differences(stored, identity)
            if diff:
                raise _Refused(f"checkpoint {path} is from another run; " + "; ".join(diff[:4])
                                 + ("; ..." if len(diff) > 4 else ""))
            treedef = jax.tree_util.tree_structure(template)
            leaves = [jnp.asarray(data[f"leaf{i}"]) for i in range(treedef.num_leaves)]
            for leaf, ref in zip(leaves, jax.tree_util.tree_leaves(template)):
                if np.shape(leaf) != np.shape(ref):
                    raise _Refused(f"checkpoint {path}: a leaf has shape {np.shape(leaf)}, expected {np.shape(ref)}")
            raw, opt_state, best_raw = jax.tree_util.tree_unflatten(treedef, leaves)
            history = {"train": data["train_loss"].tolist(),
                       "val": list(zip(data["val_steps"].astype(int).tolist(), data["val_loss"].tolist())),
                       "condition": list(zip(data["cond_steps"].astype(int).tolist(), data["cond_margin"].tolist()))}
            return (int(data["step"]), raw, opt_state, best_raw, float(data["best_val"]), history, int(data["bad"]),
                    bool(data["stopped"]))
    except _Refused:
        raise
    except (OSError, KeyError, EOFError, ValueError, zipfile.BadZipFile) as exc:  # truncated, a pickle, a missing array
        raise ValueError(f"checkpoint {path} is unreadable ({type(exc).__name__}: {exc}); start afresh without --resume") from None


def make_train_step(config: TuneConfig, initial: C.Gains | None = None, *, optimizer=None, run_objective=None,
                    controller=None, robot=None):
    """The jitted optimizer step and its starting point: returns
    ``(train_step, raw, opt_state, train, train_keys)`` where
    ``train_step(raw, opt_state, trajs, keys) -> (raw, opt_state, loss)``.
    ``optimizer`` (an ``optax.GradientTransformation``) replaces the
    config's Adam; ``run_objective`` the weighted objective (see :func:`tune`).
    Call inside ``jax.enable_x64(config.float64)``."""
    dtype = np.float64 if config.float64 else np.float32
    train, train_keys = make_dataset(config.train_runs, config.seed, config.duration, dtype, robot)
    initial = initial_gains(config, controller) if initial is None else initial
    to_raw = initial.to_raw if controller is None else (lambda: controller.to_raw(initial))
    raw = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), to_raw())
    opt = _optimizer(config) if optimizer is None else optimizer
    opt_state = opt.init(raw)
    return _train_step_for(config, optimizer, run_objective, controller, robot), raw, opt_state, train, train_keys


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
#: the optimizer's learning rate, clip norm and step count are arguments, so
#: another seed, dataset, start or optimizer setting reuses the compile
#: (a learning-rate sweep compiles once).
_TRAIN_STEPS: dict = {}


def _train_step_for(config: TuneConfig, optimizer=None, run_objective=None, controller=None, robot=None):
    dtype = np.float64 if config.float64 else np.float32
    key = (config.law, config.switch, config.controller if controller is None else controller, config.sensing,
           config.float64, config.weights, config.phi, optimizer, run_objective, robot)
    if key not in _TRAIN_STEPS:
        sim_config, w, phi = sim_config_for(config, dtype, controller, robot), config.weights, config.phi

        @jax.jit
        def train_step(raw, opt_state, trajs, keys, hyper):
            loss, grads = jax.value_and_grad(objective)(raw, sim_config, trajs, keys, w, phi, run_objective)
            opt = _optimizer(config, hyper) if optimizer is None else optimizer
            updates, opt_state = opt.update(grads, opt_state, raw)
            return optax.apply_updates(raw, updates), opt_state, loss

        _TRAIN_STEPS[key] = train_step
    return TrainStep(_TRAIN_STEPS[key], _hyper(config))


class TrainStep:
    """``step(raw, opt_state, trajs, keys) -> (raw, opt_state, loss)``: the
    jitted optimizer step (``jitted``, shared by every config of the same
    simulation setting) with this config's optimizer settings (``hyper``:
    learning rate, clip norm, step count) bound. ``lower(...)`` lowers the
    shared program; its compiled form takes ``hyper`` as a fifth argument."""

    def __init__(self, jitted, hyper):
        self.jitted, self.hyper = jitted, hyper

    def __call__(self, raw, opt_state, trajs, keys):
        return self.jitted(raw, opt_state, trajs, keys, self.hyper)

    def lower(self, raw, opt_state, trajs, keys):
        return self.jitted.lower(raw, opt_state, trajs, keys, self.hyper)


#: The batch objective, jitted once: weights, phi and run_objective static, the rest data.
def _objective(raw, sim_config, trajectories, keys, weights, phi, run_objective=None):
    return objective(raw, sim_config, trajectories, keys, weights, phi, run_objective)


objective_jit = jax.jit(_objective, static_argnums=(4, 5, 6))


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
        train_step, raw, opt_state, train, train_keys = make_train_step(config, initial, optimizer=optimizer,
                                                                         run_objective=run_objective, controller=controller,
                                                                         robot=robot)
        initial = initial_gains(config, controller) if initial is None else initial
        dtype = np.float64 if config.float64 else np.float32
        sim_config = sim_config_for(config, dtype, controller, robot)
        val, val_keys = make_dataset(config.val_runs, config.seed + 1000, config.duration, dtype, robot)
        w, phi = config.weights, config.phi

        def val_loss_fn(r):
            return objective_jit(r, sim_config, val, val_keys, w, phi, run_objective)
        identity = _checkpoint_identity(config, (raw, opt_state, raw))
        if optimizer is not None or run_objective is not None or controller is not None or robot is not None:  # a resume must use the same hooks
            identity["config"] = dict(identity["config"], optimizer=None if optimizer is None else "custom",
                                      run_objective=_hook_name(run_objective))
            if controller is not None:
                identity["controller"] = identity["config"]["controller"] = controller.name
            if robot is not None:
                identity["config"] = dict(identity["config"], robot=robot.name)
        start, stopped, diverged = 0, False, False
        if resume and checkpoint is not None and Path(checkpoint).is_file():
            start, raw, opt_state, best_raw, best_val, history, bad, stopped = _load_checkpoint(
                checkpoint, (raw, opt_state, raw), identity)
        else:
            best_raw, best_val, history, bad = raw, float(val_loss_fn(raw)), {"train": [], "val": [], "condition": []}, 0
            history["val"].append((0, best_val))
            if not np.isfinite(best_val):
                raise ValueError(f"the objective of the starting gains is not finite ({best_val}); check the config")
        rng = np.random.default_rng(config.seed)
        batches = [rng.choice(config.train_runs, config.batch, replace=False) for _ in range(config.steps)]
        done = start  # optimizer steps taken
        todo = range(start, config.steps) if not stopped else range(0)  # a finished run stays finished
        bar = tqdm(todo, initial=start, total=config.steps, disable=not progress, desc="jaxvs tune", unit="step")
        for step in bar:
            idx = batches[step]
            sub, sub_keys = jax.tree_util.tree_map(lambda x: x[idx], train), train_keys[idx]
            if mesh is not None:
                sub, sub_keys = shard_batch((sub, sub_keys), mesh)
            new_raw, new_opt_state, loss = train_step(raw, opt_state, sub, sub_keys)
            loss = float(loss)
            if not (np.isfinite(loss) and _finite(new_raw, phi, controller)):
                diverged = True  # discard the step; keep the last finite iterate and the best validated gains
                break
            raw, opt_state, done = new_raw, new_opt_state, step + 1
            history["train"].append(loss)
            v = None
            if (step + 1) % config.validate_every == 0 or step + 1 == config.steps:
                v = float(val_loss_fn(raw))
                history["val"].append((step + 1, v))
                history["condition"].append((step + 1, _condition_margin(raw, phi, controller)))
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
                                gains=concrete_gains(physical(jax.tree_util.tree_map(np.asarray, raw), phi, controller)), raw=raw)
                if any([cb(info) is True for cb in callbacks]):  # every callback sees the step
                    stopped = True
            if checkpoint is not None and ((step + 1) % config.checkpoint_every == 0 or stopped or step + 1 == config.steps):
                _save_checkpoint(checkpoint, identity, step + 1, raw, opt_state, best_raw, best_val, history, bad, stopped)
            if stopped:
                break
        bar.close()
        if diverged and checkpoint is not None:  # the last finite state, so a resume does not redo the bad step blindly
            _save_checkpoint(checkpoint, identity, done, raw, opt_state, best_raw, best_val, history, bad, True)
        best = concrete_gains(physical(jax.tree_util.tree_map(np.asarray, best_raw), phi, controller))
        return TuneResult(gains=best, initial_gains=initial, history=history, steps_run=done, stopped_early=stopped and not diverged,
                          diverged=diverged)
