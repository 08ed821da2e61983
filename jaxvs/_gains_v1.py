"""Schema 1 of the gains file (jaxvs 0.1), read only: such files keep
loading, with their meaning, through [`jaxvs.io.load_gains`][jaxvs.io.load_gains].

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

A classical-PBVS file (``"controller": "pbvs"``) has instead
``"gains": {"lambda_0": [5], "lambda_inf": [5], "lambda_slope": [5]}`` and
no switch, law or surface scale; a file without ``controller`` is an SMC
file. ``eps`` is in the file's ``surface_scale`` (surface units).
"""

from __future__ import annotations

import math

import numpy as np

from .control import AXES, LAWS, PAPER_SURFACE_SCALE, SWITCHES, Gains, PBVSGains
from .files import MAX_GAIN

__all__ = ["read_v1", "load_v1", "v1_controller", "limits_problem"]

SCHEMA = "jaxvs.gains"
_REQUIRED = {"schema", "schema_version", "jaxvs_version", "axes", "gains", "units", "surface_scale", "switch", "law"}
_OPTIONAL = {"metrics", "config_hash", "notes", "controller", "limits", "normalization"}
_GAIN_KEYS = ("lambda_", "beta0", "eps", "phi", "margin", "beta")
_PBVS_REQUIRED = {"schema", "schema_version", "jaxvs_version", "axes", "gains", "units", "controller"}
_PBVS_GAIN_KEYS = ("lambda_0", "lambda_inf", "lambda_slope")


def v1_controller(data: dict) -> tuple[str, dict]:
    """(name, settings) of a schema-1 file: ``"smc"`` (also by leaving
    ``controller`` out) with its ``law`` and ``switch``, or ``"pbvs"``."""
    name = data.get("controller", "smc")
    return name, ({"law": data["law"], "switch": data["switch"]} if name == "smc" else {})


def limits_problem(limits, bound, key: str = "beta_max", text_source: bool = True) -> str | None:
    """What is wrong with a gains file's limits record for a law whose
    command is bounded by ``bound`` (5,) (None: not checked), or None. The
    record holds ``key`` (5 positive finite numbers, bound <= them: schema
    1's ``beta_max``, schema 2's ``u_max``), ``source`` (an object with
    ``robot_name`` a text if present; schema 1 also a text) and
    ``discrete`` (an object)."""
    keys = {key, "source", "discrete"}
    if not isinstance(limits, dict) or key not in limits:
        return f"limits must be an object with {key} (5 numbers, m/s and rad/s)"
    unknown = set(limits) - keys
    if unknown:
        return f"limits has unknown keys {sorted(unknown)} (it holds {sorted(keys)})"
    source = limits.get("source")
    if source is not None and not isinstance(source, (str, dict) if text_source else dict):
        return f"limits.source must be {'a text or ' if text_source else ''}an object, got {type(source).__name__}"
    if isinstance(source, dict) and "robot_name" in source and not isinstance(source["robot_name"], str):
        return f"limits.source.robot_name must be a text, got {source['robot_name']!r}"
    if limits.get("discrete") is not None and not isinstance(limits["discrete"], dict):
        return f"limits.discrete must be an object, got {type(limits['discrete']).__name__}"
    top = limits[key]
    if not (isinstance(top, list) and len(top) == 5
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0 for x in top)):
        return f"limits.{key} must be 5 positive finite numbers, got {top!r}"
    if bound is not None:
        over = bound > np.asarray(top, float) * (1 + 1e-9)
        if np.any(over):
            what = "beta" if key == "beta_max" else "the switching gain"
            return (f"{what} exceeds limits.{key} on axes {[AXES[i] for i in np.flatnonzero(over)]} "
                    f"(beta {np.round(bound, 4).tolist()}, {key} {np.round(top, 4).tolist()}): the robot or camera cannot execute it")
    return None


def _fail(path, message):
    raise ValueError(f"invalid gains file {path}: {message}")


def read_v1(path, data: dict) -> dict:
    """Validate a schema-1 file's parsed ``data`` (read from ``path``); returns it."""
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
        problem = limits_problem(data["limits"], beta)
        if problem:
            _fail(path, problem)
    return data


def _check_header(path, data):
    if data["schema"] != SCHEMA:
        _fail(path, f"schema must be {SCHEMA!r}, got {data['schema']!r}")
    if data["axes"] != list(AXES):
        _fail(path, f"axes must be {list(AXES)}, got {data['axes']!r}")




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


def load_v1(path, data: dict) -> Gains | PBVSGains:
    """The gains of a validated schema-1 file (exact values): eps converted
    from the file's ``surface_scale`` to the paper's (``PAPER_SURFACE_SCALE``,
    the built-in loop's), eps_paper = eps_file * c_paper / c_file."""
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
