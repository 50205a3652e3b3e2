"""INDI: incremental nonlinear dynamic inversion with its position loop, at the rotors.

After Smeur, Chu and de Croon, "Adaptive incremental nonlinear dynamic inversion for attitude
control of micro air vehicles", J. Guidance, Control, and Dynamics 39(3), 2016 (the attitude loop)
and Smeur, de Croon and Chu, "Cascaded incremental nonlinear dynamic inversion for MAV
disturbance rejection", Control Engineering Practice 73, 2018 (the position loop). INDI needs
little model: only the control effectiveness (mass and inertia). Everything else (drag,
coupling, gyroscopic terms, disturbances, and in blind mode the actuator faults) is measured,
through a filtered acceleration, instead of modelled.

Per step (paper frame, z up; the Euler-angle rates of the paper's state stand for the body rates):

1. Filters: the same second-order low-pass filter (``filter_omega``, ``filter_zeta``) on the
   measured velocity and Euler-angle rates gives their filtered values and derivatives, the
   filtered linear and angular accelerations a_f (m/s^2) and alpha_f (rad/s^2); on the
   effective command U_eff (what the vehicle should feel) it gives the actuator feedback U_f.
   Filtering both alike keeps them in step (the paper's synchronisation).
2. Position: a_ref = X_d'' + kp (X_d - X) + kd (X_d' - X') (m/s^2). Outer INDI on the specific
   thrust: f = f_0 + (a_ref - a_f), with f_0 = U1_f/m R e_z the specific thrust of the filtered
   command at the measured attitude. A thrust or mass error, a vertical disturbance, drag: all are
   in a_f and cancelled incrementally.
3. f gives the attitude target (phi_d, theta_d: the inverse of the thrust direction, eq. (6) of
   the paper, tilt bounded) and the thrust U1 = m f_z / (cos phi cos theta). phi_d, theta_d pass a
   second-order command filter (quadftc.control.cascade.CommandFilter) that gives their
   derivatives.
4. Attitude: nu = Theta_d'' + kp_att (Theta_d - Theta) + kd_att (Theta_d' - Theta') (rad/s^2);
   inner INDI: U_i = U_f,i + I_i (nu_i - alpha_f,i) (N m).
5. Fault status (informed mode): U_eff, the effective command, is inverted as the cascade does,
   U = (U_eff - u^f) / max(1 - tau, effectiveness_floor). Blind, U = U_eff: a loss of
   effectiveness then only slows the increments down (the incremental loop contracts by 1 - tau).
6. Output at the rotors: U_eff is allocated to T_1..T_4 with saturation (roll/pitch, then thrust,
   then yaw; quadftc.control.allocation) when the airframe has per-rotor limits, else clipped per
   channel, and the actuator feedback takes what was allocated, so the increments never wind up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from quadftc.common.airframe import Airframe, channels_to_motors
from quadftc.control.allocation import RotorAllocator
from quadftc.control.cascade import CommandFilter, wrap_angle
from quadftc.control.contract import AXES, ChannelFaults, Diagnostics, DiagnosticsLayout, Panel
from quadftc.control.registry import Configurable


@dataclass(frozen=True)
class INDIConfig:
    """Gains and filters of INDI (the defaults fly the paper's cases on the paper's airframe)."""

    kp: float = 4.0  #: position loop, 1/s^2
    kd: float = 4.0  #: velocity loop, 1/s
    kp_att: float = 400.0  #: attitude loop, 1/s^2
    kd_att: float = 40.0  #: angular-rate loop, 1/s
    filter_omega: float = 50.0  #: natural frequency of the acceleration and actuator filters, rad/s
    filter_zeta: float = 0.7  #: their damping ratio
    target_omega: float = 40.0  #: natural frequency of the phi_d/theta_d command filter, rad/s
    target_zeta: float = 1.0
    tilt_max: float = math.radians(35.0)  #: bound on |phi_d|, |theta_d|, rad
    lift_floor: float = 0.05  #: lower bound of f_z / g
    cos_floor: float = 0.3  #: lower bound of cos(phi) cos(theta) in the thrust
    effectiveness_floor: float = 0.1  #: lower bound of 1 - tau when inverting a known fault
    #: adaptation of the attitude control effectiveness (Smeur et al. 2016, normalised LMS): rate
    #: (1/s; 0 switches it off), regularisation of the normalisation ((N m/s)^2), and the range it
    #: may take, as fractions of the nominal 1/I
    adapt_rate: float = 20.0
    adapt_eps: float = 1e-4
    adapt_range: tuple[float, float] = (0.05, 2.0)

    def __post_init__(self):
        for name in ("kp", "kd", "kp_att", "kd_att", "filter_omega", "filter_zeta", "target_omega", "target_zeta",
                     "tilt_max", "lift_floor", "cos_floor", "effectiveness_floor", "adapt_eps"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"indi.{name}: must be positive")
        if self.adapt_rate < 0.0 or not 0.0 < self.adapt_range[0] <= 1.0 <= self.adapt_range[1]:
            raise ValueError("indi.adapt_rate must be >= 0 and adapt_range hold 1")


#: the diagnostics of INDI (quadftc.control.contract)
LAYOUT = DiagnosticsLayout((
    Panel("filtered acceleration a_f alpha_f", tuple(f"acc_{a}" for a in AXES), "m/s^2 or rad/s^2", per_axis=True),
    Panel("acceleration demand a_ref nu", tuple(f"nu_{a}" for a in AXES), "m/s^2 or rad/s^2", per_axis=True),
    Panel("control effectiveness / nominal", ("g_phi", "g_theta", "g_psi")),
))


class INDIController:
    """INDI position and attitude loops (module docstring); rotor output T_1..T_4 (N)."""

    output = "rotors"
    layout = LAYOUT

    def __init__(self, airframe: Airframe, config: INDIConfig = INDIConfig(), informed: bool = True):
        self.name, self.airframe, self.config, self.informed = "indi", airframe, config, informed
        c = config
        self.allocator = RotorAllocator(airframe) if airframe.motor_thrust_max is not None else None
        #: low-pass filters: vx, vy, vz, p, q, r (their derivative is the filtered acceleration)
        self.rate_filters = tuple(CommandFilter(c.filter_omega, c.filter_zeta) for _ in range(6))
        #: the same filter on the effective command U1..U4: the actuator feedback
        self.command_filters = tuple(CommandFilter(c.filter_omega, c.filter_zeta) for _ in range(4))
        self.target_filters = (CommandFilter(c.target_omega, c.target_zeta), CommandFilter(c.target_omega, c.target_zeta))
        self.attitude_target = [0.0, 0.0, 0.0]  #: filtered phi_d, theta_d and psi_d, rad
        self.effective = [airframe.hover_thrust, 0.0, 0.0, 0.0]  #: U_eff allocated, N and N m
        self.command = [0.0] * 4  #: U1..U4 sent (after the fault inversion), N and N m
        self.rotors = [0.0] * 4  #: T_1..T_4 returned, N
        self._diagnostics = Diagnostics(LAYOUT)
        self._thrust = [0.0] * 3  #: specific thrust demanded, m/s^2
        self.nominal = tuple(1.0 / i for i in airframe.inertia)  #: attitude control effectiveness 1/I, 1/(kg m^2)
        self.effectiveness = list(self.nominal)  #: its estimate (adapted), 1/(kg m^2)
        self.t_prev = None

    def reset(self, t: float, state, reference) -> None:
        self.t_prev = t
        hover = self.airframe.hover_thrust
        for f, value in zip(self.rate_filters, (state[3], state[4], state[5], state[9], state[10], state[11])):
            f.reset(value)
        for f, value in zip(self.command_filters, (hover, 0.0, 0.0, 0.0)):
            f.reset(value)
        self.target_filters[0].reset(0.0)
        self.target_filters[1].reset(0.0)
        self.attitude_target[:] = (0.0, 0.0, reference[9])
        self.effective[:] = (hover, 0.0, 0.0, 0.0)
        self.effectiveness[:] = self.nominal
        diag = self._diagnostics.values
        diag[:] = [0.0] * len(diag)
        diag[12] = diag[13] = diag[14] = 1.0

    def step(self, t: float, state, reference, faults: ChannelFaults | None = None) -> list:
        af, c, s, r = self.airframe, self.config, state, reference
        dt = max(t - self.t_prev, 0.0) if self.t_prev is not None else 0.0
        self.t_prev = t
        diag = self._diagnostics.values
        rates, actuators, eff = self.rate_filters, self.command_filters, self.effective
        if dt > 0.0:
            for f, value in zip(rates, (s[3], s[4], s[5], s[9], s[10], s[11])):
                f.update(dt, value)
            for f, value in zip(actuators, eff):
                f.update(dt, value)
        for i in range(6):
            diag[i] = rates[i].v  # filtered accelerations a_f, alpha_f
        if dt > 0.0 and c.adapt_rate > 0.0:
            self._adapt(dt)

        # position: reference acceleration, then the specific thrust by increment
        phi, theta, psi = s[6], s[7], s[8]
        cph, sph, cth, sth = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
        cps, sps = math.cos(psi), math.sin(psi)
        f0, f = actuators[0].x / af.mass, self._thrust
        f[0] = f0 * (cph * sth * cps + sph * sps)  # the specific thrust of the filtered command
        f[1] = f0 * (cph * sth * sps - sph * cps)
        f[2] = f0 * cph * cth
        for i in range(3):
            a_ref = r[6 + i] + c.kp * (r[i] - s[i]) + c.kd * (r[3 + i] - s[3 + i])
            diag[6 + i] = a_ref
            f[i] += a_ref - rates[i].v
        lift = max(f[2], c.lift_floor * af.gravity)
        theta_d = min(max(math.atan((f[0] * cps + f[1] * sps) / lift), -c.tilt_max), c.tilt_max)
        phi_d = min(max(math.atan(math.cos(theta_d) * (f[0] * sps - f[1] * cps) / lift), -c.tilt_max), c.tilt_max)
        fphi, ftheta = self.target_filters
        if dt > 0.0:
            fphi.update(dt, phi_d)
            ftheta.update(dt, theta_d)
        self.attitude_target[:] = (fphi.x, ftheta.x, r[9])

        # attitude: angular acceleration demand nu, then the torques by increment
        ix, iy, iz = af.inertia
        nu_phi = fphi.a + c.kp_att * (fphi.x - phi) + c.kd_att * (fphi.v - s[9])
        nu_theta = ftheta.a + c.kp_att * (ftheta.x - theta) + c.kd_att * (ftheta.v - s[10])
        nu_psi = r[11] + c.kp_att * wrap_angle(r[9] - psi) + c.kd_att * (r[10] - s[11])
        diag[9], diag[10], diag[11] = nu_phi, nu_theta, nu_psi
        eff[0] = af.mass * lift / max(cph * cth, c.cos_floor)
        g = self.effectiveness
        eff[1] = actuators[1].x + (nu_phi - rates[3].v) / g[0]
        eff[2] = actuators[2].x + (nu_theta - rates[4].v) / g[1]
        eff[3] = actuators[3].x + (nu_psi - rates[5].v) / g[2]

        # saturation at the rotors (what is allocated is what the actuator feedback sees)
        rotors = self.rotors
        if self.allocator is not None:
            self.allocator.allocate(eff, rotors)
        else:
            eff[0], eff[1], eff[2], eff[3] = af.clip_channels(eff[0], eff[1], eff[2], eff[3])
        cmd = self.command
        if self.informed and faults is not None:  # invert the known fault; the vehicle clips what it gets
            tau, bias = faults.tau, faults.bias
            for i in range(4):
                cmd[i] = (eff[i] - bias[i]) / max(1.0 - tau[i], c.effectiveness_floor)
            cmd[0], cmd[1], cmd[2], cmd[3] = af.clip_channels(cmd[0], cmd[1], cmd[2], cmd[3])
            for i in range(4):
                eff[i] = cmd[i] * (1.0 - tau[i]) + bias[i]
        else:
            cmd[0], cmd[1], cmd[2], cmd[3] = eff[0], eff[1], eff[2], eff[3]
        rotors[0], rotors[1], rotors[2], rotors[3] = channels_to_motors(af, cmd[0], cmd[1], cmd[2], cmd[3])
        return rotors

    def _adapt(self, dt: float) -> None:
        """Normalised LMS on each attitude axis: the filtered angular jerk should be g times the
        rate of the filtered torque, alpha_f' = g U_f'; g follows the error, slowly and only where
        the torque moves (Smeur et al. 2016, eq. 21, per axis)."""
        c, g, nominal, diag = self.config, self.effectiveness, self.nominal, self._diagnostics.values
        low, high = c.adapt_range
        for k in range(3):
            du = self.command_filters[1 + k].v
            error = self.rate_filters[3 + k].a - g[k] * du
            g[k] = min(max(g[k] + dt * c.adapt_rate * error * du / (c.adapt_eps + du * du),
                           low * nominal[k]), high * nominal[k])
            diag[12 + k] = g[k] / nominal[k]

    def diagnostics(self) -> Diagnostics:
        """a_f, alpha_f (filtered accelerations) and a_ref, nu (their demands), per axis; the
        estimated attitude control effectiveness over its nominal value."""
        return self._diagnostics


CONFIGS = {"default": INDIConfig()}
#: the registry's factory (quadftc.control.registry): one configuration, "default"
CONTROLLER = Configurable("indi", CONFIGS, lambda airframe, config, informed: INDIController(airframe, config, informed),
                          default="default")
