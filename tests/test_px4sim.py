"""quadftc fly --link px4-sim against RotorPy's PX4Multirotor, a third-party PX4-API simulator."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from quadftc.common.airframe import load_airframe
from quadftc.link.px4sim import quaternion_to_euler
from quadftc.reference import make_trajectory

pytest.importorskip("rotorpy")

RUNNER = Path(__file__).with_name("rotorpy_runner.py")
#: take off to 1 m in 2.5 s, hover, then a 0.5 m circle from 4 s; RotorPy starts facing east
TRAJECTORY = {"z": 1.0, "climb": 2.5, "hover_until": 4.0, "radius": 0.5, "omega": 0.3, "psi": -math.pi / 2}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_rotorpy(port: int, seconds: float, log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(RUNNER), str(port), str(seconds), str(log)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _fly(port: int, duration: float, *extra: str, timeout: float = 120.0):
    cmd = [sys.executable, "-m", "quadftc", "fly", "--link", "px4-sim", "--connect", f"tcp:127.0.0.1:{port}",
           "--airframe", "rotorpy-px4", "--trajectory", "takeoff-circle", "--trajectory-params",
           json.dumps(TRAJECTORY), "--gains", "rotorpy-px4", "--duration", str(duration), "--timeout", "30", *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_takes_off_hovers_and_tracks_a_slow_circle_in_rotorpy(tmp_path):
    port, log = _free_port(), tmp_path / "rotorpy.jsonl"
    sim = _start_rotorpy(port, 10.2, log)
    try:
        result = _fly(port, 10.0, "--json", str(tmp_path / "fly.json"))
        sim.wait(timeout=60)
    finally:
        if sim.poll() is None:
            sim.kill()
            sim.wait()
    assert result.returncode == 0, result.stderr + result.stdout
    # judge the flight from RotorPy's own state (ENU), not from what our link reported
    states = [json.loads(line) for line in log.read_text().splitlines()]
    states = [s for s in states if s["t"] <= 9.98]  # after 10 s the controller has stopped
    assert states[-1]["t"] > 9.9
    reference, ref = make_trajectory("takeoff-circle", **TRAJECTORY), [0.0] * 12
    hover = circle = 0.0
    for s in states:
        reference.sample(s["t"], ref)
        east, north, up = s["x"]
        error = math.dist((north, -east, up), (ref[0], ref[1], ref[2]))  # paper frame: x north, y west, z up
        if 3.0 <= s["t"] < 4.0:
            hover = max(hover, error)
        elif s["t"] >= 4.0:
            circle = max(circle, error)
    east, north, up = states[-1]["x"]
    assert up == pytest.approx(1.0, abs=0.05)
    assert math.hypot(north + 0.5, east) == pytest.approx(0.5, abs=0.05)  # on the circle around (-0.5, 0)
    assert hover < 0.05 and circle < 0.05
    metrics = json.loads((tmp_path / "fly.json").read_text())["controllers"]["nlesoppftc"]
    assert not metrics["diverged"]


def test_losing_the_simulator_ends_the_flight_with_a_clear_message(tmp_path):
    port = _free_port()
    sim = _start_rotorpy(port, 60.0, tmp_path / "rotorpy.jsonl")
    flight = None
    try:
        flight = subprocess.Popen([sys.executable, "-m", "quadftc", "fly", "--link", "px4-sim", "--connect",
                                   f"tcp:127.0.0.1:{port}", "--airframe", "rotorpy-px4", "--trajectory", "hover",
                                   "--duration", "60", "--timeout", "30"],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 30
        log = tmp_path / "rotorpy.jsonl"
        while time.monotonic() < deadline and not (log.exists() and log.stat().st_size > 2000):
            time.sleep(0.2)
        sim.kill()
        sim.wait()
        _, err = flight.communicate(timeout=60)  # a hang fails here: the link times out after 5 s of silence
    finally:  # a failed wait leaves neither running
        for p in (sim, flight):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    assert flight.returncode == 2
    assert "simulator" in err and "Traceback" not in err


def test_no_simulator_is_reported_clearly():
    port = _free_port()
    result = subprocess.run([sys.executable, "-m", "quadftc", "fly", "--link", "px4-sim", "--connect",
                             f"tcp:127.0.0.1:{port}", "--airframe", "rotorpy-px4", "--timeout", "1"],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2
    assert "no simulator listening" in result.stderr and "Traceback" not in result.stderr


def test_a_non_finite_command_reaches_the_simulator_as_motors_off_counted():
    """A diverged controller (or a simulator's NaN state) must not put NaN into the simulator's
    physics: jMAVSim and others take HIL_ACTUATOR_CONTROLS as they come."""
    from quadftc.common.mavlink.codec import mavlink
    from quadftc.link.px4sim import Px4SimLink

    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(1)
        link = Px4SimLink(f"tcp:127.0.0.1:{listener.getsockname()[1]}", load_airframe("jmavsim"),
                          state_interval_us=4000)
        conn, _ = listener.accept()
        try:
            link.send_command(4000, math.nan, 0.0, 0.0, 0.0)
            link.send_command(8000, 1e9, 0.0, 0.0, 0.0)  # beyond every rotor: clipped to the maximum
            parser, controls = mavlink.MAVLink(None), []
            conn.settimeout(30.0)
            while len(controls) < 2:
                controls += [m for m in parser.parse_buffer(conn.recv(65536)) or []
                             if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
        finally:
            conn.close()
            link.close()
    assert [m.time_usec for m in controls] == [4000, 8000]
    assert list(controls[0].controls[:4]) == [0.0] * 4 and list(controls[1].controls[:4]) == [1.0] * 4
    assert link.saturated == 8


def test_quaternion_and_airframe_conventions():
    # yaw of 90 degrees (facing east) about NED down
    half = math.sqrt(0.5)
    roll, pitch, yaw = quaternion_to_euler(half, 0.0, 0.0, half)
    assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-12) and yaw == pytest.approx(math.pi / 2)
    af = load_airframe("rotorpy-px4")
    assert [r.output for r in af.rotors] == [0, 1, 2, 3]
    assert af.simulator.command == "speed" and af.simulator.body_rates == "flu"
    jm = load_airframe("jmavsim")
    assert jm.simulator.command == "thrust" and jm.simulator.altitude == "ned_z" and jm.thrust_max == 16.0


def _px4_vehicle(airframe: str = "jmavsim"):
    from mavlink_helpers import VehicleProcess

    port = _free_port()
    return VehicleProcess("--px4-sim", f"tcpin:127.0.0.1:{port}", "--telemetry-rate", "250", airframe=airframe), port


def _fly_px4(port: int, airframe: str, tmp_path, name: str) -> dict:
    out = tmp_path / f"{name}.json"
    result = subprocess.run([sys.executable, "-m", "quadftc", "fly", "--link", "px4-sim", "--connect",
                             f"tcp:127.0.0.1:{port}", "--airframe", airframe, "--trajectory", "takeoff-circle",
                             "--duration", "10", "--json", str(out), "--quiet"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return json.loads(out.read_text())["controllers"]["nlesoppftc"]


def test_a_truth_log_on_a_full_disk_is_counted_and_the_px4_sim_flight_goes_on(tmp_path):
    """/dev/full fails every write with ENOSPC: the flight flies to its end and the vehicle's stats
    line says what the truth log lost (the error used to end the flight as a lost connection,
    then kill the process from its close)."""
    port = _free_port()
    from mavlink_helpers import VehicleProcess

    vehicle = VehicleProcess("--px4-sim", f"tcpin:127.0.0.1:{port}", "--telemetry-rate", "250",
                             "--truth-log", "/dev/full", airframe="jmavsim")
    try:
        result = subprocess.run([sys.executable, "-m", "quadftc", "fly", "--link", "px4-sim", "--connect",
                                 f"tcp:127.0.0.1:{port}", "--airframe", "jmavsim", "--trajectory", "hover",
                                 "--duration", "1", "--json", str(tmp_path / "f.json"), "--quiet"],
                                capture_output=True, text=True, timeout=120)
    finally:
        stats = vehicle.stats()
    assert result.returncode == 0, result.stderr
    assert stats["truth_log_failed"] == "/dev/full: No space left on device"
    assert stats["truth_log_dropped"] >= 250  # a row a sample, one second of them at least
    assert stats["sim_time"] >= 1.0


@pytest.mark.slow
def test_the_same_link_flies_sim_vehicles_px4_api_server_with_a_fault_mid_flight(tmp_path):
    """jMAVSim's conventions (thrust commands, NED z in the altitude field) served by our vehicle."""
    from mavlink_helpers import connected_ground_link

    clean_vehicle, port = _px4_vehicle()
    try:
        clean = _fly_px4(port, "jmavsim", tmp_path, "clean")
    finally:
        clean_vehicle.stop()
    faulty_vehicle, port = _px4_vehicle()
    try:
        link = connected_ground_link(faulty_vehicle)  # the fault goes in over MAVLink, on the UDP hub
        link.set_params({"SIM_MOT1_TYPE": 1.0, "SIM_MOT1_VAL": 0.3, "SIM_MOT1_START": 6.0})
        link.close()
        faulty = _fly_px4(port, "jmavsim", tmp_path, "faulty")
    finally:
        stats = faulty_vehicle.stats()
    for m in (clean, faulty):
        assert not m["diverged"]
        assert max(m["rmse"]["x"], m["rmse"]["y"], m["rmse"]["z"]) < 0.05
    # the 30 % loss of motor 1 from 6 s changed the flight (the observer then carries the difference)
    assert abs(clean["energy"]["U1"] - faulty["energy"]["U1"]) > 1e-3 or \
        abs(clean["itae"]["phi"] - faulty["itae"]["phi"]) > 1e-3
    assert stats["param_sets"] == 3 and stats["sim_time"] >= 10.0
