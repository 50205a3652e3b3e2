"""Property-based tests (hypothesis): decoders and loaders never crash on hostile input."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quadftc.common.airframe import AirframeError, airframe_from_dict
from quadftc.common.mavlink.codec import DatagramParser, Encoder, HotFrames, mavlink
from quadftc.node import parse_schedule
from quadftc.scenario import ScenarioError, scenario_from_dict

ATT = mavlink.MAVLink_attitude_message
CMD = mavlink.MAVLink_set_actuator_control_target_message
GOOD = Encoder(1, 1).pack(ATT(7, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
floats32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=400))
def test_the_datagram_parser_survives_any_bytes(data):
    parser = DatagramParser()
    for msg in parser.parse(data):
        assert msg.get_type() != "BAD_DATA"
    assert parser.parse(GOOD)[0].time_boot_ms == 7  # and the next datagram is unaffected


@settings(max_examples=300, deadline=None)
@given(position=st.integers(0, len(GOOD) - 1), bit=st.integers(0, 7), cut=st.integers(1, len(GOOD)))
def test_flipped_and_truncated_frames_are_dropped_or_exact(position, bit, cut):
    flipped = bytearray(GOOD)
    flipped[position] ^= 1 << bit
    for data in (bytes(flipped), GOOD[:cut]):
        parser = DatagramParser()
        out = parser.parse(data)
        # a CRC-16 over the frame: a single flipped bit never yields a different valid message
        assert out == [] or (data == GOOD and out[0].time_boot_ms == 7) or out[0].get_msgbuf() == data
        assert HotFrames.unpack(data, {ATT.id: ATT}) in (None, HotFrames.unpack(GOOD, {ATT.id: ATT})) or data == GOOD


@settings(max_examples=300, deadline=None)
@given(usec=st.integers(0, 2**63), controls=st.lists(floats32, min_size=8, max_size=8))
def test_hand_framing_matches_pymavlink_and_reads_back(usec, controls):
    a, b = Encoder(1, 191), Encoder(1, 191)
    frame = a.pack(CMD(usec, 0, 1, 1, controls))
    assert HotFrames(b).pack(CMD, usec, *controls, 0, 1, 1) == frame
    (msg_id, values), = HotFrames.unpack(frame, {CMD.id: CMD})
    assert msg_id == CMD.id and values[0] == usec and list(values[1:9]) == pytest.approx(controls)


def _airframe():
    return {"name": "t", "body": {"mass": 1.0, "gravity": 9.8, "inertia": [1e-2, 1e-2, 2e-2], "arm_length": 0.2},
            "drag": {"translational": [0, 0, 0], "rotational": [0, 0, 0]},
            "rotor": {"thrust_coefficient": 3e-6, "drag_coefficient": 6e-8, "inertia": 1e-8},
            "limits": {"thrust": [0, 20], "torque": [1, 1, 0.5]}}


junk = st.one_of(st.none(), st.booleans(), st.integers(-10**9, 10**9), st.floats(), st.text(max_size=5),
                 st.lists(st.floats(), max_size=4), st.dictionaries(st.text(max_size=4), st.integers(), max_size=2))


@settings(max_examples=300, deadline=None)
@given(table=st.sampled_from(["body", "drag", "rotor", "limits"]), key=st.text(min_size=1, max_size=20), value=junk)
def test_airframe_loader_refuses_bad_fields_with_a_clear_error(table, key, value):
    doc = _airframe()
    keys = list(doc[table])
    doc[table][keys[hash(key) % len(keys)]] = value
    try:
        af = airframe_from_dict(doc, "fuzz.toml")
    except AirframeError as exc:
        assert str(exc).startswith("fuzz.toml")
    else:
        assert af.mass > 0 and all(math.isfinite(v) and v > 0 for v in af.inertia)


@settings(max_examples=200, deadline=None)
@given(field=st.sampled_from(["name", "duration", "seed", "faults", "trajectory", "initial_state", "airframe"]),
       value=junk)
def test_scenario_loader_refuses_bad_fields_with_a_clear_error(field, value):
    doc = {"name": "s", "duration": 1.0, field: value}
    try:
        scenario = scenario_from_dict(doc, "fuzz.toml")
    except ScenarioError as exc:
        assert "fuzz.toml" in str(exc)
    else:
        assert scenario.duration > 0


@settings(max_examples=200, deadline=None)
@given(events=st.lists(st.dictionaries(st.sampled_from(["t", "set", "inject", "x"]), junk, max_size=3), max_size=3))
def test_schedule_parser_refuses_bad_events_with_a_clear_error(events):
    try:
        parsed = parse_schedule({"events": events})
    except ValueError as exc:
        assert str(exc).startswith("schedule")
    else:
        assert [e["t"] for e in parsed] == sorted(e["t"] for e in parsed)
