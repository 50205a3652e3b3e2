"""A small ground station for PX4 (v1.12 SITL or a real vehicle) over MAVLink/UDP.

:class:`Px4Driver` does what a pilot with QGroundControl does, for tests and campaigns: it keeps
PX4's data link and RC substitute alive (HEARTBEAT every second and a centred MANUAL_CONTROL
every 50 ms of wall time, from a background thread; PX4 fails safe without them), tracks what PX4
reports (armed, flight mode, landed state, its estimated position, its STATUSTEXTs, its clock),
and commands it: parameters, arming, flight modes, take-off, land, and the attitude setpoints of
OFFBOARD mode (quadftc.node.OffboardNode).

PX4's side: its GCS link (``mavlink start -u LOCAL -o REMOTE``) listens on LOCAL; the driver sends
there from an ephemeral port, and PX4 answers to the address it heard from. Its system id is
MAV_SYS_ID (PX4 SITL: instance + 1), its autopilot component 1.

PX4's flight modes are its custom modes: main mode in bits 16-23 of HEARTBEAT.custom_mode, sub
mode in bits 24-31 (:data:`MAIN_MODES`, :data:`AUTO_MODES`). The clock is PX4's (time_boot_ms
of its telemetry): in lockstep SITL that is the simulator's time.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections import deque

from quadftc.common.frames import euler_to_quaternion
from quadftc.common.mavlink.codec import mavlink
from quadftc.link.mavlink import LinkError, ground_link

MAIN_MODES = {"manual": 1, "altctl": 2, "posctl": 3, "auto": 4, "acro": 5, "offboard": 6, "stabilized": 7}
AUTO_MODES = {"ready": 1, "takeoff": 2, "loiter": 3, "mission": 4, "rtl": 5, "land": 6}
LANDED_STATES = {0: "undefined", 1: "on_ground", 2: "in_air", 3: "takeoff", 4: "landing"}
HEARTBEAT_PERIOD = 1.0  #: s of wall time between our heartbeats (PX4's data link)
RESTART_STEP_MS = 1000  #: ms PX4's clock must go back to be taken as a restart of PX4 (not a late datagram)
MANUAL_PERIOD = 0.05  #: s of wall time between MANUAL_CONTROL messages (PX4's RC substitute)
#: SET_ATTITUDE_TARGET.type_mask: body rates ignored, attitude and thrust used
ATTITUDE_AND_THRUST = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                       | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                       | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)


def mode_name(custom_mode: int) -> str:
    """'auto.loiter', 'posctl', 'offboard', ... for a PX4 HEARTBEAT.custom_mode."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    for name, value in MAIN_MODES.items():
        if value == main:
            if name == "auto":
                sub_name = next((n for n, v in AUTO_MODES.items() if v == sub), str(sub))
                return f"auto.{sub_name}"
            return name
    return f"mode{main}.{sub}"


class Px4Driver:
    """A ground station for one PX4 at ``address`` (``udpout:HOST:PORT``, its GCS or offboard link)."""

    def __init__(self, address: str, target_system: int = 1, manual_control: bool = True):
        self.link = ground_link(address)
        self.link.target_system = target_system
        self.lock = threading.Condition()  #: guards the state below; notified on every message
        self.send_lock = threading.Lock()
        self.heartbeat = None  #: PX4's last HEARTBEAT
        self.landed_state = 0  #: EXTENDED_SYS_STATE.landed_state (LANDED_STATES)
        self.home = None  #: PX4's HOME_POSITION, once it has one
        self.position = None  #: PX4's estimate: LOCAL_POSITION_NED (NED, m, m/s about its origin)
        self.attitude = None  #: PX4's estimate: ATTITUDE (ZYX angles, FRD body rates)
        #: the last SET_ATTITUDE_TARGET sent (offboard); the thread repeats it every MANUAL_PERIOD of
        #: silence, so that PX4's offboard-loss timeout never sees a gap while a command waits for its ACK
        self.attitude_target = None
        self.time_boot_ms = 0  #: PX4's clock, from its telemetry (never goes back: a restarted PX4's is ignored)
        self.restarts = 0  #: times PX4's clock went back by RESTART_STEP_MS or more (PX4 restarted; said in texts)
        self._last_boot_ms = 0  #: the clock of PX4's last message, to see it go back
        self.texts: deque[str] = deque(maxlen=200)  #: PX4's STATUSTEXTs, newest last
        self.acks: dict[int, int] = {}  #: command -> MAV_RESULT of its last COMMAND_ACK
        self.params: dict[str, float] = {}  #: PARAM_VALUEs seen
        #: MANUAL_CONTROL x, y, z, r sent (centred sticks, half throttle); None: none (another link sends them)
        self.manual = (0, 0, 500, 0) if manual_control else None
        self.running = True
        self.thread = threading.Thread(target=self._serve, daemon=True, name="px4-driver")
        self.thread.start()

    def send(self, msg) -> None:
        """Send ``msg`` to PX4 (from any thread: one encoder, one sequence)."""
        with self.send_lock:
            self.link.send(msg)

    # -- the background thread ---------------------------------------------------------------------

    def _serve(self) -> None:
        next_beat = next_manual = 0.0
        link = self.link
        while self.running:
            now = time.monotonic()
            if now >= next_beat:
                with self.send_lock:
                    link.heartbeat()
                next_beat = now + HEARTBEAT_PERIOD
            if now >= next_manual:
                if self.manual is not None:
                    x, y, z, r = self.manual
                    self.send(mavlink.MAVLink_manual_control_message(link.target_system, x, y, z, r, 0))
                target = self.attitude_target
                if target is not None and now - target[0] >= MANUAL_PERIOD:
                    self.send(target[1])
                next_manual = now + MANUAL_PERIOD
            try:
                messages = link.receive(min(next_beat, next_manual) - time.monotonic())
            except OSError:
                return  # closed
            if messages:
                with self.lock:
                    for msg in messages:
                        self._note(msg)
                    self.lock.notify_all()

    def _note(self, msg) -> None:
        kind = msg.get_type()
        if msg.get_srcSystem() != self.link.target_system:
            return
        boot_ms = getattr(msg, "time_boot_ms", None)
        if boot_ms is not None:
            if boot_ms <= self._last_boot_ms - RESTART_STEP_MS:  # once per restart: the clock then moves on
                self.restarts += 1
                self.texts.append(f"(quadftc: PX4 restarted: its clock went back from {self._last_boot_ms / 1000:.3f} "
                                  f"to {boot_ms / 1000:.3f} s; its state is no longer the flight's)")
            self._last_boot_ms = boot_ms
            self.time_boot_ms = max(self.time_boot_ms, boot_ms)
        if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self.heartbeat = msg
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = msg.landed_state
        elif kind == "LOCAL_POSITION_NED":
            self.position = msg
        elif kind == "ATTITUDE":
            self.attitude = msg
        elif kind == "STATUSTEXT":
            self.texts.append(msg.text)
        elif kind == "COMMAND_ACK":
            self.acks[msg.command] = msg.result
        elif kind == "HOME_POSITION":
            self.home = msg
        elif kind == "PARAM_VALUE":
            self.params[msg.param_id] = msg.param_value

    # -- state ------------------------------------------------------------------------------------

    @property
    def armed(self) -> bool:
        hb = self.heartbeat
        return hb is not None and bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode(self) -> str:
        """PX4's flight mode ('auto.loiter', 'posctl', ...; '' before its first heartbeat)."""
        return mode_name(self.heartbeat.custom_mode) if self.heartbeat is not None else ""

    @property
    def landed(self) -> str:
        return LANDED_STATES.get(self.landed_state, str(self.landed_state))

    def wait(self, predicate, timeout: float, what: str):
        """Wait until ``predicate(self)`` is true (checked as messages arrive); LinkError naming
        ``what`` and PX4's last words after ``timeout`` s of wall time."""
        deadline = time.monotonic() + timeout
        with self.lock:
            while True:
                value = predicate(self)
                if value:
                    return value
                left = deadline - time.monotonic()
                if left <= 0.0:
                    restarted = f"PX4 restarted {self.restarts} time(s) meanwhile; " if self.restarts else ""
                    raise LinkError(f"PX4: not {what} within {timeout:g} s ({restarted}mode {self.mode or '?'}, "
                                    f"{'armed' if self.armed else 'disarmed'}, {self.landed}; "
                                    f"last messages: {' | '.join(list(self.texts)[-4:]) or 'none'})")
                self.lock.wait(min(left, 0.5))

    def wait_heartbeat(self, timeout: float = 60.0):
        return self.wait(lambda d: d.heartbeat, timeout, "sending heartbeats")

    def wait_home(self, timeout: float = 120.0):
        """Wait for PX4's HOME_POSITION, i.e. its estimator has a global position (GPS)."""
        return self.wait(lambda d: d.home, timeout, "ready: no home position (is the estimator getting GPS?)")

    # -- commands ---------------------------------------------------------------------------------

    def command(self, command: int, *params: float, timeout: float = 2.0, retries: int = 3) -> int:
        """COMMAND_LONG to PX4's autopilot and wait for its COMMAND_ACK; returns the MAV_RESULT."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(retries):
            with self.lock:
                self.acks.pop(command, None)
            self.send(mavlink.MAVLink_command_long_message(self.link.target_system, 1, command, attempt, *p))
            try:
                return self.wait(lambda d: command in d.acks and (d.acks[command],), timeout,
                                 f"acknowledging command {command}")[0]
            except LinkError:
                continue
        raise LinkError(f"PX4: no COMMAND_ACK for command {command} after {retries} tries")

    def require(self, command: int, *params: float, what: str, timeout: float = 2.0) -> None:
        """:meth:`command`, raising LinkError unless PX4 accepts it."""
        result = self.command(command, *params, timeout=timeout)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise LinkError(f"PX4 refused to {what} (MAV_RESULT {result}; "
                            f"last messages: {' | '.join(list(self.texts)[-4:]) or 'none'})")

    def set_param(self, name: str, value: float, integer: bool = False, timeout: float = 2.0, retries: int = 3):
        """PARAM_SET of a float (or, ``integer``, an INT32) parameter; returns the value PX4 echoes.

        PX4 encodes parameters bytewise: an INT32's bits travel in the float field."""
        if integer:
            wire, kind = struct.unpack("<f", struct.pack("<i", int(value)))[0], mavlink.MAV_PARAM_TYPE_INT32
        else:
            wire, kind = float(value), mavlink.MAV_PARAM_TYPE_REAL32
        for _ in range(retries):
            with self.lock:
                self.params.pop(name, None)
            self.send(mavlink.MAVLink_param_set_message(self.link.target_system, 1, name.encode(), wire, kind))
            try:
                echoed = self.wait(lambda d: name in d.params and (d.params[name],), timeout, f"echoing {name}")[0]
            except LinkError:
                continue
            return struct.unpack("<i", struct.pack("<f", echoed))[0] if integer else echoed
        raise LinkError(f"PX4: no PARAM_VALUE for {name} after {retries} tries")

    def arm(self, timeout: float = 30.0) -> None:
        """Arm, retrying while PX4's preflight checks still refuse (the estimator settling)."""
        deadline = time.monotonic() + timeout
        while True:
            result = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
            if result == mavlink.MAV_RESULT_ACCEPTED:
                self.wait(lambda d: d.armed, 10.0, "armed")
                return
            if time.monotonic() > deadline:
                raise LinkError(f"PX4 refused to arm (MAV_RESULT {result}; "
                                f"last messages: {' | '.join(list(self.texts)[-4:]) or 'none'})")
            time.sleep(1.0)

    def set_mode(self, main: str, sub: str | None = None) -> None:
        """MAV_CMD_DO_SET_MODE to a PX4 main mode (and AUTO sub mode), e.g. ('auto', 'loiter')."""
        self.require(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAIN_MODES[main],
                     AUTO_MODES[sub] if sub else 0, what=f"switch to {main}{'.' + sub if sub else ''}")

    def takeoff(self) -> None:
        """MAV_CMD_NAV_TAKEOFF here, to PX4's MIS_TAKEOFF_ALT above home; it then holds (auto.loiter)."""
        self.require(mavlink.MAV_CMD_NAV_TAKEOFF, -1.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan,
                     what="take off")

    def land(self) -> None:
        """MAV_CMD_NAV_LAND where it is; PX4 disarms itself on the ground (COM_DISARM_LAND)."""
        self.require(mavlink.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan, what="land")

    def request_rate(self, message_id: int, rate: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL: PX4 streams ``message_id`` on this link at ``rate`` Hz of its clock."""
        self.require(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, 1e6 / rate,
                     what=f"stream message {message_id} at {rate:g} Hz")

    def send_attitude_target(self, roll: float, pitch: float, yaw: float, thrust: float) -> None:
        """SET_ATTITUDE_TARGET (OFFBOARD): attitude (ZYX, rad, NED) and collective thrust 0..1."""
        msg = mavlink.MAVLink_set_attitude_target_message(
            self.time_boot_ms, self.link.target_system, 1, ATTITUDE_AND_THRUST, euler_to_quaternion(roll, pitch, yaw),
            0.0, 0.0, 0.0, min(max(thrust, 0.0), 1.0))
        self.attitude_target = (time.monotonic(), msg)
        self.send(msg)

    def close(self) -> None:
        self.running = False
        self.thread.join(timeout=2.0)
        self.link.close()
