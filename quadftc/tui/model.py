"""What the TUI knows about the vehicle, kept up to date by a MAVLink thread (no textual here).

:class:`VehicleMonitor` is one more peer of the vehicle (a GCS, system 255). Its thread owns the
socket: it receives everything (telemetry, PARAM_VALUE, COMMAND_ACK, STATUSTEXT, the controller's
DEBUG_FLOAT_ARRAY routed by the vehicle), sends what the UI asks for (through a queue), and keeps
the link state. The UI only reads snapshots under the lock. A change the UI asks for is *pending*
until the vehicle's PARAM_VALUE or COMMAND_ACK comes back: then it is confirmed, refused (the
vehicle holds another value, or the ACK is not ACCEPTED) or, after its retries, lost.
"""

from __future__ import annotations

import math
import queue
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from quadftc.control.contract import DiagnosticsLayout
from quadftc.common.frames import ned_to_paper, paper_to_ned
from quadftc.common.mavlink import conventions as conv
from quadftc.common.mavlink.codec import mavlink
from quadftc.link.mavlink import ground_link

HEARTBEAT_TIMEOUT = 3.0  #: s without the vehicle's heartbeat before the link counts as lost
RESEND_AFTER = 1.0  #: s before an unconfirmed change is sent again
RETRIES = 3
PARAM_QUIET = 0.3  #: s without a PARAM_VALUE after which the missing parameters are asked for again
PARAM_BATCH = 20  #: PARAM_REQUEST_READs per round (a round must not overflow the receive buffer itself)
RECEIVE_BUFFER = 1 << 20  #: bytes asked for the socket's receive buffer (the kernel may grant less)
TELEMETRY_INTERVAL_US = 20_000  #: ask the vehicle for 50 samples per simulated second, for us only
HISTORY = 1500  #: points kept per series
#: messages believed only from the vehicle itself (its system, component 1)
#: the vehicle's heartbeat system_status as the bottom line shows it
VEHICLE_STATUS = {mavlink.MAV_STATE_STANDBY: "standby", mavlink.MAV_STATE_ACTIVE: "active",
                  mavlink.MAV_STATE_CRITICAL: "FAILSAFE", mavlink.MAV_STATE_EMERGENCY: "DIVERGED",
                  mavlink.MAV_STATE_FLIGHT_TERMINATION: "CRASHED"}
VEHICLE_MESSAGES = frozenset({"HEARTBEAT", "PARAM_VALUE", "COMMAND_ACK", "STATUSTEXT", "LOCAL_POSITION_NED", "ATTITUDE"})
CHANNELS = ("x", "y", "z", "phi", "theta", "psi")
SERIES = ("t", "north", "east", "down", "roll", "pitch", "yaw")
#: the diagnostics every controller node sends (the loop's), and the injected disturbances; the
#: controller's own series follow, named by its layout (Snapshot.layout)
DIAG_SERIES = ("td", *conv.DIAG_LOOP_FIELDS, "d_x", "d_y", "d_z", "d_phi", "d_theta", "d_psi")
LAYOUT_CHUNKS = 32  #: STATUSTEXT chunks of one announcement at most (50 characters each)
FAILURE_UNITS = {"gyro": 0, "accel": 1, "mag": 2, "baro": 3, "gps": 4, "flow": 5, "vio": 6, "distance": 7,
                 "airspeed": 8, "battery": 100, "motor": 101, "servo": 102, "avoidance": 103, "rc": 104, "mavlink": 105}
FAILURE_TYPES = {"ok": 0, "off": 1, "stuck": 2, "garbage": 3, "wrong": 4, "slow": 5, "delayed": 6, "intermittent": 7}
GROUP_TITLES = {"CF": "channel fault", "MOT": "motor", "ENGINE": "ArduPilot engine", "S_": "sensor", "D_": "disturbance"}
#: why a vehicle answers MAV_CMD_INJECT_FAILURE with other than ACCEPTED (the MAVLink meaning of each)
INJECT_REFUSALS = {
    mavlink.MAV_RESULT_DENIED: "the vehicle has no such instance, or a value is invalid",
    mavlink.MAV_RESULT_UNSUPPORTED: "the vehicle does not simulate this unit or failure type",
    mavlink.MAV_RESULT_FAILED: "the vehicle could not apply it",
    mavlink.MAV_RESULT_TEMPORARILY_REJECTED: "the vehicle is busy; try again",
}


@dataclass
class Change:
    """A parameter change or command the UI asked for, and what became of it."""

    label: str
    sent_at: float
    status: str = "pending"  #: pending, confirmed, refused ..., lost
    tries: int = 1
    name: str = ""  #: parameter name (PARAM_SET)
    value: float = 0.0
    command: int = 0  #: command id (COMMAND_LONG)
    params: tuple = ()


@dataclass
class Snapshot:
    """A consistent copy of the state for one redraw."""

    connected: bool
    ever_connected: bool
    address: str
    mode: str
    armed: bool
    status: str
    sim_time: float
    rate: float
    lost: int
    controller: str
    params: dict
    series: dict
    diag: dict  #: DIAG_SERIES and the controller's fields (``layout``)
    changes: dict
    events: list = field(default_factory=list)
    layout: DiagnosticsLayout = DiagnosticsLayout()  #: the controller's diagnostics (empty until announced)


def group_of(name: str) -> str:
    """The fault group a parameter belongs to (conventions), or the name itself if unknown."""
    spec = conv.PARAM_BY_NAME.get(name)
    return spec.group if spec else name


def group_title(group: str) -> str:
    for prefix, title in GROUP_TITLES.items():
        if group.startswith(prefix):
            rest = group[len(prefix):]
            if prefix == "CF":
                rest = conv.CHANNELS[int(rest) - 1]
            return f"{title} {rest}".strip()
    return group


def parse_failure(text: str) -> tuple[int, int, int]:
    """``"motor off 1"`` or ``"101 1 1"`` -> (FAILURE_UNIT, FAILURE_TYPE, instance)."""
    words = text.lower().replace(",", " ").split()
    if len(words) not in (2, 3):
        raise ValueError("expected: UNIT TYPE [INSTANCE], e.g. 'motor off 1' or '101 1 1'")
    unit = FAILURE_UNITS.get(words[0], None) if not words[0].isdigit() else int(words[0])
    kind = FAILURE_TYPES.get(words[1], None) if not words[1].isdigit() else int(words[1])
    if unit is None:
        raise ValueError(f"unknown unit '{words[0]}'; known: {', '.join(FAILURE_UNITS)}")
    if kind is None:
        raise ValueError(f"unknown failure type '{words[1]}'; known: {', '.join(FAILURE_TYPES)}")
    instance = words[2] if len(words) == 3 else "0"
    if not instance.isdigit():
        raise ValueError(f"instance must be a number, got '{instance}'")
    return unit, kind, int(instance)


def parse_assignments(text: str) -> dict[str, float]:
    """``"SIM_CF1_TAU=0.5 SIM_CF1_EN=1"`` -> {name: value}; raises ValueError on bad input."""
    out = {}
    for token in text.replace(",", " ").split():
        name, sep, value = token.partition("=")
        if not sep or not name:
            raise ValueError(f"'{token}': expected NAME=VALUE")
        try:
            number = float(value)
        except ValueError:
            raise ValueError(f"'{token}': {value!r} is not a number") from None
        if not math.isfinite(number):
            raise ValueError(f"'{token}': the value must be finite")
        out[name.upper()] = number
    if not out:
        raise ValueError("nothing to set")
    return out


class VehicleMonitor:
    """The TUI's MAVLink peer of one vehicle; ``start()`` runs its thread, ``stop()`` ends it."""

    def __init__(self, address: str, key: bytes | None = None):
        self.address = address
        self.link = ground_link(address, key)
        #: room for a whole parameter list on top of the telemetry of a lockstep vehicle (many times real time)
        self.link.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
        self.lock = threading.Lock()
        self.outbox: queue.Queue = queue.Queue()
        self.running = False
        self.thread = threading.Thread(target=self._run, name="mavlink", daemon=True)
        self.connected = self.ever_connected = False
        self.last_heartbeat = 0.0
        self.mode, self.armed, self.status = "?", False, "?"
        self.sim_time = 0.0
        self.params: dict[str, float] = {}
        self._param_count: int | None = None  #: the vehicle's number of parameters (from PARAM_VALUE)
        self._param_indices: set[int] = set()  #: indices received since the list was last asked for
        self._params_wanted = False  #: the list is being completed
        self._params_asked_at = self._param_rx_at = 0.0
        self._param_rounds = 0  #: consecutive rounds of PARAM_REQUEST_READ that brought nothing new
        self._param_seen_at_round = 0
        self.series = {k: deque(maxlen=HISTORY) for k in SERIES}
        self.diag = {k: deque(maxlen=HISTORY) for k in DIAG_SERIES}
        self.changes: dict[str, Change] = {}
        self.events: deque = deque(maxlen=500)
        self.new_events: list[str] = []
        self.controller = "none seen"
        self.layout = DiagnosticsLayout()  #: the layout of the arrays being received
        self._layout_id = 0  #: their array_id
        self._layouts: dict[int, tuple[str, DiagnosticsLayout]] = {}  #: announced: array_id -> (label, layout)
        self._chunks: dict[tuple, dict[int, str]] = {}  #: STATUSTEXT chunks by (sender, id)
        self.lost = 0
        self._last_seq = None
        self._lost_since_sample = 0  #: of ``lost``, what the gaps since the last sample added
        self._rate_count, self._rate_start, self.rate = 0, time.monotonic(), 0.0
        self._pos = self._att = None
        self._outside = [False] * 6
        self._disturbances = [None] * 6
        self._ned = [0.0] * 12
        self._paper = [0.0] * 12

    # -- life cycle -------------------------------------------------------------------------------

    def start(self) -> None:
        self.running = True
        self.thread.start()

    def stop(self) -> None:
        self.running = False
        if self.thread.is_alive():
            self.thread.join(timeout=2.0)
        self.link.close()

    def note(self, text: str) -> None:
        """Record an event from the UI (any thread)."""
        with self.lock:
            self.event(text)

    def event(self, text: str) -> None:
        """Record an event (call with the lock held or from the thread)."""
        stamp = time.strftime("%H:%M:%S")
        line = f"{stamp} t={self.sim_time:7.2f}  {text}"
        self.events.append(line)
        self.new_events.append(line)

    # -- requests from the UI (any thread) ---------------------------------------------------------

    def set_params(self, values: dict[str, float], label: str = "") -> None:
        for name, value in values.items():
            self.outbox.put(("param", name, float(value), label or f"{name} = {value:g}"))

    def inject(self, unit: int, kind: int, instance: int, text: str = "") -> None:
        """MAV_CMD_INJECT_FAILURE; ``text``, what the user typed, names it in the event log."""
        numbers = f"{unit} {kind} {instance}"
        label = f"INJECT_FAILURE {text} ({numbers})" if text and text != numbers else f"INJECT_FAILURE {numbers}"
        self.outbox.put(("command", mavlink.MAV_CMD_INJECT_FAILURE, (float(unit), float(kind), float(instance)), label))

    def refresh(self) -> None:
        self.outbox.put(("refresh",))

    def snapshot(self) -> Snapshot:
        with self.lock:
            events, self.new_events = self.new_events, []
            return Snapshot(
                connected=self.connected, ever_connected=self.ever_connected, address=self.address, mode=self.mode,
                armed=self.armed, status=self.status, sim_time=self.sim_time, rate=self.rate, lost=self.lost,
                controller=self.controller, params=dict(self.params),
                series={k: list(v) for k, v in self.series.items()},
                diag={k: list(v) for k, v in self.diag.items()},
                changes={k: Change(**vars(c)) for k, c in self.changes.items()}, events=events, layout=self.layout)

    # -- the thread -------------------------------------------------------------------------------

    def _run(self) -> None:
        next_beat = 0.0
        while self.running:
            now = time.monotonic()
            if now >= next_beat:
                self.link.heartbeat()
                next_beat = now + 1.0
                with self.lock:
                    self._check_link(now)
                    self._check_changes(now)
            self._send_requests()
            self._complete_params(now)
            for msg in self.link.receive(0.05):
                with self.lock:
                    self._handle(msg)
            if now - self._rate_start >= 1.0:
                with self.lock:
                    self.rate = self._rate_count / (now - self._rate_start)
                self._rate_count, self._rate_start = 0, now

    def _check_link(self, now: float) -> None:
        if self.connected and now - self.last_heartbeat > HEARTBEAT_TIMEOUT:
            self.connected = False
            self.event(f"link lost: no heartbeat for {HEARTBEAT_TIMEOUT:g} s")

    def _check_changes(self, now: float) -> None:
        for change in self.changes.values():
            if change.status != "pending" or now - change.sent_at < RESEND_AFTER:
                continue
            if change.tries >= RETRIES:
                change.status = "lost"
                self.event(f"{change.label}: no answer after {RETRIES} tries (lost)")
            else:
                change.tries += 1
                change.sent_at = now
                self._transmit(change)

    def _transmit(self, change: Change) -> None:
        target = self.link.target_system
        if change.name:
            self.link.send(mavlink.MAVLink_param_set_message(target, 1, change.name.encode(), change.value,
                                                             mavlink.MAV_PARAM_TYPE_REAL32))
        else:
            p = list(change.params) + [0.0] * (7 - len(change.params))
            self.link.send(mavlink.MAVLink_command_long_message(target, 1, change.command, change.tries - 1, *p))

    def _send_requests(self) -> None:
        while True:
            try:
                request = self.outbox.get_nowait()
            except queue.Empty:
                return
            now = time.monotonic()
            if request[0] == "param":
                _, name, value, label = request
                change = Change(label=label, sent_at=now, name=name, value=value)
                key = name
            elif request[0] == "command":
                _, command, params, label = request
                change = Change(label=label, sent_at=now, command=command, params=params)
                key = f"cmd {command}"
            else:
                self._on_connect()
                continue
            with self.lock:
                self.changes[key] = change
                self.event(f"sent {label}")
            self._transmit(change)

    def _on_connect(self) -> None:
        """Ask for a TUI-sized telemetry stream (for this link only), then for the parameters: the
        list's burst of PARAM_VALUEs then shares the socket with 50 samples/s, not the full rate."""
        target = self.link.target_system
        for mid, interval in ((mavlink.MAVLINK_MSG_ID_ATTITUDE, TELEMETRY_INTERVAL_US),
                              (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, TELEMETRY_INTERVAL_US),
                              (mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, -1)):
            self.link.send(mavlink.MAVLink_command_long_message(target, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                                mid, interval, 0, 0, 0, 0, 0))
        self.link.send(mavlink.MAVLink_param_request_list_message(target, 1))
        self._param_count = None
        self._param_indices = set()
        self._params_wanted = True
        self._params_asked_at = time.monotonic()
        self._param_rounds = self._param_seen_at_round = 0

    def _complete_params(self, now: float) -> None:
        """Ask again for what the parameter list did not bring (datagrams lost to a full receive
        buffer, say): once no PARAM_VALUE came for PARAM_QUIET s, the whole list if none came,
        else up to PARAM_BATCH missing indices by PARAM_REQUEST_READ; after RETRIES rounds that
        brought nothing, give up and say so (``r`` starts again)."""
        if not self._params_wanted or not self.connected:
            return
        if now - max(self._params_asked_at, self._param_rx_at) < PARAM_QUIET:
            return
        target = self.link.target_system
        received = len(self._param_indices)
        if self._param_count is not None and received >= self._param_count:
            self._params_wanted = False
            return
        if received == self._param_seen_at_round:
            self._param_rounds += 1
        else:
            self._param_rounds, self._param_seen_at_round = 0, received
        if self._param_rounds > RETRIES:
            self._params_wanted = False
            with self.lock:
                self.event(f"parameter list incomplete: {received} of {self._param_count or '?'} (r asks again)")
            return
        if self._param_count is None:
            self.link.send(mavlink.MAVLink_param_request_list_message(target, 1))
        else:
            missing = (i for i in range(self._param_count) if i not in self._param_indices)
            for _, index in zip(range(PARAM_BATCH), missing):
                self.link.send(mavlink.MAVLink_param_request_read_message(target, 1, b"", index))
        self._params_asked_at = now

    def _handle(self, msg) -> None:
        """Dispatch one message; what the vehicle routes from other systems (a GCS, a hostile
        peer) never passes for the vehicle's heartbeat, parameters or telemetry."""
        kind = msg.get_type()
        self._rate_count += 1
        from_vehicle = (msg.get_srcSystem(), msg.get_srcComponent()) == (self.link.target_system, 1)
        if from_vehicle:
            seq = msg.get_seq()
            if self._last_seq is not None:
                gap = (seq - self._last_seq - 1) % 256
                self.lost += gap
                self._lost_since_sample += gap
            self._last_seq = seq
        elif kind == "STATUSTEXT":  # another peer's text: only a diagnostics layout is taken from it
            self._on_layout_chunk(msg)
            return
        elif kind in VEHICLE_MESSAGES:
            return
        handler = getattr(self, f"_on_{kind.lower()}", None)
        if handler is not None:
            handler(msg)

    def _on_heartbeat(self, msg) -> None:
        self.last_heartbeat = time.monotonic()
        self.mode = "lockstep" if msg.custom_mode == 0 else "real time"
        armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        if self.connected and armed != self.armed:
            self.event("armed" if armed else "disarmed")
        self.armed = armed
        self.status = VEHICLE_STATUS.get(msg.system_status, str(msg.system_status))
        if not self.connected:
            self.connected = True
            self._last_seq = None
            self.event(("reconnected to " if self.ever_connected else "connected to ") + self.address)
            self.ever_connected = True
            self.outbox.put(("refresh",))

    def _on_param_value(self, msg) -> None:
        name, value = msg.param_id, msg.param_value
        self.params[name] = value
        self._param_rx_at = time.monotonic()
        if 0 <= msg.param_index < msg.param_count:
            self._param_count = msg.param_count
            self._param_indices.add(msg.param_index)
        if name.startswith("SIM_D_"):
            self._disturbances = conv.disturbance_windows(self._values())
        change = self.changes.get(name)
        if change is not None and change.status == "pending":
            if math.isclose(value, change.value, rel_tol=1e-6, abs_tol=1e-9):
                change.status = "confirmed"
                self.event(f"{change.label}: confirmed")
            else:
                change.status = f"refused (holds {value:g})"
                self.event(f"{change.label}: refused, the vehicle holds {value:g}")

    def _on_command_ack(self, msg) -> None:
        change = self.changes.get(f"cmd {msg.command}")
        if change is None or change.status != "pending":
            return
        results = mavlink.enums["MAV_RESULT"]
        name = results[msg.result].name if msg.result in results else str(msg.result)
        if msg.result == mavlink.MAV_RESULT_ACCEPTED:
            change.status = "confirmed"
            self.event(f"{change.label}: {name}")
            return
        change.status = f"refused ({name})"
        reason = INJECT_REFUSALS.get(msg.result)  # the TUI's only command is MAV_CMD_INJECT_FAILURE
        self.event(f"{change.label}: refused, {name}" + (f": {reason}" if reason else ""))

    def _on_statustext(self, msg) -> None:
        self.event(f"vehicle: {msg.text}")

    def _on_local_position_ned(self, msg) -> None:
        self._pos = msg
        self._sample()

    def _on_attitude(self, msg) -> None:
        self._att = msg
        self._sample()

    def _sample(self) -> None:
        pos, att = self._pos, self._att
        if pos is None or att is None or pos.time_boot_ms != att.time_boot_ms:
            return
        t = att.time_boot_ms / 1000.0
        if self.series["t"] and t <= self.series["t"][-1]:
            if t < self.series["t"][-1] - 1.0:  # the vehicle restarted: a new flight
                for series in (*self.series.values(), *self.diag.values()):
                    series.clear()
                # its sequence numbers started again: that jump was no loss
                self.lost -= self._lost_since_sample
                self.event(f"the vehicle restarted (its clock went back to {t:.2f} s)")
            else:
                return
        self._lost_since_sample = 0
        self.sim_time = t
        for key, value in zip(SERIES, (t, pos.x, pos.y, pos.z, att.roll, att.pitch, att.yaw)):
            self.series[key].append(value)

    def _on_layout_chunk(self, msg) -> None:
        """A STATUSTEXT chunk from a peer; a complete diagnostics layout (conventions.layout_text)
        is kept under its array_id. Anything else, or a damaged layout, is ignored."""
        key = (msg.get_srcSystem(), msg.get_srcComponent(), msg.id)
        text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
        if msg.chunk_seq == 0:
            self._chunks.pop(key, None)
            if not text.startswith(conv.LAYOUT_PREFIX):
                return
        chunks = self._chunks.setdefault(key, {})
        if len(chunks) >= LAYOUT_CHUNKS or len(self._chunks) > LAYOUT_CHUNKS:
            self._chunks.clear()
            return
        chunks[msg.chunk_seq] = text
        if len(text) >= conv.STATUSTEXT_CHARS:
            return  # not the last chunk
        del self._chunks[key]
        if set(chunks) != set(range(len(chunks))):
            return  # a chunk was lost: wait for the next announcement
        try:
            array_id, label, panels = conv.parse_layout_text("".join(chunks[i] for i in range(len(chunks))))
            layout = DiagnosticsLayout.decode(panels)
        except ValueError:
            return
        if array_id not in self._layouts:
            self._layouts[array_id] = (label, layout)
            if len(self._layouts) > LAYOUT_CHUNKS:  # one per controller seen: a flood is forgotten
                self._layouts.pop(next(iter(self._layouts)))

    def _on_debug_float_array(self, msg) -> None:
        if msg.name != conv.DIAG_NAME:
            return
        if msg.array_id != self._layout_id or self.layout.fields == () and msg.array_id in self._layouts:
            self._use_layout(msg.array_id)
        t = msg.time_usec / 1e6
        data = msg.data
        self.diag["td"].append(t)
        n = len(conv.DIAG_LOOP_FIELDS)
        for i, key in enumerate(conv.DIAG_LOOP_FIELDS):
            self.diag[key].append(data[i])
        for i, key in enumerate(self.layout.fields):
            self.diag[key].append(data[n + i])
        for i, window in enumerate(self._disturbances):
            self.diag[f"d_{CHANNELS[i]}"].append(window(t) if window is not None else 0.0)
        for i, ch in enumerate(CHANNELS):
            outside = abs(data[i]) >= data[6 + i]
            if outside and not self._outside[i]:
                self.event(f"funnel exit: e_{ch} = {data[i]:.3g} beyond rho = {data[6 + i]:.3g}")
            self._outside[i] = outside

    def _use_layout(self, array_id: int) -> None:
        """The arrays now carry layout ``array_id``: a new controller (or its layout announced at
        last). Its series start empty; until announced, only the loop's fields are shown."""
        label, layout = self._layouts.get(array_id, (f"array {array_id}, its layout not yet announced", DiagnosticsLayout()))
        if label != self.controller or layout != self.layout:
            for name in self.layout.fields:
                self.diag.pop(name, None)
            for series in self.diag.values():
                series.clear()
            self.layout = layout
            for name in layout.fields:
                self.diag[name] = deque(maxlen=HISTORY)
            if array_id in self._layouts:
                self.event(f"controller: {label}")
        self.controller, self._layout_id = label, array_id

    def _values(self) -> dict[str, float]:
        values = conv.default_values()
        values.update({k: v for k, v in self.params.items() if k in values})
        return values


def reference_ned(series: dict, diag: dict) -> dict[str, list]:
    """The reference position in NED at the diagnostics' times: the paper-frame position minus the
    controller's error, converted back (``series`` gives the position at those times)."""
    out = {"t": [], "north": [], "east": [], "down": []}
    times, north, east, down = series["t"], series["north"], series["east"], series["down"]
    if not times:
        return out
    paper, ned = [0.0] * 12, [0.0] * 12
    j = 0
    for k, t in enumerate(diag["td"]):
        while j + 1 < len(times) and times[j + 1] <= t:
            j += 1
        ned[0], ned[1], ned[2] = north[j], east[j], down[j]
        ned_to_paper(ned, paper)
        paper[0] -= diag["e_x"][k]
        paper[1] -= diag["e_y"][k]
        paper[2] -= diag["e_z"][k]
        paper_to_ned(paper, ned)
        out["t"].append(t)
        out["north"].append(ned[0])
        out["east"].append(ned[1])
        out["down"].append(ned[2])
    return out
