"""Interop: a real third-party MAVLink client, MAVSDK-Python (4.x, the native C++ binding), flies
against sim-vehicle over real UDP on 127.0.0.1.

MAVSDK discovers the autopilot, receives ATTITUDE-derived attitude and LOCAL_POSITION_NED-derived
position telemetry, and injects a motor failure with its Failure plugin (MAV_CMD_INJECT_FAILURE).
The vehicle applies it: an independent pymavlink peer reads SIM_MOT1_TYPE == 3 (off) back through
the PARAM protocol, and the plant reacts (the vehicle, holding hover thrust with no controller
running, starts to fall and tip over once motor 1 is off). An unsupported injection comes back
from MAVSDK as UNSUPPORTED, promptly, instead of hanging until its command timeout.

Design notes (docs/mavlink.md; the MAVLink conventions of both processes):

- Real UDP, 127.0.0.1 only, free ports: the vehicle listens on port 0 and prints the port it got;
  MAVSDK listens (udpin) on a port found by binding a socket to port 0, and the vehicle pushes its
  telemetry there with ``--out``.
- The vehicle is a subprocess owned by a fixture that always stops it (SIGINT, then kill).
- Deterministic where possible: no random fault sources are used, the initial position is fixed,
  and sim-vehicle holds the airframe's hover thrust until a controller speaks, so before the fault
  the vehicle hovers exactly at its initial position. The run is on the wall clock (realtime), so
  the moment of injection varies; the assertions are tolerance-based.
- Every wait is bounded by a generous deadline; nothing is asserted on wall time, so a busy
  machine makes the test slower, never red.
"""

from __future__ import annotations

import json
import math
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

mavsdk = pytest.importorskip("mavsdk")

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink's mavutil is imported (as quadftc.common.mavlink.codec does)
from pymavlink import mavutil  # noqa: E402

from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.failure import Failure, FailureError, FailureResult, FailureType, FailureUnit  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
HOST = "127.0.0.1"
INITIAL_NED = (1.5, -2.0, -10.0)  #: m; the vehicle starts (and, unfaulted, hovers) here
#: s, the bound on every wait for an event (the vehicle's port, MAVSDK finding the autopilot, about
#: 1 s here, telemetry, an answer, the fall): generous, as a loaded machine is slow
WAIT = 30.0
STOP_TIMEOUT = 30.0  #: s between SIGINT and kill (a generous deadline: a loaded machine is slow to wind down)
MOT_TYPE_OFF = 3.0  #: SIM_MOTn_TYPE: 0 none, 1 loe, 2 stuck, 3 off


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing holds right now (bind port 0, read it, release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout: float, interval: float = 0.02) -> bool:
    """Poll ``predicate`` until it is true or ``timeout`` s pass; its last value."""
    deadline = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return bool(predicate())
        time.sleep(interval)


class VehicleProcess:
    """A sim-vehicle subprocess: its port, and a stop() that always ends it (SIGINT, then kill)."""

    def __init__(self, args: list[str], stderr_path: Path):
        self.stderr_path = stderr_path
        self._stderr = open(stderr_path, "w")
        self.proc = subprocess.Popen([sys.executable, "-m", "sim_vehicle", *args], cwd=ROOT, stdout=subprocess.PIPE,
                                     stderr=self._stderr, stdin=subprocess.DEVNULL, text=True)
        self.lines: queue.Queue[str | None] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.port: int | None = None
        self.stats: dict | None = None
        self.stdout: list[str] = []

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def wait_ready(self, timeout: float = WAIT) -> int:
        try:
            line = self.lines.get(timeout=timeout)
        except queue.Empty:
            line = None
        if not line or not line.startswith("sim-vehicle listening on "):
            raise RuntimeError(f"sim-vehicle did not start: first line {line!r}; stderr: {self.stderr_text()}")
        self.stdout.append(line)
        self.port = int(line.split()[3].rsplit(":", 1)[1])
        return self.port

    def stderr_text(self) -> str:
        if not self._stderr.closed:
            self._stderr.flush()
        return self.stderr_path.read_text()[-2000:]

    def stop(self) -> dict | None:
        """Stop the vehicle (idempotent) and return the stats it printed on exit, if any."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=STOP_TIMEOUT)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=STOP_TIMEOUT)
        self._reader.join(timeout=STOP_TIMEOUT)
        while True:
            try:
                line = self.lines.get_nowait()
            except queue.Empty:
                break
            if line is None:
                break
            self.stdout.append(line)
            if line.startswith("stats: "):
                self.stats = json.loads(line[len("stats: "):])
        if not self._reader.is_alive():
            self.proc.stdout.close()
        if not self._stderr.closed:
            self._stderr.close()
        return self.stats


@pytest.fixture
def mavsdk_port() -> int:
    return free_udp_port()


@pytest.fixture
def vehicle(tmp_path, mavsdk_port):
    """sim-vehicle in real time, armed, pushing telemetry to MAVSDK's port; always stopped."""
    n, e, d = INITIAL_NED
    v = VehicleProcess(["--listen", f"udpin:{HOST}:0", "--out", f"udpout:{HOST}:{mavsdk_port}",
                        "--mode", "realtime", "--armed", "--initial", str(n), str(e), str(d)],
                       tmp_path / "sim-vehicle.stderr")
    try:
        v.wait_ready()
        yield v
    finally:
        v.stop()


@pytest.fixture
def mavsdk_logs():
    """MAVSDK's own log lines (level, message), kept for failure messages instead of printed."""
    logs: list[tuple[str, str]] = []

    def on_log(level, message, file, line):
        logs.append((level.name, message))
        return True  # suppress MAVSDK's default printing

    mavsdk.log_subscribe(on_log)
    try:
        yield logs
    finally:
        mavsdk.log_unsubscribe()


@pytest.fixture
def drone(vehicle, mavsdk_port, mavsdk_logs):
    """A MAVSDK instance (ground station) listening on mavsdk_port; destroyed before the vehicle stops."""
    instance = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        result = instance.add_any_connection(f"udpin://{HOST}:{mavsdk_port}")
        assert result == mavsdk.ConnectionResult.SUCCESS, f"add_any_connection: {result!r}"
        yield instance
    finally:
        instance.destroy()


def log_tail(logs, n: int = 30) -> str:
    return "\n".join(f"[{level}] {msg}" for level, msg in logs[-n:])


def read_params(port: int, names: list[str], timeout: float = WAIT) -> dict[str, float]:
    """Read parameters from the vehicle with pymavlink, independently of MAVSDK and quadftc.link."""
    conn = mavutil.mavlink_connection(f"udpout:{HOST}:{port}", source_system=250, source_component=190)
    try:
        # The vehicle learns a peer from its first message: say hello before asking.
        conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        values: dict[str, float] = {}
        deadline = time.monotonic() + timeout
        next_request = 0.0
        while len(values) < len(names) and time.monotonic() < deadline:
            if time.monotonic() >= next_request:  # (re-)ask for whatever is missing
                for name in names:
                    if name not in values:
                        conn.mav.param_request_read_send(1, 1, name.encode(), -1)
                next_request = time.monotonic() + 0.5
            msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.1)
            if msg is not None and msg.get_srcSystem() == 1 and msg.param_id in names:
                values[msg.param_id] = msg.param_value
        missing = [n for n in names if n not in values]
        assert not missing, f"no PARAM_VALUE for {missing} from the vehicle within {timeout:g} s"
        return values
    finally:
        conn.close()


def test_mavsdk_telemetry_and_motor_failure(vehicle, drone, mavsdk_logs):
    # 1. Discovery: MAVSDK counts the vehicle as an autopilot (HEARTBEAT from component 1).
    system = drone.first_autopilot(WAIT)
    assert system is not None, f"MAVSDK found no autopilot within {WAIT} s\n{log_tail(mavsdk_logs)}"
    assert system.is_connected()
    assert system.has_autopilot()
    assert system.get_system_id() == 1
    assert 1 in system.component_ids()

    # 2. Telemetry: ATTITUDE -> attitude_euler, LOCAL_POSITION_NED -> position_velocity_ned.
    telemetry = Telemetry(system)
    attitudes: list = []  # (wall time, EulerAngle); appended from MAVSDK's callback thread
    positions: list = []  # (wall time, PositionVelocityNed)
    texts: list[str] = []
    telemetry.subscribe_attitude_euler(lambda a, _: attitudes.append((time.monotonic(), a)))
    telemetry.subscribe_position_velocity_ned(lambda p, _: positions.append((time.monotonic(), p)))
    telemetry.subscribe_status_text(lambda s, _: texts.append(s.text))

    assert wait_for(lambda: len(attitudes) >= 20 and len(positions) >= 20, WAIT), (
        f"telemetry: {len(attitudes)} attitude and {len(positions)} position samples in {WAIT} s\n"
        f"{log_tail(mavsdk_logs)}")
    time.sleep(0.5)  # a window of hover telemetry
    hover_att = [a for _, a in attitudes]
    hover_pos = [p for _, p in positions]

    # Plausible hover values: the initial position, level, at rest.
    n0, e0, d0 = INITIAL_NED
    for p in hover_pos[-50:]:
        assert p.position.north_m == pytest.approx(n0, abs=1e-3)
        assert p.position.east_m == pytest.approx(e0, abs=1e-3)
        assert p.position.down_m == pytest.approx(d0, abs=1e-3)
        assert math.hypot(p.velocity.north_m_s, p.velocity.east_m_s, p.velocity.down_m_s) < 1e-3
    for a in hover_att[-50:]:
        assert abs(a.roll_deg) < 0.1 and abs(a.pitch_deg) < 0.1 and abs(a.yaw_deg) < 0.1
    # ... and time flows: timestamps (the vehicle's simulated clock, time_boot_ms) increase.
    stamps = [a.timestamp_us for a in hover_att]
    assert all(b >= a for a, b in zip(stamps, stamps[1:])), "attitude timestamps go backwards"
    assert stamps[-1] > stamps[0], "the vehicle's clock did not advance"

    # A baseline read of the fault parameters, through an independent pymavlink peer.
    before = read_params(vehicle.port, ["SIM_MOT1_TYPE", "SIM_MOT2_TYPE"])
    assert before == {"SIM_MOT1_TYPE": 0.0, "SIM_MOT2_TYPE": 0.0}

    # 3. Failure plugin: MAV_CMD_INJECT_FAILURE motor 1 off; the vehicle ACKs ACCEPTED -> SUCCESS.
    failure = Failure(system)
    n_before, n_attitudes = len(positions), len(attitudes)
    t_inject_sim = attitudes[-1][1].timestamp_us * 1e-6  # s, the vehicle's clock just before
    result = failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 1)
    assert result == FailureResult.SUCCESS, log_tail(mavsdk_logs)

    # 4. The vehicle applied it: SIM_MOT1_TYPE == 3 (off), onset at the current simulated time,
    #    and only motor 1 is affected.
    after = read_params(vehicle.port, ["SIM_MOT1_TYPE", "SIM_MOT1_START", "SIM_MOT2_TYPE"])
    assert after["SIM_MOT1_TYPE"] == MOT_TYPE_OFF
    assert after["SIM_MOT2_TYPE"] == 0.0
    assert after["SIM_MOT1_START"] >= t_inject_sim - 0.01

    # ... its STATUSTEXT reached MAVSDK as well,
    assert wait_for(lambda: any("failure injected" in t for t in texts), WAIT), texts

    # ... and the plant reacts: with a quarter of the thrust gone and no controller, the vehicle
    # falls (NED z increases) and tips over; the telemetry MAVSDK receives changes accordingly
    # (judged on every sample since, so a test thread descheduled until the ground still sees it).
    def fallen() -> int | None:
        """Index in positions of the first sample 0.6 m below the start, if any."""
        return next((k for k in range(n_before, len(positions)) if positions[k][1].position.down_m > d0 + 0.6), None)

    def tipped() -> bool:
        return any(abs(a.roll_deg) > 5.0 or abs(a.pitch_deg) > 5.0 for _, a in attitudes[n_attitudes:])

    assert wait_for(lambda: fallen() is not None and tipped(), WAIT), (
        f"after motor 1 off: {positions[-1][1]}, {attitudes[-1][1]}")
    fall = [p for _, p in positions[n_before:fallen() + 1]]
    assert len(fall) >= 20
    assert fall[-1].position.down_m > fall[0].position.down_m + 0.5
    assert fall[-1].velocity.down_m_s > 0.5  # moving down
    assert all(math.isfinite(v) for v in (fall[-1].position.north_m, fall[-1].position.east_m,
                                         attitudes[-1][1].roll_deg, attitudes[-1][1].pitch_deg))

    # 5. An unsupported injection is reported as such (an ACK, not MAVSDK's TIMEOUT).
    with pytest.raises(FailureError) as excinfo:
        failure.inject(FailureUnit.SYSTEM_BATTERY, FailureType.OFF, 0)
    assert excinfo.value.result == FailureResult.UNSUPPORTED, str(excinfo.value)

    # The vehicle saw clean traffic from both peers.
    drone.destroy()  # idempotent; the fixture's destroy() is then a no-op
    stats = vehicle.stop()
    assert stats is not None, f"no stats from sim-vehicle; stdout {vehicle.stdout}, stderr {vehicle.stderr_text()}"
    assert stats["bad_frames"] == 0 and stats["unknown_ids"] == 0, stats
    assert stats["command_acks"] >= 2, stats
