"""Controllers as a protocol: what the loop, the evaluation and the tuner need of a control law.

A controller is a hashable object (a frozen dataclass: it is static under
``jit``) with

* ``name`` (str): how files and reports call it;
* ``has_surface`` (bool): whether it switches on the paper's sliding surface
  (then its parameters carry ``lambda_``, ``beta0`` and ``eps`` and the
  reaching and Lyapunov metrics apply; else they are NaN);
* ``command(params, e, target_velocity, *, relative_velocity, target_acceleration)``
  -> :class:`ControlOutput`: the command u (5,) [m/s | rad/s] on (x, y, z, A,
  B) for the estimated error e (5,) [m | rad], the estimated target motion
  (5,), last frame's estimate of e-dot (5,) and of e-ddot (5,);
* ``initial_params()``: a parameter pytree to start from (and to tune from);
* ``to_raw(params)`` / ``from_raw(raw, *, phi)``: the unconstrained
  parameters a gradient tuner moves and the map back, valid for any real raw
  values (``phi`` is the target-motion bound the tuner was given; laws
  without one ignore it).

:class:`SMC` and :class:`PBVS` are the built-in ones. ``SimConfig(controller=...)``
takes one of them, a user's own object, or the old names ``"smc"`` /
``"pbvs"`` (which mean the built-ins with ``SimConfig.smc`` / ``.pbvs``).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol, runtime_checkable

from .pbvs import VISP_ADAPTIVE, PBVSConfig, PBVSGains, pbvs_command
from .smc import Gains, SMCConfig, SMCOutput, paper_gains, smc_command

__all__ = ["Controller", "ControlOutput", "SMC", "PBVS", "check_controller", "BUILTIN_CONTROLLERS"]

#: What a controller's ``command`` returns: u (5,) the command; S (5,) the
#: surface it switched on (or any per-axis signal for laws without one);
#: limited (5,) bool, where a limit changed the command.
ControlOutput = SMCOutput

_METHODS = ("command", "initial_params", "to_raw", "from_raw")


@runtime_checkable
class Controller(Protocol):
    """The control-law interface (module docstring)."""

    name: str
    has_surface: bool

    def command(self, params, e, target_velocity, *, relative_velocity, target_acceleration) -> ControlOutput: ...

    def initial_params(self) -> Any: ...

    def to_raw(self, params) -> Any: ...

    def from_raw(self, raw, *, phi) -> Any: ...


def check_controller(controller, name: str = "controller"):
    """``controller`` if it implements the protocol, else ValueError naming ``name`` and what is missing."""
    missing = [m for m in _METHODS if not callable(getattr(controller, m, None))]
    missing += [a for a in ("name", "has_surface") if not hasattr(controller, a)]
    if missing:
        raise ValueError(f"{name} must implement the jaxvs controller protocol (jaxvs.control.Controller); "
                         f"{type(controller).__name__} lacks {', '.join(missing)}")
    if not isinstance(controller.name, str) or not controller.name:
        raise ValueError(f"{name}.name must be a non-empty string, got {controller.name!r}")
    try:
        hash(controller)
    except TypeError:
        raise ValueError(f"{name} must be hashable (a frozen dataclass): it is static under jit") from None
    return controller


def _check_params(controller, params, expected):
    if not isinstance(params, expected):
        raise ValueError(f"controller {controller.name!r} needs {expected.__name__} params, got {type(params).__name__}")


@dataclasses.dataclass(frozen=True)
class SMC:
    """The paper's sliding-mode law (:func:`~jaxvs.control.smc_command`) with
    :class:`~jaxvs.control.SMCConfig` settings; params :class:`~jaxvs.control.Gains`."""

    config: SMCConfig = SMCConfig()
    name = "smc"
    has_surface = True

    def command(self, params, e, target_velocity, *, relative_velocity=None, target_acceleration=None) -> ControlOutput:
        _check_params(self, params, Gains)
        return smc_command(params, self.config, e, target_velocity, relative_velocity=relative_velocity,
                           target_acceleration=target_acceleration)

    def initial_params(self) -> Gains:
        return paper_gains(self.config.switch if self.config.switch in ("sign", "sat") else "sat")

    def to_raw(self, params: Gains):
        return params.to_raw()

    def from_raw(self, raw, *, phi) -> Gains:
        return Gains.from_raw(raw, phi=phi)


@dataclasses.dataclass(frozen=True)
class PBVS:
    """Classical PBVS, ViSP's ``vpServo`` law with a constant or adaptive gain
    (:func:`~jaxvs.control.pbvs_command`); params :class:`~jaxvs.control.PBVSGains`."""

    config: PBVSConfig = PBVSConfig()
    name = "pbvs"
    has_surface = False

    def command(self, params, e, target_velocity, *, relative_velocity=None, target_acceleration=None) -> ControlOutput:
        _check_params(self, params, PBVSGains)
        return pbvs_command(params, self.config, e, target_velocity, relative_velocity=relative_velocity,
                            target_acceleration=target_acceleration)

    def initial_params(self) -> PBVSGains:
        return VISP_ADAPTIVE

    def to_raw(self, params: PBVSGains):
        return params.to_raw()

    def from_raw(self, raw, *, phi=None) -> PBVSGains:
        return PBVSGains.from_raw(raw)


#: The names ``SimConfig.controller`` and ``TuneConfig.controller`` accept.
BUILTIN_CONTROLLERS = ("smc", "pbvs")
