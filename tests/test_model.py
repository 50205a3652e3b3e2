"""One model of the vehicle (quadftc.common.model), used by the vehicle and by the controllers'
model terms, and the model errors of a model-mismatch study."""

from __future__ import annotations

import json

import pytest

from quadftc.cli import main
from quadftc.common.model import RigidBody, model_error_text, parse_model_error, perturbed
from quadftc.campaign.model import CampaignError
from quadftc.campaign.spec import campaign_from_dict
from quadftc.control.registry import build_controller
from quadftc.flight import fly
from quadftc.scenario import load_scenario
from sim_vehicle.vehicle import Vehicle


def test_the_cascade_observes_with_the_vehicle_model_of_its_own_airframe(paper_airframe):
    """Without faults or disturbances the acceleration the observers are told (the controller's
    model, from its last command) is the vehicle's own, to rounding: one model on both sides."""
    scenario = load_scenario("case1")
    vehicle = Vehicle(paper_airframe, initial_state=scenario.initial_state)
    ctl = build_controller("nlesoppftc", paper_airframe)
    y, ref = [0.0] * 12, [0.0] * 12
    trajectory = scenario.trajectory()
    vehicle.measure(y)
    trajectory.sample(0.0, ref)
    ctl.reset(0.0, y, ref)
    for _ in range(300):
        vehicle.measure(y)
        trajectory.sample(vehicle.t, ref)
        vehicle.set_command(*ctl.step(vehicle.t, y, ref))
        vehicle.step()
    vehicle.measure(y)
    truth = vehicle.body.derivative(y, *vehicle.applied, vehicle.varpi, vehicle.disturbance)
    ctl.step(vehicle.t, y, ref)  # the observers now see the command of the step just flown, at this state
    assert isinstance(ctl.model, RigidBody)
    assert ctl._known == pytest.approx([truth[3], truth[4], truth[5], truth[9], truth[10], truth[11]], rel=1e-9, abs=1e-9)


def test_a_model_error_scales_the_controllers_airframe_only(paper_airframe):
    model = perturbed(paper_airframe, mass=1.2, inertia=0.8, drag=2.0)
    assert model.mass == pytest.approx(1.44) and model.inertia == pytest.approx([i * 0.8 for i in paper_airframe.inertia])
    assert model.rotor_inertia == pytest.approx(paper_airframe.rotor_inertia * 0.8)
    assert model.drag_translational == pytest.approx([k * 2.0 for k in paper_airframe.drag_translational])
    assert model.drag_rotational == pytest.approx([k * 2.0 for k in paper_airframe.drag_rotational])
    assert (model.thrust_max, model.torque_max, model.arm_length) == (paper_airframe.thrust_max, paper_airframe.torque_max,
                                                                     paper_airframe.arm_length)
    assert perturbed(paper_airframe) is paper_airframe
    assert parse_model_error("mass=1.2, drag=2") == {"mass": 1.2, "drag": 2.0}
    assert parse_model_error(model_error_text({"mass": 1.1, "inertia": 0.9})) == {"mass": 1.1, "inertia": 0.9}
    for bad, message in (("mass", "expected NAME=FACTOR"), ("weight=2", "expected NAME=FACTOR"),
                         ("mass=heavy", "is not a number"), ("drag=0", "positive factor")):
        with pytest.raises(ValueError, match=message):
            parse_model_error(bad)


def _late_z_error(result) -> float:
    """Largest |e_z| (m) over the last 2 s of a flight's log."""
    k, end = result.log.columns.index("e_z"), result.log.rows[-1][0]
    return max(abs(row[k]) for row in result.log.rows if row[0] >= end - 2.0)


@pytest.mark.parametrize("mass", [0.8, 1.25])
def test_a_mass_error_is_absorbed_by_the_observer_and_not_without_it(mass):
    """A mass error asks for the wrong thrust; NLESOPPFTC's NLESO takes it as a disturbance and
    z tracks, while the same law without observers keeps a steady altitude error."""
    case1 = load_scenario("case1")
    nominal = fly(case1, "nlesoppftc", duration=10.0)
    wrong = fly(case1, "nlesoppftc", duration=10.0, model_error={"mass": mass})
    blind_to_it = fly(case1, "nlesoppftc", duration=10.0, model_error={"mass": mass}, gains={"observers": False})
    assert wrong.metrics["itae"] != nominal.metrics["itae"] and not wrong.metrics["diverged"]
    assert _late_z_error(nominal) < 1e-3 and _late_z_error(wrong) < 1e-3
    assert _late_z_error(blind_to_it) > 0.1


def test_reproduce_records_the_model_error(tmp_path):
    out = tmp_path / "r.json"
    assert main(["reproduce", "--case", "1", "--controller", "smcftc", "--duration", "1", "--model-error",
                 "inertia=1.5", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["model_error"] == {"inertia": 1.5}
    nominal = fly(load_scenario("case1"), "smcftc", duration=1.0).metrics
    assert doc["controllers"]["smcftc"]["itae"] != nominal["itae"]


def test_a_campaign_run_takes_a_model_error():
    campaign = campaign_from_dict({"name": "m", "runs": [{"name": "r", "duration": 1.0, "model_error": {"mass": 1.1}}]})
    assert campaign.runs[0].model_error == {"mass": 1.1} and "model_error" in campaign.runs[0].flight()
    sweep = campaign_from_dict({"name": "m", "sweeps": [{"name": "s", "template": {"duration": 1.0},
                                                         "axes": {"model_error.mass": [0.9, 1.1]}}]})
    assert [r.model_error for r in sweep.runs] == [{"mass": 0.9}, {"mass": 1.1}]
    for bad, message in (({"weight": 2.0}, "model_error.weight: unknown field"),
                         ({"mass": -1.0}, "model_error.mass: expected a positive factor")):
        with pytest.raises(CampaignError, match=message):
            campaign_from_dict({"name": "m", "runs": [{"name": "r", "model_error": bad}]})
