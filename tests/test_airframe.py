"""Airframe files: shipped ones load, bad ones are refused with the field named."""

import subprocess
import sys
from pathlib import Path

import pytest

from quadftc.common.airframe import AirframeError, airframe_from_dict, builtin_airframes, load_airframe


def _doc(**limits):
    return {"name": "t", "body": {"mass": 1.0, "gravity": 9.8, "inertia": [1e-2, 1e-2, 2e-2], "arm_length": 0.2},
            "drag": {"translational": [0, 0, 0], "rotational": [0, 0, 0]},
            "rotor": {"thrust_coefficient": 3e-6, "drag_coefficient": 6e-8, "inertia": 1e-8},
            "limits": limits or {"thrust": [0, 20], "torque": [1, 1, 0.5]}}


def test_shipped_airframes_load():
    assert {"paper", "paper-motors"} <= set(builtin_airframes())
    paper = load_airframe("paper")
    assert paper.mass == 1.2 and paper.inertia == (8.64e-3, 8.64e-3, 1.62e-2)
    assert (paper.thrust_min, paper.thrust_max, paper.torque_max) == (0.0, 16.0, (15.0, 15.0, 5.0))


def test_motor_limits_derive_channel_limits():
    af = airframe_from_dict(_doc(motor_thrust_max=5.0))
    assert af.thrust_max == 20.0
    assert af.torque_max == pytest.approx((1.0, 1.0, 2 * 5.0 * 6e-8 / 3e-6))


@pytest.mark.parametrize("mutate,field", [
    (lambda d: d["body"].pop("mass"), "'mass'"),
    (lambda d: d["body"].update(mass=-1), "'mass' must be > 0"),
    (lambda d: d["body"].update(inertia=[1, 2]), "'inertia'"),
    (lambda d: d["rotor"].update(thrust_coefficient="big"), "'thrust_coefficient'"),
    (lambda d: d["limits"].update(thrust=[5, 1]), "'thrust' needs min < max"),
    (lambda d: d["limits"].update(motor_thrust_max=4.0), "either 'motor_thrust_max'"),
    (lambda d: d.pop("drag"), "[drag]"),
    (lambda d: d["body"].update(gravity=float("nan")), "'gravity' must be a finite number"),
])
def test_bad_airframe_names_the_field(mutate, field):
    doc = _doc()
    mutate(doc)
    with pytest.raises(AirframeError) as info:
        airframe_from_dict(doc, "bad.toml")
    assert field in str(info.value) and "bad.toml" in str(info.value)


def test_unknown_and_unreadable_airframes(tmp_path):
    with pytest.raises(AirframeError, match="unknown airframe 'nope'"):
        load_airframe("nope")
    broken = tmp_path / "x.toml"
    broken.write_text("name = ")
    with pytest.raises(AirframeError, match="not valid TOML"):
        load_airframe(broken)


@pytest.mark.parametrize("content,message", [
    (b"mass = 1" + b"0" * 5000 + b"\n", "x.toml: not valid TOML: Exceeds the limit"),  # tomllib's plain ValueError
    (b"a = " + b"[" * 100_000 + b"\n", "x.toml: not valid TOML: maximum recursion depth"),
    (bytes(range(128, 256)), "x.toml: cannot read airframe file: not UTF-8 text"),
])
def test_a_file_no_toml_reader_can_read_is_one_clear_error(tmp_path, content, message):
    broken = tmp_path / "x.toml"
    broken.write_bytes(content)
    with pytest.raises(AirframeError) as info:
        load_airframe(broken)
    assert message in str(info.value)


@pytest.mark.parametrize("mutate,message", [
    # TOML reads integers of any size: math.isfinite(10**400) raises OverflowError, not False
    (lambda d: d["body"].update(mass=10**400), "[body]: field 'mass' must be a finite number of magnitude at most 1e+06"),
    (lambda d: d["drag"].update(translational=[0, -10**400, 0]), "field 'translational[1]' must be a finite number"),
    # beyond float32 (3.4e38): the vehicle could not publish QF_THR_MAX
    (lambda d: d["limits"].update(thrust=[0.0, 1e39]), "[limits]: field 'thrust[1]' must be a finite number of "
     "magnitude at most 1e+06, got 1e+39"),
    (lambda d: d["limits"].update(torque=[1.0, 1.0, 1e7]), "field 'torque[2]' must be a finite number of magnitude"),
    # rounds to 0 as a float32: the ground side would divide by a zero QF_TRQ_ROLL
    (lambda d: d["limits"].update(torque=[1e-40, 1.0, 1.0]), "field 'torque[0]' must be at least 1e-12, got 1e-40"),
    (lambda d: d["body"].update(inertia=[1e-2, 1e-13, 2e-2]), "field 'inertia[1]' must be at least 1e-12"),
    (lambda d: d.update(limits={"motor_thrust_max": 5.0}, rotors=[
        {"position": [0.2, 0.0], "spin": -1}, {"position": [0.0, -0.2], "spin": 1},
        {"position": [-0.2, 0.0], "spin": -1}, {"position": [0.0, 1e-300], "spin": 1}]),
     "'motor_thrust_max' gives torque limits 5e-300, 1, 0.2 N m through the rotor layout; each must be at least 1e-12"),
])
def test_numbers_beyond_the_airframe_bounds_are_refused(mutate, message):
    doc = _doc()
    mutate(doc)
    with pytest.raises(AirframeError) as info:
        airframe_from_dict(doc, "big.toml")
    assert str(info.value).startswith("big.toml: ") and message in str(info.value)


def test_numbers_at_the_bounds_load():
    doc = _doc(thrust=[0, 1e6], torque=[1e-12, 1e6, 1e6])
    doc["body"]["mass"] = 10**6  # an integer, as TOML reads 1000000
    af = airframe_from_dict(doc)
    assert (af.mass, af.thrust_max, af.torque_max) == (1e6, 1e6, (1e-12, 1e6, 1e6))


@pytest.mark.parametrize("line,field", [("mass = 1" + "0" * 400, "'mass'"), ("thrust = [0.0, 1e39]", "'thrust[1]'")])
def test_sim_vehicle_refuses_an_airframe_beyond_the_bounds_in_one_line(tmp_path, line, field):
    """Before the bounds: a traceback at load (OverflowError), or one at the first PARAM_REQUEST_LIST
    (QF_THR_MAX packed as float32)."""
    text = (Path(__file__).parent.parent / "quadftc/data/airframes/paper.toml").read_text()
    key = line.split(" = ")[0]
    lines = [line if row.startswith(f"{key} = ") else row for row in text.splitlines()]
    assert lines != text.splitlines()
    path = tmp_path / "big.toml"
    path.write_text("\n".join(lines))
    result = subprocess.run([sys.executable, "-m", "sim_vehicle", "--airframe", str(path), "--listen",
                             "udpin:127.0.0.1:0", "--idle-timeout", "1"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.startswith(f"sim-vehicle: {path}: [") and field in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
