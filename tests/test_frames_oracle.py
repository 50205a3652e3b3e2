"""Every frame conversion against an independent oracle: scipy's Rotation and closed forms.

The vehicle converts paper -> NED/FRD and the controller NED/FRD -> paper; an error made the
same way in both directions cancels in a round trip, so each direction is checked against the
oracle on its own, at large angles (roll and yaw over the whole circle, pitch up to 0.1 deg from
gimbal lock), not only near level.

Oracle conventions (independent of quadftc.common.frames): ``zyx(roll, pitch, yaw)`` is the rotation
body -> world of the ZYX Euler angles (``Rotation.from_euler("ZYX", [yaw, pitch, roll])``); the
paper frames (world x north, y west, z up; body FLU) map to NED/FRD by ``RX`` = 180 degrees about
x, so a vector v_ned = RX v_paper, v_frd = RX v_flu and R_ned = RX R_paper RX^-1; body rates are
the angular velocity in body axes, measured from the rotation itself by a central difference
(R(t-h)^-1 R(t+h)).as_rotvec() / 2h, whose error is O(h^2) (h = 1e-6 s: about 1e-10 here).

Tolerances: 1e-9 where both sides are closed forms in double precision; 1e-7 (relative to the
rates' size) where the finite-difference oracle is involved; the lat/lon ones are derived below.
"""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from quadftc.common.airframe import load_airframe, motors_to_channels
from quadftc.common.frames import (body_rates_to_euler, euler_rates_to_body, euler_to_quaternion, ned_to_paper,
                            paper_to_ned)
from quadftc.common.mavlink import conventions as conv
from quadftc.common.mavlink.codec import mavlink
from quadftc.link.px4sim import EARTH_RADIUS, Px4SimLink, quaternion_to_euler
from quadftc.common.waveform import parse_waveform
from sim_vehicle import px4_server
from sim_vehicle.sensors import SensorModel, SensorSpec
from sim_vehicle.server import LinkFault
from sim_vehicle.vehicle import Vehicle

RX = Rotation.from_euler("x", math.pi)
H = 1e-6  #: s, step of the finite-difference body-rate oracle


def zyx(roll, pitch, yaw) -> Rotation:
    """Body -> world rotation of ZYX Euler angles."""
    return Rotation.from_euler("ZYX", [yaw, pitch, roll])


def euler_of(rot: Rotation) -> np.ndarray:
    """(roll, pitch, yaw) of a rotation."""
    return rot.as_euler("ZYX")[::-1]


def angle_diff(a, b) -> np.ndarray:
    """a - b wrapped to (-pi, pi]."""
    d = np.asarray(a, float) - np.asarray(b, float)
    return np.arctan2(np.sin(d), np.cos(d))


def body_rate_oracle(angles, euler_rates) -> np.ndarray:
    """Angular velocity in body axes of the attitude moving at ``euler_rates`` through ``angles``."""
    a, r = np.asarray(angles, float), np.asarray(euler_rates, float)
    return (zyx(*(a - H * r)).inv() * zyx(*(a + H * r))).as_rotvec() / (2 * H)


def euler_rate_oracle(angles, body_rates) -> np.ndarray:
    """Euler-angle rates that give ``body_rates``: the linear map of body_rate_oracle, inverted."""
    jac = np.column_stack([body_rate_oracle(angles, e) for e in np.eye(3)])
    return np.linalg.solve(jac, np.asarray(body_rates, float))


def _attitudes():
    """(roll, pitch, yaw): fixed hard cases and seeded random ones over the whole range."""
    deg = math.radians
    fixed = [(0.0, 0.0, 0.0), (deg(179.0), 0.0, 0.0), (0.0, deg(89.9), 0.0), (0.0, deg(-89.9), 0.0),
             (deg(170.0), deg(89.0), deg(-170.0)), (deg(-120.0), deg(-88.9), deg(45.0)),
             (deg(90.0), deg(45.0), deg(179.9)), (deg(-60.0), deg(30.0), deg(-135.0))]
    rng = np.random.default_rng(20240903)
    rand = [(rng.uniform(-math.pi, math.pi), rng.uniform(-deg(89.5), deg(89.5)), rng.uniform(-math.pi, math.pi))
            for _ in range(24)]
    return fixed + rand


ATTITUDES = _attitudes()
RATES = np.random.default_rng(7).uniform(-3.0, 3.0, size=(len(ATTITUDES), 3))


# --- Euler angles <-> body rates -----------------------------------------------------------------

@pytest.mark.parametrize("k", range(len(ATTITUDES)))
def test_euler_rates_to_body_matches_the_rotations_angular_velocity(k):
    (roll, pitch, yaw), rates = ATTITUDES[k], RATES[k]
    got = euler_rates_to_body(roll, pitch, *rates)
    assert np.allclose(got, body_rate_oracle((roll, pitch, yaw), rates), rtol=0, atol=1e-7)


@pytest.mark.parametrize("k", range(len(ATTITUDES)))
def test_body_rates_to_euler_matches_the_inverted_oracle(k):
    (roll, pitch, yaw), omega = ATTITUDES[k], RATES[k]
    want = euler_rate_oracle((roll, pitch, yaw), omega)
    got = body_rates_to_euler(roll, pitch, *omega)
    # near gimbal lock the Euler rates grow like 1 / cos(pitch): compare relative to their size
    assert np.allclose(got, want, rtol=0, atol=1e-7 * max(1.0, np.abs(want).max()))


# --- quaternions ---------------------------------------------------------------------------------

@pytest.mark.parametrize("k", range(len(ATTITUDES)))
def test_euler_to_quaternion_matches_scipy(k):
    q = np.array(euler_to_quaternion(*ATTITUDES[k]))
    want = zyx(*ATTITUDES[k]).as_quat(scalar_first=True)
    assert min(np.abs(q - want).max(), np.abs(q + want).max()) < 1e-12  # q and -q are one rotation


@pytest.mark.parametrize("k", range(len(ATTITUDES)))
def test_quaternion_to_euler_matches_scipy(k):
    q = zyx(*ATTITUDES[k]).as_quat(scalar_first=True)
    got = quaternion_to_euler(*q)
    # the rotation must be the same; away from gimbal lock so must each angle
    assert (zyx(*got).inv() * zyx(*ATTITUDES[k])).magnitude() < 1e-6
    if abs(ATTITUDES[k][1]) < math.radians(85.0):
        assert np.abs(angle_diff(got, ATTITUDES[k])).max() < 1e-9


@pytest.mark.parametrize("wire", [np.float64, np.float32])
def test_quaternion_to_euler_of_random_rotations_and_at_gimbal_lock(wire):
    """HIL_STATE_QUATERNION carries float32 (so not quite unit) quaternions; the angles must give
    back the rotation the quaternion holds, to its own precision (float32: about 1e-7 rad), also
    at and next to gimbal lock, where roll and yaw are ill-conditioned one by one. In double
    precision the bound is 1e-8: within 2e-9 rad of the lock roll is set to 0, which moves the
    rotation by at most 2e-9 |roll|."""
    rots = list(Rotation.random(200, rng=np.random.default_rng(11)))
    for sign in (1.0, -1.0):
        for gap in (1e-3, 1e-5, 1e-7, 1e-8, 1e-9, 1e-10, 0.0):  # rad from the lock
            rots += [zyx(0.3, sign * (math.pi / 2 - gap), -1.1), zyx(2.5, sign * (math.pi / 2 - gap), 3.0)]
    tolerance = 1e-8 if wire is np.float64 else 1e-6
    for rot in rots:
        q = rot.as_quat(scalar_first=True).astype(wire).astype(float)
        got = quaternion_to_euler(*q)
        assert abs(got[1]) <= math.pi / 2
        assert (zyx(*got).inv() * Rotation.from_quat(q, scalar_first=True)).magnitude() < tolerance, got


# --- paper frame <-> NED/FRD, each direction on its own --------------------------------------------

def _ned_oracle(paper) -> np.ndarray:
    """The 12 MAVLink values (NED position/velocity, ZYX angles, FRD body rates) of a paper state."""
    p = np.asarray(paper, float)
    rot_ned = RX * zyx(*p[6:9]) * RX.inv()
    omega_flu = body_rate_oracle(p[6:9], p[9:12])
    return np.concatenate([RX.apply(p[0:3]), RX.apply(p[3:6]), euler_of(rot_ned), RX.apply(omega_flu)])


def _paper_oracle(ned) -> np.ndarray:
    """The paper-frame 12-state (Euler-angle rates) of MAVLink values."""
    n = np.asarray(ned, float)
    angles = euler_of(RX.inv() * zyx(*n[6:9]) * RX)
    omega_flu = RX.inv().apply(n[9:12])
    return np.concatenate([RX.inv().apply(n[0:3]), RX.inv().apply(n[3:6]), angles,
                           euler_rate_oracle(angles, omega_flu)])


def _assert_states_close(got, want, rate_tol):
    got, want = np.asarray(got), np.asarray(want)
    assert np.allclose(got[0:6], want[0:6], rtol=0, atol=1e-12), (got[0:6], want[0:6])
    angles = angle_diff(got[6:9], want[6:9])
    assert np.abs(angles).max() < 1e-9, (got[6:9], want[6:9])
    assert np.allclose(got[9:12], want[9:12], rtol=0, atol=rate_tol), (got[9:12], want[9:12])


def _state(seed: int, k: int) -> list:
    """A 12-state with attitude ATTITUDES[k], rates RATES[k] and seeded position and velocity."""
    rng = np.random.default_rng(seed)
    return [*rng.uniform(-50, 50, 3), *rng.uniform(-5, 5, 3), *ATTITUDES[k], *RATES[k]]


@pytest.mark.parametrize("k", range(len(ATTITUDES)))
def test_paper_to_ned_matches_the_oracle(k):
    """The vehicle's direction."""
    paper, out = _state(100 + k, k), [0.0] * 12
    paper_to_ned(paper, out)
    _assert_states_close(out, _ned_oracle(paper), 1e-7)


@pytest.mark.parametrize("k", range(len(ATTITUDES)))
def test_ned_to_paper_matches_the_oracle(k):
    """The controller's direction, from MAVLink values made by the oracle (not by paper_to_ned)."""
    ned, out = _state(200 + k, k), [0.0] * 12
    ned_to_paper(ned, out)
    want = _paper_oracle(ned)
    _assert_states_close(out, want, 1e-7 * max(1.0, np.abs(want[9:12]).max()))


# --- the MAVLink command and fault parameters (control group 0, SIM_*) ------------------------------

LIMITS = (16.0, 0.3, 0.4, 0.05)


@pytest.mark.parametrize("torque", [(0.1, 0.0, 0.0), (0.0, 0.1, 0.0), (0.0, 0.0, 0.02), (-0.2, 0.35, -0.04)])
def test_normalise_command_rotates_the_torque_into_frd(torque):
    out = [0.0] * 4
    conv.normalise_command(9.0, *torque, LIMITS, out)
    frd = RX.apply(torque)
    assert np.allclose(out[0:3], frd / np.array(LIMITS[1:]), rtol=0, atol=1e-12)
    assert out[3] == 9.0 / 16.0  # thrust magnitude along the body's up axis, the same number


@pytest.mark.parametrize("controls", [(0.5, 0.0, 0.0, 0.6), (0.0, -0.5, 0.0, 0.6), (0.2, 0.3, -0.9, 1.0)])
def test_denormalise_controls_rotates_the_frd_torque_back(controls):
    u = conv.denormalise_controls(controls, LIMITS)
    frd = np.array(controls[0:3]) * np.array(LIMITS[1:])
    assert np.allclose(u[1:], RX.inv().apply(frd), rtol=0, atol=1e-12)
    assert u[0] == controls[3] * 16.0


@pytest.mark.parametrize("axis", range(3))
def test_translational_disturbance_parameters_rotate_from_ned(axis):
    name = conv.AXIS_NAMES[axis]
    values = conv.default_values()
    values[f"SIM_D_{name}"] = 0.7
    (spec,) = conv.group_fault_specs(f"D_{name}", values)
    assert parse_waveform(spec["value"])(0.0) == pytest.approx(RX.inv().apply(0.7 * np.eye(3)[axis])[axis])


@pytest.mark.parametrize("index", range(9))
def test_sensor_bias_parameters_convert_like_the_oracle(index):
    """A NED bias b on signal i is the paper-frame bias that moves the oracle's reading by b."""
    values = conv.default_values()
    name = conv.SENSOR_NAMES[index]
    values[f"SIM_S_{name}_BIAS"] = 0.01
    (spec,) = conv.group_fault_specs(f"S_{name}", values)
    base = np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3, 0.4, -0.3, 1.2, 0.0, 0.0, 0.0])
    biased = base.copy()
    biased[index] += spec["value"]
    change = _ned_oracle(biased) - _ned_oracle(base)
    change[6:9] = angle_diff(_ned_oracle(biased)[6:9], _ned_oracle(base)[6:9])
    assert change[index] == pytest.approx(0.01, rel=1e-6)


# --- the rotor layout (torques of the mixer) --------------------------------------------------------

@pytest.mark.parametrize("name", ["paper", "paper-motors", "rotorpy-px4", "rotorpy-crazyflie", "jmavsim"])
def test_mixer_torques_are_the_cross_products_of_the_rotor_forces(name):
    af = load_airframe(name)
    thrusts = (1.0, 2.0, 3.0, 4.5)
    u = motors_to_channels(af, *thrusts)
    torque = sum(np.cross([r.x, r.y, 0.0], [0.0, 0.0, t]) for r, t in zip(af.rotors, thrusts))
    torque[2] += sum(af.yaw_ratio * r.spin * t for r, t in zip(af.rotors, thrusts))
    assert u[0] == pytest.approx(sum(thrusts))
    assert np.allclose(u[1:], torque, rtol=0, atol=1e-12)


# --- the PX4 simulator API: HIL_STATE_QUATERNION / HIL_SENSOR, lat/lon, FLU rates, altitude --------

ORIGIN_LAT, ORIGIN_LON, ORIGIN_ALT = px4_server.ORIGIN


def _destination(north: float, east: float) -> tuple[float, float]:
    """Oracle lat/lon (deg) of the point ``north``, ``east`` (m) from the origin: the great-circle
    destination on a sphere of radius EARTH_RADIUS (closed form)."""
    lat1, lon1 = math.radians(ORIGIN_LAT), math.radians(ORIGIN_LON)
    delta = math.hypot(north, east) / EARTH_RADIUS
    bearing = math.atan2(east, north)
    lat2 = math.asin(math.sin(lat1) * math.cos(delta) + math.cos(lat1) * math.sin(delta) * math.cos(bearing))
    lon2 = lon1 + math.atan2(math.sin(bearing) * math.sin(delta) * math.cos(lat1),
                             math.cos(delta) - math.sin(lat1) * math.sin(lat2))
    return math.degrees(lat2), math.degrees(lon2)


def _position_tolerance(north: float, east: float) -> float:
    """m: the local frame is equirectangular about the origin, the oracle a sphere; they differ by
    second-order terms, at most d^2 / R (1 + tan(lat0)) for a distance d, plus the 1e-7 deg
    quantisation of lat/lon (1.1 cm)."""
    d = math.hypot(north, east)
    return d * d / EARTH_RADIUS * (1.0 + math.tan(math.radians(ORIGIN_LAT))) + 0.012


PX4_CASES = [((120.0, -80.0, -15.0), ATTITUDES[4]), ((-300.0, 400.0, -60.0), ATTITUDES[5]),
             ((5.0, 2.0, -1.0), ATTITUDES[2]), ((0.0, -700.0, 10.0), ATTITUDES[9])]


def _served_messages(airframe, paper_state, thrust):
    """What sim_vehicle's PX4-API server sends for the vehicle in ``paper_state`` holding ``thrust``."""
    server = object.__new__(px4_server.Px4ApiServer)  # no sockets: only the conversion is under test
    server.vehicle = Vehicle(airframe, initial_state=paper_state, ground=None)  # one case lies below z = 0
    server.vehicle.applied[:] = [thrust, 0.0, 0.0, 0.0]
    server.hub = SimpleNamespace(measurement=[0.0] * 12, tlog=None, link=LinkFault())
    server.sensors = SensorModel(SensorSpec.perfect())  # the physical values, without noise or bias
    server.ned = [0.0] * 12
    sent = []
    server._send = sent.append
    server.publish()
    return {m.get_type(): m for m in sent}


@pytest.mark.parametrize("airframe", ["paper", "rotorpy-px4", "jmavsim"])
@pytest.mark.parametrize("case", range(len(PX4_CASES)))
def test_the_px4_api_server_sends_what_the_oracle_says(airframe, case):
    """The vehicle's side of the PX4 link: a paper state -> HIL_STATE_QUATERNION and HIL_SENSOR."""
    af = load_airframe(airframe)
    (north, east, down), attitude = PX4_CASES[case]
    ned = [north, east, down, 1.5, -2.0, 0.5, *attitude, 0.4, -1.1, 2.2]
    paper = _paper_oracle(ned)
    msgs = _served_messages(af, list(paper), thrust=7.0)
    hsq, sensor = msgs["HIL_STATE_QUATERNION"], msgs["HIL_SENSOR"]
    q = np.array(hsq.attitude_quaternion)
    want_q = zyx(*attitude).as_quat(scalar_first=True)
    assert min(np.abs(q - want_q).max(), np.abs(q + want_q).max()) < 1e-6  # float32 on the wire
    lat, lon = _destination(north, east)
    k = math.radians(1.0) * EARTH_RADIUS  # m per degree of latitude
    err_north = (hsq.lat * 1e-7 - lat) * k
    err_east = (hsq.lon * 1e-7 - lon) * k * math.cos(math.radians(ORIGIN_LAT))
    assert math.hypot(err_north, err_east) < _position_tolerance(north, east)
    want_alt = down if af.simulator.altitude == "ned_z" else ORIGIN_ALT - down
    assert hsq.alt == round(want_alt * 1000.0)
    assert (hsq.vx, hsq.vy, hsq.vz) == (150, -200, 50)  # cm/s, NED
    rates = np.array(ned[9:12]) if af.simulator.body_rates == "frd" else RX.inv().apply(ned[9:12])
    assert np.allclose((hsq.rollspeed, hsq.pitchspeed, hsq.yawspeed), rates, rtol=0, atol=1e-5)
    assert np.allclose((sensor.xgyro, sensor.ygyro, sensor.zgyro), ned[9:12], rtol=0, atol=1e-5)  # FRD always
    mag = zyx(*attitude).inv().apply(px4_server.MAG_NED)
    assert np.allclose((sensor.xmag, sensor.ymag, sensor.zmag), mag, rtol=0, atol=1e-6)
    # at zero body velocity and no disturbance the accelerometer reads the thrust along body -z (FRD)
    # whatever the attitude; the velocity's drag adds -K/m v, rotated into the body
    drag = -np.array(af.drag_translational) / af.mass * np.array(ned[3:6])
    accel = np.array([0.0, 0.0, -7.0 / af.mass]) + zyx(*attitude).inv().apply(drag)
    assert np.allclose((sensor.xacc, sensor.yacc, sensor.zacc), accel, rtol=0, atol=1e-5)


@pytest.mark.parametrize("airframe", ["paper", "rotorpy-px4", "jmavsim"])
@pytest.mark.parametrize("case", range(len(PX4_CASES)))
def test_the_px4_link_reads_what_the_oracle_sends(airframe, case):
    """The controller's side of the PX4 link: HIL_STATE_QUATERNION made by the oracle -> NED/FRD."""
    af = load_airframe(airframe)
    link = object.__new__(Px4SimLink)  # no socket: only the conversion is under test
    link.airframe, link.origin = af, None
    out = [0.0] * 12

    def message(north, east, down, attitude, rates_frd):
        lat, lon = _destination(north, east)
        rates = rates_frd if af.simulator.body_rates == "frd" else RX.inv().apply(rates_frd)
        alt = down if af.simulator.altitude == "ned_z" else ORIGIN_ALT - down
        return mavlink.MAVLink_hil_state_quaternion_message(
            0, zyx(*attitude).as_quat(scalar_first=True), *rates, round(lat * 1e7), round(lon * 1e7),
            round(alt * 1000.0), 150, -200, 50, 0, 0, 0, 0, -1000)

    link.state_ned(message(0.0, 0.0, 0.0, ATTITUDES[0], (0.0, 0.0, 0.0)), out)  # the origin sample
    (north, east, down), attitude = PX4_CASES[case]
    rates_frd = np.array([0.4, -1.1, 2.2])
    link.state_ned(message(north, east, down, attitude, rates_frd), out)
    assert math.hypot(out[0] - north, out[1] - east) < _position_tolerance(north, east)
    assert out[2] == pytest.approx(down, abs=1e-3)
    assert out[3:6] == pytest.approx([1.5, -2.0, 0.5])
    assert (zyx(*out[6:9]).inv() * zyx(*attitude)).magnitude() < 1e-6  # float32 quaternion on the wire
    assert np.allclose(out[9:12], rates_frd, rtol=0, atol=1e-6)
