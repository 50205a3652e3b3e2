"""The control loop survives its transport: lost datagrams (lockstep), a slow controller (real
time), a paced lockstep. Real processes over UDP on 127.0.0.1; loss comes from a real proxy."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from mavlink_helpers import VehicleProcess, connected_ground_link, run_fly
from quadftc.common.airframe import load_airframe
from quadftc.control.registry import build_controller
from quadftc.common.mavlink import conventions as conv
from quadftc.common.mavlink.codec import DatagramParser, Encoder, HotFrames, mavlink
from quadftc.common.mavlink.conventions import params_for_faults
from quadftc.link.mavlink import VehicleLink
from quadftc.node import ControllerNode
from quadftc.reference import make_trajectory
from quadftc.scenario import load_scenario
from udp_proxy import LossyProxy


def fly_stats(result) -> dict:
    """The `stats:` line `quadftc fly` printed last."""
    return json.loads(result.stdout.strip().splitlines()[-1][len("stats: "):])


def case3_flight(tmp_path, name: str, proxy_rules: dict | None = None, duration: str = "20", vehicle_args=()):
    """Case 3 as the demo flies it (faults set over MAVLink before the flight), lockstep, through a
    LossyProxy with ``proxy_rules`` if given. Returns (metrics, fly stats, vehicle stats, proxy)."""
    scenario = load_scenario("case3")
    vehicle = VehicleProcess(*vehicle_args)
    proxy = None
    try:
        link = connected_ground_link(vehicle)
        link.set_params(params_for_faults(scenario.fault_specs))
        link.close()
        peer = vehicle if proxy_rules is None else LossyProxy(vehicle.port, **proxy_rules)
        proxy = None if proxy_rules is None else peer
        out = tmp_path / f"{name}.json"
        result = run_fly(peer, "--controller", "nlesoppftc", "--trajectory", scenario.trajectory_spec["name"],
                         "--duration", duration, "--json", str(out), "--quiet", timeout=300)
        assert result.returncode == 0, result.stderr
        metrics = json.loads(out.read_text())["controllers"]["nlesoppftc"]
    finally:
        if proxy is not None:
            proxy.close()
        vehicle_stats = vehicle.stats()
    return metrics, fly_stats(result), vehicle_stats, proxy


@pytest.fixture(scope="module")
def clean_case3(tmp_path_factory):
    return case3_flight(tmp_path_factory.mktemp("clean"), "clean")


# --- lockstep: a lost datagram costs a resend, never the flight -----------------------------------------

@pytest.mark.parametrize("rules", [
    {"drop_command": 1000},
    {"drop_sample": 1000},
    {"loss": 0.05, "seed": 7},
], ids=["1000th-command", "1000th-sample", "5%-both-ways"])
def test_lockstep_flight_through_a_lossy_proxy_equals_the_clean_flight(clean_case3, rules, tmp_path):
    clean, _, _, _ = clean_case3
    metrics, stats, vehicle_stats, proxy = case3_flight(tmp_path, "lossy", rules)
    assert metrics == clean  # every sample answered once, by the same controller state
    assert stats["samples"] == 20000
    if "drop_command" in rules:
        assert proxy.dropped_up == 1 and proxy.dropped_down == 0
        # the vehicle re-sent the sample whose command was lost, and got the same command again
        assert stats["repeated_samples"] >= 1
    elif "drop_sample" in rules:
        assert proxy.dropped_down == 1 and proxy.dropped_up == 0
    else:
        assert proxy.dropped_up > 500 and proxy.dropped_down > 500  # about 5 % of 20,000 each way
        assert stats["repeated_samples"] >= 1
    # the lost commands never reached the vehicle; the re-sent ones answered a waiting sample once
    assert vehicle_stats["commands_applied"] == 20000


# --- the node: one answer per sample, the same answer again, the newest sample first ------------------

class FakeVehicle:
    """A UDP socket playing the vehicle for one in-process ControllerNode: it sends hand-made
    samples and reads the node's commands, so the order of events is the test's, not a clock's."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(10.0)
        self.hot = HotFrames(Encoder(1, 1))
        self.parser = DatagramParser()
        airframe = load_airframe("paper")
        link = VehicleLink(f"udpout:127.0.0.1:{self.sock.getsockname()[1]}")
        self.node = ControllerNode(link, build_controller("nlesoppftc", airframe), make_trajectory("hover"),
                                   duration=0.5, airframe=airframe, diag_rate=0.0, log_rate=0.0)
        self.node.params = {"QF_TLM_HZ": 1000.0}
        self.node.limits = (airframe.thrust_max, *airframe.torque_max)

    def sample(self, ms: int, z: float = 0.0) -> None:
        data = (self.hot.pack(mavlink.MAVLink_local_position_ned_message, ms, 0.0, 0.0, z, 0.0, 0.0, 0.0)
                + self.hot.pack(mavlink.MAVLink_attitude_message, ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        self.sock.sendto(data, self.node.link.local_address)

    def command(self):
        """The next SET_ACTUATOR_CONTROL_TARGET the node sends (heartbeats skipped)."""
        while True:
            data, _ = self.sock.recvfrom(65535)
            for msg in self.parser.parse(data):
                if msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET":
                    return msg.time_usec, list(msg.controls)

    def close(self):
        self.node.link.close()
        self.sock.close()


def test_node_answers_the_newest_queued_sample_and_repeats_its_answer():
    fake = FakeVehicle()
    for ms in range(10):  # a backlog, queued before the node reads anything (different states)
        fake.sample(ms, z=-0.01 * ms)
    flight = threading.Thread(target=fake.node.run)
    flight.start()
    try:
        first = fake.command()
        fake.sample(9, z=-0.09)  # the vehicle re-sends sample 9: its command was lost
        again = fake.command()
        fake.sample(10, z=-0.1)
        after = fake.command()
        fake.sample(1000)  # past the end of the 0.5 s flight
        flight.join(10.0)
        assert not flight.is_alive()
    finally:
        fake.close()
    assert first[0] == 9000  # the newest of the backlog, not the oldest
    assert again == first  # the same command for the same sample, not a second controller step
    assert after[0] == 10000
    node = fake.node
    assert (node.skipped_samples, node.repeated_samples, node.samples) == (9, 1, 2)


# --- real time: a controller that fell behind acts on the present -------------------------------------

def _wait_for_diagnostics(link, timeout: float = 30.0) -> None:
    """Until the controller's DEBUG_FLOAT_ARRAY, routed by the vehicle, shows it is flying."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        link.heartbeat()
        for msg in link.receive(0.1):
            if msg.get_type() == "DEBUG_FLOAT_ARRAY" and msg.name == conv.DIAG_NAME:
                return
    raise AssertionError("the controller did not start flying")


def test_realtime_controller_stopped_for_a_while_skips_the_backlog():
    vehicle = VehicleProcess("--mode", "realtime", "--armed", "--failsafe", "hold")
    watcher = connected_ground_link(vehicle)
    fly = subprocess.Popen([sys.executable, "-m", "quadftc", "fly", "--connect", vehicle.address, "--trajectory",
                            "hover", "--duration", "4", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)
    try:
        _wait_for_diagnostics(watcher)
        for _ in range(2):  # the vehicle keeps publishing while the controller cannot run
            os.kill(fly.pid, signal.SIGSTOP)
            time.sleep(0.2)
            os.kill(fly.pid, signal.SIGCONT)
            time.sleep(0.2)
        stdout, stderr = fly.communicate(timeout=60)
    finally:
        if fly.poll() is None:
            fly.kill()
            fly.wait()
        watcher.close()
        vehicle_stats = vehicle.stats()
    assert fly.returncode in (0, 1), stderr
    stats = json.loads(stdout.strip().splitlines()[-1][len("stats: "):])
    # each stop left a backlog of samples; each was drained and only its newest answered
    assert stats["skipped_samples"] >= 2
    assert stats["samples"] + stats["skipped_samples"] <= vehicle_stats["samples"]
    assert vehicle_stats["commands_applied"] <= vehicle_stats["samples"] - stats["skipped_samples"]


def test_realtime_vehicle_handles_a_bounded_batch_per_tick():
    from sim_vehicle.server import RECEIVE_BATCH, VehicleServer
    from sim_vehicle.vehicle import Vehicle

    server = VehicleServer(Vehicle(load_airframe("paper"), dt=1e-3), ("127.0.0.1", 0), mode="realtime")
    flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    enc = Encoder(200, 1)
    try:
        for _ in range(3 * RECEIVE_BATCH):
            flood.sendto(enc.pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)), server.address)
        handled = []
        deadline = time.monotonic() + 10.0
        while sum(handled) < 3 * RECEIVE_BATCH and time.monotonic() < deadline:
            before = server.counters.datagrams
            server.receive(block=False)
            handled.append(server.counters.datagrams - before)
    finally:
        flood.close()
        server.close()
    assert sum(handled) == 3 * RECEIVE_BATCH
    assert max(handled) == RECEIVE_BATCH  # a backlog is worked off a batch per tick, never in one go


def test_a_failing_command_handler_is_answered_failed_and_the_vehicle_serves_on(monkeypatch):
    from sim_vehicle.server import VehicleServer
    from sim_vehicle.vehicle import Vehicle

    def broken(server, msg, address):
        raise KeyError("a bug in a handler")

    monkeypatch.setitem(VehicleServer.COMMANDS, mavlink.MAV_CMD_DO_SET_MODE, broken)
    server = VehicleServer(Vehicle(load_airframe("paper"), dt=1e-3), ("127.0.0.1", 0), mode="realtime")
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.05)
    enc, parser = Encoder(255, 190), DatagramParser()

    def ack_of(command: int, param1: float = 0.0):
        gcs.sendto(enc.pack(mavlink.MAVLink_command_long_message(1, 1, command, 0, param1, 0, 0, 0, 0, 0, 0)),
                   server.address)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            server.receive(block=False)
            try:
                data = gcs.recv(65536)
            except TimeoutError:
                continue
            for msg in parser.parse(data):
                if msg.get_type() == "COMMAND_ACK" and msg.command == command:
                    return msg.result
        raise AssertionError(f"no COMMAND_ACK for {command}")

    try:
        assert ack_of(mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_FAILED
        assert server.counters.command_failures == 1
        assert ack_of(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HEARTBEAT) == mavlink.MAV_RESULT_ACCEPTED
    finally:
        gcs.close()
        server.close()


# --- paced lockstep: the wall clock's pace, the same physics -------------------------------------------

def test_paced_lockstep_flies_the_unpaced_flight_no_faster_than_real_time(tmp_path):
    unpaced, unpaced_stats, unpaced_vehicle, _ = case3_flight(tmp_path, "unpaced", duration="2")
    paced, stats, vehicle_stats, _ = case3_flight(tmp_path, "paced", duration="2", vehicle_args=("--speed", "1"))
    assert paced == unpaced  # determinism: pacing only waits
    assert "speed" not in unpaced_vehicle and vehicle_stats["speed"] == 1.0
    assert vehicle_stats["real_time_factor"] <= 1.0
    assert stats["wall_s"] >= 1.9  # 2 s of simulated time at speed 1 cannot take less (load only slows it)


@pytest.mark.parametrize("args", [("--speed", "0"), ("--speed", "nan"), ("--speed", "-1"),
                                  ("--mode", "realtime", "--speed", "1")])
def test_bad_speed_is_refused_clearly(args):
    result = subprocess.run([sys.executable, "-m", "sim_vehicle", "--listen", "udpin:127.0.0.1:0", *args],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2
    assert "speed" in result.stderr and "Traceback" not in result.stderr


# --- the PX4 simulator API: a state that is no state is not flown, and its step still answered ---------

@pytest.mark.parametrize("quaternion", [(0.0, 0.0, 0.0, 0.0), (math.inf, 0.0, 0.0, 0.0), (1e-4, 0.0, 0.0, 0.0)],
                         ids=["zero", "infinite", "tiny"])
def test_a_px4_step_without_an_attitude_is_counted_and_answered_with_the_outputs_before(quaternion):
    """A zero quaternion used to be flown as pitch -90 degrees (an infinite one as a level vehicle).
    It is a bad sample; the lockstep simulator still gets an answer for its step, or it would wait."""
    from quadftc.link.px4sim import Px4SimLink
    from quadftc.node import Px4SimNode

    airframe, step, bad = load_airframe("jmavsim"), 4000, 2
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(1)
        link = Px4SimLink(f"tcp:127.0.0.1:{listener.getsockname()[1]}", airframe, state_interval_us=step)
        node = Px4SimNode(link, build_controller("nlesoppftc", airframe), make_trajectory("hover"), 5 * step / 1e6,
                          airframe, log_rate=0.0)
        flight = threading.Thread(target=node.run)
        conn, _ = listener.accept()
        conn.settimeout(30.0)
        flight.start()
        enc, parser, answers = Encoder(1, 200), mavlink.MAVLink(None), {}
        try:
            for k in range(6):  # steps 0..4 flown, step 5 ends the flight
                usec = k * step
                q = quaternion if k == bad else (1.0, 0.0, 0.0, 0.0)
                conn.sendall(enc.pack(mavlink.MAVLink_hil_state_quaternion_message(
                    usec, q, 0.0, 0.0, 0.0, 473977420, 85455940, 488000, 0, 0, 0, 0, 0, 0, 0, -1000))
                    + enc.pack(mavlink.MAVLink_hil_sensor_message(usec, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0, 0.2, 0.0,
                                                                    0.4, 1013.0, 0.0, 488.0, 20.0, 0)))
                while k < 5 and usec not in answers:
                    answers.update({m.time_usec: list(m.controls[:4]) for m in parser.parse_buffer(conn.recv(65536)) or []
                                    if m.get_type() == "HIL_ACTUATOR_CONTROLS"})
            flight.join(30.0)
            assert not flight.is_alive()
        finally:
            node._done = True
            flight.join(5.0)
            conn.close()
            link.close()
    assert sorted(answers) == [k * step for k in range(5)]
    assert answers[bad * step] == answers[(bad - 1) * step] and any(answers[0])  # the outputs of the step before
    assert node.bad_samples == 1 and node.samples == 4
