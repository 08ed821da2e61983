"""Gains files: versioned JSON a robot program reads (physical values only),
re-exported by [`jaxvs.io`][jaxvs.io].

Schema ``jaxvs.gains`` version 1::

    {"schema": "jaxvs.gains", "schema_version": 1, "jaxvs_version": "...",
     "controller": "smc", "axes": ["x", "y", "z", "A", "B"],
     "gains": {"lambda_": [5], "beta0": [5], "eps": [5], "phi": [5],
               "margin": [5], "beta": [5]},
     "units": {...}, "surface_scale": [5], "switch": "sat", "law": "implicit",
     "metrics": {...} (optional), "config_hash": "..." (optional),
     "notes": "..." (optional),
     "limits": {"beta_max": [5], "source": {...}, "discrete": {...}} (optional:
               the command limits beta was tuned inside, and where they came from),
     "normalization": {...} (optional: the objective terms at Table 1)}

A classical-PBVS gains file (``"controller": "pbvs"``) has instead
``"gains": {"lambda_0": [5], "lambda_inf": [5], "lambda_slope": [5]}`` and
no switch, law or surface scale. Files name their controller; a file without
``controller`` (written before it was recorded) is an SMC file.

Reading rejects unknown keys, a wrong schema or version, non-finite,
non-positive or out-of-range gains (above ``MAX_GAIN``), booleans where
numbers belong, files over the JSON caps of ``jaxvs.files.read_json``,
any file where beta < phi + beta0 on some axis, and a file whose beta
exceeds its own ``limits.beta_max`` (gains the robot cannot execute). ``eps`` is read in the
file's ``surface_scale`` and converted to the paper's.
Writes are atomic (temp file + rename): an interrupted write leaves the
previous file intact.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import __version__
from .files import atomic_write_json, read_json
from .control import AXES, LAWS, PAPER_SURFACE_SCALE, SWITCHES, Gains, PBVSGains

__all__ = ["SCHEMA", "SCHEMA_VERSION", "save_gains", "load_gains", "read_gains_file", "gains_controller", "UNITS", "tuned_robot",
           "MAX_GAIN"]

SCHEMA = "jaxvs.gains"
SCHEMA_VERSION = 1
UNITS = {
    "lambda_": "1/s",
    "beta0": "m/s (x, y, z) | rad/s (A, B)",
    "phi": "m/s (x, y, z) | rad/s (A, B)",
    "margin": "m/s (x, y, z) | rad/s (A, B)",
    "beta": "m/s (x, y, z) | rad/s (A, B)",
    "eps": "surface units: cm/s (x, y, z) | deg/s (A, B) with the paper's surface scale",
}
_REQUIRED = {"schema", "schema_version", "jaxvs_version", "axes", "gains", "units", "surface_scale", "switch", "law"}
_OPTIONAL = {"metrics", "config_hash", "notes", "controller", "limits", "normalization"}
_GAIN_KEYS = ("lambda_", "beta0", "eps", "phi", "margin", "beta")
_PBVS_REQUIRED = {"schema", "schema_version", "jaxvs_version", "axes", "gains", "units", "controller"}
_PBVS_GAIN_KEYS = ("lambda_0", "lambda_inf", "lambda_slope")
PBVS_UNITS = {k: "1/s" for k in _PBVS_GAIN_KEYS}


def save_gains(path, gains: Gains, *, switch: str = "sat", law: str = "implicit",
               surface_scale=PAPER_SURFACE_SCALE, metrics: dict | None = None,
               config_hash: str | None = None, notes: str | None = None, limits: dict | None = None,
               normalization: dict | None = None) -> Path:
    """Write ``gains`` to a gains file, atomically (a robot program reads it).

    Args:
        path: the file to write (JSON).
        gains: one gains set with (5,) leaves, physical values:
            [`Gains`][jaxvs.control.smc.Gains] or [`PBVSGains`][jaxvs.control.pbvs.PBVSGains].
        switch: the SMC switch (SMC gains only).
        law: the SMC law (SMC gains only).
        surface_scale: the surface scale c eps is in (SMC gains only).
        metrics: what the gains scored (stored as given).
        config_hash: the tuning config's hash.
        notes: free text.
        limits: the command limits the gains were tuned inside
            (``{"beta_max": [5], "source": ..., "discrete": ...}``).
        normalization: the objective terms' Table-1 values.

    Returns:
        The path written.

    Raises:
        ValueError: not one gains set, a non-finite or implausible gain, or
            beta above ``limits``.
    """
    if isinstance(gains, PBVSGains):
        payload = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "jaxvs_version": __version__,
                   "controller": "pbvs", "axes": list(AXES),
                   "gains": {k: [float(v) for v in np.asarray(getattr(gains, k), float)] for k in _PBVS_GAIN_KEYS},
                   "units": PBVS_UNITS}
        for key, value in (("metrics", metrics), ("config_hash", config_hash), ("notes", notes)):
            if value is not None:
                payload[key] = value
        return atomic_write_json(path, payload)
    if not isinstance(gains, Gains):
        raise ValueError(f"gains must be Gains or PBVSGains, got {type(gains).__name__}")
    if any(np.shape(getattr(gains, k)) != (len(AXES),) for k in ("lambda_", "beta0", "eps", "phi", "margin")):
        raise ValueError(f"gains must be one gains set with (5,) leaves, got shapes "
                         f"{[np.shape(getattr(gains, k)) for k in ('lambda_', 'beta0', 'eps', 'phi', 'margin')]}")
    if switch not in SWITCHES:
        raise ValueError(f"unknown switch {switch!r}; choose one of {SWITCHES}")
    if law not in LAWS:
        raise ValueError(f"unknown law {law!r}; choose one of {LAWS}")
    g = gains.as_dict()
    if limits is not None:
        problem = _limits_problem(limits, np.asarray(g["beta"], float))
        if problem:
            raise ValueError(f"save_gains: {problem}")
    payload = {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "jaxvs_version": __version__,
        "controller": "smc",
        "axes": list(AXES),
        "gains": {k: [float(v) for v in g[k]] for k in _GAIN_KEYS},
        "units": UNITS,
        "surface_scale": [float(v) for v in surface_scale],
        "switch": switch,
        "law": law,
    }
    if metrics is not None:
        payload["metrics"] = metrics
    if config_hash is not None:
        payload["config_hash"] = config_hash
    if notes is not None:
        payload["notes"] = notes
    if limits is not None:
        payload["limits"] = limits
    if normalization is not None:
        payload["normalization"] = normalization
    return atomic_write_json(path, payload)


#: The keys of a gains file's ``limits`` record.
_LIMITS_KEYS = {"beta_max", "source", "discrete"}


def _limits_problem(limits, beta) -> str | None:
    """What is wrong with a limits record for gains with switching gain
    ``beta`` (beta_max: 5 positive finite numbers, beta <= beta_max; source:
    a text or an object, with ``robot_name`` a text if present; discrete:
    an object), or None."""
    if not isinstance(limits, dict) or "beta_max" not in limits:
        return "limits must be an object with beta_max (5 numbers, m/s and rad/s)"
    unknown = set(limits) - _LIMITS_KEYS
    if unknown:
        return f"limits has unknown keys {sorted(unknown)} (it holds {sorted(_LIMITS_KEYS)})"
    source = limits.get("source")
    if source is not None and not isinstance(source, (str, dict)):
        return f"limits.source must be a text or an object, got {type(source).__name__}"
    if isinstance(source, dict) and "robot_name" in source and not isinstance(source["robot_name"], str):
        return f"limits.source.robot_name must be a text, got {source['robot_name']!r}"
    if limits.get("discrete") is not None and not isinstance(limits["discrete"], dict):
        return f"limits.discrete must be an object, got {type(limits['discrete']).__name__}"
    bm = limits["beta_max"]
    if not (isinstance(bm, list) and len(bm) == 5
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0 for x in bm)):
        return f"limits.beta_max must be 5 positive finite numbers, got {bm!r}"
    over = beta > np.asarray(bm, float) * (1 + 1e-9)
    if np.any(over):
        return (f"beta exceeds limits.beta_max on axes {[AXES[i] for i in np.flatnonzero(over)]} "
                f"(beta {np.round(beta, 4).tolist()}, beta_max {np.round(bm, 4).tolist()}): the robot or camera cannot execute it")
    return None


def _fail(path, message):
    raise ValueError(f"invalid gains file {path}: {message}")


def tuned_robot(data: dict) -> str | None:
    """The name of the robot a gains file's command limits were computed for
    (``limits.source.robot_name``), or None (no limits, or limits given by hand)."""
    limits = data.get("limits")
    source = limits.get("source") if isinstance(limits, dict) else None
    return source.get("robot_name") if isinstance(source, dict) else None


def gains_controller(data: dict) -> tuple[str, dict]:
    """(name, settings) of the controller a gains file (its validated dict,
    [`read_gains_file`][jaxvs.gains_file.read_gains_file]) was tuned for:
    [`jaxvs.control.make_controller`][jaxvs.control.registry.make_controller]``(name, **settings)``
    builds it. A schema-1 file names ``"smc"`` (also by leaving
    ``controller`` out) with its ``law`` and ``switch``, or ``"pbvs"``."""
    name = data.get("controller", "smc")
    return name, ({"law": data["law"], "switch": data["switch"]} if name == "smc" else {})


def read_gains_file(path) -> dict:
    """Parse and validate a gains file; returns the JSON dict."""
    path = Path(path)
    data = read_json(path, "gains file")
    if not isinstance(data, dict):
        _fail(path, "top level must be an object")
    unknown = set(data) - _REQUIRED - _OPTIONAL
    if unknown:
        _fail(path, f"unknown keys {sorted(unknown)}")
    controller = data.get("controller", "smc")
    if controller not in ("smc", "pbvs"):
        _fail(path, f"controller must be 'smc' or 'pbvs', got {controller!r}")
    if controller == "pbvs":
        return _check_pbvs(path, data)
    missing = _REQUIRED - set(data)
    if missing:
        _fail(path, f"missing keys {sorted(missing)}")
    _check_header(path, data)
    if data["switch"] not in SWITCHES:
        _fail(path, f"switch {data['switch']!r} is not one of {SWITCHES}")
    if data["law"] not in LAWS:
        _fail(path, f"law {data['law']!r} is not one of {LAWS}")
    gains = data["gains"]
    if not isinstance(gains, dict) or set(gains) != set(_GAIN_KEYS):
        _fail(path, f"gains must have exactly the keys {list(_GAIN_KEYS)}")
    _gain_lists(path, gains, _GAIN_KEYS)
    scale = data["surface_scale"]
    if not (isinstance(scale, list) and len(scale) == 5
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0 for x in scale)):
        _fail(path, f"surface_scale must be 5 positive finite numbers, got {scale!r}")
    beta, phi, beta0 = (np.asarray(gains[k], dtype=float) for k in ("beta", "phi", "beta0"))
    if np.any(beta < phi + beta0):
        _fail(path, f"beta < phi + beta0 on axes {[AXES[i] for i in np.flatnonzero(beta < phi + beta0)]} (Lyapunov condition)")
    if not np.allclose(beta, phi + beta0 + np.asarray(gains["margin"], float), rtol=1e-12, atol=1e-15):
        _fail(path, "beta must equal phi + beta0 + margin")
    if "limits" in data:
        problem = _limits_problem(data["limits"], beta)
        if problem:
            _fail(path, problem)
    return data


def _check_header(path, data):
    if data["schema"] != SCHEMA:
        _fail(path, f"schema must be {SCHEMA!r}, got {data['schema']!r}")
    if type(data["schema_version"]) is not int or data["schema_version"] != SCHEMA_VERSION:
        _fail(path, f"schema_version {data['schema_version']!r} is not supported (this jaxvs reads {SCHEMA_VERSION})")
    if data["axes"] != list(AXES):
        _fail(path, f"axes must be {list(AXES)}, got {data['axes']!r}")


#: Largest gain magnitude a file may hold: products of gains and errors stay
#: finite in float32 (a lambda of 1e300 would be inf).
MAX_GAIN = 1e6


def _gain_lists(path, gains, keys):
    for k in keys:
        v = gains[k]
        if not (isinstance(v, list) and len(v) == 5 and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
            _fail(path, f"gains.{k} must be 5 finite numbers, got {v!r}")
        if any(abs(x) > MAX_GAIN for x in v):
            _fail(path, f"gains.{k} must be at most {MAX_GAIN:g} in magnitude (float32-safe), got {v!r}")


def _check_pbvs(path, data):
    extra = set(data) - _PBVS_REQUIRED - _OPTIONAL
    if extra:
        _fail(path, f"keys {sorted(extra)} do not apply to a PBVS gains file")
    missing = _PBVS_REQUIRED - set(data)
    if missing:
        _fail(path, f"missing keys {sorted(missing)}")
    _check_header(path, data)
    gains = data["gains"]
    if not isinstance(gains, dict) or set(gains) != set(_PBVS_GAIN_KEYS):
        _fail(path, f"gains must have exactly the keys {list(_PBVS_GAIN_KEYS)}")
    _gain_lists(path, gains, _PBVS_GAIN_KEYS)
    try:
        PBVSGains(**{k: np.asarray(gains[k], dtype=float) for k in _PBVS_GAIN_KEYS})
    except ValueError as exc:
        _fail(path, str(exc))
    return data


def load_gains(path) -> Gains | PBVSGains:
    """The gains stored in a gains file (exact values).

    The boundary layer eps is converted from the file's ``surface_scale`` to
    the paper's (``PAPER_SURFACE_SCALE``, the built-in loop's):
    eps_paper = eps_file * c_paper / c_file.

    Args:
        path: a file written by [`save_gains`][jaxvs.gains_file.save_gains] (or ``jaxvs tune``).

    Returns:
        [`Gains`][jaxvs.control.smc.Gains], or [`PBVSGains`][jaxvs.control.pbvs.PBVSGains]
            for a PBVS file.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: not a gains file, another schema version, or an
            implausible value (the message names the file and the field).
    """
    data = read_gains_file(path)
    g = data["gains"]
    if data.get("controller", "smc") == "pbvs":
        return PBVSGains(**{k: np.asarray(g[k], dtype=float) for k in _PBVS_GAIN_KEYS})
    values = {k: np.asarray(g[k], dtype=float) for k in ("lambda_", "beta0", "eps", "phi", "margin")}
    # eps is in surface units (|S| = c |e_dot + lambda e| < eps): a file
    # written with another surface scale c' holds eps' = eps c' / c; the
    # loop uses the paper's c, so convert (exact for the paper's scale).
    values["eps"] = values["eps"] * (np.asarray(PAPER_SURFACE_SCALE, float) / np.asarray(data["surface_scale"], float))
    if not np.all(np.abs(values["eps"]) <= MAX_GAIN):  # the cap holds after the conversion too (float32-safe)
        _fail(path, f"eps in the paper's surface scale is {values['eps'].tolist()}, above {MAX_GAIN:g}: "
                    f"the file's surface_scale {data['surface_scale']!r} is implausible")
    try:
        return Gains(**values)
    except ValueError as exc:
        _fail(path, str(exc))
