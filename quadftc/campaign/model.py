"""What a campaign is once loaded: its runs (RunSpec), the sweeps they came from and the campaign,
with the fields a run has and what they are when nothing says otherwise.

quadftc.campaign.spec builds these from a campaign file; the runner flies them and the report
reads them back from the results folder (``to_dict``/``from_dict``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from quadftc.common.cliargs import MAX_DURATION
from quadftc.control.registry import DEFAULT_CONTROLLER
from quadftc.metrics import ERROR_CHANNELS, INPUT_CHANNELS

MAX_RUNS = 10_000  #: runs per campaign (and values per sweep axis)
#: s of simulated time a run may last: at least one row of the 100 Hz series, at most a day
DURATION_RANGE = (0.01, MAX_DURATION)
RUN_FIELDS = ("name", "group", "scenario", "target", "controller", "config", "gains", "informed", "airframe",
              "trajectory", "duration", "seed", "faults", "events", "funnels", "model_error", "px4")
#: what a run is when nothing says otherwise (config None: the controller's default configuration)
BUILTIN = {"target": "quadftc", "controller": DEFAULT_CONTROLLER, "config": None, "gains": {}, "informed": True,
           "airframe": "paper", "trajectory": "paper", "duration": 20.0, "seed": 1, "faults": [], "events": [],
           "funnels": "tuned", "model_error": {}, "px4": {}}
#: who flies a run: a quadftc controller (``quadftc fly``), or PX4 SITL (quadftc.px4sitl)
TARGETS = ("quadftc", "px4")
#: a PX4 run's mission (quadftc.px4sitl.Mission): take-off altitude (m), when tracking is judged
#: from (s after the take-off command), lockstep pace (simulated s per wall s)
PX4_MISSION = {"altitude": 5.0, "settle": 10.0, "speed": 5.0}
PX4_AIRFRAME = "jmavsim"  #: a PX4 run's airframe unless the run or [defaults] names one (PX4's iris is quad X)
#: a PX4 run's metrics (quadftc.px4sitl.judge, m): tracking of the hold point from the truth log
PX4_METRICS = tuple(f"tracking.{k}" for k in ("rmse_horizontal", "rmse_vertical", "rmse_3d", "max_horizontal",
                                              "max_vertical", "north", "east", "down"))
#: metrics a sweep can be plotted against (keys of the metrics JSON, docs/running.md)
METRIC_NAMES = (tuple(f"{g}.{c}" for g in ("itae", "rmse", "funnel_inside_fraction") for c in ERROR_CHANNELS)
                + tuple(f"{g}.{u}" for g in ("energy", "saturation_time") for u in INPUT_CHANNELS) + PX4_METRICS)
DEFAULT_SWEEP_METRICS = tuple(f"itae.{c}" for c in ERROR_CHANNELS)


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
