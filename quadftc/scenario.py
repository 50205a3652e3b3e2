"""Scenarios: airframe, trajectory, faults and duration of a flight, as TOML data files.

The paper's cases ship as ``quadftc/data/scenarios/case1.toml`` ... ``case3.toml`` (and
``case2-noise.toml``). Fields::

    name = "case3"
    description = "..."
    airframe = "paper"              # shipped name or path (quadftc.common.airframe)
    trajectory = "paper"            # or a table: {name = "circle", radius = 2.0, omega = 0.5}
    duration = 20.0                 # s
    seed = 1
    funnels = "tuned"               # the yardstick of funnel containment (quadftc.metrics): a
                                    # shipped name, a path, or a table {x = {rho0, rho_inf, rate}, ...}
    [[faults]]                      # any number, see docs/faults.md
    kind = "channel" ...
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from quadftc.common.datafiles import read_toml, shipped
from quadftc.common.airframe import Airframe, AirframeError, load_airframe
from quadftc.metrics import Yardstick, YardstickError, load_yardstick, yardstick_from_dict
from quadftc.reference import Trajectory, make_trajectory
from sim_vehicle.faults import FaultError, FaultSet, parse_faults

SCENARIO_DIR = "data/scenarios"
FIELDS = {"name", "description", "airframe", "trajectory", "duration", "seed", "faults", "initial_state", "funnels"}


class ScenarioError(ValueError):
    """A bad scenario file; the message names the file and the field."""


@dataclass(frozen=True)
class Scenario:
    name: str
    airframe: Airframe
    trajectory_spec: dict
    fault_specs: list = field(default_factory=list)
    duration: float = 20.0  #: s
    seed: int = 1
    initial_state: tuple = (0.0,) * 12  #: paper-frame state at t = 0 (quadftc.common.model)
    description: str = ""
    #: the prescribed funnels that judge every controller's errors (funnel containment)
    funnels: Yardstick = field(default_factory=load_yardstick)

    def trajectory(self) -> Trajectory:
        spec = dict(self.trajectory_spec)
        return make_trajectory(spec.pop("name"), **spec)

    def faults(self) -> FaultSet:
        """A fresh FaultSet (faults keep memory, so every flight gets its own)."""
        return parse_faults(self.fault_specs)


def scenario_from_dict(data: dict, source: str = "<scenario>") -> Scenario:
    """Validate a parsed scenario document."""
    unknown = set(data) - FIELDS
    if unknown:
        raise ScenarioError(f"{source}: unknown field(s) {sorted(unknown)}; allowed: {sorted(FIELDS)}")
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{source}: field 'name' must be a non-empty string")
    if not isinstance(data.get("airframe", "paper"), str):
        raise ScenarioError(f"{source}: field 'airframe' must be an airframe name or a path")
    try:
        airframe = load_airframe(data.get("airframe", "paper"))
    except AirframeError as exc:
        raise ScenarioError(f"{source}: field 'airframe': {exc}") from None
    traj = data.get("trajectory", "paper")
    traj = {"name": traj} if isinstance(traj, str) else traj
    if not isinstance(traj, dict) or "name" not in traj:
        raise ScenarioError(f"{source}: field 'trajectory' must be a name or a table with 'name'")
    try:
        spec = dict(traj)
        make_trajectory(spec.pop("name"), **spec)
    except ValueError as exc:
        raise ScenarioError(f"{source}: field 'trajectory': {exc}") from None
    duration = data.get("duration", 20.0)
    if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not (0 < duration < math.inf):
        raise ScenarioError(f"{source}: field 'duration' must be a positive number of seconds, got {duration!r}")
    seed = data.get("seed", 1)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ScenarioError(f"{source}: field 'seed' must be an integer, got {seed!r}")
    faults = data.get("faults", [])
    try:
        parse_faults(faults)
    except FaultError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    init = data.get("initial_state", [0.0] * 12)
    if (not isinstance(init, list) or len(init) != 12
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in init)):
        raise ScenarioError(f"{source}: field 'initial_state' must be 12 finite numbers (x..r, paper frame)")
    if init[2] < 0.0:
        raise ScenarioError(f"{source}: field 'initial_state' starts below the ground (z = {init[2]:g} m < 0)")
    funnels = data.get("funnels", "tuned")
    try:
        if isinstance(funnels, dict):
            yardstick = yardstick_from_dict({"name": f"{name} funnels", **funnels}, f"{source}: funnels")
        elif isinstance(funnels, str):
            yardstick = load_yardstick(funnels)
        else:
            raise YardstickError(f"{source}: field 'funnels' must be a yardstick name, a path or a table of six funnels")
    except YardstickError as exc:
        raise ScenarioError(str(exc) if isinstance(funnels, dict) or not isinstance(funnels, str)
                            else f"{source}: field 'funnels': {exc}") from None
    return Scenario(name=name, airframe=airframe, trajectory_spec=traj, fault_specs=list(faults),
                    duration=float(duration), seed=seed, initial_state=tuple(float(v) for v in init),
                    description=str(data.get("description", "")), funnels=yardstick)


def builtin_scenarios() -> list[str]:
    """Names of the scenarios shipped with the package."""
    return shipped(SCENARIO_DIR)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by name (``case3``) or a TOML file by path."""
    data, source = read_toml(name_or_path, SCENARIO_DIR, "scenario", ScenarioError)
    return scenario_from_dict(data, source)
