"""Every trajectory's analytic derivatives (quadftc.reference) against finite differences.

Central differences with h = 1e-5 s: truncation error h^2/6 max|f'''| (below 1e-9 for these
trajectories, whose derivatives are bounded by a few units) plus rounding eps |f| / h (about 1e-10
for |f| <= 25 m): the tolerance 1e-7 is three orders above both. Trajectories built from pieces
are checked at their joints separately (no step in position, velocity or acceleration).
"""

import math

import numpy as np
import pytest

from quadftc.reference import TRAJECTORIES, make_trajectory

H = 1e-5
TOL = 1e-7
#: (name, parameters, times with a jump to stay clear of)
CASES = [
    ("paper", {}, ()),
    ("hover", {"x": 1.0, "y": -2.0, "z": 3.0, "psi": 0.7}, ()),
    ("step", {"start": (0.0, 0.0, 1.0, 0.0), "target": (1.0, 2.0, 3.0, 0.5), "at": 2.0}, (2.0,)),
    ("circle", {"radius": 2.0, "omega": 0.9, "z": 1.5, "psi": -0.3}, ()),
    ("figure8", {"size": 1.5, "omega": 0.7, "z": 2.0, "psi": 1.0}, ()),
    ("takeoff-circle", {"z": 1.2, "climb": 2.5, "hover_until": 4.0, "radius": 0.8, "omega": 0.6}, ()),
]
TIMES = np.linspace(0.05, 19.95, 67)
#: (value, derivative) indices of REFERENCE_NAMES: position -> velocity -> acceleration, yaw -> rate -> accel.
PAIRS = [(0, 3), (1, 4), (2, 5), (3, 6), (4, 7), (5, 8), (9, 10), (10, 11)]


def sample(trajectory, t: float) -> np.ndarray:
    out = [math.nan] * 12
    trajectory.sample(t, out)
    return np.array(out)


def test_every_trajectory_is_covered():
    assert {name for name, _, _ in CASES} == set(TRAJECTORIES)


@pytest.mark.parametrize("name,params,jumps", CASES, ids=[c[0] for c in CASES])
def test_derivatives_match_central_differences(name, params, jumps):
    trajectory = make_trajectory(name, **params)
    for t in TIMES:
        if any(abs(t - j) < 2 * H for j in jumps):
            continue
        here = sample(trajectory, t)
        assert np.all(np.isfinite(here)), (name, t, here)
        slope = (sample(trajectory, t + H) - sample(trajectory, t - H)) / (2 * H)
        for value, derivative in PAIRS:
            assert slope[value] == pytest.approx(here[derivative], abs=TOL), (name, t, value)


def test_takeoff_circle_has_no_step_at_its_joints():
    """The quintic climb ends at ``climb``, the circle starts at ``hover_until`` and reaches its
    rate at ``hover_until + climb``: position, velocity and acceleration are continuous there
    (a jump would show as a difference over 2 delta far above delta times the next derivative)."""
    trajectory = make_trajectory("takeoff-circle", z=1.2, climb=2.5, hover_until=4.0, radius=0.8, omega=0.6)
    delta = 1e-7
    for joint in (0.0, 2.5, 4.0, 6.5):
        before, after = sample(trajectory, joint - delta), sample(trajectory, joint + delta)
        assert np.allclose(before, after, rtol=0, atol=1e-5), (joint, after - before)
    start = sample(trajectory, 0.0)
    assert np.allclose(start[0:9], 0.0, atol=1e-15)  # it leaves the origin at rest
    assert np.allclose(sample(trajectory, 10.0)[[2, 5, 8]], [1.2, 0.0, 0.0], atol=1e-12)  # then stays at z
    circle = sample(trajectory, 10.0)
    assert math.hypot(circle[0] + 0.8, circle[1]) == pytest.approx(0.8)  # on the circle through the origin
    assert math.hypot(circle[3], circle[4]) == pytest.approx(0.8 * 0.6)  # at its full speed r w
