"""The position/attitude cascade shared by both controllers (paper Section 3, Fig. 2).

Per step, with measurement y (12 floats, paper frame) and reference r (quadftc.reference):

1. observers (optional, one per channel) update on the measured rates with the acceleration
   that the last command produced in the controller's model, and give D_hat;
2. position loop: each axis' channel law demands e''; the virtual control (eq. 5, acceleration
   from the thrust, m/s^2) is  U1_i = X_d'' + e'' + F_i - D_hat_i  with drag F_i = K_i/m X_i';
3. eq. (6) turns U1x, U1y, U1z into phi_d, theta_d and the thrust; phi_d, theta_d pass a
   second-order command filter that also gives their first and second derivatives;
4. attitude loop: U_i = I_i (Theta_d'' + e'' - f_i - D_hat_i), f_i of eqs. (46)-(48);
5. fault-informed mode inverts the channel fault status (tau, u^f) it is told (eq. 3, the dashed
   arrow of Fig. 2): U = (U_eff - u^f) / (1 - tau); blind mode sends U_eff as it is;
6. saturation to the airframe limits: optionally first at the rotors (``allocate_rotors``,
   :mod:`quadftc.control.allocation`), then each channel.

Every safeguard is an explicit field of :class:`Safeguards`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from math import atan, cos, sin

from quadftc.common.airframe import Airframe, channels_to_motors, rotor_speed_residual
from quadftc.common.model import RigidBody
from quadftc.control.allocation import RotorAllocator
from quadftc.control.contract import AXES, ChannelFaults, Diagnostics, DiagnosticsLayout, Panel

PI = math.pi
TWO_PI = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """Angle wrapped to [-pi, pi), rad."""
    return (a + PI) % TWO_PI - PI


@dataclass(frozen=True)
class Safeguards:
    """Explicit limits that keep the cascade defined; defaults as documented in docs/control.md."""

    tilt_max: float = math.radians(35.0)  #: bound on |phi_d|, |theta_d|, rad
    lift_floor: float = 0.05  #: lower bound of (U1z + g)/g, keeps eq. (6) defined
    cos_floor: float = 0.3  #: lower bound of cos(phi) cos(theta) in the thrust of eq. (6)
    effectiveness_floor: float = 0.1  #: lower bound of 1 - tau when inverting a fault, informed mode
    filter_omega: float = 40.0  #: natural frequency of the phi_d/theta_d command filter, rad/s
    filter_zeta: float = 1.0  #: damping ratio of that filter
    saturate: bool = True  #: clip the outputs to the airframe's channel limits
    #: allocate U_eff to the rotors (roll/pitch, then thrust, then yaw; quadftc.control.allocation)
    #: before the fault inversion; needs an airframe with per-motor limits (motor_thrust_max)
    allocate_rotors: bool = False
    #: with a rotor lost: PD gains (1/s^2, 1/s) of the horizontal position, steered by modulating
    #: the thrust with the spin (CascadeController.set_rotor_max); 0 and 0: no modulation
    spin_kp: float = 0.5
    spin_kd: float = 1.5


#: the diagnostics of every cascade (quadftc.control.contract): D_hat and s per axis
LAYOUT = DiagnosticsLayout((
    Panel("observer D_hat", tuple(f"dhat_{a}" for a in AXES), "m/s^2 or rad/s^2", per_axis=True, truth="disturbance"),
    Panel("sliding variable s", tuple(f"s_{a}" for a in AXES), per_axis=True),
))


class CommandFilter:
    """Second-order filter x'' = w^2 (r - x) - 2 zeta w x' (semi-implicit Euler): x, x', x''."""

    def __init__(self, omega: float, zeta: float):
        self.omega, self.zeta = omega, zeta
        self._w2, self._damp = omega * omega, 2.0 * zeta * omega  #: w^2 and 2 zeta w, 1/s^2 and 1/s
        self.x = self.v = self.a = 0.0

    def reset(self, value: float) -> None:
        self.x, self.v, self.a = value, 0.0, 0.0

    def update(self, dt: float, target: float) -> None:
        """Advance dt (s) towards ``target``."""
        v = self.v
        self.a = a = self._w2 * (target - self.x) - self._damp * v
        self.v = v = v + dt * a
        self.x += dt * v


class CascadeController:
    """Position loop, eq. (6), attitude loop and fault inversion around six channel laws.

    ``laws`` and ``observers`` are ordered x, y, z, phi, theta, psi; an observer may be None
    (no disturbance estimate on that channel). ``informed`` selects fault-informed mode.
    A :class:`quadftc.control.contract.Controller` with channel output; its diagnostics are
    D_hat and each law's s (:data:`LAYOUT`).
    """

    output = "channels"
    layout = LAYOUT

    def __init__(self, name: str, airframe: Airframe, laws, observers, safeguards: Safeguards,
                 informed: bool = True):
        if len(laws) != 6 or len(observers) != 6:
            raise ValueError("a cascade needs six laws and six observer slots (x, y, z, phi, theta, psi)")
        self.name, self.airframe, self.informed = name, airframe, informed
        self.laws, self.observers, self.safe = tuple(laws), tuple(observers), safeguards
        af = airframe
        self.inertia = af.inertia
        #: the controller's model of the vehicle: eq. (1) for its airframe (quadftc.common.model)
        self.model = RigidBody(af)
        self.drag = self.model.drag_lin  #: K_i/m, 1/s
        self.filters = (CommandFilter(safeguards.filter_omega, safeguards.filter_zeta),
                        CommandFilter(safeguards.filter_omega, safeguards.filter_zeta))
        #: rotor-level allocation (None: channels are clipped on their own); its
        #: set_rotor_max tells it of a known rotor failure
        self.allocator = RotorAllocator(af) if safeguards.allocate_rotors else None
        self.rotor_thrust = [0.0] * 4  #: T_1..T_4 of the last allocation, N (allocate_rotors)
        self.rotor_lost = False  #: a rotor is known lost (set_rotor_max): torques given up
        self.thrust_top = math.inf  #: N, the most thrust the rotors give without roll or pitch torque
        self.command = [af.hover_thrust, 0.0, 0.0, 0.0]  #: U1..U4 sent, N and N m
        self.effective = [af.hover_thrust, 0.0, 0.0, 0.0]  #: U1..U4 the vehicle should feel
        self.error = [0.0] * 6  #: e of each channel (x, y, z, phi, theta, psi)
        self.d_hat = [0.0] * 6  #: observer estimates D_hat
        self.tau = [0.0] * 4  #: fault status used (zeros when blind)
        self.bias = [0.0] * 4
        self.attitude_target = [0.0] * 3  #: filtered phi_d, theta_d and psi_d, rad
        self.virtual = [0.0] * 3  #: virtual controls U1x, U1y, U1z of eq. (5), m/s^2
        #: model acceleration per channel (reused every step): first without torques (f_i of eqs.
        #: (46)-(48) in [3:6]), then with the torques' share, for the observers
        self._known = [0.0] * 6
        self._inv_inertia = self.model.inv_inertia  #: 1/I_x, 1/I_y, 1/I_z: the torques' share of eq. (1)
        #: (channel, observer, index of its measured rate in the state) of each channel observed
        self._observed = tuple((i, obs, (3, 4, 5, 9, 10, 11)[i]) for i, obs in enumerate(self.observers)
                               if obs is not None)
        self.t_prev = None
        self._diagnostics = Diagnostics(LAYOUT)

    def set_rotor_max(self, index: int, thrust_max: float) -> None:
        """Tell the controller the upper thrust bound of rotor ``index`` (0..3), N; 0: lost.

        Needs ``allocate_rotors``. While a rotor is lost the controller gives up roll, pitch and
        yaw torque and commands thrust only: the two rotors beside the lost one carry the vehicle
        at equal thrust, the one opposite stops, the vehicle spins up about its z axis and its
        tilt stays where it was (docs/control.md, "Rotor loss"). Not for the hot path.
        """
        if self.allocator is None:
            raise ValueError(f"{self.name}: rotor limits need Safeguards(allocate_rotors=True)")
        self.allocator.set_rotor_max(index, thrust_max)
        self.rotor_lost = 0.0 in self.allocator.rotor_max
        most = [math.inf, 0.0, 0.0, 0.0]
        self.allocator.allocate(most, [0.0] * 4)
        self.thrust_top = most[0]

    # -- life cycle -------------------------------------------------------------------------------

    def reset(self, t: float, y, ref) -> None:
        """Start at time t (s) on measurement y and reference ref: anchor funnels and observers."""
        self.t_prev = t
        err = self.error
        for i in range(3):
            err[i] = y[i] - ref[i]
        err[3], err[4], err[5] = y[6], y[7], wrap_angle(y[8] - ref[9])
        for law, e in zip(self.laws, err):
            law.start(t, e)
        for obs, rate in zip(self.observers, (y[3], y[4], y[5], y[9], y[10], y[11])):
            if obs is not None:
                obs.reset(rate)
        self.filters[0].reset(0.0)
        self.filters[1].reset(0.0)
        self.attitude_target[:] = (0.0, 0.0, ref[9])
        self.d_hat[:] = [0.0] * 6
        af = self.airframe
        self.command[:] = [af.hover_thrust, 0.0, 0.0, 0.0]
        self.effective[:] = self.command

    def step(self, t: float, y, ref, faults: ChannelFaults | None = None) -> list:
        """Compute the command for time t (s); returns the 4-list U1..U4 (N, N m).

        ``faults`` is the channel fault status, used only in informed mode. Call :meth:`reset` first.
        """
        af, safe = self.airframe, self.safe
        dt = t - self.t_prev if self.t_prev is not None else 0.0
        if dt < 0.0:
            dt = 0.0
        self.t_prev = t
        tau, bias = self.tau, self.bias
        if self.informed and faults is not None:
            tau[:] = faults.tau  # 4 floats each: copied in place
            bias[:] = faults.bias
        else:
            tau[0] = tau[1] = tau[2] = tau[3] = bias[0] = bias[1] = bias[2] = bias[3] = 0.0

        phi, theta, psi = y[6], y[7], y[8]
        p, q, r = y[9], y[10], y[11]
        cph, cth = cos(phi), cos(theta)
        cps, sps = cos(psi), sin(psi)
        eff = self.effective
        t1, t2, t3, t4 = channels_to_motors(af, eff[0], eff[1], eff[2], eff[3])
        known = self._known
        self.model.accelerations(y, eff[0], 0.0, 0.0, 0.0, rotor_speed_residual(af, t1, t2, t3, t4), known)
        f_phi, f_theta, f_psi = known[3], known[4], known[5]

        # 1. observers, on the acceleration the last effective command gives in the model: the
        # terms above plus the torques' share U_i/I_i (the same sum eq. (1) makes)
        d_hat = self.d_hat
        if dt > 0.0 and self._observed:
            jx, jy, jz = self._inv_inertia
            known[3], known[4], known[5] = f_phi + eff[1] * jx, f_theta + eff[2] * jy, f_psi + eff[3] * jz
            for i, obs, k in self._observed:
                d_hat[i] = obs.update(dt, y[k], known[i])

        # 2. position loop: virtual controls (m/s^2)
        laws, err, virtual = self.laws, self.error, self.virtual
        kx, ky, kz = self.drag
        vx, vy, vz = y[3], y[4], y[5]
        err[0], err[1], err[2] = ex, ey, ez = y[0] - ref[0], y[1] - ref[1], y[2] - ref[2]
        virtual[0] = ux = ref[6] + laws[0].accel(t, ex, vx - ref[3]) + kx * vx - d_hat[0]
        virtual[1] = uy = ref[7] + laws[1].accel(t, ey, vy - ref[4]) + ky * vy - d_hat[1]
        virtual[2] = uz = ref[8] + laws[2].accel(t, ez, vz - ref[5]) + kz * vz - d_hat[2]
        gravity = af.gravity
        lift = uz + gravity
        floor = safe.lift_floor * gravity
        if lift < floor:
            lift = floor

        # 3. eq. (6) with the tilt limit, then the command filter
        tilt = safe.tilt_max  # |phi_d|, |theta_d| <= tilt by comparisons (min/max calls cost more)
        theta_d = atan((ux * cps + uy * sps) / lift)
        theta_d = -tilt if theta_d < -tilt else tilt if theta_d > tilt else theta_d
        phi_d = atan(cos(theta_d) * (ux * sps - uy * cps) / lift)
        phi_d = -tilt if phi_d < -tilt else tilt if phi_d > tilt else phi_d
        cos_tilt = cph * cth  # the share of the thrust that lifts
        if cos_tilt < safe.cos_floor:
            cos_tilt = safe.cos_floor
        thrust = af.mass * lift / cos_tilt
        fphi, ftheta = self.filters
        if dt > 0.0:
            fphi.update(dt, phi_d)
            ftheta.update(dt, theta_d)

        # 4. attitude loop: torques the vehicle should feel (N m)
        psi_d = ref[9]
        targets = self.attitude_target
        phi_d, theta_d = fphi.x, ftheta.x
        targets[0], targets[1], targets[2] = phi_d, theta_d, psi_d
        e_phi, e_theta = phi - phi_d, theta - theta_d
        e_psi = (psi - psi_d + PI) % TWO_PI - PI  # wrap_angle(psi - psi_d), written out: a call less
        err[3], err[4], err[5] = e_phi, e_theta, e_psi
        ix, iy, iz = self.inertia
        eff[0] = thrust
        eff[1] = ix * (fphi.a + laws[3].accel(t, e_phi, p - fphi.v) - f_phi - d_hat[3])
        eff[2] = iy * (ftheta.a + laws[4].accel(t, e_theta, q - ftheta.v) - f_theta - d_hat[4])
        eff[3] = iz * (ref[11] + laws[5].accel(t, e_psi, r - ref[10]) - f_psi - d_hat[5])

        # 5.-6. fault inversion and saturation; rotor limits act on what the vehicle feels (after
        # the channel faults), so the allocation comes before the inversion
        if self.allocator is not None:
            if self.rotor_lost:
                eff[1] = eff[2] = eff[3] = 0.0
                eff[0] += self._spin_vectoring(y, ref, eff[0])
            self.allocator.allocate(eff, self.rotor_thrust)
        cmd = self.command
        floor = safe.effectiveness_floor
        s1, s2, s3, s4 = 1.0 - tau[0], 1.0 - tau[1], 1.0 - tau[2], 1.0 - tau[3]  # the shares 1 - tau
        b1, b2, b3, b4 = bias
        u1 = (eff[0] - b1) / (floor if s1 < floor else s1)
        u2 = (eff[1] - b2) / (floor if s2 < floor else s2)
        u3 = (eff[2] - b3) / (floor if s3 < floor else s3)
        u4 = (eff[3] - b4) / (floor if s4 < floor else s4)
        if safe.saturate:
            u1, u2, u3, u4 = af.clip_channels(u1, u2, u3, u4)
        cmd[0], cmd[1], cmd[2], cmd[3] = u1, u2, u3, u4
        eff[0], eff[1], eff[2], eff[3] = u1 * s1 + b1, u2 * s2 + b2, u3 * s3 + b3, u4 * s4 + b4
        return cmd

    def _spin_vectoring(self, y, ref, thrust: float) -> float:
        """With a rotor lost (torques given up, the vehicle spinning at a fixed tilt): the change
        of ``thrust`` (N) whose average over a turn pushes the vehicle towards the reference. The
        thrust's horizontal direction h (per N, from the tilt, turning with psi) averages to zero
        over a turn; thrust + dU with dU = 2 m (a . h) / |h|^2 averages to m a, where a is a PD
        law on the horizontal position (``spin_kp``, ``spin_kd``: gentle, for the little
        authority a fixed tilt leaves). dU is bounded by what the rotors allow on both sides of
        ``thrust`` (from 0 to :attr:`thrust_top`), so that the modulation leaves the average
        thrust alone."""
        phi, theta, psi = y[6], y[7], y[8]
        cph, sph, sth, cps, sps = cos(phi), sin(phi), sin(theta), cos(psi), sin(psi)
        hx = cph * sth * cps + sph * sps
        hy = cph * sth * sps - sph * cps
        h2 = hx * hx + hy * hy
        kp, kd, bound = self.safe.spin_kp, self.safe.spin_kd, min(thrust, self.thrust_top - thrust)
        if h2 < 1e-8 or bound <= 0.0:  # no tilt, or no thrust to spare: nothing to steer with
            return 0.0
        ax = ref[6] + kp * (ref[0] - y[0]) + kd * (ref[3] - y[3])
        ay = ref[7] + kp * (ref[1] - y[1]) + kd * (ref[4] - y[4])
        change = 2.0 * self.airframe.mass * (ax * hx + ay * hy) / h2
        return min(max(change, -bound), bound)

    def diagnostics(self) -> Diagnostics:
        """D_hat (m/s^2, rad/s^2) and s of each axis at the last step (:data:`LAYOUT`)."""
        values, d_hat, laws = self._diagnostics.values, self.d_hat, self.laws
        for i in range(6):
            values[i] = d_hat[i]
            values[6 + i] = laws[i].s
        return self._diagnostics
