"""A run's fault schedule: its ``faults`` (set at t = 0) and ``events`` compiled into what
``quadftc fly`` takes (quadftc.node.parse_schedule): SIM_* parameter sets and
MAV_CMD_INJECT_FAILURE commands at simulated times, each checked as the vehicle will check it.
docs/campaigns.md (Events) is the reference."""

from __future__ import annotations

from quadftc.campaign import checks
from quadftc.campaign.model import CampaignError
from quadftc.common.failures import FAILURE_TYPES, FAILURE_UNITS, FailureRefused, failure_params
from quadftc.common.mavlink import conventions as conv
from quadftc.node import parse_schedule
from sim_vehicle.faults import FaultError, parse_faults

#: ``clear`` targets -> SIM_* parameter groups (quadftc.common.mavlink.conventions.GROUPS)
CLEAR_TARGETS = {
    **{f"channel:{c}": f"CF{n}" for n, c in enumerate(conv.CHANNELS, start=1)},
    **{f"motor:{n}": f"MOT{n}" for n in range(1, 5)},
    **{f"sensor:{s}": f"S_{p}" for s, p in zip(conv.SIGNALS, conv.SENSOR_NAMES)},
    **{f"disturbance:{a}": f"D_{p}" for a, p in zip(conv.AXES, conv.AXIS_NAMES)},
    "engine": "ENGINE",
}


def compile_schedule(duration: float, faults, events) -> list[dict]:
    """The schedule of a flight of ``duration`` s (CampaignError names the first field it refuses)."""
    return _FaultSchedule(duration).build(faults, events)


class _FaultSchedule:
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
        if checks.list_of_tables(faults, "faults"):
            self.set_faults(0.0, faults, "faults")
        actions = {"set": self.set_faults, "clear": self.clear, "params": self.params, "inject": self.inject}
        for i, event in enumerate(checks.list_of_tables(events, "events")):
            where = f"events[{i}]"
            given = [k for k in actions if k in event]
            unknown = set(event) - {"t", *actions}
            if unknown or len(given) != 1 or "t" not in event:
                raise CampaignError(f"{where}: expected a time t and one of {', '.join(actions)}"
                                    + (f"; unknown field(s) {sorted(unknown)}" if unknown else ""))
            t = checks.number(event["t"], f"{where}.t")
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
        specs = [{"start": t, **spec} for spec in checks.list_of_tables(specs, where)]  # no start: it starts at t
        try:
            parse_faults(specs, where)
        except FaultError as exc:
            raise CampaignError(str(exc)) from None
        params = _fault_params(specs, where)
        self._check_sensor_windows(t, params, where)
        self._check_sensor_order(specs, where)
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

    def _check_sensor_order(self, specs: list[dict], where: str) -> None:
        """A sensor fault an event adds to a signal applies after those set earlier (as a fault added to a
        FaultSet does; one it sets again keeps its place): refuse one that the vehicle, in its fixed order,
        would apply before one of them."""
        for signal, name in zip(conv.SIGNALS, conv.SENSOR_NAMES):
            event = {spec["type"]: (i, spec.get("value", 1.0)) for i, spec in enumerate(specs)
                     if spec["kind"] == "sensor" and spec["signal"] == signal}
            earlier = {spec["type"]: spec.get("value", 1.0) for spec in conv.group_fault_specs(f"S_{name}", self.state)}
            order = [*earlier, *(kind for kind in event if kind not in earlier)]
            conflict = conv.sensor_order_conflict([(k, event[k][1] if k in event else earlier[k]) for k in order])
            if conflict:  # with one set earlier: the event's own order is the vehicle's (params_for_faults)
                first, second = order[conflict[0]], order[conflict[1]]
                raise CampaignError(f"{where}[{event[second][0]}]: "
                                    f"{conv.sensor_order_message(signal, first, 'set earlier', second)}; "
                                    f"clear the signal (clear = [\"sensor:{signal}\"]), then set its faults in one event, "
                                    f"{second} before {first}")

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
        values = checks.table(values, where)
        if not values:
            raise CampaignError(f"{where}: expected a table of parameter values")
        for name, value in values.items():
            if name not in conv.PARAM_BY_NAME:
                raise CampaignError(f"{where}.{name}: unknown parameter (sim-vehicle --list-params lists them)")
            checks.number(value, f"{where}.{name}")
        self._set(t, {n: float(v) for n, v in values.items()}, where)

    def inject(self, t: float, body, where: str) -> None:
        """MAV_CMD_INJECT_FAILURE: unit and type by MAVLink name (SYSTEM_MOTOR, OFF) or number."""
        body = checks.table(body, where)
        checks.known_fields(body, ("unit", "type", "instance"), where)
        unit = checks.enum(body.get("unit"), FAILURE_UNITS, f"{where}.unit")
        kind = checks.enum(body.get("type"), FAILURE_TYPES, f"{where}.type")
        instance = checks.integer(body.get("instance", 0), f"{where}.instance", "an integer (0 = all)")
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


def _fault_params(specs: list[dict], where: str) -> dict[str, float]:
    """The SIM_* parameters of the fault specs at ``where`` (quadftc.common.mavlink.conventions.params_for_faults)."""
    try:
        return conv.params_for_faults(specs, where)
    except conv.NotRepresentable as exc:
        raise CampaignError(f"{exc}; the vehicle's SIM_* parameters cannot express it (docs/mavlink.md, Parameters)") from None
