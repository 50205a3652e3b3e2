"""quadftc as the autopilot of jMAVSim (PX4's Java simulator), over the PX4 simulator API.

Two parts:

- the link's step handling against a scripted lockstep simulator on real TCP (jMAVSim's habits:
  a clock that starts at the Unix time, HIL_SENSOR before HIL_STATE_QUATERNION, a state only when
  due at the interval asked for);
- flights in the real jMAVSim build found in QUADFTC_JMAVSIM_DIR (a folder with ``run-jmavsim``,
  see ../shared/thirdparty/README.md; `.ci/run` sets it when that build is beside the repository),
  judged from what jMAVSim itself sent (tests/px4_tap.py), not from what our link reports.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
from contextlib import contextmanager
from pathlib import Path

import pytest

from px4_tap import Px4Tap
from quadftc.common.airframe import load_airframe
from quadftc.control.registry import build_controller
from quadftc.common.mavlink.codec import Encoder, mavlink
from quadftc.link.mavlink import LinkError
from quadftc.link.px4sim import Px4SimLink
from quadftc.node import Px4SimNode
from quadftc.reference import make_trajectory

EPOCH_USEC = 1_700_000_000_000_000  #: where jMAVSim's lockstep clock starts: the Unix time, us


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ScriptedSimulator(threading.Thread):
    """A lockstep PX4-API simulator with no physics: step k sends HIL_SENSOR and, when due at the
    interval asked for (as jMAVSim decides: time >= last state + interval), HIL_STATE_QUATERNION
    with alt = k mm (NED z, the jmavsim airframe's quirk), then waits for HIL_ACTUATOR_CONTROLS."""

    def __init__(self, step_usec: int = 4000, state_first: bool = False, send_states: bool = True):
        super().__init__(daemon=True)
        self.step_usec, self.state_first, self.send_states = step_usec, state_first, send_states
        self.listener = socket.socket()
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(1)
        self.port = self.listener.getsockname()[1]
        self.intervals: list[int] = []  #: HIL_STATE_QUATERNION intervals asked for, us
        self.answers: list[tuple[int, int]] = []  #: (step, HIL_ACTUATOR_CONTROLS.time_usec)
        self.state_steps: list[int] = []  #: steps that carried a state
        self.enc = Encoder(1, 51)
        self.parser = mavlink.MAVLink(None)

    def _messages(self, conn):
        data = conn.recv(65536)
        if not data:
            raise ConnectionError
        for msg in self.parser.parse_buffer(data) or []:
            if msg.get_type() == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.intervals.append(int(msg.param2))
            yield msg

    def run(self) -> None:
        conn, _ = self.listener.accept()
        conn.settimeout(30.0)
        try:
            while not any(m.get_type() == "HEARTBEAT" for m in self._messages(conn)):
                pass
            next_state = 0
            for k in range(100000):
                t = EPOCH_USEC + k * self.step_usec
                frames = [self.enc.pack(mavlink.MAVLink_hil_sensor_message(t, 0, 0, -9.81, 0, 0, 0, 0.2, 0, 0.4,
                                                                           1013.0, 0, 0, 20, 0x1fff))]
                if self.send_states and self.intervals and t >= next_state:
                    state = self.enc.pack(mavlink.MAVLink_hil_state_quaternion_message(
                        t, (1, 0, 0, 0), 0, 0, 0, 473977420, 85455940, k, 0, 0, 0, 0, 0, 0, 0, 0))
                    frames.insert(0 if self.state_first else 1, state)
                    next_state = t + self.intervals[-1]
                    self.state_steps.append(k)
                conn.sendall(b"".join(frames))
                answered = False
                while not answered:
                    for msg in self._messages(conn):
                        if msg.get_type() == "HIL_ACTUATOR_CONTROLS":
                            self.answers.append((k, msg.time_usec))
                            answered = True
        except (ConnectionError, OSError):
            pass  # the autopilot left
        finally:
            conn.close()
            self.listener.close()


def _fly_scripted(sim: ScriptedSimulator, duration: float = 0.2, **link_options):
    """Fly takeoff-circle on the scripted simulator in process; returns (node, link, CSV rows as dicts)."""
    sim.start()
    af = load_airframe("jmavsim")
    link = Px4SimLink(f"tcp:127.0.0.1:{sim.port}", af, **link_options)
    node = Px4SimNode(link, build_controller("nlesoppftc", af, "tuned"), make_trajectory("takeoff-circle"), duration,
                      af, log_rate=1000.0, sample_timeout=2.0)
    try:
        node.run()
    finally:
        node.finish()
        sim.join(timeout=30)
    return node, link, [dict(zip(node.log.columns, row)) for row in node.log.rows]


@pytest.mark.parametrize("state_first", [False, True], ids=["jmavsim-order", "rotorpy-order"])
def test_each_step_is_answered_with_the_state_of_that_step(state_first):
    sim = ScriptedSimulator(state_first=state_first)
    node, link, rows = _fly_scripted(sim)
    assert len(rows) == 50 and link.stale_steps == 0
    for k, row in enumerate(rows):  # the state of step k carries alt = k mm (NED z): paper z = -k mm
        assert row["t"] == pytest.approx(k * 0.004, abs=1e-9)
        assert row["z"] == pytest.approx(-k * 1e-3, abs=1e-9), f"step {k} answered with another step's state"
    assert [usec for _, usec in sim.answers] == [EPOCH_USEC + k * 4000 for k, _ in sim.answers]  # the step's own time
    assert [k for k, _ in sim.answers] == list(range(len(sim.answers)))  # one answer per step


def test_trajectory_and_metrics_are_timed_from_the_first_step():
    """jMAVSim's clock starts at the Unix time: the flight still starts with the take-off."""
    node, link, rows = _fly_scripted(ScriptedSimulator(), duration=0.4)
    reference, ref = make_trajectory("takeoff-circle"), [0.0] * 12
    assert rows[0]["t"] == 0.0 and rows[0]["z_d"] == 0.0
    for row in rows:
        reference.sample(row["t"], ref)
        assert row["z_d"] == pytest.approx(ref[2]) and row["x_d"] == pytest.approx(ref[0])
    assert rows[-1]["z_d"] < 0.05  # 0.4 s into the take-off, not at the 1 m the absolute time would give
    assert node.metrics.result()["duration"] == pytest.approx(0.4, abs=0.005)


def test_state_interval_follows_the_simulators_step():
    sim = ScriptedSimulator(step_usec=2000)
    node, link, rows = _fly_scripted(sim, duration=0.1)
    # asked first for PX4's 4 ms, then for the 2 ms step seen between two HIL_SENSORs
    assert sim.intervals == [4000, 2000] and link.step_usec == 2000 and link.state_interval_us == 2000
    # only step 1 (due at 4 ms under the first interval) came without a state; from step 2 every step has one
    assert link.stale_steps == 1 and sim.state_steps[:49] == [0] + list(range(2, 50))
    assert len(sim.answers) == 50


def test_a_fixed_state_interval_is_asked_for_once():
    sim = ScriptedSimulator(step_usec=2000)
    node, link, rows = _fly_scripted(sim, duration=0.1, state_interval_us=2000)
    assert sim.intervals == [2000] and link.stale_steps == 0 and link.step_usec == 2000


def test_a_simulator_that_sends_no_state_is_reported_clearly():
    with pytest.raises(LinkError, match="HIL_STATE_QUATERNION"):
        _fly_scripted(ScriptedSimulator(send_states=False))


# -- the real jMAVSim -------------------------------------------------------------------------------

JMAVSIM_DIR = os.environ.get("QUADFTC_JMAVSIM_DIR", "")
JAVA = os.environ.get("JAVA", "java")
_JMAVSIM_MARKS = (
    pytest.mark.skipif(not JMAVSIM_DIR or not (Path(JMAVSIM_DIR) / "run-jmavsim").is_file(),
                       reason="QUADFTC_JMAVSIM_DIR is not set to a jMAVSim build with run-jmavsim "
                              "(.ci/run sets it to ../shared/thirdparty/jmavsim when that exists)"),
    pytest.mark.skipif(shutil.which(JAVA) is None, reason=f"no Java ('{JAVA}') to run jMAVSim"),
    pytest.mark.slow,
)


def needs_jmavsim(test):
    """Skip ``test`` (with the reason) without a jMAVSim build and Java; it is a slow test."""
    for mark in _JMAVSIM_MARKS:
        test = mark(test)
    return test


#: take off to 1 m in 2.5 s, hover, then a 0.5 m circle at 0.6 rad/s from 4 s
TRAJECTORY = {"z": 1.0, "climb": 2.5, "hover_until": 4.0, "radius": 0.5, "omega": 0.6}
HOME = (60.0, 10.0)  #: jMAVSim's home (PX4_HOME_LAT/LON), deg: a degree of longitude is half a degree of latitude there
EARTH_RADIUS = 6378137.0
SPEED = 20  #: PX4_SIM_SPEED_FACTOR: jMAVSim's real-time cap lifted; quadftc keeps up at about 1,000 steps/s


@contextmanager
def _jmavsim(tmp_path: Path, speed: int):
    """jMAVSim listening on a free port (all interfaces: it binds no address), stopped by SIGTERM to its PID."""
    port = _free_port()
    env = dict(os.environ, PX4_SIM_SPEED_FACTOR=str(speed), PX4_HOME_LAT=str(HOME[0]), PX4_HOME_LON=str(HOME[1]))
    with open(tmp_path / f"jmavsim-{speed}.log", "w") as log:
        proc = subprocess.Popen([str(Path(JMAVSIM_DIR) / "run-jmavsim"), str(port)], env=env, stdout=log,
                                stderr=subprocess.STDOUT)  # run-jmavsim execs java: proc.pid is java's
    try:
        yield port
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _fly_jmavsim(tmp_path: Path, speed: int, duration: float = 12.0) -> dict:
    """Fly takeoff-circle in jMAVSim through a tap; returns the tap's record and our stats line."""
    with _jmavsim(tmp_path, speed) as port:
        tap = Px4Tap(port)
        tap.start()
        try:
            result = subprocess.run(
                [sys.executable, "-m", "quadftc", "fly", "--link", "px4-sim", "--connect", f"tcp:127.0.0.1:{tap.port}",
                 "--airframe", "jmavsim", "--gains", "jmavsim", "--trajectory", "takeoff-circle",
                 "--trajectory-params", json.dumps(TRAJECTORY), "--duration", str(duration), "--timeout", "60",
                 "--quiet"], capture_output=True, text=True, timeout=600)
        finally:
            tap.stop()
    assert result.returncode == 0, result.stderr + result.stdout
    stats = json.loads(next(line for line in result.stdout.splitlines() if line.startswith("stats: "))[7:])
    return {"tap": tap, "stats": stats}


def _judge(tap: Px4Tap) -> dict:
    """Tracking from jMAVSim's own HIL_STATE_QUATERNIONs: position (lat/lon, NED z in alt) against
    the reference at the time since the first answered step.

    The origin is jMAVSim's first state, the vehicle at rest where it starts: jMAVSim truncates
    lat/lon to 1e-7 deg and renders its own home 60 N as 599999999, 1.1 cm south of it."""
    t0, t_end = tap.controls[0][0], tap.controls[-1][0]
    k = math.radians(1e-7) * EARTH_RADIUS
    lat0, lon0 = tap.states[0][1], tap.states[0][2]
    reference, ref = make_trajectory("takeoff-circle", **TRAJECTORY), [0.0] * 12
    rows = []  # t, error (paper frame: x north, y west, z up), position NED, velocity NED
    for usec, lat, lon, alt, vx, vy, vz, *_ in tap.states:
        if t0 <= usec <= t_end:
            t = (usec - t0) / 1e6
            north, east, down = (lat - lat0) * k, (lon - lon0) * k * math.cos(math.radians(HOME[0])), alt * 1e-3
            reference.sample(t, ref)
            rows.append((t, (north - ref[0], -east - ref[1], -down - ref[2]), (north, east, down),
                         (vx * 0.01, vy * 0.01, vz * 0.01)))
    flying = [r for r in rows if r[0] >= TRAJECTORY["climb"]]
    rmse = [math.sqrt(sum(r[1][i] ** 2 for r in flying) / len(flying)) for i in range(3)]
    motors = [c for row in tap.controls for c in row[1:]]
    # jMAVSim's lat/lon carry its GPS random walk, alt and the velocities do not: the position minus
    # the integrated velocity, differenced 0.5 s apart, is that noise (std x sqrt 2, 0.12 s correlation)
    drift, integral = [], [0.0, 0.0, 0.0]
    for a, b in zip(rows, rows[1:]):
        for i in range(3):
            integral[i] += 0.5 * (a[3][i] + b[3][i]) * (b[0] - a[0])
        drift.append([b[2][i] - integral[i] for i in range(3)])
    lag = round(0.5 / (rows[1][0] - rows[0][0]))
    noise = [math.sqrt(sum((d2[i] - d1[i]) ** 2 for d1, d2 in zip(drift, drift[lag:])) / (2 * (len(drift) - lag)))
             for i in range(3)]
    return {"rmse": rmse, "rmse_3d": math.sqrt(sum(e * e for e in rmse)), "duration": rows[-1][0],
            "saturated": sum(c <= 0.0 or c >= 1.0 for c in motors) / len(motors), "noise": noise,
            "max_error": max(math.dist(r[1], (0, 0, 0)) for r in flying)}


def _answers_follow_their_step(tap: Px4Tap) -> bool:
    """Every HIL_ACTUATOR_CONTROLS answers the step of the HIL_SENSOR and HIL_STATE_QUATERNION just before it."""
    latest = {}
    for side, kind, usec in tap.order:
        if kind == "HIL_ACTUATOR_CONTROLS":
            if not usec == latest.get("HIL_SENSOR") == latest.get("HIL_STATE_QUATERNION"):
                return False
        elif usec is not None:
            latest[kind] = usec
    return True


@needs_jmavsim
def test_takes_off_hovers_and_circles_in_jmavsim(tmp_path):
    flight = _fly_jmavsim(tmp_path, SPEED)
    tap, stats = flight["tap"], flight["stats"]
    judged = _judge(tap)
    report = json.dumps({**judged, "stats": stats})
    assert tap.error is None and judged["duration"] == pytest.approx(12.0, abs=0.01), report
    assert _answers_follow_their_step(tap)
    assert judged["rmse_3d"] < 0.05, report
    assert judged["saturated"] < 0.05, report
    # jMAVSim's GPS random walk in lat/lon is about 1 cm a horizontal axis and alt carries none:
    # the 5 cm bound judges the controller, not that noise
    assert max(judged["noise"][:2]) < 0.02 and judged["rmse"][2] < 0.01, report
    assert stats["stale_steps"] == 0 and stats["state_interval_us"] == 4000, report  # jMAVSim steps 4 ms


@needs_jmavsim
def test_the_speed_factor_changes_wall_time_only(tmp_path):
    """Lockstep: jMAVSim at 1x and at SPEED x flies the same flight (its wind and GPS noise are
    unseeded, so the same within their spread, not bit for bit)."""
    slow, fast = (_judge(_fly_jmavsim(tmp_path, speed)["tap"]) for speed in (1, SPEED))
    report = json.dumps({"1x": slow, f"{SPEED}x": fast})
    for judged in (slow, fast):
        assert judged["duration"] == pytest.approx(12.0, abs=0.01), report
        assert judged["rmse_3d"] < 0.05 and judged["saturated"] < 0.05, report
    for a, b in zip(slow["rmse"], fast["rmse"]):
        assert abs(a - b) < 0.005, report
