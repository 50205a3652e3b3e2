"""The controller as a MAVLink process: telemetry in, SET_ACTUATOR_CONTROL_TARGET out.

The node answers every complete sample (a LOCAL_POSITION_NED and an ATTITUDE with the same
time_boot_ms) with one command whose time_usec echoes the sample, so the same loop serves a
lockstep vehicle (which waits for it) and a real-time one (which holds it). Time is the
vehicle's: lockstep runs as fast as the loop allows with no change here.

Fault-informed mode learns the channel fault status from the vehicle's SIM_CF* parameters (the
full list at start, then every PARAM_VALUE broadcast), the MAVLink form of Fig. 2's dashed arrow.
Diagnostics go out as DEBUG_FLOAT_ARRAY (quadftc.link.conventions.DIAG_FIELDS) at ``diag_rate``.
"""

from __future__ import annotations

import math
import time

from quadftc.control.cascade import CascadeController
from quadftc.flight import FlightLog, log_row, prescribed_funnels
from quadftc.frames import ned_to_paper
from quadftc.link import conventions as conv
from quadftc.link.codec import mavlink
from quadftc.link.mavlink import LinkError, VehicleLink
from quadftc.metrics import FlightMetrics
from quadftc.reference import Trajectory


class ControllerNode:
    """Fly ``controller`` on the vehicle behind ``link`` for ``duration`` simulated seconds."""

    def __init__(self, link: VehicleLink, controller: CascadeController, trajectory: Trajectory, duration: float,
                 config: str = "tuned", diag_rate: float = 20.0, log_rate: float = 100.0, sample_timeout: float = 5.0):
        self.link, self.ctl, self.trajectory, self.duration = link, controller, trajectory, duration
        self.diag_rate, self.log_rate, self.sample_timeout = diag_rate, log_rate, sample_timeout
        self.funnels = prescribed_funnels(config)
        self.metrics = FlightMetrics(controller.airframe, self.funnels)
        self.log = FlightLog()
        self.params: dict[str, float] = {}
        self.limits = (1.0, 1.0, 1.0, 1.0)
        self.fault_windows = [None] * 4
        self.position = self.attitude = None
        self.samples = 0
        self.last_ms = -1
        self.bad_samples = 0  #: samples with a non-finite value, skipped
        self.first_period = 1e-3

    def setup(self, heartbeat_timeout: float = 10.0, arm: bool = True) -> None:
        """Wait for the vehicle, read its limits and fault parameters, arm it."""
        self.link.wait_heartbeat(heartbeat_timeout)
        self.params = self.link.fetch_params()
        try:
            self.limits = tuple(self.params[n] for n in ("QF_THR_MAX", "QF_TRQ_ROLL", "QF_TRQ_PITCH", "QF_TRQ_YAW"))
        except KeyError as exc:
            raise LinkError(f"the vehicle does not publish {exc.args[0]}: not a quadftc sim-vehicle?") from None
        if not all(v > 0 and math.isfinite(v) for v in self.limits):
            raise LinkError(f"the vehicle publishes unusable limits {self.limits}")
        self.fault_windows = conv.channel_fault_windows(self._fault_values())
        if arm:
            self.link.arm(True)

    def _fault_values(self) -> dict[str, float]:
        values = conv.default_values()
        values.update({k: v for k, v in self.params.items() if k in values})
        return values

    def run(self) -> dict:
        """Fly; returns the metrics (the same form as ``quadftc reproduce``)."""
        ctl, link = self.ctl, self.link
        y, ref, tau, bias = [0.0] * 12, [0.0] * 12, [0.0] * 4, [0.0] * 4
        ned, controls = [0.0] * 12, [0.0] * 8
        t0 = t_prev = None
        log_every = diag_every = 1
        next_beat = last_sample_wall = time.monotonic()
        while True:
            now = time.monotonic()
            if now >= next_beat:
                link.heartbeat()
                next_beat = now + 1.0
            if now - last_sample_wall > self.sample_timeout:
                raise LinkError(f"no telemetry from the vehicle for {self.sample_timeout:g} s")
            for msg in link.receive(0.2):
                kind = msg.get_type()
                if kind == "LOCAL_POSITION_NED":
                    self.position = msg
                elif kind == "ATTITUDE":
                    self.attitude = msg
                elif kind == "PARAM_VALUE":
                    self.params[msg.param_id] = msg.param_value
                    if msg.param_id.startswith("SIM_CF"):
                        self.fault_windows = conv.channel_fault_windows(self._fault_values())
                    continue
                else:
                    continue
                pos, att = self.position, self.attitude
                if pos is None or att is None or pos.time_boot_ms != att.time_boot_ms or att.time_boot_ms <= self.last_ms:
                    continue
                ms = att.time_boot_ms
                self.last_ms = ms
                last_sample_wall = time.monotonic()
                ned[0], ned[1], ned[2], ned[3], ned[4], ned[5] = pos.x, pos.y, pos.z, pos.vx, pos.vy, pos.vz
                ned[6], ned[7], ned[8] = att.roll, att.pitch, att.yaw
                ned[9], ned[10], ned[11] = att.rollspeed, att.pitchspeed, att.yawspeed
                if not all(math.isfinite(v) for v in ned):
                    self.bad_samples += 1
                    continue
                ned_to_paper(ned, y)
                t = ms / 1000.0
                self.trajectory.sample(t, ref)
                if t0 is None:
                    t0 = t_prev = t
                    period = 1.0 / self.params.get("QF_TLM_HZ", 1000.0)
                    log_every = max(1, int(round(1.0 / (self.log_rate * period))))
                    diag_every = max(1, int(round(1.0 / (self.diag_rate * period)))) if self.diag_rate > 0 else 0
                    ctl.reset(t, y, ref)
                    self.metrics.start(t, ctl.error)
                    self.first_period = period
                if t >= t0 + self.duration - 1e-9:
                    return self.metrics.result()
                for i, window in enumerate(self.fault_windows):
                    if window is None:
                        tau[i] = bias[i] = 0.0
                    else:
                        tau[i] = min(max(window[0](t), 0.0), 1.0)
                        bias[i] = window[1](t)
                cmd = ctl.step(t, y, ref, tau, bias)
                conv.normalise_command(cmd[0], cmd[1], cmd[2], cmd[3], self.limits, controls)
                link.send(mavlink.MAVLink_set_actuator_control_target_message(ms * 1000, conv.CONTROL_GROUP,
                                                                              link.target_system, 1, controls))
                dt = t - t_prev if t > t_prev else self.first_period
                t_prev = t
                k = self.samples
                self.samples += 1
                if not self.metrics.record(t, dt, ctl.error, cmd, (y[6], y[7])):
                    return self.metrics.result()
                if k % log_every == 0:
                    self.log.rows.append(log_row(t, y, ref, ctl, self.funnels))
                if diag_every and k % diag_every == 0:
                    self.send_diagnostics(ms, t)

    def send_diagnostics(self, ms: int, t: float) -> None:
        ctl = self.ctl
        rho = [f.prescribed(t) for f in self.funnels]
        data = [*ctl.error, *rho, *(law.s for law in ctl.laws), *ctl.d_hat, *ctl.attitude_target, *ctl.command]
        data += [0.0] * (58 - len(data))
        self.link.send(mavlink.MAVLink_debug_float_array_message(ms * 1000, conv.DIAG_NAME.encode(), 1, data))

    def finish(self) -> None:
        """Disarm (best effort) and close the link."""
        try:
            self.link.arm(False)
        except LinkError:
            pass
        self.link.close()
