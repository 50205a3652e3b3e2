"""Finding controllers by name: the built-in ones, installed plug-ins, or ``package.module:Class``.

A name resolves, in this order, to

1. a built-in controller (:data:`BUILTIN`: nlesoppftc, smcftc, indi);
2. a plug-in: an entry point of the group ``quadftc.controllers`` of any installed distribution,
   e.g. in the plug-in's pyproject.toml::

       [project.entry-points."quadftc.controllers"]
       mypid = "mypackage.control:PID"

3. ``package.module:Attribute``, imported as it is (the module must be importable: installed, or
   on PYTHONPATH, which the processes that quadftc starts inherit).

What a name resolves to is a *factory*: a callable (usually the controller class itself)
``factory(airframe, config=NAME, informed=BOOL, gains=MAPPING) -> Controller``, where
``airframe`` is the controller's model of the vehicle (quadftc.common.airframe.Airframe), ``config`` a
named configuration and ``gains`` overrides of it (the ``--gains`` JSON of ``quadftc fly``). A
factory may declare ``configs``, its named configurations, the default first; one that declares
none is given ``config="default"``. :class:`Configurable` is the factory of the built-in
controllers: named frozen dataclass configurations and a build function.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Mapping
from importlib.metadata import entry_points
from typing import Any

from quadftc.common.airframe import Airframe
from quadftc.common.datafiles import is_real
from quadftc.control.contract import OUTPUTS, Controller, DiagnosticsLayout

ENTRY_POINT_GROUP = "quadftc.controllers"
#: the controllers that ship with quadftc, by name (imported only when asked for)
BUILTIN = {
    "nlesoppftc": "quadftc.control.nlesoppftc:CONTROLLER",
    "smcftc": "quadftc.control.smcftc:CONTROLLER",
    "indi": "quadftc.control.indi:CONTROLLER",
}
DEFAULT_CONFIG = "default"  #: the config given to a factory that declares no ``configs``
DEFAULT_CONTROLLER = "nlesoppftc"  #: flown when nothing names a controller (fly, campaigns)


class ControllerNotFound(ValueError):
    """A controller name that resolves to nothing, or to something that is not a controller."""


def available() -> tuple[str, ...]:
    """The names that resolve without a ``module:`` path: built-ins, then installed plug-ins."""
    plugins = sorted(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name not in BUILTIN)
    return (*BUILTIN, *plugins)


def known_names() -> str:
    """The names for an error message."""
    return f"{', '.join(available())} (or package.module:Class)"


def resolve(name: str) -> Callable[..., Controller]:
    """The factory of controller ``name`` (module docstring); ControllerNotFound if there is none."""
    if not isinstance(name, str) or not name:
        raise ControllerNotFound(f"a controller name must be a non-empty string, got {name!r}")
    if name in BUILTIN:
        return _load(BUILTIN[name], name)
    for ep in entry_points(group=ENTRY_POINT_GROUP, name=name):
        try:
            return ep.load()
        except Exception as exc:  # a broken plug-in is the plug-in's error, named as such
            raise ControllerNotFound(f"controller '{name}' (entry point {ep.value}): {type(exc).__name__}: {exc}") from None
    if ":" in name:
        return _load(name, name)
    raise ControllerNotFound(f"unknown controller '{name}'; known: {known_names()}")


def _load(path: str, name: str):
    module_name, _, attribute = path.partition(":")
    try:
        target = importlib.import_module(module_name)
    except Exception as exc:
        raise ControllerNotFound(f"controller '{name}': cannot import {module_name}: {type(exc).__name__}: {exc}") from None
    for part in attribute.split("."):
        try:
            target = getattr(target, part)
        except AttributeError:
            raise ControllerNotFound(f"controller '{name}': {module_name} has no attribute {attribute}") from None
    if not callable(target):
        raise ControllerNotFound(f"controller '{name}': {path} is not a class or a factory")
    return target


def configs(name: str) -> tuple[str, ...]:
    """The named configurations of controller ``name``, the default first."""
    return tuple(getattr(resolve(name), "configs", (DEFAULT_CONFIG,)))


def build_controller(name: str, airframe: Airframe, config: str | None = None, informed: bool = True,
                     gains: Mapping[str, Any] | None = None) -> Controller:
    """Controller ``name`` for the model ``airframe`` in configuration ``config`` (None: its
    default) and mode ``informed``, with ``gains`` overriding fields of that configuration.
    ValueError (ControllerNotFound for the name) on anything a caller could have got wrong."""
    factory = resolve(name)
    known = tuple(getattr(factory, "configs", (DEFAULT_CONFIG,)))
    config = known[0] if config is None else config
    if config not in known:
        raise ValueError(f"unknown configuration '{config}' for {name}; known: {', '.join(known)}")
    controller = factory(airframe, config=config, informed=informed, gains=dict(gains or {}))
    check_controller(controller, name)
    return controller


def check_controller(controller, name: str) -> None:
    """ControllerNotFound unless ``controller`` provides the contract (quadftc.control.contract)."""
    missing = [m for m in ("name", "informed", "output", "layout", "attitude_target", "reset", "step", "diagnostics")
               if not hasattr(controller, m)]
    if missing:
        raise ControllerNotFound(f"controller '{name}' built a {type(controller).__name__} without {', '.join(missing)} "
                                 "(quadftc.control.contract.Controller)")
    if controller.output not in OUTPUTS:
        raise ControllerNotFound(f"controller '{name}': output {controller.output!r}; expected one of {OUTPUTS}")
    if not isinstance(controller.layout, DiagnosticsLayout):
        raise ControllerNotFound(f"controller '{name}': layout must be a DiagnosticsLayout")
    if len(controller.attitude_target) != 3:
        raise ControllerNotFound(f"controller '{name}': attitude_target must hold phi_d, theta_d, psi_d")


class Configurable:
    """The factory of a controller with named configurations (frozen dataclasses) and a build
    function ``build(airframe, config_object, informed)``. ``gains`` override fields (nested
    tables for nested dataclasses), e.g. ``{"z": {"k1": 5.0}, "safeguards": {"tilt_max": 0.5}}``."""

    def __init__(self, name: str, configs: Mapping[str, Any], build: Callable[..., Controller], default: str):
        if default not in configs:
            raise ValueError(f"{name}: default configuration '{default}' is not among {tuple(configs)}")
        self.name, self.build, self.named = name, build, dict(configs)
        self.configs = (default, *(c for c in configs if c != default))

    def config(self, config: str, gains: Mapping[str, Any] | None = None):
        """The configuration object ``config`` with ``gains`` applied."""
        return override(self.named[config], gains or {}, self.name)

    def __call__(self, airframe: Airframe, config: str | None = None, informed: bool = True,
                 gains: Mapping[str, Any] | None = None) -> Controller:
        return self.build(airframe, self.config(config or self.configs[0], gains), informed=informed)


def override(config, changes: Mapping[str, Any], path: str):
    """A copy of a (nested, frozen) configuration dataclass with ``changes`` applied. Unknown
    fields and values of the wrong type raise ValueError naming the field."""
    fields = {f.name: f for f in dataclasses.fields(config)}
    updates = {}
    for key, value in changes.items():
        where = f"{path}.{key}"
        if key not in fields:
            raise ValueError(f"{where}: unknown field; known: {', '.join(fields)}")
        current = getattr(config, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                raise ValueError(f"{where}: expected a table of fields")
            updates[key] = override(current, value, where)
        elif isinstance(current, tuple):
            if not isinstance(value, (list, tuple)) or len(value) != len(current):
                raise ValueError(f"{where}: expected {len(current)} numbers")
            updates[key] = tuple(_number(v, where) for v in value)
        elif isinstance(current, bool) or current is None:
            if not isinstance(value, bool) and value is not None:
                raise ValueError(f"{where}: expected true or false")
            updates[key] = value
        elif isinstance(current, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{where}: expected an integer")
            updates[key] = value
        else:
            updates[key] = _number(value, where)
    try:
        return dataclasses.replace(config, **updates)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def _number(value, where: str) -> float:
    if not is_real(value):
        raise ValueError(f"{where}: expected a finite number, got {value!r}")
    return float(value)
