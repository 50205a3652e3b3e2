"""sim-vehicle's hub in process (sim_vehicle.server, .telemetry, .px4_server, .cli): what a request
gets and who gets it, the watchdog, handlers that fail, the end of the clock, which component a
message is for. Real UDP (and TCP) sockets on 127.0.0.1; the physics only moves when a test steps it."""

from __future__ import annotations

import copy
import math
import socket
import subprocess
import sys
import time

import pytest

from quadftc.common.airframe import load_airframe
from quadftc.common.mavlink.codec import DatagramParser, Encoder, mavlink
from sim_vehicle.server import MAX_BOOT_MS, VehicleServer
from sim_vehicle.vehicle import Vehicle

HEARTBEAT = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
TELEMETRY = {"LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION"}


class Peer:
    """A MAVLink peer of ``server`` on its own socket (system ``system``, component 190)."""

    def __init__(self, server: VehicleServer, system: int = 255):
        self.server = server
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        self.enc, self.parser = Encoder(system, 190), DatagramParser()

    def send(self, msg) -> None:
        self.sock.sendto(self.enc.pack(msg), self.server.address)

    def exchange(self, msg=None, until=lambda got: False, timeout: float = 20.0) -> list:
        """Send ``msg`` (if any), let the server handle what it has, and collect what comes back:
        until ``until(collected)`` holds, or the socket has been empty for 0.2 s after a send (at
        once without one)."""
        if msg is not None:
            self.send(msg)
        got, deadline, quiet_since = [], time.monotonic() + timeout, time.monotonic()
        while time.monotonic() < deadline:
            self.server.receive(block=False)
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                if until(got) or msg is None or time.monotonic() - quiet_since > 0.2:
                    return got
                time.sleep(0.001)
                continue
            quiet_since = time.monotonic()
            got += self.parser.parse(data)
        raise AssertionError(f"no end within {timeout} s: {[m.get_type() for m in got]}")

    def join(self) -> None:
        """Become a peer (a heartbeat), then drop what that brought (the new-peer STATUSTEXT)."""
        self.exchange(HEARTBEAT, until=lambda got: any(m.get_type() == "STATUSTEXT" for m in got))
        self.drain()

    def drain(self) -> list:
        time.sleep(0.05)
        return self.exchange()

    def command(self, command: int, *params: float, target=(1, 1)) -> tuple[int | None, list]:
        """COMMAND_LONG to ``target``: (its COMMAND_ACK's result or None, everything received)."""
        p = list(params) + [0.0] * (7 - len(params))
        got = self.exchange(mavlink.MAVLink_command_long_message(*target, command, 0, *p),
                            until=lambda got: any(m.get_type() == "COMMAND_ACK" for m in got))
        acks = [m.result for m in got if m.get_type() == "COMMAND_ACK" and m.command == command]
        return (acks[0] if acks else None), got

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def hub(paper_airframe):
    """make(**options) -> a VehicleServer on a free port (closed at the end) and its peers."""
    made = []

    def make(airframe=None, peers: int = 1, **options):
        server = VehicleServer(Vehicle(airframe or paper_airframe, dt=1e-3), ("127.0.0.1", 0), **options)
        server.start_serving()
        made.append(server)
        links = [Peer(server, system=255 - k) for k in range(peers)]  # ids of their own: each may be routed
        made.extend(links)
        for link in links:
            link.join()
        return server, links

    yield make
    for thing in made:
        thing.close()


def _types(messages) -> list[str]:
    return [m.get_type() for m in messages]


# --- A. MAV_CMD_REQUEST_MESSAGE of a telemetry message ------------------------------------------------------

@pytest.mark.parametrize("name", sorted(TELEMETRY))
def test_a_requested_telemetry_message_goes_to_the_requester_alone_once(hub, name):
    server, (requester, bystander) = hub(mode="realtime", peers=2)
    mid = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
    off = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    for quiet in (requester, bystander):  # neither streams anything: what comes is the answer
        for other in TELEMETRY:
            assert quiet.command(off, getattr(mavlink, f"MAVLINK_MSG_ID_{other}"), -1)[0] == \
                mavlink.MAV_RESULT_ACCEPTED
    server.advance()  # a sample goes out (to nobody: every stream is off)
    bystander.drain()
    result, got = requester.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mid)
    assert result == mavlink.MAV_RESULT_ACCEPTED
    answers = [m for m in got if m.get_type() in TELEMETRY]
    assert _types(answers) == [name]  # that message, once, despite the interval -1
    assert answers[0].time_boot_ms == server.sent_ms == 1
    assert [m for m in bystander.drain() if m.get_type() in TELEMETRY] == []


def test_a_requested_sample_is_the_last_one_sent_and_paid_from_the_reply_budget(hub):
    server, (requester,) = hub(mode="realtime")
    server.vehicle.state[6] = 0.3  # roll, paper frame: a quaternion that is not the identity
    server.advance()
    sample = {m.get_type(): m for m in requester.drain()}
    peer = server.peers[requester.address]
    peer.sending.rate, peer.sending.tokens = 0.0, 5000.0  # no refill: what the answers cost stays visible
    result, got = requester.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)
    assert result == mavlink.MAV_RESULT_ACCEPTED
    (answer,) = [m for m in got if m.get_type() == "ATTITUDE_QUATERNION"]
    assert answer.to_dict() == sample["ATTITUDE_QUATERNION"].to_dict()
    assert peer.sending.tokens == 5000.0 - sum(len(m.get_msgbuf()) for m in got)


def test_a_telemetry_request_before_any_sample_is_temporarily_rejected(hub):
    server, (requester,) = hub(mode="realtime")
    server.counters.samples = 0  # as --px4-sim before its autopilot's first step
    result, got = requester.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_ATTITUDE)
    assert result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED and not TELEMETRY & set(_types(got))


def test_the_lockstep_resend_repeats_what_the_sample_carried_for_each_peer(hub):
    server, (controller, viewer) = hub(peers=2)  # lockstep
    off = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    assert controller.command(off, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, -1)[0] == mavlink.MAV_RESULT_ACCEPTED
    assert viewer.command(off, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1)[0] == mavlink.MAV_RESULT_ACCEPTED
    server.advance()
    first = {"controller": _types(controller.drain()), "viewer": _types(viewer.drain())}
    assert server.awaiting
    server.resend_sample()
    again = {"controller": controller.drain(), "viewer": viewer.drain()}
    assert first == {"controller": ["LOCAL_POSITION_NED", "ATTITUDE"],
                     "viewer": ["LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"]}
    assert {k: _types(v) for k, v in again.items()} == first
    assert {m.time_boot_ms for v in again.values() for m in v} == {server.sample_ms}


# --- B. the real-time watchdog ---------------------------------------------------------------------------------

@pytest.mark.parametrize("action", ["hold", "land", "cut"])
def test_every_failsafe_says_so_counts_and_reports_critical(hub, action):
    server, (gcs,) = hub(mode="realtime", armed=True, failsafe=action, failsafe_timeout=0.2)
    hover = list(server.vehicle.command)
    server.apply_command(0, 0, [0.0, 0.0, 0.0, 0.7] + [0.0] * 4)  # answers the sample of t = 0
    commanded = list(server.vehicle.command)
    server.watchdog(server.last_command_wall + 0.1)  # (the times are the watchdog's argument, not waited for)
    assert not server.in_failsafe
    server.watchdog(server.last_command_wall + 0.3)
    server.heartbeat()
    got = gcs.drain()
    texts = [m.text for m in got if m.get_type() == "STATUSTEXT"]
    assert texts == [f"failsafe: no command for 0.2 s, {action}"]
    assert [m.system_status for m in got if m.get_type() == "HEARTBEAT"] == [mavlink.MAV_STATE_CRITICAL]
    assert server.counters.failsafes == 1
    if action == "hold":
        assert server.vehicle.command == commanded != hover  # hold: the last command stays
    else:
        assert server.vehicle.command != commanded
    server.apply_command(0, 0, [0.0, 0.0, 0.0, 0.7] + [0.0] * 4)
    assert not server.in_failsafe and "commands resumed: failsafe cleared" in [
        m.text for m in gcs.drain() if m.get_type() == "STATUSTEXT"]


def test_an_armed_vehicle_never_commanded_holds_its_hover_without_a_failsafe(hub):
    """Documented (docs/mavlink.md, Lockstep and real time): the watchdog watches from the first
    command; before it the vehicle holds its initial hover thrust (what MAVSDK users watch)."""
    server, _ = hub(mode="realtime", armed=True, failsafe_timeout=0.2)
    server.watchdog(time.monotonic() + 100.0)
    assert not server.in_failsafe and server.counters.failsafes == 0
    assert server.vehicle.command[0] == server.vehicle.airframe.hover_thrust


# --- C. a handler that fails ------------------------------------------------------------------------------------

def test_a_parameter_no_float32_holds_fails_its_handler_not_the_vehicle(hub, paper_airframe, capsys):
    """[limits] thrust = [0.0, 1e39] used to end sim-vehicle at the first PARAM_REQUEST_LIST
    (OverflowError packing QF_THR_MAX). The airframe is built here as the loader may refuse it."""
    airframe = copy.deepcopy(paper_airframe)
    object.__setattr__(airframe, "thrust_max", 1e39)
    server, (gcs,) = hub(airframe=airframe, mode="realtime")
    assert server.params["QF_THR_MAX"] == 1e39
    gcs.exchange(mavlink.MAVLink_param_request_list_message(1, 1))
    gcs.exchange(mavlink.MAVLink_param_request_list_message(1, 1))
    assert server.counters.handler_failures == 2
    assert capsys.readouterr().err.count("Traceback") == 1  # the first only
    got = gcs.exchange(mavlink.MAVLink_param_request_read_message(1, 1, b"SIM_CF1_EN", -1),
                       until=lambda got: "PARAM_VALUE" in _types(got))
    assert [m.param_id for m in got if m.get_type() == "PARAM_VALUE"] == ["SIM_CF1_EN"]  # it serves on
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HEARTBEAT)[0] == \
        mavlink.MAV_RESULT_ACCEPTED


# --- D. rates and the end of the clock ---------------------------------------------------------------------

@pytest.mark.parametrize("argv,option", [
    (["--rate", "1e-6"], "--rate"), (["--rate", "5"], "--rate"), (["--rate", "1e9"], "--rate"),
    (["--telemetry-rate", "1e-6"], "--telemetry-rate"), (["--telemetry-rate", "5000"], "--telemetry-rate"),
])
def test_rates_out_of_range_are_refused_clearly(argv, option):
    result = subprocess.run([sys.executable, "-m", "sim_vehicle", "--listen", "udpin:127.0.0.1:0", *argv],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert f"argument {option}" in result.stderr and "Traceback" not in result.stderr


def test_the_vehicle_stops_cleanly_where_time_boot_ms_would_overflow(hub, capsys):
    server, (gcs,) = hub(mode="realtime", armed=True)
    v = server.vehicle
    v.t = (MAX_BOOT_MS - 1) / 1000.0  # a step or so before the end
    v.clock_base = (v.t, v.steps)
    server.run()  # returns: the clock's end stops it (it used to fail packing time_boot_ms)
    assert MAX_BOOT_MS - 1 <= server.sent_ms <= MAX_BOOT_MS and not server.running
    assert "clock at its end" in capsys.readouterr().err
    assert any(m.get_type() == "STATUSTEXT" and "clock at its end" in m.text for m in gcs.drain())
    assert round(server.stats()["sim_time"] * 1000.0) == server.sent_ms


def test_a_tlog_on_a_full_disk_is_reported_in_the_stats_and_the_vehicle_serves_on(hub):
    server, (gcs,) = hub(tlog_path="/dev/full")  # /dev/full fails every write with ENOSPC
    for _ in range(3):
        server.advance()
    server.close()  # flushes the tlog: the failure is known by now
    stats = server.stats()
    assert stats["tlog_failed"] == "/dev/full: No space left on device"
    assert stats["tlog_dropped"] >= 3 and stats["samples"] == 4  # the sample of t = 0 and three steps'


def test_a_working_tlog_reports_nothing_lost(hub, tmp_path):
    server, _ = hub(tlog_path=tmp_path / "v.tlog")
    server.advance()
    server.close()
    assert (server.stats()["tlog_dropped"], server.stats()["tlog_failed"]) == (0, "")
    assert (tmp_path / "v.tlog").stat().st_size > 0


def test_the_telemetry_rate_is_rounded_to_whole_steps_and_qf_tlm_hz_says_so(hub):
    server, _ = hub(telemetry_rate=300.0)
    assert server.steps_per_sample == 3 and server.params["QF_TLM_HZ"] == pytest.approx(1000.0 / 3)


def test_the_parameter_table_says_where_each_read_only_value_comes_from():
    from sim_vehicle.cli import params_table

    rows = {line.split("|")[1].strip(" `"): line.split("|")[2].strip() for line in params_table().splitlines()[2:]}
    assert rows["QF_RATE_HZ"] == "`--rate`" and rows["QF_TLM_HZ"] == "`--telemetry-rate`"
    assert rows["QF_THR_MAX"] == "airframe" and rows["SIM_CF1_EN"] == "0"


# --- E. bad values, bad frames, other components ----------------------------------------------------------

@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, 0.5, 2.0])
def test_an_arm_command_with_a_bad_value_is_denied_and_counted(hub, value):
    server, (gcs,) = hub(mode="realtime")
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, value)[0] == mavlink.MAV_RESULT_DENIED
    assert server.counters.bad_values == 1 and not server.armed


def test_only_broadcasts_and_the_vehicles_own_component_are_handled(hub):
    server, (gcs, other) = hub(mode="realtime", peers=2)
    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    # for the controller (1, 191), not the vehicle (1, 1): routed to the other peer, not handled
    result, _ = gcs.command(arm, 1.0, target=(1, 191))
    gcs.exchange(mavlink.MAVLink_param_set_message(1, 191, b"SIM_CF1_EN", 1.0, mavlink.MAV_PARAM_TYPE_REAL32))
    assert result is None and not server.armed and server.params["SIM_CF1_EN"] == 0.0
    assert server.counters.other_components == 2
    routed = [m for m in other.drain() if m.get_type() in ("COMMAND_LONG", "PARAM_SET")]
    assert [(m.get_type(), m.target_component) for m in routed] == [("COMMAND_LONG", 191), ("PARAM_SET", 191)]
    for component in (0, 1):  # broadcast, and ours
        assert gcs.command(arm, float(component == 0), target=(1, component))[0] == mavlink.MAV_RESULT_ACCEPTED
    assert not server.armed  # armed by (1, 0), disarmed by (1, 1)


def test_an_actuator_command_for_another_component_is_not_applied(hub):
    server, (controller,) = hub(mode="realtime", armed=True)
    for component in (5, 1):
        controller.exchange(mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, component,
                                                                                [0.0, 0.0, 0.0, 0.5] + [0.0] * 4))
    assert server.counters.commands_applied == 1 and server.counters.other_components == 1


def test_bad_frames_from_the_px4_api_autopilot_are_counted(hub):
    from sim_vehicle.px4_server import Px4ApiServer

    server, _ = hub(peers=0)
    side = Px4ApiServer(server, ("127.0.0.1", 0), handshake_timeout=20.0)
    autopilot = socket.create_connection(side.address, timeout=20.0)
    enc = Encoder(1, 1)
    try:
        autopilot.sendall(enc.pack(HEARTBEAT))
        assert side.accept()
        good = enc.pack(mavlink.MAVLink_hil_actuator_controls_message(1000, [0.0] * 16, 0, 0))
        corrupted = bytearray(enc.pack(HEARTBEAT))
        corrupted[-1] ^= 0xFF  # a CRC that does not match
        autopilot.sendall(bytes(corrupted) + good)
        got, deadline = [], time.monotonic() + 20.0
        while not got and time.monotonic() < deadline:
            got = side._messages(0.1)
        assert _types(got) == ["HIL_ACTUATOR_CONTROLS"] and side.counters["bad_frames"] == 1
    finally:
        autopilot.close()
        if side.conn is not None:
            side.conn.close()
        side.listener.close()
