"""A controller in 50 lines: the template of the contract (quadftc.control.contract).

Copy this file into your own package, rename the class, change the laws; then fly it with
``quadftc fly --controller yourpackage.module:YourClass`` (or register an entry point, see
docs/controllers.md). It flies as it is: ``--controller quadftc.control.template:PDController``.

The laws: a PD position loop gives the acceleration a_d (m/s^2, paper frame, z up); its direction
gives the attitude target (the inverse of the thrust direction, as eq. (6) of the paper) and its
size the thrust; a PD attitude loop gives the torques. No model beyond mass and inertia, no
fault tolerance.
"""

from __future__ import annotations

import math

from quadftc.control.contract import ChannelFaults, Diagnostics, DiagnosticsLayout, Panel


class PDController:
    """PD position and attitude loops; channel output U1 (N), U2..U4 (N m)."""

    configs = ("default", "soft")  #: named configurations, the default first
    #: kp (1/s^2) and kd (1/s) of the position loop, then of the attitude loop; --gains overrides them
    GAINS = {"default": {"kp": 4.0, "kd": 3.0, "kp_att": 100.0, "kd_att": 20.0},
             "soft": {"kp": 1.0, "kd": 2.0, "kp_att": 50.0, "kd_att": 14.0}}
    output = "channels"
    layout = DiagnosticsLayout((Panel("desired acceleration a_d", ("a_x", "a_y", "a_z"), "m/s^2"),))

    def __init__(self, airframe, config: str = "default", informed: bool = True, gains: dict | None = None):
        self.name, self.informed, self.airframe = "pd", informed, airframe
        values = {**self.GAINS[config], **(gains or {})}
        if set(values) != set(self.GAINS[config]):
            raise ValueError(f"pd: unknown gains {sorted(set(values) - set(self.GAINS[config]))}")
        self.kp, self.kd, self.kp_att, self.kd_att = (float(values[k]) for k in ("kp", "kd", "kp_att", "kd_att"))
        self.attitude_target = [0.0, 0.0, 0.0]  #: phi_d, theta_d, psi_d, rad
        self.command = [airframe.hover_thrust, 0.0, 0.0, 0.0]
        self._diagnostics = Diagnostics(self.layout)

    def reset(self, t: float, state, reference) -> None:
        self.attitude_target[:] = (0.0, 0.0, reference[9])

    def step(self, t: float, state, reference, faults: ChannelFaults | None = None) -> list:
        af, a, s, r = self.airframe, self._diagnostics.values, state, reference
        for i in range(3):  # position PD: a_d = X_d'' + kp (X_d - X) + kd (X_d' - X')
            a[i] = r[6 + i] + self.kp * (r[i] - s[i]) + self.kd * (r[3 + i] - s[3 + i])
        lift = max(a[2] + af.gravity, 0.1 * af.gravity)
        cps, sps = math.cos(s[8]), math.sin(s[8])
        theta_d = math.atan((a[0] * cps + a[1] * sps) / lift)
        phi_d = math.atan(math.cos(theta_d) * (a[0] * sps - a[1] * cps) / lift)
        self.attitude_target[:] = (phi_d, theta_d, r[9])
        ix, iy, iz = af.inertia
        yaw_error = math.remainder(r[9] - s[8], 2.0 * math.pi)
        cmd = self.command
        cmd[0] = af.mass * lift / max(math.cos(s[6]) * math.cos(s[7]), 0.3)
        cmd[1] = ix * (self.kp_att * (phi_d - s[6]) - self.kd_att * s[9])
        cmd[2] = iy * (self.kp_att * (theta_d - s[7]) - self.kd_att * s[10])
        cmd[3] = iz * (r[11] + self.kp_att * yaw_error + self.kd_att * (r[10] - s[11]))
        cmd[0], cmd[1], cmd[2], cmd[3] = af.clip_channels(*cmd)
        return cmd

    def diagnostics(self) -> Diagnostics:
        return self._diagnostics
