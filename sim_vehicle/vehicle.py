"""The simulated vehicle: airframe limits, faults and rigid-body dynamics, stepped at a fixed rate.

Order of application in one step (see docs/faults.md): command U -> channel limits -> channel
faults (eq. 3) -> mixer (eq. 2, inverse) -> motor faults -> motor limits -> mixer -> dynamics
(eq. 1) with disturbances d. Sensor faults act on what :meth:`Vehicle.measure` reports, never on
the truth.
"""

from __future__ import annotations

import math

from quadftc.airframe import Airframe, channels_to_motors, motors_to_channels, rotor_speed_residual
from sim_vehicle.dynamics import RigidBody
from sim_vehicle.faults import FaultSet

DEFAULT_RATE_HZ = 1000.0


class Vehicle:
    """A quadrotor in the paper frame; ``state`` is the 12-float truth (see sim_vehicle.dynamics)."""

    def __init__(self, airframe: Airframe, faults: FaultSet | None = None, dt: float = 1.0 / DEFAULT_RATE_HZ,
                 initial_state=None):
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        self.airframe = airframe
        self.faults = faults if faults is not None else FaultSet()
        self.dt = dt
        self.body = RigidBody(airframe)
        self.t = 0.0
        self.state = [0.0] * 12 if initial_state is None else [float(v) for v in initial_state]
        self.command = [airframe.hover_thrust, 0.0, 0.0, 0.0]  #: last command U1..U4 as received
        self.applied = [0.0] * 4  #: U1..U4 acting on the body in the last step
        self.motor_thrust = [0.0] * 4  #: rotor thrusts T_1..T_4 in the last step, N
        self.disturbance = [0.0] * 6  #: d in the last step
        self.varpi = 0.0  #: rotor speed residual in the last step, rad/s
        self.saturated = [False] * 4  #: channel command clipped by the limits in the last step
        self.steps = 0

    def set_command(self, u1: float, u2: float, u3: float, u4: float) -> bool:
        """Hold a new command (N, N m). Non-finite values are refused (returns False)."""
        if not all(math.isfinite(v) for v in (u1, u2, u3, u4)):
            return False
        c = self.command
        c[0], c[1], c[2], c[3] = u1, u2, u3, u4
        return True

    def step(self) -> None:
        """Advance the truth by one step ``dt`` under the held command and the active faults."""
        af, t = self.airframe, self.t
        c = self.command
        u = self.applied
        u[0], u[1], u[2], u[3] = af.clip_channels(c[0], c[1], c[2], c[3])
        sat = self.saturated
        for i in range(4):
            sat[i] = u[i] != c[i]
        self.faults.apply_channels(t, u)
        thr = self.motor_thrust
        thr[0], thr[1], thr[2], thr[3] = channels_to_motors(af, u[0], u[1], u[2], u[3])
        self.faults.apply_motors(t, thr)
        if af.motor_thrust_max is not None:
            top = af.motor_thrust_max
            for i in range(4):
                thr[i] = min(max(thr[i], 0.0), top)
        u[0], u[1], u[2], u[3] = motors_to_channels(af, thr[0], thr[1], thr[2], thr[3])
        self.varpi = rotor_speed_residual(af, thr[0], thr[1], thr[2], thr[3])
        self.faults.disturbances(t, self.disturbance)
        self.body.rk4_step(self.state, self.dt, u[0], u[1], u[2], u[3], self.varpi, self.disturbance)
        self.steps += 1
        self.t = self.steps * self.dt

    def measure(self, out: list) -> bool:
        """Fill the 12-list ``out`` with what the sensors report now; False if the sample is lost."""
        return self.faults.measure(self.t, self.state, out)

    def is_finite(self) -> bool:
        """True while every state is a finite number."""
        return all(math.isfinite(v) for v in self.state)
