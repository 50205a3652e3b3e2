"""MAVLink 2 signing, the system-id allow-list and the loopback default (real processes, UDP)."""

from __future__ import annotations

import contextlib
import json
import os
import re
import select
import socket
import stat
import subprocess
import sys
import threading
import time

import pytest

from mavlink_helpers import VehicleProcess, connected_ground_link, run_fly
from quadftc.common.mavlink.codec import MAX_DATAGRAM, DatagramParser, Encoder, SigningStore, load_key, mavlink, signing_state
from quadftc.control.registry import build_controller
from quadftc.link.mavlink import VehicleLink, ground_link
from quadftc.node import ControllerNode
from quadftc.reference import make_trajectory
from sim_vehicle.peers import REPLY_BURST, REPLY_RATE, UNSIGNED_SLOTS


@pytest.fixture
def keys(tmp_path):
    paths = []
    for name in ("key", "other"):
        path = tmp_path / name
        result = subprocess.run([sys.executable, "-m", "quadftc", "keygen", str(path)], capture_output=True, text=True)
        assert result.returncode == 0, result.stderr
        paths.append(path)
    return paths


def test_keygen_writes_a_private_key(keys):
    path = keys[0]
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert len(load_key(path)) == 32 and load_key(path) != load_key(keys[1])
    again = subprocess.run([sys.executable, "-m", "quadftc", "keygen", str(path)], capture_output=True, text=True)
    assert again.returncode == 2 and "Traceback" not in again.stderr  # never overwrites a key


def test_signed_controller_flies_a_signed_vehicle(keys, tmp_path):
    v = VehicleProcess("--signing-key", str(keys[0]))
    try:
        out = tmp_path / "fly.json"
        result = run_fly(v, "--signing-key", str(keys[0]), "--trajectory", "hover", "--duration", "2",
                         "--json", str(out), "--quiet")
        assert result.returncode == 0, result.stderr
        assert not json.loads(out.read_text())["controllers"]["nlesoppftc"]["diverged"]
    finally:
        stats = v.stats()
    assert stats["commands_applied"] == 2000 and stats["signed_ok"] > 2000 and stats["bad_signatures"] == 0


def test_unsigned_wrongly_signed_and_replayed_changes_are_refused(keys):
    v = VehicleProcess("--signing-key", str(keys[0]))
    key = load_key(keys[0])
    try:
        trusted = connected_ground_link(v)
        trusted_key = ground_link(v.address, key)
        trusted_key.wait_heartbeat(5)
        assert trusted_key.set_param("SIM_D_Z", -1.0) == -1.0
        # unsigned and wrongly signed PARAM_SETs: the vehicle answers nothing, the value stays
        for enc in (Encoder(255, 190), Encoder(255, 190, load_key(keys[1]))):
            trusted.sock.sendto(enc.pack(mavlink.MAVLink_param_set_message(1, 1, b"SIM_D_Z", -9.0, 9)), trusted.target)
        # a replay of a genuine signed frame
        signer = Encoder(255, 190, key, link_id=7)  # another signed stream (streams must not share link ids)
        frame = signer.pack(mavlink.MAVLink_param_set_message(1, 1, b"SIM_D_Z", -2.0, 9))
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.bind(("127.0.0.1", 0))
        raw.sendto(frame, ("127.0.0.1", v.port))
        assert trusted_key.fetch_params()["SIM_D_Z"] == -2.0
        assert trusted_key.set_param("SIM_D_Z", -3.0) == -3.0
        raw.sendto(frame, ("127.0.0.1", v.port))  # the same bytes again, from another address
        raw.close()
        assert trusted_key.fetch_params()["SIM_D_Z"] == -3.0
        # unsigned commands are refused too (no ACK comes back); heartbeats and reading still work
        with pytest.raises(Exception, match="no COMMAND_ACK"):
            trusted.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, timeout=0.3, retries=1)
        assert trusted.fetch_params()["SIM_D_Z"] == -3.0
        trusted.close()
        trusted_key.close()
    finally:
        stats = v.stats()
    # one unsigned PARAM_SET and one COMMAND_LONG; one forged signature; one replay
    assert stats["refused_unsigned"] >= 2 and stats["bad_signatures"] == 1 and stats["replays"] == 1


def test_allow_list_of_system_ids(tmp_path):
    v = VehicleProcess("--allow-sysid", "1")
    try:
        gcs = connected_ground_link(v)  # system 255: not on the list
        assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mavlink.MAV_RESULT_DENIED
        assert gcs.set_param("SIM_D_Z", -4.0) == 0.0  # refused: the vehicle keeps its value
        gcs.close()
        out = tmp_path / "fly.json"
        result = run_fly(v, "--trajectory", "hover", "--duration", "1", "--json", str(out), "--quiet")  # system 1
        assert result.returncode == 0, result.stderr
    finally:
        stats = v.stats()
    assert stats["refused_sysid"] >= 2 and stats["commands_applied"] == 1000


@pytest.mark.parametrize("args", [("--listen", "udpin:0.0.0.0:0"), ("--px4-sim", "tcpin:0.0.0.0:0")])
def test_binding_beyond_loopback_needs_an_explicit_option(args):
    result = subprocess.run([sys.executable, "-m", "sim_vehicle", *args, "--duration", "0.1"],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2 and "--allow-remote" in result.stderr


def test_bad_key_file_is_one_clear_line(tmp_path):
    bad = tmp_path / "bad.key"
    bad.write_text("not a key")
    result = subprocess.run([sys.executable, "-m", "sim_vehicle", "--signing-key", str(bad), "--duration", "0.1"],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2 and "64 hexadecimal digits" in result.stderr and "Traceback" not in result.stderr


def test_a_port_in_use_is_one_clear_line():
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    try:
        result = subprocess.run([sys.executable, "-m", "sim_vehicle", "--listen",
                                 f"udpin:127.0.0.1:{taken.getsockname()[1]}", "--duration", "0.1"],
                                capture_output=True, text=True, timeout=30)
    finally:
        taken.close()
    assert result.returncode == 2 and "already in use" in result.stderr and "Traceback" not in result.stderr


# --- hostile peers of a signed and of an unsigned vehicle (issue 10, items 9 and 12) -----------------------

def _heartbeat(sock: socket.socket, vehicle: VehicleProcess) -> None:
    sock.sendto(Encoder(200, 1).pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)), ("127.0.0.1", vehicle.port))


def _join(vehicle: VehicleProcess) -> socket.socket:
    """A keyless peer: an unsigned heartbeat makes the vehicle send it telemetry."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    _heartbeat(sock, vehicle)
    return sock


def _datagram_with_sample_after(sock: socket.socket, vehicle: VehicleProcess, ms: int, timeout: float = 60.0) -> bytes:
    """The first datagram whose ATTITUDE is later than ``ms`` (signatures are not checked: no key);
    a heartbeat every second keeps the peer known to the vehicle while it waits."""
    parser = DatagramParser()
    deadline = time.monotonic() + timeout
    next_beat = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        if time.monotonic() > next_beat:
            _heartbeat(sock, vehicle)
            next_beat += 1.0
        try:
            data = sock.recv(MAX_DATAGRAM)
        except socket.timeout:
            continue
        if any(m.get_type() == "ATTITUDE" and m.time_boot_ms > ms for m in parser.parse(data)):
            return data
    raise AssertionError(f"no telemetry after {ms} ms")


@contextlib.contextmanager
def _flying(vehicle: VehicleProcess, json_path, *extra: str):
    """quadftc fly hovering on ``vehicle``: yields (the process, its controller port) and kills it
    on the way out if it still runs (a test that failed before :func:`_finish_fly`)."""
    cmd = [sys.executable, "-m", "quadftc", "fly", "--connect", vehicle.address, "--trajectory", "hover",
           "--json", str(json_path), *extra]
    flight = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        yield flight, int(flight.stdout.readline().split(" -> ")[0].rsplit(":", 1)[1])
    finally:
        if flight.poll() is None:
            flight.kill()
            flight.wait()


def _finish_fly(flight) -> dict:
    stdout, stderr = flight.communicate(timeout=120)  # (a hang: _flying kills it)
    assert flight.returncode == 0, stderr
    return json.loads(stdout.strip().splitlines()[-1][len("stats: "):])


def _frame_signatures(data: bytes):
    """(system, component, link id, signing timestamp) of each signed frame of a datagram."""
    out, i = [], 0
    while i + 12 <= len(data) and data[i] == 0xFD:
        end = i + 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        if data[i + 2] & 1:
            out.append((data[i + 5], data[i + 6], data[end - 13], int.from_bytes(data[end - 12:end - 6], "little")))
        i = end
    return out


def test_every_peer_of_a_signed_vehicle_sees_one_signing_clock(keys):
    """One monotonic timestamp per signing stream (link id, system, component), whichever peer a frame
    goes to: a frame sent to one peer is never newer than what another peer receives next."""
    v = VehicleProcess("--signing-key", str(keys[0]))
    try:
        first = _join(v)
        _datagram_with_sample_after(first, v, -1)
        time.sleep(0.5)  # the second peer joins later (each peer's clock used to start when it joined)
        second = _join(v)
        stamps = {first: [], second: []}
        a, b = stamps.values()

        def interleaved() -> bool:  # the first peer reads its backlog from before the second joined first
            return min(len(a), len(b)) >= 12 and min(b) < max(a) and min(a) < max(b)

        deadline, next_beat = time.monotonic() + 60.0, 0.0
        while not interleaved():  # the two peers' frames interleave on one clock
            assert time.monotonic() < deadline, (a, b)
            if time.monotonic() > next_beat:  # both stay peers (the vehicle drops one silent for 5 s)
                for sock in stamps:
                    _heartbeat(sock, v)
                next_beat = time.monotonic() + 1.0
            for sock, seen in stamps.items():
                try:
                    data = sock.recv(MAX_DATAGRAM)
                except socket.timeout:
                    continue
                seen += [ts for sysid, comp, _, ts in _frame_signatures(data) if (sysid, comp) == (1, 1)]
        first.close()
        second.close()
    finally:
        v.stop()
    assert a == sorted(a) and b == sorted(b) and len(set(a + b)) == len(a + b)


@pytest.mark.parametrize("replay_to", ["controller", "vehicle"])
def test_a_keyless_peer_cannot_cut_off_a_signed_controller(keys, tmp_path, replay_to):
    """A peer without the key captures one signed frame the vehicle sent it and replays it to the
    controller, directly or through the vehicle's routing: the flight must not notice. The vehicle
    is paced at real time, so the 6 s flight is still on when the replay comes (unpaced it took
    1 to 2 s of wall time, about when the replay was sent)."""
    v = VehicleProcess("--signing-key", str(keys[0]), "--speed", "1")
    try:
        with _flying(v, tmp_path / "fly.json", "--signing-key", str(keys[0]), "--duration", "6") as (flight, port):
            time.sleep(1.0)  # join well after the controller
            attacker = _join(v)
            frame = _datagram_with_sample_after(attacker, v, 300)
            attacker.sendto(frame, ("127.0.0.1", port if replay_to == "controller" else v.port))
            attacker.close()
            replayed_in_flight = flight.poll() is None
            fly_stats = _finish_fly(flight)
    finally:
        stats = v.stats()
    assert replayed_in_flight
    assert stats["commands_applied"] == 6000 and fly_stats["samples"] == 6000
    if replay_to == "controller":
        assert fly_stats["foreign_datagrams"] >= 1
    else:
        assert stats["spoofed_ids"] >= 1  # the vehicle does not route frames that claim its own ids


def test_a_forged_sample_through_the_vehicle_does_not_end_a_flight(tmp_path):
    """Without a key anyone can claim the vehicle's ids; the vehicle must not route such frames to the
    controller (one far-future sample used to end the flight early with exit code 0)."""
    v = VehicleProcess()
    try:
        with _flying(v, tmp_path / "fly.json", "--duration", "10") as (flight, _):
            attacker = _join(v)
            _datagram_with_sample_after(attacker, v, 300)
            forged = Encoder(1, 1)  # the vehicle's system and component
            hour = 3_600_000
            attacker.sendto(forged.pack(mavlink.MAVLink_local_position_ned_message(hour, 0, 0, 0, 0, 0, 0))
                            + forged.pack(mavlink.MAVLink_attitude_message(hour, 0, 0, 0, 0, 0, 0)),
                            ("127.0.0.1", v.port))
            later = [m.time_boot_ms for m in DatagramParser().parse(_datagram_with_sample_after(attacker, v, 300))
                     if m.get_type() == "ATTITUDE"]
            attacker.close()
            _finish_fly(flight)
    finally:
        stats = v.stats()
    assert later[0] < 10_000  # the forgery arrived during the flight
    assert json.loads((tmp_path / "fly.json").read_text())["controllers"]["nlesoppftc"]["duration"] == pytest.approx(10.0, abs=2e-3)
    assert stats["commands_applied"] == 10_000 and stats["spoofed_ids"] >= 1


def test_the_controller_ignores_a_sample_no_vehicle_step_can_make(paper_airframe):
    """Even from the vehicle's address, a sample an hour ahead of the last one is counted and ignored
    (the flight goes on to its duration) instead of ending the flight."""
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.settimeout(5.0)
    link = VehicleLink(f"udpout:127.0.0.1:{vehicle.getsockname()[1]}")
    node = ControllerNode(link, build_controller("nlesoppftc", paper_airframe, "tuned", informed=True),
                          make_trajectory("hover"), duration=0.3, airframe=paper_airframe, diag_rate=0.0, log_rate=0.0)
    node.params = {"QF_TLM_HZ": 1000.0}
    flight = threading.Thread(target=node.run)
    flight.start()
    enc = Encoder(1, 1)

    def sample(ms):
        vehicle.sendto(enc.pack(mavlink.MAVLink_local_position_ned_message(ms, 0, 0, 0, 0, 0, 0))
                       + enc.pack(mavlink.MAVLink_attitude_message(ms, 0, 0, 0, 0, 0, 0)), link.local_address)

    parser, answered = DatagramParser(), []
    try:
        for ms in range(300):  # lockstep: each sample waits for its command
            if ms == 100:
                sample(3_600_000)  # the forgery
            sample(ms)
            while ms * 1000 not in answered:
                answered += [m.time_usec for m in parser.parse(vehicle.recv(MAX_DATAGRAM))
                             if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"]
        sample(300)  # the end of the flight
        flight.join(timeout=30)
    finally:
        node._done = True
        flight.join(timeout=5)
        link.close()
        vehicle.close()
    assert answered == [ms * 1000 for ms in range(300)]
    assert node.implausible_samples == 1 and node.samples == 300


# --- replay protection across restarts, lagging signers (issue 10, item 10) --------------------------------

def test_a_restarted_vehicle_refuses_frames_captured_before(keys):
    key = load_key(keys[0])
    first = VehicleProcess("--signing-key", str(keys[0]))
    try:
        gcs = ground_link(first.address, key)
        gcs.wait_heartbeat(10)
        captured = gcs.enc.pack(mavlink.MAVLink_param_set_message(1, 1, b"SIM_D_Z", -2.0, 9))
        gcs.send_frame(captured)
        assert gcs.fetch_params()["SIM_D_Z"] == -2.0
        gcs.close()
    finally:
        first.stop()
    assert json.loads((keys[0].parent / "key.timestamp").read_text())["streams"]  # kept next to the key
    second = VehicleProcess("--signing-key", str(keys[0]))  # the same key, a few seconds later
    try:
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.bind(("127.0.0.1", 0))
        raw.sendto(captured, ("127.0.0.1", second.port))  # the replay
        raw.close()
        gcs = ground_link(second.address, key)
        gcs.wait_heartbeat(10)
        assert gcs.fetch_params()["SIM_D_Z"] == 0.0
        assert gcs.set_param("SIM_D_Z", -3.0) == -3.0  # while a genuine signer goes on
        gcs.close()
    finally:
        stats = second.stats()
    assert stats["replays"] == 1 and stats["param_sets"] == 1


def test_a_lagging_signer_is_resynchronised_or_told_why(keys):
    """A signer whose clock is 70 s behind the vehicle's (a TUI started 70 s before it) is more than
    the one minute behind that MAVLink allows a new stream: our links catch up from the vehicle's
    signed frames; a signer that does not is told why it is refused."""
    key = load_key(keys[0])
    v = VehicleProcess("--signing-key", str(keys[0]))
    try:
        tui = ground_link(v.address, key)
        tui.enc.mav.signing.timestamp -= 70 * 100_000  # 10 us units
        tui.wait_heartbeat(10)
        assert tui.set_param("SIM_D_Z", -1.5) == -1.5
        lagging = Encoder(255, 191, key, link_id=3)  # a signer that never reads what it receives
        lagging.mav.signing.timestamp -= 70 * 100_000
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.bind(("127.0.0.1", 0))
        raw.settimeout(0.2)
        raw.sendto(lagging.pack(mavlink.MAVLink_param_set_message(1, 1, b"SIM_D_Z", -9.0, 9)), ("127.0.0.1", v.port))
        parser, texts = DatagramParser(), []
        deadline = time.monotonic() + 10
        while not any("signing" in text for text in texts) and time.monotonic() < deadline:
            try:
                texts += [m.text for m in parser.parse(raw.recv(MAX_DATAGRAM)) if m.get_type() == "STATUSTEXT"]
            except socket.timeout:
                pass
        raw.close()
        lags = [int(m.group(1)) for m in map(re.compile(r"signing: timestamp (\d+) s behind, refused").fullmatch, texts) if m]
        assert lags and 60 < lags[0] <= 70  # 70 s, less the few seconds the vehicle's clock has run since its start
        assert tui.fetch_params()["SIM_D_Z"] == -1.5
        tui.close()
    finally:
        v.stop()


def test_a_corrupt_timestamp_file_is_one_clear_line(keys):
    (keys[0].parent / "key.timestamp").write_text("{not json")
    result = subprocess.run([sys.executable, "-m", "sim_vehicle", "--signing-key", str(keys[0]), "--duration", "0.1"],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2 and "key.timestamp" in result.stderr and "Traceback" not in result.stderr


# --- unsigned peers cannot starve the others (issue 10, item 11) -------------------------------------------

class Squatters:
    """``n`` keyless peers (systems 100, 101, ...) that heartbeat every 0.5 s and count the bytes of
    telemetry the vehicle sends each of them."""

    def __init__(self, vehicle: VehicleProcess, n: int):
        self.target = ("127.0.0.1", vehicle.port)
        self.socks = []
        for _ in range(n):
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1", 0))
            sock.setblocking(False)
            self.socks.append(sock)
        self.encoders = [Encoder(100 + i, 1) for i in range(n)]
        self.telemetry_bytes = [0] * n
        self.parser = DatagramParser({mavlink.MAVLINK_MSG_ID_ATTITUDE})
        self.running = True
        self.started = time.monotonic()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        next_beat = 0.0
        while self.running:
            if time.monotonic() >= next_beat:
                for sock, enc in zip(self.socks, self.encoders):
                    sock.sendto(enc.pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)), self.target)
                next_beat = time.monotonic() + 0.5
            for sock in select.select(self.socks, [], [], 0.05)[0]:
                i = self.socks.index(sock)
                while True:
                    try:
                        data = sock.recv(MAX_DATAGRAM)
                    except BlockingIOError:
                        break
                    if self.parser.parse(data):  # a sample
                        self.telemetry_bytes[i] += len(data)

    def stop(self) -> float:
        """Stop; returns the wall time they ran, s."""
        self.running = False
        self.thread.join(timeout=10)
        for sock in self.socks:
            sock.close()
        return time.monotonic() - self.started


def test_a_controller_connects_and_flies_despite_32_squatters():
    v = VehicleProcess()
    squatters = Squatters(v, 32)
    try:
        time.sleep(1.0)  # every slot taken
        result = run_fly(v, "--trajectory", "hover", "--duration", "2", "--quiet")
        assert result.returncode == 0, result.stderr
    finally:
        squatters.stop()
        stats = v.stats()
    assert stats["commands_applied"] == 2000 and stats["peers_evicted"] >= 1


def test_a_signed_vehicle_keeps_slots_and_time_for_key_holders(keys):
    """31 keyless squatters on a signed vehicle hold at most UNSIGNED_SLOTS slots, and each gets at
    most its byte budget of (signed, costly) telemetry, while the signed controller flies."""
    v = VehicleProcess("--signing-key", str(keys[0]))
    squatters = Squatters(v, 31)
    try:
        time.sleep(1.0)
        result = run_fly(v, "--signing-key", str(keys[0]), "--trajectory", "hover", "--duration", "3", "--quiet")
        assert result.returncode == 0, result.stderr
    finally:
        wall = squatters.stop()
        stats = v.stats()
    assert stats["commands_applied"] == 3000
    assert stats["peers_refused"] > 0 and stats["peers"] <= UNSIGNED_SLOTS + 1  # squatters (none evicted), the controller
    assert stats["telemetry_dropped"] > 0 and sum(b > 0 for b in squatters.telemetry_bytes) <= UNSIGNED_SLOTS
    # an upper bound that a busy machine can only make easier to meet
    assert max(squatters.telemetry_bytes) <= REPLY_BURST + REPLY_RATE * wall


def test_a_param_request_flood_gets_a_bounded_answer_and_the_flight_goes_on(tmp_path):
    """PARAM_REQUEST_LIST at about 200/s (221 PARAM_VALUEs each) used to cost the vehicle more than it
    could send (a real-time vehicle fell behind and its controller diverged): now each peer's answers
    are bounded by its byte budget, and the flight goes on. The vehicle is paced at real time, so the
    flood (2 s at least) comes during the 4 s flight (unpaced it was over in under a second)."""
    v = VehicleProcess("--speed", "1")
    flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    flood.bind(("127.0.0.1", 0))
    flood.setblocking(False)
    enc, parser = Encoder(200, 1), DatagramParser({mavlink.MAVLINK_MSG_ID_PARAM_VALUE})
    answer_bytes = 0
    try:
        with _flying(v, tmp_path / "fly.json", "--duration", "4") as (flight, _):
            started = time.monotonic()
            for _ in range(400):
                flood.sendto(enc.pack(mavlink.MAVLink_param_request_list_message(1, 1)), ("127.0.0.1", v.port))
                time.sleep(0.005)
                while True:
                    try:
                        data = flood.recv(MAX_DATAGRAM)
                    except BlockingIOError:
                        break
                    answer_bytes += sum(len(m.get_msgbuf()) for m in parser.parse(data))
            wall = time.monotonic() - started
            flooded_in_flight = flight.poll() is None
            fly_stats = _finish_fly(flight)
    finally:
        flood.close()
        stats = v.stats()
    assert flooded_in_flight
    assert fly_stats["samples"] == 4000 and stats["commands_applied"] == 4000
    assert stats["requests_dropped"] > 0  # lists that would not fit the budget are not started
    assert answer_bytes <= REPLY_BURST + REPLY_RATE * (wall + 1.0)  # + what was still queued after


def test_signing_store_merges_and_reports_what_it_cannot_write(tmp_path):
    a, b = signing_state(bytes(32)), signing_state(bytes(32))
    a.stream_timestamps.update({(0, 255, 190): 5, (0, 1, 191): 9})
    b.stream_timestamps.update({(0, 255, 190): 7})
    b.timestamp = a.timestamp - 1000
    for state in (a, b):  # two vehicles sharing one key file, saving in turn
        store = SigningStore(tmp_path / "key")
        store.save_in_background(state)
        assert store.save(state) and not store.failed
    restored = signing_state(bytes(32))
    restored.timestamp = 0
    SigningStore(tmp_path / "key").load(restored)
    assert restored.stream_timestamps == {(0, 255, 190): 7, (0, 1, 191): 9} and restored.timestamp == a.timestamp
    nowhere = SigningStore(tmp_path / "missing" / "key")
    assert not nowhere.save(a) and "cannot store signing timestamps" in nowhere.failed


# --- the controller's exchanges take their answers from the vehicle only -------------------------------

INJECT, REAL32 = mavlink.MAV_CMD_INJECT_FAILURE, mavlink.MAV_PARAM_TYPE_REAL32
EXCHANGES = {  # exchange -> (its answer for a result, the call, what it returns given the vehicle's own answer)
    "command": (lambda result: mavlink.MAVLink_command_ack_message(INJECT, result),
                lambda link: link.command(INJECT, 101, 1, 1), mavlink.MAV_RESULT_ACCEPTED),
    "set_param": (lambda result: mavlink.MAVLink_param_value_message(b"SIM_CF1_EN", result, REAL32, 1, 0),
                  lambda link: link.set_param("SIM_CF1_EN", 1.0), 1.0),
    "fetch_params": (lambda result: mavlink.MAVLink_param_value_message(b"SIM_CF1_EN", result, REAL32, 1, 0),
                     lambda link: link.fetch_params(), {"SIM_CF1_EN": 1.0}),
}


@pytest.mark.parametrize("forger", [(200, 1), (1, 190)], ids=["other-system", "other-component"])
@pytest.mark.parametrize("exchange", list(EXCHANGES))
def test_a_routed_answer_queued_first_does_not_answer_the_controllers_request(exchange, forger):
    """A forged COMMAND_ACK or PARAM_VALUE that the vehicle routed (from another system, or
    another component) and that waits ahead of the vehicle's own is counted and skipped: no false
    refusal that ends the flight, no false "accepted"."""
    answer, run, expected = EXCHANGES[exchange]
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    link = VehicleLink(f"udpout:127.0.0.1:{vehicle.getsockname()[1]}")
    try:
        forged = answer(mavlink.MAV_RESULT_DENIED if exchange == "command" else 0.0)
        vehicle.sendto(Encoder(*forger).pack(forged), link.local_address)
        vehicle.sendto(Encoder(1, 1).pack(answer(expected if exchange == "command" else 1.0)), link.local_address)
        assert run(link) == expected
    finally:
        link.close()
        vehicle.close()
    assert link.foreign_messages == 1


# --- a damaged signing timestamp file: one clear error, and the writer replaces it ----------------------

DAMAGED_TIMESTAMPS = [
    '{"timestamp": Infinity, "streams": []}',  # int(inf): OverflowError
    '{"timestamp": 1e999, "streams": []}',
    '{"timestamp": 5, "streams": [[0, 1, 1, -Infinity]]}',
    '[' * 100_000,  # RecursionError in the JSON parser
    '{"timestamp": 281474976710656, "streams": []}',  # 2**48: beyond the 6 bytes of a signature's timestamp
    '{"timestamp": 5, "streams": [[0, 256, 1, 5]]}',  # a system id of 9 bits
    '{"timestamp": 5.5, "streams": []}',
    '{"timestamp": "5", "streams": []}',
]


@pytest.mark.parametrize("text", DAMAGED_TIMESTAMPS)
def test_a_damaged_timestamp_file_is_refused_clearly_and_replaced_by_a_save(tmp_path, text):
    from quadftc.common.mavlink.codec import SigningKeyError

    (tmp_path / "key.timestamp").write_text(text)
    store, state = SigningStore(tmp_path / "key"), signing_state(bytes(32))
    with pytest.raises(SigningKeyError, match="key.timestamp: unreadable signing timestamps"):
        store.load(state)
    store.save_in_background(state)  # the writer's thread must survive it, and say nothing failed
    assert store.save(state) and not store.failed
    restored = signing_state(bytes(32))
    restored.timestamp = 0
    SigningStore(tmp_path / "key").load(restored)
    assert restored.timestamp == state.timestamp


def test_an_infinite_stored_timestamp_stops_sim_vehicle_with_one_line(keys):
    (keys[0].parent / "key.timestamp").write_text('{"timestamp": Infinity, "streams": []}')
    result = subprocess.run([sys.executable, "-m", "sim_vehicle", "--signing-key", str(keys[0]), "--duration", "0.1"],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert "key.timestamp: unreadable signing timestamps (OverflowError" in result.stderr
