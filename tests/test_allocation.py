"""Rotor-level allocation (quadftc.control.allocation) at the corners of the rotor limits.

Each corner is checked against what the priorities (roll/pitch, then thrust, then yaw) imply in
closed form for the "+" frame of `paper-motors` (4 N per rotor, L = 0.154 m, C_d/C_t = 0.0239 m),
and random demands against an independent oracle: three linear programs (scipy's linprog) that
solve the same lexicographic problem stage by stage.
"""

import math
import random

import pytest
from scipy.optimize import linprog

from quadftc.common.airframe import channels_to_motors, load_airframe, motors_to_channels
from quadftc.control.allocation import AllocationError, RotorAllocator
from quadftc.control.cascade import CascadeController, Safeguards
from quadftc.control.contract import ChannelFaults
from quadftc.control.registry import build_controller
from quadftc.flight import fly
from quadftc.scenario import load_scenario
from sim_vehicle.vehicle import Vehicle
from test_cascade_steps import FixedDemand, documented_default

TOP = 4.0  #: N, paper-motors' rotor limit
TOL = 1e-9


@pytest.fixture(scope="module")
def motors():
    return load_airframe("paper-motors")


def allocate(allocator, demand):
    achieved, thrusts = list(demand), [math.nan] * 4
    allocator.allocate(achieved, thrusts)
    return achieved, thrusts


def assert_within_limits_and_consistent(af, allocator, achieved, thrusts):
    for t, top in zip(thrusts, allocator.rotor_max):
        assert -TOL <= t <= top + TOL
    assert list(motors_to_channels(af, *thrusts)) == pytest.approx(achieved, abs=TOL)


def test_all_rotors_at_zero(motors):
    a = RotorAllocator(motors)
    achieved, thrusts = allocate(a, [0.0, 0.0, 0.0, 0.0])
    assert thrusts == [0.0] * 4 and achieved == [0.0] * 4
    # asking for less than nothing gives nothing, not negative thrust
    achieved, thrusts = allocate(a, [-5.0, 0.0, 0.0, 0.0])
    assert thrusts == [0.0] * 4 and achieved == pytest.approx([0.0] * 4, abs=TOL)


def test_all_rotors_at_max(motors):
    a = RotorAllocator(motors)
    achieved, thrusts = allocate(a, [16.0, 0.0, 0.0, 0.0])
    assert thrusts == pytest.approx([TOP] * 4, abs=TOL) and achieved == pytest.approx([16.0, 0, 0, 0], abs=TOL)
    achieved, thrusts = allocate(a, [25.0, 0.0, 0.0, 0.3])  # beyond: all rotors at max, yaw given up
    assert thrusts == pytest.approx([TOP] * 4, abs=TOL) and achieved == pytest.approx([16.0, 0, 0, 0], abs=TOL)


def test_one_rotor_saturating_high_keeps_thrust_and_roll(motors):
    """Hover thrust with 0.4 N m roll would put rotor 4 at 2.94 + 1.30 N > 4 N after the plain
    mixer; the allocator keeps both by letting the yaw torque go."""
    a = RotorAllocator(motors)
    hover = motors.hover_thrust
    assert max(channels_to_motors(motors, hover, 0.4, 0.0, 0.0)) > TOP
    achieved, thrusts = allocate(a, [hover, 0.4, 0.0, 0.0])
    assert achieved[:3] == pytest.approx([hover, 0.4, 0.0], abs=TOL)
    assert thrusts[3] == pytest.approx(TOP, abs=TOL)
    assert achieved[3] < -0.01  # the yaw torque given up to keep them
    assert_within_limits_and_consistent(motors, a, achieved, thrusts)


def test_one_rotor_saturating_low_raises_thrust_to_keep_roll(motors):
    """1 N of thrust with 0.3 N m of roll needs rotor 2 at 0.25 - 0.97 N < 0 after the plain
    mixer, and T4 - T2 = 1.95 N > 1 N. Roll comes first: thrust rises to what that roll needs on
    the rotor pair 2-4 alone."""
    a = RotorAllocator(motors)
    assert min(channels_to_motors(motors, 1.0, 0.3, 0.0, 0.0)) < 0.0
    achieved, thrusts = allocate(a, [1.0, 0.3, 0.0, 0.0])
    d = 0.3 / motors.arm_length  # T4 - T2, N
    assert achieved[1:3] == pytest.approx([0.3, 0.0], abs=TOL)
    assert thrusts[1] == pytest.approx(0.0, abs=TOL) and thrusts[3] == pytest.approx(d, abs=TOL)
    assert achieved[0] == pytest.approx(d, abs=TOL)  # rotors 1 and 3 at 0, yaw given up for it
    assert_within_limits_and_consistent(motors, a, achieved, thrusts)


def test_torque_beyond_what_hover_thrust_allows(motors):
    """Full roll and pitch together (0.616 N m each) need every rotor pair at exactly 4 N in sum:
    roll/pitch come first, so thrust drops to 8 N. Roll alone at its limit keeps hover thrust."""
    a = RotorAllocator(motors)
    lim = TOP * motors.arm_length
    achieved, thrusts = allocate(a, [motors.hover_thrust, 1.0, -2.0, 0.0])
    assert achieved[1:3] == pytest.approx([lim, -lim], abs=TOL)
    assert achieved[0] == pytest.approx(2 * TOP, abs=TOL)
    achieved, thrusts = allocate(a, [motors.hover_thrust, 1.0, 0.0, 0.0])
    assert achieved[:3] == pytest.approx([motors.hover_thrust, lim, 0.0], abs=TOL)
    assert_within_limits_and_consistent(motors, a, achieved, thrusts)


def test_yaw_is_given_up_first_and_thrust_kept(motors):
    """At hover thrust the most yaw is with rotors 2 and 4 at 4 N: (C_d/C_t)(8 - (m g - 8)) N m."""
    a = RotorAllocator(motors)
    hover, k = motors.hover_thrust, motors.yaw_ratio
    achieved, thrusts = allocate(a, [hover, 0.0, 0.0, 0.19])
    assert achieved[:3] == pytest.approx([hover, 0.0, 0.0], abs=TOL)
    assert achieved[3] == pytest.approx(k * (2 * TOP - (hover - 2 * TOP)), abs=TOL)
    assert thrusts[1] == pytest.approx(TOP, abs=TOL) and thrusts[3] == pytest.approx(TOP, abs=TOL)
    achieved, _ = allocate(a, [16.0, 0.0, 0.0, -0.05])  # full thrust leaves no yaw at all
    assert achieved == pytest.approx([16.0, 0.0, 0.0, 0.0], abs=TOL)


def test_the_channel_clip_loses_the_thrust_that_allocation_keeps(motors):
    """What the vehicle's per-rotor clip does with the channel-clipped command (the behaviour
    without allocation): a yaw demand at its channel limit takes thrust below hover."""
    hover = motors.hover_thrust
    u = motors.clip_channels(hover, 0.0, 0.0, 0.19)
    clipped = [min(max(t, 0.0), TOP) for t in channels_to_motors(motors, *u)]
    assert sum(clipped) < hover - 1.5
    achieved, _ = allocate(RotorAllocator(motors), [hover, 0.0, 0.0, 0.19])
    assert achieved[0] == pytest.approx(hover, abs=TOL)


def feasible_demand(af, rng, top):
    thrusts = [rng.uniform(0.0, t) for t in top]
    return list(motors_to_channels(af, *thrusts)), thrusts


@pytest.mark.parametrize("name", ["paper-motors", "rotorpy-px4", "jmavsim"])
def test_feasible_demands_map_back_exactly(name):
    af = load_airframe(name)
    a = RotorAllocator(af)
    rng = random.Random(7)
    for _ in range(500):
        demand, thrusts = feasible_demand(af, rng, a.rotor_max)
        achieved, got = allocate(a, demand)
        assert got == pytest.approx(thrusts, abs=1e-9)
        assert achieved == pytest.approx(demand, abs=1e-9)


def lexicographic_oracle(af, top, demand):
    """The same priorities solved by linear programs over the rotor thrusts T (box [0, top]):
    (1) the roll/pitch pair closest to the demand, first scaled along it, then each axis;
    (2) the thrust closest to the demand with (1) fixed; (3) the yaw closest with (1), (2) fixed."""
    mix = [list(row) for row in af.mixer]
    bounds = [(0.0, t) for t in top]

    def extreme(row, sign, eq_rows, eq_vals):
        """The least (sign 1) or greatest (sign -1) row . T with eq_rows . T = eq_vals (to within
        1e-7, the LP's tolerance, as earlier stages round)."""
        a_ub = [r for r in eq_rows] + [[-v for v in r] for r in eq_rows]
        b_ub = [v + 1e-7 for v in eq_vals] + [-v + 1e-7 for v in eq_vals]
        res = linprog([sign * v for v in row], A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
        assert res.status == 0, res.message
        return sign * res.fun

    def clamp_to_range(row, eq_rows, eq_vals, value):
        lo, hi = extreme(row, 1.0, eq_rows, eq_vals), extreme(row, -1.0, eq_rows, eq_vals)
        return min(max(value, lo), hi)

    u1, u2, u3, u4 = demand
    # (1) largest s in [0, 1] with (s u2, s u3) attainable: maximise s over (T, s)
    res = linprog([0, 0, 0, 0, -1.0],
                  A_eq=[mix[1] + [-u2], mix[2] + [-u3]], b_eq=[0.0, 0.0],
                  bounds=bounds + [(0.0, 1.0)], method="highs")
    assert res.status == 0
    s = res.x[4]
    roll = clamp_to_range(mix[1], [mix[2]], [s * u3], u2)
    pitch = clamp_to_range(mix[2], [mix[1]], [roll], u3)
    thrust = clamp_to_range(mix[0], [mix[1], mix[2]], [roll, pitch], u1)
    yaw = clamp_to_range(mix[3], [mix[0], mix[1], mix[2]], [thrust, roll, pitch], u4)
    return [thrust, roll, pitch, yaw]


@pytest.mark.parametrize("name,lost", [("paper-motors", None), ("rotorpy-px4", None), ("paper-motors", 0),
                                       ("rotorpy-px4", 2)])
def test_random_demands_match_the_lexicographic_oracle(name, lost):
    af = load_airframe(name)
    a = RotorAllocator(af)
    if lost is not None:
        a.set_rotor_max(lost, 0.0)
    top, rng = list(a.rotor_max), random.Random(11)
    lim_t = sum(top)
    for _ in range(150):
        demand = [rng.uniform(-0.2, 1.3) * lim_t, rng.gauss(0.0, 0.6), rng.gauss(0.0, 0.6), rng.gauss(0.0, 0.15)]
        achieved, thrusts = allocate(a, demand)
        assert_within_limits_and_consistent(af, a, achieved, thrusts)
        # 1e-5: the oracle holds earlier stages to within the LP tolerance 1e-7 (x 1/L on a torque)
        assert achieved == pytest.approx(lexicographic_oracle(af, top, demand), abs=1e-5), demand


def test_a_lost_rotor_gives_up_yaw_and_keeps_the_others(motors):
    """Rotor 1 (+x) of the "+" frame lost: pitch can only be >= 0 (rotor 3 alone), thrust comes
    from rotors 2 and 4, and the yaw torque is what that leaves."""
    a = RotorAllocator(motors)
    a.set_rotor_max(0, 0.0)
    achieved, thrusts = allocate(a, [7.0, 0.1, 0.05, 0.0])
    assert thrusts[0] == 0.0
    assert achieved[:3] == pytest.approx([7.0, 0.1, 0.05], abs=TOL)
    assert achieved[3] == pytest.approx(motors.yaw_ratio * (thrusts[1] + thrusts[3] - thrusts[2]), abs=TOL)
    achieved, thrusts = allocate(a, [7.0, 0.1, -0.05, 0.0])  # negative pitch is out of reach
    assert achieved[:3] == pytest.approx([7.0, 0.1, 0.0], abs=TOL)  # roll is not taken down with it
    a.set_rotor_max(0, TOP)  # the rotor back: allocation as before
    achieved, _ = allocate(a, [motors.hover_thrust, 0.0, 0.0, 0.02])
    assert achieved == pytest.approx([motors.hover_thrust, 0.0, 0.0, 0.02], abs=TOL)


def test_bad_limits_raise_and_change_nothing(motors):
    a = RotorAllocator(motors)
    for bad in (-1.0, math.nan, math.inf, True, "4", 10**400):
        with pytest.raises(AllocationError):
            a.set_rotor_max(1, bad)
    with pytest.raises(AllocationError):
        a.set_rotor_max(4, 1.0)
    assert a.rotor_max == [TOP] * 4
    with pytest.raises(AllocationError, match="motor_thrust_max"):
        RotorAllocator(load_airframe("paper"))
    with pytest.raises(AllocationError):
        RotorAllocator(motors, rotor_max=[4.0, 4.0, 4.0])


# -- in the cascade ------------------------------------------------------------------------------


def cascade(af, demands, informed=False, **safe):
    laws = [FixedDemand(d) for d in demands]
    return CascadeController("test", af, laws, [None] * 6, Safeguards(**safe), informed)


def test_allocation_is_off_by_default_as_documented():
    assert Safeguards().allocate_rotors is False
    assert documented_default("allocate_rotors") == "False"


def test_cascade_with_allocation_sends_what_the_rotors_can_give(motors):
    """A yaw and a roll demand beyond the rotors at hover: with allocation the command keeps
    thrust and roll and the rotor thrusts it implies are within [0, 4] N; without, the channel
    clip sends a command whose rotor thrusts leave the box (and the vehicle's clip then cuts
    thrust)."""
    y = [0.0, 0.0, 1.0] + [0.0] * 9
    ref = [0.0, 0.0, 1.0] + [0.0] * 9
    demands = (0.0, 0.0, 0.0, 40.0, 0.0, 30.0)  # e'' of phi and psi, rad/s^2
    for allocate_rotors in (False, True):
        ctl = cascade(motors, demands, allocate_rotors=allocate_rotors)
        ctl.reset(0.0, y, ref)
        cmd = ctl.step(0.0, y, ref)
        thrusts = channels_to_motors(motors, *cmd)
        inside = all(-TOL <= t <= TOP + TOL for t in thrusts)
        assert inside is allocate_rotors
        if allocate_rotors:
            assert cmd[0] == pytest.approx(motors.hover_thrust, abs=1e-9)
            assert cmd[1] == pytest.approx(motors.inertia[0] * 40.0, abs=1e-9)
            assert ctl.rotor_thrust == pytest.approx(list(thrusts), abs=1e-9)


def test_cascade_allocates_what_the_vehicle_feels_before_inverting_the_fault(motors):
    """Informed mode: rotor limits act after the channel faults, so the effective command is
    allocated and then divided by 1 - tau; the vehicle's rotors then see the allocated values."""
    y = [0.0, 0.0, 1.0] + [0.0] * 9
    ref = [0.0, 0.0, 1.0] + [0.0] * 9
    ctl = cascade(motors, (0.0, 0.0, 0.0, 30.0, 0.0, 0.0), informed=True, allocate_rotors=True)
    tau, bias = [0.0, 0.5, 0.0, 0.0], [0.0, 0.01, 0.0, 0.0]
    ctl.reset(0.0, y, ref)
    cmd = ctl.step(0.0, y, ref, ChannelFaults(tau, bias))
    felt = [cmd[0], cmd[1] * 0.5 + 0.01, cmd[2], cmd[3]]
    assert felt == pytest.approx(ctl.effective, abs=1e-12)
    assert list(channels_to_motors(motors, *felt)) == pytest.approx(ctl.rotor_thrust, abs=1e-9)


def test_allocation_needs_per_motor_limits(paper_airframe):
    with pytest.raises(AllocationError, match="motor_thrust_max"):
        cascade(paper_airframe, (0.0,) * 6, allocate_rotors=True)


def test_nlesoppftc_climbs_on_paper_motors_sooner_with_allocation():
    """case1-motors, first 8 s, from the ground: with rotor-level allocation the climb from 5 m
    below the reference is done by 8 s (|e_z| < 5 cm, as on the `paper` airframe); with the
    channels clipped on their own the torque demands take the rotors to their clip, and thrust
    with them, so the vehicle leaves the ground later and is still 0.3 m below."""
    scenario = load_scenario("case1-motors")
    on = fly(scenario, "nlesoppftc", "tuned", True, duration=8.0, gains={"safeguards": {"allocate_rotors": True}})
    off = fly(scenario, "nlesoppftc", "tuned", True, duration=8.0)
    assert abs(on.log.column("e_z")[-1]) < 0.05
    assert off.log.column("e_z")[-1] < -0.2
    assert min(on.log.column("z")) >= 0.0 and min(off.log.column("z")) >= 0.0  # neither goes through the ground


# -- rotor loss ------------------------------------------------------------------------------------


def test_a_lost_rotor_makes_the_cascade_give_up_its_torques():
    """Told that rotor 1 is lost, the cascade sends thrust only: rotors 2 and 4 share it, rotor 3
    stops (it could only pitch one way), and the yaw torque is their reaction torque."""
    af = load_airframe("paper-motors-8n")
    y = [0.0, 0.0, 1.0] + [0.0] * 9
    ref = [0.0, 0.0, 1.0] + [0.0] * 9
    ctl = cascade(af, (0.0, 0.0, 0.0, 30.0, -20.0, 10.0), allocate_rotors=True)
    ctl.reset(0.0, y, ref)
    assert ctl.step(0.0, y, ref)[1] != 0.0  # the demands reach the command while all rotors run
    ctl.set_rotor_max(0, 0.0)
    cmd = ctl.step(0.0, y, ref)
    hover = af.hover_thrust
    assert ctl.rotor_thrust == pytest.approx([0.0, hover / 2, 0.0, hover / 2], abs=1e-9)
    assert cmd == pytest.approx([hover, 0.0, 0.0, af.yaw_ratio * hover], abs=1e-9)
    ctl.set_rotor_max(0, 8.0)  # back: the torques are served again
    assert ctl.step(0.0, y, ref)[1] == pytest.approx(af.inertia[0] * 30.0, abs=1e-9)


def test_rotor_limits_need_allocation(motors):
    ctl = cascade(motors, (0.0,) * 6)
    with pytest.raises(ValueError, match="allocate_rotors"):
        ctl.set_rotor_max(0, 0.0)


def fly_hover_losing_rotor_1(give_up_torques: bool, told_after: float, seconds: float, **safeguards) -> tuple:
    """rotor-loss-hover with NLESOPPFTC; the controller learns of the loss ``told_after`` s late.
    Returns (largest |e_z| after the loss (m), largest tilt (rad), last yaw rate (rad/s), largest
    distance to the hover point after the loss (m))."""
    scenario = load_scenario("rotor-loss-hover")
    vehicle = Vehicle(scenario.airframe, scenario.faults(), initial_state=scenario.initial_state)
    gains = {"safeguards": {"allocate_rotors": True, **safeguards}}
    ctl = build_controller("nlesoppftc", scenario.airframe, "tuned", True, gains)
    tell = ctl.set_rotor_max if give_up_torques else ctl.allocator.set_rotor_max
    y, ref = [0.0] * 12, [0.0] * 12
    scenario.trajectory().sample(0.0, ref)
    vehicle.measure(y)
    ctl.reset(0.0, y, ref)
    e_z = tilt = distance = 0.0
    told = False
    while vehicle.t < seconds and tilt < math.radians(85.0):
        if not told and vehicle.t >= 8.0 + told_after:
            tell(0, 0.0)
            told = True
        vehicle.measure(y)
        vehicle.set_command(*ctl.step(vehicle.t, y, ref))
        vehicle.step()
        s = vehicle.state
        if vehicle.t > 8.0:
            e_z, tilt = max(e_z, abs(s[2] - ref[2])), max(tilt, abs(s[6]), abs(s[7]))
            distance = max(distance, math.dist(s[:3], ref[:3]))
    return e_z, tilt, vehicle.state[11], distance


def test_after_a_rotor_loss_the_vehicle_stays_up_spinning_only_with_its_torques_given_up():
    """Rotor 1 off at 8 s, the controller told 20 ms later. Giving up roll/pitch/yaw torque, the
    vehicle holds its altitude and its tilt while it spins up; keeping the attitude law (which
    cancels the gyroscopic coupling with a pitch torque rotor 3 cannot give) it turns over."""
    e_z, tilt, yaw_rate, _ = fly_hover_losing_rotor_1(True, 0.02, 14.0)
    assert e_z < 0.1 and tilt < 0.3 and yaw_rate > 50.0
    _, tilt, _, _ = fly_hover_losing_rotor_1(False, 0.02, 14.0)
    assert tilt >= math.radians(85.0)


@pytest.mark.slow
@pytest.mark.parametrize("told_after", [0.02, 0.1])
def test_after_a_rotor_loss_modulating_the_thrust_with_the_spin_holds_the_position(told_after):
    """The goal of issue 13.5: airborne and within 1 m of the reference for the 12 s after the
    loss, told late. The frozen tilt's thrust turns with the spin; modulated with it, its average
    steers (CascadeController._spin_vectoring). Without the modulation the vehicle drifts off."""
    e_z, _, _, distance = fly_hover_losing_rotor_1(True, told_after, 20.0)
    assert distance < 1.0 and e_z < 0.2
    _, _, _, drift = fly_hover_losing_rotor_1(True, told_after, 20.0, spin_kp=0.0, spin_kd=0.0)
    assert drift > 2.0


def test_the_thrust_modulated_with_the_spin_averages_to_the_demand():
    """Over one turn of psi at a fixed tilt, (U1 + dU) h averages to m a (h: the horizontal thrust
    direction per N), a the PD demand, while the thrust's own share averages to zero and dU to 0."""
    af = load_airframe("paper-motors-8n")
    ctl = cascade(af, (0.0,) * 6, allocate_rotors=True)
    ctl.set_rotor_max(0, 0.0)
    y = [0.1, -0.05, 5.0, 0.02, 0.0, 0.0, 0.12, -0.07, 0.0, 0.0, 0.0, 0.0]
    ref = [0.0, 0.0, 5.0] + [0.0] * 9
    safe = ctl.safe
    demand = [safe.spin_kp * (ref[i] - y[i]) + safe.spin_kd * (ref[3 + i] - y[3 + i]) for i in range(2)]
    thrust, turns = af.hover_thrust, 3600
    force, changes = [0.0, 0.0], []
    for k in range(turns):
        y[8] = 2.0 * math.pi * k / turns
        change = ctl._spin_vectoring(y, ref, thrust)
        changes.append(change)
        cph, sph, sth, cps, sps = math.cos(y[6]), math.sin(y[6]), math.sin(y[7]), math.cos(y[8]), math.sin(y[8])
        h = (cph * sth * cps + sph * sps, cph * sth * sps - sph * cps)
        for i in range(2):
            force[i] += (thrust + change) * h[i] / turns
    assert [f / af.mass for f in force] == pytest.approx(demand, rel=1e-6)
    assert sum(changes) / turns == pytest.approx(0.0, abs=1e-9)
    far = [-5.0] + y[1:]  # a demand beyond what the rotors can modulate: held to their room above hover
    room = 2 * 8.0 - thrust  # two rotors of 8 N left
    assert max(abs(ctl._spin_vectoring(far[:8] + [psi] + far[9:], ref, thrust)) for psi in (0.0, 1.0, 2.0, 3.0)) \
        == pytest.approx(room)
