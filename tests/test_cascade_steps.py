"""The cascade's steps one by one (quadftc.control.cascade, docs/control.md "One step").

Channel laws are replaced by :class:`FixedDemand` (a constant e'' demand that records its inputs)
and observers by None, so each step can be compared with its closed form: eq. (6) must give the
commanded acceleration in the plant's model (rotation by scipy), the tilt/lift/cos floors must
bound what they document, the fault inversion must undo eq. (3) as the vehicle applies it, and
the command filter must hand its derivatives to the attitude loop as feed-forward.
"""

import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from quadftc.control.cascade import CascadeController, CommandFilter, Safeguards
from quadftc.control.contract import ChannelFaults
from sim_vehicle.faults import ChannelFault, FaultSet
from sim_vehicle.vehicle import Vehicle

DT = 1e-3  #: s, the controller's step in these tests
CONTROL_MD = Path(__file__).resolve().parent.parent / "docs" / "control.md"


class FixedDemand:
    """A channel law demanding a constant error acceleration e''; keeps what it was given."""

    funnel = None

    def __init__(self, demand: float = 0.0):
        self.demand, self.s, self.seen = demand, 0.0, None

    def start(self, t0: float, e0: float) -> None:
        pass

    def accel(self, t: float, e: float, e_dot: float) -> float:
        self.seen = (t, e, e_dot)
        return self.demand


def cascade(airframe, demands=(0.0,) * 6, informed=True, **safeguards) -> CascadeController:
    laws = [FixedDemand(d) for d in demands]
    return CascadeController("test", airframe, laws, [None] * 6, Safeguards(**safeguards), informed)


def measurement(position=(0.0, 0.0, 1.0), velocity=(0.0, 0.0, 0.0), attitude=(0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0)):
    return [*position, *velocity, *attitude, *rates]


def reference(accel=(0.0, 0.0, 0.0), psi=0.0):
    return [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, *accel, psi, 0.0, 0.0]


def run(ctl, y, ref, seconds: float, t0: float = 0.0, **status) -> float:
    """Step ``ctl`` on a fixed measurement for ``seconds``; returns the time of the last step."""
    ctl.reset(t0, y, ref)
    n = int(round(seconds / DT))
    for k in range(1, n + 1):
        ctl.step(t0 + k * DT, y, ref, **status)
    return t0 + n * DT


def body_up(phi, theta, psi) -> np.ndarray:
    """The body z axis in the world (paper frame, ZYX Euler angles), by scipy."""
    return Rotation.from_euler("ZYX", [psi, theta, phi]).apply([0.0, 0.0, 1.0])


def documented_default(field: str) -> str:
    """The default column of ``field`` in docs/control.md's Safeguards table."""
    match = re.search(rf"^\| `{field}` \| ([^|]+) \|", CONTROL_MD.read_text(), re.M)
    assert match, f"{field} is not in the Safeguards table of docs/control.md"
    return match.group(1).strip()


# --- eq. (5)-(6): the virtual control becomes the commanded acceleration ----------------------------

@pytest.mark.parametrize("psi", [0.0, 2.3, -2.9])
def test_eq6_gives_the_commanded_acceleration(paper_airframe, psi):
    """Thrust along the body axis of the attitude (phi_d, theta_d) that eq. (6) asks for, minus
    gravity and drag, must be X_d'' + e'' (the drag is compensated in the virtual control)."""
    af = paper_airframe
    demand, ref_accel, velocity = (1.5, -2.0, 0.8), (0.3, -0.2, 0.1), (0.5, -0.4, 0.2)
    ctl = cascade(af, demands=(*demand, 0.0, 0.0, 0.0))
    ref = reference(ref_accel, psi)
    y = measurement(velocity=velocity, attitude=(0.0, 0.0, psi))
    t = run(ctl, y, ref, 1.0)  # the command filter settles on phi_d, theta_d (error ~ 41 e^-40)
    phi_d, theta_d = ctl.attitude_target[0], ctl.attitude_target[1]
    y[6], y[7] = phi_d, theta_d  # now fly at that attitude: the thrust divides by its cosines
    u1 = ctl.step(t + DT, y, ref)[0]
    accel = u1 / af.mass * body_up(phi_d, theta_d, psi) - [0.0, 0.0, af.gravity]
    accel -= np.array(af.drag_translational) / af.mass * np.array(velocity)
    assert np.allclose(accel, np.add(ref_accel, demand), rtol=0, atol=1e-9)
    assert ctl.virtual == pytest.approx([r + d + k / af.mass * v for r, d, k, v in
                                         zip(ref_accel, demand, af.drag_translational, velocity)])


@pytest.mark.parametrize("axis,sign", [(0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0)])
def test_the_tilt_limit_is_the_documented_35_degrees(paper_airframe, axis, sign):
    """A demand of 100 m/s^2 sideways tilts the target to the documented limit, not beyond."""
    assert documented_default("tilt_max").startswith("35 deg")
    demands = [0.0] * 6
    demands[axis] = sign * 100.0
    ctl = cascade(paper_airframe, demands=demands)
    run(ctl, measurement(), reference(), 1.0)
    target = ctl.attitude_target[1 - axis]  # x is reached by pitching, y by rolling
    assert abs(target) == pytest.approx(math.radians(35.0), abs=1e-9)
    assert math.copysign(1.0, target) == (sign if axis == 0 else -sign)  # +x: pitch nose down; +y (left): negative roll
    assert abs(ctl.attitude_target[axis]) < 1e-12


def test_the_lift_floor_keeps_eq6_defined_when_asked_to_fall(paper_airframe):
    af = paper_airframe
    assert documented_default("lift_floor") == "0.05"
    ctl = cascade(af, demands=(0.1, 0.0, -3.0 * af.gravity, 0.0, 0.0, 0.0))
    run(ctl, measurement(), reference(), 1.0)
    lift = 0.05 * af.gravity
    assert ctl.command[0] == pytest.approx(af.mass * lift)
    assert ctl.attitude_target[1] == pytest.approx(math.atan(0.1 / lift), abs=1e-9)


@pytest.mark.parametrize("roll_deg,divisor", [(60.0, 0.5), (80.0, 0.3), (89.0, 0.3)])
def test_the_cos_floor_bounds_the_thrust_at_large_tilt(paper_airframe, roll_deg, divisor):
    af = paper_airframe
    assert documented_default("cos_floor") == "0.3"
    ctl = cascade(af, demands=(0.0, 0.0, -2.0, 0.0, 0.0, 0.0), saturate=False)
    ctl.reset(0.0, measurement(), reference())
    u1 = ctl.step(DT, measurement(attitude=(math.radians(roll_deg), 0.0, 0.0)), reference())[0]
    assert u1 == pytest.approx(af.mass * (af.gravity - 2.0) / divisor, rel=1e-12)


# --- fault inversion (eq. 3 undone) ---------------------------------------------------------------

TAU = (0.2, 0.5, 0.3, 0.6)
BIAS = (1.0, 0.01, -0.02, 0.005)
DEMANDS = (0.2, -0.3, 0.4, 5.0, -4.0, 3.0)


def _one_step(airframe, informed, tau, bias, **safeguards):
    ctl = cascade(airframe, demands=DEMANDS, informed=informed, **safeguards)
    y = measurement(attitude=(0.1, -0.05, 0.3))
    ctl.reset(0.0, y, reference(psi=0.3))
    faults = None if tau is None else ChannelFaults(list(tau), list(bias))
    return list(ctl.step(DT, y, reference(psi=0.3), faults)), ctl


def test_informed_mode_divides_by_one_minus_tau_after_removing_the_bias(paper_airframe):
    blind, _ = _one_step(paper_airframe, False, TAU, BIAS)  # blind sends U_eff as it is
    informed, ctl = _one_step(paper_airframe, True, TAU, BIAS)
    want = [(u - b) / (1.0 - t) for u, b, t in zip(blind, BIAS, TAU)]
    assert informed == pytest.approx(want, rel=1e-12)
    # ... and the vehicle's eq. (3) (sim_vehicle.faults) turns it back into U_eff
    faults = FaultSet([ChannelFault(ch, tau=t, bias=b) for ch, t, b in zip(("thrust", "roll", "pitch", "yaw"), TAU, BIAS)])
    felt = list(informed)
    faults.apply_channels(0.0, felt)
    assert felt == pytest.approx(blind, rel=1e-12)
    assert ctl.effective == pytest.approx(blind, rel=1e-12)


def test_blind_mode_ignores_the_fault_status(paper_airframe):
    told, _ = _one_step(paper_airframe, False, TAU, BIAS)
    untold, _ = _one_step(paper_airframe, False, None, None)
    assert told == untold


def test_the_effectiveness_floor_bounds_the_inversion(paper_airframe):
    assert documented_default("effectiveness_floor") == "0.1"
    tau = (0.95, 0.99, 1.0, 0.5)
    blind, _ = _one_step(paper_airframe, False, tau, BIAS, saturate=False)
    informed, _ = _one_step(paper_airframe, True, tau, BIAS, saturate=False)
    divisors = (0.1, 0.1, 0.1, 0.5)
    assert informed == pytest.approx([(u - b) / d for u, b, d in zip(blind, BIAS, divisors)], rel=1e-12)


def test_saturation_recomputes_what_the_vehicle_feels(paper_airframe):
    af = paper_airframe
    tau, bias = (0.9, 0.0, 0.0, 0.0), (0.0,) * 4
    cmd, ctl = _one_step(af, True, tau, bias)
    assert cmd[0] == af.thrust_max  # U_eff / 0.1 is far beyond 16 N
    assert ctl.effective[0] == pytest.approx(af.thrust_max * 0.1)


# --- the command filter and its feed-forward ---------------------------------------------------------

def test_command_filter_step_response_is_the_critically_damped_one():
    """x = r (1 - (1 + w t) e^-wt), x' = r w^2 t e^-wt, x'' = r w^2 (1 - w t) e^-wt. Semi-implicit
    Euler is first order: its error in each stays below w dt (0.04 here) times that signal's peak
    (r, r w/e, r w^2). x'' of a step is computed from the state before the step."""
    w, r = 40.0, 0.3
    f = CommandFilter(w, 1.0)
    f.reset(0.0)
    worst = np.zeros(3)
    for k in range(1, 501):
        f.update(DT, r)
        t, t_before = k * DT, (k - 1) * DT
        exact = (r * (1 - (1 + w * t) * math.exp(-w * t)), r * w * w * t * math.exp(-w * t),
                 r * w * w * (1 - w * t_before) * math.exp(-w * t_before))
        worst = np.maximum(worst, np.abs(np.subtract((f.x, f.v, f.a), exact)))
    assert np.all(worst < w * DT * np.array([r, r * w / math.e, r * w * w])), worst
    assert f.x == pytest.approx(r, abs=1e-6) and abs(f.v) < 1e-4


def test_the_attitude_loop_gets_the_filters_derivatives_as_feed_forward(paper_airframe):
    """With zero attitude demands and no body rates, U2 = I_x phi_d'' and U3 = I_y theta_d'' of
    the filtered targets, and the laws see e' = p - phi_d'. The filter is semi-implicit Euler,
    so its x', x'' are exactly the backward differences of the targets it outputs."""
    af = paper_airframe
    ctl = cascade(af, demands=(2.0, -3.0, 0.0, 0.0, 0.0, 0.0), saturate=False)
    y, ref = measurement(attitude=(0.0, 0.0, 0.4)), reference(psi=0.4)
    ctl.reset(0.0, y, ref)
    history = [(0.0, 0.0)] * 2  # the filters start at rest at 0
    for k in range(1, 60):
        cmd = ctl.step(k * DT, y, ref)
        history.append((ctl.attitude_target[0], ctl.attitude_target[1]))
        (p2, t2), (p1, t1), (p0, t0) = history[-3], history[-2], history[-1]
        assert cmd[1] == pytest.approx(af.inertia[0] * (p0 - 2 * p1 + p2) / DT ** 2, rel=1e-6, abs=1e-9)
        assert cmd[2] == pytest.approx(af.inertia[1] * (t0 - 2 * t1 + t2) / DT ** 2, rel=1e-6, abs=1e-9)
        assert ctl.laws[3].seen[2] == pytest.approx(-(p0 - p1) / DT, rel=1e-6, abs=1e-12)
        assert ctl.laws[4].seen[2] == pytest.approx(-(t0 - t1) / DT, rel=1e-6, abs=1e-12)
    assert abs(history[-1][0]) > 0.03 and abs(history[-1][1]) > 0.03  # the targets did move


def test_with_feed_forward_alone_the_vehicle_follows_the_filtered_attitude(paper_airframe):
    """No attitude feedback at all (zero demands): the torques I (Theta_d'' - f) must make the
    rigid body of sim_vehicle follow the filtered targets. The plant holds each torque over a
    step (exact double integration) while the filter moves x by dt^2 x'' per step, not dt^2/2,
    so they part by at most dt/2 times the total variation of x' (twice its peak): dt max|x'|."""
    af = paper_airframe
    ctl = cascade(af, demands=(3.0, -2.0, 0.0, 0.0, 0.0, 0.0))
    vehicle = Vehicle(af, dt=DT, initial_state=[0.0, 0.0, 1.0] + [0.0] * 9)
    ref = reference()
    y = [0.0] * 12
    vehicle.measure(y)
    ctl.reset(0.0, y, ref)
    peak_rate = worst = 0.0
    for k in range(1, 1001):
        vehicle.measure(y)
        cmd = ctl.step(k * DT, y, ref)
        vehicle.set_command(*cmd)
        vehicle.step()
        peak_rate = max(peak_rate, abs(ctl.filters[0].v), abs(ctl.filters[1].v))
        worst = max(worst, abs(vehicle.state[6] - ctl.attitude_target[0]), abs(vehicle.state[7] - ctl.attitude_target[1]))
    assert abs(ctl.attitude_target[0]) > math.radians(8) and abs(ctl.attitude_target[1]) > math.radians(10)
    assert worst <= DT * peak_rate + 1e-6


def test_filter_settings_are_the_documented_ones():
    assert documented_default("filter_omega") == "40 rad/s" and Safeguards().filter_omega == 40.0
    assert documented_default("filter_zeta") == "1.0" and Safeguards().filter_zeta == 1.0
