"""Flights in one process: a sim_vehicle Vehicle and a controller stepped together.

This is the reference against which the MAVLink flights are checked, and what ``quadftc
reproduce`` runs. The controller sees only what the vehicle reports (sensor faults included); in
informed mode it is also told the channel fault status, as the paper's Fig. 2 assumes.

The metrics of an in-process flight are computed on the *true* state (the vehicle's), so that a
sensor fault shows as what it does to the flight, not as noise in the metric; a MAVLink flight
(quadftc.node) only has what the controller measures. Without sensor faults the two agree.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from dataclasses import dataclass, field

from quadftc.airframe import Airframe
from quadftc.control import nlesoppftc, smcftc
from quadftc.control.cascade import CascadeController, tracking_errors
from quadftc.control.funnel import Funnel
from quadftc.metrics import FlightMetrics
from quadftc.scenario import Scenario
from sim_vehicle.vehicle import Vehicle

CONTROLLERS = {"nlesoppftc": nlesoppftc, "smcftc": smcftc}

LOG_COLUMNS = (
    "t", "x", "y", "z", "phi", "theta", "psi",
    "x_d", "y_d", "z_d", "phi_d", "theta_d", "psi_d",
    "e_x", "e_y", "e_z", "e_phi", "e_theta", "e_psi",
    "rho_x", "rho_y", "rho_z", "rho_phi", "rho_theta", "rho_psi",
    "U1", "U2", "U3", "U4",
    "dhat_x", "dhat_y", "dhat_z", "dhat_phi", "dhat_theta", "dhat_psi",
    "s_x", "s_y", "s_z", "s_phi", "s_theta", "s_psi",
)


def build_controller(name: str, airframe: Airframe, config: str = "tuned", informed: bool = True,
                     gains: dict | None = None) -> CascadeController:
    """A controller by name (nlesoppftc, smcftc) and named configuration (paper, tuned), with
    optional ``gains`` overriding fields of that configuration (see :func:`override`)."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller '{name}'; known: {', '.join(CONTROLLERS)}")
    module = CONTROLLERS[name]
    if config not in module.CONFIGS:
        raise ValueError(f"unknown configuration '{config}' for {name}; known: {', '.join(module.CONFIGS)}")
    cfg = override(module.CONFIGS[config], gains or {}, name)
    return module.build(airframe, cfg, informed=informed)


def override(config, changes: dict, path: str):
    """A copy of a (nested, frozen) configuration dataclass with ``changes`` applied, e.g.
    ``{"z": {"k1": 5.0}, "beta_attitude": [120, 14400], "safeguards": {"tilt_max": 0.5}}``.
    Unknown fields and values of the wrong type raise ValueError naming the field."""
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
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def prescribed_funnels(config: str = "tuned") -> list[Funnel]:
    """The six funnels of NLESOPPFTC's configuration, the yardstick of funnel containment."""
    cfg = nlesoppftc.CONFIGS[config]
    return [Funnel(ch.rho0, ch.rho_inf, ch.rate, ch.m_factor, init_fill=cfg.init_fill)
            for ch in (getattr(cfg, n) for n in nlesoppftc.CHANNELS)]


@dataclass
class FlightLog:
    """Decimated time series of a flight (columns :data:`LOG_COLUMNS`)."""

    rows: list = field(default_factory=list)

    def column(self, name: str) -> list[float]:
        k = LOG_COLUMNS.index(name)
        return [row[k] for row in self.rows]

    def write_csv(self, path, incomplete: str = "") -> None:
        """The rows under a header of LOG_COLUMNS; a flight that stopped early (``incomplete``: why)
        ends with the comment line ``# incomplete: ...`` (numpy and ``pandas.read_csv(comment="#")``
        skip it)."""
        with open(path, "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(LOG_COLUMNS)
            writer.writerows(self.rows)
            if incomplete:
                fh.write(f"# incomplete: {incomplete}\n")


@dataclass
class FlightResult:
    scenario: str
    controller: str
    config: str
    informed: bool
    metrics: dict
    log: FlightLog


def log_row(t: float, state, errors, ref, ctl: CascadeController, funnels) -> tuple:
    """One row of :data:`LOG_COLUMNS` from a state and its tracking errors, the reference and the
    controller's internals."""
    rho = tuple(f.prescribed(t) for f in funnels)
    return (t, state[0], state[1], state[2], state[6], state[7], state[8],
            ref[0], ref[1], ref[2], *ctl.attitude_target, *errors, *rho, *ctl.command, *ctl.d_hat,
            *(law.s for law in ctl.laws))


def vehicle_failure(vehicle: Vehicle) -> str:
    """Why a halted vehicle stopped, as a divergence reason of the metrics."""
    if vehicle.diverged:
        return f"vehicle diverged ({vehicle.divergence_reason})"
    return f"vehicle crashed: touchdown at {vehicle.last_touchdown.speed:.2f} m/s"


def fly(scenario: Scenario, controller: str = "nlesoppftc", config: str = "tuned", informed: bool = True,
        duration: float | None = None, rate_hz: float = 1000.0, control_divider: int = 1,
        log_rate_hz: float = 100.0, gains: dict | None = None) -> FlightResult:
    """Fly ``scenario`` in process; the vehicle steps at ``rate_hz``, the controller every
    ``control_divider`` steps. Divergence, of the metrics or of the vehicle, or a crash into the ground
    ends the flight early and is reported in the metrics."""
    af = scenario.airframe
    vehicle = Vehicle(af, scenario.faults(), dt=1.0 / rate_hz, initial_state=scenario.initial_state)
    ctl = build_controller(controller, af, config, informed, gains)
    trajectory = scenario.trajectory()
    funnels = prescribed_funnels(config if config in nlesoppftc.CONFIGS else "tuned")
    metrics = FlightMetrics(af, funnels)
    y, ref, tau, bias, true_error = [0.0] * 12, [0.0] * 12, [0.0] * 4, [0.0] * 4, [0.0] * 6
    vehicle.measure(y)
    trajectory.sample(0.0, ref)
    ctl.reset(0.0, y, ref)
    metrics.start(0.0, ctl.error)
    steps = int(round((duration if duration is not None else scenario.duration) * rate_hz))
    log_every = max(1, int(round(rate_hz / log_rate_hz)))
    control_dt = control_divider / rate_hz
    log = FlightLog()
    for k in range(steps):
        t = vehicle.t
        if k % control_divider == 0:
            vehicle.measure(y)  # a dropped sample leaves y as it was: the controller holds it
            trajectory.sample(t, ref)
            vehicle.faults.channel_status(t, tau, bias)
            cmd = ctl.step(t, y, ref, tau, bias)
            vehicle.set_command(cmd[0], cmd[1], cmd[2], cmd[3])
            tracking_errors(vehicle.state, ref, ctl.attitude_target, true_error)
            if not metrics.record(t, control_dt, true_error, cmd, (vehicle.state[6], vehicle.state[7])):
                break
            if k % log_every == 0:
                log.rows.append(log_row(t, vehicle.state, true_error, ref, ctl, funnels))
        vehicle.step()
        if vehicle.halted:
            metrics.end(vehicle.t, vehicle_failure(vehicle))
            break
    return FlightResult(scenario.name, controller, config, informed, metrics.result(), log)
