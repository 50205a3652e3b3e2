"""sim-vehicle's telemetry: the heartbeat and the samples (LOCAL_POSITION_NED, ATTITUDE,
ATTITUDE_QUATERNION) it sends every peer, each at its own rate, measured through the sensor faults.

:class:`Telemetry` is that part of the vehicle server (sim_vehicle.server.VehicleServer); it uses
the server's ``vehicle``, ``peers``, ``link``, ``counters``, ``signing``, ``tlog``, ``mode`` and
sample state (``measurement``, ``ned``, ``sample_ms``, ``sent_ms``, ``awaiting``, ``sample_lost``,
``publish_wall``, ``_sample_frames``).
"""

from __future__ import annotations

import time

from quadftc.common.frames import euler_to_quaternion, paper_to_ned
from quadftc.common.mavlink.codec import mavlink
from quadftc.common.mavlink.conventions import LOCKSTEP_MODE, REALTIME_MODE
from sim_vehicle.peers import Peer

LPN, ATT, ATQ = (mavlink.MAVLink_local_position_ned_message, mavlink.MAVLink_attitude_message,
                 mavlink.MAVLink_attitude_quaternion_message)
LPN_ID, ATT_ID, ATQ_ID = LPN.id, ATT.id, ATQ.id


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
                                                LOCKSTEP_MODE if self.mode == "lockstep" else REALTIME_MODE, status, 3)
        self.broadcast_msg(msg)

    def publish_sample(self) -> None:
        """Measure (sensor faults apply) and send the telemetry of the current instant.

        In lockstep the controller is waiting for this: the datagrams go out first, the books
        (counters, tlog, the real-time latency clock) are kept after them."""
        v = self.vehicle
        ms = round(v.t * 1000.0)  # an int
        self.sample_ms = ms
        self.last_publish_wall = now = time.monotonic()
        self.resend_wait = self.resend_interval
        self.awaiting = False
        self.sample_lost = True  # until sent: nothing will answer it, the vehicle moves on (after a wait, in lockstep, once the link is silent)
        if not v.measure(self.measurement):
            return  # a sensor dropout
        link = self.link
        if link.active and link.lost("down"):
            self.counters.link_lost_down += 1
            return  # lost on the way
        self.sample_lost = False
        self.sent_ms = ms
        paper_to_ned(self.measurement, self.ned)
        k = self.counters.samples
        copies = 2 if link.dup and link.rng.random() < link.dup else 1
        self._send_sample(k, ms, now, copies)
        self.counters.samples = k + 1
        self.counters.link_duplicated += copies - 1
        logged, tlog = self._sample_frames, self.tlog
        if tlog:
            for frame in logged:
                if frame is not None:
                    tlog.write(frame)
        logged[0] = logged[1] = logged[2] = None
        self.awaiting = self.mode == "lockstep"
        if self.mode == "realtime":
            self.publish_wall[ms] = now
            if len(self.publish_wall) > 64:
                self.publish_wall.pop(next(iter(self.publish_wall)))

    def _send_sample(self, k: int, ms: int, now: float, copies: int = 1) -> None:
        """Frame sample number ``k`` (time ``ms``, the measurement in ``ned``) for every peer whose
        rates (MAV_CMD_SET_MESSAGE_INTERVAL) include it this time and send it, ``copies`` times;
        an unsigned peer of a signed vehicle pays from its budget. The first frame of each
        message is kept in ``_sample_frames`` for the tlog."""
        n = self.ned
        logged = self._sample_frames
        quaternion = None
        budgeted = self.signing is not None  # signed frames are dear: unsigned peers get their budget's worth
        for address, peer in self.peers.items():
            dec = peer.decimation
            lpn, att, atq = k % dec[LPN_ID] == 0, k % dec[ATT_ID] == 0, k % dec[ATQ_ID] == 0
            if not (lpn or att or atq):
                continue
            limited = budgeted and not peer.signed
            if limited and peer.sending.level(now) <= 0.0:
                self.counters.telemetry_dropped += 1
                continue
            pack = self._packer(peer)
            data = b""
            if lpn:
                data = frame = pack(LPN, ms, n[0], n[1], n[2], n[3], n[4], n[5])
                logged[0] = logged[0] or frame
            if att:
                frame = pack(ATT, ms, n[6], n[7], n[8], n[9], n[10], n[11])
                logged[1] = logged[1] or frame
                data += frame
            if atq:
                if quaternion is None:
                    quaternion = euler_to_quaternion(n[6], n[7], n[8])
                q0, q1, q2, q3 = quaternion
                frame = pack(ATQ, ms, q0, q1, q2, q3, n[9], n[10], n[11], 0.0, 0.0, 0.0, 0.0)
                logged[2] = logged[2] or frame
                data += frame
            self._send(data, address)
            if copies == 2:
                self._send(data, address)
            if limited:
                peer.sending.tokens -= len(data) * copies

    def sample_message(self, mid: int):
        """The last sample that went out (``sent_ms``, ``ned``) as the telemetry message ``mid``
        (LOCAL_POSITION_NED, ATTITUDE or ATTITUDE_QUATERNION): MAV_CMD_REQUEST_MESSAGE's answer."""
        n, ms = self.ned, self.sent_ms
        if mid == LPN_ID:
            return LPN(ms, n[0], n[1], n[2], n[3], n[4], n[5])
        if mid == ATT_ID:
            return ATT(ms, n[6], n[7], n[8], n[9], n[10], n[11])
        return ATQ(ms, *euler_to_quaternion(n[6], n[7], n[8]), n[9], n[10], n[11], [0.0] * 4)

    @staticmethod
    def _packer(peer: Peer):
        """pack(cls, *wire values) for a peer: hand framing, or pymavlink when frames are signed."""
        if peer.hot is not None:
            return peer.hot.pack
        return lambda cls, *values: peer.enc.pack(cls(*_constructor_order(cls, values)))

    def resend_sample(self) -> None:
        """Lockstep: send the waiting sample again (a late peer or a lost datagram), to each peer
        with the messages the sample carried for it (its rates hold; not logged again)."""
        now = self.last_publish_wall = time.monotonic()
        self._send_sample(self.counters.samples - 1, self.sample_ms, now)
        logged = self._sample_frames
        logged[0] = logged[1] = logged[2] = None

def _constructor_order(cls, wire_values) -> list:
    """Wire-order values (arrays flattened) -> the message constructor's argument order."""
    values, i = {}, 0
    for name, length in zip(cls.ordered_fieldnames, cls.array_lengths):
        if length:
            values[name], i = list(wire_values[i:i + length]), i + length
        else:
            values[name], i = wire_values[i], i + 1
    return [values[name] for name in cls.fieldnames]
