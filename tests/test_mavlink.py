"""sim-vehicle and quadftc fly as real processes over UDP on 127.0.0.1 (free ports)."""

from __future__ import annotations

import fcntl
import json
import math
import os
import random
import socket
import struct
import subprocess
import sys
import termios
import threading
import time

import pytest

from mavlink_helpers import connected_ground_link, drive_lockstep, run_fly, wait_for, wait_sample, wait_text
from quadftc.flight import fly as fly_inprocess
from quadftc.common.frames import euler_to_quaternion
from quadftc.common.mavlink import conventions as conv
from quadftc.common.mavlink.codec import Encoder, mavlink
from quadftc.common.mavlink.conventions import params_for_faults
from quadftc.scenario import load_scenario, scenario_from_dict

HOVER = 1.2 * 9.8 / 16.0  # hover thrust of the paper airframe as a fraction of QF_THR_MAX


# --- sign conventions end to end ----------------------------------------------------------------------

@pytest.mark.parametrize("controls,field,direction", [
    ([0.0, 0.0, 0.0, HOVER * 1.2], "z", -1),      # more than hover thrust: NED z decreases (climbs)
    ([0.002, 0.0, 0.0, HOVER], "roll", +1),       # positive roll torque: roll increases
    ([0.0, 0.002, 0.0, HOVER], "pitch", +1),      # positive pitch torque (FRD): pitch increases
    ([0.0, 0.0, 0.01, HOVER], "yaw", +1),         # positive yaw torque: yaw increases
])
def test_sign_conventions(vehicle, controls, field, direction):
    v = vehicle("--armed", "--initial", "0", "0", "-10")  # in the air: on the ground the gear holds it level
    link = connected_ground_link(v)
    first = wait_sample(link)
    pos, att = drive_lockstep(link, controls, 300)
    start = getattr(first[0] if field == "z" else first[1], field)
    end = getattr(pos if field == "z" else att, field)
    assert att.time_boot_ms >= 250
    assert direction * (end - start) > 1e-4
    link.close()


@pytest.mark.parametrize("controls,field", [([0.0, 0.0, 0.01, HOVER], "yaw"), ([0.002, 0.0, 0.0, HOVER], "roll")])
def test_attitude_telemetry_is_wrapped_to_pi(vehicle, controls, field):
    """A steady torque turns the vehicle past pi (100 m up, off the ground): ATTITUDE stays in
    [-pi, pi] and jumps by 2 pi where the angle crosses it; the quaternion agrees."""
    v = vehicle("--armed", "--initial", "0", "0", "-100")
    link = connected_ground_link(v)
    angles, quaternions = [], {}
    last = -1
    while len(angles) < 2500:
        msgs = link.receive(1.0)
        for msg in msgs:
            if msg.get_type() == "ATTITUDE_QUATERNION":
                quaternions[msg.time_boot_ms] = (msg.q1, msg.q2, msg.q3, msg.q4)
            elif msg.get_type() == "ATTITUDE" and msg.time_boot_ms > last:
                last = msg.time_boot_ms
                angles.append((msg.time_boot_ms, msg.roll, msg.pitch, msg.yaw))
                link.send(mavlink.MAVLink_set_actuator_control_target_message(
                    msg.time_boot_ms * 1000, 0, 1, 1, list(controls) + [0.0] * 4))
    link.close()
    k = {"roll": 1, "yaw": 3}[field]
    assert all(-math.pi <= a[i] <= math.pi for a in angles for i in (1, 2, 3))
    turned = sum(math.remainder(b[k] - a[k], 2 * math.pi) for a, b in zip(angles, angles[1:]))
    assert turned > 1.5 * math.pi  # it went round through +-pi
    assert any(abs(b[k] - a[k]) > 6.0 for a, b in zip(angles, angles[1:]))  # the wrap
    ms, roll, pitch, yaw = angles[-1]
    assert abs(sum(a * b for a, b in zip(quaternions[ms], euler_to_quaternion(roll, pitch, yaw)))) == pytest.approx(1.0)


def test_a_yaw_that_crosses_pi_flies_the_same_over_udp(vehicle, tmp_path):
    """Yaw from 3.0 to -3.0 rad the short way, through pi: in process the truth's yaw is continuous
    (3.28 rad at the end), over MAVLink it is reported wrapped (-3.0); the controller's wrapped
    yaw error makes the two flights the same."""
    step = {"start": [0.0, 0.0, 1.0, 3.0], "target": [0.0, 0.0, 1.0, -3.0], "at": 3.0}
    scenario = scenario_from_dict({"name": "yaw-through-pi", "trajectory": {"name": "step", **step}, "duration": 6.0})
    local = fly_inprocess(scenario, "nlesoppftc")
    assert max(local.log.column("psi")) > math.pi + 0.1
    out = tmp_path / "fly.json"
    result = run_fly(vehicle(), "--trajectory", "step", "--trajectory-params", json.dumps(step), "--duration", "6",
                     "--json", str(out), "--quiet")
    assert result.returncode == 0, result.stderr
    over_udp = json.loads(out.read_text())["controllers"]["nlesoppftc"]
    for group in ("itae", "rmse", "energy"):
        for key, value in local.metrics[group].items():
            assert over_udp[group][key] == pytest.approx(value, rel=2e-3, abs=1e-6), (group, key)


# --- lockstep over UDP == in process -----------------------------------------------------------------

@pytest.mark.slow
def test_lockstep_flight_matches_in_process_flight(vehicle, tmp_path):
    scenario = load_scenario("case3")
    v = vehicle()
    link = connected_ground_link(v)
    link.set_params(params_for_faults(scenario.fault_specs))
    link.close()
    out = tmp_path / "fly.json"
    result = run_fly(v, "--controller", "nlesoppftc", "--duration", "10", "--json", str(out), "--quiet")
    assert result.returncode == 0, result.stderr
    over_udp = json.loads(out.read_text())["controllers"]["nlesoppftc"]
    local = fly_inprocess(scenario, "nlesoppftc", "tuned", True, duration=10.0).metrics
    assert over_udp["duration"] == pytest.approx(local["duration"], abs=1e-9)
    for group in ("itae", "rmse", "energy"):
        for key, value in local[group].items():
            assert over_udp[group][key] == pytest.approx(value, rel=2e-3, abs=1e-6), (group, key)
    assert v.stats()["commands_applied"] == 10000


def _tlog_message_ids(path) -> list[int]:
    """The message id of every record of a .tlog (8-byte stamp, then one MAVLink 2 frame)."""
    data, ids, i = path.read_bytes(), [], 0
    while i < len(data):
        frame = data[i + 8:]
        ids.append(frame[7] | frame[8] << 8 | frame[9] << 16)
        i += 8 + 12 + frame[1] + (13 if frame[2] & 1 else 0)
    return ids


def test_a_spinning_lockstep_loop_flies_the_same_flight(vehicle, tmp_path):
    """--spin-us on both processes changes how they wait, not what they fly: the metrics are
    bit-identical to the blocking loop's. And quadftc fly stops the ATTITUDE_QUATERNION it never
    reads (its vehicle's log holds at most the one of the sample before it connected)."""
    flights = {}
    for spin in ("0", "200"):
        log = tmp_path / f"vehicle-{spin}.tlog"
        v = vehicle("--spin-us", spin, "--log", str(log))
        out = tmp_path / f"fly-{spin}.json"
        result = run_fly(v, "--trajectory", "circle", "--duration", "3", "--spin-us", spin, "--json", str(out),
                         "--quiet")
        assert result.returncode == 0, result.stderr
        stats = json.loads(result.stdout.strip().splitlines()[-1][len("stats: "):])
        assert stats["samples"] == 3000
        v.stop()
        flights[spin] = json.loads(out.read_text())["controllers"]["nlesoppftc"]
        ids = _tlog_message_ids(log)
        assert ids.count(mavlink.MAVLINK_MSG_ID_ATTITUDE) >= 3000
        assert ids.count(mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION) <= 1
    assert flights["200"] == flights["0"]


def _fly_in_process(server, airframe, duration: float, spin: float = 0.0, after_setup=lambda: None):
    """quadftc fly's node (NLESOPPFTC, hover) set up and flown against ``server`` (a
    sim_vehicle.server.VehicleServer, run in a thread) for ``duration`` s; returns the node."""
    import threading

    from quadftc.control.registry import build_controller
    from quadftc.link.mavlink import VehicleLink
    from quadftc.node import ControllerNode
    from quadftc.reference import make_trajectory

    runner = threading.Thread(target=server.run, daemon=True)
    runner.start()
    link = VehicleLink(f"udpout:127.0.0.1:{server.address[1]}")
    link.spin = spin
    node = ControllerNode(link, build_controller("nlesoppftc", airframe), make_trajectory("hover"), duration, airframe,
                          diag_rate=0.0, log_rate=0.0)
    try:
        node.setup()
        after_setup()
        node.run()
    finally:
        node.finish()
        server.stop()
        runner.join(timeout=30)
    return node


def test_a_vehicle_that_never_acknowledges_the_quaternion_interval_is_still_flown(monkeypatch, paper_airframe):
    """Turning ATTITUDE_QUATERNION off at set-up saves work, nothing more: a vehicle that never
    answers that MAV_CMD_SET_MESSAGE_INTERVAL (its COMMAND_ACKs lost) is flown all the same, the
    quaternion skipped unread."""
    from sim_vehicle.server import VehicleServer
    from sim_vehicle.vehicle import Vehicle

    on_command = VehicleServer.HANDLERS[mavlink.MAVLINK_MSG_ID_COMMAND_LONG]

    def no_answer_to_intervals(server, msg, address):
        if msg.command != mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            on_command(server, msg, address)

    monkeypatch.setitem(VehicleServer.HANDLERS, mavlink.MAVLINK_MSG_ID_COMMAND_LONG, no_answer_to_intervals)
    node = _fly_in_process(VehicleServer(Vehicle(paper_airframe, dt=1e-3), ("127.0.0.1", 0)), paper_airframe, 0.2)
    assert node.samples == 200 and not node.metrics.result()["diverged"]


def test_quadftc_fly_spins_in_lockstep_only(monkeypatch, paper_airframe):
    """--spin-us is a lockstep option, as for sim-vehicle: with a real-time vehicle the samples come
    a period apart, and a busy wait before each receive only burns a core (quadftc fly --spin-us
    10000 at 250 Hz used 4.3 s of CPU in 4 s, 0.5 s without), so the node never spins there."""
    import quadftc.link.mavlink as link_module
    from sim_vehicle.server import VehicleServer
    from sim_vehicle.vehicle import Vehicle

    spins = []
    spin_receive = link_module.spin_receive
    monkeypatch.setattr(link_module, "spin_receive", lambda *args: spins.append(args) or spin_receive(*args))
    server = VehicleServer(Vehicle(paper_airframe, dt=1e-3), ("127.0.0.1", 0), mode="realtime", telemetry_rate=100.0)
    # (the set-up's first exchanges come before the vehicle's mode is known)
    node = _fly_in_process(server, paper_airframe, 0.3, spin=0.01, after_setup=spins.clear)
    # flown on samples that came (a starved process drains to the newest: skipped, not flown)
    assert node.realtime and node.samples >= 1 and node.samples + node.skipped_samples >= 10
    assert spins == []


def test_spin_receive_reads_a_waiting_datagram_and_gives_up_without_one():
    from quadftc.common.mavlink.codec import spin_receive, udp_socket

    sock, sender = udp_socket("127.0.0.1", 0), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.bind(("127.0.0.1", 0))
    assert spin_receive(sock, 0.001) is None
    sender.sendto(b"x", sock.getsockname())
    assert spin_receive(sock, 5.0) == (b"x", sender.getsockname())  # (returns as soon as it is there)
    assert spin_receive(sock, 0.0) is None  # it was read: nothing is left
    sender.sendto(b"y", sock.getsockname())
    sender.sendto(b"z", sock.getsockname())
    assert spin_receive(sock, 0.0)[0] == b"y"  # one at a time, in order, even with no time to wait
    assert sock.recv(16) == b"z"
    sock.close()
    sender.close()


# --- parameters ----------------------------------------------------------------------------------------

def _mavutil(port):
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=250, source_component=190)
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert conn.wait_heartbeat(timeout=10) is not None
    return conn


def _read(conn, name, timeout=3.0):
    conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=timeout,
                          condition=f"PARAM_VALUE.param_id == '{name}'")
    assert msg is not None, name
    return msg.param_value


def test_parameter_protocol_round_trips(vehicle):
    v = vehicle()
    conn = _mavutil(v.port)
    conn.mav.param_request_list_send(1, 1)
    names = set()
    deadline = time.monotonic() + 5
    while len(names) < len(conv.PARAMS) and time.monotonic() < deadline:
        msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=1)
        if msg:
            names.add(msg.param_id)
            assert msg.param_count == len(conv.PARAMS)
    assert names == set(conv.PARAM_BY_NAME)
    assert _read(conn, "QF_THR_MAX") == pytest.approx(16.0)

    other = connected_ground_link(v)  # a second peer sees the broadcast of the change
    conn.mav.param_set_send(1, 1, b"SIM_D_Z", -3.5, mavlink.MAV_PARAM_TYPE_REAL32)
    echo = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3, condition="PARAM_VALUE.param_id == 'SIM_D_Z'")
    assert echo.param_value == pytest.approx(-3.5)
    seen, deadline = [], time.monotonic() + 3.0
    while not seen and time.monotonic() < deadline:  # telemetry (a re-sent sample) may come first
        seen = [m for m in other.receive(0.1) if m.get_type() == "PARAM_VALUE" and m.param_id == "SIM_D_Z"]
    assert seen and seen[0].param_value == pytest.approx(-3.5)
    assert _read(conn, "SIM_D_Z") == pytest.approx(-3.5)

    for name, bad in (("SIM_D_Z", math.nan), ("SIM_CF1_EN", 7.0), ("QF_THR_MAX", 99.0), ("SIM_S_ROLL_DROP", 2.0)):
        before = _read(conn, name)
        conn.mav.param_set_send(1, 1, name.encode(), bad, mavlink.MAV_PARAM_TYPE_REAL32)
        reply = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3, condition=f"PARAM_VALUE.param_id == '{name}'")
        assert reply.param_value == pytest.approx(before) or (math.isnan(before) and math.isnan(reply.param_value))
    conn.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    text = conn.recv_match(type="STATUSTEXT", blocking=True, timeout=3)
    assert text is not None and "unknown parameter" in text.text
    other.close()
    conn.close()
    stats = v.stats()
    assert stats["param_rejected"] >= 5 and stats["param_sets"] >= 1


def test_fault_parameters_change_the_plant(vehicle):
    v = vehicle("--armed", "--initial", "0", "0", "-10")  # in the air, so that it can fall and tilt
    link = connected_ground_link(v)
    link.set_params({"SIM_CF1_EN": 1.0, "SIM_CF1_TAU": 0.5})  # half the thrust
    first = wait_sample(link)
    pos, _ = drive_lockstep(link, [0.0, 0.0, 0.0, HOVER], 200)
    # with half of hover thrust the vehicle accelerates down at about g/2
    t = (pos.time_boot_ms - first[0].time_boot_ms) / 1000.0
    assert pos.vz == pytest.approx(0.5 * 9.8 * t, rel=0.05)
    link.close()


# --- MAV_CMD_INJECT_FAILURE and other commands -----------------------------------------------------------

def test_inject_failure_is_acked_and_changes_the_plant(vehicle):
    v = vehicle("--armed", "--initial", "0", "0", "-10")  # in the air, so that it can fall and tilt
    link = connected_ground_link(v)
    result = link.command(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_OFF, 1)
    assert result == mavlink.MAV_RESULT_ACCEPTED
    assert link.fetch_params()["SIM_MOT1_TYPE"] == 3.0
    first = wait_sample(link)
    _, att = drive_lockstep(link, [0.0, 0.0, 0.0, HOVER], 200)
    assert att.pitch < first[1].pitch - 1e-3  # the front motor is off: the nose drops

    cases = [
        ((mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SYSTEM_BATTERY, mavlink.FAILURE_TYPE_OFF, 0), mavlink.MAV_RESULT_UNSUPPORTED),
        ((mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_OFF, 9), mavlink.MAV_RESULT_DENIED),
        ((mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_DELAYED, 1), mavlink.MAV_RESULT_UNSUPPORTED),
        ((mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SENSOR_GYRO, mavlink.FAILURE_TYPE_STUCK, 0), mavlink.MAV_RESULT_ACCEPTED),
        ((mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_OK, 0), mavlink.MAV_RESULT_ACCEPTED),
        ((31999,), mavlink.MAV_RESULT_UNSUPPORTED),
        ((mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION), mavlink.MAV_RESULT_ACCEPTED),
        ((mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 10000), mavlink.MAV_RESULT_ACCEPTED),
    ]
    for args, expected in cases:
        assert link.command(*args) == expected, args
    params = link.fetch_params()
    assert params["SIM_S_P_FRZ"] == 1.0 and params["SIM_MOT1_TYPE"] == 0.0
    link.close()


# --- hostile input -----------------------------------------------------------------------------------------

def _hostile_datagrams(seed: int):
    rng = random.Random(seed)
    enc = Encoder(77, 1)
    good = enc.pack(mavlink.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0))
    nan_cmd = enc.pack(mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [math.nan] * 8))
    unknown = bytes([0xFD, 2, 0, 0, 0, 77, 1, 0x60, 0xEA, 0, 1, 2, 0, 0])  # msgid 60000
    out = []
    for _ in range(60):
        flipped = bytearray(good)
        flipped[rng.randrange(len(flipped))] ^= 1 << rng.randrange(8)
        out += [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))), good[: rng.randrange(1, len(good))],
                bytes(flipped), nan_cmd, unknown]
    return out


def test_garbage_and_nan_do_not_stop_either_process(vehicle, tmp_path):
    v = vehicle()
    out = tmp_path / "fly.json"
    cmd = [sys.executable, "-m", "quadftc", "fly", "--connect", v.address, "--trajectory", "hover",
           "--duration", "4", "--json", str(out)]
    flight = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = flight.stdout.readline()
        controller_port = int(first.split(" -> ")[0].rsplit(":", 1)[1])
        hostile = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        hostile.bind(("127.0.0.1", 0))
        for data in _hostile_datagrams(seed=5):
            hostile.sendto(data, ("127.0.0.1", v.port))
            hostile.sendto(data, ("127.0.0.1", controller_port))
            time.sleep(0.002)
        hostile.close()
        stdout, stderr = flight.communicate(timeout=120)
    finally:
        if flight.poll() is None:
            flight.kill()
    assert flight.returncode == 0, stderr
    fly_stats = json.loads(stdout.strip().splitlines()[-1][len("stats: "):])
    assert fly_stats["foreign_datagrams"] > 0 and fly_stats["bad_frames"] > 0
    stats = v.stats()
    assert stats["bad_frames"] > 0 and stats["bad_commands"] > 0 and stats["unknown_ids"] > 0
    metrics = json.loads(out.read_text())["controllers"]["nlesoppftc"]
    hover = load_scenario("case1")
    clean = fly_inprocess(hover.__class__(**{**hover.__dict__, "trajectory_spec": {"name": "hover"}}),
                          "nlesoppftc", "tuned", True, duration=4.0).metrics
    assert not metrics["diverged"]
    for key, value in clean["itae"].items():
        assert metrics["itae"][key] == pytest.approx(value, rel=2e-3, abs=1e-6), key


# --- watchdog --------------------------------------------------------------------------------------------------

def _wait_diagnostics(link, timeout):
    """The controller's DEBUG_FLOAT_ARRAY, routed by the vehicle: proof that it is flying."""
    return wait_for(link, lambda m: m.get_type() == "DEBUG_FLOAT_ARRAY" and m.name == conv.DIAG_NAME,
                     "controller diagnostics", timeout)


def test_watchdog_failsafe_and_a_restarted_controller_takes_over(vehicle):
    v = vehicle("--mode", "realtime", "--armed", "--telemetry-rate", "250", "--failsafe-timeout", "1.0")
    watcher = connected_ground_link(v)
    cmd = [sys.executable, "-m", "quadftc", "fly", "--connect", v.address, "--trajectory", "hover",
           "--trajectory-params", '{"z": 5.0}', "--duration", "600", "--quiet"]
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    second = None
    try:
        _wait_diagnostics(watcher, 20)
        # 3 m up: the land failsafe takes 6 s to come down, time enough for the second controller
        wait_for(watcher, lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -3.0, "a climb to 3 m", 20)
        first.kill()
        first.wait(timeout=10)
        wait_text(watcher, "failsafe", 5)
        beat = wait_for(watcher, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, "heartbeat", 3)
        assert beat.system_status == mavlink.MAV_STATE_CRITICAL
        second = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        wait_text(watcher, "commands resumed", 20)
        _wait_diagnostics(watcher, 5)
    finally:
        for p in (first, second):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=10)
        watcher.close()
    stats = v.stats()
    # at least the one the kill caused: the watchdog counts wall-clock silences, and a loaded
    # machine can stall a live controller past the timeout too (seen: 2)
    assert stats["failsafes"] >= 1 and stats["commands_applied"] > 100


# --- the tools around the processes --------------------------------------------------------------------------

def test_fly_reports_a_missing_vehicle_clearly():
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))  # a port nobody answers on
    port = silent.getsockname()[1]
    try:
        result = subprocess.run([sys.executable, "-m", "quadftc", "fly", "--connect", f"udpout:127.0.0.1:{port}",
                                 "--timeout", "1"], capture_output=True, text=True, timeout=30)
    finally:
        silent.close()
    assert result.returncode == 2
    assert "no heartbeat" in result.stderr and "Traceback" not in result.stderr


@pytest.mark.slow
def test_demo_writes_tlogs_that_mavlogdump_reads(tmp_path):
    out = tmp_path / "demo"
    result = subprocess.run([sys.executable, "-m", "quadftc", "demo", "--duration", "2", "--out", str(out)],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "itae z" in result.stdout and "nlesoppftc" in result.stdout and "smcftc" in result.stdout
    lines = result.stdout.splitlines()  # progress: each flight is announced before it flies
    assert lines.index("smcftc: flying case3 over MAVLink (sim-vehicle and quadftc fly in lockstep) ...") > \
        next(k for k, line in enumerate(lines) if line.startswith("nlesoppftc: flown over MAVLink in"))
    doc = json.loads((out / "demo.json").read_text())
    assert set(doc["controllers"]) == {"nlesoppftc", "smcftc"}
    for name in ("nlesoppftc", "smcftc"):
        rows = (out / f"{name}.csv").read_text().splitlines()
        assert rows[0].startswith("t,x,y,z") and len(rows) > 150
        dump = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types",
                               "ATTITUDE,SET_ACTUATOR_CONTROL_TARGET,PARAM_VALUE", str(out / f"{name}.tlog")],
                              capture_output=True, text=True, timeout=120)
        assert dump.returncode == 0, dump.stderr
        assert dump.stdout.count("ATTITUDE {") > 1000
        assert dump.stdout.count("SET_ACTUATOR_CONTROL_TARGET {") > 1000
        assert "SIM_CF1_EN" in dump.stdout  # the faults set over MAVLink are in the log


def test_message_interval_is_per_peer(vehicle):
    v = vehicle("--mode", "realtime", "--armed", "--telemetry-rate", "200")
    slow, other = connected_ground_link(v), connected_ground_link(v)
    assert slow.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, -1) == \
        mavlink.MAV_RESULT_ACCEPTED
    assert slow.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 50000) == \
        mavlink.MAV_RESULT_ACCEPTED  # 20 Hz
    # judged on the vehicle's clock (time_boot_ms of what each peer got), not on how much wall time passed
    stamps = {"slow": {"ATTITUDE": [], "ATTITUDE_QUATERNION": []}, "other": {"ATTITUDE": [], "ATTITUDE_QUATERNION": []}}
    deadline = time.monotonic() + 60
    while len(stamps["slow"]["ATTITUDE"]) < 10 or len(stamps["other"]["ATTITUDE_QUATERNION"]) < 100:
        assert time.monotonic() < deadline, {k: {m: len(v) for m, v in d.items()} for k, d in stamps.items()}
        for name, link in (("slow", slow), ("other", other)):
            for msg in link.receive(0.01):
                if msg.get_type() in stamps[name]:
                    stamps[name][msg.get_type()].append(msg.time_boot_ms)
    # the first ATTITUDE the slow peer got may predate its SET_MESSAGE_INTERVAL's effect
    slow_steps = {b - a for a, b in zip(stamps["slow"]["ATTITUDE"][1:], stamps["slow"]["ATTITUDE"][2:])}
    other_steps = {b - a for a, b in zip(stamps["other"]["ATTITUDE"], stamps["other"]["ATTITUDE"][1:])}
    assert stamps["slow"]["ATTITUDE_QUATERNION"] == []
    assert min(slow_steps) == 50 and all(step % 50 == 0 for step in slow_steps), slow_steps  # 20 Hz
    assert min(other_steps) == 5, other_steps  # 200 Hz, untouched by the other peer's request
    slow.close()
    other.close()


def test_schedule_events_take_effect_at_their_simulated_time(vehicle, tmp_path):
    """A fault schedule run by quadftc fly equals the same faults in process, to float32 noise."""
    v = vehicle()
    schedule = {"events": [{"t": 1.0, "set": {"SIM_CF1_EN": 1, "SIM_CF1_TAU": 0.3, "SIM_CF1_START": 0.0}},
                           {"t": 1.5, "inject": {"unit": mavlink.FAILURE_UNIT_SYSTEM_MOTOR,
                                                 "type": mavlink.FAILURE_TYPE_WRONG, "instance": 2}}]}
    out = tmp_path / "fly.json"
    result = run_fly(v, "--trajectory", "hover", "--duration", "3", "--schedule", json.dumps(schedule),
                     "--json", str(out), "--quiet")
    assert result.returncode == 0, result.stderr
    doc = json.loads(out.read_text())
    assert [(e["sim_time"], e["result"]) for e in doc["events"]] == [(1.0, "accepted"), (1.5, "MAV_RESULT_ACCEPTED")]
    base = load_scenario("case1")
    same = base.__class__(**{**base.__dict__, "trajectory_spec": {"name": "hover"}, "fault_specs": [
        {"kind": "channel", "channel": "thrust", "tau": 0.3, "start": 1.0},
        {"kind": "motor", "motor": 2, "type": "loe", "value": 0.5, "start": 1.5}]})
    local = fly_inprocess(same, "nlesoppftc", "tuned", True, duration=3.0).metrics
    over_udp = doc["controllers"]["nlesoppftc"]
    for key, value in local["itae"].items():
        assert over_udp["itae"][key] == pytest.approx(value, rel=2e-3, abs=1e-6), key
    clean = fly_inprocess(base.__class__(**{**base.__dict__, "trajectory_spec": {"name": "hover"}}),
                          "nlesoppftc", "tuned", True, duration=3.0).metrics
    assert abs(clean["itae"]["phi"] - local["itae"]["phi"]) > 1e-4  # the faults did change the flight


@pytest.mark.slow
def test_a_fault_set_before_or_scheduled_gives_the_same_flight(vehicle, tmp_path):
    """The same channel fault set before the flight (as quadftc demo does) or by the controller's
    schedule at t = 0 (as campaigns do) gives the same flight, bit for bit: either way the
    informed controller is told the float32 value the vehicle confirmed and applies."""
    fault = {"SIM_CF1_EN": 1.0, "SIM_CF1_TAU": 0.05, "SIM_CF1_TAU_A": 0.02, "SIM_CF1_TAU_W": 1.0}  # not float32 numbers
    flights = {}
    for how in ("before", "scheduled"):
        v = vehicle()
        if how == "before":
            link = connected_ground_link(v)
            link.set_params(fault)
            link.close()
        schedule = ["--schedule", json.dumps({"events": [{"t": 0.0, "set": fault}]})] if how == "scheduled" else []
        out = tmp_path / f"{how}.json"
        result = run_fly(v, "--trajectory", "hover", "--duration", "2", "--json", str(out), "--quiet", *schedule)
        assert result.returncode == 0, result.stderr
        flights[how] = json.loads(out.read_text())["controllers"]["nlesoppftc"]
    assert flights["scheduled"] == flights["before"]


def test_bad_schedule_and_gains_are_refused_clearly(vehicle):
    v = vehicle()
    for args, needle in ((["--schedule", '{"events": [{"t": 1, "set": {"SIM_NOPE": 1}}]}'], "unknown parameter"),
                         (["--schedule", '{"events": [{"t": -1, "set": {"SIM_CF1_EN": 1}}]}'], "events[0].t"),
                         (["--gains", '{"z": {"k9": 1}}'], "nlesoppftc.z.k9"),
                         (["--gains", "{not json"], "not valid JSON")):
        result = run_fly(v, *args, timeout=30)
        assert result.returncode == 2 and needle in result.stderr and "Traceback" not in result.stderr, result.stderr


def test_a_tlog_on_a_full_disk_warns_once_drops_and_closes(capfd):
    """/dev/full fails every write with ENOSPC: the writer's thread must not die with the records
    piling up in memory, nor close() raise (sim-vehicle closes its tlog before its stats line)."""
    from quadftc.common.mavlink.tlog import TlogWriter

    frame = Encoder(1, 1).pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    log = TlogWriter("/dev/full", flush_interval=0.01)
    log.write(frame)
    deadline = time.monotonic() + 30.0
    while not log.failed and time.monotonic() < deadline:
        time.sleep(0.01)
    assert log.failed == "/dev/full: No space left on device"
    for _ in range(1000):
        log.write(frame)
    log.close()  # no OSError
    assert log.records == 1001 and log.dropped == 1001 and len(log._buf) == 0
    assert capfd.readouterr().err.count("tlog: cannot write /dev/full: No space left on device") == 1


def _pipe_bytes(fd: int) -> int:
    """Bytes waiting in the pipe ``fd`` reads (FIONREAD)."""
    return struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0]


def test_a_tlog_on_a_hung_disk_caps_its_buffer_and_close_gives_up_on_the_write(tmp_path, capfd):
    """A FIFO nobody reads is a disk whose write does not return (once the pipe's buffer is full):
    the records beyond the buffer's cap are dropped and counted, and close() returns after its
    timeout instead of joining the hung write; what was still waiting is counted lost. Once the
    write returns (the FIFO read), the writer's thread writes nothing more and closes the file."""
    from quadftc.common.mavlink.tlog import TlogWriter

    fifo = tmp_path / "hung.tlog"
    os.mkfifo(fifo)
    reader = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)  # so that the writer's open returns
    frame = Encoder(1, 1).pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    capacity = fcntl.fcntl(reader, fcntl.F_SETPIPE_SZ, 4096)
    log = TlogWriter(fifo, flush_interval=0.01, buffer_limit=4096, close_timeout=0.2)
    deadline = time.monotonic() + 60.0
    while not _pipe_bytes(reader) and time.monotonic() < deadline:  # the flusher's first write
        log.write(frame)
        time.sleep(0.001)
    # then the buffer reaches its cap: whatever the flusher takes from now on (at least the cap's
    # 4096 bytes) cannot fit beside what waits in the pipe, and the write hangs
    while not log.dropped and time.monotonic() < deadline:
        log.write(frame)
    assert log.dropped and len(log._buf) <= 4096 + len(frame) + 8 and _pipe_bytes(reader) <= capacity
    closer = threading.Thread(target=log.close)
    closer.start()
    closer.join(60.0)
    assert not closer.is_alive(), "close() waited for the hung write"
    assert log.failed == f"{fifo}: a write did not return in 0.2 s"
    assert len(log._buf) == 0
    log.write(frame)  # after close: counted, not kept
    received = bytearray()
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:  # the disk comes back: read until the writer's thread closes the file
        try:
            chunk = os.read(reader, 1 << 16)
        except BlockingIOError:  # nothing waiting, the file still open
            time.sleep(0.01)
            continue
        if not chunk:  # end of file: closed, and everything it wrote read (the last write may land just before)
            break
        received += chunk
    os.close(reader)
    log._thread.join(60.0)
    assert not log._thread.is_alive() and log._fh.closed
    # every record is either in the file or counted: nothing is lost unsaid
    record = 8 + len(frame)
    assert len(received) % record == 0 and len(received) // record + log.dropped == log.records
    err = capfd.readouterr().err
    assert err.count("records are dropped (and counted) until it does") == 1
    assert err.count("a write did not return in 0.2 s") == 1


def test_a_tlog_keeps_every_record_it_is_given(tmp_path):
    from quadftc.common.mavlink.tlog import TlogWriter

    enc = Encoder(1, 1)
    log = TlogWriter(tmp_path / "v.tlog", flush_interval=0.01)
    for seq in range(300):
        log.write(enc.pack(mavlink.MAVLink_system_time_message(seq, seq)), stamp_s=seq)
    log.close()
    assert log.dropped == 0 and not log.failed
    assert _tlog_message_ids(tmp_path / "v.tlog") == [mavlink.MAVLINK_MSG_ID_SYSTEM_TIME] * 300


@pytest.mark.slow
def test_a_lockstep_vehicle_rebooted_mid_flight_ends_the_flight_as_restarted(vehicle, tmp_path):
    """A forced reboot starts the vehicle's clock again at 0: its samples, older than those flown,
    were skipped until the flight ended after 5 s as "no telemetry from the vehicle". The TIMESYNC
    answers (lockstep too) say what happened, once one stamped over 1 s of simulated time has come
    (paced at the wall clock's speed, 4 s of flight guarantee it: one request goes out a second)."""
    v = vehicle("--speed", "1")
    watcher = connected_ground_link(v)
    fly = subprocess.Popen([sys.executable, "-m", "quadftc", "fly", "--connect", v.address, "--trajectory", "hover",
                            "--duration", "3600", "--quiet", "--json", str(tmp_path / "f.json")],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_diagnostics(watcher, 30)
        wait_for(watcher, lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms > 4000, "4 s of flight", 60)
        force = mavlink.REBOOT_SHUTDOWN_CONDITIONS_FORCE
        assert watcher.command(mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1, 0, 0, 0, 0, force) == mavlink.MAV_RESULT_ACCEPTED
        out, err = fly.communicate(timeout=60)
    finally:
        if fly.poll() is None:
            fly.kill()
            fly.wait(timeout=10)
        watcher.close()
    assert fly.returncode == 2, err
    assert "(TIMESYNC): it restarted (rebooted?) mid-flight" in err and "no telemetry" not in err, err
    flight = json.loads((tmp_path / "f.json").read_text())
    assert not flight["complete"] and "restarted" in flight["incomplete_reason"]
