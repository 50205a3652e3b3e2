"""sim-vehicle as the *simulator* side of the PX4 simulator MAVLink API (``--px4-sim``).

A PX4-API autopilot (PX4 SITL, or ``quadftc fly --link px4-sim``) connects over TCP; after its
HEARTBEAT the vehicle runs in lockstep: it sends HIL_STATE_QUATERNION and HIL_SENSOR for the
current instant, waits for the HIL_ACTUATOR_CONTROLS that answers, turns the per-motor outputs
into rotor thrusts through the airframe's rotors and ``[simulator]`` options, and steps. Every
fault of the vehicle still applies (rotor thrusts enter the same pipeline as any command), and
the UDP hub keeps serving its peers (parameters, INJECT_FAILURE, the TUI's telemetry).

What it sends follows the airframe's ``[simulator]`` options, quirks included, so that the same
file describes the vehicle on both sides of the link. HIL_SENSOR carries accelerometer, gyro,
magnetometer (a fixed Earth field) and barometer (ISA) values; no HIL_GPS is sent.
"""

from __future__ import annotations

import math
import select
import socket
import time

from quadftc.airframe import motors_to_channels
from quadftc.frames import euler_to_quaternion, paper_to_ned
from quadftc.link.codec import Encoder, mavlink
from sim_vehicle.server import VehicleServer

ORIGIN = (47.397742, 8.545594, 488.0)  #: lat, lon (deg), altitude (m) of the local origin (PX4's default)
EARTH_RADIUS = 6378137.0
MAG_NED = (0.21, 0.01, 0.43)  #: Earth field, gauss
SENSOR_FIELDS = 7 | 56 | 448 | 512 | 2048 | 4096  #: accel, gyro, mag, abs pressure, pressure alt, temperature


class Px4ApiServer:
    """Serve one PX4-API autopilot over TCP next to the vehicle's UDP hub."""

    def __init__(self, hub: VehicleServer, listen: tuple[str, int]):
        self.hub, self.vehicle = hub, hub.vehicle
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(listen)
        self.listener.listen(1)
        self.address = self.listener.getsockname()
        self.conn = None
        self.enc = Encoder(1, 1)
        self.parser = mavlink.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True
        self.bad_controls = 0
        self.autopilot_armed = hub.armed  #: the SAFETY_ARMED flag of the autopilot's last HIL_ACTUATOR_CONTROLS
        self.steps_answered = 0
        self.ned = [0.0] * 12

    # -- sending ----------------------------------------------------------------------------------

    def _send(self, msg) -> None:
        frame = self.enc.pack(msg)
        if self.hub.tlog:
            self.hub.tlog.write(frame)
        self.conn.sendall(frame)

    def publish(self) -> None:
        """HIL_STATE_QUATERNION and HIL_SENSOR of the current instant (sensor faults apply)."""
        v, af = self.vehicle, self.vehicle.airframe
        sim = af.simulator
        measured = self.hub.measurement
        if not v.measure(measured):
            measured = v.state  # a dropped sample still has to be answered in this API: send the truth
        n = self.ned
        paper_to_ned(measured, n)
        usec = int(round(v.t * 1e6))
        q = euler_to_quaternion(n[6], n[7], n[8])
        lat0, lon0, alt0 = ORIGIN
        lat = lat0 + math.degrees(n[0] / EARTH_RADIUS)
        lon = lon0 + math.degrees(n[1] / (EARTH_RADIUS * math.cos(math.radians(lat0))))
        alt = n[2] if sim.altitude == "ned_z" else alt0 - n[2]
        flip = -1.0 if sim.body_rates == "flu" else 1.0
        accel = self._specific_force_frd()
        self._send(mavlink.MAVLink_hil_state_quaternion_message(
            usec, q, n[9], flip * n[10], flip * n[11], _int32(lat * 1e7), _int32(lon * 1e7),
            _int32(alt * 1000.0), *(_int16(100.0 * n[i]) for i in (3, 4, 5)), 0, 0,
            *(_int16(a / 9.80665 * 1000.0) for a in accel)))
        mag = _rotate_ned_to_body(MAG_NED, n[6], n[7], n[8])
        height = -n[2]
        pressure = 1013.25 * min(max(1.0 - 2.25577e-5 * height, 0.0), 2.0) ** 5.25588  # ISA, held beyond +-44 km
        self._send(mavlink.MAVLink_hil_sensor_message(usec, *accel, n[9], n[10], n[11], *mag, pressure, 0.0, height,
                                                      25.0, SENSOR_FIELDS, 0))

    def _specific_force_frd(self) -> tuple[float, float, float]:
        """What an accelerometer measures, m/s^2, FRD: R^T (a - g); +1 g up at rest on the ground."""
        v = self.vehicle
        ax, ay, az = v.acceleration()
        az += v.airframe.gravity  # paper world frame, z up
        return _rotate_ned_to_body((ax, -ay, -az), v.state[6], -v.state[7], -v.state[8])

    # -- receiving --------------------------------------------------------------------------------

    def apply(self, msg) -> bool:
        """A HIL_ACTUATOR_CONTROLS: per-motor outputs -> rotor thrusts -> the vehicle's command."""
        af, sim = self.vehicle.airframe, self.vehicle.airframe.simulator
        top = af.motor_thrust_max if af.motor_thrust_max is not None else af.thrust_max / 4.0
        thrusts = []
        for rotor in af.rotors:
            c = msg.controls[rotor.output]
            if not math.isfinite(c):
                self.bad_controls += 1
                return False
            c = min(max(c, 0.0), 1.0)
            thrusts.append(af.thrust_coefficient * (c * sim.rotor_speed_max) ** 2 if sim.command == "speed" else c * top)
        armed = bool(msg.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)  # the autopilot arms through its mode
        if armed != self.autopilot_armed:  # its changes only: a crash stays until it disarms and arms again
            self.autopilot_armed = armed
            self.hub.set_armed(armed, "armed by the PX4-API autopilot" if armed else "disarmed by the PX4-API autopilot")
        self.vehicle.set_command(*(motors_to_channels(af, *thrusts) if self.hub.armed else (0.0, 0.0, 0.0, 0.0)))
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
        return [m for m in self.parser.parse_buffer(data) or [] if not isinstance(m, mavlink.MAVLink_bad_data)]

    def run(self, until_sim_time: float = math.inf) -> None:
        """Accept an autopilot, then lockstep until it leaves or ``until_sim_time`` is reached."""
        hub = self.hub
        next_beat = 0.0
        try:
            while self.conn is None and hub.running:  # wait for an autopilot, serving the hub meanwhile
                if time.monotonic() > next_beat:
                    hub._housekeeping(time.monotonic())
                    next_beat = time.monotonic() + 1.0
                readable = select.select([self.listener, hub.sock], [], [], 0.2)[0]
                if hub.sock in readable:
                    hub.receive(block=False)
                if self.listener in readable:
                    self.conn, _ = self.listener.accept()
                    self.conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            while hub.running and not any(m.get_type() == "HEARTBEAT" for m in self._messages(0.2)):
                pass
            hub.send_statustext("px4-sim: autopilot connected")
            while hub.running and self.vehicle.t < until_sim_time:
                now = time.monotonic()
                if now > next_beat:
                    hub._housekeeping(now)
                    next_beat = now + 1.0
                self.publish()
                hub.publish_sample()  # the UDP peers (TUI, tools) see the flight too
                answered = False
                while not answered and hub.running:
                    for msg in self._messages(1.0):
                        if msg.get_type() == "HIL_ACTUATOR_CONTROLS" and self.apply(msg):
                            answered = True
                self.steps_answered += 1
                for _ in range(hub.steps_per_sample):
                    self.vehicle.step()
                hub.watch_vehicle()
        except (ConnectionError, OSError) as exc:
            hub.send_statustext(f"px4-sim: {exc}")
        finally:
            if self.conn is not None:
                self.conn.close()
            self.listener.close()
            hub.close()


def _int16(value: float) -> int:
    return int(max(-32768, min(32767, round(value))))


def _int32(value: float) -> int:
    """A field of int32 (lat, lon, alt): saturated, so that no sensor fault makes packing fail."""
    return int(max(-2147483648, min(2147483647, round(value))))


def _rotate_ned_to_body(vec, roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """A world (NED) vector in the body (FRD) frame of the ZYX attitude (roll, pitch, yaw)."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    x, y, z = vec
    # R^T with R = Rz(yaw) Ry(pitch) Rx(roll)
    return (cp * cy * x + cp * sy * y - sp * z,
            (sr * sp * cy - cr * sy) * x + (sr * sp * sy + cr * cy) * y + sr * cp * z,
            (cr * sp * cy + sr * sy) * x + (cr * sp * sy - sr * cy) * y + cr * cp * z)
