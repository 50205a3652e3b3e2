"""Rigid-body quadrotor dynamics of the paper's eqs. (1)-(4), integrated by fixed-step RK4.

State (12 floats, paper frame, z up): ``x, y, z`` (m), ``vx, vy, vz`` (m/s), ``phi, theta, psi``
(rad, ZYX Euler angles), ``p, q, r`` = ``phi_dot, theta_dot, psi_dot`` (rad/s). As in the paper,
the rotational dynamics are written in the Euler-angle rates.

Eq. (1) with the applied inputs U1 (N), U2..U4 (N m), rotor speed residual varpi (rad/s) and
disturbances d (m/s^2 and rad/s^2):

    x''     = U1/m (c(phi) s(theta) c(psi) + s(phi) s(psi)) - K_x/m x' + d_x
    y''     = U1/m (c(phi) s(theta) s(psi) - s(phi) c(psi)) - K_y/m y' + d_y
    z''     = U1/m  c(phi) c(theta) - g                     - K_z/m z' + d_z
    phi''   = theta' psi' (I_y - I_z)/I_x - J_r/I_x theta' varpi - L K_phi/I_x phi'   + U2/I_x + d_phi
    theta'' = phi' psi' (I_z - I_x)/I_y   + J_r/I_y phi' varpi   - L K_theta/I_y theta' + U3/I_y + d_theta
    psi''   = phi' theta' (I_x - I_y)/I_z                         - L K_psi/I_z psi'    + U4/I_z + d_psi
"""

from __future__ import annotations

import math

from quadftc.airframe import Airframe

STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r")


class RigidBody:
    """Eq. (1) for one airframe: derivative and an RK4 step with inputs held over the step."""

    def __init__(self, airframe: Airframe):
        af = airframe
        ix, iy, iz = af.inertia
        self.inv_mass = 1.0 / af.mass
        self.gravity = af.gravity
        self.drag_lin = tuple(k / af.mass for k in af.drag_translational)
        self.drag_rot = (af.arm_length * af.drag_rotational[0] / ix,
                         af.arm_length * af.drag_rotational[1] / iy,
                         af.arm_length * af.drag_rotational[2] / iz)
        self.coupling = ((iy - iz) / ix, (iz - ix) / iy, (ix - iy) / iz)
        self.gyro = (af.rotor_inertia / ix, af.rotor_inertia / iy)
        self.inv_inertia = (1.0 / ix, 1.0 / iy, 1.0 / iz)

    def derivative(self, s, u1, u2, u3, u4, varpi, d):
        """Time derivative of state ``s`` (sequence of 12) under inputs held constant."""
        _, _, _, vx, vy, vz, phi, theta, psi, p, q, r = s
        cph, sph = math.cos(phi), math.sin(phi)
        cth, sth = math.cos(theta), math.sin(theta)
        cps, sps = math.cos(psi), math.sin(psi)
        a = u1 * self.inv_mass
        kx, ky, kz = self.drag_lin
        kp, kq, kr = self.drag_rot
        cx, cy, cz = self.coupling
        gx, gy = self.gyro
        ix, iy, iz = self.inv_inertia
        return (
            vx, vy, vz,
            a * (cph * sth * cps + sph * sps) - kx * vx + d[0],
            a * (cph * sth * sps - sph * cps) - ky * vy + d[1],
            a * cph * cth - self.gravity - kz * vz + d[2],
            p, q, r,
            q * r * cx - gx * q * varpi - kp * p + u2 * ix + d[3],
            p * r * cy + gy * p * varpi - kq * q + u3 * iy + d[4],
            p * q * cz - kr * r + u4 * iz + d[5],
        )

    def rk4_step(self, s: list, dt: float, u1, u2, u3, u4, varpi, d) -> None:
        """Advance the 12-list ``s`` in place by ``dt`` seconds (classic RK4, zero-order-hold input)."""
        f = self.derivative
        k1 = f(s, u1, u2, u3, u4, varpi, d)
        h = 0.5 * dt
        k2 = f([a + h * b for a, b in zip(s, k1)], u1, u2, u3, u4, varpi, d)
        k3 = f([a + h * b for a, b in zip(s, k2)], u1, u2, u3, u4, varpi, d)
        k4 = f([a + dt * b for a, b in zip(s, k3)], u1, u2, u3, u4, varpi, d)
        w = dt / 6.0
        for i in range(12):
            s[i] += w * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
