"""The warm pool (quadftc.campaign.warm): a worker's sim-vehicle rebooted with
MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN and its ``quadftc fly --serve`` reused from run to run give
exactly the flights of two fresh processes per run. Real processes over UDP on 127.0.0.1."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import pytest
from pymavlink import mavutil

from mavlink_helpers import VehicleProcess, drive_lockstep
from process_helpers import running, still_running, wait_for
from quadftc.campaign import warm
from quadftc.campaign.runner import ResultStore, fly_run
from quadftc.campaign.spec import campaign_from_dict
from quadftc.common.mavlink.codec import mavlink
from quadftc.demo import ProcessError
from quadftc.link.mavlink import ground_link

LINK_FAULTS = {"SIM_LINK_LOSS": 0.05, "SIM_LINK_DELAY": 4.0, "SIM_LINK_JITTER": 2.0, "SIM_LINK_SEED": 3}
NOISE = {"kind": "sensor", "signal": "phi", "type": "noise", "value": 0.01, "start": 0.2}
RUNS = campaign_from_dict({"name": "warm", "defaults": {"duration": 2.0}, "runs": [
    # the run every other one must not disturb: random streams (sensor noise, link loss and jitter), a fault
    {"name": "reference", "trajectory": "paper", "faults": [NOISE],
     "events": [{"t": 0.0, "params": LINK_FAULTS},
                {"t": 0.8, "set": [{"kind": "channel", "channel": "roll", "tau": 0.2}]}]},
    # everything a flight can leave behind: parameters, faults, link faults and their streams, a crash
    {"name": "crash", "trajectory": "hover", "controller": "smcftc", "gains": {"z": {"k1": 3.0}},
     "faults": [NOISE, {"kind": "disturbance", "axis": "x", "value": 0.5, "start": 0.1}],
     "events": [{"t": 0.1, "params": {**LINK_FAULTS, "SIM_LINK_SEED": 9, "SIM_ENGINE_FAIL": 2, "SIM_ENGINE_MUL": 0.8}},
                {"t": 0.5, "set": [{"kind": "motor", "motor": 3, "type": "loe", "value": 0.3}]},
                {"t": 0.9, "inject": {"unit": "SYSTEM_MOTOR", "type": "OFF", "instance": 0}}]},
    {"name": "long", "trajectory": "hover", "duration": 600.0},
]}).runs
REFERENCE, CRASH, LONG = RUNS


@pytest.fixture
def pair():
    """This test process as a campaign worker: its warm pair is stopped afterwards."""
    warm.discard_pair()
    yield
    warm.discard_pair()


def _flight(outcome) -> tuple[bytes, bytes]:
    assert outcome.record["error"] == "" and outcome.record["status"] in ("ok", "diverged"), outcome.record
    return outcome.files["flight.json"], outcome.files["series.csv"]


@pytest.mark.slow
def test_a_rebooted_pair_flies_bit_for_bit_what_fresh_processes_fly(pair):
    fresh = _flight(fly_run(REFERENCE, warm=False))
    first = warm.warm_pair(REFERENCE.airframe)
    assert _flight(fly_run(REFERENCE)) == fresh  # a new pair
    crash = fly_run(CRASH)
    assert crash.record["status"] == "diverged" and crash.record["vehicle_stats"]["crashed"], crash.record
    assert _flight(fly_run(REFERENCE)) == fresh  # after link faults, faults, parameters and a crash
    again = warm.warm_pair(REFERENCE.airframe)
    assert again is first and again.runs == 3 and again.alive()  # three runs on the same two processes
    flight = json.loads(fresh[0])
    assert len(flight["events"]) == 3 and flight["complete"]  # the faults before the flight, then two events


@pytest.mark.slow
def test_a_run_that_times_out_does_not_reach_the_next(pair):
    fresh = _flight(fly_run(REFERENCE, warm=False))
    first = warm.warm_pair(REFERENCE.airframe)
    # 600 s of flight cannot end within 10 s of wall time (lockstep flies at most about 6x real
    # time); the 10 s let a busy machine reach the flight, whose partial record a SIGTERM writes
    stopped = fly_run(LONG, timeout=10.0)
    assert stopped.record["status"] == "failed" and "did not finish within 10 s" in stopped.record["error"]
    assert b'"complete": false' in stopped.files["flight.json"]  # what it flew, as a cold run keeps it
    assert not first.alive()  # the pair was stopped
    assert _flight(fly_run(REFERENCE)) == fresh
    assert warm.warm_pair(REFERENCE.airframe) is not first


@pytest.mark.slow
def test_a_timed_out_run_reports_the_timeout_first_and_a_missing_tlog_after_it(pair):
    """The timeout is the run's error; that the vehicle's tlog was gone too (here removed under the
    vehicle, which writes on into the removed file) is kept as a secondary error, not raised over it."""
    p = warm.warm_pair(LONG.airframe)
    p.tlog.unlink()
    stopped = fly_run(LONG, timeout=10.0)  # as above: 600 s of flight cannot end in 10 s of wall time
    record = stopped.record
    assert record["status"] == "failed" and "did not finish within 10 s" in record["error"], record
    assert len(record["secondary_errors"]) == 1 and "vehicle's tlog could not be kept" in record["secondary_errors"][0]
    assert "vehicle.tlog" not in stopped.files and b'"complete": false' in stopped.files["flight.json"]
    assert not p.alive()


def test_the_scratch_folder_of_a_killed_worker_is_removed_by_the_next_one(tmp_path):
    """A worker killed outright (SIGKILL: no finaliser, no ``finally``) left its run's and its
    pair's folders in /tmp for ever; the next scratch folder made removes them."""
    from quadftc.campaign.scratch import PREFIX, ScratchFolder, remove_abandoned

    holder = subprocess.Popen([sys.executable, "-c", "import pathlib, time; from quadftc.campaign.scratch import "
                               f"ScratchFolder; f = ScratchFolder('run-x', pathlib.Path({str(tmp_path)!r})); "
                               "(f.path / 'vehicle.tlog').write_bytes(b'x'); print(f.path, flush=True); time.sleep(600)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        killed = Path(holder.stdout.readline().strip())
        alive = ScratchFolder("pair", tmp_path)  # this process: a worker that lives
        foreign = Path(tempfile.mkdtemp(prefix=PREFIX, dir=tmp_path))  # no owner file: not ours to judge
        assert remove_abandoned(tmp_path) == []  # its owner lives too
    finally:
        holder.kill()  # SIGKILL
        holder.wait()
    assert killed.parent == tmp_path and (killed / "vehicle.tlog").exists()
    ScratchFolder("run-y", tmp_path).remove()  # the next one made removes the killed one's
    assert not killed.exists() and alive.path.is_dir() and foreign.is_dir()
    alive.remove()
    assert not alive.path.exists() and remove_abandoned(tmp_path) == []


def test_a_fly_server_answer_other_than_the_one_awaited_is_a_process_error():
    """WarmPair reads the fly server's answers as input: its {"error": ...} (a bad request, a failed
    fork) or a line that is not JSON is a ProcessError (the run fails, the pair is discarded), not
    a KeyError out of the worker."""
    pair = object.__new__(warm.WarmPair)
    pair.server_lines = warm.Lines(io.StringIO('{"error": "cannot fork: no memory"}\n{"pid": 12}\nnot json\n'))
    with pytest.raises(ProcessError, match="cannot fork.*not its pid"):
        pair._reply(30, "quadftc fly --serve", "pid")
    assert pair._reply(30, "quadftc fly --serve", "pid") == 12
    with pytest.raises(ProcessError, match="not its status"):
        pair._reply(30, "quadftc fly", "status")
    with pytest.raises(ProcessError, match="the process ended"):
        pair._reply(30, "quadftc fly", "status")


def test_a_fly_server_gone_before_a_request_fails_the_run_and_its_pair_still_stops(pair, tmp_path):
    """The request cannot be written (EPIPE: an OSError, which fly_run records as the run's error)
    and stays buffered; stopping the pair must not fail on it, or the vehicle would be left."""
    p = warm.warm_pair("paper")
    p.server.kill()
    p.server.wait()
    with pytest.raises(OSError):
        p.fly(["--duration", "1"], tmp_path, 30.0)
    warm.discard_pair()
    assert p.vehicle.poll() is not None and not p.folder.exists()


def test_a_run_of_another_airframe_gets_a_pair_of_its_own(pair):
    paper = warm.warm_pair("paper")
    motors = warm.warm_pair("paper-motors")
    assert motors is not paper and not paper.alive() and motors.alive() and motors.airframe == "paper-motors"


def test_the_reboot_restores_a_fresh_start_and_refuses_in_flight_unless_forced(tmp_path):
    """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN on a vehicle started armed 5 m up (docs/mavlink.md, Commands)."""
    vehicle = VehicleProcess("--armed", "--initial", "0", "0", "-5", tlog=tmp_path / "vehicle.tlog")
    link = ground_link(vehicle.address)
    try:
        link.wait_heartbeat()
        fresh = link.fetch_params()
        assert link.set_param("SIM_LINK_DELAY", 7.0) == 7.0 and link.set_param("SIM_CF2_TAU", 0.4) == pytest.approx(0.4)
        reboot = mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
        assert link.command(reboot, 2) == mavlink.MAV_RESULT_UNSUPPORTED  # shutdown: not offered
        assert link.command(reboot, 1) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # armed in the air
        assert link.fetch_params()["SIM_LINK_DELAY"] == 7.0  # nothing happened
        os.replace(tmp_path / "vehicle.tlog", tmp_path / "first.tlog")
        assert link.command(reboot, 1, 0, 0, 0, 0, mavlink.REBOOT_SHUTDOWN_CONDITIONS_FORCE) == mavlink.MAV_RESULT_ACCEPTED
        boot = vehicle.proc.stdout.readline()  # the finished boot's stats
        assert boot.startswith("stats: ") and json.loads(boot[7:])["param_sets"] == 2
        # by then the boot's tlog is whole, to the reboot that ended it (a warm campaign pair
        # keeps it as soon as the line comes: it lost the flight's last records before)
        log = mavutil.mavlink_connection(str(tmp_path / "first.tlog"))
        kept = []
        while (msg := log.recv_match(type=["PARAM_SET", "COMMAND_LONG"])) is not None:
            kept.append(msg.param_id if msg.get_type() == "PARAM_SET" else (msg.command, msg.param1, msg.param6))
        log.close()
        assert {"SIM_LINK_DELAY", "SIM_CF2_TAU"} <= set(kept)
        assert kept[-1] == (reboot, 1.0, mavlink.REBOOT_SHUTDOWN_CONDITIONS_FORCE)  # the last record: the reboot
        link.heartbeat()  # a new peer of the new boot
        hb = wait_for(lambda: next((m for m in link.receive(0.1) if m.get_type() == "HEARTBEAT"), None), "heartbeat")
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # --armed, as at the start
        assert link.fetch_params() == fresh
    finally:
        link.close()
    stats = vehicle.stats()
    assert stats["param_sets"] == 0 and stats["sim_time"] == 0.0 and stats["command_acks"] == 0
    assert (tmp_path / "first.tlog").stat().st_size > 0 and (tmp_path / "vehicle.tlog").stat().st_size > 0


def test_the_reboot_as_command_int_takes_its_force_from_y():
    """COMMAND_INT has no param6: its params 5-7 are x, y, z, so the force goes in y (the vehicle
    once died of an AttributeError on this command)."""
    vehicle = VehicleProcess("--armed", "--initial", "0", "0", "-5")
    link = ground_link(vehicle.address)

    def reboot_int(y: int) -> int:
        link.send(mavlink.MAVLink_command_int_message(1, 1, 0, mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0, 0,
                                                      1, 0, 0, 0, 0, y, 0))
        acks = wait_for(lambda: [m.result for m in link.receive(0.1) if m.get_type() == "COMMAND_ACK"], "COMMAND_ACK")
        return acks[0]  # (a list: ACCEPTED is 0)

    try:
        link.wait_heartbeat()
        assert reboot_int(0) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # armed in the air
        assert reboot_int(mavlink.REBOOT_SHUTDOWN_CONDITIONS_FORCE) == mavlink.MAV_RESULT_ACCEPTED
        assert vehicle.proc.stdout.readline().startswith("stats: ")  # the boot that ended
    finally:
        link.close()
    assert vehicle.stats()["command_acks"] == 0  # a new boot


def test_a_vehicle_whose_samples_are_all_lost_still_hears_its_commands():
    """A lockstep vehicle waits for nothing when its samples are lost (here every one, as in a
    blackout run): it must still read its socket between its steps, or it could not be rebooted."""
    vehicle = VehicleProcess()
    link = ground_link(vehicle.address)
    try:
        link.wait_heartbeat()
        assert link.set_param("SIM_S_X_DROP", 1.0) == 1.0
        drive_lockstep(link, [0.0] * 4, 1)  # the answer to t = 0: from now on the vehicle steps on alone
        reboot = (mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1, 0, 0, 0, 0, mavlink.REBOOT_SHUTDOWN_CONDITIONS_FORCE)
        assert link.command(*reboot) == mavlink.MAV_RESULT_ACCEPTED
        assert vehicle.proc.stdout.readline().startswith("stats: ")
        link.heartbeat()
        assert link.fetch_params()["SIM_S_X_DROP"] == 0.0
    finally:
        link.close()
    assert vehicle.stats()["sim_time"] == 0.0  # the new boot waits for its first answer again


def test_the_fly_server_answers_a_bad_request_and_goes_on(tmp_path):
    server = subprocess.Popen([sys.executable, "-m", "quadftc", "fly", "--serve"], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert server.stdout.readline().strip() == warm.READY
        server.stdin.write("not json\n")
        server.stdin.write(json.dumps({"argv": ["--controller", "nope"], "stdout": str(tmp_path / "o"),
                                       "stderr": str(tmp_path / "e")}) + "\n")
        server.stdin.flush()
        assert "bad request" in json.loads(server.stdout.readline())["error"]
        assert "pid" in json.loads(server.stdout.readline())
        assert json.loads(server.stdout.readline())["status"] == 2  # the flight's own exit status
        assert "unknown controller 'nope'" in (tmp_path / "e").read_text()
        server.stdin.close()
        assert server.wait(timeout=30) == 0
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()


SMALL = """
    name = "small-warm"
    [defaults]
    duration = 1.5
    trajectory = "hover"
    [[runs]]
    name = "faults"
    events = [{t = 0.5, set = [{kind = "channel", channel = "thrust", tau = 0.3}]},
              {t = 1.0, params = {SIM_LINK_LOSS = 0.1, SIM_LINK_JITTER = 3.0}}]
    [[runs]]
    name = "blackout"       # every sample lost from 0.5 s: the controller gives up, the run fails
    faults = [{kind = "sensor", signal = "x", type = "dropout", value = 1.0, start = 0.5}]
    [[runs]]
    name = "flips"          # diverges
    events = [{t = 0.5, set = [{kind = "disturbance", axis = "phi", value = 3000.0}]}]
    [[sweeps]]
    name = "loe"
    template = {controller = "smcftc", faults = [{kind = "channel", channel = "thrust", tau = 0.0, start = 0.5}]}
    axes = {"faults[0].tau" = [0.0, 0.2, 0.4]}
"""


def _campaign(path, out, *options):
    return subprocess.run([sys.executable, "-m", "quadftc.campaign", "run", str(path), "--out", str(out), *options],
                          capture_output=True, text=True, timeout=600)


def _results(out) -> dict[str, tuple]:
    return {name: (r["status"], r["metrics"], r["events"], (out / "runs" / name / "series.csv").read_bytes())
            for name, r in ResultStore(out).records().items()}


@pytest.mark.slow
def test_a_warm_campaign_gives_the_results_of_a_cold_one(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text(textwrap.dedent(SMALL))
    cold = _campaign(path, tmp_path / "cold", "--pool", "cold", "--workers", "2")
    hot = _campaign(path, tmp_path / "warm", "--workers", "2")  # warm is the default
    assert cold.returncode == hot.returncode == 1, (cold.stderr, hot.stderr)  # blackout fails in both
    assert "6 runs, 4 ok, 1 diverged, 1 failed" in hot.stdout
    assert _results(tmp_path / "warm") == _results(tmp_path / "cold")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_killed_fly_server_takes_its_flight_with_it(tmp_path, pair):
    """kill -9 of ``quadftc fly --serve`` in the middle of a flight: the forked flight stops too."""
    p = warm.warm_pair("paper")
    request = {"argv": ["--connect", f"udpout:127.0.0.1:{p.port}", "--trajectory", "hover", "--duration", "600"],
               "stdout": str(tmp_path / "out"), "stderr": str(tmp_path / "err")}
    p.server.stdin.write(json.dumps(request) + "\n")
    p.server.stdin.flush()
    child = json.loads(p.server_lines.next(60, "fly server"))["pid"]
    out = tmp_path / "out"
    wait_for(lambda: out.exists() and "controller on" in out.read_text(), "the flight's start")
    p.server.kill()
    assert not still_running([(child, "flight")])
    assert not running(child)
