"""PX4 flies sim-vehicle (``sim-vehicle --px4-sim``): a fault-injection testbed for PX4 itself.

Two parts:

- the vehicle's side of the PX4 simulator API against a scripted autopilot on real TCP, with
  PX4's habits (no answer until its clock moves, a clock taken from HIL_SENSOR): the start-up
  handshake, sensors that a real estimator accepts (noise and bias on every field, GPS), and the
  vehicle's faults on that link;
- flights of the real PX4 SITL build found in QUADFTC_PX4_DIR (a folder with ``run-px4``, see
  ../shared/thirdparty/README.md; `.ci/run` sets it when that build is beside the repository):
  arm, take off to 5 m, hold and land, clean, with a motor's loss of effectiveness and with a GPS
  bias, judged from the vehicle's truth log, never from what PX4 believes.
"""

from __future__ import annotations

import json
import math
import socket
import statistics
import threading
from pathlib import Path

import pytest

from quadftc.common.airframe import load_airframe
from quadftc.common.mavlink.codec import Encoder, mavlink
from quadftc.link.mavlink import LinkError, ground_link
from quadftc.px4sitl import Mission, find_px4, fly_mission
from sim_vehicle import px4_server
from sim_vehicle.px4_server import MAG_NED, ORIGIN, Px4ApiServer
from sim_vehicle.sensors import EARTH_RADIUS, SensorModel, SensorSpec
from sim_vehicle.server import VehicleServer
from sim_vehicle.vehicle import Vehicle

STEP_USEC = 4000  #: 250 Hz, PX4 SITL's simulator rate


class ScriptedAutopilot(threading.Thread):
    """A PX4-like autopilot client: HEARTBEAT on connecting, then nothing until it has seen
    ``silent`` HIL_SENSORs (PX4 answers only once its clock has moved and its controllers run),
    then one HIL_ACTUATOR_CONTROLS per HIL_SENSOR with that sensor's time_usec, motors at ``motor``."""

    def __init__(self, port: int, silent: int = 25, motor: float = 0.0, armed: bool = False, bad_every: int = 0,
                 answers: int | None = None):
        super().__init__(daemon=True)
        self.port, self.silent, self.motor, self.armed, self.bad_every = port, silent, motor, armed, bad_every
        self.answers = answers  #: stop answering (but stay connected) after this many answers
        self.sensors: list = []  #: every HIL_SENSOR received
        self.gps: list[tuple[int, object]] = []  #: (index of the HIL_SENSOR it came before, HIL_GPS)
        self.answered: list[int] = []  #: time_usec of every step answered
        self.enc = Encoder(1, 1)
        self.parser = mavlink.MAVLink(None)
        self.stop = threading.Event()

    def run(self) -> None:
        with socket.create_connection(("127.0.0.1", self.port), timeout=30.0) as conn:
            conn.sendall(self.enc.pack(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR,
                                                                         mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0, 3)))
            mode = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
            while not self.stop.is_set():
                try:
                    data = conn.recv(65536)
                except OSError:
                    return
                if not data:
                    return
                for msg in self.parser.parse_buffer(data) or []:
                    if msg.get_type() == "HIL_GPS":
                        self.gps.append((len(self.sensors), msg))
                    if msg.get_type() != "HIL_SENSOR":
                        continue
                    self.sensors.append(msg)
                    if len(self.sensors) <= self.silent or len(self.answered) == self.answers:
                        continue
                    k = len(self.answered) + 1
                    controls = [math.nan if self.bad_every and k % self.bad_every == 0 else self.motor] * 4 + [0.0] * 12
                    conn.sendall(self.enc.pack(mavlink.MAVLink_hil_actuator_controls_message(
                        msg.time_usec, controls, mode, 1)))
                    self.answered.append(msg.time_usec)


def _serve(duration: float, seed: int = 0, spec: SensorSpec = SensorSpec(), airframe: str = "jmavsim",
           params: dict | None = None, **autopilot):
    """sim-vehicle's PX4-API server (in a thread, 250 Hz samples) flown for ``duration`` simulated s
    by a ScriptedAutopilot; ``params``: SIM_* parameters set over the UDP hub first. Returns
    (server, autopilot) once the server has stopped."""
    hub = VehicleServer(Vehicle(load_airframe(airframe)), ("127.0.0.1", 0), telemetry_rate=250.0)
    server = Px4ApiServer(hub, ("127.0.0.1", 0), SensorModel(spec, seed))
    runner = threading.Thread(target=server.run, args=(duration,), daemon=True)
    runner.start()
    if params:
        link = ground_link(f"udpout:127.0.0.1:{hub.address[1]}")
        link.wait_heartbeat(10.0)  # the hub is served while no autopilot is connected, too
        link.set_params(params)
        link.close()
    pilot = ScriptedAutopilot(server.address[1], **autopilot)
    pilot.start()
    runner.join(timeout=60.0)
    pilot.stop.set()
    pilot.join(timeout=10.0)
    assert not runner.is_alive(), "the vehicle's PX4-API server did not reach the end of the flight"
    return server, pilot


def test_the_vehicle_steps_until_the_autopilot_first_answers_then_waits_for_each_answer():
    """PX4 sends nothing until its clock (taken from HIL_SENSOR) has moved: a vehicle that waits
    for the first answer before stepping deadlocks at t = 0 (issue 12, as found with PX4 v1.12)."""
    server, pilot = _serve(1.0, silent=25)
    times = [m.time_usec for m in pilot.sensors]
    assert times == [k * STEP_USEC for k in range(len(times))]  # it stepped, one 4 ms step per sample
    assert server.vehicle.t == pytest.approx(1.0)
    startup, answered = server.counters["startup_steps"], server.counters["steps_answered"]
    assert startup >= 25  # the silent samples went by, answered by nobody
    # from its first answer on, the vehicle waited for each step's answer: every later sample answered, in order
    assert startup + answered == len(times)
    assert pilot.answered[-answered:] == times[startup:]


def test_a_client_that_closes_or_stays_silent_before_its_heartbeat_is_dropped_and_the_autopilot_still_flies():
    """A port scan (connect, close) ended the vehicle, and a client that never spoke held the only
    slot for ever; now both are dropped (counted) and the next client, the autopilot, flies."""
    hub = VehicleServer(Vehicle(load_airframe("jmavsim")), ("127.0.0.1", 0), telemetry_rate=250.0)
    server = Px4ApiServer(hub, ("127.0.0.1", 0), SensorModel(SensorSpec(), 0), handshake_timeout=0.5)
    runner = threading.Thread(target=server.run, args=(1.0,), daemon=True)
    runner.start()
    socket.create_connection(server.address, timeout=30.0).close()  # connect and close: a port scan
    with socket.create_connection(server.address, timeout=30.0) as silent:
        assert silent.recv(1) == b""  # says nothing: closed by the vehicle after its handshake timeout
    pilot = ScriptedAutopilot(server.address[1], silent=0)
    pilot.start()
    runner.join(timeout=60.0)
    pilot.stop.set()
    pilot.join(timeout=10.0)
    assert not runner.is_alive(), "the vehicle's PX4-API server did not reach the end of the flight"
    assert server.counters["dropped_connections"] == 2 and server.vehicle.t == pytest.approx(1.0)
    assert len(pilot.sensors) == 250 and len(pilot.answered) == server.counters["steps_answered"] >= 1


def test_an_autopilot_that_stops_answering_is_reported_and_the_vehicle_steps_on(monkeypatch, capsys):
    monkeypatch.setattr(px4_server, "ANSWER_PATIENCE", 0.05)
    server, pilot = _serve(0.2, silent=0, answers=10)
    assert server.vehicle.t == pytest.approx(0.2)
    assert server.counters["unanswered_steps"] == 50 - server.counters["steps_answered"] - server.counters["startup_steps"]
    assert server.counters["unanswered_steps"] >= 39
    assert "unanswered for 0.05 s, stepping on" in capsys.readouterr().err


def test_bad_actuator_outputs_are_counted_and_the_flight_goes_on():
    server, pilot = _serve(0.5, silent=0, bad_every=10, motor=0.3, armed=True)
    assert server.counters["bad_controls"] >= 10
    assert server.vehicle.t == pytest.approx(0.5) and all(math.isfinite(v) for v in server.vehicle.state)


def _fields(msg) -> tuple:
    return (msg.xacc, msg.yacc, msg.zacc, msg.xgyro, msg.ygyro, msg.zgyro, msg.xmag, msg.ymag, msg.zmag,
            msg.abs_pressure, msg.pressure_alt, msg.temperature)


def _longest_repeat(values) -> int:
    longest = run = 1
    for a, b in zip(values, values[1:]):
        run = run + 1 if a == b else 1
        longest = max(longest, run)
    return longest


def test_every_sensor_field_carries_seeded_noise_and_bias():
    """At rest on the ground: PX4's data validator flags a sensor whose value repeats (100 equal
    samples: stale), and its estimator wants +1 g up; each field = physics + bias + noise."""
    spec = SensorSpec()
    server, pilot = _serve(2.0, seed=7, spec=spec, silent=0)
    samples = [_fields(m) for m in pilot.sensors]
    assert len(samples) == 500
    model = SensorModel(spec, 7)  # the same seed draws the same biases
    physical = (0.0, 0.0, -9.81, 0.0, 0.0, 0.0, *MAG_NED, None, 0.0, spec.temperature)
    biases = (*model.accel_bias, *model.gyro_bias, *model.mag_bias, None, model.baro_bias, model.temperature_bias)
    noises = (spec.accel_noise,) * 3 + (spec.gyro_noise,) * 3 + (spec.mag_noise,) * 3 + (None, spec.baro_noise,
                                                                                       spec.temperature_noise)
    for i in range(12):
        column = [s[i] for s in samples]
        assert _longest_repeat(column) <= 3, f"field {i} repeats a value"  # float32: a rare equal neighbour
        if physical[i] is None:
            continue
        mean, sd = statistics.fmean(column), statistics.stdev(column)
        assert sd == pytest.approx(noises[i], rel=0.15), f"field {i}: noise"
        assert mean == pytest.approx(physical[i] + biases[i], abs=4 * noises[i] / math.sqrt(len(column)) + 1e-6)
    assert any(abs(b) > 1e-3 for b in model.accel_bias)  # the biases are there, not zero
    # the pressure is the ISA pressure of the barometer's (noisy, biased) altitude
    for s in samples[:20]:
        assert s[9] == pytest.approx(1013.25 * (1.0 - 2.25577e-5 * s[10]) ** 5.25588, rel=1e-6)
    # the same seed gives the same readings; another seed others
    again = [_fields(m) for m in _serve(0.2, seed=7, spec=spec, silent=0)[1].sensors]
    other = [_fields(m) for m in _serve(0.2, seed=8, spec=spec, silent=0)[1].sensors]
    assert again == samples[:len(again)]
    assert other[0] != samples[0]


def _gps_position(fix) -> tuple[float, float, float]:
    """North, east (m) about the origin and altitude (m) of a HIL_GPS."""
    lat0, lon0, alt0 = ORIGIN
    north = math.radians(fix.lat * 1e-7 - lat0) * EARTH_RADIUS
    east = math.radians(fix.lon * 1e-7 - lon0) * EARTH_RADIUS * math.cos(math.radians(lat0))
    return north, east, fix.alt * 1e-3


def test_gps_fixes_come_at_10_hz_of_simulated_time_with_what_px4_requires():
    """PX4's EKF2 wants fix_type 3, >= 6 satellites, eph <= 3 m, velocities and a course; 10 Hz
    of simulated time, each fix describing the instant 0.1 s before it is sent."""
    spec = SensorSpec()
    server, pilot = _serve(3.0, silent=0, spec=spec)
    fixes = pilot.gps
    assert len(fixes) == pytest.approx(30, abs=1)
    for k, fix in fixes:
        sent_at = pilot.sensors[k].time_usec
        assert sent_at - fix.time_usec == pytest.approx(spec.gps_latency * 1e6, abs=STEP_USEC)
        assert fix.fix_type == 3 and fix.satellites_visible >= 6 and fix.eph <= 300 and fix.epv <= 300
        assert fix.eph == round(spec.gps_eph * 100)
        north, east, alt = _gps_position(fix)
        assert math.hypot(north, east) < 5 * spec.gps_horizontal and abs(alt - ORIGIN[2]) < 5 * spec.gps_vertical
        assert max(abs(fix.vn), abs(fix.ve), abs(fix.vd)) <= 5 * spec.gps_velocity_noise * 100 + 1
        assert abs(fix.vel - math.hypot(fix.vn, fix.ve)) <= 1 and 0 <= fix.cog < 36000  # cm/s, each rounded
    times = [fix.time_usec for _, fix in fixes]
    assert [b - a for a, b in zip(times, times[1:])] == [100_000] * (len(times) - 1)
    positions = [_gps_position(f)[0] for _, f in fixes]
    assert len(set(positions)) > 3  # the receiver's position wanders (by centimetres, 1.1 cm steps of lat)


def test_a_gps_bias_set_by_parameter_moves_the_fixes_and_nothing_else():
    """SIM_S_X_BIAS (m, north) from 1 s: the GPS reports the vehicle 2 m north; the IMU is untouched."""
    spec = SensorSpec.perfect()
    server, pilot = _serve(2.0, silent=0, spec=spec, params={"SIM_S_X_START": 1.0, "SIM_S_X_BIAS": 2.0})
    for _, fix in pilot.gps:
        north, east, _ = _gps_position(fix)
        expected = 2.0 if fix.time_usec >= 1_000_000 else 0.0
        assert north == pytest.approx(expected, abs=0.012) and east == pytest.approx(0.0, abs=0.012)  # 1e-7 deg
    for m in pilot.sensors:
        assert _fields(m)[:9] == pytest.approx((0.0, 0.0, -9.81, 0.0, 0.0, 0.0, *MAG_NED), abs=1e-6)


def test_link_loss_drops_steps_without_stalling_the_lockstep():
    """SIM_LINK_LOSS on the PX4 link: a lost step is neither sent nor waited for, the vehicle moves on."""
    server, pilot = _serve(2.0, silent=0, params={"SIM_LINK_LOSS": 0.2, "SIM_LINK_SEED": 3})
    lost = server.counters["lost_steps"]
    times = [m.time_usec for m in pilot.sensors]
    assert lost > 0 and len(times) + lost == 500
    gaps = {b - a for a, b in zip(times, times[1:])}
    assert min(gaps) == STEP_USEC and max(gaps) > STEP_USEC
    assert server.counters["steps_answered"] + server.counters["startup_steps"] == len(times)


# -- the real PX4 -----------------------------------------------------------------------------------

PX4_DIR = find_px4()
_PX4_MARKS = (
    pytest.mark.skipif(PX4_DIR is None, reason="QUADFTC_PX4_DIR is not set to a PX4 SITL build with run-px4 "
                                               "(.ci/run sets it to ../shared/thirdparty/px4-sitl when that exists)"),
    pytest.mark.slow,
)


def needs_px4(test):
    """Skip ``test`` (with the reason) without a PX4 SITL build; it is a slow test."""
    for mark in _PX4_MARKS:
        test = mark(test)
    return test


def _fly(tmp_path: Path, name: str, **mission) -> dict:
    """One PX4 mission (quadftc.px4sitl); its result is kept as NAME.json and summarised on stdout."""
    result = fly_mission(PX4_DIR, tmp_path / name, Mission(**mission))
    (tmp_path / f"{name}.json").write_text(json.dumps(result, indent=1))
    tracking = result.get("tracking", {})
    print(f"\n{name}: {result['status']} {result['error']} | window {result.get('tracking_window')} s: RMSE horizontal "
          f"{tracking.get('rmse_horizontal', math.nan):.3f} m, vertical {tracking.get('rmse_vertical', math.nan):.3f} m, "
          f"max {tracking.get('max_horizontal', math.nan):.3f} / {tracking.get('max_vertical', math.nan):.3f} m, "
          f"mean offset N {tracking.get('north', math.nan):+.3f} E {tracking.get('east', math.nan):+.3f} "
          f"D {tracking.get('down', math.nan):+.3f} m | {result['wall_s']} s wall")
    assert result["status"] == "ok", (result["error"], result.get("px4_texts"), result.get("px4_log"))
    return result


def _motor_series(tlog: Path, since: float, until: float) -> list[tuple[float, ...]]:
    """HIL_ACTUATOR_CONTROLS.controls[0..3] (PX4's motor outputs) between two vehicle times, s."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog))
    series = []
    while (msg := log.recv_match(type="HIL_ACTUATOR_CONTROLS")) is not None:
        if since * 1e6 <= msg.time_usec < until * 1e6:
            series.append(tuple(msg.controls[:4]))
    assert series
    return series


def _motor_outputs(tlog: Path, since: float, until: float) -> list[float]:
    """The mean of each of PX4's four motor outputs between two vehicle times, s."""
    series = _motor_series(tlog, since, until)
    return [statistics.fmean(motor) for motor in zip(*series)]


@needs_px4
def test_px4_arms_takes_off_to_5_m_holds_position_and_lands(tmp_path):
    result = _fly(tmp_path, "clean")
    tracking = result["tracking"]
    assert 4.5 < result["max_height"] < 5.5  # judged from the truth, not from PX4's estimate
    assert tracking["rmse_horizontal"] < 0.3 and tracking["rmse_vertical"] < 0.3
    stats = result["vehicle_stats"]
    assert not stats["crashed"] and stats["landed"] and stats["touchdown_speed"] < 1.0
    px4 = stats["px4_sim"]
    assert px4["bad_controls"] == 0 and px4["lost_steps"] == 0
    assert px4["gps_fixes"] == pytest.approx(stats["sim_time"] * 10, abs=2)


@needs_px4
def test_px4_holds_through_a_30_percent_loss_of_one_motor(tmp_path):
    """SIM_MOT1 loss of effectiveness 0.3 from 10 s after the take-off command: PX4 (which is not
    told) must command motor 1 about 1 / 0.7 times the others to hold."""
    result = _fly(tmp_path, "motor-loss", schedule=(
        {"t": 0.0, "set": {"SIM_MOT1_START": 10.0, "SIM_MOT1_TYPE": 1.0, "SIM_MOT1_VAL": 0.3}},))
    tracking = result["tracking"]
    assert tracking["rmse_horizontal"] < 0.5 and tracking["rmse_vertical"] < 0.5
    t0 = result["takeoff_time"]
    before = _motor_outputs(tmp_path / "motor-loss" / "vehicle.tlog", t0 + 6.0, t0 + 10.0)
    after = _motor_outputs(tmp_path / "motor-loss" / "vehicle.tlog", t0 + 15.0, t0 + 25.0)
    others = lambda m: (m[1] + m[2] + m[3]) / 3.0  # noqa: E731
    print(f"motor 1 / mean of the others: {before[0] / others(before):.3f} before, {after[0] / others(after):.3f} after")
    assert before[0] / others(before) == pytest.approx(1.0, abs=0.1)
    assert after[0] / others(after) > 1.2  # PX4 makes up for the lost 30 % of motor 1


@needs_px4
def test_px4_follows_a_gps_bias_away_from_its_hold_point(tmp_path):
    """SIM_S_X_BIAS 2 m (the GPS reports the vehicle 2 m north of where it is) from 12 s: PX4's
    estimator follows the GPS, so PX4 holds the hold point in its own estimate while the vehicle
    truly stands about 2 m south of it."""
    result = _fly(tmp_path, "gps-bias", settle=18.0, schedule=(
        {"t": 0.0, "set": {"SIM_S_X_START": 12.0, "SIM_S_X_BIAS": 2.0}},))
    tracking = result["tracking"]
    assert tracking["north"] == pytest.approx(-2.0, abs=0.4) and abs(tracking["east"]) < 0.4
    believed = [a - b for a, b in zip(result["px4_land_estimate"], result["px4_takeoff_estimate"])]
    assert math.hypot(believed[0], believed[1]) < 0.5  # PX4 thinks it is where it took off


# -- campaigns whose runs PX4 flies -----------------------------------------------------------------

PX4_CAMPAIGN = """
    name = "px4-faults"
    [defaults]
    target = "px4"
    duration = 16.0
    px4 = {settle = 8.0}

    [[runs]]
    name = "clean"

    [[runs]]
    name = "motor-loss"
    faults = [{kind = "motor", motor = 1, type = "loe", value = 0.3, start = 8.0}]
"""


def _campaign(text: str):
    import textwrap
    import tomllib

    from quadftc.campaign.spec import campaign_from_dict

    return campaign_from_dict(tomllib.loads(textwrap.dedent(text)), "<test>")


def test_a_px4_run_compiles_to_a_mission_with_its_fault_schedule():
    from quadftc.campaign.model import PX4_MISSION

    runs = {r.name: r for r in _campaign(PX4_CAMPAIGN).runs}
    loss = runs["motor-loss"]
    assert loss.target == "px4" and loss.controller == "px4" and loss.airframe == "jmavsim"
    assert loss.px4 == {**PX4_MISSION, "settle": 8.0} and loss.duration == 16.0
    assert loss.schedule == [{"t": 0.0, "set": {"SIM_MOT1_TYPE": 1.0, "SIM_MOT1_VAL": 0.3, "SIM_MOT1_START": 8.0,
                                                "SIM_MOT1_STOP": 0.0}}]
    assert "target" in loss.flight() and "target" not in _campaign(
        "name = 'q'\n[[runs]]\nname = 'a'\n").runs[0].flight()  # quadftc runs' specs (resumability) unchanged


@pytest.mark.parametrize("text,error", [
    ("[[runs]]\nname = 'a'\npx4 = {altitude = 3.0}", "only for runs with target"),
    ("[[runs]]\nname = 'a'\ntarget = 'px4'\npx4 = {height = 3.0}", "px4.height: unknown field"),
    ("[[runs]]\nname = 'a'\ntarget = 'px4'\nduration = 5.0\npx4 = {settle = 6.0}", "px4.settle: must lie in"),
    ("[[runs]]\nname = 'a'\ntarget = 'ardupilot'", "target: unknown"),
])
def test_bad_px4_runs_are_refused_with_the_field(text, error):
    from quadftc.campaign.model import CampaignError

    with pytest.raises(CampaignError, match=error):
        _campaign("name = 'bad'\n" + text)


def test_a_px4_run_without_a_px4_build_fails_with_the_reason(monkeypatch):
    from quadftc.campaign.runner import fly_run

    monkeypatch.delenv("QUADFTC_PX4_DIR", raising=False)
    outcome = fly_run(_campaign(PX4_CAMPAIGN).runs[0])
    assert outcome.record["status"] == "failed" and "set QUADFTC_PX4_DIR" in outcome.record["error"]


@needs_px4
def test_a_campaign_of_px4_runs_flies_them_in_parallel_and_reports_their_tracking(tmp_path):
    from quadftc.campaign.executors import LocalExecutor
    from quadftc.campaign.report import write_report
    from quadftc.campaign.runner import ResultStore, run_campaign

    out = tmp_path / "results"
    with LocalExecutor(workers=2) as executor:  # two PX4 at once: distinct instances and ports
        counts = run_campaign(_campaign(PX4_CAMPAIGN), out, executor, progress=False)
    records = ResultStore(out).records()
    assert counts["ok"] == 2, {n: r["error"] for n, r in records.items()}
    for name, record in records.items():
        tracking = record["metrics"]["tracking"]
        print(f"\n{name}: RMSE horizontal {tracking['rmse_horizontal']:.3f} m, vertical {tracking['rmse_vertical']:.3f} m")
        assert tracking["rmse_horizontal"] < 0.5 and tracking["rmse_vertical"] < 0.5
        assert sorted(p.name for p in (out / "runs" / name).iterdir()) == ["flight.json", "px4.log", "truth.csv",
                                                                          "vehicle.tlog"]
    assert records["motor-loss"]["events"][0]["result"] == "accepted"
    report = write_report(out, figures=False)
    table = (report / "px4_runs.md").read_text()
    assert "motor-loss" in table and "rmse_horizontal" in table


# -- quadftc as PX4's offboard position controller ---------------------------------------------------

class FakePx4(threading.Thread):
    """A PX4 that flies nothing: system 2 armed in AUTO.LOITER in the air at (10, 20, -5) m NED
    facing ``yaw``, from ``shift_at`` ms on ``shift`` (north, east) m further; its clock advances
    10 ms per LOCAL_POSITION_NED + ATTITUDE it sends; it acknowledges every command (DO_SET_MODE
    changes its mode) and keeps what it got."""

    LOITER = (3 << 24) | (4 << 16)

    def __init__(self, yaw: float = 1.0, shift=(0.0, 0.0), shift_at: int = 1500):
        super().__init__(daemon=True)
        self.yaw, self.shift, self.shift_at = yaw, shift, shift_at
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.002)
        self.port = self.sock.getsockname()[1]
        self.enc = Encoder(2, 1)
        self.parser = mavlink.MAVLink(None)
        self.custom_mode = self.LOITER
        self.ms = 1000
        self.received: list[tuple[int, object]] = []  #: (time_boot_ms, message) of what came in
        self.stop = threading.Event()

    def run(self) -> None:
        peer, last_beat = None, -1000
        while not self.stop.is_set():
            try:
                data, peer = self.sock.recvfrom(65536)
                for msg in self.parser.parse_buffer(data) or []:
                    self.received.append((self.ms, msg))
                    if msg.get_type() == "COMMAND_LONG":
                        if msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                            self.custom_mode = (int(msg.param3) << 24) | (int(msg.param2) << 16)
                        self._send(peer, mavlink.MAVLink_command_ack_message(msg.command, mavlink.MAV_RESULT_ACCEPTED))
            except socket.timeout:
                pass
            if peer is None:
                continue
            if self.ms - last_beat >= 100:
                last_beat = self.ms
                self._send(peer, mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                    mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, self.custom_mode,
                    mavlink.MAV_STATE_ACTIVE, 3))
                self._send(peer, mavlink.MAVLink_extended_sys_state_message(0, mavlink.MAV_LANDED_STATE_IN_AIR))
            self.ms += 10
            dn, de = self.shift if self.ms >= self.shift_at else (0.0, 0.0)
            self._send(peer, mavlink.MAVLink_local_position_ned_message(self.ms, 10.0 + dn, 20.0 + de, -5.0, 0, 0, 0))
            self._send(peer, mavlink.MAVLink_attitude_message(self.ms, 0.0, 0.0, self.yaw, 0.0, 0.0, 0.0))

    def _send(self, peer, msg) -> None:
        self.sock.sendto(self.enc.pack(msg), peer)

    def got(self, kind: str) -> list[tuple[int, object]]:
        return [(ms, m) for ms, m in self.received if m.get_type() == kind]


def test_a_restarted_px4_is_named_in_the_drivers_last_messages():
    """A PX4 that restarts under the driver (its clock back to 0) left the driver waiting on a clock
    that no longer moves and a timeout that did not say why; now the restart is counted and said."""
    from quadftc.link.px4 import Px4Driver

    px4 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    px4.bind(("127.0.0.1", 0))
    px4.settimeout(30.0)
    driver = Px4Driver(f"udpout:127.0.0.1:{px4.getsockname()[1]}", manual_control=False)
    try:
        _, ground = px4.recvfrom(2048)  # the driver's first heartbeat: where PX4 answers
        enc = Encoder(1, 1)
        for boot_ms in (5000, 4990, 6000, 20, 40):  # a late datagram (4990), then a restart (20)
            px4.sendto(enc.pack(mavlink.MAVLink_attitude_message(boot_ms, 0, 0, 0, 0, 0, 0)), ground)
        px4.sendto(enc.pack(mavlink.MAVLink_statustext_message(6, b"done")), ground)
        driver.wait(lambda d: "done" in d.texts, 30.0, "done")
        with pytest.raises(LinkError, match=r"not at 7 s within 0.1 s \(PX4 restarted 1 time\(s\) meanwhile; "):
            driver.wait(lambda d: d.time_boot_ms >= 7000, 0.1, "at 7 s")
    finally:
        driver.close()
        px4.close()
    assert driver.restarts == 1 and driver.time_boot_ms == 6000
    assert [t for t in driver.texts if "restarted" in t] == [
        "(quadftc: PX4 restarted: its clock went back from 6.000 to 0.020 s; its state is no longer the flight's)"]


def test_the_offboard_node_flies_the_position_loop_through_attitude_targets():
    """From the flight's own frame (origin and heading where PX4 was) to PX4's: 1 m forward of a
    vehicle facing 1 rad (north-east) is reached by pitching forward along that heading; a step
    0.3 m to its right is 0.3 m to the right in the flight's frame (paper y = -0.3)."""
    from quadftc.control.registry import build_controller
    from quadftc.link.px4 import Px4Driver
    from quadftc.node import OffboardNode
    from quadftc.reference import make_trajectory
    from quadftc.link.px4sim import quaternion_to_euler

    px4 = FakePx4(yaw=1.0, shift=(-0.3 * math.sin(1.0), 0.3 * math.cos(1.0)), shift_at=1500)
    px4.start()
    airframe = load_airframe("jmavsim")
    driver = Px4Driver(f"udpout:127.0.0.1:{px4.port}", target_system=2, manual_control=False)
    controller = build_controller("nlesoppftc", airframe, "tuned", informed=False)
    node = OffboardNode(driver, controller, make_trajectory("hover", x=1.0, z=0.0), 1.0, airframe)
    try:
        node.setup()
        node.run()
    finally:
        node.finish()
        px4.stop.set()
        px4.join(timeout=5.0)
    intervals = {int(m.param1): m.param2 for _, m in px4.got("COMMAND_LONG")
                 if m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL}
    assert intervals == {mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10000.0, mavlink.MAVLINK_MSG_ID_ATTITUDE: 10000.0}
    modes = [(ms, int(m.param2), int(m.param3)) for ms, m in px4.got("COMMAND_LONG")
             if m.command == mavlink.MAV_CMD_DO_SET_MODE]
    assert [(main, sub) for _, main, sub in modes] == [(6, 0), (4, 3)]  # OFFBOARD, then back to AUTO.LOITER
    targets = px4.got("SET_ATTITUDE_TARGET")
    before = [m for ms, m in targets if ms < modes[0][0]]
    assert len(before) >= 10 and modes[0][0] - px4.got("SET_ATTITUDE_TARGET")[0][0] >= 500  # streamed first
    first = targets[0][1]
    assert first.type_mask == 7 and first.target_system == 2
    assert first.thrust == pytest.approx(airframe.mass * airframe.gravity / airframe.thrust_max, rel=0.05)
    for ms, m in targets:
        if not 1200 <= ms < 1500:  # settled on the forward target, before the step to the right
            continue
        roll, pitch, yaw = quaternion_to_euler(*m.q)
        assert yaw == pytest.approx(1.0, abs=1e-3)  # the heading it had
        assert pitch < -0.02 and abs(roll) < 0.1 * abs(pitch)  # nose down: forward, along its heading
    # the flight ends at the first sample of 1 s or later of PX4's clock; FakePx4 does not wait for
    # the node, so on a busy machine the node may take that sample after skipping the last few
    # before it (a 0.98 s flight was seen beside two busy loops): a shorter flight by those, never a longer
    assert 0.9 <= node.metrics.result()["duration"] <= 1.0 + 1e-9
    rows = [dict(zip(node.log.columns, row)) for row in node.log.rows]
    assert (rows[0]["x"], rows[0]["y"], rows[0]["psi"]) == (0.0, 0.0, 0.0)  # t = 0: the origin, the heading
    shifted = [r for r in rows if r["t"] >= 0.52]  # PX4's clock: 1,010 ms at t = 0, the step at 1,500 ms
    assert shifted and all(r["x"] == pytest.approx(0.0, abs=1e-6) and r["y"] == pytest.approx(-0.3, abs=1e-6)
                           for r in shifted)


def _case3_px4_schedule() -> tuple:
    """The fault schedule of the shipped scenario case3-px4 (case 3's kind of faults from 15 s)."""
    return tuple(_campaign("name = 'c'\n[[runs]]\nname = 'r'\ntarget = 'px4'\nscenario = 'case3-px4'").runs[0].schedule)


@needs_px4
def test_quadftc_offboard_beside_px4s_own_position_control_through_case3_style_faults(tmp_path):
    """The same mission and faults twice: PX4 holds by itself (AUTO.LOITER), then quadftc's
    position loop (NLESOPPFTC, blind, --gains px4-offboard) holds through OFFBOARD from 10 s to
    34 s; both judged from the truth over 12-35 s. The offboard mission runs at real time
    (speed 1), as a ground-side loop meets a vehicle: PX4 does not wait for this loop, so at speed
    S its wall-clock lag counts S times in PX4's time (at 5 on a loaded machine: 2 m excursions)."""
    from quadftc.px4sitl import Offboard

    schedule = _case3_px4_schedule()
    px4_alone = _fly(tmp_path, "px4-alone", hold=35.0, settle=12.0, schedule=schedule)
    quadftc = _fly(tmp_path, "quadftc-offboard", hold=35.0, settle=12.0, schedule=schedule,
                   offboard=Offboard(start=10.0), speed=1.0)
    offboard = quadftc["offboard"]
    assert offboard["returncode"] == 0 and offboard["complete"], offboard
    assert 10.0 <= quadftc["offboard_start"] < 14.0  # once PX4 had settled at its altitude
    assert offboard["metrics"]["duration"] == pytest.approx(35.0 - 1.0 - quadftc["offboard_start"], abs=0.05)
    assert not offboard["metrics"]["diverged"]
    for result in (px4_alone, quadftc):
        tracking = result["tracking"]
        assert tracking["rmse_horizontal"] < 0.5 and tracking["rmse_vertical"] < 0.5
        assert not result["vehicle_stats"]["crashed"]
    # the faults acted: PX4's collective output follows the thrust loss tau = 0.25 + 0.1 sin t from 15 s
    t0 = px4_alone["takeoff_time"]
    tlog = tmp_path / "px4-alone" / "vehicle.tlog"
    before, after = (statistics.stdev(sum(m) / 4 for m in _motor_series(tlog, t0 + a, t0 + b))
                     for a, b in ((11.0, 15.0), (20.0, 34.0)))
    print(f"PX4's collective motor output: sd {before:.4f} before the faults, {after:.4f} with them")
    assert after > 3.0 * before
