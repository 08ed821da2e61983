"""Files a robot program or a user keeps, in versioned JSON: gains files
([`save_gains`][jaxvs.io.save_gains] / [`load_gains`][jaxvs.io.load_gains]) and camera files
(intrinsics and lens distortion, [`save_camera`][jaxvs.camera_file.save_camera] /
[`load_camera`][jaxvs.camera_file.load_camera], written by ``jaxvs calibrate``); camera mount files are in
[`jaxvs.mount_file`][jaxvs.mount_file]. ``docs/design-0.2.md`` gives the gains file's design.

Schema ``jaxvs.gains`` version 2 (written since jaxvs 0.2)::

    {"schema": "jaxvs.gains", "schema_version": 2, "jaxvs_version": "...",
     "controller": {"name": "smc", "settings": {"law": "implicit", "switch": "sat", ...}},
     "axes": ["x", "y", "z", "A", "B"],
     "params": {"lambda_": [5], "beta0": [5], "eps": [5], "phi": [5], "margin": [5]},
     "units": {"lambda_": "1/s", ...},
     "derived": {"beta": [5]}                       (optional: values a reader may want),
     "limits": {"u_max": [5], "source": {...}, "discrete": {...}}   (optional),
     "loop": {...}, "metrics": {...}, "normalization": {...},
     "config_hash": "...", "notes": "..."           (optional)}

* ``controller``: a registered name ([`jaxvs.control.registry`][jaxvs.control.registry]) and
  its factory's settings: ``make_controller(name, **settings)`` rebuilds the
  law. A name the reading process has not registered is refused in one line.
* ``params``: the controller's parameter pytree leaf by leaf, keyed by the
  leaf's path (``"lambda_"``; ``"gains.lambda_"`` inside the adaptive law's
  params; ``"kp"`` for a user's ``PIDParams.kp``), each a nested list of the
  shape ``initial_params()`` has. Reading refuses a missing, extra,
  mis-shaped, non-finite or out-of-range (above `MAX_GAIN`) entry, then
  builds the parameter classes, whose own checks run (``Gains``: positive
  lambda_, eps, beta0; beta = phi + beta0 + margin >= phi + beta0).
* SI throughout: a sliding-mode law's eps is stored as its boundary layer
  of S / c in m/s and rad/s (c its surface scale); ``Gains.eps`` in the API
  keeps the surface units the law is written in, converted both ways.
* ``limits.u_max`` (5,) [m/s | rad/s] bounds every command; a sliding-mode
  law's switching gain (its largest, beta_max, for the adaptive law) must
  not exceed it. ``source`` says where the limits came from (a robot's name
  as ``robot_name``, or ``"given"``).

Version 1 files (jaxvs 0.1: ``"gains"`` with eps in ``surface_scale``
units, ``"controller": "smc" | "pbvs"``, ``limits.beta_max``) keep loading
through ``jaxvs._gains_v1``. Writes are atomic (temp file + rename): an
interrupted write leaves the previous file intact.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import jax
import numpy as np

from . import __version__
from ._gains_v1 import limits_problem, load_v1, read_v1, v1_controller
from .control import AXES, PAPER_SURFACE_SCALE, AdaptiveGains, Gains
from .files import MAX_GAIN, atomic_write_json, read_schema_json

__all__ = ["SCHEMA", "SCHEMA_VERSION", "READ_VERSIONS", "save_gains", "load_gains", "read_gains_file", "read_gains", "gains_controller",
           "controller_settings", "UNITS", "tuned_robot", "command_bound"]

SCHEMA = "jaxvs.gains"
#: The version written; `READ_VERSIONS` the ones read.
SCHEMA_VERSION = 2
READ_VERSIONS = (1, 2)
_SPEED = "m/s (x, y, z) | rad/s (A, B)"
#: Units of the built-in controllers' parameters, by leaf name (a user's: "").
UNITS = {"lambda_": "1/s", "beta0": _SPEED, "eps": _SPEED + " (the boundary layer of S / c)", "phi": _SPEED,
         "margin": _SPEED, "gamma": "1/s", "leak": "1/s", "beta_max": _SPEED, "lambda_0": "1/s", "lambda_inf": "1/s",
         "lambda_slope": "1/s"}
_REQUIRED = {"schema", "schema_version", "jaxvs_version", "controller", "axes", "params", "units"}
_OPTIONAL = {"derived", "limits", "loop", "metrics", "normalization", "config_hash", "notes"}


def _fail(path, message):
    raise ValueError(f"invalid gains file {path}: {message}")


def _jsonable(value):
    if isinstance(value, (tuple, list)):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (np.generic, np.ndarray)):
        return _jsonable(value.tolist())
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise ValueError(f"controller setting {value!r} ({type(value).__name__}) cannot be written to a gains file")


def controller_settings(controller) -> dict:
    """The settings ``make_controller(controller.name, **settings)`` rebuilds a controller from.

    Args:
        controller: a controller object: its ``settings()`` if it defines one
            (the built-in laws), else a dataclass's init fields.

    Returns:
        A dict of JSON values (empty for a controller with neither).
    """
    if callable(getattr(controller, "settings", None)):
        return _jsonable(dict(controller.settings()))
    if dataclasses.is_dataclass(controller):
        return _jsonable({f.name: getattr(controller, f.name) for f in dataclasses.fields(controller) if f.init})
    return {}


def _surface_scale(controller):
    scale = getattr(getattr(controller, "config", None), "surface_scale", None)
    return np.asarray(PAPER_SURFACE_SCALE if scale is None else scale, float)


def _map_gains(params, fn):
    """``params`` with every `Gains` inside it (itself, or a dataclass field) replaced by ``fn(gains)``."""
    if isinstance(params, Gains):
        return fn(params)
    if dataclasses.is_dataclass(params) and not isinstance(params, type):
        return dataclasses.replace(params, **{f.name: _map_gains(getattr(params, f.name), fn)
                                              for f in dataclasses.fields(params) if f.init})
    return params


def _rebuild(params):
    """The same parameters built by their classes (so their checks run), float64 leaves."""
    if dataclasses.is_dataclass(params) and not isinstance(params, type):
        return type(params)(**{f.name: _rebuild(getattr(params, f.name)) for f in dataclasses.fields(params) if f.init})
    return jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), params)


def _leaves(params) -> dict:
    """{path: leaf} of a parameter pytree ("lambda_", "gains.eps", "['kp']")."""
    flat, _ = jax.tree_util.tree_flatten_with_path(params)
    return {jax.tree_util.keystr(p).lstrip("."): leaf for p, leaf in flat}


def command_bound(params):
    """The most a sliding-mode law's command can be per axis.

    Args:
        params: a controller's parameters.

    Returns:
        Its switching gain beta (5,) [m/s | rad/s] as float64 (beta_max for the
            adaptive law), or None for a law without one (PBVS, a user's).
    """
    beta = getattr(params, "beta", None)
    return None if beta is None else np.asarray(beta, np.float64)


def _limits_problem(limits, bound) -> str | None:
    return limits_problem(limits, bound, key="u_max", text_source=False)


def _resolve(controller, params):
    from .control import controller_for_params, make_controller, resolve_controller

    if controller is None:
        entry = controller_for_params(params)
        if entry is None:
            raise ValueError(f"save_gains: pass controller= (a name or the controller): {type(params).__name__} "
                             "is no registered controller's parameter class")
        return make_controller(entry.name)
    return resolve_controller(controller)


def save_gains(path, params, *, controller=None, limits: dict | None = None, loop: dict | None = None,
               metrics: dict | None = None, config_hash: str | None = None, notes: str | None = None,
               normalization: dict | None = None) -> Path:
    """Write a controller's parameters to a gains file (schema 2), atomically.

    Args:
        path: the file to write (JSON).
        params: one parameter set of a registered controller (``Gains``,
            ``PBVSGains``, ``AdaptiveGains``, a user's pytree), physical values.
        controller: the controller (a registered name or the object; its
            settings are written); None: the registered controller whose
            parameter class ``params`` is, with its default settings.
        limits: the command limits the parameters were tuned inside
            (``{"u_max": [5], "source": {...}, "discrete": {...}}``).
        loop: the loop's tuned settings beyond the controller's (an object).
        metrics: what the parameters scored (stored as given).
        config_hash: the tuning config's hash.
        notes: free text.
        normalization: the objective terms' Table-1 values.

    Returns:
        The path written.

    Raises:
        ValueError: params that are not the controller's (structure or
            shapes), a non-finite or implausible value, a switching gain above
            ``limits.u_max``, or a controller its settings do not rebuild.
    """
    from .control import make_controller

    ctrl = _resolve(controller, params)
    settings = controller_settings(ctrl)
    try:
        rebuilt = make_controller(ctrl.name, **settings)
    except ValueError as exc:
        raise ValueError(f"save_gains: controller {ctrl.name!r} is not rebuilt from its settings {settings}: {exc}") from None
    if controller_settings(rebuilt) != settings:
        raise ValueError(f"save_gains: make_controller({ctrl.name!r}, **settings) gives other settings than the controller's "
                         f"({controller_settings(rebuilt)} against {settings}): give it a settings() method")
    template = _leaves(ctrl.initial_params())
    given = _leaves(params)
    if set(given) != set(template) or any(np.shape(given[k]) != np.shape(template[k]) for k in template):
        raise ValueError(f"save_gains: params must be one parameter set of {ctrl.name!r} with the leaves "
                         f"{ {k: np.shape(v) for k, v in template.items()} }, got { {k: np.shape(v) for k, v in given.items()} }")
    values = {k: np.asarray(v, np.float64) for k, v in given.items()}
    bad = [k for k, v in values.items() if not np.all(np.isfinite(v)) or np.any(np.abs(v) > MAX_GAIN)]
    if bad:
        raise ValueError(f"save_gains: params {bad} must be finite and at most {MAX_GAIN:g} in magnitude (float32-safe)")
    params = _rebuild(params)  # the classes' own checks
    bound = command_bound(params)
    if limits is not None:
        problem = _limits_problem(limits, bound)
        if problem:
            raise ValueError(f"save_gains: {problem}")
    scale = _surface_scale(ctrl)
    si = _map_gains(params, lambda g: dataclasses.replace(g, eps=np.asarray(g.eps, np.float64) / scale))
    leaves = {k: np.asarray(v, np.float64).tolist() for k, v in _leaves(si).items()}
    payload = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "jaxvs_version": __version__,
               "controller": {"name": ctrl.name, "settings": settings}, "axes": list(AXES), "params": leaves,
               "units": {k: UNITS.get(k.rsplit(".", 1)[-1], "") for k in leaves}}
    if isinstance(params, Gains):
        payload["derived"] = {"beta": np.asarray(params.beta, float).tolist()}
    elif isinstance(params, AdaptiveGains):
        payload["derived"] = {"beta_min": np.asarray(params.beta_min, float).tolist()}
    for key, value in (("limits", limits), ("loop", loop), ("metrics", metrics), ("normalization", normalization),
                       ("config_hash", config_hash), ("notes", notes)):
        if value is not None:
            payload[key] = value
    if loop is not None and not isinstance(loop, dict):
        raise ValueError(f"save_gains: loop must be an object, got {type(loop).__name__}")
    return atomic_write_json(path, payload)


def _numbers(value, where, path):
    """A float64 array of a nested list of numbers (no bools, all finite, at most MAX_GAIN)."""
    def ok(v):
        if isinstance(v, list):
            return all(ok(x) for x in v)
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and abs(v) <= MAX_GAIN
    if not ok(value):
        _fail(path, f"{where} must hold finite numbers of at most {MAX_GAIN:g} in magnitude, got {value!r}")
    try:
        return np.asarray(value, np.float64)
    except ValueError:
        _fail(path, f"{where} must be a regular nested list of numbers, got {value!r}")


def _controller_v2(path, data):
    from .control import make_controller

    spec = data["controller"]
    if not (isinstance(spec, dict) and set(spec) == {"name", "settings"} and isinstance(spec["name"], str)
            and isinstance(spec["settings"], dict)):
        _fail(path, f"controller must be {{'name': text, 'settings': object}}, got {spec!r}")
    try:
        return make_controller(spec["name"], **spec["settings"])
    except ValueError as exc:
        _fail(path, str(exc))


def _params_v2(path, data, ctrl):
    template = ctrl.initial_params()
    flat, treedef = jax.tree_util.tree_flatten_with_path(template)
    names = [jax.tree_util.keystr(p).lstrip(".") for p, _ in flat]
    given = data["params"]
    if not isinstance(given, dict) or set(given) != set(names):
        _fail(path, f"params must have exactly the keys {names} ({ctrl.name!r}'s parameters), got "
                    f"{sorted(given) if isinstance(given, dict) else type(given).__name__}")
    leaves = []
    for name, (_, leaf) in zip(names, flat):
        value = _numbers(given[name], f"params.{name}", path)
        if value.shape != np.shape(leaf):
            _fail(path, f"params.{name} must have shape {np.shape(leaf)}, got {value.shape}")
        leaves.append(value)
    scale = _surface_scale(ctrl)
    try:
        params = _rebuild(jax.tree_util.tree_unflatten(treedef, leaves))
        params = _map_gains(params, lambda g: dataclasses.replace(g, eps=g.eps * scale))
    except (ValueError, TypeError) as exc:
        _fail(path, str(exc))
    bad = [k for k, v in _leaves(params).items() if np.any(np.abs(np.asarray(v)) > MAX_GAIN)]
    if bad:
        _fail(path, f"params {bad} exceed {MAX_GAIN:g} in the law's surface units (an implausible surface scale)")
    return params


def _read_v2(path, data):
    unknown = set(data) - _REQUIRED - _OPTIONAL
    if unknown:
        _fail(path, f"unknown keys {sorted(unknown)}")
    missing = _REQUIRED - set(data)
    if missing:
        _fail(path, f"missing keys {sorted(missing)}")
    if data["axes"] != list(AXES):
        _fail(path, f"axes must be {list(AXES)}, got {data['axes']!r}")
    ctrl = _controller_v2(path, data)
    params = _params_v2(path, data, ctrl)
    if "limits" in data:
        problem = _limits_problem(data["limits"], command_bound(params))
        if problem:
            _fail(path, problem)
    for key in ("loop", "derived"):
        if key in data and not isinstance(data[key], dict):
            _fail(path, f"{key} must be an object, got {type(data[key]).__name__}")
    return data, ctrl, params


def _read(path):
    path = Path(path)
    data = read_schema_json(path, "gains file", SCHEMA)
    version = data.get("schema_version")
    if type(version) is not int or version not in READ_VERSIONS:
        _fail(path, f"schema_version {version!r} is not supported (this jaxvs reads {list(READ_VERSIONS)})")
    if version == 1:
        data = read_v1(path, data)
        return data, None, load_v1(path, data)
    return _read_v2(path, data)


def read_gains_file(path) -> dict:
    """Parse and validate a gains file (schema 1 or 2).

    Args:
        path: the file ([`save_gains`][jaxvs.io.save_gains], ``jaxvs tune``).

    Returns:
        The file's JSON dict, checked field by field.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: not a gains file, an unsupported version or an implausible
            value (the message names the file and the field).
    """
    return _read(path)[0]


def read_gains(path) -> tuple[dict, object]:
    """The validated JSON dict and the parameters of a gains file, read once.

    [`read_gains_file`][jaxvs.io.read_gains_file] and [`load_gains`][jaxvs.io.load_gains] together.

    Args:
        path: the gains file.

    Returns:
        (the dict, the parameters).

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: as [`load_gains`][jaxvs.io.load_gains].
    """
    data, _, params = _read(path)
    return data, params


def load_gains(path):
    """The parameters stored in a gains file (exact values), schema 1 or 2.

    Args:
        path: a file written by [`save_gains`][jaxvs.io.save_gains] (or ``jaxvs tune``).

    Returns:
        The controller's parameters: [`Gains`][jaxvs.control.smc.Gains] (eps in
            the law's surface units), [`PBVSGains`][jaxvs.control.pbvs.PBVSGains],
            [`AdaptiveGains`][jaxvs.control.adaptive.AdaptiveGains] or a user's pytree.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: not a gains file, an unsupported version, a controller
            this process has not registered, or an implausible value (the
            message names the file and the field).
    """
    return _read(path)[2]


def gains_controller(data: dict) -> tuple[str, dict]:
    """The controller a gains file was tuned for.

    [`jaxvs.control.make_controller`][jaxvs.control.registry.make_controller]``(name, **settings)``
    builds it. A schema-1 file names ``"smc"`` with its ``law`` and ``switch``, or ``"pbvs"``.

    Args:
        data: the file's validated dict ([`read_gains_file`][jaxvs.io.read_gains_file]).

    Returns:
        (name, settings).
    """
    if data.get("schema_version") == 1:
        return v1_controller(data)
    return data["controller"]["name"], dict(data["controller"]["settings"])


def tuned_robot(data: dict) -> str | None:
    """The robot a gains file's command limits were computed for.

    Args:
        data: the file's validated dict ([`read_gains_file`][jaxvs.io.read_gains_file]).

    Returns:
        ``limits.source.robot_name``, or None (no limits, or limits given by hand).
    """
    limits = data.get("limits")
    source = limits.get("source") if isinstance(limits, dict) else None
    return source.get("robot_name") if isinstance(source, dict) else None
