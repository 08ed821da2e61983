"""Controllers as a protocol: what the loop, the evaluation and the tuner need of a control law.

A controller is a hashable object (a frozen dataclass: it is static under
``jit``) with

* ``name`` (str): how files and reports call it;
* ``has_surface`` (bool): whether it switches on a sliding surface (then
  the reaching and Lyapunov metrics apply; else they are NaN);
* ``init(params) -> state``: the controller's state before the first frame,
  a pytree of arrays (``()`` for a stateless law: the built-in SMC and PBVS);
* ``command(params, state, e, target_velocity, *, relative_velocity, target_acceleration)``
  -> ``(state, output)``: the next state and a
  [`ControlOutput`][jaxvs.control.smc.SMCOutput], the command u (5,) [m/s | rad/s] on (x, y, z, A,
  B) for the estimated error e (5,) [m | rad], the estimated target motion
  (5,), last frame's estimate of e-dot (5,) and of e-ddot (5,);
* ``initial_params()``: a parameter pytree to start from (and to tune from);
* optionally ``settings()``: the keyword arguments its registered factory
  rebuilds it from (what a gains file stores; default: a dataclass's fields);
* ``to_raw(params)`` / ``from_raw(raw, *, phi)``: the unconstrained
  parameters a gradient tuner moves and the map back, valid for any real raw
  values (``phi`` is the target-motion bound the tuner was given; laws
  without one ignore it).

A law with a sliding surface also defines

* ``surface(params, e, e_dot)`` -> (5,): its surface S of the error e and
  its rate e_dot (both (5,), [m | rad] and per second), recorded in the
  trace (``Trace.S`` of the estimate, ``Trace.S_true`` of the truth), and
  whose Lyapunov function V = S^2 / 2 the metrics and the objective check;
* ``boundary_layer(params)`` -> (5,): the width of the layer |S| < width
  that counts as reached (``reaching_time``) and inside which V need not
  decrease;
* ``lyapunov_bound(params, S)`` -> (5,): the decrease V-dot <= bound the law
  guarantees outside the layer (``lyapunov_violation`` counts the samples
  above it; the tuner's Lyapunov term penalizes them).

The loop, not the controller, decides when the state may move
([`hold_state`][jaxvs.control.protocol.hold_state]): it is kept as it was on a frame
that is refused or unmeasured, while the safe stop holds, when the command
is not finite, and (per axis, for leaves whose last axis has the 5 task
axes; for other leaves when every axis holds) while the stop condition
holds an axis, so that an integral or an adapted gain does not wind up on
frames where the command is not executed. It starts again from ``init``
whenever the estimator does (``Servo.reset``, a time-out). ``jax.grad``
flows through the state like through the estimator's.

A law without a surface returns None from ``surface`` (or leaves it out);
its trace then holds the per-axis signal c (e_dot + e) with the paper's
scale c, and its reaching and Lyapunov metrics are NaN. A user's controller
gets the same metrics and tuning as the built-ins through these methods
([`controller_surface`][jaxvs.control.protocol.controller_surface], [`controller_boundary_layer`][jaxvs.control.protocol.controller_boundary_layer],
[`controller_lyapunov_bound`][jaxvs.control.protocol.controller_lyapunov_bound] read them). A law with ``has_surface = True``
defines all three (`check_controller` refuses it otherwise).

[`SMC`][jaxvs.control.protocol.SMC] and [`PBVS`][jaxvs.control.protocol.PBVS] are the built-in ones; the registry
([`jaxvs.control.registry`][jaxvs.control.registry]) resolves their names, and a user's, for
``SimConfig(controller=...)``, the tuner, the gains files and the servo.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp

from .lyapunov import lyapunov_bound as _paper_bound
from .pbvs import VISP_ADAPTIVE, PBVSConfig, PBVSGains, pbvs_command
from .smc import Gains, SMCConfig, SMCOutput, paper_gains, sliding_surface, smc_command

__all__ = ["Controller", "ControlOutput", "SMC", "PBVS", "check_controller", "hold_state", "controller_surface", "controller_boundary_layer",
           "controller_lyapunov_bound", "controller_has_surface"]

#: What a controller's ``command`` returns: u (5,) the command; S (5,) the
#: surface it switched on (or any per-axis signal for laws without one);
#: limited (5,) bool, where a limit changed the command.
ControlOutput = SMCOutput

_METHODS = ("init", "command", "initial_params", "to_raw", "from_raw")


@runtime_checkable
class Controller(Protocol):
    """The control-law interface (module docstring)."""

    name: str
    has_surface: bool

    def init(self, params) -> Any: ...

    def command(self, params, state, e, target_velocity, *, relative_velocity,
                target_acceleration) -> tuple[Any, ControlOutput]: ...

    def initial_params(self) -> Any: ...

    def to_raw(self, params) -> Any: ...

    def from_raw(self, raw, *, phi) -> Any: ...


def check_controller(controller, name: str = "controller"):
    """``controller`` if it implements the protocol, else ValueError naming ``name`` and what is missing."""
    missing = [m for m in _METHODS if not callable(getattr(controller, m, None))]
    missing += [a for a in ("name",) if not hasattr(controller, a)]
    if missing:
        raise ValueError(f"{name} must implement the jaxvs controller protocol (jaxvs.control.Controller); "
                         f"{type(controller).__name__} lacks {', '.join(missing)}")
    if not isinstance(controller.name, str) or not controller.name:
        raise ValueError(f"{name}.name must be a non-empty string, got {controller.name!r}")
    try:
        hash(controller)
    except TypeError:
        raise ValueError(f"{name} must be hashable (a frozen dataclass): it is static under jit") from None
    _check_command_signature(controller, name)
    if controller_has_surface(controller):
        lacking = [m for m in ("surface", "boundary_layer", "lyapunov_bound") if not callable(getattr(controller, m, None))]
        if lacking:
            raise ValueError(f"{name} ({type(controller).__name__}) has a sliding surface but does not define "
                             f"{', '.join(lacking)}: a law with a sliding surface gives it, says where its layer starts "
                             "and what decrease it guarantees")
    return controller


def _check_command_signature(controller, name):
    """Refuse a ``command`` without the state argument (jaxvs 0.1's
    ``command(params, e, target_velocity, ...)``), in one line."""
    try:
        sig = inspect.signature(controller.command)
    except (TypeError, ValueError):
        return  # a builtin or C callable: nothing to read, the first trace tells
    kinds = [p.kind for p in sig.parameters.values()]
    if inspect.Parameter.VAR_POSITIONAL in kinds:
        return
    positional = sum(k in (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD) for k in kinds)
    if positional < 4:
        raise ValueError(f"{name} ({type(controller).__name__}).command{sig} takes no state: since jaxvs 0.2 a controller "
                         "defines init(params) -> state and command(params, state, e, target_velocity, *, "
                         "relative_velocity, target_acceleration) -> (state, output) (a stateless one: init returns ())")


def hold_state(old, new, frozen, held):
    """The controller state to carry to the next frame: ``new`` where it may
    move, ``old`` where it is frozen.

    Args:
        old: the state before the frame (the pytree ``init`` made).
        new: the state ``command`` returned (the same structure).
        frozen: bool scalar, the whole state is kept (refused or unmeasured
            frame, safe stop, non-finite command).
        held: (5,) bool, the axes the stop condition holds: a leaf whose
            last axis has 5 entries is kept on those axes, another leaf
            when every axis holds.

    A non-finite entry of ``new`` is never carried (the old value stays).

    Raises:
        ValueError: ``new`` has another structure or shapes than ``old``
            (found at trace time).
    """
    if jax.tree_util.tree_structure(old) != jax.tree_util.tree_structure(new):
        raise ValueError(f"controller.command returned a state of structure {jax.tree_util.tree_structure(new)}, "
                         f"but init made {jax.tree_util.tree_structure(old)}: the state keeps its structure")
    held = jnp.asarray(held, bool)

    def pick(o, n):
        o, n = jnp.asarray(o), jnp.asarray(n)
        if o.shape != n.shape:
            raise ValueError(f"controller.command returned a state leaf of shape {n.shape}, init made {o.shape}")
        keep = frozen | (held if n.shape[-1:] == held.shape else jnp.all(held))
        if jnp.issubdtype(n.dtype, jnp.inexact):
            keep = keep | ~jnp.isfinite(n)
        return jnp.where(keep, o, n.astype(o.dtype))

    return jax.tree_util.tree_map(pick, old, new)


def _defines_surface(controller) -> bool:
    return callable(getattr(controller, "surface", None))


def controller_has_surface(controller) -> bool:
    """Whether ``controller`` switches on a sliding surface: its
    ``has_surface``, else whether it defines ``surface``."""
    return bool(getattr(controller, "has_surface", _defines_surface(controller)))


def controller_surface(controller, params, e, e_dot):
    """``controller.surface(params, e, e_dot)`` (5,), or None for a law without a surface."""
    return controller.surface(params, e, e_dot) if controller_has_surface(controller) else None


def controller_boundary_layer(controller, params):
    """The width (5,) of the controller's boundary layer (|S| below it counts
    as reached), or None for a law without a surface."""
    return controller.boundary_layer(params) if controller_has_surface(controller) else None


def controller_lyapunov_bound(controller, params, S):
    """The V-dot bound (5,) the controller guarantees outside its layer at
    surface S, or None for a law without a surface."""
    return controller.lyapunov_bound(params, S) if controller_has_surface(controller) else None


def _check_params(controller, params, expected):
    if not isinstance(params, expected):
        raise ValueError(f"controller {controller.name!r} needs {expected.__name__} params, got {type(params).__name__}")


@dataclasses.dataclass(frozen=True)
class SMC:
    """The paper's sliding-mode law ([`smc_command`][jaxvs.control.smc.smc_command]) with
    [`SMCConfig`][jaxvs.control.smc.SMCConfig] settings; params [`Gains`][jaxvs.control.smc.Gains]."""

    config: SMCConfig = SMCConfig()
    name = "smc"
    has_surface = True

    def init(self, params) -> tuple:
        """(): the paper's law has no state."""
        return ()

    def command(self, params, state, e, target_velocity, *, relative_velocity=None,
                target_acceleration=None) -> tuple[tuple, ControlOutput]:
        _check_params(self, params, Gains)
        return state, smc_command(params, self.config, e, target_velocity, relative_velocity=relative_velocity,
                                  target_acceleration=target_acceleration)

    def settings(self) -> dict:
        """The registry factory's settings that rebuild this law (`SMCConfig`'s fields)."""
        return dataclasses.asdict(self.config)

    def initial_params(self) -> Gains:
        return paper_gains(self.config.switch if self.config.switch in ("sign", "sat") else "sat")

    def surface(self, params: Gains, e, e_dot):
        """S = c (e_dot + lambda_ e) (eq. 7) with this law's surface scale c."""
        return sliding_surface(e, e_dot, params.lambda_, jnp.asarray(self.config.surface_scale, jnp.result_type(e)))

    def boundary_layer(self, params: Gains):
        """eps (the sat law's layer; the reaching metric's band for every switch)."""
        return params.eps

    def lyapunov_bound(self, params: Gains, S):
        """-c lambda_ beta0 |S| (eq. 15)."""
        return _paper_bound(S, params.lambda_, params.beta0, jnp.asarray(self.config.surface_scale, jnp.result_type(S)))

    def to_raw(self, params: Gains):
        return params.to_raw()

    def from_raw(self, raw, *, phi) -> Gains:
        return Gains.from_raw(raw, phi=phi)


@dataclasses.dataclass(frozen=True)
class PBVS:
    """Classical PBVS, ViSP's ``vpServo`` law with a constant or adaptive gain
    ([`pbvs_command`][jaxvs.control.pbvs.pbvs_command]); params [`PBVSGains`][jaxvs.control.pbvs.PBVSGains]."""

    config: PBVSConfig = PBVSConfig()
    name = "pbvs"
    has_surface = False

    def init(self, params) -> tuple:
        """(): ViSP's law has no state (its adaptive gain is a function of the error)."""
        return ()

    def command(self, params, state, e, target_velocity, *, relative_velocity=None,
                target_acceleration=None) -> tuple[tuple, ControlOutput]:
        _check_params(self, params, PBVSGains)
        return state, pbvs_command(params, self.config, e, target_velocity, relative_velocity=relative_velocity,
                                   target_acceleration=target_acceleration)

    def settings(self) -> dict:
        """The registry factory's settings that rebuild this law (`PBVSConfig`'s fields)."""
        return dataclasses.asdict(self.config)

    def initial_params(self) -> PBVSGains:
        return VISP_ADAPTIVE

    def surface(self, params, e, e_dot):
        """None: PBVS has no sliding surface."""
        return None

    def to_raw(self, params: PBVSGains):
        return params.to_raw()

    def from_raw(self, raw, *, phi=None) -> PBVSGains:
        return PBVSGains.from_raw(raw)
