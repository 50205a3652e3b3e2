"""Campaign files (TOML): runs and sweeps of flights over MAVLink; validation and sweep expansion.

::

    name = "example"
    [defaults]                     # fields every run inherits (optional)
    duration = 20.0
    [[runs]]                       # explicit runs
    name = "case3-nlesoppftc"
    scenario = "case3"
    controller = "nlesoppftc"
    [[sweeps]]                     # a run template and axes, expanded into runs
    name = "thrust-loe"
    template = {faults = [{kind = "channel", channel = "thrust", tau = 0.0, start = 8.0}]}
    axes = {"faults[0].tau" = {range = [0.0, 0.8], num = 5}, controller = ["nlesoppftc", "smcftc"]}

Loading validates everything before anything flies (an error names the file, the run and the
field) and compiles each run into what ``quadftc fly`` takes: its options and a fault schedule
of SIM_* parameter sets and MAV_CMD_INJECT_FAILURE commands at simulated times (the form of
:func:`quadftc.node.parse_schedule`). The expansion of a sweep is deterministic: the same file
gives the same runs, names and values. docs/campaigns.md is the reference.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import math
import random
import re
from dataclasses import dataclass
from pathlib import Path

from quadftc.common.airframe import Airframe, AirframeError, load_airframe
from quadftc.common.failures import FAILURE_TYPES, FAILURE_UNITS, FailureRefused, failure_params
from quadftc.common.model import MODEL_ERRORS
from quadftc.common.datafiles import read_toml
from quadftc.control.registry import build_controller, configs
from quadftc.common.mavlink import conventions as conv
from quadftc.metrics import ERROR_CHANNELS, INPUT_CHANNELS, YardstickError, load_yardstick, yardstick_from_dict
from quadftc.node import parse_schedule
from quadftc.reference import TRAJECTORIES
from quadftc.scenario import SCENARIO_DIR, ScenarioError, scenario_from_dict
from sim_vehicle.faults import FaultError, parse_faults

CAMPAIGN_DIR = "data/campaigns"
MAX_RUNS = 10_000
NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")
CAMPAIGN_FIELDS = ("name", "description", "defaults", "runs", "sweeps")
SWEEP_FIELDS = ("name", "template", "axes", "combine", "metrics")
RUN_FIELDS = ("name", "group", "scenario", "target", "controller", "config", "gains", "informed", "airframe",
              "trajectory", "duration", "seed", "faults", "events", "funnels", "model_error", "px4")
#: what a run is when nothing says otherwise (config None: the controller's default configuration)
BUILTIN = {"target": "quadftc", "controller": "nlesoppftc", "config": None, "gains": {}, "informed": True,
           "airframe": "paper", "trajectory": "paper", "duration": 20.0, "seed": 1, "faults": [], "events": [],
           "funnels": "tuned", "model_error": {}, "px4": {}}
#: who flies a run: a quadftc controller (``quadftc fly``), or PX4 SITL (quadftc.px4sitl)
TARGETS = ("quadftc", "px4")
#: a PX4 run's mission (quadftc.px4sitl.Mission): take-off altitude (m), when tracking is judged
#: from (s after the take-off command), lockstep pace (simulated s per wall s)
PX4_MISSION = {"altitude": 5.0, "settle": 10.0, "speed": 5.0}
PX4_AIRFRAME = "jmavsim"  #: a PX4 run's airframe unless the run or [defaults] names one (PX4's iris is quad X)
#: metrics a sweep can be plotted against (keys of the metrics JSON, docs/running.md)
#: a PX4 run's metrics (quadftc.px4sitl.judge, m): tracking of the hold point from the truth log
PX4_METRICS = tuple(f"tracking.{k}" for k in ("rmse_horizontal", "rmse_vertical", "rmse_3d", "max_horizontal",
                                              "max_vertical", "north", "east", "down"))
METRIC_NAMES = (tuple(f"{g}.{c}" for g in ("itae", "rmse", "funnel_inside_fraction") for c in ERROR_CHANNELS)
                + tuple(f"{g}.{u}" for g in ("energy", "saturation_time") for u in INPUT_CHANNELS) + PX4_METRICS)
DEFAULT_SWEEP_METRICS = tuple(f"itae.{c}" for c in ERROR_CHANNELS)

#: ``clear`` targets -> SIM_* parameter groups (quadftc.common.mavlink.conventions.GROUPS)
CLEAR_TARGETS = {
    **{f"channel:{c}": f"CF{n}" for n, c in enumerate(conv.CHANNELS, start=1)},
    **{f"motor:{n}": f"MOT{n}" for n in range(1, 5)},
    **{f"sensor:{s}": f"S_{p}" for s, p in zip(conv.SIGNALS, conv.SENSOR_NAMES)},
    **{f"disturbance:{a}": f"D_{p}" for a, p in zip(conv.AXES, conv.AXIS_NAMES)},
    "engine": "ENGINE",
}
_PATH_PART = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)")


class CampaignError(ValueError):
    """A bad campaign file or results folder; the message names the file, the run and the field."""


@dataclass(frozen=True)
class RunSpec:
    """One flight, ready to fly: the options of ``quadftc fly`` and its fault schedule."""

    name: str
    group: str  #: report group (with the controller): explicit, else the sweep, scenario or run name
    controller: str  #: a controller name (quadftc.control.registry): nlesoppftc, smcftc, indi, a plug-in, module:Class
    config: str  #: named configuration of that controller (nlesoppftc: tuned, paper)
    gains: dict  #: overrides of the configuration's fields (quadftc.control.registry.override)
    informed: bool  #: the controller is told the channel fault status (paper Fig. 2)
    airframe: str  #: shipped name or absolute path, given to both processes
    trajectory: str  #: reference name (quadftc.reference)
    duration: float  #: simulated seconds
    seed: int  #: recorded with the run (docs/campaigns.md, Determinism)
    schedule: list  #: events {t, set: {SIM_*: value}} or {t, inject: {unit, type, instance}}, t in s, by time
    scenario: str = ""  #: name of the scenario the run is based on, if any
    sweep: dict | None = None  #: for a run of a sweep: {name, index, values: {axis: value}}
    #: the yardstick of funnel containment (quadftc.metrics): a shipped name, an absolute path or a table
    funnels: str | dict = "tuned"
    #: factors of the controller's model of the airframe: {mass, inertia, drag} (quadftc.common.model)
    model_error: dict = dataclasses.field(default_factory=dict)
    target: str = "quadftc"  #: who flies it (TARGETS); a PX4 run's controller is "px4"
    px4: dict | None = None  #: a PX4 run's mission (PX4_MISSION fields); its duration is the take-off-to-land time

    #: the fields a flight depends on: a finished run is reused only if they are unchanged
    FLIGHT_FIELDS = ("controller", "config", "gains", "informed", "airframe", "trajectory", "duration", "seed",
                     "schedule", "funnels", "model_error")

    def flight(self) -> dict:
        flight = {k: getattr(self, k) for k in self.FLIGHT_FIELDS}
        if self.target != "quadftc":
            flight.update(target=self.target, px4=self.px4)
        return flight

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "RunSpec":
        return cls(**data)


@dataclass(frozen=True)
class Sweep:
    """What the report needs of a sweep: its axes (field paths), metrics and runs."""

    name: str
    axes: tuple[str, ...]
    combine: str  #: product or zip
    metrics: tuple[str, ...]
    runs: tuple[str, ...]

    @classmethod
    def from_dict(cls, data: dict) -> "Sweep":
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


@dataclass(frozen=True)
class Campaign:
    name: str
    description: str
    source: str  #: the file it was loaded from
    runs: tuple[RunSpec, ...]
    sweeps: tuple[Sweep, ...] = ()

    def to_dict(self) -> dict:
        return {"name": self.name, "description": self.description, "source": self.source,
                "runs": [r.to_dict() for r in self.runs], "sweeps": [dataclasses.asdict(s) for s in self.sweeps]}

    @classmethod
    def from_dict(cls, data: dict) -> "Campaign":
        return cls(data["name"], data["description"], data["source"],
                   tuple(RunSpec.from_dict(r) for r in data["runs"]), tuple(Sweep.from_dict(s) for s in data["sweeps"]))


def load_campaign(name_or_path: str | Path) -> Campaign:
    """Load and validate a shipped campaign by name (``paper``) or a TOML file by path.

    Relative paths inside a file (scenarios, airframes) are relative to the file's folder.
    """
    data, source = read_toml(name_or_path, CAMPAIGN_DIR, "campaign", CampaignError)
    path = Path(name_or_path)
    base = path.resolve().parent if path.suffix == ".toml" or path.exists() else Path.cwd()
    return campaign_from_dict(data, source, base)


def campaign_from_dict(data: dict, source: str = "<campaign>", base: Path | None = None) -> Campaign:
    """Validate a parsed campaign document and expand its sweeps (see the module docstring)."""
    try:
        _known_fields(data, CAMPAIGN_FIELDS, "")
        name = _name(data.get("name"), "name")
        description = _string(data.get("description", ""), "description")
        defaults = _table(data.get("defaults", {}), "defaults")
        _known_fields(defaults, RUN_FIELDS[1:], "defaults")
        runs, sweeps = (_list_of_tables(data.get(key, []), key) for key in ("runs", "sweeps"))
        if not runs and not sweeps:
            raise CampaignError("no [[runs]] and no [[sweeps]]: nothing to fly")
    except CampaignError as exc:
        raise CampaignError(f"{source}: {exc}") from None
    builder = _Builder(defaults, base or Path.cwd(), source)
    placed = [(f"runs[{i}]", builder.run(table, f"runs[{i}]")) for i, table in enumerate(runs)]
    sweep_infos = []
    for j, table in enumerate(sweeps):
        info, expanded = builder.sweep(table, f"sweeps[{j}]")
        sweep_infos.append(info)
        placed += [(f"sweeps[{j}]", spec) for spec in expanded]
    seen: dict[str, str] = {}
    for where, spec in placed:
        if spec.name in seen:
            raise CampaignError(f"{source}: run name '{spec.name}' is used twice ({seen[spec.name]} and {where})")
        seen[spec.name] = where
    if len(placed) > MAX_RUNS:
        raise CampaignError(f"{source}: {len(placed)} runs; at most {MAX_RUNS} per campaign")
    return Campaign(name, description, source, tuple(spec for _, spec in placed), tuple(sweep_infos))


# --- one run ------------------------------------------------------------------------------------------

class _Builder:
    """Merges run tables (built-in < [defaults] < the run's scenario < the run's fields) and validates them."""

    def __init__(self, defaults: dict, base: Path, source: str):
        self.defaults, self.base, self.source = defaults, base, source
        self._scenarios: dict[str, tuple[str, dict]] = {}
        self._airframes: dict[str, tuple[str, Airframe]] = {}

    def run(self, table, where: str) -> RunSpec:
        """A [[runs]] table as a RunSpec."""
        try:
            _known_fields(table, RUN_FIELDS, "")
            if "name" not in table:
                raise CampaignError("name: missing; every run needs a unique name")
            merged, scenario = self.resolve(table)
            return self.spec(merged, scenario, None)
        except CampaignError as exc:
            raise CampaignError(f"{self.source}: {where}.{exc}") from None

    def sweep(self, table, where: str) -> tuple[Sweep, list[RunSpec]]:
        """A [[sweeps]] table: its summary and its runs, in expansion order (the last axis fastest)."""
        try:
            _known_fields(table, SWEEP_FIELDS, "")
            name = _name(table.get("name"), "name")
            template = _table(table.get("template", {}), "template")
            _known_fields(template, RUN_FIELDS[1:], "template")
            axes = _table(table.get("axes"), "axes")
            if not axes:
                raise CampaignError("axes: a sweep needs at least one axis")
            combine = _choice(table.get("combine", "product"), "combine", ("product", "zip"))
            metrics = table.get("metrics", list(DEFAULT_SWEEP_METRICS))
            if not isinstance(metrics, list) or not metrics:
                raise CampaignError("metrics: expected a non-empty list of metric names")
            for k, metric in enumerate(metrics):
                _choice(metric, f"metrics[{k}]", METRIC_NAMES)
            paths = {p: _parse_path(p, f"axes.{p!r}") for p in axes}
            values = {p: _axis_values(spec, f"axes.{p!r}") for p, spec in axes.items()}
            points = _combine(values, combine)
        except CampaignError as exc:
            raise CampaignError(f"{self.source}: {where}.{exc}") from None
        width = max(3, len(str(len(points) - 1)))
        runs = []
        for i, point in enumerate(points):
            run_name = f"{name}-{i:0{width}d}"
            assignment = dict(zip(values, point))
            try:
                raw = copy.deepcopy(template)
                if "scenario" in assignment:
                    raw["scenario"] = assignment["scenario"]
                merged, scenario = self.resolve(raw)
                for path, value in assignment.items():
                    if path != "scenario":  # applied before the merge
                        _set_path(merged, paths[path], value, f"axes.{path!r}")
                merged["name"] = run_name
                merged.setdefault("group", name)
                runs.append(self.spec(merged, scenario, {"name": name, "index": i, "values": assignment}))
            except CampaignError as exc:
                shown = ", ".join(f"{k} = {v!r}" for k, v in assignment.items())
                raise CampaignError(f"{self.source}: {where} run '{run_name}' ({shown}): {exc}") from None
        return Sweep(name, tuple(axes), combine, tuple(metrics), tuple(r.name for r in runs)), runs

    def resolve(self, table: dict) -> tuple[dict, str]:
        """The merged run table (a deep copy) and the name of its scenario ('' if none)."""
        merged = copy.deepcopy(BUILTIN)
        merged.update(copy.deepcopy(self.defaults))
        ref = table.get("scenario", self.defaults.get("scenario"))
        scenario = ""
        if ref is not None:
            scenario, fields = self.scenario(ref)
            merged.update(copy.deepcopy(fields))
        merged.update(copy.deepcopy(table))
        merged.pop("scenario", None)
        if merged["target"] == "px4" and "airframe" not in table and "airframe" not in self.defaults:
            merged["airframe"] = PX4_AIRFRAME  # a scenario's is the paper's "+" vehicle, which PX4's mixer cannot fly
        return merged, scenario

    def scenario(self, ref) -> tuple[str, dict]:
        """A scenario file as run fields: its airframe, trajectory, duration and faults."""
        ref = _string(ref, "scenario")
        if ref not in self._scenarios:
            try:
                data, src = read_toml(self.file(ref), SCENARIO_DIR, "scenario", ScenarioError)
                scenario = scenario_from_dict(data, src)
            except ScenarioError as exc:
                raise CampaignError(f"scenario: {exc}") from None
            if any(scenario.initial_state):
                raise CampaignError(f"scenario: {src} starts from a non-zero initial_state, which a campaign "
                                    "cannot give sim-vehicle")
            if set(scenario.trajectory_spec) != {"name"}:
                raise CampaignError(f"scenario: {src} gives trajectory parameters; quadftc fly takes a name only")
            airframe = data.get("airframe", "paper")
            airframe = str(Path(airframe).resolve()) if airframe.endswith(".toml") else airframe
            funnels = data.get("funnels", "tuned")
            if isinstance(funnels, str) and funnels.endswith(".toml"):
                funnels = str((Path(src).parent / funnels).resolve())
            self._scenarios[ref] = (scenario.name, {
                "airframe": airframe, "trajectory": scenario.trajectory_spec["name"],
                "duration": scenario.duration, "faults": scenario.fault_specs, "funnels": funnels})
        return self._scenarios[ref]

    def file(self, ref: str) -> str:
        """A shipped name as it is; a .toml path made absolute (relative to the campaign's folder)."""
        if not ref.endswith(".toml"):
            return ref
        path = Path(ref)
        return str((path if path.is_absolute() else self.base / path).resolve())

    def airframe(self, ref) -> tuple[str, Airframe]:
        ref = self.file(_string(ref, "airframe"))
        if ref not in self._airframes:
            try:
                self._airframes[ref] = (ref, load_airframe(ref))
            except AirframeError as exc:
                raise CampaignError(f"airframe: {exc}") from None
        return self._airframes[ref]

    def spec(self, t: dict, scenario: str, sweep: dict | None) -> RunSpec:
        """Validate a merged run table."""
        name = _name(t["name"], "name")
        if _choice(t["target"], "target", TARGETS) == "px4":
            return self.px4_spec(t, name, scenario, sweep)
        if t["px4"]:
            raise CampaignError("px4: a mission is only for runs with target = \"px4\"")
        controller = _string(t["controller"], "controller")
        try:
            known = configs(controller)
        except ValueError as exc:
            raise CampaignError(f"controller: {exc}") from None
        config = known[0] if t["config"] is None else _choice(t["config"], "config", known)
        gains = _table(t["gains"], "gains")
        informed = t["informed"]
        if not isinstance(informed, bool):
            raise CampaignError(f"informed: expected true or false, got {informed!r}")
        airframe, frame = self.airframe(t["airframe"])
        trajectory = _choice(t["trajectory"], "trajectory", tuple(TRAJECTORIES))
        duration = _number(t["duration"], "duration")
        if duration <= 0:
            raise CampaignError(f"duration: must be a positive number of seconds, got {duration:g}")
        seed = t["seed"]
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise CampaignError(f"seed: expected an integer, got {seed!r}")
        try:
            build_controller(controller, frame, config, informed, gains)
        except ValueError as exc:
            message = str(exc)
            raise CampaignError("gains" + message[len(controller):] if message.startswith(controller)
                                else f"gains: {message}") from None
        group = _name(t.get("group", scenario or name), "group")
        schedule = _Schedule(duration).build(t["faults"], t["events"])
        return RunSpec(name, group, controller, config, gains, informed, airframe, trajectory, duration, seed,
                       schedule, scenario, sweep, self.funnels(t["funnels"]), _model_error(t["model_error"]))

    def funnels(self, ref) -> str | dict:
        """A yardstick as ``quadftc fly --funnels`` takes it, checked: a shipped name, a .toml path
        made absolute, or a table."""
        try:
            if isinstance(ref, dict):
                yardstick_from_dict(ref, "funnels")
                return ref
            ref = self.file(_string(ref, "funnels"))
            load_yardstick(ref)
            return ref
        except YardstickError as exc:
            raise CampaignError(f"funnels: {exc}") from None

    def px4_spec(self, t: dict, name: str, scenario: str, sweep: dict | None) -> RunSpec:
        """Validate a merged run table of a PX4 run: PX4 flies the mission, the controller fields do not apply."""
        airframe, _ = self.airframe(t["airframe"])
        duration = _number(t["duration"], "duration")
        mission = _table(t["px4"], "px4")
        _known_fields(mission, tuple(PX4_MISSION), "px4")
        mission = {k: _number(mission.get(k, v), f"px4.{k}") for k, v in PX4_MISSION.items()}
        if not (mission["altitude"] > 0 and mission["speed"] > 0):
            raise CampaignError("px4: altitude and speed must be positive")
        if not 0 <= mission["settle"] < duration:
            raise CampaignError(f"px4.settle: must lie in [0, duration = {duration:g} s), got {mission['settle']:g}")
        seed = t["seed"]
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise CampaignError(f"seed: expected an integer, got {seed!r}")
        group = _name(t.get("group", scenario or name), "group")
        schedule = _Schedule(duration).build(t["faults"], t["events"])
        return RunSpec(name, group, "px4", "", {}, False, airframe, "", duration, seed, schedule, scenario, sweep,
                       target="px4", px4=mission)


# --- the fault schedule ---------------------------------------------------------------------------------

class _Schedule:
    """Compiles ``faults`` (set at t = 0) and ``events`` into the node's schedule.

    It tracks the vehicle's SIM_* parameters through the events and checks every change as the
    vehicle will (sim_vehicle.parameters.Parameters.set_params), so that nothing is refused mid-run.
    """

    def __init__(self, duration: float):
        self.duration = duration
        self.state = conv.default_values()
        self.events: list[dict] = []
        self.t = 0.0  #: time of the last event, s

    def build(self, faults, events) -> list[dict]:
        if _list_of_tables(faults, "faults"):
            self.set_faults(0.0, faults, "faults")
        actions = {"set": self.set_faults, "clear": self.clear, "params": self.params, "inject": self.inject}
        for i, event in enumerate(_list_of_tables(events, "events")):
            where = f"events[{i}]"
            given = [k for k in actions if k in event]
            unknown = set(event) - {"t", *actions}
            if unknown or len(given) != 1 or "t" not in event:
                raise CampaignError(f"{where}: expected a time t and one of {', '.join(actions)}"
                                    + (f"; unknown field(s) {sorted(unknown)}" if unknown else ""))
            t = _number(event["t"], f"{where}.t")
            if not 0 <= t < self.duration:
                raise CampaignError(f"{where}.t: {t:g} s is not within the flight (0 to {self.duration:g} s)")
            if t < self.t:
                raise CampaignError(f"{where}.t: {t:g} s is before the previous event ({self.t:g} s); "
                                    "events go in time order")
            self.t = t
            actions[given[0]](t, event[given[0]], f"{where}.{given[0]}")
        try:
            return parse_schedule({"events": self.events})
        except ValueError as exc:  # pragma: no cover - the checks above are stricter
            raise CampaignError(str(exc)) from None

    def set_faults(self, t: float, specs, where: str) -> None:
        """Set (or change) faults, in the fault vocabulary of scenario files (docs/faults.md)."""
        specs = [{"start": t, **spec} for spec in _list_of_tables(specs, where)]  # no start: it starts at t
        try:
            parse_faults(specs, where)
        except FaultError as exc:
            raise CampaignError(str(exc)) from None
        params: dict[str, float] = {}
        for i, spec in enumerate(specs):
            at = f"{where}[{i}]"
            for name, value in _fault_params(spec, at).items():
                if name in params and params[name] != value:
                    raise CampaignError(f"{at}: sets {name} to {value:g} after an earlier fault of this event set it "
                                        f"to {params[name]:g}; the parameters hold one fault per channel, motor, "
                                        "disturbance axis and sensor type, and one window per sensor signal")
                params[name] = value
        self._check_sensor_windows(t, params, where)
        self._set(t, params, where)

    def _check_sensor_windows(self, t: float, params: dict, where: str) -> None:
        """The faults of one sensor signal share one window: refuse to move it under earlier ones."""
        for group in sorted({conv.PARAM_BY_NAME[n].group for n in params if n.startswith("SIM_S_")}):
            start, stop = f"SIM_{group}_START", f"SIM_{group}_STOP"
            earlier = [n for n in conv.GROUPS[group] if n not in params and n not in (start, stop)
                       and self.state[n] != conv.PARAM_BY_NAME[n].default]
            if earlier and (params[start] > t or params[stop] != self.state[stop]):
                raise CampaignError(f"{where}: would move the window ({start}, {stop}) of {', '.join(earlier)}, set "
                                    "earlier: the faults of one sensor signal share one window; set them in one "
                                    "event, or clear the signal first")

    def clear(self, t: float, targets, where: str) -> None:
        """Reset whole parameter groups to their defaults: ``"all"`` or a list of CLEAR_TARGETS."""
        targets = [targets] if targets == "all" else targets
        if not isinstance(targets, list) or not targets:
            raise CampaignError(f"{where}: expected \"all\" or a list such as [\"channel:thrust\", \"motor:2\"]")
        groups: list[str] = []
        for i, target in enumerate(targets):
            if target == "all":
                groups += [g for g in conv.GROUPS if g != "limits"]
            elif target in CLEAR_TARGETS:
                groups.append(CLEAR_TARGETS[target])
            else:
                raise CampaignError(f"{where}[{i}]: unknown fault {target!r}; expected all, engine, channel:CHANNEL, "
                                    "motor:N, sensor:SIGNAL or disturbance:AXIS (docs/campaigns.md)")
        params = {n: conv.PARAM_BY_NAME[n].default for g in dict.fromkeys(groups) for n in conv.GROUPS[g]}
        self._set(t, params, where)

    def params(self, t: float, values, where: str) -> None:
        """Set SIM_* parameters by name (any the vehicle offers: sim-vehicle --list-params)."""
        values = _table(values, where)
        if not values:
            raise CampaignError(f"{where}: expected a table of parameter values")
        for name, value in values.items():
            if name not in conv.PARAM_BY_NAME:
                raise CampaignError(f"{where}.{name}: unknown parameter (sim-vehicle --list-params lists them)")
            _number(value, f"{where}.{name}")
        self._set(t, {n: float(v) for n, v in values.items()}, where)

    def inject(self, t: float, body, where: str) -> None:
        """MAV_CMD_INJECT_FAILURE: unit and type by MAVLink name (SYSTEM_MOTOR, OFF) or number."""
        body = _table(body, where)
        _known_fields(body, ("unit", "type", "instance"), where)
        unit = _enum(body.get("unit"), FAILURE_UNITS, f"{where}.unit")
        kind = _enum(body.get("type"), FAILURE_TYPES, f"{where}.type")
        instance = body.get("instance", 0)
        if isinstance(instance, bool) or not isinstance(instance, int):
            raise CampaignError(f"{where}.instance: expected an integer (0 = all), got {instance!r}")
        try:
            failure_params(unit, kind, instance, t)  # as the vehicle will: refused now, not mid-run
        except FailureRefused as refused:
            raise CampaignError(f"{where}.{refused.field}: {refused}") from None
        self.events.append({"t": t, "inject": {"unit": unit, "type": kind, "instance": instance}})

    def _set(self, t: float, params: dict[str, float], where: str) -> None:
        """Append a parameter event, checking each change in order as the vehicle will."""
        for name, value in params.items():
            reason = conv.PARAM_BY_NAME[name].check(value)
            if not reason:
                self.state[name] = value
                try:
                    parse_faults(conv.group_fault_specs(conv.PARAM_BY_NAME[name].group, self.state))
                except (FaultError, ValueError) as exc:
                    reason = str(exc)
            if reason:
                raise CampaignError(f"{where}: the vehicle would refuse {name} = {value:g}: {reason}")
        self.events.append({"t": t, "set": params})


def _fault_params(spec: dict, where: str) -> dict[str, float]:
    """The SIM_* parameters of one fault spec (quadftc.common.mavlink.conventions.params_for_faults)."""
    try:
        return conv.params_for_faults([spec])
    except conv.NotRepresentable as exc:
        message = str(exc)
        detail = message[len("faults[0]"):] if message.startswith("faults[0]") else f": {message}"
        raise CampaignError(f"{where}{detail}; the vehicle's SIM_* parameters cannot express it "
                            "(docs/mavlink.md, Parameters)") from None


# --- sweeps ---------------------------------------------------------------------------------------------

def _parse_path(path: str, where: str) -> list:
    """``faults[0].tau`` -> ["faults", 0, "tau"]; the first part must be a run field."""
    tokens: list = []
    for part in path.split("."):
        m = _PATH_PART.fullmatch(part)
        if not m:
            raise CampaignError(f"{where}: not a field path (e.g. \"duration\", \"gains.z.k1\", \"faults[0].tau\")")
        tokens.append(m.group(1))
        tokens += [int(i) for i in re.findall(r"\d+", m.group(2))]
    if tokens[0] not in RUN_FIELDS[1:]:
        raise CampaignError(f"{where}: '{tokens[0]}' is not a run field; known: {', '.join(RUN_FIELDS[1:])}")
    if tokens[0] == "scenario" and len(tokens) > 1:
        raise CampaignError(f"{where}: a scenario is swept as a whole")
    return tokens


def _set_path(table: dict, tokens: list, value, where: str) -> None:
    """Set ``value`` at ``tokens`` in a run table: tables on the way are created, list items must exist."""
    node = table
    for k, token in enumerate(tokens):
        shown = "".join(f"[{t}]" if isinstance(t, int) else f".{t}" for t in tokens[:k + 1]).lstrip(".")
        if isinstance(token, int):
            if not isinstance(node, list) or token >= len(node):
                size = len(node) if isinstance(node, list) else "no list"
                raise CampaignError(f"{where}: the run has no {shown} (there is {size} there)")
        elif not isinstance(node, dict):
            raise CampaignError(f"{where}: the run's {shown.rsplit('.', 1)[0]} is not a table")
        elif k < len(tokens) - 1 and token not in node:
            node[token] = {}
        if k == len(tokens) - 1:
            node[token] = copy.deepcopy(value)
        else:
            node = node[token]


def _axis_values(spec, where: str) -> list:
    """The values of one axis: a list, {values}, {range, num} (both ends), {range, step} (integers
    if all three are) or {uniform, num, seed} (seeded uniform random samples)."""
    if isinstance(spec, dict) and set(spec) == {"values"}:
        spec = spec["values"]
    if isinstance(spec, dict) and "uniform" in spec and "seed" not in spec:
        raise CampaignError(f"{where}.seed: random samples need a seed (the expansion must be reproducible)")
    if isinstance(spec, list):
        values = spec
    elif isinstance(spec, dict) and set(spec) in ({"range", "num"}, {"range", "step"}, {"uniform", "num", "seed"}):
        lo, hi = _pair(spec.get("range", spec.get("uniform")), where)
        if "step" in spec:
            step = _number(spec["step"], f"{where}.step")
            if step <= 0 or hi < lo:
                raise CampaignError(f"{where}: a step range needs range = [low, high] with low <= high and step > 0")
            span = (hi - lo) / step  # inf when hi - lo overflows
            if not span < MAX_RUNS:
                raise CampaignError(f"{where}: range / step gives more than {MAX_RUNS} values")
            count = math.floor(span + 1e-9) + 1
            integers = all(isinstance(v, int) and not isinstance(v, bool) for v in (*spec["range"], spec["step"]))
            values = [int(lo) + k * int(step) if integers else _tidy(lo + k * step) for k in range(count)]
        else:
            num = spec["num"]
            if isinstance(num, bool) or not isinstance(num, int) or not 1 <= num <= MAX_RUNS:
                raise CampaignError(f"{where}.num: expected an integer from 1 to {MAX_RUNS}, got {num!r}")
            if "range" in spec:
                # both ends exact, and no overflow of hi - lo
                values = [_tidy(lo * (1.0 - k / (num - 1)) + hi * (k / (num - 1))) if num > 1 else lo
                          for k in range(num)]
            else:
                seed = spec["seed"]
                if isinstance(seed, bool) or not isinstance(seed, int):
                    raise CampaignError(f"{where}.seed: expected an integer, got {seed!r}")
                rng = random.Random(seed)
                values = [rng.uniform(lo, hi) for _ in range(num)]
    else:
        raise CampaignError(f"{where}: expected a list of values, or a table {{values}}, {{range, num}}, "
                            "{range, step} or {uniform, num, seed}")
    if not values:
        raise CampaignError(f"{where}: no values")
    for v in values:
        if isinstance(v, float) and not math.isfinite(v):
            raise CampaignError(f"{where}: values must be finite, got {v!r}")
    return values


def _combine(values: dict[str, list], combine: str) -> list[tuple]:
    if combine == "zip":
        sizes = {p: len(v) for p, v in values.items()}
        if len(set(sizes.values())) != 1:
            raise CampaignError(f"combine: zip needs axes of one length, got {sizes}")
        return list(zip(*values.values()))
    count = math.prod(len(v) for v in values.values())
    if count > MAX_RUNS:
        raise CampaignError(f"axes: {count} combinations; at most {MAX_RUNS} per campaign")
    return list(itertools.product(*values.values()))


def _tidy(x: float) -> float:
    """Round away the float noise of k * step (0.30000000000000004 -> 0.3)."""
    return float(f"{x:.12g}")


# --- field checks ---------------------------------------------------------------------------------------

def _model_error(value) -> dict:
    """A run's ``model_error`` table: factors of mass, inertia and drag (quadftc.common.model)."""
    table = _table(value, "model_error")
    _known_fields(table, MODEL_ERRORS, "model_error")
    out = {}
    for name, factor in table.items():
        out[name] = _number(factor, f"model_error.{name}")
        if out[name] <= 0:
            raise CampaignError(f"model_error.{name}: expected a positive factor, got {out[name]:g}")
    return out


def _known_fields(table: dict, allowed, where: str) -> None:
    unknown = [k for k in table if k not in allowed]
    if unknown:
        raise CampaignError(f"{where + '.' if where else ''}{unknown[0]}: unknown field; allowed: {', '.join(allowed)}")


def _table(value, where: str) -> dict:
    if not isinstance(value, dict):
        raise CampaignError(f"{where}: expected a table, got {value!r}")
    return value


def _list_of_tables(value, where: str) -> list:
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise CampaignError(f"{where}: expected a list of tables (TOML [[...]] or [{{...}}, ...])")
    return value


def _string(value, where: str) -> str:
    if not isinstance(value, str):
        raise CampaignError(f"{where}: expected a string, got {value!r}")
    return value


def _name(value, where: str) -> str:
    if not isinstance(value, str) or not NAME_RE.fullmatch(value):
        raise CampaignError(f"{where}: expected a name of letters, digits, '.', '_' or '-' (at most 100, not "
                            f"starting with a dot or dash), got {value!r}")
    return value


def _choice(value, where: str, names: tuple) -> str:
    if value not in names:
        raise CampaignError(f"{where}: unknown {value!r}; expected one of {', '.join(names)}")
    return value


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise CampaignError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _pair(value, where: str) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2:
        raise CampaignError(f"{where}: expected [low, high], got {value!r}")
    return _number(value[0], where), _number(value[1], where)


def _enum(value, names: dict[str, int], where: str) -> int:
    if isinstance(value, str) and value.upper() in names:
        return names[value.upper()]
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    raise CampaignError(f"{where}: expected a number or one of {', '.join(names)}, got {value!r}")
