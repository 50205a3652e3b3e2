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


def _rows(n: int, start: int = 0) -> list[tuple]:
    return [(k / 100.0, float(k), -0.5 * k) for k in range(start, start + n)]


def test_a_streamed_log_reaches_its_partial_file_as_it_comes_and_leaves_memory(tmp_path):
    """quadftc fly --csv: rows go to PATH.partial in the background (what a SIGKILL leaves) and out
    of memory; save() completes the file and renames it, with the rows of the in-memory form."""
    from process_helpers import wait_for
    from quadftc.loop import FlightLog

    log, path = FlightLog(("t", "a", "b")), tmp_path / "f.csv"
    path.write_text("an earlier flight's\n")
    log.stream(path, flush_interval=0.01)
    partial = tmp_path / "f.csv.partial"
    log.rows.extend(_rows(300))
    wait_for(lambda: not log.rows and partial.read_text().count("\n") == 301, "the rows on disk")
    assert path.read_text() == "an earlier flight's\n"  # until save(): the old file or the new, whole
    log.rows.extend(_rows(5, start=300))
    log.save(incomplete="interrupted by SIGINT")
    assert not partial.exists() and not log.rows
    memory = FlightLog(("t", "a", "b"))
    memory.rows.extend(_rows(305))
    memory.write_csv(tmp_path / "m.csv", incomplete="interrupted by SIGINT")
    assert path.read_bytes() == (tmp_path / "m.csv").read_bytes()
    lines = path.read_text().splitlines()
    assert lines[0] == "t,a,b" and len(lines) == 307 and lines[-1] == "# incomplete: interrupted by SIGINT"
    assert [float(x.split(",")[0]) for x in lines[1:-1]] == [k / 100.0 for k in range(305)]


def test_a_streamed_log_whose_disk_fails_stops_writing_but_not_the_flight(tmp_path, capsys):
    import errno

    from process_helpers import wait_for
    from quadftc.loop import FlightLog

    log, path = FlightLog(("t", "a", "b")), tmp_path / "f.csv"
    log.stream(path, flush_interval=0.01)
    log.rows.extend(_rows(10))
    wait_for(lambda: not log.rows, "the first rows on disk")

    def full(data):
        raise OSError(errno.ENOSPC, "No space left on device")

    log._stream._fh.write = full
    log.rows.extend(_rows(10, start=10))
    wait_for(lambda: not log.rows, "the rows dropped (memory stays bounded)")
    with pytest.raises(OSError, match="No space left") as failure:
        log.save()
    assert "No space left on device" in capsys.readouterr().err  # said on stderr, the flight going on
    assert failure.value.filename == str(tmp_path / "f.csv.partial") and not path.exists()
    assert len((tmp_path / "f.csv.partial").read_text().splitlines()) == 11  # what was written stays
