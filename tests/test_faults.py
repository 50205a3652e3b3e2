"""sim_vehicle.faults: each fault's formula, memory, randomness, the combined set, specs and errors."""

from __future__ import annotations

import math
import re
import statistics
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadftc.common.mavlink import conventions as conv
from quadftc.common.waveform import Constant, Sine, Window
from sim_vehicle.faults import (
    AXES,
    CHANNELS,
    SIGNALS,
    ChannelFault,
    Disturbance,
    FaultError,
    FaultSet,
    MotorFault,
    SensorFault,
    parse_fault,
    parse_faults,
)

DOCS = Path(__file__).resolve().parent.parent / "docs" / "faults.md"
TRUTH = [0.1 * (i + 1) for i in range(12)]  # distinct values: x = 0.1 ... r = 1.2


def sensed(fault: SensorFault, t: float, truth=TRUTH) -> tuple[list, bool]:
    y = list(truth)
    ok = fault.apply(t, y)
    return y, ok


# --- channel faults ------------------------------------------------------------------------------


def test_channel_fault_eq3_on_thrust():
    f = ChannelFault("thrust", tau=0.25, bias=1.0, start=8.0)
    u = [10.0, 0.1, 0.2, 0.3]
    f.apply(8.0, u)
    assert u == [8.5, 0.1, 0.2, 0.3]


def test_channel_fault_inactive_outside_window():
    f = ChannelFault("roll", tau=0.5, bias=2.0, start=8.0, stop=9.0)
    for t in (0.0, 7.999, 9.0, 50.0):
        u = [10.0, 1.0, 1.0, 1.0]
        f.apply(t, u)
        assert u == [10.0, 1.0, 1.0, 1.0], t
        assert not f.is_active(t)
    u = [10.0, 1.0, 1.0, 1.0]
    f.apply(8.5, u)
    assert u == [10.0, 2.5, 1.0, 1.0]
    assert f.is_active(8.0) and f.is_active(8.999)


def test_channel_fault_tau_is_clipped_to_0_1():
    u = [4.0, 4.0, 4.0, 4.0]
    ChannelFault("pitch", tau=1.7, bias=0.5).apply(0.0, u)
    ChannelFault("yaw", tau=-0.3, bias=0.5).apply(0.0, u)
    assert u == [4.0, 4.0, 0.5, 4.5]


def test_channel_fault_time_varying_waveforms():
    f = ChannelFault("thrust", tau={"sine": {"offset": 0.5, "amplitude": 0.2}},
                     bias={"step": {"at": 10, "value": 4}}, start=8)
    for t in (8.0, 9.5, 10.0, 17.2):
        u = [12.0, 0.0, 0.0, 0.0]
        f.apply(t, u)
        assert u[0] == pytest.approx(12.0 * (1 - (0.5 + 0.2 * math.sin(t))) + (4.0 if t >= 10 else 0.0))


# --- motor faults --------------------------------------------------------------------------------


def test_motor_loe_scales_thrust():
    thr = [3.0, 3.0, 3.0, 3.0]
    MotorFault(2, "loe", 0.3).apply(0.0, thr)
    assert thr == [3.0, pytest.approx(2.1), 3.0, 3.0]
    MotorFault(3, "loe", 1.5).apply(0.0, thr)
    MotorFault(4, "loe", -1.0).apply(0.0, thr)
    assert thr[2:] == [0.0, 3.0]


def test_motor_off_and_inactive_before_start():
    f = MotorFault(1, "off", start=5)
    thr = [3.0, 3.0, 3.0, 3.0]
    f.apply(4.999, thr)
    assert thr == [3.0] * 4
    f.apply(5.0, thr)
    assert thr == [0.0, 3.0, 3.0, 3.0]


def test_motor_stuck_at_value():
    f = MotorFault(4, "stuck", {"ramp": {"start": 0, "slope": 1}}, start=1)
    thr = [3.0] * 4
    f.apply(2.5, thr)
    assert thr == [3.0, 3.0, 3.0, 2.5]


def test_motor_stuck_at_onset_remembers_until_reset():
    f = MotorFault(3, "stuck", start=2.0)
    thr = [1.0, 1.0, 1.7, 1.0]
    f.apply(1.0, thr)  # inactive: nothing captured
    assert thr[2] == 1.7
    thr[2] = 2.2
    f.apply(2.0, thr)  # first active step captures 2.2
    assert thr[2] == 2.2
    for t, commanded in ((2.001, 5.0), (3.0, 0.0), (9.0, -1.0)):
        thr[2] = commanded
        f.apply(t, thr)
        assert thr[2] == 2.2
    f.reset()
    thr[2] = 0.9
    f.apply(3.0, thr)
    assert thr[2] == 0.9
    thr[2] = 4.0
    f.apply(3.001, thr)
    assert thr[2] == 0.9


# --- sensor faults -------------------------------------------------------------------------------


def test_sensor_bias_and_scale():
    y, ok = sensed(SensorFault("phi", "bias", 0.05), 1.0)
    assert ok and y[6] == pytest.approx(TRUTH[6] + 0.05)
    assert y[:6] == TRUTH[:6] and y[7:] == TRUTH[7:]
    y, ok = sensed(SensorFault("vz", "scale", 0.5), 1.0)
    assert ok and y[5] == pytest.approx(TRUTH[5] * 0.5)


def test_sensor_inactive_outside_window():
    f = SensorFault("x", "bias", 1.0, start=3, stop=4)
    assert sensed(f, 2.9) == (TRUTH, True)
    assert sensed(f, 4.0) == (TRUTH, True)
    assert sensed(f, 3.0)[0][0] == pytest.approx(1.1)


def test_sensor_drift_grows_linearly_from_start():
    f = SensorFault("psi", "drift", 0.1, start=2.0)
    assert sensed(f, 1.0)[0][8] == TRUTH[8]
    offsets = [sensed(f, t)[0][8] - TRUTH[8] for t in (2.0, 3.0, 4.0, 7.0)]
    assert offsets == pytest.approx([0.0, 0.1, 0.2, 0.5])


def test_sensor_freeze_holds_first_active_value_until_reset():
    f = SensorFault("z", "freeze", start=1.0)
    y = list(TRUTH)
    y[2] = 3.0
    assert f.apply(1.0, y) and y[2] == 3.0
    for t, z in ((1.001, 3.5), (2.0, -1.0)):
        y[2] = z
        f.apply(t, y)
        assert y[2] == 3.0
    y[2] = 9.0
    f.apply(0.5, y)  # outside the window: passes through
    assert y[2] == 9.0
    f.reset()
    y[2] = 4.0
    f.apply(2.0, y)
    y[2] = 5.0
    f.apply(2.001, y)
    assert y[2] == 4.0


def noise_samples(f: SensorFault, n: int, t0: float = 0.0) -> list[float]:
    out = []
    for k in range(n):
        y, _ = sensed(f, t0 + k * 1e-3, [0.0] * 12)
        out.append(y[f.index])
    return out


def test_sensor_noise_is_seeded_and_reproducible():
    a = noise_samples(SensorFault("phi", "noise", 0.01, seed=3), 200)
    b = noise_samples(SensorFault("phi", "noise", 0.01, seed=3), 200)
    c = noise_samples(SensorFault("phi", "noise", 0.01, seed=4), 200)
    assert a == b
    assert a != c
    f = SensorFault("phi", "noise", 0.01, seed=3)
    first = noise_samples(f, 50)
    assert noise_samples(f, 50) != first  # the stream moves on
    f.reset()
    assert noise_samples(f, 50) == first  # ... and restarts on reset


def test_sensor_noise_has_requested_std():
    samples = noise_samples(SensorFault("q", "noise", 0.05, seed=11), 20000)
    assert statistics.fmean(samples) == pytest.approx(0.0, abs=0.002)
    assert statistics.pstdev(samples) == pytest.approx(0.05, rel=0.03)


def test_sensor_noise_on_two_signals_with_the_same_seed_is_independent():
    a = noise_samples(SensorFault("phi", "noise", 1.0), 5000)
    b = noise_samples(SensorFault("theta", "noise", 1.0), 5000)
    assert abs(statistics.correlation(a, b)) < 0.05


def test_sensor_noise_zero_std_is_no_noise():
    y, ok = sensed(SensorFault("p", "noise", 0.0), 1.0)
    assert ok and y == TRUTH


def test_sensor_dropout_probability():
    f = SensorFault("x", "dropout", 0.3, seed=5)
    n = 20000
    dropped = sum(not f.apply(k * 1e-3, list(TRUTH)) for k in range(n))
    assert dropped / n == pytest.approx(0.3, abs=0.02)
    always = SensorFault("x", "dropout", start=1.0)
    assert always.value(0.0) == 1.0
    assert all(not always.apply(1.0 + k, list(TRUTH)) for k in range(100))
    assert always.apply(0.5, list(TRUTH))  # before start: kept
    never = SensorFault("x", "dropout", 0.0)
    assert all(never.apply(k, list(TRUTH)) for k in range(100))


def test_sensor_dropout_is_reproducible():
    def pattern(seed):
        f = SensorFault("y", "dropout", 0.5, seed=seed)
        return [f.apply(k * 1e-3, list(TRUTH)) for k in range(300)]

    assert pattern(1) == pattern(1)
    assert pattern(1) != pattern(2)


# --- disturbances --------------------------------------------------------------------------------


def test_disturbance_adds_on_its_axis_and_sums():
    fs = FaultSet([
        Disturbance("z", 5.0, start=8),
        Disturbance("z", {"sine": {"amplitude": 2.0, "omega": 0.5 * math.pi}}, start=8),
        Disturbance("psi", 1.5),
    ])
    d = [9.0] * 6  # stale values must be cleared
    fs.disturbances(7.0, d)
    assert d == [0.0, 0.0, 0.0, 0.0, 0.0, 1.5]
    fs.disturbances(9.0, d)
    assert d == [0.0, 0.0, pytest.approx(5.0 + 2.0 * math.sin(4.5 * math.pi)), 0.0, 0.0, 1.5]


def test_disturbance_window_is_start_inclusive_stop_exclusive():
    f = Disturbance("theta", -0.5, start=1.0, stop=2.0)
    for t, expected in ((0.999, 0.0), (1.0, -0.5), (1.999, -0.5), (2.0, 0.0)):
        d = [0.0] * 6
        f.apply(t, d)
        assert d == [0.0, 0.0, 0.0, 0.0, expected, 0.0], t


# --- the set -------------------------------------------------------------------------------------


def test_two_channel_faults_compose_as_channel_status_reports():
    fs = FaultSet([ChannelFault("thrust", tau=0.2, bias=1.0), ChannelFault("thrust", tau=0.5, bias=-2.0, start=1)])
    tau, bias = [9.0] * 4, [9.0] * 4
    fs.channel_status(2.0, tau, bias)
    assert tau == pytest.approx([0.6, 0.0, 0.0, 0.0])  # 1 - 0.8 * 0.5
    assert bias == pytest.approx([-1.5, 0.0, 0.0, 0.0])  # 1 * 0.5 - 2
    for U in (-3.0, 0.0, 7.5, 16.0):
        u = [U, 0.0, 0.0, 0.0]
        fs.apply_channels(2.0, u)
        assert u[0] == pytest.approx(U * (1 - tau[0]) + bias[0])
    fs.channel_status(0.5, tau, bias)  # second fault not active yet
    assert tau == pytest.approx([0.2, 0.0, 0.0, 0.0]) and bias == pytest.approx([1.0, 0.0, 0.0, 0.0])


_channel_fault = st.builds(
    lambda ch, tau, bias, start, length: ChannelFault(ch, tau, bias, start, start + length),
    st.sampled_from(CHANNELS),
    st.floats(-0.5, 1.5),
    st.floats(-10, 10),
    st.floats(-5, 5),
    st.floats(0.01, 10),
)


@settings(max_examples=200, deadline=None)
@given(faults=st.lists(_channel_fault, max_size=6), U=st.lists(st.floats(-20, 20), min_size=4, max_size=4),
       t=st.floats(-5, 15))
def test_channel_status_equals_composition_property(faults, U, t):
    fs = FaultSet(faults)
    tau, bias = [0.0] * 4, [0.0] * 4
    fs.channel_status(t, tau, bias)
    u = list(U)
    fs.apply_channels(t, u)
    for i in range(4):
        assert 0.0 <= tau[i] <= 1.0
        assert u[i] == pytest.approx(U[i] * (1 - tau[i]) + bias[i], rel=1e-9, abs=1e-9)


def test_fault_set_all_four_stages_at_once():
    fs = FaultSet()
    ch = fs.add(ChannelFault("thrust", tau=0.5, bias=1.0, start=8))
    mo = fs.add(MotorFault(2, "off", start=8))
    se = fs.add(SensorFault("phi", "bias", 0.1, start=8))
    di = fs.add(Disturbance("x", -2.0, start=8))
    assert fs.faults == (ch, mo, se, di)
    assert len(fs) == 4 and list(fs) == [ch, mo, se, di]

    u, thr, out, d = [10.0, 1.0, 2.0, 3.0], [2.0] * 4, [0.0] * 12, [0.0] * 6
    tau, bias = [0.0] * 4, [0.0] * 4

    def step(t):
        u[:] = [10.0, 1.0, 2.0, 3.0]
        thr[:] = [2.0] * 4
        fs.apply_channels(t, u)
        fs.apply_motors(t, thr)
        fs.disturbances(t, d)
        fs.channel_status(t, tau, bias)
        return fs.measure(t, TRUTH, out)

    assert step(7.0)
    assert (u, thr, out, d) == ([10.0, 1.0, 2.0, 3.0], [2.0] * 4, TRUTH, [0.0] * 6)
    assert (tau, bias) == ([0.0] * 4, [0.0] * 4)

    buffer = out
    assert step(8.0)
    assert out is buffer
    assert u == [6.0, 1.0, 2.0, 3.0]
    assert thr == [2.0, 0.0, 2.0, 2.0]
    assert out == TRUTH[:6] + [pytest.approx(TRUTH[6] + 0.1)] + TRUTH[7:]
    assert d == [-2.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert (tau, bias) == ([0.5, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    assert fs.active(7.0) == () and fs.active(8.0) == (ch, mo, se, di)


def test_sensor_faults_apply_in_insertion_order():
    scale_then_bias = FaultSet([SensorFault("x", "scale", 2.0), SensorFault("x", "bias", 1.0)])
    bias_then_scale = FaultSet([SensorFault("x", "bias", 1.0), SensorFault("x", "scale", 2.0)])
    out = [0.0] * 12
    scale_then_bias.measure(0.0, TRUTH, out)
    assert out[0] == pytest.approx(0.1 * 2 + 1)
    bias_then_scale.measure(0.0, TRUTH, out)
    assert out[0] == pytest.approx((0.1 + 1) * 2)


def test_measure_reports_a_drop_but_still_applies_the_others():
    fs = FaultSet([SensorFault("x", "dropout", 1.0), SensorFault("y", "bias", 1.0)])
    out = [0.0] * 12
    assert fs.measure(0.0, TRUTH, out) is False
    assert out[1] == pytest.approx(1.2)
    fs.remove(fs.faults[0])
    assert fs.measure(0.0, TRUTH, out) is True


def test_measure_never_touches_the_truth():
    truth = list(TRUTH)
    FaultSet([SensorFault("x", "bias", 1.0), SensorFault("z", "freeze")]).measure(0.0, truth, [0.0] * 12)
    assert truth == TRUTH


def test_fault_set_reset_resets_every_fault():
    stuck = MotorFault(1, "stuck")
    frozen = SensorFault("x", "freeze")
    fs = FaultSet([stuck, frozen])
    thr, out = [1.0] * 4, [0.0] * 12
    fs.apply_motors(0.0, thr)
    fs.measure(0.0, TRUTH, out)
    fs.reset()
    thr = [2.0] * 4
    fs.apply_motors(1.0, thr)
    fs.measure(1.0, [5.0] * 12, out)
    assert thr[0] == 2.0 and out[0] == 5.0


def test_fault_set_management():
    a, b = Disturbance("x", 1.0), Disturbance("x", 1.0)
    fs = FaultSet([a])
    fs.add(b)  # equal-looking but a different object: fine
    assert fs.faults == (a, b)
    with pytest.raises(ValueError, match="already in the set"):
        fs.add(a)
    fs.remove(a)
    assert fs.faults == (b,) and a not in fs and b in fs
    with pytest.raises(ValueError, match="not in the set"):
        fs.remove(a)
    with pytest.raises(TypeError):
        fs.add("disturbance")  # type: ignore[arg-type]
    fs.clear()
    assert fs.faults == () and len(fs) == 0
    d = [1.0] * 6
    fs.disturbances(0.0, d)
    assert d == [0.0] * 6


def test_empty_set_is_identity():
    fs = FaultSet()
    u, thr, out = [1.0, 2.0, 3.0, 4.0], [1.0, 2.0, 3.0, 4.0], [0.0] * 12
    fs.apply_channels(0.0, u)
    fs.apply_motors(0.0, thr)
    assert fs.measure(0.0, TRUTH, out) and out == TRUTH
    assert u == thr == [1.0, 2.0, 3.0, 4.0]


# --- specs ---------------------------------------------------------------------------------------

SPECS = [
    {"kind": "channel", "channel": "thrust", "tau": 0.25, "bias": 1.0, "start": 8.0},
    {"kind": "channel", "channel": "yaw", "tau": {"sine": {"offset": 0.64, "amplitude": 0.2, "omega": 1.0, "phase": 0.0}}},
    {"kind": "channel", "channel": "pitch", "bias": 2.0, "start": 1.0, "stop": 3.0},
    {"kind": "motor", "motor": 2, "type": "off", "start": 5.0},
    {"kind": "motor", "motor": 1, "type": "loe", "value": 0.4},
    {"kind": "motor", "motor": 3, "type": "stuck"},
    {"kind": "motor", "motor": 4, "type": "stuck", "value": {"step": {"at": 3.0, "value": 1.0}}, "stop": 9.0},
    {"kind": "sensor", "signal": "phi", "type": "noise", "value": 0.01, "seed": 3},
    {"kind": "sensor", "signal": "z", "type": "drift", "value": 0.02, "start": 4.0},
    {"kind": "sensor", "signal": "r", "type": "freeze", "start": 2.0},
    {"kind": "sensor", "signal": "vx", "type": "dropout", "value": 0.1, "seed": 0},
    {"kind": "sensor", "signal": "theta", "type": "scale", "value": 0.9},
    {"kind": "disturbance", "axis": "z", "value": 5.0, "start": 8.0},
]


@pytest.mark.parametrize("spec", SPECS)
def test_spec_round_trip_is_exact(spec):
    fault = parse_fault(spec)
    assert fault.to_spec() == spec
    again = parse_fault(fault.to_spec())
    assert type(again) is type(fault) and again.to_spec() == spec


def test_to_spec_fills_defaults_and_parse_faults_round_trip():
    assert SensorFault("x", "dropout").to_spec() == {"kind": "sensor", "signal": "x", "type": "dropout",
                                                      "value": 1.0, "seed": 0}
    fs = parse_faults(SPECS)
    assert [type(f).stage for f in fs] == [s["kind"] for s in SPECS]
    assert parse_faults(fs.to_spec()).to_spec() == SPECS


def test_parsed_values_are_waveforms():
    f = parse_fault({"kind": "channel", "channel": "roll", "tau": {"window": {"start": 8, "of": {"sine": {"offset": 0.64, "amplitude": 0.2}}}}})
    assert f.tau == Window(Sine(0.64, 0.2), 8.0)
    assert f.bias == Constant(0.0)


def test_toml_form():
    doc = tomllib.loads("""
[[faults]]
kind = "channel"
channel = "thrust"
tau = 0.25
bias = 1
start = 8.0

[[faults]]
kind = "sensor"
signal = "phi"
type = "noise"
value = {sine = {offset = 0.01, amplitude = 0.005, omega = 2}}
seed = 3
""")
    fs = parse_faults(doc["faults"])
    u = [10.0, 0.0, 0.0, 0.0]
    fs.apply_channels(8.0, u)
    assert u[0] == 8.5
    assert fs.faults[1].value(0.0) == pytest.approx(0.01)


def _doc_toml_blocks() -> list[str]:
    return re.findall(r"```toml\n(.*?)```", DOCS.read_text(), re.S)


def test_every_toml_example_in_the_docs_parses():
    blocks = _doc_toml_blocks()
    assert len(blocks) >= 5
    for block in blocks:
        doc = tomllib.loads(block)
        assert parse_faults(doc["faults"]).faults, block


def test_paper_case3_as_documented():
    """docs/faults.md's case 3 block: the paper's faults and disturbances, all from t = 8 s."""
    block = next(b for b in _doc_toml_blocks() if "case 3" in b.lower())
    fs = parse_faults(tomllib.loads(block)["faults"])
    tau, bias, d = [0.0] * 4, [0.0] * 4, [0.0] * 6
    fs.channel_status(7.99, tau, bias)
    fs.disturbances(7.99, d)
    assert tau == [0.0] * 4 and bias == [0.0] * 4 and d == [0.0] * 6
    for t in (8.0, 9.7, 15.3):
        fs.channel_status(t, tau, bias)
        fs.disturbances(t, d)
        s = math.sin(t)
        assert tau == pytest.approx([0.5 + 0.2 * s] + [0.64 + 0.2 * s] * 3)
        # additive attitude faults read as rad/s^2 (eq. 4) and written as torques I_i * u (N m)
        assert bias == pytest.approx([1.2 * 4.0, 8.64e-3 * 0.1 * math.sin(0.1 * math.pi * t), 8.64e-3 * 2.0,
                                      1.62e-2 * 3.0 * math.sin(0.3 * math.pi * t)])
        assert d == pytest.approx([0.0, 0.0, 5.0, 0.5, 2.0 * math.sin(0.5 * math.pi * t), 1.5])


# --- validation ----------------------------------------------------------------------------------


def ok_channel(**kw):
    return {"kind": "channel", "channel": "thrust", "tau": 0.1, **kw}


@pytest.mark.parametrize(
    "specs, message",
    [
        ([ok_channel(), ok_channel(), {"kind": "channel", "channel": "thrst"}],
         "faults[2].channel: unknown channel 'thrst'; expected one of thrust, roll, pitch, yaw"),
        ([{"channel": "thrust"}], "faults[0].kind: missing required field; expected one of channel, motor, sensor, disturbance"),
        ([{"kind": "actuator"}], "faults[0].kind: unknown fault kind 'actuator'; expected one of channel, motor, sensor, disturbance"),
        ([ok_channel(taus=0.1)], "faults[0].taus: unknown field for kind 'channel'; allowed: kind, channel, tau, bias, start, stop"),
        ([ok_channel(type="loe")], "faults[0].type: unknown field for kind 'channel'"),
        ([{"kind": "channel", "tau": 0.1}], "faults[0].channel: missing required field for kind 'channel'"),
        ([ok_channel(start=math.nan)], "faults[0].start: expected a time in s, got nan"),
        ([ok_channel(stop="9")], "faults[0].stop: expected a time in s, got '9'"),
        ([ok_channel(start=True)], "faults[0].start: expected a time in s, got True"),
        ([ok_channel(start=9, stop=9)], "faults[0].stop: must be later than start (9.0), got 9.0"),
        ([ok_channel(tau=math.nan)], "faults[0].tau: expected a finite number, got nan"),
        ([ok_channel(bias={"sine": {"omga": 1}})], "faults[0].bias.sine: unknown field(s) ['omga']"),
        ([ok_channel(bias="0.1*sin(t)")], "faults[0].bias: expected a number or a table"),
        ([{"kind": "motor", "motor": 5, "type": "off"}], "faults[0].motor: expected a motor number 1, 2, 3 or 4, got 5"),
        ([{"kind": "motor", "motor": True, "type": "off"}], "faults[0].motor: expected a motor number 1, 2, 3 or 4, got True"),
        ([{"kind": "motor", "motor": 2.0, "type": "off"}], "faults[0].motor: expected a motor number"),
        ([{"kind": "motor", "motor": 2, "type": "stck"}], "faults[0].type: unknown motor fault type 'stck'; expected one of loe, stuck, off"),
        ([{"kind": "motor", "motor": 2}], "faults[0].type: missing required field for kind 'motor'"),
        ([{"kind": "motor", "motor": 2, "type": "loe"}], "faults[0].value: missing required field"),
        ([{"kind": "motor", "motor": 2, "type": "off", "value": 1}], "faults[0].value: not allowed for type 'off'"),
        ([{"kind": "sensor", "signal": "roll", "type": "bias", "value": 1}],
         "faults[0].signal: unknown signal 'roll'; expected one of x, y, z, vx, vy, vz, phi, theta, psi, p, q, r"),
        ([{"kind": "sensor", "signal": "x", "type": "offset", "value": 1}],
         "faults[0].type: unknown sensor fault type 'offset'; expected one of bias, drift, scale, noise, freeze, dropout"),
        ([{"kind": "sensor", "signal": "x", "type": "noise"}], "faults[0].value: missing required field for type 'noise'"),
        ([{"kind": "sensor", "signal": "x", "type": "freeze", "value": 1}], "faults[0].value: not allowed for type 'freeze'"),
        ([{"kind": "sensor", "signal": "x", "type": "drift", "value": 0.1}], "faults[0].start: type 'drift' needs a finite start"),
        ([{"kind": "sensor", "signal": "x", "type": "bias", "value": 1, "seed": 2}],
         "faults[0].seed: only applies to sensor types noise and dropout"),
        ([{"kind": "sensor", "signal": "x", "type": "noise", "value": 1, "seed": 2.5}], "faults[0].seed: expected an integer, got 2.5"),
        ([{"kind": "sensor", "signal": "x", "type": "noise", "value": 1, "seed": False}], "faults[0].seed: expected an integer, got False"),
        ([{"kind": "disturbance", "axis": "w", "value": 1}],
         "faults[0].axis: unknown axis 'w'; expected one of x, y, z, phi, theta, psi"),
        ([{"kind": "disturbance", "axis": "z"}], "faults[0].value: missing required field for kind 'disturbance'"),
        ([{"kind": "disturbance", "axis": "z", "value": {"constant": math.nan}}], "faults[0].value.constant: expected a finite number, got nan"),
        ([{"kind": "disturbance", "axis": "z", "value": 10**400}], "faults[0].value: "),
        (["channel"], "faults[0]: expected a table describing a fault, got 'channel'"),
    ],
)
def test_validation_errors_name_path_and_field(specs, message):
    with pytest.raises(FaultError) as info:
        parse_faults(specs)
    assert str(info.value).startswith(message), str(info.value)


@pytest.mark.parametrize("specs", [{"kind": "channel"}, "faults", None, 3])
def test_parse_faults_needs_a_list(specs):
    with pytest.raises(FaultError, match=r"^campaign\.faults: expected a list of fault tables"):
        parse_faults(specs, "campaign.faults")


def test_parse_fault_default_path_and_fault_error_is_value_error():
    with pytest.raises(ValueError, match=r"^fault\.axis: unknown axis"):
        parse_fault({"kind": "disturbance", "axis": "up", "value": 1})


def test_constructors_validate_with_class_name_paths():
    with pytest.raises(FaultError, match=r"^ChannelFault\.channel: unknown channel 'U1'"):
        ChannelFault("U1", tau=0.1)
    with pytest.raises(FaultError, match=r"^MotorFault\.motor"):
        MotorFault(0, "off")
    with pytest.raises(FaultError, match=r"^SensorFault\.start: type 'drift'"):
        SensorFault("x", "drift", 0.1)
    with pytest.raises(FaultError, match=r"^Disturbance\.value"):
        Disturbance("z", math.nan)


def test_index_conventions():
    assert [ChannelFault(c).index for c in CHANNELS] == [0, 1, 2, 3]
    assert [MotorFault(m, "off").index for m in (1, 2, 3, 4)] == [0, 1, 2, 3]
    assert [SensorFault(s, "bias", 0).index for s in SIGNALS] == list(range(12))
    assert [Disturbance(a, 0).index for a in AXES] == list(range(6))


# --- as the vehicle's parameters -----------------------------------------------------------------

# one fault of each sensor type on z, and the neutral values the vehicle leaves out; noise and dropout
# seeded as the vehicle seeds z's streams (conventions.group_fault_specs), so both draw the same numbers
SENSOR_Z = [{"kind": "sensor", "signal": "z", "start": 1.0, "type": kind, **extra} for kind, extra in (
    ("bias", {"value": 0.5}), ("bias", {"value": 0.0}), ("drift", {"value": 0.3}), ("scale", {"value": 2.0}),
    ("scale", {"value": 1.0}), ("noise", {"value": 0.1, "seed": 7919 * 3}), ("noise", {"value": 0.0, "seed": 7919 * 3}),
    ("freeze", {}), ("dropout", {"value": 0.5, "seed": 104729 * 3}))]


def _same_readings(a: FaultSet, b: FaultSet) -> bool:
    """Whether ``a`` and ``b`` report the same z (to rounding) and drop the same samples for 3 s at 1 kHz."""
    out_a, out_b = [0.0] * 12, [0.0] * 12
    for k in range(3000):  # the faults act from 1 s
        t = k * 1e-3
        truth = [0.0, 0.0, 1.0 + math.sin(t)] + [0.0] * 9
        if a.measure(t, truth, out_a) != b.measure(t, truth, out_b) or not math.isclose(out_a[2], out_b[2], abs_tol=1e-12):
            return False
    return True


@pytest.mark.parametrize("first,second", [(a, b) for a in SENSOR_Z for b in SENSOR_Z if a["type"] != b["type"]],
                         ids=lambda spec: f"{spec['type']}{spec.get('value', '')}")
def test_sensor_faults_are_sent_as_parameters_only_in_an_order_the_vehicle_flies_the_same(first, second):
    """The oracle is the flight itself: the readings of the list in process against those of the faults the
    vehicle builds from the parameters (in its fixed order). Equal: sent; different: refused."""
    listed = [first, second]
    try:
        params = conv.params_for_faults(listed)
    except conv.NotRepresentable as refused:
        params, message = None, str(refused)
    in_vehicle_order = sorted(listed, key=lambda spec: list(conv.SENSOR_FIELDS).index(spec["type"]))
    values = {**conv.default_values(), **conv.params_for_faults(in_vehicle_order)}
    vehicle = parse_faults(conv.group_fault_specs("S_Z", values))
    if _same_readings(parse_faults(listed), vehicle):
        assert params is not None
    else:
        assert params is None and message.startswith(f"faults[1]: on signal z, {first['type']} (faults[0]) then "
                                                     f"{second['type']} is not what the vehicle flies")
        assert f"list {second['type']} before {first['type']}" in message


def test_the_vehicle_applies_the_sensor_faults_in_the_documented_order():
    values = {**conv.default_values(), "SIM_S_Z_BIAS": 1.0, "SIM_S_Z_DRIFT": 1.0, "SIM_S_Z_SCALE": 2.0,
              "SIM_S_Z_NOISE": 1.0, "SIM_S_Z_FRZ": 1.0, "SIM_S_Z_DROP": 1.0}
    assert [s["type"] for s in conv.group_fault_specs("S_Z", values)] == list(conv.SENSOR_FIELDS)
    assert "bias, drift, scale, noise, freeze, dropout" in DOCS.read_text()


def test_two_faults_the_parameters_would_hold_as_one_are_refused():
    """In process two equal faults both act (two disturbances of 1 add up to 2); the parameters hold one."""
    for spec in ({"kind": "disturbance", "axis": "z", "value": 1.0}, {"kind": "channel", "channel": "roll", "tau": 0.2},
                 {"kind": "motor", "motor": 2, "type": "loe", "value": 0.3},
                 {"kind": "sensor", "signal": "x", "type": "bias", "value": 0.1}):
        conv.params_for_faults([spec])
        with pytest.raises(conv.NotRepresentable, match=r"^faults\[1\]: sets SIM_\w+, which faults\[0\] set"):
            conv.params_for_faults([spec, dict(spec)])
