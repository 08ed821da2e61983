"""The tuning run's configuration ([`TuneConfig`][tuning.TuneConfig]) and its hash."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path

import numpy as np

from jaxvs import control as C
from jaxvs import sim
from jaxvs.names import PAPER_FRAME_RATE
from jaxvs.files import MAX_GAIN, read_json
from jaxvs.camera_file import camera_file_fields, load_camera
from jaxvs.names import DEFAULT_FINAL_REST, ESTIMATOR_GRADIENTS, MIN_RESTING_DURATION, OBJECTIVES, REST_RAMP, SLIDING_MODE
from jaxvs.sim import task_limits as task_limits_mod
from jaxvs.sim.mismatch import NO_MISMATCH, TEST_MISMATCH, TRAIN_MISMATCH, Mismatch

from ._checkpoint import CAMERA_HASH_KEYS
from ._objective import ObjectiveWeights

__all__ = ["TuneConfig", "config_hash", "load_tune_config", "COMMAND_BOUNDS", "MAX_SEED", "rest_frames"]


#: Which command limits bound beta (TuneConfig.command_bound).
COMMAND_BOUNDS = ("robot+camera", "robot", "camera")


# The target's rest at the end of each run by default (TuneConfig.final_rest
# None) and the shortest run that rests: defined in jaxvs.names, which the
# command line's help reads without JAX.


#: Largest seed a TuneConfig takes (the validation and test sets use seed +
#: 1000 and + 2000; JAX keys take 32-bit seeds without x64).
MAX_SEED = 2**30


def rest_frames(config: "TuneConfig") -> int:
    """Frames at the end of each run with the target still (``TuneConfig.rest``)."""
    return int(round(config.rest * PAPER_FRAME_RATE))


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """Everything a tuning run depends on (hashed into the exported file).

    Training, validation and held-out test sets are random smooth target
    trajectories (Exp. I-like starts, then motion within 0.8 phi) with
    independent keys; each run has its own noise seed. Adam with global-norm
    clipping and a cosine learning-rate schedule. Every iterate keeps
    phi + beta0 <= beta <= beta_max. Invalid values raise ValueError naming the field.

    Attributes:
        train_runs: training trajectories.
        val_runs: validation trajectories (early stop and the best gains).
        test_runs: held-out trajectories per held-out set (nominal and mismatch).
        duration: each run's horizon [s].
        batch: trajectories per optimizer step.
        steps: optimizer steps.
        learning_rate: Adam's peak learning rate (cosine schedule).
        clip_norm: the gradient's global-norm clip.
        validate_every: steps between validations.
        patience: validations without improvement before the early stop.
        checkpoint_every: steps between checkpoints.
        seed: the seed of the training, validation and held-out runs.
        phi: the bound on the target's motion the sliding-mode laws assume.
        law: the sliding-mode law's form ("implicit", the paper's eq. 17 with eq. 10's velocity).
        switch: "sat" or "sign".
        float64: run the loop and its gradient in float64 (default float32:
            the same runs, and the gradients agree in direction to a cosine of
            >= 0.99; docs/numerics.md).
        controller: "smc" (per-axis lambda, beta0, eps), "adaptive-smc" (lambda_,
            beta0 with beta_min = phi + beta0, eps, gamma, leak; its beta_max
            the command limit), "pbvs" (ViSP's lambda_0, lambda_inf,
            lambda_slope; no Lyapunov term) or a registered controller's name.
        devices: shard each minibatch over the first that many of
            ``jax.devices()`` (the gradient's mean is all-reduced by XLA); None:
            the default device. In a ``jax.distributed`` job the minibatch is
            sharded over every process's devices: None or ``jax.device_count()``
            (docs/scale-out.md).
        weights: the [`ObjectiveWeights`][tuning.ObjectiveWeights].
        sensing: the sensing preset trained on (`jaxvs.sim.SENSING`).
        arm: the simulated arm (`jaxvs.sim.ARMS`; the paper's by default, whatever the law).
        mismatch: the model mismatch drawn once per training and validation run
            (a [`jaxvs.sim.Mismatch`][jaxvs.sim.mismatch.Mismatch]; default
            `TRAIN_MISMATCH`, which ``describe()`` gives in words; ``NO_MISMATCH``:
            the nominal model).
        test_mismatch: the held-out mismatch set's (wider and shifted, never trained on).
        beta_max: the command limit (5 numbers, m/s and rad/s); None: the robot's
            and camera's ([`jaxvs.sim.command_limits`][jaxvs.sim.task_limits.command_limits]).
        command_bound: which limits make ``beta_max``: "robot+camera", "robot" or "camera".
        robot_margin: the fraction of the joint speeds the command may use.
        max_image_motion: the image motion per frame the command may cause [px].
        discrete_condition: keep the 30 Hz sampled-data margin (sat switch,
            [`jaxvs.control.GainLimits`][jaxvs.control.gain_limits.GainLimits]).
        min_discrete_margin: the margin kept.
        normalize: divide each objective term by its Table-1 value on the
            training set ([`ObjectiveWeights`][tuning.ObjectiveWeights]).
        gradient: how the derivatives pass the estimator
            (``SimConfig.estimator_gradient``): "straight-through" (default: as
            the identity on the pose; 1.6x a forward pass instead of 4.9x) or
            "exact"; objective values are the same either way.
        camera: a camera file ([`jaxvs.camera_file.load_camera`][jaxvs.camera_file.load_camera])
            the loop's camera and estimator use instead of the paper camera (None).
        objective: "bounded" (default: each run's normalized terms saturate at
            `RUN_CAP` times Table 1's mean, so a lost or diverged run adds at
            most [`run_cost_bound`][tuning.run_cost_bound] / n to the mean;
            [`saturate`][tuning.saturate]) or "mean-square" (the plain means).
        cvar: train and validate on the mean of the worst fraction of the runs
            ([`tail_mean`][tuning.tail_mean]); None: the mean of all.
        final_rest: seconds at the end of every run with the target at rest
            ([`jaxvs.sim.mismatch.come_to_rest`][jaxvs.sim.mismatch.come_to_rest]),
            so that the success band is judged at rest; None (default):
            `DEFAULT_FINAL_REST` on runs of at least `MIN_RESTING_DURATION` s
            ([`rest`][tuning.TuneConfig.rest]); 0: moving to the end.
        model: an identified model's file (``jaxvs identify``,
            [`jaxvs.identify.IdentifiedModel`][jaxvs.identify.model.IdentifiedModel]):
            the training and held-out mismatch are centred on it, with widths
            from its intervals ([`to_mismatch`][jaxvs.identify.model.IdentifiedModel.to_mismatch]).
    """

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
    robot_margin: float = task_limits_mod.ROBOT_MARGIN
    max_image_motion: float = task_limits_mod.MAX_IMAGE_MOTION
    discrete_condition: bool = True
    min_discrete_margin: float = 0.5
    normalize: bool = True
    gradient: str = "straight-through"
    camera: str | None = None
    objective: str = "bounded"
    cvar: float | None = None
    final_rest: float | None = None
    model: str | None = None

    @property
    def rest(self) -> float:
        """Seconds at the end of each run with the target at rest: ``final_rest``,
        or with None `DEFAULT_FINAL_REST` on runs of at least
        `MIN_RESTING_DURATION` s and none on shorter ones."""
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
        if v and rest_frames(self) + round(REST_RAMP * PAPER_FRAME_RATE) > round(self.duration * PAPER_FRAME_RATE) - 2:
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
        if self.controller not in C.registered_controllers():
            raise ValueError(f"TuneConfig.controller must be a registered controller ({', '.join(C.registered_controllers())}; "
                             f"jaxvs.control.register_controller adds one), got {self.controller!r}")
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
        if self.cvar is not None and (isinstance(self.cvar, bool) or not isinstance(self.cvar, (int, float))
                                      or not np.isfinite(self.cvar) or not 0 < self.cvar <= 1):
            raise ValueError(f"TuneConfig.cvar must be None or a fraction in (0, 1] of the runs, got {self.cvar!r}")
        if self.gradient not in ESTIMATOR_GRADIENTS:
            raise ValueError(f"TuneConfig.gradient must be one of {ESTIMATOR_GRADIENTS}, got {self.gradient!r}")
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
                                 f"holds, jaxvs.files.MAX_GAIN), got {bm!r}")
            object.__setattr__(self, "beta_max", tuple(float(x) for x in bm))
            if isinstance(self.tuned_controller().initial_params(), (C.Gains, C.AdaptiveGains)):
                C.GainLimits(beta_max=self.beta_max).check(self.phi, name="TuneConfig.beta_max")

    @property
    def controller_settings(self) -> dict:
        """The settings the tuned controller is built with: ``law`` and
        ``switch`` for the sliding-mode laws (``"smc"``, ``"adaptive-smc"``,
        whose settings they are); none for another registered controller (its defaults)."""
        return {"law": self.law, "switch": self.switch} if self.controller in SLIDING_MODE else {}

    def tuned_controller(self):
        """The controller this config tunes ([`jaxvs.control.make_controller`][jaxvs.control.registry.make_controller]
        of ``controller`` with [`controller_settings`][tuning.TuneConfig.controller_settings])."""
        return C.make_controller(self.controller, **self.controller_settings)


def config_hash(config: TuneConfig) -> str:
    """The config's identity, stored in the exported file.

    Args:
        config: the [`TuneConfig`][tuning.TuneConfig].

    Returns:
        sha256 of the config's JSON, its first 16 hex digits (``devices`` left
            out: where a run ran does not change its result).
    """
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
        fields["camera"] = {k: v for k, v in camera_file_fields(config.camera).items() if k in CAMERA_HASH_KEYS}
    text = json.dumps(fields, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def load_tune_config(path) -> TuneConfig:
    """A TuneConfig from a JSON file of its fields (``weights`` a nested object).

    Args:
        path: the JSON file.

    Returns:
        The [`TuneConfig`][tuning.TuneConfig].

    Raises:
        FileNotFoundError: no such file.
        ValueError: an unknown key or a bad value, naming it.
    """
    path = Path(path)
    data = read_json(path, "tune config")
    if not isinstance(data, dict):
        raise ValueError(f"tune config {path}: top level must be an object")
    fields = {f.name for f in dataclasses.fields(TuneConfig)}
    unknown = set(data) - fields
    if unknown:
        raise ValueError(f"tune config {path}: unknown keys {sorted(unknown)}; known: {sorted(fields)}")
    if "weights" in data:
        w = data["weights"]
        wfields = {f.name for f in dataclasses.fields(ObjectiveWeights)}
        if not isinstance(w, dict) or set(w) - wfields:
            raise ValueError(f"tune config {path}: weights must be an object with keys from {sorted(wfields)}")
        for k, v in w.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"tune config {path}: weights.{k} must be a finite number >= 0, got {v!r}")
        data["weights"] = ObjectiveWeights(**w)
    for name in ("mismatch", "test_mismatch"):
        if name in data:
            data[name] = NO_MISMATCH if data[name] is None else Mismatch.from_dict(data[name], name=f"tune config {path}: {name}")
    if isinstance(data.get("beta_max"), list):
        data["beta_max"] = tuple(data["beta_max"])
    try:
        return TuneConfig(**data)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"tune config {path}: {exc}") from exc
