"""Flights in one process: a sim_vehicle Vehicle and a controller stepped together.

This is the reference against which the MAVLink flights are checked, and what ``quadftc
reproduce`` runs. The controller sees only what the vehicle reports (sensor faults included); in
informed mode it is also told the channel fault status, as the paper's Fig. 2 assumes.

The metrics of an in-process flight are computed on the *true* state (the vehicle's), so that a
sensor fault shows as what it does to the flight, not as noise in the metric; a MAVLink flight
(quadftc.node) only has what the controller measures. Without sensor faults the two agree.
"""

from __future__ import annotations

from dataclasses import dataclass

from quadftc.common.model import perturbed
from quadftc.control.registry import DEFAULT_CONTROLLER, build_controller, configs
from quadftc.loop import ControlLoop, FlightLog
from quadftc.metrics import Yardstick, load_yardstick
from quadftc.scenario import Scenario
from sim_vehicle.vehicle import Vehicle


@dataclass
class FlightResult:
    scenario: str
    controller: str
    config: str
    informed: bool
    metrics: dict
    log: FlightLog


def vehicle_failure(vehicle: Vehicle) -> str:
    """Why a halted vehicle stopped, as a divergence reason of the metrics."""
    if vehicle.diverged:
        return f"vehicle diverged ({vehicle.divergence_reason})"
    return f"vehicle crashed: touchdown at {vehicle.last_touchdown.speed:.2f} m/s"


def fly(scenario: Scenario, controller: str = DEFAULT_CONTROLLER, config: str | None = None, informed: bool = True,
        duration: float | None = None, rate_hz: float = 1000.0, control_divider: int = 1,
        log_rate_hz: float = 100.0, gains: dict | None = None, funnels: str | Yardstick | None = None,
        model_error: dict | None = None) -> FlightResult:
    """Fly ``scenario`` in process with controller ``controller`` (a name, quadftc.control.registry)
    in configuration ``config`` (None: the controller's default); the vehicle steps at ``rate_hz``,
    the controller every ``control_divider`` steps. ``funnels``: the yardstick of funnel
    containment (None: the scenario's). ``model_error``: factors of mass, inertia and drag of the
    controller's model of the airframe (quadftc.common.model.perturbed); the vehicle keeps the
    scenario's. Divergence, of the metrics or of the vehicle, or a crash into the ground ends the
    flight early and is reported in the metrics."""
    af = scenario.airframe
    config = configs(controller)[0] if config is None else config
    vehicle = Vehicle(af, scenario.faults(), dt=1.0 / rate_hz, initial_state=scenario.initial_state)
    ctl = build_controller(controller, perturbed(af, **(model_error or {})), config, informed, gains)
    yardstick = scenario.funnels if funnels is None else funnels if isinstance(funnels, Yardstick) else load_yardstick(funnels)
    loop = ControlLoop(ctl, scenario.trajectory(), af, yardstick)
    vehicle.measure(loop.state)
    loop.start(0.0)
    steps = int(round((duration if duration is not None else scenario.duration) * rate_hz))
    log_every = max(1, int(round(rate_hz / log_rate_hz)))
    control_dt = control_divider / rate_hz
    faults = loop.faults
    for k in range(steps):
        t = vehicle.t
        if k % control_divider == 0:
            vehicle.measure(loop.state)  # a dropped sample leaves the state as it was: the controller holds it
            vehicle.faults.channel_status(t, faults.tau, faults.bias)
            cmd = loop.control(t)
            vehicle.set_command(cmd[0], cmd[1], cmd[2], cmd[3])
            if not loop.account(t, control_dt, vehicle.state):
                break
            if k % log_every == 0:
                loop.log_row(t, vehicle.state)
        vehicle.step()
        if vehicle.halted:
            loop.metrics.end(vehicle.t, vehicle_failure(vehicle))
            break
    return FlightResult(scenario.name, controller, config, informed, loop.metrics.result(), loop.log)
