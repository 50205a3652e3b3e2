"""INDI (quadftc.control.indi) through the contract: closed-loop attitude tracking with faults and
disturbances it is not told of, the adaptation of its control effectiveness, rotor output."""

from __future__ import annotations

import pytest

from quadftc.control.registry import build_controller
from quadftc.flight import fly
from quadftc.scenario import load_scenario, scenario_from_dict

ROLL_LOSS = {"kind": "channel", "channel": "roll", "tau": 0.5}
ROLL_PUSH = [{"kind": "channel", "channel": "roll", "tau": 0.5, "bias": 0.004},
             {"kind": "disturbance", "axis": "phi", "value": 2.0}]


def circle(faults, radius=2.0, omega=1.0, duration=10.0):
    """A circle, by default of 2 m at 1 rad/s (2 m/s^2 towards its centre: 11 degrees of tilt)."""
    return scenario_from_dict({"name": "circle", "trajectory": {"name": "circle", "radius": radius, "omega": omega},
                               "duration": duration, "faults": faults})


def late(result, column, after=5.0):
    """Largest |value| of a log column after ``after`` s."""
    k = result.log.columns.index(column)
    return max(abs(row[k]) for row in result.log.rows if row[0] >= after)


@pytest.mark.parametrize("faults", [[], [ROLL_LOSS], ROLL_PUSH], ids=["healthy", "roll-loss", "roll-loss-bias-d"])
@pytest.mark.parametrize("informed", [True, False], ids=["informed", "blind"])
def test_indi_tracks_its_attitude_target_under_faults_it_is_not_told_of(faults, informed):
    """On the circle, a halved roll effectiveness, a torque
    bias and a 2 rad/s^2 roll disturbance are measured in the filtered angular acceleration and
    cancelled by the increments, told or not."""
    result = fly(circle(faults), "indi", informed=informed)
    assert not result.metrics["diverged"]
    assert late(result, "e_phi") < 1e-3 and late(result, "e_theta") < 1e-3  # rad, against its own target
    assert late(result, "phi_d") > 0.15  # while it does tilt (rad)
    assert late(result, "e_x") < 0.02 and late(result, "e_z") < 0.02  # and the position follows


def test_a_pd_law_keeps_the_error_that_the_increments_remove():
    """The same disturbance leaves the template's PD attitude loop a steady error of about
    d / kp_att = 0.02 rad: what INDI's incremental form removes."""
    pd = fly(circle(ROLL_PUSH), "quadftc.control.template:PDController", informed=False)
    indi = fly(circle(ROLL_PUSH), "indi", informed=False)
    assert late(pd, "e_phi") > 0.01 > 1e-3 > late(indi, "e_phi")


@pytest.mark.parametrize("faults,informed,ratio", [([], False, 1.0), ([ROLL_LOSS], True, 1.0), ([ROLL_LOSS], False, 0.5)])
def test_the_effectiveness_estimate_finds_a_loss_it_is_not_told_of(faults, informed, ratio):
    """Told of the loss, INDI inverts it and its estimate stays nominal; blind, the normalised LMS
    finds the halved roll effectiveness (and nothing on the other axes). On a gentle circle (1 m
    at 0.5 rad/s): faster manoeuvres change the coupling terms, which the estimate then partly
    takes for effectiveness (0.94 instead of 1 on the default circle)."""
    result = fly(circle(faults, radius=1.0, omega=0.5), "indi", informed=informed)
    final = dict(zip(result.log.columns, result.log.rows[-1]))
    assert final["g_phi"] == pytest.approx(ratio, abs=0.05)
    assert final["g_theta"] == pytest.approx(1.0, abs=0.05) and final["g_psi"] == pytest.approx(1.0, abs=0.05)


def test_indi_commands_the_rotors(paper_airframe):
    ctl = build_controller("indi", paper_airframe)
    assert ctl.output == "rotors" and ctl.layout.fields[-3:] == ("g_phi", "g_theta", "g_psi")
    y, ref = [0.0, 0.0, 1.0] + [0.0] * 9, [0.0, 0.0, 1.0] + [0.0] * 9
    ctl.reset(0.0, y, ref)
    thrusts = ctl.step(0.001, y, ref)
    assert list(thrusts) == pytest.approx([paper_airframe.hover_thrust / 4.0] * 4, rel=1e-9)  # hover: equal rotors


def test_indi_flies_the_papers_case_3_blind():
    """The paper's compound faults (tau up to 0.84 on roll and pitch) with no fault status."""
    metrics = fly(load_scenario("case3"), "indi", informed=False).metrics
    assert not metrics["diverged"] and metrics["itae"]["z"] < 12.0 and metrics["itae"]["phi"] < 3.0
