"""The one place where the paper's frame meets MAVLink's NED/FRD frames.

Paper frame: world x forward (north), y left, z up; body x forward, y left, z up; ZYX Euler
angles; the state's rates are Euler-angle rates. MAVLink: world NED, body FRD, ZYX Euler angles
(ATTITUDE), body angular rates.

The two are related by a rotation of 180 degrees about x: y and z change sign, so pitch and yaw
(angles, rates, torques) change sign while roll does not. Thrust is the same number in both.

Euler angles: the paper's state integrates them freely (a vehicle that tumbles reaches any
angle), MAVLink reports them in [-pi, pi]: :func:`paper_to_ned` wraps them. The controller needs no
continuous angle: it uses them in sines and cosines, and wraps the yaw error it forms against a
reference that may leave [-pi, pi] (quadftc.control.cascade.wrap_angle), so a wrapped and a
continuous yaw give it the same error.

Functions here fill preallocated lists (no allocation on the hot path).
"""

from __future__ import annotations

import math

#: sign of each of the 12 state/measurement signals (x, y, z, vx, vy, vz, phi, theta, psi, p, q, r)
SIGNAL_SIGN = (1.0, -1.0, -1.0, 1.0, -1.0, -1.0, 1.0, -1.0, -1.0, 1.0, -1.0, -1.0)
#: sign of the four channel inputs (thrust, roll, pitch, yaw torque)
CHANNEL_SIGN = (1.0, 1.0, -1.0, -1.0)
#: sign of the six disturbance axes (x, y, z, phi, theta, psi)
AXIS_SIGN = (1.0, -1.0, -1.0, 1.0, -1.0, -1.0)


TAU = 2.0 * math.pi


def wrap_pi(angle: float) -> float:
    """``angle`` (rad) moved by a multiple of 2 pi into [-pi, pi]; exactly itself when already there."""
    return math.remainder(angle, TAU) if math.isfinite(angle) else angle


def euler_rates_to_body(phi: float, theta: float, phi_d: float, theta_d: float, psi_d: float):
    """Body rates (p, q, r) from ZYX Euler angles and their rates, rad/s (any right-handed frame)."""
    sph, cph = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(theta), math.cos(theta)
    return (phi_d - sth * psi_d,
            cph * theta_d + sph * cth * psi_d,
            -sph * theta_d + cph * cth * psi_d)


def body_rates_to_euler(phi: float, theta: float, p: float, q: float, r: float):
    """ZYX Euler-angle rates from body rates, rad/s; needs |theta| < pi/2."""
    sph, cph = math.sin(phi), math.cos(phi)
    cth = math.cos(theta)
    tth = math.tan(theta)
    return (p + (q * sph + r * cph) * tth,
            q * cph - r * sph,
            (q * sph + r * cph) / cth)


def paper_to_ned(state, out: list) -> None:
    """Paper-frame 12-state (Euler rates) -> MAVLink values in ``out`` (12 floats):
    x, y, z, vx, vy, vz (NED, m, m/s), roll, pitch, yaw (rad, each wrapped to [-pi, pi]),
    rollspeed, pitchspeed, yawspeed (FRD body rates, rad/s)."""
    g = SIGNAL_SIGN
    out[0], out[1], out[2] = g[0] * state[0], g[1] * state[1], g[2] * state[2]
    out[3], out[4], out[5] = g[3] * state[3], g[4] * state[4], g[5] * state[5]
    out[6], out[7], out[8] = wrap_pi(state[6]), wrap_pi(-state[7]), wrap_pi(-state[8])
    roll, pitch = out[6], out[7]
    out[9], out[10], out[11] = euler_rates_to_body(roll, pitch, state[9], -state[10], -state[11])


def ned_to_paper(ned, out: list) -> None:
    """Inverse of :func:`paper_to_ned`: MAVLink values -> paper-frame 12-state with Euler rates."""
    g = SIGNAL_SIGN
    out[0], out[1], out[2] = g[0] * ned[0], g[1] * ned[1], g[2] * ned[2]
    out[3], out[4], out[5] = g[3] * ned[3], g[4] * ned[4], g[5] * ned[5]
    out[6], out[7], out[8] = g[6] * ned[6], g[7] * ned[7], g[8] * ned[8]
    phi_d, theta_d, psi_d = body_rates_to_euler(ned[6], ned[7], ned[9], ned[10], ned[11])
    out[9], out[10], out[11] = phi_d, -theta_d, -psi_d


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles -> unit quaternion (w, x, y, z), as ATTITUDE_QUATERNION's q1..q4."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)
