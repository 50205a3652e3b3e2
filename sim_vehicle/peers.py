"""sim-vehicle's peers: the links it serves, what each may cost, and the routing between them.

Every peer (a controller, a GCS, the TUI, an ``--out`` target) has its own sequence numbers and
telemetry rates (:class:`Peer`). A message not addressed to the vehicle is forwarded to every
other peer, as an autopilot does, within the sender's forwarding budget and only if the sender
may claim its (system, component). Answers to a peer's requests are paid from its reply budget.
:class:`Routing` is the part of the vehicle server (sim_vehicle.server.VehicleServer) that sends,
admits peers and routes; it uses the server's ``sock``, ``peers``, ``id_owners``, ``counters``,
``signing``, ``payer``, ``system``, ``component`` and ``tlog``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from quadftc.common.mavlink.codec import DatagramParser, Encoder, HotFrames, mavlink

PEER_TIMEOUT = 5.0  #: s of silence after which a peer stops receiving telemetry
PEER_IDLE = 2.0  #: s of silence after which an unsigned peer of a full signed vehicle may be replaced
FORWARD_RATE = 500.0  #: messages per second one peer may have routed to the others (a flood is not amplified)
FORWARD_BURST = 1000.0
#: bytes per second a peer's requests may cost in answers (a whole parameter list is about 8 kB
#: unsigned, 11 kB signed), and the burst; on a signed vehicle an unsigned peer's telemetry draws
#: from the same budget, and a key holder has none (it is not limited)
REPLY_RATE = 10240.0
REPLY_BURST = 32768.0
ID_HOLD = 2.0  #: s: the (system, component) a peer uses stays its own until it has been silent this long
MAX_PEERS = 32
UNSIGNED_SLOTS = 8  #: of a signed vehicle's MAX_PEERS, the most unsigned peers may hold (the rest: key holders)
TELEMETRY_IDS = (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                 mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)


@dataclass
class TokenBucket:
    """``rate`` units per second, at most ``burst`` held; :meth:`level` refills it to now."""

    rate: float
    burst: float
    tokens: float = math.inf
    time: float = 0.0

    def level(self, now: float) -> float:
        """The units available at wall time ``now`` (s, monotonic); take them from ``tokens``."""
        self.tokens = min(self.burst, self.tokens + (now - self.time) * self.rate)
        self.time = now
        return self.tokens


@dataclass
class Peer:
    """One link. Like an autopilot's channel it has its own sequence numbers (``enc``), so a peer
    can count what it lost, and its own telemetry rates."""

    address: tuple
    enc: Encoder
    parser: DatagramParser = field(default_factory=DatagramParser)
    last_rx: float = 0.0
    pinned: bool = False  #: an --out target: never expires
    told_lag: float = -math.inf  #: wall time it was last told why its signed frames are refused
    hot: HotFrames | None = None  #: hand framing of the sample messages, with ``enc``'s sequence
    #: messages this peer may still have routed to the others
    forwarding: TokenBucket = field(default_factory=lambda: TokenBucket(FORWARD_RATE, FORWARD_BURST))
    #: bytes its requests may still cost in answers (and, unsigned on a signed vehicle, in telemetry)
    sending: TokenBucket = field(default_factory=lambda: TokenBucket(REPLY_RATE, REPLY_BURST))
    signed: bool = False  #: it has sent a correctly signed message (a holder of the key)
    #: samples between two of each telemetry message for this peer (MAV_CMD_SET_MESSAGE_INTERVAL
    #: is per link, as in ArduPilot: a TUI can slow its own stream without slowing the controller's)
    decimation: dict = field(default_factory=lambda: {mid: 1 for mid in TELEMETRY_IDS})


class Routing:
    """Sending to peers, admitting them, routing between them (module docstring)."""

    def _new_peer(self, address, parser: DatagramParser | None = None, pinned: bool = False) -> Peer:
        enc = Encoder(self.system, self.component, signing=self.signing)  # own sequence numbers, one clock
        return Peer(address, enc, parser or DatagramParser(signing=self.signing), pinned=pinned,
                    hot=None if self.key else HotFrames(enc))

    def send_msg(self, msg, address, log: bool = True) -> bool:
        """Pack ``msg`` with the sequence numbers of the peer at ``address`` and send it, charged to
        the peer being answered (``payer``); False, and not packed, once that peer's budget is spent."""
        payer = self.payer
        if payer is not None and payer.sending.tokens <= 0.0:
            self.counters.replies_dropped += 1
            return False
        frame = self.peers[address].enc.pack(msg)
        if payer is not None:
            payer.sending.tokens -= len(frame)
        if log and self.tlog:
            self.tlog.write(frame)
        self._send(frame, address)
        return True

    def broadcast_msg(self, msg) -> None:
        """Send ``msg`` to every peer (logged once)."""
        for k, address in enumerate(list(self.peers)):
            self.send_msg(msg, address, log=k == 0)

    def _send(self, data: bytes, address) -> None:
        try:
            self.sock.sendto(data, address)
        except OSError:
            pass  # a peer that went away (ICMP unreachable) must not stop the vehicle

    def broadcast(self, data: bytes, exclude=None) -> None:
        for address in self.peers:
            if address != exclude:
                self._send(data, address)

    def send_statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO, address=None) -> None:
        """STATUSTEXT to one peer, or to all."""
        msg = mavlink.MAVLink_statustext_message(severity, text[:50].encode())
        if address is None:
            self.broadcast_msg(msg)
        else:
            self.send_msg(msg, address)

    def _admit(self, address, parser: DatagramParser, signed: bool) -> Peer | None:
        """A new peer, or None if there is no room for it. When the table is full, the unsigned peer
        heard from longest ago makes room. On a signed vehicle key holders are never evicted, unsigned
        peers hold at most UNSIGNED_SLOTS slots, and an unsigned newcomer only replaces an unsigned
        peer silent for PEER_IDLE s (so squatters can neither take a key holder's slot nor churn the
        table to renew their budgets). On an unsigned vehicle anyone may connect: a newcomer always
        gets the slot of the peer heard from longest ago."""
        unsigned = [p for p in self.peers.values() if not p.pinned and not p.signed]
        restricted = self.signing is not None and not signed
        if len(self.peers) >= MAX_PEERS or (restricted and len(unsigned) >= UNSIGNED_SLOTS):
            victim = min(unsigned, key=lambda p: p.last_rx, default=None)
            if victim is None or (restricted and time.monotonic() - victim.last_rx < PEER_IDLE):
                return None
            del self.peers[victim.address]
            self.counters.peers_evicted += 1
        peer = self.peers[address] = self._new_peer(address, parser)
        peer.signed = signed
        return peer

    def _tell_lag(self, peer: Peer, lag: float) -> None:
        """Tell a key holder (at most once a second) that its correctly signed frames are refused for
        their timestamp: a replay, or a clock more than a minute behind ours (MAVLink's limit for a
        new stream). Our signed STATUSTEXT carries our clock, which a MAVLink signer adopts."""
        if peer.last_rx - peer.told_lag >= 1.0:
            peer.told_lag = peer.last_rx
            self.send_statustext(f"signing: timestamp {lag:.0f} s behind, refused", mavlink.MAV_SEVERITY_WARNING,
                                 peer.address)

    def route(self, msg, address) -> None:
        """Forward ``msg`` to every other peer, at most FORWARD_RATE messages per second per sender,
        and only if its sender may claim its (system, component)."""
        peer = self.peers[address]
        now = time.monotonic()
        if peer.forwarding.level(now) < 1.0:
            self.counters.forward_dropped += 1
            return
        peer.forwarding.tokens -= 1.0
        if not self._claim_ids(msg, address, now):
            self.counters.spoofed_ids += 1
            return
        self.counters.forwarded += 1
        self.broadcast(msg.get_msgbuf(), exclude=address)

    def _claim_ids(self, msg, address, now: float) -> bool:
        """Whether the peer at ``address`` may send as ``msg``'s (system, component), which it then
        holds: never the vehicle's own; not ids another peer used less than ID_HOLD s ago (unless
        this message is signed and that peer never signed). Without a key ids prove nothing, but
        the first live user keeps them, so nobody else can pass for the vehicle or the controller."""
        ids = (msg.get_srcSystem(), msg.get_srcComponent())
        if ids == (self.system, self.component):
            return False
        owner = self.id_owners.get(ids)
        if owner is not None and owner != address:
            holder = self.peers.get(owner)
            if holder is not None and now - holder.last_rx < ID_HOLD and (holder.signed or not msg.get_signed()):
                return False
        self.id_owners[ids] = address
        return True

    def expire_peers(self, now: float) -> None:
        """Forget peers silent for PEER_TIMEOUT s (not --out targets) and ids held by nobody alive."""
        stale = [a for a, p in self.peers.items() if not p.pinned and now - p.last_rx > PEER_TIMEOUT]
        for address in stale:
            del self.peers[address]
        released = [ids for ids, a in self.id_owners.items() if a not in self.peers or now - self.peers[a].last_rx > ID_HOLD]
        for ids in released:
            del self.id_owners[ids]
