"""Campaign files (TOML): loading, validation and the merge of every run's fields.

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
field) and compiles each run into what ``quadftc fly`` takes (quadftc.campaign.model.RunSpec):
its options and its fault schedule (quadftc.campaign.schedule). Sweeps expand deterministically
(quadftc.campaign.sweeps): the same file gives the same runs, names and values; the value checks
are quadftc.campaign.checks. docs/campaigns.md is the reference.
"""

from __future__ import annotations

import copy
from pathlib import Path

from quadftc.campaign import checks
from quadftc.campaign.model import (BUILTIN, DEFAULT_SWEEP_METRICS, DURATION_RANGE, MAX_RUNS, METRIC_NAMES,
                                    PX4_AIRFRAME, PX4_MISSION, RUN_FIELDS, TARGETS, Campaign, CampaignError, RunSpec,
                                    Sweep)
from quadftc.campaign.schedule import compile_schedule
from quadftc.campaign.sweeps import set_path, sweep_points
from quadftc.common.airframe import Airframe, AirframeError, load_airframe
from quadftc.common.datafiles import read_toml
from quadftc.common.model import MODEL_ERRORS
from quadftc.control.registry import build_controller, configs
from quadftc.metrics import YardstickError, load_yardstick, yardstick_from_dict
from quadftc.reference import TRAJECTORIES
from quadftc.scenario import SCENARIO_DIR, ScenarioError, scenario_from_dict

CAMPAIGN_DIR = "data/campaigns"
CAMPAIGN_FIELDS = ("name", "description", "defaults", "runs", "sweeps")
SWEEP_FIELDS = ("name", "template", "axes", "combine", "metrics")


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
        checks.known_fields(data, CAMPAIGN_FIELDS, "")
        name = checks.name(data.get("name"), "name")
        description = checks.string(data.get("description", ""), "description")
        defaults = checks.table(data.get("defaults", {}), "defaults")
        checks.known_fields(defaults, RUN_FIELDS[1:], "defaults")
        runs, sweeps = (checks.list_of_tables(data.get(key, []), key) for key in ("runs", "sweeps"))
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
            checks.known_fields(table, RUN_FIELDS, "")
            if "name" not in table:
                raise CampaignError("name: missing; every run needs a unique name")
            merged, scenario = self.resolve(table)
            return self.spec(merged, scenario, None)
        except CampaignError as exc:
            raise CampaignError(f"{self.source}: {where}.{exc}") from None

    def sweep(self, table, where: str) -> tuple[Sweep, list[RunSpec]]:
        """A [[sweeps]] table: its summary and its runs, in expansion order (the last axis fastest)."""
        try:
            checks.known_fields(table, SWEEP_FIELDS, "")
            name = checks.name(table.get("name"), "name")
            template = checks.table(table.get("template", {}), "template")
            checks.known_fields(template, RUN_FIELDS[1:], "template")
            axes = checks.table(table.get("axes"), "axes")
            if not axes:
                raise CampaignError("axes: a sweep needs at least one axis")
            combine = checks.choice(table.get("combine", "product"), "combine", ("product", "zip"))
            metrics = table.get("metrics", list(DEFAULT_SWEEP_METRICS))
            if not isinstance(metrics, list) or not metrics:
                raise CampaignError("metrics: expected a non-empty list of metric names")
            for k, metric in enumerate(metrics):
                checks.choice(metric, f"metrics[{k}]", METRIC_NAMES)
            paths, points = sweep_points(axes, combine)
        except CampaignError as exc:
            raise CampaignError(f"{self.source}: {where}.{exc}") from None
        width = max(3, len(str(len(points) - 1)))
        runs = []
        for i, assignment in enumerate(points):
            run_name = f"{name}-{i:0{width}d}"
            try:
                raw = copy.deepcopy(template)
                if "scenario" in assignment:
                    raw["scenario"] = assignment["scenario"]
                merged, scenario = self.resolve(raw)
                for path, value in assignment.items():
                    if path != "scenario":  # applied before the merge
                        set_path(merged, paths[path], value, f"axes.{path!r}")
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
        ref = checks.string(ref, "scenario")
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
        ref = self.file(checks.string(ref, "airframe"))
        if ref not in self._airframes:
            try:
                self._airframes[ref] = (ref, load_airframe(ref))
            except AirframeError as exc:
                raise CampaignError(f"airframe: {exc}") from None
        return self._airframes[ref]

    def spec(self, t: dict, scenario: str, sweep: dict | None) -> RunSpec:
        """Validate a merged run table."""
        name = checks.name(t["name"], "name")
        if checks.choice(t["target"], "target", TARGETS) == "px4":
            return self.px4_spec(t, name, scenario, sweep)
        if t["px4"]:
            raise CampaignError("px4: a mission is only for runs with target = \"px4\"")
        controller = checks.string(t["controller"], "controller")
        try:
            known = configs(controller)
        except ValueError as exc:
            raise CampaignError(f"controller: {exc}") from None
        config = known[0] if t["config"] is None else checks.choice(t["config"], "config", known)
        gains = checks.table(t["gains"], "gains")
        informed = t["informed"]
        if not isinstance(informed, bool):
            raise CampaignError(f"informed: expected true or false, got {informed!r}")
        airframe, frame = self.airframe(t["airframe"])
        trajectory = checks.choice(t["trajectory"], "trajectory", tuple(TRAJECTORIES))
        duration = _duration(t["duration"])
        seed = checks.integer(t["seed"], "seed")
        try:
            build_controller(controller, frame, config, informed, gains)
        except ValueError as exc:
            message = str(exc)
            raise CampaignError("gains" + message[len(controller):] if message.startswith(controller)
                                else f"gains: {message}") from None
        except Exception as exc:  # noqa: BLE001  a plug-in (module:Class) that fails to build: its bug, one line
            raise CampaignError(f"controller: {controller} could not be built ({type(exc).__name__}: {exc})") from None
        group = checks.name(t.get("group", scenario or name), "group")
        schedule = compile_schedule(duration, t["faults"], t["events"])
        return RunSpec(name, group, controller, config, gains, informed, airframe, trajectory, duration, seed,
                       schedule, scenario, sweep, self.funnels(t["funnels"]), _model_error(t["model_error"]))

    def funnels(self, ref) -> str | dict:
        """A yardstick as ``quadftc fly --funnels`` takes it, checked: a shipped name, a .toml path
        made absolute, or a table."""
        try:
            if isinstance(ref, dict):
                yardstick_from_dict(ref, "funnels")
                return ref
            ref = self.file(checks.string(ref, "funnels"))
            load_yardstick(ref)
            return ref
        except YardstickError as exc:
            raise CampaignError(f"funnels: {exc}") from None

    def px4_spec(self, t: dict, name: str, scenario: str, sweep: dict | None) -> RunSpec:
        """Validate a merged run table of a PX4 run: PX4 flies the mission, the controller fields do not apply."""
        airframe, _ = self.airframe(t["airframe"])
        duration = _duration(t["duration"])
        mission = checks.table(t["px4"], "px4")
        checks.known_fields(mission, tuple(PX4_MISSION), "px4")
        mission = {k: checks.number(mission.get(k, v), f"px4.{k}") for k, v in PX4_MISSION.items()}
        if not (mission["altitude"] > 0 and mission["speed"] > 0):
            raise CampaignError("px4: altitude and speed must be positive")
        if not 0 <= mission["settle"] < duration:
            raise CampaignError(f"px4.settle: must lie in [0, duration = {duration:g} s), got {mission['settle']:g}")
        seed = checks.integer(t["seed"], "seed")
        group = checks.name(t.get("group", scenario or name), "group")
        schedule = compile_schedule(duration, t["faults"], t["events"])
        return RunSpec(name, group, "px4", "", {}, False, airframe, "", duration, seed, schedule, scenario, sweep,
                       target="px4", px4=mission)


def _duration(value) -> float:
    """A run's ``duration``, s of simulated time within DURATION_RANGE."""
    duration = checks.number(value, "duration")
    low, high = DURATION_RANGE
    if not low <= duration <= high:
        raise CampaignError(f"duration: must be from {low:g} to {high:g} s, got {duration:g}")
    return duration


def _model_error(value) -> dict:
    """A run's ``model_error`` table: factors of mass, inertia and drag (quadftc.common.model)."""
    table = checks.table(value, "model_error")
    checks.known_fields(table, MODEL_ERRORS, "model_error")
    out = {}
    for name, factor in table.items():
        out[name] = checks.number(factor, f"model_error.{name}")
        if out[name] <= 0:
            raise CampaignError(f"model_error.{name}: expected a positive factor, got {out[name]:g}")
    return out
