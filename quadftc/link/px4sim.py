"""The autopilot side of the PX4 simulator MAVLink API, for simulators other than ours.

jMAVSim, Gazebo Classic, AirSim, Pegasus and RotorPy's PX4Multirotor listen on TCP (4560 by
default) and wait for an autopilot's HEARTBEAT; then, in lockstep, they send HIL_SENSOR (and
HIL_STATE_QUATERNION, HIL_GPS) each step and wait for one HIL_ACTUATOR_CONTROLS. This link
connects, announces an armed PX4-type quadrotor autopilot, asks for HIL_STATE_QUATERNION with
MAV_CMD_SET_MESSAGE_INTERVAL, turns HIL_STATE_QUATERNION into the NED state quadftc uses (local
frame with its origin at the first sample) and per-motor outputs back into HIL_ACTUATOR_CONTROLS,
through the airframe's rotor layout and ``[simulator]`` options (command type, quirks).

A step is the HIL_SENSOR and the HIL_STATE_QUATERNION with the same time_usec, in either order
(RotorPy and sim-vehicle send the state first, jMAVSim the sensor): :meth:`Px4SimLink.step_ready`
pairs them, so every step is answered with the state of that step. The state interval asked for
follows the simulator's step, learnt from the HIL_SENSOR spacing (or fixed by the caller).
"""

from __future__ import annotations

import math
import socket
import time

from quadftc.common.airframe import Airframe, channels_to_motors
from quadftc.common.mavlink.codec import Encoder, mavlink

EARTH_RADIUS = 6378137.0  #: m, WGS-84 semi-major axis (the local frame is equirectangular)
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
LOCKSTEP_FLAG = 1  #: HIL_ACTUATOR_CONTROLS.flags bit 0: the simulation runs in lockstep
FIRST_STATE_INTERVAL_US = 4000  #: HIL_STATE_QUATERNION interval asked for before the step is known (PX4's 250 Hz)
#: a HIL_STATE_QUATERNION's attitude whose norm is below this (or not finite) is no attitude: a
#: zero quaternion would read as pitch -90 degrees
MIN_QUATERNION_NORM = 1e-3


class SimulatorLost(RuntimeError):
    """The simulator closed the connection or fell silent."""


def parse_tcp(text: str) -> tuple[str, int]:
    """``tcp:HOST:PORT`` -> (host, port)."""
    mode, _, rest = text.partition(":")
    host, _, port = rest.rpartition(":")
    if mode != "tcp" or not host or not port.isdigit():
        raise ValueError(f"bad simulator address '{text}': expected tcp:HOST:PORT")
    return host, int(port)


def quaternion_to_euler(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Quaternion (w, x, y, z; any non-zero norm, as float32 on the wire) -> ZYX Euler angles
    (roll, pitch, yaw), rad, accurate to the quaternion's own precision at any attitude.

    The half-angle method of Bernardes and Viollet (PLoS ONE 17(11), 2022), as scipy uses: roll
    and yaw from half_sum -/+ half_diff, so that near gimbal lock the ill-conditioned half moves
    them only along the direction the rotation does not depend on. At the lock (|pitch| = pi/2,
    where only yaw -/+ roll is defined) roll is 0; it is taken within 2e-9 rad of the lock, which
    moves the rotation by at most 2e-9 |roll| (float32 quaternions carry about 1e-7).
    """
    a, b, c, d = w - y, x + z, y + w, z - x
    big, small = math.hypot(a, b), math.hypot(c, d)
    pitch = 2.0 * math.atan2(small, big) - 0.5 * math.pi
    half_sum, half_diff = math.atan2(b, a), math.atan2(d, c)
    if small <= 1e-9 * big:  # pitch = -pi/2: half_diff is undefined
        roll, yaw = 0.0, 2.0 * half_sum
    elif big <= 1e-9 * small:  # pitch = +pi/2: half_sum is undefined
        roll, yaw = 0.0, 2.0 * half_diff
    else:
        roll, yaw = half_sum - half_diff, half_sum + half_diff
    return _wrap(roll), pitch, _wrap(yaw)


def _wrap(angle: float) -> float:
    """Angle wrapped to [-pi, pi], rad."""
    return angle - 2.0 * math.pi * round(angle / (2.0 * math.pi))


class Px4SimLink:
    """A TCP connection to a PX4-API simulator, from the autopilot's side."""

    def __init__(self, address: str, airframe: Airframe, connect_timeout: float = 10.0,
                 state_interval_us: int | None = None):
        """``state_interval_us``: the HIL_STATE_QUATERNION interval to ask for, us; None (default)
        asks for FIRST_STATE_INTERVAL_US and then for the simulator's step once it is seen."""
        if state_interval_us is not None and state_interval_us <= 0:
            raise ValueError(f"state interval must be > 0 us, got {state_interval_us}")
        self.host, self.port = parse_tcp(address)
        self.airframe = airframe
        self.enc = Encoder(1, 1)
        self.parser = mavlink.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True
        self.bad = 0
        self.origin = None  #: (lat, lon, alt) of the first HIL_STATE_QUATERNION
        self.saturated = 0  #: motor commands clipped to [0, max] (a non-finite one sent as 0)
        self.controls = [0.0] * 16
        self.learn_interval = state_interval_us is None
        self.state_interval_us = state_interval_us or FIRST_STATE_INTERVAL_US  #: interval last asked for
        self.step_usec = None  #: the simulator's step: the shortest HIL_SENSOR spacing seen, us
        self.state = None  #: the latest HIL_STATE_QUATERNION
        self.next_state_usec = 0  #: time_usec from which the simulator's next state is due
        self.waiting_usec = None  #: time_usec of a HIL_SENSOR waiting for its state
        self.last_sensor_usec = None
        self.stale_steps = 0  #: steps answered with an older state (the simulator sent none for them)
        deadline = time.monotonic() + connect_timeout
        while True:  # the simulator may still be starting
            try:
                self.sock = socket.create_connection((self.host, self.port), timeout=1.0)
                break
            except OSError as exc:
                if time.monotonic() > deadline:
                    raise SimulatorLost(f"no simulator listening on tcp:{self.host}:{self.port} "
                                        f"after {connect_timeout:g} s ({exc.strerror})") from None
                time.sleep(0.2)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.settimeout(0.1)
        # the interval first: a simulator starts stepping on our heartbeat, and its first step
        # then already carries a state
        self.request_state_interval(self.state_interval_us)
        self.heartbeat()

    def request_state_interval(self, usec: int) -> None:
        """Ask for HIL_STATE_QUATERNION every ``usec`` us (MAV_CMD_SET_MESSAGE_INTERVAL)."""
        self.state_interval_us = usec
        self.send(mavlink.MAVLink_command_long_message(0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                       mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, usec, 0, 0, 0, 0, 0))

    def send(self, msg) -> None:
        try:
            self.sock.sendall(self.enc.pack(msg))
        except OSError as exc:
            raise SimulatorLost(f"the simulator closed the connection ({exc.strerror})") from None

    def heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, ARMED, 0,
                                                    mavlink.MAV_STATE_ACTIVE, 3))

    def receive(self) -> list:
        """Messages that arrived within 0.1 s ([] if none); raises SimulatorLost on EOF."""
        try:
            data = self.sock.recv(65536)
        except socket.timeout:
            return []
        except OSError as exc:
            raise SimulatorLost(f"the simulator connection failed ({exc.strerror})") from None
        if not data:
            raise SimulatorLost("the simulator closed the connection")
        out = []
        for msg in self.parser.parse_buffer(data) or []:
            if isinstance(msg, (mavlink.MAVLink_bad_data, mavlink.MAVLink_unknown)):
                self.bad += 1
            else:
                out.append(msg)
        return out

    def step_ready(self, msg) -> int | None:
        """Take one received message; returns the time_usec of the step it completes, else None.

        A step is complete when its HIL_SENSOR and its HIL_STATE_QUATERNION (same time_usec) are
        both in, whichever came first; :attr:`state` is then that step's state. A HIL_SENSOR for
        which the simulator sends no state (it is not due yet at the interval asked for) completes
        its step at once with the latest state, counted in :attr:`stale_steps`.
        """
        kind = msg.get_type()
        if kind == "HIL_STATE_QUATERNION":
            self.state = msg
            self.next_state_usec = msg.time_usec + self.state_interval_us
            if msg.time_usec == self.waiting_usec:
                self.waiting_usec = None
                return msg.time_usec
            return None
        if kind != "HIL_SENSOR":
            return None
        usec = msg.time_usec
        if self.last_sensor_usec is not None and usec > self.last_sensor_usec:
            self._saw_step(usec - self.last_sensor_usec)
        self.last_sensor_usec = usec
        self.waiting_usec = None  # a step still waiting is one the simulator did not wait for
        state = self.state
        if state is not None and state.time_usec == usec:
            return usec
        if state is None or usec >= self.next_state_usec:
            self.waiting_usec = usec  # its state is due: it follows
            return None
        self.stale_steps += 1
        return usec

    def _saw_step(self, spacing: int) -> None:
        """A HIL_SENSOR spacing of ``spacing`` us: the step is the shortest seen; ask for a state each step."""
        if self.step_usec is None or spacing < self.step_usec:
            self.step_usec = spacing
            if self.learn_interval and spacing != self.state_interval_us:
                self.request_state_interval(spacing)

    def state_ned(self, msg, out: list) -> None:
        """HIL_STATE_QUATERNION -> the 12 NED/FRD values of quadftc.common.frames (position, velocity,
        Euler angles, body rates), position relative to the first sample. A quaternion that is no
        attitude (norm below MIN_QUATERNION_NORM, or not finite) gives NaN angles: a bad sample."""
        sim = self.airframe.simulator
        if self.origin is None:
            self.origin = (msg.lat, msg.lon, msg.alt)
        lat0, lon0, alt0 = self.origin
        k = math.pi / 180.0 * 1e-7 * EARTH_RADIUS
        out[0] = (msg.lat - lat0) * k
        out[1] = (msg.lon - lon0) * k * math.cos(lat0 * 1e-7 * math.pi / 180.0)
        out[2] = (msg.alt - alt0) * 1e-3 * (1.0 if sim.altitude == "ned_z" else -1.0)
        out[3], out[4], out[5] = msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01
        w, x, y, z = msg.attitude_quaternion
        if MIN_QUATERNION_NORM * MIN_QUATERNION_NORM <= w * w + x * x + y * y + z * z < math.inf:
            out[6], out[7], out[8] = quaternion_to_euler(w, x, y, z)
        else:
            out[6] = out[7] = out[8] = math.nan
        flip = -1.0 if sim.body_rates == "flu" else 1.0
        out[9], out[10], out[11] = msg.rollspeed, flip * msg.pitchspeed, flip * msg.yawspeed

    def send_command(self, time_usec: int, u1: float, u2: float, u3: float, u4: float) -> None:
        """Allocate paper-frame U1..U4 to the rotors and send HIL_ACTUATOR_CONTROLS. A rotor thrust
        outside [0, max] is clipped and counted (:attr:`saturated`); a non-finite one (a diverged
        controller, a simulator's NaN state) is sent as 0, counted too: a simulator may not check."""
        af, sim, c = self.airframe, self.airframe.simulator, self.controls
        top = af.motor_thrust_max if af.motor_thrust_max is not None else af.thrust_max / 4.0
        for rotor, thrust in zip(af.rotors, channels_to_motors(af, u1, u2, u3, u4)):
            if not 0.0 <= thrust <= top:  # NaN too
                self.saturated += 1
                thrust = top if thrust > top else 0.0
            if sim.command == "speed":
                c[rotor.output] = math.sqrt(thrust / af.thrust_coefficient) / sim.rotor_speed_max
            else:
                c[rotor.output] = thrust / top
        self.send_controls(time_usec)

    def send_controls(self, time_usec: int) -> None:
        """HIL_ACTUATOR_CONTROLS of the outputs last computed (motors off before any), for the step of
        ``time_usec``: a lockstep simulator waits for one each step."""
        self.send(mavlink.MAVLink_hil_actuator_controls_message(time_usec, self.controls, ARMED, LOCKSTEP_FLAG))

    def close(self) -> None:
        self.sock.close()
