"""Airframe files: shipped ones load, bad ones are refused with the field named."""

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
