"""Campaign files: validation, sweep expansion and the compiled fault schedules (no processes)."""

from __future__ import annotations

import random
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest

from quadftc.campaign.model import CampaignError
from quadftc.campaign.spec import campaign_from_dict, load_campaign
from quadftc.common.mavlink import conventions as conv
from quadftc.common.mavlink.codec import mavlink
from quadftc.common.mavlink.conventions import params_for_faults
from quadftc.scenario import load_scenario


def write(tmp_path, text: str, name: str = "c.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def load(tmp_path, text: str):
    return load_campaign(write(tmp_path, text))


# --- the shipped campaigns ------------------------------------------------------------------------------------

def test_paper_campaign_flies_the_shipped_scenarios_for_both_controllers():
    campaign = load_campaign("paper")
    assert [(r.scenario, r.controller) for r in campaign.runs] == [
        (case, ctl) for case in ("case1", "case2", "case2-noise", "case3") for ctl in ("nlesoppftc", "smcftc")]
    for run in campaign.runs:
        faults = load_scenario(run.scenario).fault_specs
        assert run.schedule == ([{"t": 0.0, "set": params_for_faults(faults)}] if faults else [])
        assert (run.group, run.config, run.informed, run.duration, run.trajectory) == (run.scenario, "tuned", True,
                                                                                        20.0, "paper")


def test_thrust_sweep_expands_in_order_with_the_last_axis_fastest():
    campaign = load_campaign("thrust-loe-onset")
    assert len(campaign.runs) == 54 and campaign.sweeps[0].runs == tuple(r.name for r in campaign.runs)
    taus = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4)
    expected = [(c, tau, start) for c in ("nlesoppftc", "smcftc") for tau in taus for start in (4.0, 8.0, 12.0)]
    got = []
    for i, run in enumerate(campaign.runs):
        assert run.name == f"thrust-loe-onset-{i:03d}"
        params = run.schedule[0]["set"]
        got.append((run.controller, params["SIM_CF1_TAU"], params["SIM_CF1_START"]))
        assert run.sweep["values"] == dict(zip(("controller", "faults[0].tau", "faults[0].start"), got[-1]))
    assert got == expected


def test_the_campaigns_folder_holds_the_shipped_files():
    root = Path(__file__).parent.parent
    shipped = sorted(p.name for p in (root / "quadftc" / "data" / "campaigns").glob("*.toml"))
    assert shipped == ["paper.toml", "thrust-loe-onset.toml"]
    for name in shipped:
        assert (root / "campaigns" / name).resolve() == (root / "quadftc" / "data" / "campaigns" / name).resolve()


# --- sweeps ---------------------------------------------------------------------------------------------------

SWEEP = """
    name = "s"
    [[sweeps]]
    name = "g"
    combine = "{combine}"
    template = {{trajectory = "hover", duration = 5.0}}
    [sweeps.axes]
    "gains.z.k1" = {{uniform = [1.0, 3.0], num = 3, seed = {seed}}}
    "duration" = {{range = [1.0, 2.0], num = 3}}
    "seed" = {{range = [1, 5], step = 2}}
"""


def test_sweep_axes_expand_as_specified(tmp_path):
    campaign = load(tmp_path, SWEEP.format(combine="product", seed=7))
    rng = random.Random(7)
    draws = [rng.uniform(1.0, 3.0) for _ in range(3)]
    expected = [(k1, d, s) for k1 in draws for d in (1.0, 1.5, 2.0) for s in (1, 3, 5)]
    assert [(r.gains["z"]["k1"], r.duration, r.seed) for r in campaign.runs] == expected
    assert all(1.0 <= k1 <= 3.0 for k1 in draws) and len(set(draws)) == 3
    assert [r.name for r in campaign.runs[:2]] == ["g-000", "g-001"] and campaign.runs[0].group == "g"
    assert load(tmp_path, SWEEP.format(combine="product", seed=7)) == campaign  # deterministic
    other = load(tmp_path, SWEEP.format(combine="product", seed=8))
    assert [r.gains for r in other.runs] != [r.gains for r in campaign.runs]

    zipped = load(tmp_path, SWEEP.format(combine="zip", seed=7))
    assert [(r.gains["z"]["k1"], r.duration, r.seed) for r in zipped.runs] == list(zip(draws, (1.0, 1.5, 2.0), (1, 3, 5)))


def test_a_sweep_can_change_the_scenario_and_its_faults(tmp_path):
    campaign = load(tmp_path, """
        name = "s"
        [[sweeps]]
        name = "sc"
        template = {scenario = "case2"}
        axes = {scenario = ["case2", "case3"], "faults[0].bias" = [0.0, 1.0]}
    """)
    assert [(r.scenario, r.schedule[0]["set"]["SIM_CF1_BIAS"]) for r in campaign.runs] == [
        ("case2", 0.0), ("case2", 1.0), ("case3", 0.0), ("case3", 1.0)]
    assert campaign.runs[3].schedule[0]["set"]["SIM_CF1_TAU_A"] == 0.2  # the rest of case 3's thrust fault


# --- events -----------------------------------------------------------------------------------------------------

def test_events_compile_to_parameter_sets_and_commands_at_their_times(tmp_path):
    (run,) = load(tmp_path, """
        name = "e"
        [[runs]]
        name = "r"
        duration = 10.0
        faults = [{kind = "sensor", signal = "z", type = "drift", value = 0.02}]
        [[runs.events]]
        t = 2.0
        set = [{kind = "channel", channel = "pitch", tau = 0.3, bias = 0.01},
               {kind = "sensor", signal = "psi", type = "bias", value = 0.1}]
        [[runs.events]]
        t = 4.0
        inject = {unit = "system_motor", type = "OFF", instance = 2}
        [[runs.events]]
        t = 6.0
        clear = ["channel:pitch", "sensor:z"]
        [[runs.events]]
        t = 6.0
        params = {SIM_ENGINE_FAIL = 1, SIM_ENGINE_MUL = 0.5}
    """).runs
    assert [e["t"] for e in run.schedule] == [0.0, 2.0, 4.0, 6.0, 6.0]
    first, pitch, inject, clear, engine = run.schedule
    assert first["set"] == {"SIM_S_Z_DRIFT": -0.02, "SIM_S_Z_START": 0.0, "SIM_S_Z_STOP": 0.0}  # NED: z down
    assert pitch["set"]["SIM_CF3_START"] == 2.0 and pitch["set"]["SIM_S_YAW_START"] == 2.0  # start = event time
    assert pitch["set"]["SIM_CF3_BIAS"] == -0.01 and pitch["set"]["SIM_S_YAW_BIAS"] == -0.1  # FRD / NED signs
    assert inject == {"t": 4.0, "inject": {"unit": mavlink.FAILURE_UNIT_SYSTEM_MOTOR,
                                           "type": mavlink.FAILURE_TYPE_OFF, "instance": 2}}
    assert clear["set"] == {n: conv.PARAM_BY_NAME[n].default for g in ("CF3", "S_Z") for n in conv.GROUPS[g]}
    assert engine["set"] == {"SIM_ENGINE_FAIL": 1.0, "SIM_ENGINE_MUL": 0.5}


def test_sensor_faults_in_an_order_the_vehicle_flies_are_accepted(tmp_path):
    """Bias before scale is the vehicle's order; freeze before a constant bias holds what the bias gives either
    way; an event may set a fault again (it keeps its place) or, after a clear, a new set in the vehicle's order."""
    def sensor(signal, kind, value=None, **window):
        return {"kind": "sensor", "signal": signal, "type": kind, **({} if value is None else {"value": value}), **window}
    campaign = campaign_from_dict({"name": "o", "runs": [{
        "name": "r", "duration": 10.0,
        "faults": [sensor("z", "bias", 1.0), sensor("z", "scale", 2.0), sensor("x", "freeze"), sensor("x", "bias", 0.5),
                   sensor("x", "dropout", 0.1)],
        "events": [{"t": 1.0, "set": [sensor("z", "bias", 3.0, start=0.0)]},
                   {"t": 2.0, "clear": ["sensor:x"]},
                   {"t": 2.0, "set": [sensor("x", "drift", 0.01), sensor("x", "freeze")]}]}]}, "o.toml")
    first, bias, _, drift = campaign.runs[0].schedule
    assert (first["set"]["SIM_S_Z_BIAS"], first["set"]["SIM_S_Z_SCALE"], first["set"]["SIM_S_X_FRZ"]) == (-1.0, 2.0, 1.0)
    assert bias["set"]["SIM_S_Z_BIAS"] == -3.0 and drift["set"]["SIM_S_X_DRIFT"] == 0.01


# --- invalid files -------------------------------------------------------------------------------------------------

RUN = """
    name = "bad"
    [[runs]]
    name = "r"
    duration = 10.0
"""


@pytest.mark.parametrize("text,message", [
    ('name = "x"\nsweeeps = []', "sweeeps: unknown field"),
    ('name = "x"', "nothing to fly"),
    (RUN + 'controller = "pid"', "runs[0].controller: unknown controller 'pid'; known: nlesoppftc, smcftc, indi (or "
     "package.module:Class)"),
    (RUN + 'controller = "nosuchpackage.control:PID"', "runs[0].controller: controller 'nosuchpackage.control:PID': "
     "cannot import nosuchpackage.control"),
    (RUN + 'config = "fast"', "runs[0].config: unknown 'fast'; expected one of tuned, paper"),
    (RUN + 'funnels = "narrow"', "runs[0].funnels: unknown funnel yardstick 'narrow'; shipped: paper, tuned"),
    (RUN + 'funnels = {x = {rho0 = 1.0}}', "runs[0].funnels: funnels: field 'x' needs rho0, rho_inf and rate"),
    (RUN + 'informed = "yes"', "runs[0].informed: expected true or false"),
    ('name = "x"\n[[runs]]\nname = "r"\nduration = -1', "runs[0].duration: must be from 0.01 to 86400 s, got -1"),
    # a flight of no step at all, and one no wall-clock timeout can be set for (5 s per s: inf)
    ('name = "x"\n[[runs]]\nname = "r"\nduration = 1e-300', "runs[0].duration: must be from 0.01 to 86400 s"),
    ('name = "x"\n[[runs]]\nname = "r"\nduration = 1e308', "runs[0].duration: must be from 0.01 to 86400 s"),
    ('name = "x"\n[[runs]]\nname = "r"\nduration = nan', "runs[0].duration: expected a finite number, got nan"),
    # TOML reads integers of any size; math.isfinite(10**400) raises OverflowError (checks.number, registry._number)
    ('name = "x"\n[[runs]]\nname = "r"\nduration = 1' + "0" * 400, "runs[0].duration: expected a finite number, got 1000"),
    (RUN + 'events = [{t = 1' + "0" * 400 + ', clear = "all"}]', "runs[0].events[0].t: expected a finite number, got 1000"),
    (RUN + "gains = {z = {k1 = -1" + "0" * 400 + "}}", "runs[0].gains.z.k1: expected a finite number, got -1000"),
    ('name = "x"\n[[runs]]\nname = "r"\ntarget = "px4"\nduration = 1e308', "runs[0].duration: must be from 0.01"),
    # a plug-in whose class cannot be built as a controller (here not even a class): one line, not a TypeError
    (RUN + 'controller = "os:system"', "runs[0].controller: os:system could not be built (TypeError: "),
    (RUN + 'trajectory = {name = "circle"}', "runs[0].trajectory: unknown {'name': 'circle'}"),
    (RUN + "gains = {z = {k9 = 1.0}}", "runs[0].gains.z.k9: unknown field"),
    (RUN + 'airframe = "heavy"', "runs[0].airframe: unknown airframe 'heavy'"),
    (RUN + 'scenario = "case9"', "runs[0].scenario: unknown scenario 'case9'"),
    (RUN + 'faults = [{kind = "channel", channel = "thrst"}]', "runs[0].faults[0].channel: unknown channel 'thrst'"),
    (RUN + 'faults = [{kind = "channel", channel = "thrust", tau = {step = {at = 1, value = 0.5}}}]',
     "runs[0].faults[0].tau: {'step': {'at': 1.0, 'value': 0.5}} has no parameter form"),
    (RUN + 'faults = [{kind = "disturbance", axis = "z", value = 1.0}, {kind = "disturbance", axis = "z", value = 2.0}]',
     "runs[0].faults[1]: sets SIM_D_Z, which faults[0] set: the parameters hold one fault per channel"),
    # in process the two add up (2 m/s^2); the parameters would hold one
    (RUN + 'faults = [{kind = "disturbance", axis = "z", value = 1.0}, {kind = "disturbance", axis = "z", value = 1.0}]',
     "runs[0].faults[1]: sets SIM_D_Z, which faults[0] set"),
    # in process 2 y + 1 (list order); the vehicle applies bias before scale: 2 (y + 1)
    (RUN + 'faults = [{kind = "sensor", signal = "z", type = "scale", value = 2.0},'
           ' {kind = "sensor", signal = "z", type = "bias", value = 1.0}]',
     "runs[0].faults[1]: on signal z, scale (faults[0]) then bias is not what the vehicle flies: it applies the sensor "
     "faults of a signal in the order bias, drift, scale, noise, freeze, dropout, and bias then scale gives a different "
     "reading (docs/faults.md, Stages and their order); list bias before scale"),
    (RUN + 'events = [{t = 1.0, set = [{kind = "sensor", signal = "phi", type = "scale", value = 2.0}]},'
           ' {t = 2.0, set = [{kind = "sensor", signal = "phi", type = "bias", value = 0.1, start = 1.0}]}]',
     "runs[0].events[1].set[0]: on signal phi, scale (set earlier) then bias is not what the vehicle flies"),
    (RUN + 'faults = [{kind = "sensor", signal = "r", type = "freeze", start = 1.0}]\n'
           'events = [{t = 2.0, set = [{kind = "sensor", signal = "r", type = "noise", value = 0.1, start = 1.0},'
           ' {kind = "sensor", signal = "r", type = "freeze", start = 1.0}]}]',  # set again, the freeze keeps its place
     "runs[0].events[0].set[0]: on signal r, freeze (set earlier) then noise is not what the vehicle flies: it applies "
     "the sensor faults of a signal in the order bias, drift, scale, noise, freeze, dropout, and noise then freeze gives "
     "a different reading (docs/faults.md, Stages and their order); clear the signal (clear = [\"sensor:r\"]), then "
     "set its faults in one event, noise before freeze"),
    (RUN + 'events = [{t = 12.0, clear = "all"}]', "runs[0].events[0].t: 12 s is not within the flight (0 to 10 s)"),
    (RUN + 'events = [{t = 5.0, clear = "all"}, {t = 4.0, clear = "all"}]',
     "runs[0].events[1].t: 4 s is before the previous event (5 s)"),
    (RUN + 'events = [{t = 5.0}]', "runs[0].events[0]: expected a time t and one of set, clear, params, inject"),
    (RUN + 'events = [{t = 5.0, clear = ["motor:7"]}]', "runs[0].events[0].clear[0]: unknown fault 'motor:7'"),
    (RUN + 'events = [{t = 5.0, params = {QF_THR_MAX = 99}}]',
     "runs[0].events[0].params: the vehicle would refuse QF_THR_MAX = 99: QF_THR_MAX is read-only"),
    (RUN + 'events = [{t = 5.0, params = {SIM_CF9_EN = 1}}]', "runs[0].events[0].params.SIM_CF9_EN: unknown parameter"),
    (RUN + 'events = [{t = 5.0, inject = {unit = "SYSTEM_MOTOR", type = "GARBAGE"}}]',
     "runs[0].events[0].inject.type: not supported for this unit; supported: OK, OFF, STUCK, WRONG"),
    (RUN + 'events = [{t = 5.0, inject = {unit = "SYSTEM_BATTERY", type = "OFF"}}]',
     "runs[0].events[0].inject.unit: sim-vehicle does not support this unit"),
    (RUN + 'events = [{t = 2.0, set = [{kind = "sensor", signal = "phi", type = "noise", value = 0.1}]},'
           ' {t = 3.0, set = [{kind = "sensor", signal = "phi", type = "bias", value = 0.1, start = 5.0}]}]',
     "runs[0].events[1].set: would move the window (SIM_S_ROLL_START, SIM_S_ROLL_STOP) of SIM_S_ROLL_NOISE"),
    (RUN + 'events = [{t = 5.0, set = [{kind = "motor", motor = 1, type = "loe", value = 0.5, stop = 4.0}]}]',
     "runs[0].events[0].set[0].stop: must be later than start (5.0), got 4.0"),
    (RUN + '[[runs]]\nname = "r"', "run name 'r' is used twice (runs[0] and runs[1])"),
    ('name = "x"\n[[runs]]\ncontroller = "smcftc"', "runs[0].name: missing"),
    ('name = "x"\n[[sweeps]]\nname = "s"\naxes = {"faults[3].tau" = [0.1]}',
     "sweeps[0] run 's-000' (faults[3].tau = 0.1): axes.'faults[3].tau': the run has no faults[3]"),
    ('name = "x"\n[[sweeps]]\nname = "s"\naxes = {tau = [0.1]}', "sweeps[0].axes.'tau': 'tau' is not a run field"),
    ('name = "x"\n[[sweeps]]\nname = "s"\naxes = {duration = {uniform = [1, 2], num = 3}}',
     "sweeps[0].axes.'duration'.seed: random samples need a seed"),
    ('name = "x"\n[[sweeps]]\nname = "s"\ncombine = "zip"\naxes = {duration = [1, 2], seed = [1, 2, 3]}',
     "sweeps[0].combine: zip needs axes of one length"),
    ('name = "x"\n[[sweeps]]\nname = "s"\naxes = {duration = [1.0, "long"]}',
     "sweeps[0] run 's-001' (duration = 'long'): duration: expected a finite number, got 'long'"),
    ('name = "x"\n[[sweeps]]\nname = "s"\nmetrics = ["itae.w"]\naxes = {duration = [1.0]}',
     "sweeps[0].metrics[0]: unknown 'itae.w'"),
    ('name = "x"\n[runs', "not valid TOML"),
])
def test_an_invalid_file_is_refused_naming_the_file_and_the_field(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(CampaignError) as info:
        load_campaign(path)
    assert str(info.value).startswith(f"{path}: ")
    assert message in str(info.value)


def test_the_command_line_refuses_an_invalid_file_in_one_line(tmp_path):
    path = write(tmp_path, RUN + 'controller = "pid"')
    result = subprocess.run([sys.executable, "-m", "quadftc.campaign", "run", str(path), "--out", str(tmp_path / "o")],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.strip() == (f"quadftc campaign: {path}: runs[0].controller: unknown controller 'pid'; "
                                     "known: nlesoppftc, smcftc, indi (or package.module:Class)")
    assert not (tmp_path / "o").exists()  # nothing started


def test_the_full_example_of_the_documentation_is_valid():
    text = (Path(__file__).parent.parent / "docs" / "campaigns.md").read_text()
    example = text.split("## A full example", 1)[1].split("```toml\n", 1)[1].split("```", 1)[0]
    campaign = campaign_from_dict(tomllib.loads(example), "docs/campaigns.md")
    assert len(campaign.runs) == 2 + 12 + 8
    blind = campaign.runs[1]
    assert (blind.trajectory, blind.informed, blind.gains["z"]) == ("figure8", False, {"k1": 3.5})
    assert [e["t"] for e in blind.schedule] == [0.0, 6.0, 9.0, 12.0, 15.0]
    assert campaign.runs[0].trajectory == "paper"  # its scenario's, over [defaults]
