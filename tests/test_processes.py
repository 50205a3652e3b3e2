"""Processes stop cleanly on SIGTERM as on SIGINT, write what they have, and do not outlive their
parent (issue 10, item 8). Real processes; Linux (/proc)."""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
import threading
import time

import pytest

from mavlink_helpers import connected_ground_link, drive_lockstep
from process_helpers import descendants, running, still_running, wait_for
from quadftc.control.cascade import LAYOUT
from quadftc.loop import LOOP_LOG_COLUMNS

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")

FLY = [sys.executable, "-m", "quadftc", "fly", "--trajectory", "hover", "--duration", "600", "--quiet"]


def _flying(vehicle_process, past_ms: int = 300):
    """Wait until the vehicle's simulated clock passed ``past_ms`` (its samples reach every peer)."""
    link = connected_ground_link(vehicle_process)

    def clock():
        link.heartbeat()
        while messages := link.receive(0.1):  # every queued sample, oldest first
            for msg in messages:
                if msg.get_type() == "ATTITUDE" and msg.time_boot_ms > past_ms:
                    return msg.time_boot_ms
        return None

    try:
        return wait_for(clock, f"a sample past {past_ms} ms", deadline=60)
    finally:
        link.close()


def _partial(json_path, csv_path, reason: str) -> dict:
    """The partial flight files: marked incomplete, with what was flown."""
    document = json.loads(json_path.read_text())
    assert document["complete"] is False and reason in document["incomplete_reason"]
    metrics = document["controllers"]["nlesoppftc"]
    assert 0.25 < metrics["duration"] < 600 and not metrics["diverged"]
    lines = csv_path.read_text().splitlines()
    assert lines[0].split(",") == [*LOOP_LOG_COLUMNS, *LAYOUT.fields] and lines[-1].startswith("# incomplete: ") and reason in lines[-1]
    assert len(lines) > 25  # 100 Hz rows for the 0.25 s and more flown
    return metrics


def _fly_and_stop(v, tmp_path, stop) -> tuple[int, str]:
    """Fly a long hover on ``v``, call ``stop(fly process)`` once it flies; its exit status and stderr."""
    fly = subprocess.Popen([*FLY, "--connect", v.address, "--json", str(tmp_path / "f.json"),
                            "--csv", str(tmp_path / "f.csv")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _flying(v)
        stop(fly)
        _, err = fly.communicate(timeout=60)
    finally:
        if fly.poll() is None:
            fly.kill()
    return fly.returncode, err


@pytest.mark.parametrize("signum,status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_fly_stopped_by_a_signal_writes_the_partial_flight(vehicle, tmp_path, signum, status):
    returncode, err = _fly_and_stop(vehicle(), tmp_path, lambda fly: fly.send_signal(signum))
    assert returncode == status, err
    name = signal.Signals(signum).name
    assert f"interrupted by {name}" in err and "complete: false" in err and "Traceback" not in err
    _partial(tmp_path / "f.json", tmp_path / "f.csv", f"interrupted by {name}")


def test_fly_whose_stdout_is_gone_still_writes_its_flight(vehicle, tmp_path):
    """`quadftc fly ... | head -1`, or a parent that died: the reader of stdout is gone before the
    flight's last lines. The flight's files are written first, and fly ends quietly with the
    status of a process killed by SIGPIPE (it printed a traceback-free error and wrote no file)."""
    v = vehicle()
    out, rows = tmp_path / "f.json", tmp_path / "f.csv"
    fly = subprocess.Popen([sys.executable, "-m", "quadftc", "fly", "--connect", v.address, "--trajectory", "hover",
                            "--duration", "1", "--json", str(out), "--csv", str(rows)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert fly.stdout.readline().startswith("controller on ")  # as head -1 reads it, then goes
        fly.stdout.close()
        err = fly.stderr.read()
        fly.wait(timeout=120)
    finally:
        if fly.poll() is None:
            fly.kill()
    assert fly.returncode == 128 + signal.SIGPIPE and err == "", err
    document = json.loads(out.read_text())
    assert document["complete"] is True and document["controllers"]["nlesoppftc"]["duration"] == pytest.approx(1.0)
    assert len(rows.read_text().splitlines()) > 50


def test_reproduce_whose_stdout_is_gone_still_writes_its_json(tmp_path):
    out = tmp_path / "r.json"
    read, write = os.pipe()
    os.close(read)
    try:
        run = subprocess.run([sys.executable, "-m", "quadftc", "reproduce", "--case", "1", "--duration", "0.5",
                              "--json", str(out)], stdout=write, stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(write)
    assert run.returncode == 128 + signal.SIGPIPE and "Traceback" not in run.stderr and "Broken pipe" not in run.stderr
    assert json.loads(out.read_text())["controllers"]["nlesoppftc"]["duration"] == pytest.approx(0.5)


def test_fly_stopped_before_its_flight_starts_writes_an_empty_incomplete_flight(tmp_path):
    import socket

    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))  # nobody answers: fly waits in its set-up for a heartbeat
    out = tmp_path / "f.json"
    fly = subprocess.Popen([sys.executable, "-m", "quadftc", "fly", "--connect", f"udpout:127.0.0.1:{silent.getsockname()[1]}",
                            "--timeout", "600", "--json", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert fly.stdout.readline().startswith("controller on ")  # printed just before the set-up
        fly.terminate()
        printed, err = fly.communicate(timeout=60)
    finally:
        silent.close()
        if fly.poll() is None:
            fly.kill()
    assert fly.returncode == 143 and "Traceback" not in err, err
    document = json.loads(out.read_text())
    assert document["complete"] is False and "before the flight started" in document["incomplete_reason"]
    assert document["controllers"]["nlesoppftc"]["duration"] == 0.0
    # its stats line is JSON (a campaign record keeps it): what nothing measured is null, not NaN
    line = next(x for x in printed.splitlines() if x.startswith("stats: "))
    stats = json.loads(line[len("stats: "):], parse_constant=lambda c: pytest.fail(f"{c} in {line}"))
    assert stats["sample_age_ms_p50"] is None and stats["round_trip_ms"] is None and stats["samples"] == 0


def test_a_stats_line_with_nan_reads_as_none():
    from quadftc.demo import stats_line

    assert stats_line('x\nstats: {"a": NaN, "b": -Infinity, "c": 1.5}\nbye') == {"a": None, "b": None, "c": 1.5}
    assert stats_line("no stats") == {}


def test_fly_writes_the_partial_flight_when_the_vehicle_dies(vehicle, tmp_path):
    v = vehicle()
    returncode, err = _fly_and_stop(v, tmp_path, lambda fly: v.proc.kill())
    assert returncode == 2
    assert "no telemetry from the vehicle" in err and "partial flight in" in err and "Traceback" not in err
    _partial(tmp_path / "f.json", tmp_path / "f.csv", "no telemetry from the vehicle")


def test_an_injection_the_vehicle_refuses_fails_the_flight(vehicle, tmp_path):
    """quadftc fly refuses what sim-vehicle would refuse before it starts (tests/test_inputs.py); a
    vehicle with other failures than sim-vehicle's may still refuse an event mid-flight. Here fly's
    check is told to let every injection through, so that sim-vehicle refuses one in flight."""
    v = vehicle()
    out = tmp_path / "f.json"
    schedule = json.dumps({"events": [{"t": 0.2, "inject": {"unit": 101, "type": 1, "instance": 9}}]})  # no motor 9
    fly_passing_every_injection = [
        sys.executable, "-c", "import sys, quadftc.node as node; from quadftc.cli import main; "
        "node.failure_params = lambda *failure: {}; sys.exit(main(sys.argv[1:]))", *FLY[3:]]
    result = subprocess.run([*fly_passing_every_injection, "--connect", v.address, "--duration", "1", "--schedule",
                             schedule, "--json", str(out)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert "the vehicle refused the schedule event at t = 0.2 s" in result.stderr and "DENIED" in result.stderr
    document = json.loads(out.read_text())
    assert document["complete"] is False and document["events"][0]["result"] == "MAV_RESULT_DENIED"
    assert document["controllers"]["nlesoppftc"]["duration"] == pytest.approx(0.2, abs=2e-3)


def test_sim_vehicle_stops_cleanly_on_sigterm(vehicle):
    v = vehicle()
    v.proc.terminate()
    stdout, _ = v.proc.communicate(timeout=30)
    assert v.proc.returncode == 0 and stdout.startswith("stats: ")
    assert json.loads(stdout[len("stats: "):])["samples"] == 1


def test_a_lockstep_vehicle_without_a_controller_exits_by_itself(vehicle):
    driven = vehicle("--idle-timeout", "2", "--armed")
    link = connected_ground_link(driven)
    first = time.monotonic()
    while time.monotonic() - first < 4.0:  # twice its idle timeout, but it is being flown
        drive_lockstep(link, [0.0, 0.0, 0.0, 0.5], 50)
    link.close()
    assert driven.proc.poll() is None
    assert driven.proc.wait(timeout=60) == 3  # and once its controller went away, it stops
    idle = subprocess.run([sys.executable, "-m", "sim_vehicle", "--listen", "udpin:127.0.0.1:0", "--idle-timeout", "1"],
                          capture_output=True, text=True, timeout=60)  # nobody ever commands it
    assert idle.returncode == 3 and "no command for 1 s in lockstep: stopped (--idle-timeout)" in idle.stderr
    assert json.loads(idle.stdout.splitlines()[-1][len("stats: "):])["commands_applied"] == 0


# --- no file lost to a second signal, a slow hand-back or a SIGKILL (issue 14) ------------------------

def _is_disarm(data: bytes) -> bool:
    """A datagram carrying COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM with param1 0 (disarm)."""
    i = 0
    while i + 12 <= len(data) and data[i] == 0xFD:
        length = data[i + 1]
        if data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16 == 76:  # COMMAND_LONG, its payload zero-padded
            payload = data[i + 10:i + 10 + length] + bytes(33)
            param1, command = struct.unpack_from("<f", payload)[0], struct.unpack_from("<H", payload, 28)[0]
            if command == 400 and param1 == 0.0:
                return True
        i += 12 + length + (13 if data[i + 2] & 1 else 0)
    return False


def test_a_signal_while_fly_hands_the_vehicle_back_keeps_its_files(vehicle, tmp_path):
    """A complete flight, then the disarm goes unanswered (fly waits up to 3 s for a vehicle that
    is gone: a proxy drops it) and Ctrl-C comes meanwhile: the flight's files are already whole."""
    from udp_proxy import LossyProxy

    class DisarmLost(LossyProxy):
        def __init__(self, port):
            self.disarm = threading.Event()
            super().__init__(port)

        def _drop(self, data, up):
            if up and _is_disarm(data):
                self.disarm.set()
                return True
            return super()._drop(data, up)

    v = vehicle()
    proxy = DisarmLost(v.port)
    json_path, csv_path = tmp_path / "f.json", tmp_path / "f.csv"
    fly = subprocess.Popen([*FLY[:-2], "1", "--quiet", "--connect", proxy.address, "--json", str(json_path),
                            "--csv", str(csv_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proxy.disarm.wait(120), "no disarm"
        fly.send_signal(signal.SIGINT)
        _, err = fly.communicate(timeout=60)
    finally:
        proxy.close()
        if fly.poll() is None:
            fly.kill()
    assert fly.returncode == 130 and "interrupted by SIGINT after the flight (its files are complete)" in err, err
    document = json.loads(json_path.read_text())
    assert document["complete"] is True and document["controllers"]["nlesoppftc"]["duration"] == pytest.approx(1.0)
    lines = csv_path.read_text().splitlines()
    assert lines[0].split(",") == [*LOOP_LOG_COLUMNS, *LAYOUT.fields] and len(lines) == 101
    assert not lines[-1].startswith("#") and not (tmp_path / "f.csv.partial").exists()


HOLDING = """
import sys
from quadftc.cli import _signals_held
try:
    with _signals_held():
        print("holding", flush=True)
        sys.stdin.readline()
        print("done", flush=True)
except KeyboardInterrupt as exc:
    print(f"then {type(exc).__name__} {exc}".rstrip(), flush=True)
"""


@pytest.mark.parametrize("signums,raised", [((signal.SIGINT,), "KeyboardInterrupt"),
                                            ((signal.SIGINT, signal.SIGTERM), "Terminated SIGTERM"),
                                            ((signal.SIGHUP,), "Terminated SIGHUP")])
def test_signals_wait_while_fly_writes_its_files(signums, raised):
    """What fly writes its files in: SIGINT, SIGTERM, SIGHUP wait until the block is done (left
    to themselves, SIGTERM and SIGHUP would kill the process there and then)."""
    child = subprocess.Popen([sys.executable, "-c", HOLDING], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline() == "holding\n"
        for signum in signums:
            child.send_signal(signum)
        out, err = child.communicate("go\n", timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    assert out == f"done\nthen {raised}\n" and child.returncode == 0, err


def test_fly_killed_outright_leaves_its_csv_up_to_the_last_flush(vehicle, tmp_path):
    """SIGKILL (or the OOM killer): no handler runs, and yet PATH.partial holds the flight's rows
    up to the last flush (0.5 s of wall time), in complete lines under the header."""
    v = vehicle()
    csv_path, partial = tmp_path / "f.csv", tmp_path / "f.csv.partial"
    fly = subprocess.Popen([*FLY, "--connect", v.address, "--csv", str(csv_path)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_for(lambda: partial.exists() and partial.read_text().count("\n") > 200, "200 rows on disk", deadline=120)
        fly.kill()
        fly.wait(timeout=60)
    finally:
        if fly.poll() is None:
            fly.kill()
    lines = partial.read_text().split("\n")
    columns = [*LOOP_LOG_COLUMNS, *LAYOUT.fields]
    assert lines[0].rstrip("\r").split(",") == columns and lines[-1] == "" and not csv_path.exists()
    rows = [[float(x) for x in line.rstrip("\r").split(",")] for line in lines[1:-1]]
    assert len(rows) > 200 and all(len(row) == len(columns) for row in rows)
    times = [row[0] for row in rows]
    assert times[0] == 0.0 and all(abs(b - a - 0.01) < 1.5e-3 for a, b in zip(times, times[1:]))  # 100 Hz, no gap


# --- children die with their parent ------------------------------------------------------------------

def _wait_children(pid: int, names: tuple[str, ...], deadline: float = 120.0) -> list[tuple[int, str]]:
    """The descendants of ``pid`` once one command line holding each of ``names`` is among them."""
    return wait_for(lambda: (found := descendants(pid)) and all(any(n in c for _, c in found) for n in names)
                    and found, f"processes {names}", deadline)


#: the demo.json of an earlier demo in the same --out
STALE_SUMMARY = {"case": "case3", "config": None, "informed": True, "complete": True,
                 "controllers": {"nlesoppftc": {"diverged": False}}}


def test_a_demo_whose_flights_all_fail_replaces_an_earlier_summary(tmp_path):
    from quadftc.demo import run_demo

    (tmp_path / "demo.json").write_text(json.dumps(STALE_SUMMARY))
    (tmp_path / "nosuch.json").write_text(json.dumps({"complete": True}))  # that flight's earlier file
    assert run_demo(tmp_path, duration=1.0, controllers=("nosuch",)) == 1
    summary = json.loads((tmp_path / "demo.json").read_text())
    assert summary["complete"] is False and summary["controllers"] == {}
    assert len(summary["failures"]) == 1 and "quadftc fly (nosuch) failed" in summary["failures"][0]
    assert not (tmp_path / "nosuch.json").exists()


@pytest.mark.slow
def test_killing_the_demo_leaves_no_vehicle_or_controller(tmp_path):
    """SIGKILL: no chance for the demo to stop its children. They stop by themselves, and the
    controller still writes its flight so far (its stdout, the dead demo's pipe, is gone)."""
    summary = tmp_path / "demo.json"
    summary.write_text(json.dumps(STALE_SUMMARY))
    demo = subprocess.Popen([sys.executable, "-m", "quadftc", "demo", "--out", str(tmp_path), "--duration", "600"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        children = _wait_children(demo.pid, ("sim_vehicle", "quadftc fly"))
        wait_for(lambda: (tmp_path / "nlesoppftc.tlog").exists() and (tmp_path / "nlesoppftc.tlog").stat().st_size > 1e5,
                 "the first flight under way")
    finally:
        demo.kill()
        demo.wait()
    assert not still_running(children)
    # the summary it wrote as it started, not an earlier demo's: nothing finished
    document = json.loads(summary.read_text())
    assert document["complete"] is False and document["controllers"] == {} and document["failures"] == []
    partial = tmp_path / "nlesoppftc.json"
    flight = wait_for(lambda: partial.exists() and json.loads(partial.read_text()), "the controller's partial flight")
    assert flight["complete"] is False and "SIGTERM" in flight["incomplete_reason"]


@pytest.mark.slow
def test_sigterm_stops_the_demo_with_what_it_has(tmp_path):
    demo = subprocess.Popen([sys.executable, "-m", "quadftc", "demo", "--out", str(tmp_path), "--duration", "600"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        children = _wait_children(demo.pid, ("sim_vehicle", "quadftc fly"))
        wait_for(lambda: (tmp_path / "nlesoppftc.tlog").exists() and (tmp_path / "nlesoppftc.tlog").stat().st_size > 1e5,
                 "the first flight under way")
        demo.terminate()
        _, err = demo.communicate(timeout=60)
    finally:
        if demo.poll() is None:
            demo.kill()
    assert demo.returncode == 143 and "demo interrupted" in err and "Traceback" not in err, err
    assert not still_running(children)
    assert json.loads((tmp_path / "demo.json").read_text())["complete"] is False
    flight = json.loads((tmp_path / "nlesoppftc.json").read_text())
    assert flight["complete"] is False and "SIGTERM" in flight["incomplete_reason"]


@pytest.mark.slow
def test_ctrl_c_stops_the_demo_with_the_flights_files_whole(tmp_path):
    """Ctrl-C reaches the whole process group (demo, vehicle, flight): the flight writes its
    partial files, given the time for it, and the demo says what it has."""
    demo = subprocess.Popen([sys.executable, "-m", "quadftc", "demo", "--out", str(tmp_path), "--duration", "600"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    partial = tmp_path / "nlesoppftc.csv.partial"
    try:
        wait_for(lambda: partial.exists() and partial.read_text().count("\n") > 50, "the first flight under way",
                 deadline=120)
        os.killpg(demo.pid, signal.SIGINT)  # as the terminal does
        _, err = demo.communicate(timeout=60)
    finally:
        if demo.poll() is None:
            os.killpg(demo.pid, signal.SIGKILL)
    assert demo.returncode == 130 and "demo interrupted" in err and "Traceback" not in err, err
    assert json.loads((tmp_path / "demo.json").read_text())["complete"] is False
    _partial(tmp_path / "nlesoppftc.json", tmp_path / "nlesoppftc.csv", "interrupted by SIGINT")
    assert not partial.exists()


LONG_CAMPAIGN = """
    name = "long"
    [[runs]]
    name = "long"
    duration = 600.0
    trajectory = "hover"
"""


def _campaign(tmp_path, pool: str = "warm") -> subprocess.Popen:
    path = tmp_path / "long.toml"
    path.write_text(textwrap.dedent(LONG_CAMPAIGN))
    return subprocess.Popen([sys.executable, "-m", "quadftc.campaign", "run", str(path), "--out", str(tmp_path / "out"),
                             "--workers", "1", "--pool", pool], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
@pytest.mark.parametrize("pool, processes", [("cold", 2), ("warm", 3)])  # warm: the fly server and its forked flight
def test_killing_a_campaign_worker_leaves_no_vehicle_or_controller(tmp_path, pool, processes):
    campaign = _campaign(tmp_path, pool)
    try:
        children = _wait_children(campaign.pid, ("sim_vehicle", "quadftc fly"))
        worker = next(pid for pid, cmd in children if "multiprocessing" in cmd)
        runs = wait_for(lambda: len(found := descendants(worker)) == processes and found, f"{processes} run processes")
        subprocess.run(["kill", "-9", str(worker)], check=True)
        assert not still_running(runs)  # the lockstep vehicle was orphaned for ever before
        _, err = campaign.communicate(timeout=120)  # the lost worker stops the campaign, with one line
    finally:
        if campaign.poll() is None:
            campaign.kill()
    assert campaign.returncode == 2 and "a worker process was lost" in err and "Traceback" not in err, err
    assert not still_running(children)


@pytest.mark.slow
def test_killing_a_campaign_leaves_no_worker_vehicle_or_controller(tmp_path):
    campaign = _campaign(tmp_path)
    try:
        children = _wait_children(campaign.pid, ("sim_vehicle", "quadftc fly"))
    finally:
        campaign.kill()
        campaign.wait()
    assert not still_running(children)


CHILD_WATCHING_ITS_PARENT = """
import os, subprocess, sys
child = subprocess.Popen([sys.executable, "-c", "import os, sys, time; from quadftc.common.processes import watch_parent; "
                          "parent = os.getppid(); print(os.getpid(), flush=True); watch_parent(parent, 0.05); "
                          "time.sleep(600)"],
                         stdout=subprocess.PIPE, text=True)
print(child.stdout.readline().strip(), flush=True)
child.wait()
"""


def test_the_portable_fallback_notices_that_the_parent_died():
    """Without PR_SET_PDEATHSIG: watch_parent sends SIGTERM once the parent pid changed."""
    parent = subprocess.Popen([sys.executable, "-c", CHILD_WATCHING_ITS_PARENT], stdout=subprocess.PIPE, text=True)
    try:
        child = int(parent.stdout.readline())
        assert running(child)
    finally:
        parent.kill()
        parent.wait()
    assert not still_running([(child, "watcher")])


def test_a_child_whose_parent_is_already_gone_stops_at_once():
    """The race die_with_parent closes: the parent died before the child could ask the kernel."""
    from quadftc.common.processes import PARENT_PID

    result = subprocess.run([sys.executable, "-m", "sim_vehicle", "--listen", "udpin:127.0.0.1:0"],
                            env={**os.environ, PARENT_PID: "1"}, capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == -signal.SIGTERM and "listening" not in result.stdout


def test_sigterm_quits_the_tui_as_q_does(vehicle):
    """A Textual app broken off by an exception leaves its driver threads, and the process hangs."""
    import pty
    import select

    v = vehicle()
    pid, fd = pty.fork()
    if pid == 0:  # the child: the TUI on the pseudo-terminal
        os.execvp(sys.executable, [sys.executable, "-m", "quadftc", "tui", "--connect", v.address])
    screen = b""

    def read_for(seconds: float) -> None:
        nonlocal screen
        end = time.monotonic() + seconds
        while time.monotonic() < end and select.select([fd], [], [], 0.1)[0]:
            try:
                screen += os.read(fd, 65536)
            except OSError:
                return

    try:
        wait_for(lambda: read_for(0.5) or b"connected to" in screen, "the TUI's status line", deadline=60, poll=0.0)
        os.kill(pid, signal.SIGTERM)
        status = wait_for(lambda: read_for(0.1) or os.waitpid(pid, os.WNOHANG)[1], "the TUI's exit", deadline=30)
    finally:
        if running(pid):
            os.kill(pid, signal.SIGKILL)
        os.close(fd)
    assert os.waitstatus_to_exitcode(status) == 143
