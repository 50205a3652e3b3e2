"""sim-vehicle as ArduPilot SITL's physics (``sim-vehicle --ardupilot-json``), tested against the
protocol as ArduPilot defines it (libraries/SITL/SIM_JSON.cpp/.h, libraries/SITL/examples/JSON).

The peer here is written from SIM_JSON.cpp, not from our server: it sends servo packets the way
``JSON::output_servos`` packs them and reads the answers the way ``JSON::recv_fdm`` and
``JSON::parse_sensors`` do (one datagram per frame into a buffer, newlines to NULs, the text
between the last two NULs, each key found by strstr after its section, a value read at two
characters past the key, vectors read by ``sscanf("[%f, %f, %f]")`` as older ArduPilots do, the
required fields and an attitude or quaternion, no non-finite value). Real UDP on 127.0.0.1,
free ports, one sim-vehicle process per test. No ArduPilot build can be had here (see
docs/simulators.md); ``QUADFTC_ARDUPILOT_BIN`` would name one, and the test that needs it skips
without it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import re
import select
import socket
import struct
import subprocess
import sys
import types

import pytest

from quadftc.common.airframe import Rotor, load_airframe
from quadftc.common.mavlink.codec import mavlink
from sim_vehicle.ardupilot_server import parse_servo_packet, servo_channels
from tests.mavlink_helpers import VehicleProcess, connected_ground_link

MAGIC_16, MAGIC_32 = 18458, 29569
NUMBER = r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)"  #: what %f / atof read (after white space)
VECTOR3 = re.compile(r"\[" + NUMBER + "," + NUMBER + "," + NUMBER)  #: sscanf("[%f, %f, %f]"): 3 conversions
VECTOR4 = re.compile(r"\[" + NUMBER + "," + NUMBER + "," + NUMBER + "," + NUMBER)
#: SIM_JSON.h keytable (the fields a quad needs): section, key, kind, required
KEYTABLE = (("", "timestamp", "double", True), ("imu", "gyro", "vector3", True), ("imu", "accel_body", "vector3", True),
            ("", "position", "vector3", False), ("", "attitude", "vector3", False),
            ("", "quaternion", "quaternion", False), ("", "velocity", "vector3", True))
JMAVSIM_HOVER_PWM = 1000 + 1000 * 0.8 * 9.81 / 16.0  #: us: 0.8 kg on four 4 N rotors (output 0.4905)


class ArduPilotPeer:
    """The ArduPilot side of the JSON interface, as SIM_JSON.cpp does it."""

    def __init__(self, port: int, channels: int = 16):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(30.0)  # generous: a busy machine
        self.target = ("127.0.0.1", port)
        self.channels = channels
        self.buffer = b""  #: sensor_buffer: what was received and not yet parsed, newlines as NULs
        self.last_timestamp = 0.0
        self.physics_resets = 0  #: "Detected physics reset": the timestamp went back

    def send(self, frame_count: int, motors, frame_rate: int = 400) -> None:
        """output_servos: magic, frame_rate, frame_count, pwm[16 or 32] (us), little-endian."""
        pwm = [int(round(p)) for p in motors] + [0] * (self.channels - len(motors))
        layout = "<HHI16H" if self.channels == 16 else "<HHI32H"
        self.sock.sendto(struct.pack(layout, MAGIC_16 if self.channels == 16 else MAGIC_32, frame_rate,
                                     frame_count, *pwm), self.target)

    def receive(self) -> dict | None:
        """recv_fdm: one datagram into the buffer; the state between the last two NULs, or None
        (nothing complete yet: ArduPilot keeps the buffer and tries again next frame)."""
        data = self.sock.recv(65000)
        self.buffer += data.replace(b"\n", b"\0")
        p2 = self.buffer.rfind(b"\0")
        if p2 <= 0:  # p2 == nullptr || p2 == sensor_buffer
            return None
        p1 = self.buffer.rfind(b"\0", 0, p2)
        if p1 < 0:
            return None
        state = parse_sensors(self.buffer[p1 + 1:p2].decode())
        self.buffer = self.buffer[p2:]  # memmove from p2: the NUL stays at the start
        if state["timestamp"] < self.last_timestamp:
            self.physics_resets += 1
        self.last_timestamp = state["timestamp"]
        return state

    def frame(self, frame_count: int, motors, frame_rate: int = 400) -> dict:
        self.send(frame_count, motors, frame_rate)
        state = self.receive()
        assert state is not None, "the answer did not come as a line of its own"
        return state

    def close(self) -> None:
        self.sock.close()


def parse_sensors(text: str) -> dict:
    """JSON::parse_sensors and the checks of recv_fdm: every key found by strstr after its
    section, its value two characters past its name; required keys, an attitude or quaternion,
    finite values (newer ArduPilots reject a non-finite one)."""
    out = {}
    for section, key, kind, required in KEYTABLE:
        p = text.find(section)
        if p >= 0:
            p = text.find(key, p + len(section) + 1)
        if p < 0:
            assert not required, f"required field {section}/{key} missing in {text!r}"
            continue
        p += len(key) + 2
        if kind == "double":
            value = float(re.match(NUMBER, text[p:]).group(1))  # atof
        else:
            match = (VECTOR4 if kind == "quaternion" else VECTOR3).match(text, p)
            assert match, f"{key}: sscanf would not read {text[p:p + 40]!r}"
            value = tuple(float(v) for v in match.groups())
        assert all(math.isfinite(v) for v in (value if isinstance(value, tuple) else (value,))), f"{key}: {value}"
        out[key] = value
    assert "attitude" in out or "quaternion" in out, "Did not receive attitude or quaternion"
    return out


def attitude_of(state: dict) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad) as ArduPilot takes them: from the quaternion when there is one."""
    if "quaternion" not in state:
        return state["attitude"]
    w, x, y, z = state["quaternion"]
    return (math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)), math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))),
            math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


@contextlib.contextmanager
def json_vehicle_process(airframe: str, *extra: str):
    """A sim-vehicle process serving the JSON interface on a free port: (process, its JSON port,
    the ArduPilot frame it announces)."""
    vehicle = VehicleProcess("--ardupilot-json", "udpin:127.0.0.1:0", "--idle-timeout", "120", *extra,
                             airframe=airframe)
    try:
        line = vehicle.proc.stdout.readline()
        assert "ardupilot-json listening on udp:127.0.0.1:" in line, line
        port = int(line.split("udp:127.0.0.1:")[1].split()[0])
        yield vehicle, port, line.split("FRAME_TYPE ")[1].split()[1].strip("():")
    finally:
        vehicle.stop()


@pytest.fixture
def json_vehicle(request):
    """The ``jmavsim`` quad (ArduPilot's X frame) served on a free port: (process, its JSON port)."""
    with json_vehicle_process("jmavsim", *getattr(request, "param", ())) as (vehicle, port, frame):
        assert frame == "X"
        yield vehicle, port


# -- the frame conventions (no sockets) ------------------------------------------------------------


def test_the_rotors_pick_the_ardupilot_quad_frame_and_its_servo_outputs():
    # ArduPilot quad X: motor 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW,
    # the order jMAVSim and PX4 use too
    assert servo_channels(load_airframe("jmavsim")) == ("X", 1, (0, 1, 2, 3))
    # RotorPy's crazyflie order: front-left, front-right, rear-right, rear-left
    assert servo_channels(load_airframe("rotorpy-crazyflie")) == ("X", 1, (2, 0, 3, 1))
    # the paper's "+": 1 front (spin -1: CCW), 2 right, 3 back, 4 left: ArduPilot's PLUSREV, whose
    # motor 1 is right (CW), 2 left (CW), 3 front (CCW), 4 back (CCW)
    assert servo_channels(load_airframe("paper")) == ("PLUSREV", 6, (2, 0, 3, 1))
    x = load_airframe("jmavsim")
    h_frame = dataclasses.replace(x, rotors=tuple(Rotor(r.x, r.y, -r.spin, r.output) for r in x.rotors))
    with pytest.raises(ValueError, match="none of ArduPilot's quad frames"):
        servo_channels(h_frame)  # the X positions with the spins reversed (ArduPilot's H, not handled)


@pytest.mark.parametrize("packet, why", [
    (struct.pack("<HHI16H", 12345, 400, 0, *[1000] * 16), "wrong magic"),
    (struct.pack("<HHI16H", MAGIC_16, 400, 0, *[1000] * 16)[:39], "short"),
    (struct.pack("<HHI32H", MAGIC_16, 400, 0, *[1000] * 32), "16-channel magic, 32 channels"),
    (struct.pack("<HHI16H", MAGIC_16, 0, 0, *[1000] * 16), "frame rate 0: an infinite step"),
    (struct.pack("<HHI16H", MAGIC_16, 400, 0, 3000, *[1000] * 15), "pulse of 3 ms"),
    (struct.pack("<HHI16H", MAGIC_16, 400, 0, 200, *[1000] * 15), "pulse of 0.2 ms"),
    (b"", "empty"),
])
def test_packets_arducopter_never_sends_are_refused(packet, why):
    assert parse_servo_packet(packet) is None, why


def test_the_packets_ardupilot_sends_are_read():
    assert parse_servo_packet(struct.pack("<HHI16H", MAGIC_16, 1200, 7, 1500, *[0] * 15)) == (1200, 7, [1500] + [0] * 15)
    rate, count, pwm = parse_servo_packet(struct.pack("<HHI32H", MAGIC_32, 400, 2 ** 32 - 1, *[1100] * 32))
    assert (rate, count, len(pwm)) == (400, 2 ** 32 - 1, 32)


# -- the protocol on real UDP ------------------------------------------------------------------------


def test_lockstep_one_step_per_packet_repeats_answered_again_and_a_restart_resets(json_vehicle):
    vehicle, port = json_vehicle
    ap = ArduPilotPeer(port)
    try:
        states = [ap.frame(k, [1000] * 4) for k in range(40)]  # motors at 0 (MOT_PWM_MIN)
        for k, s in enumerate(states):
            assert s["timestamp"] == pytest.approx((k + 1) / 400.0, abs=1e-12)  # one 2.5 ms step per packet
            assert s["position"] == (0.0, 0.0, 0.0)  # on the ground (NED)
            assert s["accel_body"] == pytest.approx((0.0, 0.0, -9.81), abs=1e-9)  # +1 g up, FRD
            assert s["gyro"] == (0.0, 0.0, 0.0) and s["quaternion"] == (1.0, 0.0, 0.0, 0.0)
        # ArduPilot's re-send (no answer for 1 s): the same frame_count, answered again, not stepped
        again = ap.frame(39, [2000] * 4)
        assert again == states[-1]
        # the frame rate is the step: 1/500 s, then 1/1000 s; the clock stays continuous
        t = states[-1]["timestamp"]
        assert ap.frame(40, [1000] * 4, frame_rate=500)["timestamp"] == pytest.approx(t + 1 / 500, abs=1e-12)
        assert ap.frame(41, [1000] * 4, frame_rate=1000)["timestamp"] == pytest.approx(t + 1 / 500 + 1 / 1000, abs=1e-12)
        # climb for 0.5 s, then ArduPilot restarts (frame_count back to 0): a new flight from the start
        for k in range(42, 242):
            s = ap.frame(k, [1800] * 4, frame_rate=400)
        assert s["position"][2] < -0.1 and s["velocity"][2] < -0.5  # NED: up is negative
        restarted = ap.frame(0, [1000] * 4)
        assert restarted["timestamp"] == pytest.approx(1 / 400, abs=1e-12) and ap.physics_resets == 1
        assert restarted["position"] == (0.0, 0.0, 0.0) and restarted["velocity"] == (0.0, 0.0, 0.0)
        # a gap in frame_count (lost packets) is stepped once and counted
        assert ap.frame(5, [1000] * 4)["timestamp"] == pytest.approx(2 / 400, abs=1e-12)
    finally:
        ap.close()
    stats = vehicle.stats()["ardupilot_json"]
    assert stats["frames"] == 40 + 2 + 200 + 2 and stats["repeated_frames"] == 1
    assert stats["resets"] == 1 and stats["skipped_frames"] == 4 and stats["rate_changes"] == 3
    assert stats["bad_packets"] == 0


@pytest.mark.parametrize("json_vehicle", [("--initial", "0", "0", "-5")], indirect=True)
def test_hover_pwm_holds_altitude_airborne_and_a_motor_failure_changes_the_dynamics(json_vehicle):
    vehicle, port = json_vehicle
    ap = ArduPilotPeer(port)
    hover = [JMAVSIM_HOVER_PWM] * 4
    try:
        first = ap.frame(0, hover)
        assert first["position"][2] == pytest.approx(-5.0, abs=1e-3)  # 5 m up, NED
        for k in range(1, 800):  # 2 s of hover
            s = ap.frame(k, hover)
        thrust = 4 * 4.0 * (round(JMAVSIM_HOVER_PWM) - 1000) / 1000  # the integer pulses sent, N
        # vertical specific force = thrust / m (FRD -z); the altitude moves only by the rounding
        assert s["accel_body"][2] == pytest.approx(-thrust / 0.8, abs=1e-6)
        drift = 0.5 * (thrust / 0.8 - 9.81) * 2.0 ** 2
        assert s["position"][2] == pytest.approx(-5.0 - drift, abs=1e-3) and abs(drift) < 0.03
        assert max(abs(a) for a in attitude_of(s)) < 1e-9 and s["gyro"] == pytest.approx((0, 0, 0), abs=1e-9)
        # motor 1 (SERVO1, front-right, counter-clockwise) off, injected by a MAVLink peer
        link = connected_ground_link(vehicle)
        assert link.command(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SYSTEM_MOTOR,
                            mavlink.FAILURE_TYPE_OFF, 1, 0, 0, 0, 0) == mavlink.MAV_RESULT_ACCEPTED
        link.close()
        failed = [ap.frame(k, hover) for k in range(800, 840)]  # 0.1 s without motor 1
        p, q, r = failed[3]["gyro"]  # 10 ms in, before the tilt couples the axes
        # the right front side drops: roll right (+p), nose down (-q), each by 1.96 N x 0.1167 m /
        # 0.005 kg m^2 = 45.7 rad/s^2; the missing counter-clockwise rotor's reaction torque (its
        # clockwise yaw, 1.96 N x 0.0125 m) leaves the clockwise ones': yaw left (-r), 2.7 rad/s^2
        assert p == pytest.approx(0.457, rel=0.05) and q == pytest.approx(-0.457, rel=0.05)
        assert r == pytest.approx(-0.027, rel=0.1)
        assert failed[-1]["gyro"][0] > 4.0 and failed[-1]["gyro"][1] < -4.0  # and on it goes
        assert failed[-1]["accel_body"][2] == pytest.approx(-0.75 * thrust / 0.8, abs=0.05)  # three rotors push
    finally:
        ap.close()
    assert vehicle.stats()["ardupilot_json"]["frames"] == 840


def ardupilot_mix(frame: str, throttle: float, roll: float, pitch: float, yaw: float) -> list[float]:
    """The pulses (us) of SERVO1..4 for motor outputs throttle + the demands, through ArduPilot's
    mixer factors: roll cos(angle + 90 deg), pitch cos(angle), the yaw factor (AP_MotorsMatrix::add_motor;
    the frames' angles and yaw factors as setup_quad_matrix gives them)."""
    motors = {"X": ((45, 1), (-135, 1), (-45, -1), (135, -1)),
              "PLUSREV": ((90, -1), (-90, -1), (0, 1), (180, 1))}[frame]
    return [1000.0 + 1000.0 * (throttle + roll * math.cos(math.radians(a + 90)) + pitch * math.cos(math.radians(a))
                               + yaw * f) for a, f in motors]


@pytest.mark.parametrize("airframe, frame, hover", [("jmavsim", "X", 0.4905), ("paper", "PLUSREV", 0.9677)])
@pytest.mark.parametrize("axis", range(3))
def test_ardupilots_mixer_turns_the_vehicle_the_way_it_demands(airframe, frame, hover, axis):
    """A roll, pitch or yaw demand mixed as ArduPilot mixes it for the frame the vehicle announces
    turns the vehicle that way (FRD: roll right, nose up, nose right), and only that way: the
    servo outputs reach the right rotors, and the spins are ArduPilot's."""
    with json_vehicle_process(airframe, "--initial", "0", "0", "-5") as (vehicle, port, announced):
        assert announced == frame
        ap = ArduPilotPeer(port)
        try:
            demand = [0.0, 0.0, 0.0]
            for k in range(4):  # level at hover (the paper's "+" rotors: output^2 x 3.14 N = 2.94 N)
                ap.frame(k, ardupilot_mix(frame, hover, *demand))
            demand[axis] = 0.02
            for k in range(4, 12):  # 20 ms of the demand
                s = ap.frame(k, ardupilot_mix(frame, hover, *demand))
        finally:
            ap.close()
    rates = s["gyro"]
    assert rates[axis] > 0.002
    assert all(abs(rates[i]) < 1e-3 * rates[axis] for i in range(3) if i != axis)


class ScriptedAutopilot:
    """A minimal autopilot on the JSON state alone, as ArduPilot would fly it: position PID ->
    tilt and thrust, attitude PD -> roll, pitch, yaw demands, ArduPilot's X mixer -> pulses.
    Gains for the ``jmavsim`` quad (0.8 kg, 4 N rotors at 0.1167 m, C_d/C_t 0.0125 m): position
    poles -2 and -1 +- 1j rad/s, attitude 10 rad/s, yaw 5 rad/s."""

    MASS, G, ROTOR_MAX = 0.8, 9.81, 4.0
    ROLL_GAIN = 4 * ROTOR_MAX * 0.7071 * 0.1167 / 0.005  #: rad/s^2 of roll (and pitch) per unit demand
    YAW_GAIN = 4 * ROTOR_MAX * 0.0125 / 0.009  #: rad/s^2 of yaw per unit demand

    def __init__(self, hold, dt: float):
        self.hold, self.dt = hold, dt  #: NED, m; s a frame
        self.integral = [0.0, 0.0, 0.0]  #: of the position error, m s

    def pulses(self, state) -> list[float]:
        (n, e, d), (vn, ve, vd) = state["position"], state["velocity"]
        roll, pitch, yaw = attitude_of(state)
        p, q, r = state["gyro"]
        errors = [x - h for x, h in zip((n, e, d), self.hold)]
        self.integral = [i + err * self.dt for i, err in zip(self.integral, errors)]
        ax, ay, az = (-6.0 * err - 4.0 * v - 4.0 * i for err, v, i in zip(errors, (vn, ve, vd), self.integral))
        thrust = self.MASS * (self.G - az) / (math.cos(roll) * math.cos(pitch))
        roll_d, pitch_d = ay / self.G, -ax / self.G  # yaw held at 0: body axes along north and east
        demand_roll = (100.0 * (roll_d - roll) - 14.0 * p) / self.ROLL_GAIN
        demand_pitch = (100.0 * (pitch_d - pitch) - 14.0 * q) / self.ROLL_GAIN
        demand_yaw = (25.0 * (0.0 - yaw) - 10.0 * r) / self.YAW_GAIN
        return ardupilot_mix("X", thrust / (4 * self.ROTOR_MAX), demand_roll, demand_pitch, demand_yaw)


@pytest.mark.parametrize("json_vehicle", [("--initial", "0.3", "-0.2", "-5")], indirect=True)
def test_an_autopilot_flying_on_the_json_state_holds_a_point_and_feels_a_motor_loss(json_vehicle):
    """The state and the servo outputs together, closed loop: a scripted autopilot flying on the
    JSON fields only brings the vehicle from 0.3 m north, 0.2 m west to its hold point and holds it;
    a 30 % loss of effectiveness on motor 1 (SIM_MOT1, set over the UDP hub) at 5 s pushes it off,
    and the loop's integrator brings it back."""
    vehicle, port = json_vehicle
    ap, pilot = ArduPilotPeer(port), ScriptedAutopilot(hold=(0.0, 0.0, -5.0), dt=1 / 400)
    state, errors = ap.frame(0, [JMAVSIM_HOVER_PWM] * 4), []
    try:
        for k in range(1, 4001):  # 10 s
            if k == 2000:
                link = connected_ground_link(vehicle)
                link.set_params({"SIM_MOT1_VAL": 0.3, "SIM_MOT1_TYPE": 1.0})  # LOE from now
                link.close()
            state = ap.frame(k, pilot.pulses(state))
            errors.append(math.dist(state["position"], pilot.hold))
    finally:
        ap.close()
    assert max(errors[1600:1999]) < 0.01  # 4-5 s: settled to under 1 cm
    assert 0.1 < max(errors[2000:]) < 1.0  # the loss shows
    assert max(errors[3600:]) < 0.03  # 9-10 s: back
    roll, pitch, yaw = attitude_of(state)
    # level again (the position integrator tilts the demand against the weak rotor), and turned left
    # by the yaw torque the weak counter-clockwise rotor no longer gives (no yaw integrator)
    assert max(abs(roll), abs(pitch)) < math.radians(0.5) and yaw < -math.radians(1.0)
    assert vehicle.stats()["ardupilot_json"]["frames"] == 4001


def test_on_the_ground_the_vehicle_rests_below_hover_and_climbs_above(json_vehicle):
    vehicle, port = json_vehicle
    ap = ArduPilotPeer(port, channels=32)  # SERVO_32_ENABLE: the 32-channel packet
    try:
        for k in range(400):  # 1 s at 90 % of hover thrust: it stays down
            s = ap.frame(k, [1000 + 0.9 * (JMAVSIM_HOVER_PWM - 1000)] * 4)
        assert s["position"] == (0.0, 0.0, 0.0) and s["accel_body"] == pytest.approx((0, 0, -9.81), abs=1e-9)
        for k in range(400, 800):  # 1 s at 120 %: lift-off and climb
            s = ap.frame(k, [1000 + 1.2 * (JMAVSIM_HOVER_PWM - 1000)] * 4)
        assert s["position"][2] < -0.5 and s["velocity"][2] < -1.0
        assert s["position"][:2] == (0.0, 0.0) and max(abs(a) for a in attitude_of(s)) < 1e-9
    finally:
        ap.close()


def test_bad_packets_are_counted_not_stepped_and_the_flight_goes_on(tmp_path):
    truth = tmp_path / "truth.csv"
    with json_vehicle_process("jmavsim", "--truth-log", str(truth)) as (vehicle, port, _):
        ap = ArduPilotPeer(port)
        try:
            t = ap.frame(0, [1000] * 4)["timestamp"]
            bad = [struct.pack("<HHI16H", 1, 400, 1, *[1000] * 16), b"\x1a\x48\x90", b"",
                   struct.pack("<HHI16H", MAGIC_16, 0, 1, *[1000] * 16),
                   struct.pack("<HHI16H", MAGIC_16, 400, 1, 65535, *[1000] * 15),
                   struct.pack("<HHI16H", MAGIC_16, 400, 1, *[1000] * 16) + b"\0"]
            for packet in bad:
                ap.sock.sendto(packet, ap.target)
            state = ap.frame(1, [1000] * 4)  # the next good one is the only one answered, one step on
            assert state["timestamp"] == pytest.approx(t + 1 / 400, abs=1e-12)
        finally:
            ap.close()
        stats = vehicle.stats()["ardupilot_json"]
    assert stats["bad_packets"] == len(bad) and stats["frames"] == 2
    rows = truth.read_text().splitlines()  # the truth of every step, and only of steps
    assert rows[0].startswith("t,") and [float(r.split(",")[0]) for r in rows[1:]] == [0.0025, 0.005]


def test_a_truth_log_on_a_full_disk_is_counted_and_the_flight_goes_on():
    """/dev/full fails every write with ENOSPC: the first flush (before any packet) fails, and
    from then on every step's row is dropped and counted, the vehicle answering each packet and
    ending with its stats line (the error used to escape the step and kill the process)."""
    with json_vehicle_process("jmavsim", "--truth-log", "/dev/full") as (vehicle, port, _):
        ap = ArduPilotPeer(port)
        try:
            for k in range(600):  # more rows than the file's 64 KiB buffer holds
                state = ap.frame(k, [1000] * 4)
            assert state["timestamp"] == pytest.approx(600 / 400, abs=1e-9)
        finally:
            ap.close()
        stats = vehicle.stats()
    assert stats["ardupilot_json"]["frames"] == 600
    assert stats["truth_log_failed"] == "/dev/full: No space left on device" and stats["truth_log_dropped"] == 600


def no_answer_waiting(peer: ArduPilotPeer) -> bool:
    """True if nothing was sent to ``peer``. Loopback UDP delivers at the send, and the server
    handles its datagrams in order: once a later sender got its answer, any answer to ``peer``
    would already be queued."""
    return not select.select([peer.sock], [], [], 0.0)[0]


def test_a_stray_sender_cannot_reset_or_drive_the_vehicle_of_the_peer(json_vehicle):
    """The first sender is the peer; another loopback sender's frame 0 (a "restart") and full
    throttle are counted, not answered, not stepped, while the peer keeps flying."""
    vehicle, port = json_vehicle
    ap, stray = ArduPilotPeer(port), ArduPilotPeer(port)
    try:
        for k in range(100):
            s = ap.frame(k, [1800] * 4)
        assert s["position"][2] < -0.01  # climbing (NED)
        stray.send(0, [1000] * 4)  # frame_count back to 0: a reset, were it the peer
        stray.send(200, [2000] * 4)
        after = ap.frame(100, [1800] * 4)
        assert no_answer_waiting(stray)
        assert after["timestamp"] == pytest.approx(101 / 400, abs=1e-12)  # one step on: no new flight
        assert after["position"][2] < s["position"][2]
        assert ap.frame(101, [1800] * 4)["timestamp"] == pytest.approx(102 / 400, abs=1e-12)  # not 201
    finally:
        ap.close()
        stray.close()
    stats = vehicle.stats()["ardupilot_json"]
    assert stats["foreign_packets"] == 2 and stats["resets"] == 0 and stats["peer_changes"] == 0
    assert stats["frames"] == 102


@contextlib.contextmanager
def json_side_in_process(peer_timeout: float):
    """An ArduPilotJsonServer (jmavsim quad) in this process on a free loopback port, served by
    ``serve()`` (one datagram, waited for up to 30 s), so the peer timeout can be set."""
    from sim_vehicle.ardupilot_server import ArduPilotJsonServer
    from sim_vehicle.server import VehicleServer
    from sim_vehicle.vehicle import Vehicle

    hub = VehicleServer(Vehicle(load_airframe("jmavsim"), dt=1 / 400), ("127.0.0.1", 0), telemetry_rate=400.0)
    side = ArduPilotJsonServer(hub, ("127.0.0.1", 0), peer_timeout=peer_timeout)

    def serve() -> None:
        assert select.select([side.sock], [], [], 30.0)[0], "no datagram came"
        data, address = side.sock.recvfrom(2048)
        side.handle(data, address)

    try:
        yield side, serve
    finally:
        side.sock.close()
        side.close()


def test_after_the_peer_falls_silent_a_new_sender_takes_over_with_a_new_flight(capsys, monkeypatch):
    """A restarted ArduPilot comes back on a new port: within the peer timeout it is ignored (its
    re-sends wait), after it the new sender is the peer and flies a new flight from the start.
    The server's wall clock is one the test advances, so a busy machine cannot stretch a window."""
    wall = [100.0]  #: s, what the server reads as time.monotonic()
    monkeypatch.setattr("sim_vehicle.ardupilot_server.time", types.SimpleNamespace(monotonic=lambda: wall[0]))
    with json_side_in_process(peer_timeout=0.2) as (side, serve):
        old, new = ArduPilotPeer(side.address[1]), ArduPilotPeer(side.address[1])
        old_port = old.sock.getsockname()[1]
        try:
            for k in range(50):
                old.send(k, [1800] * 4)
                serve()
                old.receive()
            flown = side.vehicle.t
            wall[0] += 0.15  # the old peer silent for less than its 0.2 s: still the peer
            new.send(0, [1000] * 4)
            serve()
            assert no_answer_waiting(new) and side.counters["foreign_packets"] == 1
            wall[0] += 0.35  # silent for 0.5 s: gone
            new.send(0, [1000] * 4)
            serve()
            first = new.receive()
            assert flown == pytest.approx(50 / 400) and first["timestamp"] == pytest.approx(1 / 400, abs=1e-12)
            assert first["position"] == (0.0, 0.0, 0.0) and first["velocity"] == (0.0, 0.0, 0.0)
            old.send(50, [2000] * 4)  # the old one, back, is now the stranger
            serve()
            assert no_answer_waiting(old)
            new.send(1, [1000] * 4)
            serve()
            assert new.receive()["timestamp"] == pytest.approx(2 / 400, abs=1e-12)
        finally:
            old.close()
            new.close()
        assert side.counters["peer_changes"] == 1 and side.counters["foreign_packets"] == 2
        assert side.counters["frames"] == 52 and side.counters["resets"] == 0
    err = capsys.readouterr().err  # the first foreign packet is reported once, naming both
    assert err.count("ignored: the peer is") == 1 and f"127.0.0.1:{old_port} (another" in err


def test_a_lost_answer_repeats_the_last_state_and_the_clock_catches_up(json_vehicle):
    vehicle, port = json_vehicle
    ap = ArduPilotPeer(port)
    try:
        for k in range(10):
            before = ap.frame(k, [1000] * 4)
        link = connected_ground_link(vehicle)
        link.set_param("SIM_LINK_LOSS", 1.0)  # every datagram lost
        lost = [ap.frame(k, [1000] * 4) for k in range(10, 15)]
        link.set_param("SIM_LINK_LOSS", 0.0)
        link.close()
        after = ap.frame(15, [1000] * 4)
    finally:
        ap.close()
    assert all(s == before for s in lost)  # ArduPilot reads the previous state: its clock waits
    assert after["timestamp"] == pytest.approx(16 / 400, abs=1e-12)  # the physics stepped on meanwhile
    stats = vehicle.stats()["ardupilot_json"]
    assert stats["lost_replies"] == 5 and stats["lost_servos"] == 5 and stats["frames"] == 16


def test_the_hub_keeps_serving_its_peers_at_the_telemetry_rate_whatever_ardupilot_steps_at(json_vehicle):
    """Beside ArduPilot, a MAVLink peer gets the telemetry 250 times a second of simulated time (the
    default --telemetry-rate), and SET_MESSAGE_INTERVAL counts in those samples (50 Hz: one in five)."""
    vehicle, port = json_vehicle
    link = connected_ground_link(vehicle)
    ap = ArduPilotPeer(port)
    try:
        assert link.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                            20000, 0, 0, 0, 0, 0) == mavlink.MAV_RESULT_ACCEPTED  # 50 Hz
        link.receive(0.2)  # what was sent before
        received = []
        for k in range(400):  # 1 s at 400 Hz
            ap.frame(k, [1000] * 4)
            if k % 40 == 39:  # read as they come: 250 samples unread would fill a default socket buffer
                link.heartbeat()  # and stay a peer however slowly a busy machine steps (5 s silent: dropped)
                while batch := link.receive(0.0):
                    received += batch
        while batch := link.receive(0.5):
            received += batch
    finally:
        ap.close()
        link.close()
    attitude_ms = [m.time_boot_ms for m in received if m.get_type() == "ATTITUDE"]
    position_ms = [m.time_boot_ms for m in received if m.get_type() == "LOCAL_POSITION_NED"]
    # 250 samples a simulated second, each at the first 2.5 ms step on or after its 4 ms mark
    assert attitude_ms[0] <= 5 and attitude_ms[-1] == 1000 and 249 <= len(attitude_ms) <= 251
    assert all(2 <= b - a <= 6 for a, b in zip(attitude_ms, attitude_ms[1:]))  # ms, rounded
    assert 49 <= len(position_ms) <= 51  # one sample in five
    assert all(17 <= b - a <= 23 for a, b in zip(position_ms, position_ms[1:]))


def test_a_telemetry_request_before_the_first_step_is_refused_not_fatal(json_vehicle):
    """No sample is published before ArduPilot's first frame: REQUEST_MESSAGE of ATTITUDE then was
    a struct.error (time_boot_ms -1) that killed the vehicle; now TEMPORARILY_REJECTED, and
    ACCEPTED with the sample once there is one."""
    vehicle, port = json_vehicle
    link = connected_ground_link(vehicle)
    ap = ArduPilotPeer(port)
    request = (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_ATTITUDE)
    try:
        assert link.command(*request) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        ap.frame(0, [1000] * 4)
        assert link.command(*request) == mavlink.MAV_RESULT_ACCEPTED
    finally:
        ap.close()
        link.close()
    assert vehicle.stats()["ardupilot_json"]["frames"] == 1


def test_the_json_server_binds_only_the_loopback_unless_told():
    out = subprocess.run([sys.executable, "-m", "sim_vehicle", "--ardupilot-json", "udpin:0.0.0.0:0"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--ardupilot-json on 0.0.0.0 exposes the vehicle" in out.stderr
    out = subprocess.run([sys.executable, "-m", "sim_vehicle", "--ardupilot-json", "tcpin:127.0.0.1:9002"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--ardupilot-json takes udpin:HOST:PORT" in out.stderr


ARDUPILOT_BIN = os.environ.get("QUADFTC_ARDUPILOT_BIN")


@pytest.mark.slow
@pytest.mark.skipif(not ARDUPILOT_BIN, reason="QUADFTC_ARDUPILOT_BIN is not set: no ArduPilot SITL build (arducopter) "
                    "here; none can be built on this machine (docs/simulators.md)")
def test_arducopter_sitl_connects_and_steps_the_vehicle(json_vehicle, tmp_path):
    """A real ArduCopter SITL binary (``arducopter``, built with ``./waf copter``) on the JSON model
    steps the vehicle in lockstep and reads what it is sent (it reports no missing field)."""
    vehicle, port = json_vehicle
    proc = subprocess.Popen([ARDUPILOT_BIN, "--model", "JSON:127.0.0.1", "--speedup", "10", "--sim-port-out", str(port),
                             "-I", "0"], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if "JSON received:" in "".join(lines[-12:]) and any("velocity" in x for x in lines[-8:]):
                break
        assert not any("Failed to find" in x or "mandatory" in x for x in lines), "".join(lines)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    assert vehicle.stats()["ardupilot_json"]["frames"] > 0
