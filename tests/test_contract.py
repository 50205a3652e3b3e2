"""The controller contract's parts: diagnostics layouts and their announcement over MAVLink, the
viewer that reassembles them, the loop core's use of a controller, and the funnel yardstick."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from quadftc.common.airframe import motors_to_channels
from quadftc.control import nlesoppftc
from quadftc.control.cascade import LAYOUT
from quadftc.control.contract import MAX_DIAGNOSTICS, AXES, Diagnostics, DiagnosticsLayout, Panel
from quadftc.flight import fly
from quadftc.common.mavlink import conventions as conv
from quadftc.common.mavlink.codec import DatagramParser, Encoder, mavlink
from quadftc.loop import ControlLoop
from quadftc.metrics import YardstickError, load_yardstick, yardstick_from_dict
from quadftc.reference import make_trajectory
from quadftc.scenario import ScenarioError, load_scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parent.parent


# --- layouts -------------------------------------------------------------------------------------------

def test_a_layout_survives_its_text_form():
    layout = DiagnosticsLayout((Panel("estimate", tuple(f"d_{a}" for a in AXES), "m/s^2", per_axis=True,
                                      truth="disturbance"), Panel("gain", ("k",))))
    assert DiagnosticsLayout.decode(layout.encode()) == layout
    assert DiagnosticsLayout.decode(LAYOUT.encode()) == LAYOUT and DiagnosticsLayout.decode("") == DiagnosticsLayout()


@pytest.mark.parametrize("make,message", [
    (lambda: Panel("a, b", ("x",)), "printable ASCII"),
    (lambda: Panel("t", ("x y",)), "is not a name"),
    (lambda: Panel("t", ("a" * 17,)), "is not a name"),
    (lambda: Panel("t", ("x", "y"), per_axis=True), "one field per axis"),
    (lambda: Panel("t", ()), "no fields"),
    (lambda: DiagnosticsLayout((Panel("a", ("x",)), Panel("b", ("x",)))), "appears twice"),
    (lambda: DiagnosticsLayout((Panel("a", tuple(f"f{i}" for i in range(MAX_DIAGNOSTICS + 1))),)), "at most 39"),
])
def test_a_layout_that_would_not_travel_is_refused(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_diagnostics_is_a_mapping_over_values_written_in_place():
    diag = Diagnostics(LAYOUT)
    diag.values[6] = 2.5
    assert list(diag) == list(LAYOUT.fields) and diag["s_x"] == 2.5 and len(diag) == 12
    with pytest.raises(KeyError):
        diag["nope"]


def test_a_layout_announcement_arrives_whole_or_not_at_all():
    array_id, text = conv.layout_text("nlesoppftc fault-informed", LAYOUT.encode())
    assert conv.parse_layout_text(text) == (array_id, "nlesoppftc fault-informed", LAYOUT.encode())
    chunks = conv.statustext_chunks(text)
    assert "".join(chunks) == text and all(len(c) == 50 for c in chunks[:-1]) and len(chunks[-1]) < 50
    assert conv.statustext_chunks("x" * 100) == ["x" * 50, "x" * 50, ""]  # the empty chunk ends it
    with pytest.raises(ValueError, match="damaged"):
        conv.parse_layout_text(text.replace("dhat_x", "dhat_q"))
    # docs/mavlink.md shows what the node sends for NLESOPPFTC, fault-informed
    assert text in (ROOT / "docs" / "mavlink.md").read_text()


# --- the viewer's side: VehicleMonitor ------------------------------------------------------------------

def _frames(*messages, system=1, component=191):
    enc, parser = Encoder(system, component), DatagramParser()
    return [m for msg in messages for m in parser.parse(enc.pack(msg))]


def _announcement(label, layout):
    array_id, text = conv.layout_text(label, layout.encode())
    return array_id, [mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_DEBUG, c.encode(), array_id, seq)
                      for seq, c in enumerate(conv.statustext_chunks(text))]


def _array(array_id, t, values):
    data = list(values) + [0.0] * (conv.DIAG_FLOATS - len(values))
    return mavlink.MAVLink_debug_float_array_message(int(t * 1e6), conv.DIAG_NAME.encode(), array_id, data)


def test_the_monitor_shows_the_panels_it_is_told_of():
    from quadftc.tui.model import VehicleMonitor

    layout = DiagnosticsLayout((Panel("adaptive gains of my own controller", ("k", "m")),))
    array_id, chunks = _announcement("mine blind", layout)
    assert len(chunks) == 2
    loop_part = [float(i) for i in range(len(conv.DIAG_LOOP_FIELDS))]
    monitor = VehicleMonitor("udpout:127.0.0.1:9")
    try:
        for msg in _frames(_array(array_id, 0.1, loop_part + [7.0, 8.0])):
            monitor._handle(msg)  # before the announcement: the loop's fields only
        snap = monitor.snapshot()
        assert "not yet announced" in snap.controller and snap.layout.panels == () and snap.diag["U4"] == [18.0]
        for msg in _frames(*chunks[1:]):  # the first chunk lost: nothing learnt
            monitor._handle(msg)
        for msg in _frames(chunks[0], _array(array_id, 0.2, loop_part + [7.0, 8.0])):
            monitor._handle(msg)  # a first chunk without the rest: nothing learnt either
        assert monitor.snapshot().layout.panels == ()
        for msg in _frames(*chunks, _array(array_id, 0.3, loop_part + [7.0, 8.0])):
            monitor._handle(msg)
        snap = monitor.snapshot()
        assert snap.controller == "mine blind" and snap.layout == layout
        assert snap.diag["k"] == [7.0] and snap.diag["m"] == [8.0] and snap.diag["td"] == [0.3]
        other_id, other = _announcement("nlesoppftc fault-informed", LAYOUT)
        for msg in _frames(*other, _array(other_id, 0.4, loop_part + [1.0] * 12)):
            monitor._handle(msg)  # another controller: its own series, the old ones gone
        snap = monitor.snapshot()
        assert snap.layout == LAYOUT and "k" not in snap.diag and snap.diag["s_psi"] == [1.0]
        assert any("controller: nlesoppftc fault-informed" in e for e in snap.events)
    finally:
        monitor.link.close()


# --- the loop core --------------------------------------------------------------------------------------

class RotorHover:
    """A rotor-output controller that asks each rotor for a quarter of the hover thrust plus ``extra`` N."""

    name, informed, output, layout = "rotor-hover", True, "rotors", DiagnosticsLayout()

    def __init__(self, airframe, extra=(0.0, 0.0, 0.0, 0.0)):
        self.airframe, self.extra = airframe, extra
        self.attitude_target = [0.0, 0.0, 0.0]
        self.told = None

    def reset(self, t, state, reference):
        self.attitude_target[2] = reference[9]

    def step(self, t, state, reference, faults=None):
        self.told = faults
        quarter = self.airframe.hover_thrust / 4.0
        return [quarter + e for e in self.extra]

    def diagnostics(self):
        return {}


def test_the_loop_turns_rotor_thrusts_into_channels_and_tells_only_an_informed_controller(paper_airframe):
    ctl = RotorHover(paper_airframe, (0.1, -0.2, 0.3, 0.05))
    loop = ControlLoop(ctl, make_trajectory("hover"), paper_airframe, load_yardstick())
    loop.state[2] = 1.0
    loop.start(0.0)
    cmd = loop.control(0.001)
    thrusts = [paper_airframe.hover_thrust / 4.0 + e for e in ctl.extra]
    assert cmd == pytest.approx(list(motors_to_channels(paper_airframe, *thrusts)), abs=1e-12)
    assert ctl.told is loop.faults
    ctl.informed = False
    loop.control(0.002)
    assert ctl.told is None
    assert loop.account(0.002, 0.001) and loop.errors[2] == pytest.approx(0.0)  # hover at z = 1 m


# --- the yardstick --------------------------------------------------------------------------------------

@pytest.mark.parametrize("name,config", [("tuned", nlesoppftc.TUNED), ("paper", nlesoppftc.PAPER)])
def test_the_shipped_yardsticks_are_the_funnels_of_the_gain_sets_they_are_named_after(name, config):
    """Documented intent: the yardstick files hold NLESOPPFTC's printed and tuned funnels, now a
    fixed property of the experiment rather than of whichever controller flies."""
    yardstick = load_yardstick(name)
    assert yardstick.init_fill == config.init_fill
    for axis, spec in zip(nlesoppftc.CHANNELS, yardstick.funnels):
        ch = getattr(config, axis)
        assert (spec.rho0, spec.rho_inf, spec.rate, spec.m_factor) == (ch.rho0, ch.rho_inf, ch.rate, ch.m_factor)
    assert yardstick_from_dict(yardstick.to_dict()) == yardstick


@pytest.mark.parametrize("controller", ["nlesoppftc", "smcftc", "indi", "quadftc.control.template:PDController"])
def test_a_scenario_judges_every_controller_by_the_scenarios_funnels(controller):
    """NLESOPPFTC's own prescribed funnels (its PPC) are the tuned yardstick's: a narrower yardstick
    must judge it, and the others, more strictly without changing the flight."""
    narrow = load_yardstick("tuned").to_dict()
    narrow["x"] = {"rho0": 0.02, "rho_inf": 0.01, "rate": 1.0}
    base = {"name": "narrow", "trajectory": "paper", "duration": 2.0}
    wide = fly(scenario_from_dict(base), controller).metrics
    judged = fly(scenario_from_dict({**base, "funnels": narrow}), controller).metrics
    assert judged["itae"] == wide["itae"]  # the same flight ...
    assert judged["funnel_inside_fraction"]["x"] < wide["funnel_inside_fraction"]["x"]  # ... judged more strictly
    assert judged["funnel_inside_fraction"]["y"] == wide["funnel_inside_fraction"]["y"]


@pytest.mark.parametrize("funnels,message", [
    ("narrow", "unknown funnel yardstick 'narrow'"),
    ({"x": {"rho0": 1.0, "rho_inf": 0.1, "rate": 1.0}}, "field 'y' must be a table"),
    ({**{a: {"rho0": 1.0, "rho_inf": 0.1, "rate": 1.0} for a in AXES}, "init_fill": 1.5}, "init_fill"),
    ({**{a: {"rho0": 1.0, "rho_inf": 0.1, "rate": -1.0} for a in AXES}}, "rate: expected a positive number"),
    ({**{a: {"rho0": 10**400, "rho_inf": 0.1, "rate": 1.0} for a in AXES}}, "rho0: expected a positive number"),
    (3, "must be a yardstick name"),
])
def test_a_bad_yardstick_is_refused_naming_the_field(funnels, message):
    with pytest.raises(ScenarioError, match=message):
        scenario_from_dict({"name": "s", "funnels": funnels})


def test_yardstick_errors_name_the_file(tmp_path):
    path = tmp_path / "f.toml"
    path.write_text("x = 1\n")
    with pytest.raises(YardstickError, match=f"{path}: field 'x' must be a table"):
        load_yardstick(path)


def test_the_case_scenarios_use_the_tuned_yardstick():
    assert load_scenario("case3").funnels == load_yardstick("tuned")
    assert not math.isnan(load_scenario("case1").funnels.funnels[0].rho0)
