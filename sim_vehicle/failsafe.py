"""The vehicle's own land failsafe: descend at a bounded rate, attitude levelled, until touchdown.

It is the simulated autopilot's, not the user's controller: it reads the vehicle's truth (paper
frame, z up) and its command goes through the same limits and faults as any other. With k_v,
k_a, k_r below and the vertical-speed target v_d = -LAND_SPEED:

    U1 = m (g + k_v (v_d - z')) / max(cos(phi) cos(theta), 0.5)     (clipped by the airframe)
    U2 = I_x (-k_a phi - k_r phi'),  U3 = I_y (-k_a theta - k_r theta'),  U4 = -I_z k_r psi'

(phi, theta wrapped to [-pi, pi]). z' tends to v_d with the time constant 1/k_v, without overshoot while the thrust is not
saturated; roll and pitch settle critically damped (natural frequency sqrt(k_a) = 5 rad/s), and
the yaw rate decays with 1/k_r, so the heading is held where the rotation stops.
"""

from __future__ import annotations

import math

from quadftc.common.frames import wrap_pi
from sim_vehicle.vehicle import Vehicle

LAND_SPEED = 0.5  #: m/s, the descent rate the land failsafe holds (below the crash speed)
K_VERTICAL = 2.0  #: 1/s, vertical-speed gain k_v
K_ANGLE = 25.0  #: 1/s^2, roll/pitch angle gain k_a
K_RATE = 10.0  #: 1/s, roll/pitch/yaw rate gain k_r
MIN_TILT_COSINE = 0.5  #: the thrust is not raised beyond twice the level value to make up for tilt


def land_command(vehicle: Vehicle) -> tuple[float, float, float, float]:
    """U1 (N), U2..U4 (N m) that bring ``vehicle`` down at LAND_SPEED with its attitude levelled."""
    af, s = vehicle.airframe, vehicle.state
    ix, iy, iz = af.inertia
    phi, theta = wrap_pi(s[6]), wrap_pi(s[7])  # level the shortest way, however often it has tumbled
    tilt_cosine = max(math.cos(phi) * math.cos(theta), MIN_TILT_COSINE)
    thrust = af.mass * (af.gravity + K_VERTICAL * (-LAND_SPEED - s[5])) / tilt_cosine
    return (thrust,
            ix * (-K_ANGLE * phi - K_RATE * s[9]),
            iy * (-K_ANGLE * theta - K_RATE * s[10]),
            -iz * K_RATE * s[11])
