"""In-process flights of the paper's cases and the `quadftc reproduce` command."""

import json
import math

import pytest

from quadftc.cli import main
from quadftc.flight import fly
from quadftc.scenario import ScenarioError, load_scenario, scenario_from_dict

CHANNELS = ("x", "y", "z", "phi", "theta", "psi")


def _finite_metrics(m):
    for group in ("itae", "rmse", "energy", "saturation_time", "funnel_inside_fraction"):
        for v in m[group].values():
            assert math.isfinite(v)


def test_case1_stays_inside_its_funnels_after_the_transient():
    result = fly(load_scenario("case1"), "nlesoppftc", "tuned", informed=True)
    assert not result.metrics["diverged"]
    rows = [r for r in result.log.rows if r[0] >= 5.0]
    assert len(rows) > 1000
    for ch in CHANNELS:
        e, rho = result.log.columns.index(f"e_{ch}"), result.log.columns.index(f"rho_{ch}")
        assert all(abs(r[e]) < r[rho] for r in rows), ch
    # and the tracking is tight by the end
    last = rows[-1]
    assert abs(last[result.log.columns.index("e_x")]) < 0.05 and abs(last[result.log.columns.index("e_z")]) < 0.1


@pytest.mark.parametrize("controller", ["nlesoppftc", "smcftc"])
@pytest.mark.parametrize("informed", [True, False])
def test_case3_runs_without_nan(controller, informed):
    m = fly(load_scenario("case3"), controller, "tuned", informed).metrics
    assert m["duration"] == pytest.approx(20.0, abs=2e-3) or m["diverged"]
    assert isinstance(m["diverged"], bool)
    _finite_metrics(m)


def test_divergence_is_reported_not_crashed_on():
    # The paper's literal gains, blind, under case 3's faults: known to lose attitude.
    m = fly(load_scenario("case3"), "nlesoppftc", "paper", informed=False).metrics
    assert m["diverged"] is True
    assert 8.0 <= m["divergence_time"] < 20.0
    assert m["divergence_reason"]
    _finite_metrics(m)


def test_informed_nlesoppftc_rejects_case3_faults():
    base = fly(load_scenario("case1"), "nlesoppftc", "tuned", True).metrics
    faulty = fly(load_scenario("case3"), "nlesoppftc", "tuned", True).metrics
    for ch in CHANNELS:
        assert faulty["itae"][ch] < base["itae"][ch] * 3 + 0.01, ch


def test_reproduce_writes_the_json_form(tmp_path, capsys):
    path = tmp_path / "out.json"
    assert main(["reproduce", "--case", "3", "--duration", "2", "--json", str(path)]) == 0
    doc = json.loads(path.read_text())
    assert doc["case"] == "3"
    assert set(doc["controllers"]) == {"nlesoppftc", "smcftc"}
    for m in doc["controllers"].values():
        assert set(m["itae"]) == set(CHANNELS) and set(m["rmse"]) == set(CHANNELS)
        assert set(m["energy"]) == {"U1", "U2", "U3", "U4"}
        assert set(m["funnel_inside_fraction"]) == set(CHANNELS)
        assert m["diverged"] is False
        assert m["duration"] == pytest.approx(2.0, abs=2e-3)
    captured = capsys.readouterr()
    assert captured.err.splitlines() == ["flying case 3: nlesoppftc, 'tuned', fault-informed ...",  # progress
                                         "flying case 3: smcftc, 'tuned', fault-informed ..."]
    out = captured.out
    assert "itae z" in out and "paper nlesoppftc" in out


def test_bad_scenario_is_refused_with_the_field_named(tmp_path):
    with pytest.raises(ScenarioError, match="duration"):
        scenario_from_dict({"name": "x", "duration": -1})
    with pytest.raises(ScenarioError, match=r"faults\[0\]"):
        scenario_from_dict({"name": "x", "faults": [{"kind": "channel", "channel": "thrst"}]})
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(bad)


def test_reproduce_refuses_noise_outside_case_2(capsys):
    assert main(["reproduce", "--case", "1", "--noise"]) == 2
    assert "case 2 only" in capsys.readouterr().err
