"""The frame boundary: Euler angles wrapped to [-pi, pi] on the way out to MAVLink."""

import math
import random

import pytest

from quadftc.common.frames import euler_to_quaternion, ned_to_paper, paper_to_ned, wrap_pi


def test_wrap_pi_keeps_angles_in_range_bit_for_bit_and_wraps_the_others():
    rng = random.Random(3)
    for _ in range(1000):
        a = rng.uniform(-math.pi, math.pi)
        assert wrap_pi(a) == a
    assert wrap_pi(math.pi) == math.pi and wrap_pi(-math.pi) == -math.pi
    assert wrap_pi(-547.0) == pytest.approx(-547.0 + 87 * 2 * math.pi)
    assert wrap_pi(3.5) == pytest.approx(3.5 - 2 * math.pi)
    for a in (7.0, -100.0, 1e6):
        w = wrap_pi(a)
        assert -math.pi <= w <= math.pi and math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
    assert math.isnan(wrap_pi(math.nan))


def test_paper_to_ned_wraps_the_angles_and_the_rest_round_trips():
    state = [1.0, 2.0, 3.0, 0.1, 0.2, 0.3, -547.0, 0.2, 4.0, 0.5, -0.4, 0.3]
    ned, back = [0.0] * 12, [0.0] * 12
    paper_to_ned(state, ned)
    assert all(-math.pi <= a <= math.pi for a in ned[6:9])
    assert ned[8] == pytest.approx(-4.0 + 2 * math.pi)  # yaw changes sign, then wraps
    ned_to_paper(ned, back)
    assert back[:6] == pytest.approx(state[:6]) and back[9:] == pytest.approx(state[9:])
    for i in (6, 7, 8):  # the same angle, modulo a turn
        assert math.remainder(back[i] - state[i], 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    # the quaternion of wrapped angles is the same rotation (up to sign)
    q_wrapped, q_raw = euler_to_quaternion(*ned[6:9]), euler_to_quaternion(state[6], -state[7], -state[8])
    assert abs(sum(a * b for a, b in zip(q_wrapped, q_raw))) == pytest.approx(1.0)
