"""quadftc.common.waveform: values of each kind, windows, sums, spec round trips and error messages."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadftc.common.waveform import (
    INF,
    Constant,
    Ramp,
    Sine,
    Step,
    Sum,
    Window,
    WaveformError,
    parse_waveform,
)

# --- values --------------------------------------------------------------------------------------


def test_bare_number_and_constant_table_are_constants():
    for spec in (0.5, {"constant": 0.5}):
        w = parse_waveform(spec)
        assert w == Constant(0.5)
        assert [w(t) for t in (-1e9, 0.0, 3.0, 1e9)] == [0.5] * 4
    assert parse_waveform(3) == Constant(3.0)
    assert isinstance(parse_waveform(3)(0.0), float)


def test_step_is_zero_before_at_and_value_from_at_on():
    w = parse_waveform({"step": {"at": 8, "value": 4}})
    assert w(7.999) == 0.0
    assert w(8.0) == 4.0
    assert w(100.0) == 4.0


def test_ramp_rises_with_slope_from_start_and_holds_at_stop():
    w = parse_waveform({"ramp": {"start": 8, "slope": 0.1, "stop": 12}})
    assert w(0.0) == 0.0
    assert w(8.0) == 0.0
    assert w(10.0) == pytest.approx(0.2)
    assert w(12.0) == pytest.approx(0.4)
    assert w(50.0) == pytest.approx(0.4)
    unbounded = parse_waveform({"ramp": {"start": 1, "slope": -2}})
    assert unbounded(1001.0) == pytest.approx(-2000.0)


def test_sine_uses_global_time_omega_and_phase():
    w = parse_waveform({"sine": {"offset": 1.0, "amplitude": 2.0, "omega": 3.0, "phase": 0.5}})
    for t in (0.0, 0.7, 8.0, 13.25):
        assert w(t) == pytest.approx(1.0 + 2.0 * math.sin(3.0 * t + 0.5))


def test_sine_defaults():
    w = parse_waveform({"sine": {"amplitude": 1.0}})
    assert w == Sine(0.0, 1.0, 1.0, 0.0)
    assert w(math.pi / 2) == pytest.approx(1.0)


def test_window_bounds_are_start_inclusive_stop_exclusive():
    w = parse_waveform({"window": {"start": 2, "stop": 5, "of": 7}})
    assert w(1.999) == 0.0
    assert w(2.0) == 7.0
    assert w(4.999) == 7.0
    assert w(5.0) == 0.0
    assert parse_waveform({"window": {"of": 7}}) == Window(Constant(7.0), -INF, INF)
    assert parse_waveform({"window": {"stop": 1, "of": 7}})(-1e12) == 7.0


def test_sum_adds_terms():
    w = parse_waveform({"sum": [1.5, {"step": {"at": 2, "value": 3}}, {"sine": {"amplitude": 1}}]})
    assert isinstance(w, Sum) and len(w.terms) == 3
    assert w(1.0) == pytest.approx(1.5 + math.sin(1.0))
    assert w(2.0) == pytest.approx(4.5 + math.sin(2.0))


def test_paper_case3_tau_z():
    """Case 3: tau_z = 0.5 + 0.2 sin t from t = 8 s (0 before)."""
    w = parse_waveform({"window": {"start": 8, "of": {"sine": {"offset": 0.5, "amplitude": 0.2, "omega": 1}}}})
    assert w(0.0) == 0.0
    assert w(7.9) == 0.0
    for t in (8.0, 9.3, 20.0):
        assert w(t) == pytest.approx(0.5 + 0.2 * math.sin(t))


def test_waveform_object_passes_through():
    w = Step(1.0, 2.0)
    assert parse_waveform(w) is w


# --- round trips ---------------------------------------------------------------------------------

EXAMPLES = [
    0.25,
    {"constant": -3.0},
    {"step": {"at": 8, "value": 4}},
    {"ramp": {"start": 8, "slope": 0.1}},
    {"ramp": {"start": 8, "slope": 0.1, "stop": 12}},
    {"sine": {"offset": 0.5, "amplitude": 0.2, "omega": 1.0, "phase": 0.3}},
    {"sum": [1, {"sine": {"amplitude": 2, "omega": 0.5}}]},
    {"window": {"start": 8, "of": {"sine": {"offset": 0.64, "amplitude": 0.2}}}},
    {"window": {"start": 1, "stop": 2, "of": {"sum": [{"step": {"at": 1.5, "value": 1}}, 2]}}},
]


@pytest.mark.parametrize("spec", EXAMPLES)
def test_parse_to_spec_parse_round_trip(spec):
    w = parse_waveform(spec)
    again = parse_waveform(w.to_spec())
    assert again == w
    assert again.to_spec() == w.to_spec()


_finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
_leaf = st.one_of(
    _finite,
    st.builds(lambda v: {"constant": v}, _finite),
    st.builds(lambda a, v: {"step": {"at": a, "value": v}}, _finite, _finite),
    st.builds(lambda s, k, d: {"ramp": {"start": s, "slope": k, "stop": s + abs(d)}}, _finite, _finite, _finite),
    st.builds(lambda s, k: {"ramp": {"start": s, "slope": k}}, _finite, _finite),
    st.builds(lambda o, a, w, p: {"sine": {"offset": o, "amplitude": a, "omega": w, "phase": p}},
              _finite, _finite, st.floats(-100, 100), st.floats(-10, 10)),
)
_specs = st.recursive(
    _leaf,
    lambda inner: st.one_of(
        st.builds(lambda terms: {"sum": terms}, st.lists(inner, min_size=1, max_size=3)),
        st.builds(lambda of, s, d: {"window": {"start": s, "stop": s + abs(d) + 1e-3, "of": of}}, inner, _finite, _finite),
        st.builds(lambda of: {"window": {"of": of}}, inner),
    ),
    max_leaves=6,
)


@settings(max_examples=200, deadline=None)
@given(spec=_specs, t=st.floats(min_value=-1e3, max_value=1e3))
def test_round_trip_property(spec, t):
    w = parse_waveform(spec)
    again = parse_waveform(w.to_spec())
    assert again == w
    assert again.to_spec() == w.to_spec()
    a, b = w(t), again(t)
    assert a == b or (math.isnan(a) and math.isnan(b))


# --- errors --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "spec, message",
    [
        ({"cosine": {"amplitude": 1}}, "faults[0].tau: unknown waveform kind 'cosine'"),
        ({"step": {"at": 1}}, "faults[0].tau.step: missing field 'value'"),
        ({"ramp": {"slope": 1}}, "faults[0].tau.ramp: missing field 'start'"),
        ({"sine": {"offset": math.nan}}, "faults[0].tau.sine.offset: expected a finite number, got nan"),
        (math.nan, "faults[0].tau: expected a finite number, got nan"),
        ({"constant": math.nan}, "faults[0].tau.constant: expected a finite number"),
        (True, "faults[0].tau: expected a number or a table"),
        ({"constant": True}, "faults[0].tau.constant: expected a number, got True"),
        ({"step": {"at": False, "value": 1}}, "faults[0].tau.step.at: expected a number, got False"),
        ({"sine": {"amplitude": "0.2"}}, "faults[0].tau.sine.amplitude: expected a number, got '0.2'"),
        ({"sine": {"amplitud": 0.2}}, "faults[0].tau.sine: unknown field(s) ['amplitud']"),
        ({"sum": [1, {"step": {"at": 2, "value": math.nan}}]}, "faults[0].tau.sum[1].step.value: expected a finite number"),
        ({"sum": []}, "faults[0].tau.sum: expected a non-empty list"),
        ({"window": {"start": 8}}, "faults[0].tau.window: missing field 'of'"),
        ({"window": {"of": {"sine": 1}}}, "faults[0].tau.window.of.sine: expected a table of fields"),
        ({"step": {"at": 1, "value": 2}, "sine": {}}, "faults[0].tau: expected a number or a table with exactly one"),
        ("0.5 + 0.2*sin(t)", "faults[0].tau: expected a number or a table"),
        ({}, "faults[0].tau: expected a number or a table"),
    ],
)
def test_bad_specs_name_the_path(spec, message):
    with pytest.raises(WaveformError) as info:
        parse_waveform(spec, "faults[0].tau")
    assert str(info.value).startswith(message), str(info.value)


def test_waveform_error_is_a_value_error():
    with pytest.raises(ValueError):
        parse_waveform({"nope": 1})


def test_huge_integer_is_a_waveform_error():
    with pytest.raises(WaveformError):
        parse_waveform(10**400, "w")


def test_ramp_stop_before_start_is_rejected():
    with pytest.raises(WaveformError):
        parse_waveform({"ramp": {"start": 5, "slope": 1, "stop": 2}}, "w")


def test_ramp_direct_construction_matches_parse():
    assert parse_waveform({"ramp": {"start": 1, "slope": 2}}) == Ramp(1.0, 2.0)
    assert Ramp(1.0, 2.0).to_spec() == {"ramp": {"start": 1.0, "slope": 2.0}}
