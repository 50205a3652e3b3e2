"""Campaigns end to end: real sim-vehicle and quadftc fly processes over UDP on 127.0.0.1.

One small campaign (two workers) is flown once for the module; the other tests read it, resume
parts of it, fly parts of it again on Dask, or report on it.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from process_helpers import descendants, running, still_running, wait_for
from quadftc.campaign.executors import LocalExecutor
from quadftc.campaign.model import CampaignError
from quadftc.campaign.report import write_report
from quadftc.campaign.runner import ResultStore, RunOutcome
from quadftc.campaign.spec import campaign_from_dict
from quadftc.control.cascade import LAYOUT
from quadftc.flight import fly as fly_inprocess
from quadftc.loop import LOOP_LOG_COLUMNS
from quadftc.metrics import ERROR_CHANNELS, INPUT_CHANNELS
from quadftc.scenario import scenario_from_dict

SMALL = """
    name = "small"
    description = "a few short runs"
    [defaults]
    duration = 2.0
    trajectory = "hover"

    # a thrust fault at 1 s, cleared at 1.5 s when motor 1 loses half its thrust (MAV_CMD_INJECT_FAILURE),
    # and an updraft from 1 s
    [[runs]]
    name = "faults"
    events = [{t = 1.0, set = [{kind = "channel", channel = "thrust", tau = 0.3},
                               {kind = "disturbance", axis = "z", value = 2.0}]},
              {t = 1.5, clear = ["channel:thrust"]},
              {t = 1.5, inject = {unit = "SYSTEM_MOTOR", type = "WRONG", instance = 1}}]

    [[runs]]
    name = "case3-smcftc"
    scenario = "case3"
    controller = "smcftc"
    duration = 2.0

    [[runs]]
    name = "flips"          # a roll disturbance beyond any torque: diverges (tilt)
    events = [{t = 0.5, set = [{kind = "disturbance", axis = "phi", value = 3000.0}]}]

    [[runs]]
    name = "blackout"       # every sample lost from 0.5 s: the controller gives up, the run fails
    faults = [{kind = "sensor", signal = "x", type = "dropout", value = 1.0, start = 0.5}]

    [[sweeps]]
    name = "loe"
    metrics = ["itae.z", "energy.U1"]
    template = {duration = 1.5, faults = [{kind = "channel", channel = "thrust", tau = 0.0, start = 0.5}]}
    axes = {"faults[0].tau" = [0.0, 0.4], "faults[0].start" = [0.3, 0.8]}
"""
# the "faults" run as an in-process scenario: the same faults as windows of one fault set
FAULTS_SCENARIO = {
    "name": "faults", "trajectory": "hover", "duration": 2.0,
    "faults": [{"kind": "channel", "channel": "thrust", "tau": 0.3, "start": 1.0, "stop": 1.5},
               {"kind": "disturbance", "axis": "z", "value": 2.0, "start": 1.0},
               {"kind": "motor", "motor": 1, "type": "loe", "value": 0.5, "start": 1.5}]}
RUNS = ("faults", "case3-smcftc", "flips", "blackout", "loe-000", "loe-001", "loe-002", "loe-003")


def campaign_cli(*args, timeout=300, **kw):
    return subprocess.run([sys.executable, "-m", "quadftc.campaign", *args], capture_output=True, text=True,
                          timeout=timeout, **kw)


def records(out) -> dict[str, dict]:
    return ResultStore(out).records()


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """The small campaign flown once with two local workers: (file, results folder, CLI result)."""
    folder = tmp_path_factory.mktemp("small")
    path = folder / "small.toml"
    path.write_text(textwrap.dedent(SMALL))
    result = campaign_cli("run", str(path), "--out", str(folder / "out"), "--workers", "2")
    return path, folder / "out", result


@pytest.mark.slow
def test_a_small_campaign_runs_end_to_end_over_udp(small):
    _, out, result = small
    assert result.returncode == 1, result.stderr  # one run failed, and the campaign went on
    assert "8 runs, 6 ok, 1 diverged, 1 failed (0 finished before, 8 flown now)" in result.stdout
    got = records(out)
    assert sorted(got) == sorted(RUNS)
    assert {n: r["status"] for n, r in got.items()} == {**{n: "ok" for n in RUNS}, "flips": "diverged",
                                                          "blackout": "failed"}
    assert "no telemetry from the vehicle" in got["blackout"]["error"]
    assert got["flips"]["metrics"]["divergence_reason"].startswith("tilt beyond")
    # each event reached the vehicle, and at its exact simulated time
    assert [(e["t"], e["sim_time"], e["result"]) for e in got["faults"]["events"]] == [
        (1.0, 1.0, "accepted"), (1.5, 1.5, "accepted"), (1.5, 1.5, "MAV_RESULT_ACCEPTED")]
    # and did what the same faults do in process (the telemetry is float32)
    local = fly_inprocess(scenario_from_dict(FAULTS_SCENARIO), "nlesoppftc", "tuned", True).metrics
    over_udp = got["faults"]["metrics"]
    for group in ("itae", "rmse", "energy"):
        for key, value in local[group].items():
            assert over_udp[group][key] == pytest.approx(value, rel=2e-3, abs=1e-6), (group, key)
    clean = fly_inprocess(scenario_from_dict({**FAULTS_SCENARIO, "faults": []}), "nlesoppftc").metrics
    # the faults mattered: more thrust against the loss and the updraft, pitch torque against motor 1
    assert over_udp["energy"]["U1"] > clean["energy"]["U1"] + 0.3
    assert over_udp["energy"]["U3"] > clean["energy"]["U3"] + 0.1


def test_each_run_keeps_its_tlog_and_time_series(small):
    from pymavlink import mavutil

    _, out, _ = small
    folder = out / "runs" / "faults"
    assert sorted(p.name for p in folder.iterdir()) == ["flight.json", "series.csv", "vehicle.tlog"]
    with open(folder / "series.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == LOOP_LOG_COLUMNS + LAYOUT.fields and len(rows) == 201  # 2 s at 100 Hz
    log = mavutil.mavlink_connection(str(folder / "vehicle.tlog"))
    seen = set()
    while (msg := log.recv_match(type=["ATTITUDE", "SET_ACTUATOR_CONTROL_TARGET", "PARAM_SET"])) is not None:
        seen.add(msg.get_type())
    assert seen == {"ATTITUDE", "SET_ACTUATOR_CONTROL_TARGET", "PARAM_SET"}


@pytest.mark.slow
def test_killing_a_campaign_and_rerunning_it_finishes_the_rest(tmp_path):
    path = tmp_path / "six.toml"
    path.write_text(textwrap.dedent("""
        name = "six"
        [[sweeps]]
        name = "six"
        template = {duration = 1.5, trajectory = "hover"}
        axes = {controller = ["nlesoppftc", "smcftc"], "faults" = [
            [], [{kind = "channel", channel = "thrust", tau = 0.1}], [{kind = "disturbance", axis = "z", value = 1.0}]]}
    """))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "quadftc.campaign", "run", str(path), "--out", str(out), "--workers", "2"]
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / "runs").is_dir() or len(records(out)) < 2:
            assert first.poll() is None and time.monotonic() < deadline, "the campaign ended before it was killed"
            time.sleep(0.05)
        time.sleep(0.3)  # more runs in flight
        processes = descendants(first.pid)
        first.kill()  # SIGKILL: no chance to clean up; its workers must notice and stop their processes
    finally:
        first.kill()
        first.communicate()
    assert any("sim_vehicle" in cmdline for _, cmdline in processes)
    deadline = time.monotonic() + 15
    while (alive := [c for p, c in processes if running(p)]) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive
    before = records(out)
    assert 2 <= len(before) < 6
    stamps = {n: (out / "runs" / f"{n}.json").stat().st_mtime_ns for n in before}

    second = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stderr
    assert f"({len(before)} finished before, {6 - len(before)} flown now)" in second.stdout
    after = records(out)
    assert sorted(after) == [f"six-{i:03d}" for i in range(6)] and all(r["status"] == "ok" for r in after.values())
    assert {n: (out / "runs" / f"{n}.json").stat().st_mtime_ns for n in before} == stamps  # untouched
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted([*after, *(f"{n}.json" for n in after)])
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert "(6 finished before, 0 flown now)" in again.stdout


def _exit_on_one(x: int) -> int:
    if x == 1:
        os._exit(3)  # a worker that dies (killed, out of memory) in the middle of a task
    return x


def test_a_lost_worker_stops_the_campaign_instead_of_hanging_it():
    with pytest.raises(CampaignError, match="a worker process was lost"), LocalExecutor(2) as executor:
        done = []
        for value in executor.map(_exit_on_one, [0, 1, 2], patience=600.0):  # the loss is noticed, not waited out
            done.append(value)
    assert 1 not in done and set(done) <= {0, 2}


def test_a_changed_run_is_not_mixed_with_its_old_results(small, tmp_path):
    path, out, _ = small
    edited = tmp_path / "small.toml"
    edited.write_text(path.read_text().replace('name = "flips"', 'name = "flips"\n    seed = 2'))
    result = campaign_cli("run", str(edited), "--out", str(out))
    assert result.returncode == 2
    assert "run 'flips' was flown with another seed (1, now 2)" in result.stderr


def _without(out, tmp_path, names):
    """A copy of the results folder ``out`` without the runs ``names``."""
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    for name in names:
        (copy / "runs" / f"{name}.json").unlink()
        shutil.rmtree(copy / "runs" / name)
    return copy


def test_dask_gives_the_same_metrics_as_the_local_pool(small, tmp_path):
    pytest.importorskip("distributed")
    path, out, _ = small
    copy = _without(out, tmp_path, ("faults", "loe-003"))  # flown again on a LocalCluster of two processes
    result = campaign_cli("run", str(path), "--out", str(copy), "--executor", "dask", "--workers", "2")
    assert "(6 finished before, 2 flown now)" in result.stdout, result.stderr
    local, dask = records(out), records(copy)
    for name in ("faults", "loe-003"):
        assert dask[name]["metrics"] == local[name]["metrics"]
        assert dask[name]["events"] == local[name]["events"]


def test_dask_runs_on_an_existing_cluster(small, tmp_path):
    distributed = pytest.importorskip("distributed")
    path, out, _ = small
    copy = _without(out, tmp_path, ("flips",))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        result = campaign_cli("run", str(path), "--out", str(copy), "--executor", "dask",
                              "--scheduler", cluster.scheduler_address)
    assert "(7 finished before, 1 flown now)" in result.stdout, result.stderr
    assert records(copy)["flips"]["metrics"] == records(out)["flips"]["metrics"]  # diverged the same way


def _process_group(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return int(fh.read().rsplit(")", 1)[1].split()[2])
    except OSError:
        return None


@pytest.mark.slow
@pytest.mark.parametrize("executor", ["local", "dask"])
def test_ctrl_c_reaches_the_campaign_alone_and_no_interrupted_run_is_stored(tmp_path, executor):
    """The terminal sends Ctrl-C's SIGINT to its whole foreground process group: the runs' vehicles
    and controllers must not be in it (each would die on its own and its run be stored as failed,
    then skipped without --retry-failed), nor the pool's workers (a KeyboardInterrupt traceback
    each). The campaign process stops them, keeps no interrupted run and leaves no process."""
    path = tmp_path / "two.toml"
    path.write_text('name = "two"\n[[sweeps]]\nname = "two"\ntemplate = {duration = 600.0, trajectory = "hover"}\n'
                    'axes = {controller = ["nlesoppftc", "smcftc"]}\n')
    out = tmp_path / "out"
    campaign = subprocess.Popen([sys.executable, "-m", "quadftc.campaign", "run", str(path), "--out", str(out),
                                 "--workers", "2", "--executor", executor],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)  # its own group, as a terminal's foreground job
    try:
        pairs = wait_for(lambda: (found := [(p, c) for p, c in descendants(campaign.pid)
                                            if "sim_vehicle" in c or " fly " in c]) and
                         sum("sim_vehicle" in c for _, c in found) == 2 and
                         sum(" fly " in c for _, c in found) == 2 and found,
                         "two runs in flight", deadline=120.0)
        processes = descendants(campaign.pid)
        assert {_process_group(p) for p, _ in pairs}.isdisjoint({campaign.pid})
        os.killpg(campaign.pid, signal.SIGINT)  # Ctrl-C
        _, err = campaign.communicate(timeout=120)
    except BaseException:
        campaign.kill()  # (its workers die with it, and their runs' processes with them)
        campaign.communicate()
        raise
    assert campaign.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert "interrupted; the finished runs are kept" in err
    assert records(out) == {}  # neither run finished: none stored, both fly again next time
    assert not still_running(processes)


def _dask(*args: str) -> subprocess.Popen:
    """``dask scheduler`` or ``dask worker`` as a real process on 127.0.0.1 (free ports)."""
    return subprocess.Popen([sys.executable, "-m", f"distributed.cli.dask_{args[0]}", *args[1:]],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


@pytest.mark.slow
def test_dask_runs_on_an_external_scheduler_and_worker_processes(small, tmp_path):
    pytest.importorskip("distributed")
    path, out, _ = small
    names = ("faults", "flips", "loe-003")
    copy = _without(out, tmp_path, names)
    address = tmp_path / "scheduler.json"
    scheduler = _dask("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file",
                      str(address))
    worker = left = None
    try:
        wait_for(lambda: address.exists() and address.stat().st_size, "the scheduler's address")
        worker = _dask("worker", "--scheduler-file", str(address), "--host", "127.0.0.1", "--nworkers", "2",
                       "--nthreads", "1", "--no-dashboard")
        scheduler_address = json.loads(address.read_text())["address"]
        result = campaign_cli("run", str(path), "--out", str(copy), "--executor", "dask",
                              "--scheduler", scheduler_address)
        left = [p for p in descendants(worker.pid) if "sim_vehicle" in p[1] or "fly --serve" in p[1]]
    finally:
        for process in (worker, scheduler):  # by their own PIDs
            if process is not None:
                process.terminate()
                try:
                    process.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait()
    assert "(5 finished before, 3 flown now)" in result.stdout, result.stderr
    assert scheduler_address.startswith("tcp://127.0.0.1:")
    local, dask = records(out), records(copy)
    for name in names:
        assert dask[name]["metrics"] == local[name]["metrics"] and dask[name]["events"] == local[name]["events"]
    assert left and not still_running(left)  # the workers' warm pairs stop with them


@pytest.mark.slow
def test_the_report_has_tables_and_figures(small, tmp_path):
    pytest.importorskip("matplotlib")
    _, out, _ = small
    result = campaign_cli("report", str(out), "--out", str(tmp_path / "report"))
    assert result.returncode == 0, result.stderr
    report = tmp_path / "report"
    with open(report / "runs.csv", newline="") as fh:
        runs = list(csv.DictReader(fh))
    assert [r["name"] for r in runs] == list(RUNS)
    assert {r["name"]: r["status"] for r in runs}["flips"] == "diverged"
    assert float(runs[0]["itae.z"]) == records(out)["faults"]["metrics"]["itae"]["z"]
    with open(report / "groups.csv", newline="") as fh:
        groups = {(g["group"], g["controller"]): g for g in csv.DictReader(fh)}
    assert groups[("loe", "nlesoppftc")]["runs"] == "4" and groups[("blackout", "nlesoppftc")]["failed"] == "1"
    with open(report / "paper_table3.csv", newline="") as fh:
        table3 = list(csv.DictReader(fh))
    assert [r["metric"] for r in table3][:2] == ["itae.x", "itae.y"] and float(table3[0]["paper smcftc"]) == 2.255
    text = (report / "report.md").read_text()
    assert "no telemetry from the vehicle" in text and "Table 3" in text
    figures = {p.name for p in (report / "figures").iterdir()}
    for kind in ("trajectory3d", "position", "attitude", "errors", "observer", "commands"):
        assert f"faults_{kind}.png" in figures and f"![faults_{kind}.png](figures/faults_{kind}.png)" in text
    assert "case3_observer.png" not in figures  # SMCFTC has no observer
    assert "sweep_loe.png" in figures and "blackout_position.png" not in figures  # a failed run is not drawn
    with open(out / "runs" / "blackout" / "series.csv") as fh:  # but what it flew before it failed is kept
        assert fh.read().rstrip().splitlines()[-1].startswith("# incomplete: no telemetry from the vehicle")
    assert all((report / "figures" / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for f in figures)
    progress = result.stderr.splitlines()  # one line per file, as it is written
    assert f"wrote {report / 'groups.csv'}" in progress
    assert {line.rpartition("/")[2] for line in progress if "/figures/" in line} == figures


ONE_RUN = 'name = "one"\n[[runs]]\nname = "r"\nduration = 0.5\ntrajectory = "hover"\n'


def test_one_writer_at_a_time_and_the_lock_dies_with_its_holder(tmp_path):
    """Two `campaign run` into one folder would remove each other's staged files and commit the
    same runs twice: the second is refused in one line, and a killed holder frees the folder."""
    path = tmp_path / "one.toml"
    path.write_text(ONE_RUN)
    out = tmp_path / "out"
    held = ResultStore(out).open()
    try:
        with pytest.raises(CampaignError, match=f"another campaign run \\(pid {os.getpid()}\\) is writing this folder"):
            ResultStore(out).open()
        second = campaign_cli("run", str(path), "--out", str(out), timeout=120)
        assert second.returncode == 2 and second.stderr.strip().splitlines() == [second.stderr.strip()], second.stderr
        assert "is writing this folder; wait for it to end, or use another --out" in second.stderr
        assert not (out / "runs" / "r.json").exists()  # nothing flown
    finally:
        held.close()
    ResultStore(out).open().close()  # released
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from quadftc.campaign.runner import ResultStore; "
                               f"ResultStore({str(out)!r}).open(); print('held', flush=True); time.sleep(600)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(CampaignError, match=f"pid {holder.pid}"):
            ResultStore(out).open()
    finally:
        holder.kill()  # SIGKILL: the kernel releases its lock
        holder.wait()
    ResultStore(out).open().close()


def test_a_folder_holding_another_campaign_is_refused_and_the_same_one_resumes(tmp_path):
    first, other = (campaign_from_dict({"name": n, "runs": [{"name": "r", "duration": 1.0}]}) for n in ("a", "b"))
    store = ResultStore(tmp_path).open()
    store.save_campaign(first)
    with pytest.raises(CampaignError, match="holds the results of campaign 'a', not 'b'; use another --out"):
        store.save_campaign(other)
    store.save_campaign(first)  # the same campaign, again (resumed, or edited: labels may change)
    assert store.load_campaign().name == "a"
    (tmp_path / "campaign.json").write_text('{"name": "a", "ru')  # cut short: rewritten
    store.save_campaign(other)
    assert store.load_campaign().name == "b"
    store.close()


@pytest.mark.slow
def test_retry_failed_sets_an_unreadable_record_aside_and_flies_the_run_again(tmp_path):
    path = tmp_path / "one.toml"
    path.write_text(ONE_RUN)
    out = tmp_path / "out"
    (out / "runs").mkdir(parents=True)
    (out / "runs" / "r.json").write_text('{"name": "r", "status": "o')  # a record cut short
    result = campaign_cli("run", str(path), "--out", str(out), "--retry-failed", timeout=300)
    assert result.returncode == 0, result.stderr
    assert "r.json: unreadable run record (JSONDecodeError" in result.stderr and "set aside as r.json.unreadable" in result.stderr
    assert "(0 finished before, 1 flown now)" in result.stdout
    assert records(out)["r"]["status"] == "ok"
    assert (out / "runs" / "r.json.unreadable").read_text() == '{"name": "r", "status": "o'


def _committed_run(campaign, status: str, files: dict) -> RunOutcome:
    return RunOutcome({"name": "r", "status": status, "error": "" if status == "ok" else "boom", "metrics": None,
                       "spec": campaign.runs[0].to_dict()}, files)


def test_a_commit_puts_each_step_on_disk_before_the_next(tmp_path, monkeypatch):
    """Power loss keeps only what was fsynced: the staged files and their folder before the rename
    into place, runs/ (the rename) before the record, and runs/ again after it."""
    campaign = campaign_from_dict({"name": "c", "runs": [{"name": "r", "duration": 1.0}]})
    store = ResultStore(tmp_path).open()
    store.commit(_committed_run(campaign, "failed", {"series.csv": b"t\n"}))  # to fly again (--retry-failed)
    steps = []
    real_fsync, real_rename, real_replace = os.fsync, os.rename, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (steps.append(("fsync", os.readlink(f"/proc/self/fd/{fd}"))),
                                                  real_fsync(fd)))
    monkeypatch.setattr(os, "rename", lambda a, b: (steps.append(("rename", str(a), str(b))), real_rename(a, b)))
    monkeypatch.setattr(os, "replace", lambda a, b: (steps.append(("replace", str(a), str(b))), real_replace(a, b)))
    store.commit(_committed_run(campaign, "ok", {"series.csv": b"t\n0.0\n", "flight.json": b"{}"}))
    store.close()
    runs, staging = str(tmp_path / "runs"), str(tmp_path / "runs" / ".r.tmp")
    moved = steps.index(("rename", staging, str(tmp_path / "runs" / "r")))
    recorded = next(k for k, step in enumerate(steps) if step[0] == "replace" and step[2].endswith("/r.json"))
    assert {("fsync", f"{staging}/series.csv"), ("fsync", f"{staging}/flight.json"), ("fsync", staging)} <= \
        set(steps[:moved])
    assert ("fsync", runs) in steps[moved:recorded] and steps[-1] == ("fsync", runs)
    assert (tmp_path / "runs" / "r" / "series.csv").read_bytes() == b"t\n0.0\n"


def test_a_crash_before_the_record_of_a_run_flown_again_leaves_no_old_record_beside_its_files(tmp_path, monkeypatch):
    """--retry-failed: the old "failed" record must not survive beside the new run's files; with
    neither record, the next run flies it again."""
    import quadftc.campaign.runner as runner

    campaign = campaign_from_dict({"name": "c", "runs": [{"name": "r", "duration": 1.0}]})
    store = ResultStore(tmp_path).open()
    store.commit(_committed_run(campaign, "failed", {"series.csv": b"t\n"}))

    def crash(*_):
        raise KeyboardInterrupt  # the campaign process stops here (a kill, a power cut)

    monkeypatch.setattr(runner, "write_json_atomic", crash)
    with pytest.raises(KeyboardInterrupt):
        store.commit(_committed_run(campaign, "ok", {"series.csv": b"t\n0.0\n"}))
    store.close()
    assert ResultStore(tmp_path).records() == {}  # not finished: flown again


@pytest.mark.parametrize("series", [b"t,x\n0.0,1.0\n0.01,",  # its last row cut short
                                    b"t,x\n0.0,1.0\n0.01,1.2",  # cut in a number (1.25): read, it would be wrong
                                    b"t,x\n0.0,1.0\n0.0"])  # cut in a row's first number
def test_a_damaged_time_series_is_listed_not_drawn_and_the_report_is_written(tmp_path, series):
    pytest.importorskip("matplotlib")
    campaign = campaign_from_dict({"name": "c", "runs": [{"name": "r", "duration": 1.0}]})
    store = ResultStore(tmp_path).open()
    store.save_campaign(campaign)
    store.commit(RunOutcome({"name": "r", "status": "ok", "error": "", "metrics": None, "spec": campaign.runs[0].to_dict()},
                            {"series.csv": series}))
    store.close()
    report = (write_report(tmp_path) / "report.md").read_text()
    assert "- `r`: runs/r/series.csv: unreadable (ValueError: incomplete: its last line is cut short" in report
    assert "not drawn" in report and "1 runs: 1 ok" in report


@pytest.mark.parametrize("text", [b'{"name": "a", "description": "", "source": "", "runs": [], "sweeps": [1]}',
                                  b"[" * 100_000, b"\xff\xfe", b'{"name": "a"'])
def test_a_damaged_campaign_json_is_one_error_naming_the_file_and_the_way_back(tmp_path, text):
    (tmp_path / "runs").mkdir()
    (tmp_path / "campaign.json").write_bytes(text)
    with pytest.raises(CampaignError, match=r"campaign.json: unreadable \(.*\); `quadftc campaign run` with the "
                                            "campaign's file into this folder writes it again"):
        write_report(tmp_path, figures=False)


def test_sweep_figures_draw_curves_for_one_numeric_axis(tmp_path):
    """The report on records written directly (no flights): curves for a controller x tau sweep."""
    pytest.importorskip("matplotlib")
    campaign = campaign_from_dict({"name": "c", "sweeps": [{"name": "s", "metrics": ["itae.z"], "axes": {
        "controller": ["nlesoppftc", "smcftc"], "faults[0].tau": [0.0, 0.5]},
        "template": {"faults": [{"kind": "channel", "channel": "thrust", "tau": 0.0}]}}]})
    store = ResultStore(tmp_path).open()
    store.save_campaign(campaign)
    for i, run in enumerate(campaign.runs):
        metrics = {group: {k: float(i) for k in keys} for group, keys in
                   (("itae", ERROR_CHANNELS), ("rmse", ERROR_CHANNELS), ("funnel_inside_fraction", ERROR_CHANNELS),
                    ("energy", INPUT_CHANNELS), ("saturation_time", INPUT_CHANNELS))}
        metrics.update(diverged=i == 3, divergence_time=1.0 if i == 3 else None)
        store.commit(RunOutcome({"name": run.name, "status": "diverged" if i == 3 else "ok", "error": "",
                                 "metrics": metrics, "spec": run.to_dict()}, {}))
    written = []
    report = write_report(tmp_path, wrote=lambda path: written.append((path.relative_to(tmp_path), path.exists())))
    assert (report / "figures" / "sweep_s.png").read_bytes()[:4] == b"\x89PNG"
    assert [p for p, _ in written] == [Path("report", name) for name in ("groups.csv", "groups.md", "runs.csv", "runs.md",
                                                                         "figures/sweep_s.png")]
    assert all(exists for _, exists in written)  # told once it is there
    with open(report / "groups.csv", newline="") as fh:
        groups = {g["controller"]: g for g in csv.DictReader(fh)}
    assert groups["smcftc"]["diverged"] == "1" and float(groups["smcftc"]["itae.z"]) == 2.0  # mean of the ok runs


def test_the_default_workers_are_one_per_core_at_most_the_bound_of_the_option(monkeypatch):
    from quadftc.campaign.cli import MAX_WORKERS
    from quadftc.campaign.executors import default_workers

    monkeypatch.setattr(os, "cpu_count", lambda: 256)
    assert default_workers(None) == MAX_WORKERS and LocalExecutor().workers == MAX_WORKERS
    monkeypatch.setattr(os, "cpu_count", lambda: None)
    assert default_workers(None) == 1 and default_workers(3) == 3
