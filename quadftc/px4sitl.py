"""PX4 SITL flying sim-vehicle: the two processes, a mission, and its judgement from the truth.

::

    sim-vehicle --px4-sim (TCP server, paced lockstep)  <--- TCP --->  PX4 SITL (TCP client)
       | UDP hub: SIM_* faults, INJECT_FAILURE                             | UDP GCS link
       | --truth-log: the true state                                      |
       +------------ fly_mission (this module) ---------------------------+ quadftc.link.px4.Px4Driver

:func:`fly_mission` starts sim-vehicle and PX4 (a build with ``run-px4``, see
../shared/thirdparty/README.md; :func:`find_px4` reads QUADFTC_PX4_DIR), has PX4 arm, take off to
``altitude``, hold its position and land, applies a fault schedule on the vehicle meanwhile, stops
both processes, and judges the flight from the vehicle's truth log, never from PX4's estimate.

Time: a mission's t = 0 is the take-off command. Fault windows (``*_START``, ``*_STOP``) and
event times of the schedule count from it; the vehicle's clock (which PX4's lockstep clock
equals) started earlier, when PX4 connected, and the schedule is shifted by that offset.

PX4 runs in its own process group (``setsid``), in a fresh working folder, with an instance
number no other PX4 on this machine holds (:class:`Px4Sitl`); it is stopped by SIGTERM to the
group and SIGKILL if it lingers. ``speed`` paces the lockstep (``sim-vehicle --speed``) and goes
to PX4 as PX4_SIM_SPEED_FACTOR, which stretches its data-link and RC-loss timeouts to match.
"""

from __future__ import annotations

import ctypes
import fcntl
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from quadftc.demo import ProcessError, start_vehicle, stats_line, stop_process
from quadftc.common.mavlink.codec import mavlink
from quadftc.link.mavlink import LinkError, ground_link
from quadftc.link.px4 import Px4Driver
from quadftc.common.processes import PR_SET_PDEATHSIG, child_env
from quadftc.common.truthlog import read_truth_log

PX4_DIR_VARIABLE = "QUADFTC_PX4_DIR"
SIM_SLACK = 180.0  #: s of simulated time a mission may take beyond its hold (start-up, GPS checks, landing: ~30 s)
INSTANCES = range(10)  #: PX4 SITL instances (0-9: beyond 9 its start-up script forces a shared port)
WINDOW_PARAMS = ("_START", "_STOP")  #: fault-window parameters, shifted to the mission's clock
FAR = 1e6  #: s, the latest fault start sim-vehicle takes: where the faults of t = 0 wait for the take-off time
#: PX4 holds its take-off altitude (its estimate) this closely, m and m/s, before offboard takes over,
#: waiting at most SETTLE_WAIT s of PX4's time
SETTLED_DOWN, SETTLED_SPEED, SETTLE_WAIT = 0.2, 0.05, 10.0
HANDBACK = 1.0  #: s of simulated time before the land command that offboard control hands PX4 back
EARLY = 1.0  #: s of simulated time a windowed event is sent before its time (its window makes it exact)
#: PX4 parameters every mission sets: (name, value, is INT32)
PX4_PARAMS = (
    # PX4 SITL publishes one simulated magnetometer as two identical instances; its consistency
    # check then computes the angle between equal vectors, which rounding can make NaN and refuse
    # arming ("Compasses -2147483648 deg inconsistent"). Measured here; with -1 the check is off.
    ("COM_ARM_MAG_ANG", -1, True),
)


def find_px4(folder: str | os.PathLike | None = None) -> Path | None:
    """The PX4 SITL build folder (holding ``run-px4``): ``folder``, else QUADFTC_PX4_DIR; None if absent."""
    folder = folder or os.environ.get(PX4_DIR_VARIABLE, "")
    if folder and (Path(folder) / "run-px4").is_file():
        return Path(folder)
    return None


@dataclass(frozen=True)
class Offboard:
    """quadftc as PX4's offboard position controller in a mission (``quadftc fly --link offboard``):
    from ``start`` s after the take-off command, or once PX4 has settled at its take-off altitude
    if later, until HANDBACK s before the land command; the trajectory is flown from where the
    vehicle is then."""

    start: float = 8.0  #: s after the take-off command
    controller: str = "nlesoppftc"
    config: str = "tuned"
    gains: str = "px4-offboard"  #: overrides of the configuration: quadftc fly --gains (a shipped name, a file, JSON)
    trajectory: str = "hover"
    trajectory_params: dict = field(default_factory=lambda: {"z": 0.0})  #: hover where it took over


@dataclass(frozen=True)
class Mission:
    """What PX4 flies, and how the run is set up."""

    altitude: float = 5.0  #: take-off altitude above home, m (PX4's MIS_TAKEOFF_ALT)
    hold: float = 25.0  #: s from the take-off command to the land command
    settle: float = 10.0  #: s from the take-off command until the tracking window opens
    schedule: tuple = ()  #: events {t, set: {SIM_*: value}} or {t, inject: {...}} (quadftc.node.parse_schedule), t from take-off
    airframe: str = "jmavsim"  #: sim-vehicle airframe (jmavsim: the quad PX4's iris airframe flies in jMAVSim)
    #: simulated seconds per wall second at most (paced lockstep, PX4_SIM_SPEED_FACTOR); with
    #: ``offboard`` use 1: PX4 does not wait for a ground-side loop, whose lag counts ``speed`` times
    speed: float = 5.0
    sensor_seed: int = 0  #: seed of the vehicle's sensor noise and biases
    px4_params: dict = field(default_factory=dict)  #: more PX4 parameters (float) to set before arming
    offboard: Offboard | None = None  #: quadftc flies the position loop for part of the hold

    def __post_init__(self):
        if not (self.altitude > 0.0 and self.hold > self.settle >= 0.0 and self.speed > 0.0):
            raise ValueError("mission: needs altitude > 0, hold > settle >= 0 and speed > 0")
        if self.offboard is not None and not 0.0 < self.offboard.start < self.hold - HANDBACK - 1.0:
            raise ValueError(f"mission: offboard.start must lie in (0, hold - {HANDBACK + 1.0:g} s)")


class Px4Sitl:
    """One PX4 SITL process group: ``run-px4 WORKDIR SIM_PORT GCS_BASE INSTANCE`` in a free instance."""

    def __init__(self, px4_dir: Path, workdir: Path, sim_port: int, speed: float, env: dict | None = None):
        self.workdir = workdir
        self.instance, self.lock = _claim_instance()
        self.gcs_base = _free_udp_ports(8)
        self.log_path = workdir / "px4.log"
        workdir.mkdir(parents=True, exist_ok=True)
        environment = dict(os.environ, PX4_SIM_SPEED_FACTOR=f"{speed:g}", **(env or {}))
        with open(self.log_path, "w") as log:
            self.proc = subprocess.Popen([str(px4_dir / "run-px4"), str(workdir / "px4"), str(sim_port),
                                          str(self.gcs_base), str(self.instance)],
                                         env=environment, stdout=log, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, start_new_session=True,
                                         preexec_fn=_terminate_with_parent)

    @property
    def gcs_address(self) -> str:
        """Where PX4's GCS link listens (PX4_GCS_LOCAL)."""
        return f"udpout:127.0.0.1:{self.gcs_base}"

    @property
    def offboard_address(self) -> str:
        """Where PX4's offboard-API link listens (PX4_OFFBOARD_LOCAL)."""
        return f"udpout:127.0.0.1:{self.gcs_base + 2}"

    @property
    def system(self) -> int:
        """PX4's MAVLink system id (MAV_SYS_ID = instance + 1)."""
        return self.instance + 1

    def log_tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    def stop(self, patience: float = 10.0) -> None:
        """SIGTERM to PX4's process group; SIGKILL if it is still there after ``patience`` s."""
        try:
            if self.proc.poll() is None:
                _signal_group(self.proc.pid, signal.SIGTERM)
                try:
                    self.proc.wait(patience)
                except subprocess.TimeoutExpired:
                    pass
            _signal_group(self.proc.pid, signal.SIGKILL)  # also any px4 client left in the group
            self.proc.wait()
        finally:
            self.lock.close()


def mission_timeout(hold: float) -> float:
    """Wall seconds a mission of ``hold`` s may take: start-up, the estimator's GPS checks, arming and
    landing take about 30 s of simulated time; allowed is three times the flight at real time plus 2 min."""
    return 120.0 + 3.0 * (hold + 60.0)


def fly_mission(px4_dir: Path, workdir: Path, mission: Mission = Mission(), timeout: float | None = None) -> dict:
    """Fly ``mission``: PX4 arms, takes off, holds and lands sim-vehicle with the schedule's faults.

    Returns the result (see :func:`judge`) with ``status`` ok, crashed or failed (and ``error``);
    raises only for a missing build. ``timeout``: wall seconds for the whole flight (default
    :func:`mission_timeout`).
    """
    if find_px4(px4_dir) is None:
        raise ProcessError(f"no PX4 SITL build (run-px4) in {px4_dir}")
    workdir.mkdir(parents=True, exist_ok=True)
    truth_path = workdir / "truth.csv"
    started = time.monotonic()
    result = {"status": "failed", "error": "", "mission": {"altitude": mission.altitude, "hold": mission.hold,
                                                          "settle": mission.settle, "speed": mission.speed},
              "events": []}
    wall_budget = timeout or mission_timeout(mission.hold)
    vehicle, port = start_vehicle(mission.airframe, workdir / "vehicle.tlog", [
        "--px4-sim", "tcpin:127.0.0.1:0", "--telemetry-rate", "250", "--speed", f"{mission.speed:g}",
        "--sensor-seed", str(mission.sensor_seed), "--truth-log", str(truth_path),
        "--duration", f"{mission.hold + SIM_SLACK:g}"])  # a stuck mission does not fly (and log) on for ever
    px4 = driver = hub = None
    try:
        line = vehicle.stdout.readline()
        if "px4-sim listening on tcp:" not in line:
            raise ProcessError(f"sim-vehicle did not open its PX4-API port: {line.strip()!r}")
        sim_port = int(line.rsplit(":", 1)[1])
        px4 = Px4Sitl(px4_dir, workdir, sim_port, mission.speed)
        hub = ground_link(f"udpout:127.0.0.1:{port}")
        hub.wait_heartbeat(10.0)
        driver = Px4Driver(px4.gcs_address, px4.system)
        result.update(_fly(driver, hub, mission, started + wall_budget, px4, workdir))
    except (LinkError, ProcessError, OSError) as exc:
        result["error"] = str(exc)
    finally:
        if driver is not None:
            result["px4_texts"] = list(driver.texts)[-30:]
            driver.close()
        if hub is not None:
            hub.close()
        if px4 is not None:
            px4.stop()
            if result["error"]:
                result["px4_log"] = px4.log_tail()
        vehicle_out = stop_process(vehicle)
    result["vehicle_stats"] = stats_line(vehicle_out)
    if truth_path.exists() and "takeoff_time" in result:
        result.update(judge(read_truth_log(truth_path), mission, result))
    result["wall_s"] = round(time.monotonic() - started, 2)
    return result


def _fly(driver: Px4Driver, hub, mission: Mission, deadline: float, px4: Px4Sitl, workdir: Path) -> dict:
    """The mission itself, over PX4's GCS link (``driver``) and the vehicle's hub (``hub``)."""
    def left() -> float:
        return max(deadline - time.monotonic(), 1.0)

    out: dict = {}
    driver.wait_heartbeat(left())
    driver.wait_home(left())
    driver.set_param("MIS_TAKEOFF_ALT", mission.altitude)
    for name, value, integer in PX4_PARAMS:
        driver.set_param(name, value, integer=integer)
    for name, value in mission.px4_params.items():
        driver.set_param(name, value)
    events = sorted(mission.schedule, key=lambda e: e["t"])
    first = [e for e in events if e["t"] <= 0.0 and "set" in e]  # the faults of t = 0: set before arming,
    for event in first:  # their windows parked beyond any flight until the take-off time is known
        _set_params(hub, {n: FAR if n.endswith("_START") else 0.0 if n.endswith("_STOP") else v
                          for n, v in event["set"].items()})
    driver.arm()
    t0 = out["takeoff_time"] = driver.time_boot_ms / 1000.0  # the mission's t = 0, vehicle time s
    out["px4_takeoff_estimate"] = _estimate(driver)
    driver.takeoff()
    out["events"] = [_send_event(hub, {"t": e["t"], "set": {n: v for n, v in e["set"].items()
                                                             if n.endswith(WINDOW_PARAMS)}}, t0, driver)
                     for e in first]
    timeline = [(e["t"] - (EARLY if any(n.endswith(WINDOW_PARAMS) for n in e.get("set", {})) else 0.0), k, e)
                for k, e in enumerate(e for e in events if e not in first)]
    if mission.offboard is not None:
        timeline.append((mission.offboard.start, len(timeline), None))
    fly = None
    try:
        for due, _, event in sorted(timeline, key=lambda item: item[:2]):
            what = f"at t = {due:g} s"
            driver.wait(lambda d: d.time_boot_ms / 1000.0 >= t0 + due, left(), what)
            if event is None:  # offboard takes over where PX4 holds: wait until it is settled there
                _wait_settled(driver, driver.home.z - mission.altitude, left())
                out["offboard_start"] = round(driver.time_boot_ms / 1000.0 - t0, 3)
                fly = _start_offboard(mission, px4, workdir, out["offboard_start"])
            else:
                out["events"].append(_send_event(hub, event, t0, driver))
        land_at = t0 + mission.hold
        driver.wait(lambda d: d.time_boot_ms / 1000.0 >= land_at, left(), f"at t = {mission.hold:g} s (land)")
    finally:
        if fly is not None:
            out["offboard"] = _finish_offboard(fly, workdir, left())
    out["px4_land_estimate"] = _estimate(driver)
    driver.land()
    out["land_sent"] = driver.time_boot_ms / 1000.0
    driver.wait(lambda d: not d.armed, left(), "landed and disarmed")
    out["disarmed_time"] = driver.time_boot_ms / 1000.0
    return out


def _wait_settled(driver: Px4Driver, target_down: float, timeout: float) -> None:
    """Wait until PX4 holds its take-off altitude (AUTO.LOITER, its estimate within SETTLED_DOWN
    of ``target_down`` m, vertical speed below SETTLED_SPEED); LinkError after SETTLE_WAIT s of
    PX4's time (or ``timeout`` s of wall time)."""
    def settled(d: Px4Driver) -> bool:
        p = d.position
        return d.mode == "auto.loiter" and abs(p.z - target_down) < SETTLED_DOWN and abs(p.vz) < SETTLED_SPEED

    give_up = driver.time_boot_ms + SETTLE_WAIT * 1000.0
    driver.wait(lambda d: settled(d) or d.time_boot_ms > give_up, timeout, "holding its altitude")
    if not settled(driver):
        p = driver.position
        raise LinkError(f"PX4 did not settle at its take-off altitude within {SETTLE_WAIT:g} s (mode {driver.mode}, "
                        f"down {p.z:.2f} m for {target_down:.2f}, {p.vz:+.2f} m/s): no offboard take-over")


def _start_offboard(mission: Mission, px4: Px4Sitl, workdir: Path, started: float) -> subprocess.Popen:
    """``quadftc fly --link offboard`` on PX4's offboard link, from ``started`` s (mission time)
    until HANDBACK s before landing."""
    off = mission.offboard
    cmd = [sys.executable, "-m", "quadftc", "fly", "--link", "offboard", "--connect", px4.offboard_address,
           "--target-system", str(px4.system), "--airframe", mission.airframe, "--controller", off.controller,
           "--config", off.config, "--gains", off.gains, "--trajectory", off.trajectory,
           "--trajectory-params", json.dumps(off.trajectory_params),
           "--duration", f"{mission.hold - started - HANDBACK:g}", "--json", str(workdir / "offboard.json"),
           "--csv", str(workdir / "offboard.csv"), "--quiet"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=child_env())


def _finish_offboard(fly: subprocess.Popen, workdir: Path, timeout: float) -> dict:
    """Wait for the offboard flight (stopped with SIGTERM if it overruns); its status and metrics."""
    try:
        out, err = fly.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        out, err = stop_process(fly), ""
    path = workdir / "offboard.json"
    document = json.loads(path.read_text()) if path.exists() else {}
    return {"returncode": fly.returncode, "stats": stats_line(out), "error": err.strip().splitlines()[-1:],
            "complete": document.get("complete", False), "metrics": next(iter(document.get("controllers", {}).values()),
                                                                          None)}


def _estimate(driver: Px4Driver) -> list | None:
    """PX4's position estimate now (NED, m, its own local frame)."""
    p = driver.position
    return None if p is None else [p.x, p.y, p.z]


def _set_params(hub, params: dict) -> None:
    """Set SIM_* parameters on the vehicle, fault windows first: a fault's value set before its
    window would act at once, until the window came."""
    while hub.receive_datagram(0.0) is not None:
        pass  # the telemetry queued since the last event: a full socket buffer would drop the answers
    hub.set_params(dict(sorted(params.items(), key=lambda item: not item[0].endswith(WINDOW_PARAMS))))


def _send_event(hub, event: dict, t0: float, driver: Px4Driver) -> dict:
    """Send one schedule event to the vehicle, its fault windows shifted by ``t0`` s."""
    record = {"t": event["t"], "sent": round(driver.time_boot_ms / 1000.0 - t0, 3)}
    if "set" in event:
        try:
            _set_params(hub, {n: v + t0 if n.endswith(WINDOW_PARAMS) else v for n, v in event["set"].items()})
            record["result"] = "accepted"
        except LinkError as exc:
            record["result"] = str(exc)
    else:
        body = event["inject"]
        result = hub.command(mavlink.MAV_CMD_INJECT_FAILURE, body["unit"], body["type"], body["instance"])
        record["result"] = mavlink.enums["MAV_RESULT"][result].name if result in mavlink.enums["MAV_RESULT"] else result
    return record


def judge(rows: list[dict], mission: Mission, flight: dict) -> dict:
    """The flight as the truth log tells it: tracking of the hold point and the landing.

    The hold point is where the vehicle stood at the take-off command, ``altitude`` m above the
    ground there. The tracking window runs from ``settle`` s after the take-off command to the
    land command. Errors in m: ``horizontal`` sqrt(dn^2 + de^2), ``vertical`` |dd|, and ``north``,
    ``east``, ``down`` the mean signed offsets (what a bias shows as).
    """
    t0 = flight["takeoff_time"]
    start = next((r for r in rows if r["t"] >= t0), None)
    if start is None:
        return {"status": "failed", "error": "the truth log ends before the take-off"}
    target = (start["north"], start["east"], start["down"] - mission.altitude)
    window = [r for r in rows if t0 + mission.settle <= r["t"] < t0 + mission.hold]
    out: dict = {"hold_point": list(target)}
    if window:
        dn = [r["north"] - target[0] for r in window]
        de = [r["east"] - target[1] for r in window]
        dd = [r["down"] - target[2] for r in window]
        n = len(window)
        horizontal = [math.hypot(a, b) for a, b in zip(dn, de)]
        out["tracking_window"] = [mission.settle, mission.hold]
        out["tracking"] = {
            "rmse_horizontal": math.sqrt(sum(h * h for h in horizontal) / n),
            "rmse_vertical": math.sqrt(sum(d * d for d in dd) / n),
            "rmse_3d": math.sqrt(sum(a * a + b * b + c * c for a, b, c in zip(dn, de, dd)) / n),
            "max_horizontal": max(horizontal), "max_vertical": max(abs(d) for d in dd),
            "north": sum(dn) / n, "east": sum(de) / n, "down": sum(dd) / n}
    flown = [r for r in rows if r["t"] >= t0]
    out["max_height"] = max(start["down"] - r["down"] for r in flown)
    out["landed_at_end"] = bool(rows[-1]["landed"])
    stats = flight.get("vehicle_stats", {})
    crashed = bool(stats.get("crashed")) or bool(stats.get("diverged"))
    if crashed:
        out.update(status="crashed", error=f"the vehicle crashed at {stats.get('crash_time')} s" if stats.get("crashed")
                   else f"the vehicle diverged: {stats.get('divergence_reason')}")
    elif not flight.get("error"):
        landed = out["landed_at_end"] and "disarmed_time" in flight
        out.update(status="ok" if landed else "failed", error="" if landed else "PX4 did not land and disarm")
    return out


def _terminate_with_parent() -> None:
    """In PX4's process before it starts: SIGTERM when the thread that started it ends (Linux;
    quadftc.common.processes), so that a killed test or campaign worker leaves no PX4 behind."""
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


def _signal_group(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except ProcessLookupError:
        pass


def _claim_instance():
    """A PX4 instance number free on this machine, held by a lock file until the returned file closes.

    Free: no other quadftc run holds our lock for it, and no PX4 holds its own (/tmp/px4_lock-N)."""
    for instance in INSTANCES:
        ours = open(f"/tmp/quadftc-px4-instance-{instance}.lock", "w")
        try:
            fcntl.flock(ours, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            ours.close()
            continue
        if _px4_running(instance):
            ours.close()
            continue
        return instance, ours
    raise ProcessError(f"every PX4 SITL instance ({INSTANCES.start}-{INSTANCES.stop - 1}) is in use on this machine")


def _px4_running(instance: int) -> bool:
    """A PX4 holds its instance's lock file (PX4's posix main flocks /tmp/px4_lock-N)."""
    try:
        with open(f"/tmp/px4_lock-{instance}", "a") as theirs:
            fcntl.flock(theirs, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(theirs, fcntl.LOCK_UN)
    except OSError:
        return True
    return False


def _free_udp_ports(count: int) -> int:
    """The first of ``count`` consecutive UDP ports free on 127.0.0.1 now."""
    for _ in range(200):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", 0))
            base = probe.getsockname()[1]
        if base + count > 65535:
            continue
        held = []
        try:
            for port in range(base, base + count):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                held.append(sock)
                sock.bind(("127.0.0.1", port))
            return base
        except OSError:
            continue
        finally:
            for sock in held:
                sock.close()
    raise ProcessError(f"no {count} consecutive free UDP ports on 127.0.0.1")
