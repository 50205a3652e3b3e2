"""The headline results as regression tests: case 3, both controllers, tuned and paper gains,
informed and blind, against tests/data/golden_case3.json (written by
``quadftc reproduce --case 3 --all --json tests/data/golden_case3.json``), and the numbers of
the docs against that file (docs/tables.py).

Tolerances (their reasons are in docs/reproduction.md, "Regression"):

- ITAE, RMSE and energy: relative 1e-6 (absolute 1e-12 around zero);
- quantities counted in control steps (time on a limit, funnel containment and first exits,
  duration, divergence time): one control step, 1 ms (1 ms / duration for a fraction);
- whether the flight diverged, and why: equal.
"""

from __future__ import annotations

import copy
import importlib.util
import json
import math
from pathlib import Path

import pytest

from quadftc.cli import main
from quadftc.reproduce import ALL_RUNS, run_case, to_json

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = Path(__file__).resolve().parent / "data" / "golden_case3.json"
CONTROL_DT = 1e-3  #: s, one step of the 1 kHz control loop
CONTINUOUS = ("itae", "rmse", "energy")
STEP_COUNTED = ("saturation_time", "funnel_inside_fraction", "funnel_first_exit")


def golden_runs() -> dict[tuple[str, bool], dict]:
    document = json.loads(GOLDEN.read_text())
    assert document["case"] == "3" and document["scenario"] == "case3"
    return {(run["config"], run["informed"]): run for run in document["runs"]}


def differences(got: dict, expected: dict, rel: float = 1e-6, steps: float = 1.0,
                wider: dict[str, float] | None = None) -> list[str]:
    """Where the metrics of one flight ``got`` differ from ``expected`` beyond the tolerances:
    relative ``rel`` on ITAE/RMSE/energy, ``steps`` control steps on step-counted quantities;
    ``wider`` = {"group.key": tolerance} replaces either for one metric."""
    wider = wider or {}
    out = []
    duration = expected["duration"] or 1.0
    for group in CONTINUOUS + STEP_COUNTED:
        if set(got[group]) != set(expected[group]):
            out.append(f"{group}: keys {sorted(got[group])} != {sorted(expected[group])}")
            continue
        for key, want in expected[group].items():
            have = got[group][key]
            if group in CONTINUOUS:
                ok = math.isclose(have, want, rel_tol=wider.get(f"{group}.{key}", rel), abs_tol=1e-12)
            elif have is None or want is None:
                ok = have is want
            else:
                n = wider.get(f"{group}.{key}", steps)
                tol = n * CONTROL_DT / (duration if group == "funnel_inside_fraction" else 1.0)
                ok = abs(have - want) <= tol + 1e-12
            if not ok:
                out.append(f"{group}.{key}: {have!r}, golden {want!r}")
    for key in ("duration", "divergence_time"):
        have, want = got[key], expected[key]
        if (have is None) != (want is None) or (want is not None and abs(have - want) > steps * CONTROL_DT + 1e-9):
            out.append(f"{key}: {have!r}, golden {want!r}")
    for key in ("diverged", "divergence_reason"):
        if got[key] != expected[key]:
            out.append(f"{key}: {got[key]!r}, golden {expected[key]!r}")
    return out


def test_golden_file_holds_every_run_of_reproduce_all():
    runs = golden_runs()
    assert list(runs) == list(ALL_RUNS)
    for run in runs.values():
        assert set(run["controllers"]) == {"nlesoppftc", "smcftc"}


def test_reproduce_all_writes_every_run_and_refuses_a_single_configuration(tmp_path, capsys):
    path = tmp_path / "all.json"
    assert main(["reproduce", "--case", "3", "--all", "--controller", "nlesoppftc", "--duration", "0.5",
                 "--json", str(path)]) == 0
    document = json.loads(path.read_text())
    assert (document["case"], document["scenario"]) == ("3", "case3")
    assert [(r["config"], r["informed"]) for r in document["runs"]] == list(ALL_RUNS)
    assert all(list(r["controllers"]) == ["nlesoppftc"] for r in document["runs"])
    assert capsys.readouterr().out.count("configuration '") == len(ALL_RUNS)
    for conflicting in (["--blind"], ["--config", "paper"]):
        assert main(["reproduce", "--all", *conflicting]) == 2
        assert "--all flies every configuration" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("config,informed", ALL_RUNS, ids=[f"{c}-{'informed' if i else 'blind'}" for c, i in ALL_RUNS])
def test_case3_flights_match_the_golden_file(config, informed):
    expected = golden_runs()[(config, informed)]
    got = to_json("3", run_case("3", config=config, informed=informed), config, informed)
    assert got["controllers"].keys() == expected["controllers"].keys()
    for name, metrics in expected["controllers"].items():
        assert differences(got["controllers"][name], metrics) == [], name


def test_differences_flags_changes_beyond_the_tolerances():
    base = golden_runs()[("tuned", True)]["controllers"]["nlesoppftc"]
    assert differences(copy.deepcopy(base), base) == []
    within = copy.deepcopy(base)
    within["itae"]["phi"] *= 1 + 5e-7
    within["saturation_time"]["U1"] += CONTROL_DT
    assert differences(within, base) == []
    beyond = copy.deepcopy(base)
    beyond["itae"]["phi"] *= 1 + 2e-6
    beyond["saturation_time"]["U1"] += 2 * CONTROL_DT
    beyond["funnel_first_exit"]["x"] = 3.0  # never left, golden: an exit
    beyond["diverged"] = True
    assert [d.split(":")[0] for d in differences(beyond, base)] == [
        "itae.phi", "saturation_time.U1", "funnel_first_exit.x", "diverged"]


def test_smcftc_paper_and_tuned_runs_differ_only_in_the_funnel_yardstick():
    """docs/reproduction.md: SMCFTC has one gain set, so 'paper' changes only the funnels it is measured in."""
    runs = golden_runs()
    for informed in (True, False):
        tuned, paper = (runs[(c, informed)]["controllers"]["smcftc"] for c in ("tuned", "paper"))
        for group in ("itae", "rmse", "energy", "saturation_time", "divergence_time"):
            assert tuned[group] == paper[group], group
        assert tuned["funnel_inside_fraction"] != paper["funnel_inside_fraction"]


# --- the docs' numbers come from the golden file ------------------------------------------------------

def _tables_module():
    spec = importlib.util.spec_from_file_location("docs_tables", ROOT / "docs" / "tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_docs_numbers_are_those_of_the_golden_file():
    """`python docs/tables.py` would change nothing: every generated table and number is current."""
    tables = _tables_module()
    runs = tables.load_runs(GOLDEN)
    for path in tables.DOCS:
        text = path.read_text()
        assert "<!-- BEGIN generated:" in text
        assert tables.render(text, runs) == text, f"{path.name} is out of date: run python docs/tables.py"


def test_docs_check_rewrites_a_hand_edited_number_and_table():
    tables = _tables_module()
    runs = tables.load_runs(GOLDEN)
    text = (ROOT / "docs" / "reproduction.md").read_text()
    marker = "<!-- value 2: tuned_informed.nlesoppftc.itae.phi -->"
    start = text.index(marker) + len(marker)
    value = text[start:text.index("<!--", start)]
    edited = text[:start] + "0.0001" + text[start + len(value):]
    edited = edited.replace("| phi | 0.434 | 4.066 | ", "| phi | 0.434 | 4.066 | 9.99 | ", 1)
    assert edited != text
    assert tables.render(edited, runs) == text
    with pytest.raises(ValueError, match="no tuned_informed.nlesoppftc.itae.chi"):
        tables.evaluate("tuned_informed.nlesoppftc.itae.chi", runs)
    with pytest.raises(ValueError, match="only numbers"):
        tables.evaluate("__import__('os')", runs)


# --- one flight, one answer: over MAVLink as in process -----------------------------------------------

#: Relative tolerance of "three significant figures".
THREE_FIGURES = 5e-4
#: SMCFTC's metrics that the roll/pitch chattering of its sign function carries, and their bounds:
#: twice the largest spread of in-process flights under measurement noise of float32 size
#: (python bench/sensitivity.py --runs tuned-informed --controller smcftc --sigma 1e-8 1e-7
#: --seeds 12 --start 0.001; docs/running.md), phi and theta alike. Relative for ITAE/RMSE/energy,
#: control steps for the times on a limit.
SMCFTC_CHATTERING = {"itae.x": 0.015, "itae.y": 0.01, "itae.phi": 0.12, "itae.theta": 0.12, "rmse.phi": 0.1,
                     "rmse.theta": 0.1, "energy.U2": 0.06, "energy.U3": 0.03,
                     "saturation_time.U1": 130, "saturation_time.U2": 40, "saturation_time.U3": 40}


@pytest.mark.slow
def test_demo_over_mavlink_agrees_with_the_in_process_golden_flights(tmp_path):
    """`quadftc demo` (vehicle and controller as processes, lockstep, float32 on the wire) against
    `quadftc reproduce --case 3`: NLESOPPFTC to three significant figures on every metric; SMCFTC
    the same except for the metrics of its chattering, which stay within their in-process spread."""
    from quadftc.demo import run_demo

    assert run_demo(tmp_path) == 0
    over_mavlink = json.loads((tmp_path / "demo.json").read_text())["controllers"]
    golden = golden_runs()[("tuned", True)]["controllers"]
    assert differences(over_mavlink["nlesoppftc"], golden["nlesoppftc"], rel=THREE_FIGURES) == []
    assert differences(over_mavlink["smcftc"], golden["smcftc"], rel=THREE_FIGURES, wider=SMCFTC_CHATTERING) == []
    # docs/running.md explains why the two differ: if they ever become identical, it is out of date
    assert over_mavlink["smcftc"]["itae"]["phi"] != golden["smcftc"]["itae"]["phi"]

