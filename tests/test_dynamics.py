"""Analytic checks of the rigid-body model of eq. (1) and of the vehicle's input pipeline."""

import dataclasses
import math

import pytest

from quadftc.common.airframe import channels_to_motors, motors_to_channels
from quadftc.common.model import RigidBody
from sim_vehicle.faults import ChannelFault, FaultSet, MotorFault
from sim_vehicle.vehicle import Vehicle

ZERO_D = (0.0,) * 6


def test_hover_equilibrium_holds_exactly(paper_airframe):
    af = paper_airframe
    v = Vehicle(af, initial_state=[1.0, -2.0, 3.0] + [0.0] * 9)
    v.set_command(af.hover_thrust, 0.0, 0.0, 0.0)
    for _ in range(2000):
        v.step()
    assert v.state == [1.0, -2.0, 3.0] + [0.0] * 9


def test_free_fall_matches_g_with_linear_drag(paper_airframe):
    af = paper_airframe
    v = Vehicle(af, initial_state=[0.0, 0.0, 100.0] + [0.0] * 9)
    v.set_command(0.0, 0.0, 0.0, 0.0)
    for _ in range(2000):
        v.step()
    t, k = v.t, af.drag_translational[2] / af.mass
    vz = -af.gravity / k * (1.0 - math.exp(-k * t))
    z = 100.0 - af.gravity / k * (t - (1.0 - math.exp(-k * t)) / k)
    assert v.state[5] == pytest.approx(vz, abs=1e-9)
    assert v.state[2] == pytest.approx(z, abs=1e-9)
    assert v.state[5] == pytest.approx(-af.gravity * t, rel=2e-2)  # drag is small: nearly g


def test_terminal_velocity_from_drag(paper_airframe):
    af = dataclasses.replace(paper_airframe, drag_translational=(0.6, 0.6, 0.6))
    v = Vehicle(af, dt=0.005, initial_state=[0.0, 0.0, 0.0] + [0.0] * 9, ground=None)  # free space
    v.set_command(0.0, 0.0, 0.0, 0.0)
    for _ in range(int(40 / 0.005)):
        v.step()
    assert v.state[5] == pytest.approx(-af.mass * af.gravity / 0.6, rel=1e-6)


@pytest.mark.parametrize("channel,index", [(1, 9), (2, 10), (3, 11)])
def test_pure_torque_gives_expected_angular_acceleration(paper_airframe, channel, index):
    body = RigidBody(paper_airframe)
    u = [paper_airframe.hover_thrust, 0.0, 0.0, 0.0]
    u[channel] = 0.02
    deriv = body.derivative([0.0] * 12, *u, 0.0, ZERO_D)
    inertia = paper_airframe.inertia[channel - 1]
    assert deriv[index] == pytest.approx(0.02 / inertia, rel=1e-12)
    others = [deriv[i] for i in (9, 10, 11) if i != index]
    assert others == [0.0, 0.0]


def test_gyroscopic_and_coupling_terms(paper_airframe):
    af = paper_airframe
    ix, iy, iz = af.inertia
    body = RigidBody(af)
    s = [0.0] * 9 + [0.3, -0.2, 0.5]
    d = body.derivative(s, 0.0, 0.0, 0.0, 0.0, 100.0, ZERO_D)
    rot = af.drag_rotational
    assert d[9] == pytest.approx(-0.2 * 0.5 * (iy - iz) / ix - af.rotor_inertia / ix * (-0.2) * 100.0
                                 - af.arm_length * rot[0] / ix * 0.3)
    assert d[10] == pytest.approx(0.3 * 0.5 * (iz - ix) / iy + af.rotor_inertia / iy * 0.3 * 100.0
                                  - af.arm_length * rot[1] / iy * (-0.2))
    assert d[11] == pytest.approx(0.3 * -0.2 * (ix - iy) / iz - af.arm_length * rot[2] / iz * 0.5)


def test_mixer_round_trip(paper_airframe):
    u = (12.0, 0.3, -0.2, 0.05)
    assert motors_to_channels(paper_airframe, *channels_to_motors(paper_airframe, *u)) == pytest.approx(u)
    t = channels_to_motors(paper_airframe, 12.0, 0.0, 0.0, 0.0)
    assert t == pytest.approx((3.0, 3.0, 3.0, 3.0))


def test_channel_limits_saturate(paper_airframe):
    v = Vehicle(paper_airframe)
    v.set_command(100.0, -40.0, 2.0, 9.0)
    v.step()
    assert v.applied == pytest.approx([16.0, -15.0, 2.0, 5.0])
    assert v.saturated == [True, True, False, True]


def test_nan_command_is_refused_and_the_last_one_held(paper_airframe):
    v = Vehicle(paper_airframe)
    assert v.set_command(11.0, 0.0, 0.0, 0.0)
    assert not v.set_command(math.nan, 0.0, 0.0, 0.0)
    assert v.command == [11.0, 0.0, 0.0, 0.0]


def test_channel_fault_scales_thrust_as_eq3(paper_airframe):
    af = paper_airframe
    faults = FaultSet([ChannelFault("thrust", tau=0.25, bias=1.0)])
    v = Vehicle(af, faults, initial_state=[0.0, 0.0, 10.0] + [0.0] * 9)  # in the air: 8.5 N is below the weight
    v.set_command(10.0, 0.0, 0.0, 0.0)
    v.step()
    assert v.applied[0] == pytest.approx(10.0 * 0.75 + 1.0)
    expected_az = v.applied[0] / af.mass - af.gravity
    k = af.drag_translational[2] / af.mass
    assert v.state[5] == pytest.approx(expected_az / k * (1.0 - math.exp(-k * v.dt)), rel=1e-9)


def test_motor_off_removes_its_thrust_and_torque(paper_airframe):
    af = paper_airframe
    v = Vehicle(af, FaultSet([MotorFault(4, "off")]))
    v.set_command(12.0, 0.0, 0.0, 0.0)
    v.step()
    assert v.motor_thrust == pytest.approx([3.0, 3.0, 3.0, 0.0])
    assert v.applied[0] == pytest.approx(9.0)
    assert v.applied[1] == pytest.approx(-3.0 * af.arm_length)  # motor 4 is on +y: roll lost


def test_motor_limits_follow_the_mixer():
    from quadftc.common.airframe import load_airframe
    af = load_airframe("paper-motors")
    assert af.thrust_max == pytest.approx(16.0)
    assert af.torque_max[0] == pytest.approx(0.154 * 4.0)
    v = Vehicle(af)
    v.set_command(16.0, 0.6, 0.0, 0.0)  # within channel limits but beyond what motors 2/4 can give
    v.step()
    assert max(v.motor_thrust) == pytest.approx(4.0)
    assert v.applied[0] < 16.0
