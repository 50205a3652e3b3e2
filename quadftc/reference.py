"""Desired trajectories X_d(t), psi_d(t) with analytic derivatives, in the paper frame (z up).

A trajectory fills a preallocated 12-list with :data:`REFERENCE_NAMES` at time t (s):
position (m), velocity (m/s), acceleration (m/s^2), yaw (rad), yaw rate, yaw acceleration.

The paper's reference (Section 4) was garbled in extraction as
"X d = [ c o s ( t ) s i n ( t ) + 2 5 + t ] T" and "psi = [ c o s ( t ) + s i n ( t ) ]".
We read it as X_d = [cos t, sin t + 2, 5 + t], psi_d = cos t + sin t: with X(0) = 0 this puts
e_y(0) = -2 beyond rho_y0 = 1 and e_psi(0) = -1 at rho_psi0 = 1, the two initial-error traps that
the design notes report, and e_z(0) = -5 inside rho_z0 = 8.
"""

from __future__ import annotations

import math

from quadftc.common.datafiles import is_real

REFERENCE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az", "psi", "psi_dot", "psi_ddot")
#: the largest magnitude of any trajectory parameter (m, rad, s, rad/s): beyond any flight, and small
#: enough that no derivative overflows (r w^2 <= 1e18) over a flight of any duration
MAX_PARAMETER = 1e6
MIN_CLIMB = 0.01  #: s, the shortest takeoff-circle climb (its acceleration grows as 1/climb^2)


def _number(value, name: str, at_least: float = -MAX_PARAMETER) -> float:
    """A trajectory parameter ``name`` as a float; ValueError unless ``value`` is a real number (not a
    bool) from ``at_least`` to MAX_PARAMETER (so never NaN or infinite)."""
    if not (is_real(value, MAX_PARAMETER) and value >= at_least):
        raise ValueError(f"{name} must be a number from {at_least:g} to {MAX_PARAMETER:g}, got {value!r:.40}")
    return float(value)


def _point(value, name: str) -> tuple[float, float, float, float]:
    """A trajectory parameter ``name`` that is a point and a heading (x, y, z in m, psi in rad)."""
    if not isinstance(value, (list, tuple)) or len(value) != 4:
        raise ValueError(f"{name} must be 4 numbers (x, y, z, psi), got {value!r:.60}")
    x, y, z, psi = (_number(v, f"{name}[{i}]") for i, v in enumerate(value))
    return x, y, z, psi


class Trajectory:
    """Base class: ``sample(t, out)`` writes the 12 reference values at time t."""

    name = "trajectory"

    def sample(self, t: float, out: list) -> None:  # pragma: no cover - interface
        raise NotImplementedError


class PaperTrajectory(Trajectory):
    """X_d = [cos t, 2 + sin t, 5 + t], psi_d = cos t + sin t (see the module docstring)."""

    name = "paper"

    def sample(self, t: float, out: list) -> None:
        c, s = math.cos(t), math.sin(t)
        out[0], out[1], out[2] = c, 2.0 + s, 5.0 + t
        out[3], out[4], out[5] = -s, c, 1.0
        out[6], out[7], out[8] = -c, -s, 0.0
        out[9], out[10], out[11] = c + s, c - s, -c - s


class Hover(Trajectory):
    """Hold a point and a heading: position (m), yaw (rad)."""

    name = "hover"

    def __init__(self, x: float = 0.0, y: float = 0.0, z: float = 1.0, psi: float = 0.0):
        self.point = (_number(x, "x"), _number(y, "y"), _number(z, "z"), _number(psi, "psi"))

    def sample(self, t: float, out: list) -> None:
        x, y, z, psi = self.point
        out[0], out[1], out[2] = x, y, z
        for i in range(3, 9):
            out[i] = 0.0
        out[9], out[10], out[11] = psi, 0.0, 0.0


class StepTrajectory(Hover):
    """Hover at ``start`` then jump to ``target`` (x, y, z, psi) at time ``at`` (s)."""

    name = "step"

    def __init__(self, start=(0.0, 0.0, 1.0, 0.0), target=(1.0, 1.0, 2.0, 0.5), at: float = 1.0):
        self.start_point, self.target, self.at = _point(start, "start"), _point(target, "target"), _number(at, "at")
        super().__init__(*self.start_point)

    def sample(self, t: float, out: list) -> None:
        self.point = self.target if t >= self.at else self.start_point
        super().sample(t, out)


class Circle(Trajectory):
    """Horizontal circle of ``radius`` (m) at ``omega`` (rad/s) and height ``z`` (m), yaw held."""

    name = "circle"

    def __init__(self, radius: float = 1.0, omega: float = 0.5, z: float = 1.0, psi: float = 0.0):
        self.radius, self.omega = _number(radius, "radius", at_least=0.0), _number(omega, "omega")
        self.z, self.psi = _number(z, "z"), _number(psi, "psi")

    def sample(self, t: float, out: list) -> None:
        r, w = self.radius, self.omega
        c, s = math.cos(w * t), math.sin(w * t)
        out[0], out[1], out[2] = r * c, r * s, self.z
        out[3], out[4], out[5] = -r * w * s, r * w * c, 0.0
        out[6], out[7], out[8] = -r * w * w * c, -r * w * w * s, 0.0
        out[9], out[10], out[11] = self.psi, 0.0, 0.0


class FigureEight(Trajectory):
    """Lemniscate x = a sin(w t), y = (a/2) sin(2 w t) at height z (m), yaw held."""

    name = "figure8"

    def __init__(self, size: float = 1.0, omega: float = 0.5, z: float = 1.0, psi: float = 0.0):
        self.size, self.omega = _number(size, "size", at_least=0.0), _number(omega, "omega")
        self.z, self.psi = _number(z, "z"), _number(psi, "psi")

    def sample(self, t: float, out: list) -> None:
        a, w = self.size, self.omega
        s1, c1 = math.sin(w * t), math.cos(w * t)
        s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
        out[0], out[1], out[2] = a * s1, 0.5 * a * s2, self.z
        out[3], out[4], out[5] = a * w * c1, a * w * c2, 0.0
        out[6], out[7], out[8] = -a * w * w * s1, -2.0 * a * w * w * s2, 0.0
        out[9], out[10], out[11] = self.psi, 0.0, 0.0


class TakeoffCircle(Trajectory):
    """Take off from the origin to height ``z`` (m) in ``climb`` s (a smooth quintic), hover until
    ``hover_until`` s, then fly a horizontal circle of ``radius`` (m) that passes through the
    take-off point, its angle a smooth (quintic) start over ``climb`` s up to ``omega`` (rad/s),
    so that no velocity or acceleration steps; yaw held at ``psi``."""

    name = "takeoff-circle"

    def __init__(self, z: float = 1.0, climb: float = 3.0, hover_until: float = 5.0, radius: float = 0.5,
                 omega: float = 0.3, psi: float = 0.0):
        self.climb, self.hover_until = _number(climb, "climb", at_least=MIN_CLIMB), _number(hover_until, "hover_until")
        if not self.hover_until >= self.climb:
            raise ValueError(f"hover_until ({self.hover_until:g} s) must be at least climb ({self.climb:g} s)")
        self.z, self.psi = _number(z, "z"), _number(psi, "psi")
        self.radius, self.omega = _number(radius, "radius", at_least=0.0), _number(omega, "omega")

    def sample(self, t: float, out: list) -> None:
        s = min(max(t / self.climb, 0.0), 1.0)
        smooth = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
        rate = 30.0 * s * s * (1.0 - s) ** 2 / self.climb
        accel = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / (self.climb * self.climb)
        out[2], out[5], out[8] = self.z * smooth, self.z * rate, self.z * accel
        # circle angle: omega * (tau - climb/2) after the start-up, a quintic ramp of the rate before
        r, w, T = self.radius, self.omega, self.climb
        tau = max(t - self.hover_until, 0.0)
        if tau < T:
            q = tau / T
            angle = w * T * (q ** 4 * (2.5 - 3.0 * q + q * q))  # integral of w * smoothstep(q)
            rate = w * q * q * q * (10.0 - 15.0 * q + 6.0 * q * q)
            accel = w * 30.0 * q * q * (1.0 - q) ** 2 / T
        else:
            angle, rate, accel = w * (tau - 0.5 * T), w, 0.0
        c, sn = math.cos(angle), math.sin(angle)
        out[0], out[1] = -r + r * c, r * sn
        out[3], out[4] = -r * rate * sn, r * rate * c
        out[6] = -r * (accel * sn + rate * rate * c)
        out[7] = r * (accel * c - rate * rate * sn)
        out[9], out[10], out[11] = self.psi, 0.0, 0.0


TRAJECTORIES = {cls.name: cls for cls in (PaperTrajectory, Hover, StepTrajectory, Circle, FigureEight, TakeoffCircle)}


def make_trajectory(name: str, **params) -> Trajectory:
    """Build a trajectory by name (paper, hover, step, circle, figure8, takeoff-circle) with keyword
    parameters, each checked (a finite number within MAX_PARAMETER, a point of 4, each trajectory's
    own bounds): ValueError naming the trajectory and the parameter, before anything flies."""
    if name not in TRAJECTORIES:
        raise ValueError(f"unknown trajectory '{name}'; known: {', '.join(TRAJECTORIES)}")
    try:
        return TRAJECTORIES[name](**params)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"trajectory '{name}': {exc}") from None
