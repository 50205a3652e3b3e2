"""sim-vehicle's telemetry: the heartbeat and the samples (LOCAL_POSITION_NED, ATTITUDE,
ATTITUDE_QUATERNION) it sends every peer, each at its own rate, measured through the sensor faults.

:class:`Telemetry` is that part of the vehicle server (sim_vehicle.server.VehicleServer); it uses
the server's ``vehicle``, ``peers``, ``link``, ``counters``, ``signing``, ``tlog``, ``mode`` and
sample state (``measurement``, ``ned``, ``sample_ms``, ``awaiting``, ``publish_wall``).
"""

from __future__ import annotations

import time

from quadftc.common.frames import euler_to_quaternion, paper_to_ned
from quadftc.common.mavlink.codec import mavlink
from sim_vehicle.peers import Peer

LPN, ATT, ATQ = (mavlink.MAVLink_local_position_ned_message, mavlink.MAVLink_attitude_message,
                 mavlink.MAVLink_attitude_quaternion_message)


class Telemetry:
    """The heartbeat and the samples (module docstring)."""

    def heartbeat(self) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        v = self.vehicle
        status = (mavlink.MAV_STATE_FLIGHT_TERMINATION if v.crashed else
                  mavlink.MAV_STATE_EMERGENCY if v.diverged else
                  mavlink.MAV_STATE_CRITICAL if self.in_failsafe else
                  mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY)
        msg = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC, base,
                                                0 if self.mode == "lockstep" else 1, status, 3)
        self.broadcast_msg(msg)

    def publish_sample(self) -> None:
        """Measure (sensor faults apply) and send the telemetry of the current instant."""
        v = self.vehicle
        ms = int(round(v.t * 1000.0))
        self.sample_ms = ms
        self.last_publish_wall = time.monotonic()
        self.resend_wait = self.resend_interval
        if not v.measure(self.measurement):
            self.awaiting = False  # a lost sample: nothing to answer, the vehicle moves on
            return
        if self.link.active and self.link.lost("down"):
            self.counters.link_lost_down += 1
            self.awaiting = False  # lost on the way: nothing will answer it
            return
        n = self.ned
        paper_to_ned(self.measurement, n)
        k = self.counters.samples
        self.counters.samples += 1
        copies = 2 if self.link.dup and self.link.rng.random() < self.link.dup else 1
        self.counters.link_duplicated += copies - 1
        logged = [False, False, False]  # the tlog keeps one copy of each message of the sample
        quaternion = None
        budgeted = self.signing is not None  # signed frames are dear: unsigned peers get their budget's worth
        now = self.last_publish_wall
        for address, peer in self.peers.items():
            dec = peer.decimation
            lpn, att, atq = k % dec[LPN.id] == 0, k % dec[ATT.id] == 0, k % dec[ATQ.id] == 0
            if not (lpn or att or atq):
                continue
            limited = budgeted and not peer.signed
            if limited and peer.sending.level(now) <= 0.0:
                self.counters.telemetry_dropped += 1
                continue
            pack = self._packer(peer)
            parts = []
            if lpn:
                parts.append(pack(LPN, ms, n[0], n[1], n[2], n[3], n[4], n[5]))
                self._log_once(logged, 0, parts[-1])
            if att:
                parts.append(pack(ATT, ms, n[6], n[7], n[8], n[9], n[10], n[11]))
                self._log_once(logged, 1, parts[-1])
            if atq:
                if quaternion is None:
                    quaternion = euler_to_quaternion(n[6], n[7], n[8])
                q0, q1, q2, q3 = quaternion
                parts.append(pack(ATQ, ms, q0, q1, q2, q3, n[9], n[10], n[11], 0.0, 0.0, 0.0, 0.0))
                self._log_once(logged, 2, parts[-1])
            data = b"".join(parts)
            if limited:
                peer.sending.tokens -= len(data) * copies
            for _ in range(copies):
                self._send(data, address)
        self.awaiting = self.mode == "lockstep"
        if self.mode == "realtime":
            self.publish_wall[ms] = self.last_publish_wall
            if len(self.publish_wall) > 64:
                self.publish_wall.pop(next(iter(self.publish_wall)))

    @staticmethod
    def _packer(peer: Peer):
        """pack(cls, *wire values) for a peer: hand framing, or pymavlink when frames are signed."""
        if peer.hot is not None:
            return peer.hot.pack
        return lambda cls, *values: peer.enc.pack(cls(*_constructor_order(cls, values)))

    def _log_once(self, logged: list, which: int, frame: bytes) -> None:
        if self.tlog and not logged[which]:
            self.tlog.write(frame)
            logged[which] = True

    def resend_sample(self) -> None:
        """Lockstep: send the waiting sample again (a late peer or a lost datagram)."""
        n, ms = self.ned, self.sample_ms
        self.last_publish_wall = time.monotonic()
        for address, peer in self.peers.items():
            pack = self._packer(peer)
            self._send(pack(LPN, ms, n[0], n[1], n[2], n[3], n[4], n[5])
                       + pack(ATT, ms, n[6], n[7], n[8], n[9], n[10], n[11]), address)


def _constructor_order(cls, wire_values) -> list:
    """Wire-order values (arrays flattened) -> the message constructor's argument order."""
    values, i = {}, 0
    for name, length in zip(cls.ordered_fieldnames, cls.array_lengths):
        if length:
            values[name], i = list(wire_values[i:i + length]), i + length
        else:
            values[name], i = wire_values[i], i + 1
    return [values[name] for name in cls.fieldnames]
