"""One registry of controllers: a name resolves to the same law for the
simulator, the tuner, the command line, the gains files and the servo runtime.

>>> from jaxvs.control import make_controller, register_controller
>>> register_controller("pid", lambda **settings: PID(**settings), params=PIDParams)   # doctest: +SKIP
>>> make_controller("smc", law="paper", switch="sign")                                  # doctest: +SKIP

A name is registered with a factory, ``factory(**settings) -> Controller``
(settings such as the SMC's ``law`` and ``switch``), and optionally the
class of the controller's parameters, so that parameters alone (a
``Gains``, a ``PBVSGains``, a user's pytree) name their controller. The
built-in ones (`jaxvs.names.CONTROLLERS`) are registered when
``jaxvs.control`` is imported; a user's controller is registered in the
process that uses it (a gains file naming a controller this process has not
registered is refused, in one line). Like brax's ``register_environment``,
the registry is the one piece of state a module holds.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

from ..names import CONTROLLERS
from .adaptive import AdaptiveGains, AdaptiveSMC
from .pbvs import PBVSConfig, PBVSGains
from .protocol import PBVS, SMC, Controller, check_controller
from .smc import Gains, SMCConfig

__all__ = ["ControllerEntry", "register_controller", "make_controller", "registered_controllers", "controller_entry",
           "resolve_controller", "controller_for_params"]


@dataclasses.dataclass(frozen=True)
class ControllerEntry:
    """A registered controller: its ``name``, ``factory(**settings) ->
    Controller``, the class of its parameters (``params``, or None) and
    what reports call its ``initial_params()`` (``initial_label``)."""

    name: str
    factory: Callable[..., Controller]
    params: type | None = None
    initial_label: str = "initial"


_REGISTRY: dict[str, ControllerEntry] = {}


def register_controller(name: str, factory: Callable[..., Controller], *, params: type | None = None,
                        initial_label: str = "initial", overwrite: bool = False) -> ControllerEntry:
    """Register ``factory`` under ``name``.

    Args:
        name: what files, configs and the command line call the controller
            (the controller's own ``name`` must be the same).
        factory: ``factory(**settings)`` returns the controller (an object
            implementing [`Controller`][jaxvs.control.protocol.Controller]);
            called with no settings it returns the default one.
        params: the class of the controller's parameter pytree (lets
            parameters alone name their controller, e.g. in ``Servo``).
        initial_label: what tables call the controller's
            ``initial_params()`` (Table 1's gains for ``"smc"``), the
            tuner's starting point.
        overwrite: replace a registered name (default: refuse it).

    Returns:
        The [`ControllerEntry`][jaxvs.control.registry.ControllerEntry].

    Raises:
        ValueError: an empty or taken name, a factory that is not callable,
            or one whose default controller fails the protocol or has another name.
    """
    if not isinstance(name, str) or not name.strip() or name != name.strip():
        raise ValueError(f"controller name must be a non-empty string without surrounding spaces, got {name!r}")
    if not callable(factory):
        raise ValueError(f"factory for controller {name!r} must be callable (factory(**settings) -> Controller), "
                         f"got {type(factory).__name__}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"controller {name!r} is already registered; pass overwrite=True to replace it")
    if params is not None and not isinstance(params, type):
        raise ValueError(f"params for controller {name!r} must be a class (its parameter pytree's), got {params!r}")
    default = check_controller(factory(), f"the default controller of {name!r}")
    if default.name != name:
        raise ValueError(f"factory for controller {name!r} makes a controller named {default.name!r}: the names must agree")
    entry = ControllerEntry(name=name, factory=factory, params=params, initial_label=str(initial_label))
    _REGISTRY[name] = entry
    return entry


def registered_controllers() -> tuple[str, ...]:
    """The registered names, built-in ones first, in registration order."""
    return tuple(_REGISTRY)


def controller_entry(name: str) -> ControllerEntry:
    """The entry registered under ``name``, or a ValueError naming the registered ones."""
    if not isinstance(name, str) or name not in _REGISTRY:
        raise ValueError(f"unknown controller {name!r}; registered: {', '.join(_REGISTRY)} (a controller of your own: "
                         f"jaxvs.control.register_controller, in the process that uses it)")
    return _REGISTRY[name]


def make_controller(name: str, **settings) -> Controller:
    """The controller registered as ``name``, built with ``settings``.

    Raises:
        ValueError: an unknown name, or settings its factory does not take
            (the message names them).
    """
    entry = controller_entry(name)
    try:
        controller = entry.factory(**settings)
    except TypeError as exc:
        raise ValueError(f"controller {name!r} does not take the settings {sorted(settings)}: {exc}") from None
    return check_controller(controller, f"controller {name!r}")


def resolve_controller(controller, **settings) -> Controller:
    """``controller`` itself (an object implementing the protocol), or the
    registered controller of that name built with ``settings``.

    Raises:
        ValueError: an unknown name, settings with an object (they configure
            a named controller), or an object that is not a controller.
    """
    if isinstance(controller, str):
        return make_controller(controller, **settings)
    if settings:
        raise ValueError(f"settings {sorted(settings)} configure a controller by name; a controller object "
                         f"({type(controller).__name__}) carries its own")
    return check_controller(controller)


def controller_for_params(params) -> ControllerEntry | None:
    """The entry whose parameter class ``params`` is an instance of (None if none is)."""
    for entry in _REGISTRY.values():
        if entry.params is not None and isinstance(params, entry.params):
            return entry
    return None


def _smc(**settings) -> SMC:
    """The paper's sliding-mode law; settings: [`SMCConfig`][jaxvs.control.smc.SMCConfig]'s fields (law, switch, ...)."""
    return SMC(SMCConfig(**settings))


def _pbvs(**settings) -> PBVS:
    """ViSP's classical PBVS; settings: [`PBVSConfig`][jaxvs.control.pbvs.PBVSConfig]'s fields."""
    return PBVS(PBVSConfig(**settings))


def _adaptive_smc(dt: float = 1.0 / 30.0, **settings) -> AdaptiveSMC:
    """The sliding-mode law with an adapted switching gain; settings: ``dt``
    and [`SMCConfig`][jaxvs.control.smc.SMCConfig]'s fields (law "implicit" or "paper", switch, ...)."""
    return AdaptiveSMC(SMCConfig(**settings), dt=dt)


for _name, _factory, _params, _label in zip(CONTROLLERS, (_smc, _pbvs, _adaptive_smc), (Gains, PBVSGains, AdaptiveGains),
                                            ("Table 1", "ViSP adaptive", "Table 1, adapted")):
    register_controller(_name, _factory, params=_params, initial_label=_label)  # jaxvs.names lists them
