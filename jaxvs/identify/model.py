"""What identification found: [`IdentifiedModel`][jaxvs.identify.model.IdentifiedModel], its file and the
simulator's faults and training mismatch it stands for."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from ..files import atomic_write_json, jsonable, read_json

__all__ = ["Parameter", "IdentifiedModel", "MODEL_SCHEMA", "MODEL_SCHEMA_VERSION", "PARAMETERS"]

MODEL_SCHEMA = "jaxvs.model"
MODEL_SCHEMA_VERSION = 1
#: The identified parameters, their SI unit and the unit and scale they are shown in.
PARAMETERS = {
    "focal_error": ("1", "%", 100.0),
    "mount_x": ("m", "mm", 1e3), "mount_y": ("m", "mm", 1e3), "mount_z": ("m", "mm", 1e3),
    "mount_roll": ("rad", "deg", 180.0 / math.pi), "mount_pitch": ("rad", "deg", 180.0 / math.pi),
    "mount_yaw": ("rad", "deg", 180.0 / math.pi),
    "latency": ("frames", "frames", 1.0),
    "servo_time_constant": ("s", "ms", 1e3),
    "pixel_sigma": ("px", "px", 1.0),
}
MOUNT = ("mount_x", "mount_y", "mount_z", "mount_roll", "mount_pitch", "mount_yaw")


@dataclasses.dataclass(frozen=True)
class Parameter:
    """One identified value with its 95 % interval.

    Attributes:
        value: the value [SI units, `PARAMETERS`]; None when not identifiable.
        low: the interval's lower end, or None.
        high: the interval's upper end, or None.
        identifiable: False when the log does not excite it (or its fit's
            residuals fail the checks); ``reason`` then says why.
        reason: why it is not identifiable ("" when it is).
    """

    value: float | None
    low: float | None
    high: float | None
    identifiable: bool
    reason: str = ""

    def as_dict(self) -> dict:
        return {"value": self.value, "low": self.low, "high": self.high, "identifiable": self.identifiable,
                "reason": self.reason}

    @property
    def half_width(self) -> float:
        if self.low is None or self.high is None:
            return math.inf
        return 0.5 * (self.high - self.low)


def _number_or_none(where, v):
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{where} must be a finite number or null, got {v!r}")
    return float(v)


@dataclasses.dataclass(frozen=True)
class IdentifiedModel:
    """The camera and arm a servo log was recorded with ([`jaxvs.identify.identify`][jaxvs.identify.identify]).

    Attributes:
        parameters: name -> [`Parameter`][jaxvs.identify.model.Parameter] for
            each of `PARAMETERS` (focal_error: real fx, fy = (1 + it) x the
            model's; mount_*: the real camera's pose in the modelled camera
            frame, `jaxvs.sim.Faults.mount_error`; latency: frames from a
            command sent to its running on the arm, all of it, the simulated
            arm's own ``SimConfig.latency`` included; servo_time_constant: the
            arm's first-order lag [s]; pixel_sigma: the pixel noise per
            coordinate [px]).
        robot: the robot's name.
        frames: the frames the camera fit used.
        segments: the stretches with the target at rest.
        residual_rms: the camera fit's residual RMS [px].
        source: the log's path or origin.
    """

    parameters: dict
    robot: str = ""
    frames: int = 0
    segments: int = 0
    residual_rms: float = math.nan
    source: str = ""

    def __post_init__(self):
        missing = [k for k in PARAMETERS if k not in self.parameters]
        if missing:
            raise ValueError(f"IdentifiedModel.parameters: missing {missing}")
        unknown = [k for k in self.parameters if k not in PARAMETERS]
        if unknown:
            raise ValueError(f"IdentifiedModel.parameters: unknown {unknown}; known: {list(PARAMETERS)}")
        for k, p in self.parameters.items():
            if not isinstance(p, Parameter):
                raise ValueError(f"IdentifiedModel.parameters[{k!r}] must be a Parameter, got {type(p).__name__}")
            if p.identifiable and p.value is None:
                raise ValueError(f"IdentifiedModel.parameters[{k!r}]: identifiable but without a value")

    def __getitem__(self, name: str) -> Parameter:
        return self.parameters[name]

    def value(self, name: str, default: float = 0.0) -> float:
        """The identified value, or ``default`` (the nominal model's) when not identifiable."""
        p = self.parameters[name]
        return float(p.value) if p.identifiable else default

    @property
    def mount_error(self) -> np.ndarray:
        """(6,) [m, rad]: the hand-eye error (0 where not identifiable)."""
        return np.array([self.value(k) for k in MOUNT])

    def unidentifiable(self) -> list:
        return [k for k, p in self.parameters.items() if not p.identifiable]

    # -- to the simulator -----------------------------------------------------
    def to_faults(self, config=None):
        """The [`jaxvs.sim.Faults`][jaxvs.sim.sensor.Faults] of this model on ``config``'s loop
        (default [`jaxvs.sim.default_sim_config`][jaxvs.sim.config.default_sim_config]): the focal and hand-eye
        errors, the latency beyond ``config.latency``, the servo lag relative
        to ``config.servo_time_constant`` and the pixel noise relative to
        ``config.pixel_sigma``; what is not identifiable stays nominal."""
        from ..sim import Faults, default_sim_config

        config = default_sim_config() if config is None else config
        latency = int(self.value("latency", config.latency)) - int(config.latency)
        tau0 = float(config.servo_time_constant)
        lag = self.value("servo_time_constant", tau0) / tau0 if tau0 > 0 else 1.0
        sigma = self.value("pixel_sigma", float(config.pixel_sigma))
        return Faults(focal_error=np.float32(self.value("focal_error")), mount_error=self.mount_error.astype(np.float32),
                      latency=np.int32(min(max(latency, 0), 10)), servo_lag_scale=np.float32(min(max(lag, 0.0), 20.0)),
                      pixel_noise_scale=np.float32(min(sigma / float(config.pixel_sigma), 100.0)))

    def to_mismatch(self, base=None, config=None):
        """A [`jaxvs.sim.Mismatch`][jaxvs.sim.mismatch.Mismatch] centred on this model, with widths
        from its intervals (the half-width of each 95 % interval; each hand-eye
        coordinate's width is the largest of the three); what is not
        identifiable keeps ``base``'s range (default the training mismatch,
        `jaxvs.sim.mismatch.TRAIN_MISMATCH`), and so does the target speed."""
        from ..sim import default_sim_config
        from ..sim.mismatch import MAX_SCALE, TRAIN_MISMATCH

        base = TRAIN_MISMATCH if base is None else base
        config = default_sim_config() if config is None else config
        if self.robot and self.robot != config.robot.name:
            raise ValueError(f"it was identified on the robot {self.robot!r}; the loop simulates {config.robot.name!r}")
        values = {}
        f = self["focal_error"]
        if f.identifiable:
            values.update(focal_centre=float(f.value), focal_error=float(f.half_width))
        t_ok = all(self[k].identifiable for k in MOUNT[:3])
        r_ok = all(self[k].identifiable for k in MOUNT[3:])
        centre = [0.0] * 6
        if t_ok:
            centre[:3] = [float(self[k].value) for k in MOUNT[:3]]
            values["mount_translation"] = max(self[k].half_width for k in MOUNT[:3])
        if r_ok:
            centre[3:] = [math.degrees(float(self[k].value)) for k in MOUNT[3:]]
            values["mount_rotation"] = math.degrees(max(self[k].half_width for k in MOUNT[3:]))
        if t_ok or r_ok:
            values["mount_centre"] = tuple(centre)
        # Out of the simulator's range, a value is refused, not clamped: a clamped cell is not the one identified.
        if self["latency"].identifiable:
            from ..sim.config import MAX_LATENCY

            total = float(self["latency"].value)
            extra = total - int(config.latency)
            if total != round(total) or not 0 <= extra <= MAX_LATENCY:
                raise ValueError(f"latency: {total:g} frames is not a whole number of frames from the loop's "
                                 f"{int(config.latency)} to {int(config.latency) + MAX_LATENCY}")
            values["latency"] = (int(round(extra)), int(round(extra)))
        tau, tau0 = self["servo_time_constant"], float(config.servo_time_constant)
        if tau.identifiable and tau0 > 0 and math.isfinite(tau.high):
            if tau.high / tau0 > MAX_SCALE["servo_lag"]:
                raise ValueError(f"servo_time_constant: up to {tau.high:g} s is more than {MAX_SCALE['servo_lag']:g}x the "
                                 f"loop's {tau0:g} s")
            values["servo_lag"] = (max(tau.low, 0.0) / tau0, tau.high / tau0)
        s = self["pixel_sigma"]
        if s.identifiable:
            sigma0 = float(config.pixel_sigma)
            if not (s.low > 0 and s.high / sigma0 <= MAX_SCALE["pixel_noise"]):
                raise ValueError(f"pixel_sigma: [{s.low:g}, {s.high:g}] px is not a noise level from above 0 to "
                                 f"{MAX_SCALE['pixel_noise']:g}x the loop's {sigma0:g} px")
            values["pixel_noise"] = (s.low / sigma0, s.high / sigma0)
        return dataclasses.replace(base, **values)

    # -- files ------------------------------------------------------------------
    def as_dict(self) -> dict:
        return {"schema": MODEL_SCHEMA, "schema_version": MODEL_SCHEMA_VERSION, "robot": self.robot,
                "frames": self.frames, "segments": self.segments, "residual_rms": self.residual_rms,
                "source": self.source, "units": {k: v[0] for k, v in PARAMETERS.items()},
                "parameters": {k: p.as_dict() for k, p in self.parameters.items()}}

    def save(self, path) -> Path:
        """Write the model as JSON (atomic)."""
        from .. import __version__

        return atomic_write_json(path, jsonable({**self.as_dict(), "jaxvs_version": __version__}))

    @classmethod
    def from_dict(cls, data: dict, where: str = "model") -> "IdentifiedModel":
        if not isinstance(data, dict) or data.get("schema") != MODEL_SCHEMA:
            raise ValueError(f"{where}: schema must be {MODEL_SCHEMA!r} (a file jaxvs identify writes)")
        if data.get("schema_version") != MODEL_SCHEMA_VERSION:
            raise ValueError(f"{where}: schema_version {data.get('schema_version')!r} is not supported "
                             f"(this jaxvs reads {MODEL_SCHEMA_VERSION})")
        raw = data.get("parameters")
        if not isinstance(raw, dict):
            raise ValueError(f"{where}: parameters must be an object")
        params = {}
        for k, p in raw.items():
            if not isinstance(p, dict) or set(p) - {"value", "low", "high", "identifiable", "reason"}:
                raise ValueError(f"{where}: parameters.{k} must hold value, low, high, identifiable, reason")
            if not isinstance(p.get("identifiable"), bool):
                raise ValueError(f"{where}: parameters.{k}.identifiable must be true or false")
            vals = {n: _number_or_none(f"{where}: parameters.{k}.{n}", p.get(n)) for n in ("value", "low", "high")}
            if p["identifiable"] and None in (vals["value"], vals["low"], vals["high"]):
                raise ValueError(f"{where}: parameters.{k} is identifiable but lacks a value or interval")
            if p["identifiable"] and not vals["low"] <= vals["value"] <= vals["high"]:
                raise ValueError(f"{where}: parameters.{k}: the value lies outside its interval")
            params[k] = Parameter(identifiable=p["identifiable"], reason=str(p.get("reason", "")), **vals)
        try:
            return cls(parameters=params, robot=str(data.get("robot", "")), frames=int(data.get("frames", 0)),
                       segments=int(data.get("segments", 0)),
                       residual_rms=float(data.get("residual_rms") if data.get("residual_rms") is not None else math.nan),
                       source=str(data.get("source", "")))
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None

    @classmethod
    def load(cls, path) -> "IdentifiedModel":
        """Read and validate a model file (`save`)."""
        return cls.from_dict(read_json(path, "model file"), where=f"model file {path}")

    # -- the table --------------------------------------------------------------
    def table(self) -> str:
        """The table ``jaxvs identify`` prints: value, 95 % interval, identifiable?"""
        rows = [("parameter", "value", "95 % interval", "identifiable")]
        notes = []
        for k, p in self.parameters.items():
            shown, scale = PARAMETERS[k][1], PARAMETERS[k][2]
            fmt = (lambda v: f"{v * scale:.0f}") if k == "latency" else (lambda v: f"{v * scale:.3g}")
            name = f"{k} [{shown}]"
            if p.identifiable:
                rows.append((name, fmt(p.value), f"[{fmt(p.low)}, {fmt(p.high)}]", "yes"))
            else:
                rows.append((name, "-", "-", "no"))
                notes.append(f"  {k}: {p.reason}")
        widths = [max(len(r[i]) for r in rows) for i in range(4)]
        lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
        lines.insert(1, "  ".join("-" * w for w in widths))
        out = "\n".join(lines)
        out += (f"\n{self.frames} frames in {self.segments} stretches with the target at rest; "
                f"pixel residual RMS {self.residual_rms:.3g} px")
        if notes:
            out += "\nnot identifiable:\n" + "\n".join(notes)
        return out
