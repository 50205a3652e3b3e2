"""sim-vehicle as the *simulator* side of the PX4 simulator MAVLink API (``--px4-sim``).

A PX4-API autopilot (PX4 SITL, or ``quadftc fly --link px4-sim``) connects over TCP; after its
HEARTBEAT the vehicle runs in lockstep: it sends HIL_STATE_QUATERNION, HIL_SENSOR and, when one is
due, HIL_GPS for the current instant, waits for the HIL_ACTUATOR_CONTROLS that answers, turns the
per-motor outputs into rotor thrusts through the airframe's rotors and ``[simulator]`` options,
and steps. Every fault of the vehicle still applies (rotor thrusts enter the same pipeline as any
command; sensor faults act on what the sensors measure; link faults on this link), and the UDP
hub keeps serving its peers (parameters, INJECT_FAILURE, the TUI's telemetry).

Connecting: the first TCP client that sends a HEARTBEAT within HANDSHAKE_TIMEOUT s of wall time
is the autopilot. A client that closes or stays silent before that (a port scan, a stray tool)
is dropped and counted (``dropped_connections``), and the next one is accepted: it neither ends
the vehicle nor holds the slot. Once the autopilot has said HEARTBEAT it is the only one; when it
closes the connection the vehicle's run ends (a restarted PX4 needs a restarted sim-vehicle:
the vehicle's state is that of the flight PX4 left).

Start-up: an autopilot may send nothing until its clock moves (PX4 takes its time from
HIL_SENSOR and answers only once its controllers run), so until the first answer the vehicle
steps on with the motors off, waiting at most STARTUP_WAIT s of wall time for each step; from
the first answer on it waits for every step's answer (``time_usec`` equal to the step's).

The sensors (sim_vehicle.sensors) are the measured state (sensor faults applied) plus the seeded
noise and bias of real sensors: HIL_SENSOR carries the specific force and body rates of the IMU,
the Earth's field in the body frame, and the barometer; HIL_GPS the position and velocity, at
the GPS's rate and latency. HIL_STATE_QUATERNION is the measured state without sensor noise
(PX4 reads it as ground truth only; ``quadftc fly --link px4-sim`` flies on it). What it sends
follows the airframe's ``[simulator]`` options, quirks included, so that the same file describes
the vehicle on both sides of the link.
"""

from __future__ import annotations

import math
import select
import socket
import sys
import time

from quadftc.common.frames import euler_to_quaternion, paper_to_ned
from quadftc.common.mavlink.codec import Encoder, mavlink
from sim_vehicle.sensors import SensorModel, local_to_global
from sim_vehicle.server import VehicleServer
from sim_vehicle.simulator_side import SimulatorSide, rotate_ned_to_body, specific_force_frd

ORIGIN = (47.397742, 8.545594, 488.0)  #: lat, lon (deg), altitude (m) of the local origin (PX4's default)
MAG_NED = (0.21, 0.01, 0.43)  #: Earth field, gauss (Zurich: 0.48 G, inclination 64 deg, declination 3 deg)
SENSOR_FIELDS = 7 | 56 | 448 | 512 | 2048 | 4096  #: accel, gyro, mag, abs pressure, pressure alt, temperature
STARTUP_WAIT = 0.02  #: s of wall time to wait for each step's answer until the autopilot first answers
ANSWER_PATIENCE = 5.0  #: s of wall time to wait for an answer once the autopilot answers (then step on, counted)
HANDSHAKE_TIMEOUT = 30.0  #: s of wall time a new connection has to send its HEARTBEAT before it is dropped


class Px4ApiServer(SimulatorSide):
    """Serve one PX4-API autopilot over TCP next to the vehicle's UDP hub."""

    def __init__(self, hub: VehicleServer, listen: tuple[str, int], sensors: SensorModel | None = None,
                 truth_log=None, handshake_timeout: float = HANDSHAKE_TIMEOUT):
        super().__init__(hub, truth_log)
        self.sensors = sensors if sensors is not None else SensorModel()
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(listen)
        self.listener.listen(1)
        self.address = self.listener.getsockname()
        self.conn = self.parser = None  #: the autopilot's connection and its MAVLink parser
        self.handshake_timeout = handshake_timeout
        self.enc = Encoder(1, 1)
        self.autopilot_armed = hub.armed  #: the SAFETY_ARMED flag of the autopilot's last HIL_ACTUATOR_CONTROLS
        self.sample_usec = -1  #: time_usec of the last step sent
        self.answered_once = False  #: the autopilot has answered a step: lockstep from now on
        self.counters = {"steps_answered": 0, "startup_steps": 0, "stale_controls": 0, "bad_controls": 0,
                         "unanswered_steps": 0, "gps_fixes": 0, "lost_steps": 0, "lost_controls": 0,
                         "dropped_connections": 0, "bad_frames": 0}
        self.ned = [0.0] * 12

    # -- sending ----------------------------------------------------------------------------------

    def _send(self, msg) -> None:
        frame = self.enc.pack(msg)
        if self.hub.tlog:
            self.hub.tlog.write(frame)
        self.conn.sendall(frame)

    def publish(self) -> bool:
        """HIL_STATE_QUATERNION, HIL_SENSOR and a due HIL_GPS of the current instant (sensor faults
        apply); False if the link lost them (SIM_LINK_LOSS), so that no answer will come."""
        v, af, hub = self.vehicle, self.vehicle.airframe, self.hub
        sim = af.simulator
        measured = hub.measurement
        valid = v.measure(measured)  # a dropped sample (SIM_S_*_DROP) loses the GPS fix; the IMU ticks on (lockstep)
        n = self.ned
        paper_to_ned(measured, n)
        usec = self.sample_usec = int(round(v.t * 1e6))
        fix = self.sensors.gps(v.t, n[0], n[1], n[2], n[3], n[4], n[5], take=valid)
        if hub.link.active and hub.link.lost("down"):
            self.counters["lost_steps"] += 1
            return False
        q = euler_to_quaternion(n[6], n[7], n[8])
        lat, lon, alt = local_to_global(ORIGIN, n[0], n[1], n[2])
        if sim.altitude == "ned_z":
            alt = n[2]
        flip = -1.0 if sim.body_rates == "flu" else 1.0
        accel = specific_force_frd(v, n[6], n[7], n[8])
        self._send(mavlink.MAVLink_hil_state_quaternion_message(
            usec, q, n[9], flip * n[10], flip * n[11], _int32(lat * 1e7), _int32(lon * 1e7),
            _int32(alt * 1000.0), *(_int16(100.0 * n[i]) for i in (3, 4, 5)), 0, 0,
            *(_int16(a / 9.80665 * 1000.0) for a in accel)))
        if fix is not None:
            self._send_gps(fix)
        mag = rotate_ned_to_body(MAG_NED, n[6], n[7], n[8])
        self._send(mavlink.MAVLink_hil_sensor_message(
            usec, *self.sensors.hil_sensor(accel, (n[9], n[10], n[11]), mag, -n[2]), SENSOR_FIELDS, 0))
        return True

    def _send_gps(self, fix) -> None:
        lat, lon, alt = local_to_global(ORIGIN, fix.north, fix.east, fix.down)
        s = self.sensors.spec
        cog = math.degrees(math.atan2(fix.ve, fix.vn)) % 360.0
        self._send(mavlink.MAVLink_hil_gps_message(
            int(round(fix.t * 1e6)), 3, _int32(lat * 1e7), _int32(lon * 1e7), _int32(alt * 1000.0),
            _uint16(s.gps_eph * 100.0), _uint16(s.gps_epv * 100.0), _uint16(100.0 * math.hypot(fix.vn, fix.ve)),
            _int16(100.0 * fix.vn), _int16(100.0 * fix.ve), _int16(100.0 * fix.vd), min(int(cog * 100.0), 35999),
            s.gps_satellites))
        self.counters["gps_fixes"] += 1

    # -- receiving --------------------------------------------------------------------------------

    def apply(self, msg) -> bool:
        """A HIL_ACTUATOR_CONTROLS: per-motor outputs -> rotor thrusts -> the vehicle's command
        (through the link's loss and delay, SIM_LINK_*). False for non-finite outputs (refused,
        counted: the last command holds)."""
        outputs = [msg.controls[rotor.output] for rotor in self.vehicle.airframe.rotors]
        if not all(math.isfinite(c) for c in outputs):
            self.counters["bad_controls"] += 1
            return False
        armed = bool(msg.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)  # the autopilot arms through its mode
        if armed != self.autopilot_armed:  # its changes only: a crash stays until it disarms and arms again
            self.autopilot_armed = armed
            self.hub.set_armed(armed, "armed by the PX4-API autopilot" if armed else "disarmed by the PX4-API autopilot")
        if not self.drive(self.rotor_thrusts(outputs)):
            self.counters["lost_controls"] += 1  # dropped: the last command holds
        return True

    def _messages(self, timeout: float) -> list:
        """Serve the UDP hub and return what the autopilot sent within ``timeout`` s."""
        readable = select.select([self.conn, self.hub.sock], [], [], timeout)[0]
        if self.hub.sock in readable:
            self.hub.receive(block=False)
        if self.conn not in readable:
            return []
        data = self.conn.recv(65536)
        if not data:
            raise ConnectionError("the autopilot closed the connection")
        messages = self.parser.parse_buffer(data) or []
        good = [m for m in messages if not isinstance(m, mavlink.MAVLink_bad_data)]
        self.counters["bad_frames"] += len(messages) - len(good)  # corrupted or unknown: dropped
        return good

    def await_answer(self) -> bool:
        """Wait for the HIL_ACTUATOR_CONTROLS of the step just sent and apply it; before the
        autopilot's first answer wait at most STARTUP_WAIT s, after it ANSWER_PATIENCE s (then
        the step goes on, counted and reported once). True if the step was answered."""
        patience = ANSWER_PATIENCE if self.answered_once else STARTUP_WAIT
        deadline = time.monotonic() + patience
        while self.hub.running:
            wait = deadline - time.monotonic()
            if wait < 0.0:
                self._unanswered()
                return False
            for msg in self._messages(min(wait, 1.0)):
                if msg.get_type() != "HIL_ACTUATOR_CONTROLS":
                    continue
                if self.hub.tlog:
                    self.hub.tlog.write(msg.get_msgbuf())
                if msg.time_usec != self.sample_usec:
                    self.counters["stale_controls"] += 1  # an answer to an earlier step (start-up)
                    continue
                self.apply(msg)  # bad outputs are counted; the last command holds and the step goes on
                self.answered_once = True
                self.counters["steps_answered"] += 1
                return True
        return False

    def _unanswered(self) -> None:
        if not self.answered_once:
            self.counters["startup_steps"] += 1
            return
        self.counters["unanswered_steps"] += 1
        if self.counters["unanswered_steps"] == 1:
            text = (f"px4-sim: step at {self.vehicle.t:.3f} s unanswered for {ANSWER_PATIENCE:g} s, stepping on "
                    "(a sample rate above the autopilot's loop rate? PX4 SITL answers 250 Hz)")
            self.hub.send_statustext(text[:50], mavlink.MAV_SEVERITY_WARNING)
            print(f"sim-vehicle: {text}", file=sys.stderr, flush=True)

    def accept(self) -> bool:
        """Wait for the autopilot, serving the hub meanwhile: the first connection whose HEARTBEAT
        comes within ``handshake_timeout`` s (others dropped, counted). False if stopped first."""
        hub = self.hub
        while hub.running:
            self.housekeeping()
            readable = select.select([self.listener, hub.sock], [], [], 0.2)[0]
            if hub.sock in readable:
                hub.receive(block=False)
            if self.listener not in readable:
                continue
            self.conn, _ = self.listener.accept()
            self.conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.parser = mavlink.MAVLink(None, 0, 0)  # nothing of a dropped connection's bytes
            self.parser.robust_parsing = True
            if self._handshake():
                return True
            self.counters["dropped_connections"] += 1
            self.conn.close()
            self.conn = None
        return False

    def _handshake(self) -> bool:
        """True once the new connection has sent a HEARTBEAT; False if it closed, or stayed
        silent for ``handshake_timeout`` s."""
        deadline = time.monotonic() + self.handshake_timeout
        while self.hub.running and time.monotonic() < deadline:
            self.housekeeping()
            try:
                if any(m.get_type() == "HEARTBEAT" for m in self._messages(0.2)):
                    return True
            except OSError:  # ConnectionError too: closed (reset) before its HEARTBEAT
                return False
        return False

    def run(self, until_sim_time: float = math.inf) -> None:
        """Accept an autopilot, then lockstep until it leaves or ``until_sim_time`` is reached."""
        hub = self.hub
        try:
            if not self.accept():
                return
            hub.send_statustext("px4-sim: autopilot connected")
            hub.publish_sample()  # the UDP peers (TUI, tools) see the flight too
            while hub.running and self.vehicle.t < until_sim_time:
                self.housekeeping()
                if self.publish():
                    self.await_answer()
                self.pace()
                self.step()
        except (ConnectionError, OSError) as exc:
            hub.send_statustext(f"px4-sim: {exc}")
        finally:
            if self.conn is not None:
                self.conn.close()
            self.listener.close()
            self.close()


def _int16(value: float) -> int:
    return int(max(-32768, min(32767, round(value))))


def _uint16(value: float) -> int:
    return int(max(0, min(65535, round(value))))


def _int32(value: float) -> int:
    """A field of int32 (lat, lon, alt): saturated, so that no sensor fault makes packing fail."""
    return int(max(-2147483648, min(2147483647, round(value))))
