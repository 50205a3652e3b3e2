"""The ground, crashes, the land failsafe and divergence of the vehicle: in process (simulated time)
and as a real sim-vehicle process over UDP on 127.0.0.1."""

from __future__ import annotations

import contextlib
import json
import math
import socket

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from mavlink_helpers import connected_ground_link, run_fly, wait_for, wait_sample
from quadftc.flight import fly
from quadftc.common.mavlink import conventions as conv
from quadftc.common.mavlink.codec import DatagramParser, mavlink
from quadftc.scenario import load_scenario
from sim_vehicle.failsafe import K_VERTICAL, LAND_SPEED, land_command
from sim_vehicle.faults import Disturbance, FaultSet
from sim_vehicle.ground import CRASH_SPEED, Ground
from sim_vehicle.px4_server import Px4ApiServer
from sim_vehicle.sensors import SensorModel, SensorSpec
from sim_vehicle.server import VehicleServer
from sim_vehicle.vehicle import Vehicle

HOVER = 1.2 * 9.8 / 16.0  # hover thrust of the paper airframe as a fraction of QF_THR_MAX


def _at(z: float, **state) -> list:
    s = [0.0, 0.0, z] + [0.0] * 9
    for name, value in state.items():
        s[("phi", "theta", "psi", "p", "q", "r").index(name) + 6] = value
    return s


def _run(v: Vehicle, seconds: float, until=None) -> None:
    for _ in range(int(round(seconds / v.dt))):
        v.step()
        if until is not None and until(v):
            return


# --- contact, touchdown, crash (in process) ------------------------------------------------------------

def test_a_disarmed_vehicle_rests_on_the_ground_and_feels_one_g(paper_airframe):
    v = Vehicle(paper_airframe)
    v.set_command(0.0, 0.0, 0.0, 0.0)
    _run(v, 2.0)
    assert v.state == [0.0] * 12 and v.landed and v.touchdowns == 0
    assert v.acceleration() == (0.0, 0.0, 0.0)  # so an accelerometer reads +1 g up (px4_server)
    raised = Vehicle(paper_airframe, initial_state=_at(2.0, psi=0.7), ground=Ground(height=2.0))
    raised.set_command(0.5 * paper_airframe.hover_thrust, 0.1, -0.1, 0.2)  # below the weight, torques on
    _run(raised, 1.0)
    assert raised.state == _at(2.0, psi=0.7) and raised.landed  # level, yaw held, no sinking


def test_a_landed_vehicle_lifts_off_once_thrust_exceeds_its_weight(paper_airframe):
    v = Vehicle(paper_airframe)
    v.set_command(paper_airframe.hover_thrust, 0.0, 0.0, 0.0)
    _run(v, 0.5)
    assert v.landed and v.state[2] == 0.0  # exactly the weight: it stays
    v.set_command(1.1 * paper_airframe.hover_thrust, 0.0, 0.0, 0.0)
    v.step()
    assert not v.landed and v.state[2] > 0.0 and v.state[5] > 0.0


def test_a_drop_from_height_lands_and_reports_its_touchdown_speed(paper_airframe):
    v = Vehicle(paper_airframe, initial_state=_at(0.3))
    v.set_command(0.0, 0.0, 0.0, 0.0)
    _run(v, 1.0)
    td = v.last_touchdown
    free_fall = math.sqrt(2.0 * paper_airframe.gravity * 0.3)  # 2.42 m/s; drag and the step's overshoot are small
    assert v.touchdowns == 1 and td.speed == pytest.approx(free_fall, rel=1e-2)
    assert td.t == pytest.approx(math.sqrt(2.0 * 0.3 / paper_airframe.gravity), abs=2e-3)
    assert not td.crashed and not v.crashed and v.landed and v.state[2] == 0.0 and v.state[5] == 0.0


def test_a_fast_impact_is_a_crash_that_stops_the_motors_until_restart(paper_airframe):
    v = Vehicle(paper_airframe, initial_state=_at(5.0))
    v.set_command(0.0, 0.0, 0.0, 0.0)
    _run(v, 2.0)
    assert v.last_touchdown.speed == pytest.approx(math.sqrt(2.0 * paper_airframe.gravity * 5.0), rel=1e-2)
    assert v.last_touchdown.speed > CRASH_SPEED and v.crashed and v.halted
    v.set_command(paper_airframe.thrust_max, 0.0, 0.0, 0.0)
    _run(v, 0.5)
    assert v.landed and v.state[2] == 0.0 and v.applied == [0.0] * 4  # motors stopped
    v.restart()
    _run(v, 0.5)
    assert not v.landed and v.state[2] > 0.1


def test_a_slow_touchdown_on_its_side_is_a_crash(paper_airframe):
    v = Vehicle(paper_airframe, initial_state=_at(0.01, phi=math.radians(70.0)))
    v.set_command(0.0, 0.0, 0.0, 0.0)
    _run(v, 0.5)
    assert v.last_touchdown.speed < 1.0 and v.last_touchdown.tilt == pytest.approx(math.radians(70.0), abs=1e-3)
    assert v.crashed and v.state[6] == 0.0


def test_the_ground_is_validated(paper_airframe):
    with pytest.raises(ValueError, match="below the ground"):
        Vehicle(paper_airframe, initial_state=_at(-0.1))
    with pytest.raises(ValueError, match="crash speed"):
        Ground(crash_speed=0.0)
    with pytest.raises(ValueError, match="height"):
        Ground(height=math.nan)


def test_a_crash_ends_an_in_process_flight(tmp_path):
    """All four motors off at 3 s, 6 m up: the metrics see no divergence of their own, the ground does."""
    path = tmp_path / "motors-off.toml"
    faults = "".join(f"[[faults]]\nkind = \"motor\"\nmotor = {n}\ntype = \"off\"\nstart = 3.0\n\n" for n in range(1, 5))
    path.write_text(f'name = "motors-off"\nairframe = "paper"\ntrajectory = "paper"\nduration = 20.0\n\n{faults}')
    m = fly(load_scenario(str(path)), "nlesoppftc").metrics
    assert m["diverged"] and m["divergence_reason"].startswith("vehicle crashed: touchdown at")
    assert 3.5 < m["divergence_time"] < 6.0


def test_a_vehicle_may_spin_for_ever_without_counting_as_diverged(paper_airframe):
    """The angles are left out of the divergence bound: 2e6 rad of yaw is a long spin, not a blow-up."""
    v = Vehicle(paper_airframe, initial_state=_at(5.0, psi=2e6, r=125.0), ground=None)
    v.set_command(paper_airframe.hover_thrust, 0.0, 0.0, 0.0)
    _run(v, 0.5)
    assert not v.diverged and v.state[8] > 2e6


# --- the land failsafe (in process) ----------------------------------------------------------------------

@pytest.mark.parametrize("start", [_at(5.0), _at(5.0, phi=0.5, theta=-0.3, r=2.0), _at(5.0, phi=4 * math.pi + 0.2)])
def test_land_failsafe_descends_at_the_bounded_rate_and_levels(paper_airframe, start):
    v = Vehicle(paper_airframe, initial_state=start)
    fastest = 0.0
    while not v.landed and v.t < 30.0:
        v.set_command(*land_command(v))
        v.step()
        fastest = max(fastest, -v.state[5])
    td = v.last_touchdown
    assert fastest <= LAND_SPEED * 1.01
    assert td is not None and not td.crashed and td.speed == pytest.approx(LAND_SPEED, rel=0.02)
    # z' approaches -LAND_SPEED with the time constant 1/K_VERTICAL: 5 m take 10 s plus that lag
    assert td.t == pytest.approx(5.0 / LAND_SPEED + 1.0 / K_VERTICAL, abs=0.3)
    assert td.tilt < 1e-3


# --- divergence (in process) -------------------------------------------------------------------------------

def test_a_diverging_state_is_flagged_and_reset_at_rest(paper_airframe):
    """SIM_D_ROLL = SIM_D_YAW = 1e4 rad/s^2 (inside the parameter range) spin the vehicle until RK4
    at 1 kHz can no longer follow: without the check the state passes float32's 3.4e38 at 0.45 s."""
    faults = FaultSet([Disturbance("phi", 1e4), Disturbance("psi", 1e4)])
    v = Vehicle(paper_airframe, faults, initial_state=[3.0, -2.0, 50.0] + [0.0] * 9)
    v.set_command(paper_airframe.hover_thrust, 0.0, 0.0, 0.0)
    _run(v, 1.0, until=lambda veh: veh.diverged)
    assert v.diverged and v.halted and 0.0 < v.divergence_time < 0.45 and v.divergence_reason
    assert v.state == [3.0, -2.0, 0.0] + [0.0] * 9 and v.landed  # at rest on the ground below its start
    _run(v, 1.0)
    assert v.state == [3.0, -2.0, 0.0] + [0.0] * 9 and v.divergences == 1  # held by the ground, motors off


_SETTABLE = [spec for spec in conv.PARAMS if not spec.readonly]


@st.composite
def _params_in_range(draw):
    """Up to six parameters, each at an end of its documented range, 0, its default or in between."""
    out = {}
    for spec in draw(st.lists(st.sampled_from(_SETTABLE), min_size=1, max_size=6, unique_by=lambda p: p.name)):
        value = draw(st.one_of(st.sampled_from([spec.lo, spec.hi, 0.0, spec.default]),
                               st.floats(spec.lo, spec.hi, allow_nan=False)))
        out[spec.name] = float(round(value)) if spec.integer else value
    return out


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(params=_params_in_range(), height=st.sampled_from([0.0, 50.0]))
@example(params={"SIM_D_ROLL": 1e4, "SIM_D_YAW": 1e4}, height=50.0)  # issue 10: OverflowError packing ATTITUDE
@example(params={"SIM_S_Z_BIAS": 1e6, "SIM_S_Z_SCALE": 1e6}, height=0.0)  # HIL altitude, pressure
@example(params={"SIM_S_X_BIAS": 1e6, "SIM_S_X_SCALE": 1e6}, height=0.0)  # HIL latitude
def test_no_parameter_value_in_its_documented_range_breaks_the_vehicle(paper_airframe, params, height):
    """Step and publish (UDP hub and PX4 simulator API) 0.6 s with any fault parameters in range:
    nothing raises, the truth stays bounded, every telemetry value fits its field."""
    vehicle = Vehicle(paper_airframe, initial_state=_at(height))
    with _served(vehicle) as (hub, px4, autopilot, receiver):
        hub.set_params(params)  # '' or the reason a combination is refused: either way nothing breaks
        for _ in range(600):
            hub.advance()
            px4.publish()
            autopilot.recv(1 << 16)
            assert sum(abs(vehicle.state[i]) for i in (0, 1, 2, 3, 4, 5, 9, 10, 11)) <= 1e6
            for msg in _received(receiver):
                if msg.get_type() == "ATTITUDE":
                    assert all(-math.pi <= a <= math.pi for a in (msg.roll, msg.pitch, msg.yaw))


def test_the_px4_accelerometer_reads_one_g_on_the_ground(paper_airframe):
    vehicle = Vehicle(paper_airframe)  # disarmed: motors off, at rest on the ground
    with _served(vehicle, armed=False) as (hub, px4, autopilot, _):
        for _ in range(100):
            hub.advance()
        px4.publish()
        sensor = next(m for m in DatagramParser().parse(autopilot.recv(1 << 16)) if m.get_type() == "HIL_SENSOR")
    assert (sensor.xacc, sensor.yacc) == (0.0, 0.0)
    assert sensor.zacc == pytest.approx(-paper_airframe.gravity)  # FRD: the ground pushes up


def test_a_crash_is_told_even_while_the_peer_that_made_it_step_is_out_of_reply_budget(paper_airframe):
    """In lockstep the vehicle steps inside the handler of a peer's command, and replies are charged
    to that peer (item 11's rate limit); a crash is the vehicle's own news and must reach everyone."""
    vehicle = Vehicle(paper_airframe, initial_state=_at(5.0))
    with _served(vehicle, armed=False) as (hub, _, _, receiver):
        spent = next(iter(hub.peers.values()))
        spent.sending.tokens = 0.0
        texts = []
        for _ in range(1200):
            hub.payer = spent  # as while handling its SET_ACTUATOR_CONTROL_TARGET
            hub.advance()
            hub.payer = None
            texts += [m for m in _received(receiver) if m.get_type() == "STATUSTEXT"]
    assert [m.text for m in texts if m.severity == mavlink.MAV_SEVERITY_EMERGENCY] == [
        "crashed: touchdown 9.88 m/s at 1.01 s"]


@contextlib.contextmanager
def _served(vehicle: Vehicle, armed: bool = True):
    """A hub around ``vehicle`` pushing its telemetry to a local UDP socket, and its PX4-API
    server writing to one end of a socket pair: (hub, px4 server, the other end, the UDP socket)."""
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.setblocking(False)
    hub = VehicleServer(vehicle, ("127.0.0.1", 0), outs=[receiver.getsockname()], armed=armed)
    px4 = Px4ApiServer(hub, ("127.0.0.1", 0), SensorModel(SensorSpec.perfect()))  # the physics, no noise
    px4.conn, autopilot = socket.socketpair()
    try:
        yield hub, px4, autopilot, receiver
    finally:
        px4.conn.close()
        autopilot.close()
        px4.listener.close()
        hub.close()
        receiver.close()


def _received(sock) -> list:
    """Every message queued on the non-blocking UDP socket ``sock``."""
    parser, out = DatagramParser(), []
    while True:
        try:
            out += parser.parse(sock.recv(1 << 16))
        except BlockingIOError:
            return out


# --- over MAVLink ----------------------------------------------------------------------------------------

def _heartbeat(link):
    return wait_for(link, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, "heartbeat", 5)


def _lockstep_until_landed(link, samples: int = 3000) -> list:
    """Answer lockstep samples with motors off until one shows the vehicle at rest on the ground;
    returns the STATUSTEXTs seen meanwhile."""
    texts, pos, att = [], None, None
    for _ in range(20 * samples):
        for msg in link.receive(0.05):
            kind = msg.get_type()
            if kind == "STATUSTEXT":
                texts.append(msg)
            elif kind == "LOCAL_POSITION_NED":
                pos = msg
            elif kind == "ATTITUDE":
                att = msg
            if pos is not None and att is not None and pos.time_boot_ms == att.time_boot_ms:
                if pos.time_boot_ms > 0 and pos.z == 0.0 and pos.vz == 0.0:
                    return texts
                link.send(mavlink.MAVLink_set_actuator_control_target_message(att.time_boot_ms * 1000, 0, 1, 1,
                                                                              [0.0] * 8))
                pos = att = None
    raise AssertionError(f"not landed after {samples} samples")


@pytest.mark.parametrize("height,crash", [(0.3, False), (5.0, True)])
def test_touchdown_and_crash_are_reported_over_mavlink(vehicle, height, crash):
    v = vehicle("--initial", "0", "0", str(-height))  # lockstep, disarmed: motors off, it drops
    link = connected_ground_link(v)
    texts = _lockstep_until_landed(link)
    speed = math.sqrt(2.0 * 9.8 * height)
    stats_text = [m.text for m in texts]
    if crash:
        emergency = [m for m in texts if m.severity == mavlink.MAV_SEVERITY_EMERGENCY]
        assert emergency and emergency[0].text.startswith("crashed: touchdown"), stats_text
        assert _heartbeat(link).system_status == mavlink.MAV_STATE_FLIGHT_TERMINATION
        assert link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mavlink.MAV_RESULT_ACCEPTED  # clears it
        assert _heartbeat(link).system_status == mavlink.MAV_STATE_ACTIVE
    else:
        assert any(t.startswith("touchdown at 2.4") for t in stats_text), stats_text
    link.close()
    stats = v.stats()
    assert stats["touchdowns"] == 1 and stats["landed"] and stats["crashed"] is crash
    assert stats["touchdown_speed"] == pytest.approx(speed, rel=2e-2)
    if crash:
        assert stats["crash_speed"] == pytest.approx(speed, rel=2e-2) and 0.9 < stats["crash_time"] < 1.1


def test_disarming_in_flight_is_refused_unless_forced(vehicle):
    v = vehicle("--armed", "--initial", "0", "0", "-10")
    link = connected_ground_link(v)
    disarm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    link.send(mavlink.MAVLink_command_long_message(1, 1, disarm, 0, 0.0, 0, 0, 0, 0, 0, 0))
    text = wait_for(link, lambda m: m.get_type() == "STATUSTEXT", "STATUSTEXT", 5)  # it precedes the ACK
    assert text.text.startswith("disarm refused: not landed")
    ack = wait_for(link, lambda m: m.get_type() == "COMMAND_ACK", "COMMAND_ACK", 5)
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert _heartbeat(link).base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert link.command(disarm, 0.0, 21196.0) == mavlink.MAV_RESULT_ACCEPTED
    assert not _heartbeat(link).base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    link.close()


def test_land_failsafe_descends_at_the_bounded_rate_and_disarms_on_touchdown(vehicle):
    # The timeout is wall time: 2 s, so that a starved round trip among the hover commands below
    # does not fire it early (the descent itself is judged in simulated time).
    v = vehicle("--mode", "realtime", "--armed", "--initial", "0", "0", "-2", "--telemetry-rate", "250",
                "--failsafe-timeout", "2")
    link = connected_ground_link(v)
    for _ in range(20):  # a controller that sends a few hover commands, then falls silent
        pos, att = wait_sample(link)
        link.send(mavlink.MAVLink_set_actuator_control_target_message(att.time_boot_ms * 1000, 0, 1, 1,
                                                                      [0.0, 0.0, 0.0, HOVER, 0, 0, 0, 0]))
    samples, texts = [], []
    failsafe_at = None  # how many samples preceded the (last) failsafe STATUSTEXT
    while not any("on the ground, disarmed" in t for t in texts):
        assert len(samples) < 20000, texts
        if len(samples) % 250 == 0:
            link.heartbeat()  # stay a peer
        for msg in link.receive(1.0):
            if msg.get_type() == "LOCAL_POSITION_NED":
                samples.append((msg.time_boot_ms / 1000.0, msg.z, msg.vz))
            elif msg.get_type() == "STATUSTEXT":
                texts.append(msg.text)
                if msg.text.startswith("failsafe: no command"):
                    failsafe_at = len(samples)
    pos, _ = wait_sample(link)  # the sample of the touchdown follows its STATUSTEXT
    samples.append((pos.time_boot_ms / 1000.0, pos.z, pos.vz))
    assert failsafe_at is not None, texts
    assert any(t.startswith("touchdown at 0.5") for t in texts), texts
    assert max(vz for _, _, vz in samples) <= LAND_SPEED * 1.01  # NED: vz > 0 is down
    started = next(t for t, _, vz in samples[failsafe_at:] if vz > 0.01)
    landed = next(t for t, z, _ in samples if z == 0.0 and t > started)
    assert landed - started == pytest.approx(2.0 / LAND_SPEED + 1.0 / K_VERTICAL, abs=0.3)  # simulated time
    assert _heartbeat(link).system_status == mavlink.MAV_STATE_STANDBY
    link.close()
    assert v.stats()["failsafes"] == 1


def test_a_real_time_flight_that_ends_in_the_air_leaves_the_vehicle_to_land(vehicle):
    """The end of `quadftc demo --tui`: the controller stops 1 m up and asks to disarm; the vehicle
    refuses in the air, and its land failsafe brings it down and disarms it (it used to fall)."""
    v = vehicle("--mode", "realtime", "--telemetry-rate", "250", "--failsafe-timeout", "0.3")
    watcher = connected_ground_link(v)
    result = run_fly(v, "--trajectory", "hover", "--duration", "4", "--quiet")
    assert result.returncode == 0, result.stderr
    text = wait_for(watcher, lambda m: m.get_type() == "STATUSTEXT" and (m.text.startswith("failsafe land") or
                                                                      m.severity == mavlink.MAV_SEVERITY_EMERGENCY),
                    "the failsafe's landing", 30)
    assert text.text == "failsafe land: on the ground, disarmed"
    watcher.close()
    stats = v.stats()
    assert stats["landed"] and not stats["crashed"] and stats["touchdown_speed"] <= LAND_SPEED * 1.01


def test_allowed_disturbances_that_diverge_are_flagged_and_the_vehicle_keeps_serving(vehicle):
    """Issue 10, item 5: SIM_D_ROLL = 1e4 (inside its range) killed a real-time vehicle with an
    OverflowError when it packed the float32 telemetry."""
    v = vehicle("--mode", "realtime", "--armed", "--initial", "0", "0", "-50", "--telemetry-rate", "250")
    link = connected_ground_link(v)
    link.set_params({"SIM_D_YAW": 1e4, "SIM_D_ROLL": 1e4})
    text = wait_for(link, lambda m: m.get_type() == "STATUSTEXT" and m.severity == mavlink.MAV_SEVERITY_EMERGENCY,
                    "EMERGENCY STATUSTEXT", 30)
    assert text.text.startswith("diverged at")
    assert _heartbeat(link).system_status == mavlink.MAV_STATE_EMERGENCY
    pos, att = wait_sample(link)  # telemetry goes on, from the vehicle reset at rest on the ground
    assert (pos.z, pos.vz, att.roll, att.rollspeed) == (0.0, 0.0, 0.0, 0.0)
    assert link.set_params({"SIM_D_ROLL": 0.0, "SIM_D_YAW": 0.0})  # PARAM_SET answered
    link.send(mavlink.MAVLink_param_request_read_message(1, 1, b"SIM_D_YAW", -1))
    assert wait_for(link, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "SIM_D_YAW", "PARAM_VALUE", 5)
    assert link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mavlink.MAV_RESULT_ACCEPTED
    assert _heartbeat(link).system_status == mavlink.MAV_STATE_ACTIVE
    link.close()
    assert v.proc.poll() is None  # still running
    stats = v.stats()
    assert stats["diverged"] and stats["divergences"] == 1 and stats["divergence_time"] > 0.0
    assert stats["divergence_reason"].split(" = ")[0] in ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi",
                                                          "p", "q", "r")


def test_a_crash_ends_the_flight_over_mavlink_as_diverged(vehicle, tmp_path):
    """All motors off at 3 s on the hover trajectory (1 m up): only the vehicle knows it crashed."""
    v = vehicle()
    out = tmp_path / "fly.json"
    off = {"unit": mavlink.FAILURE_UNIT_SYSTEM_MOTOR, "type": mavlink.FAILURE_TYPE_OFF, "instance": 0}
    schedule = json.dumps({"events": [{"t": 3.0, "inject": off}]})
    result = run_fly(v, "--trajectory", "hover", "--duration", "10", "--schedule", schedule, "--json", str(out),
                     "--quiet")
    assert result.returncode == 1, result.stderr
    m = json.loads(out.read_text())["controllers"]["nlesoppftc"]
    assert m["diverged"] and m["divergence_reason"].startswith("vehicle: crashed: touchdown"), m["divergence_reason"]
    assert 3.0 < m["divergence_time"] < 4.0
    assert v.stats()["crashed"]
