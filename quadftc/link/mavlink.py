"""A MAVLink peer of a vehicle over UDP: what the controller, the demo and the tools talk through.

``VehicleLink`` binds a UDP socket on 127.0.0.1 (an ephemeral port unless told otherwise), sends
to the vehicle's address (``udpout:HOST:PORT``), and offers the few request/response exchanges a
ground-side tool needs (heartbeat wait, parameter list/set, COMMAND_LONG with ACK) on top of
non-blocking datagram reception; an exchange takes its answer only from the vehicle itself, never
from what it routes from other systems (:meth:`VehicleLink.replies`).
"""

from __future__ import annotations

import math
import select
import socket
import time

from quadftc.common.mavlink import conventions as conv
from quadftc.common.mavlink.codec import (MAX_DATAGRAM, UNSIGNED_OK, DatagramParser, Encoder, HotFrames, mavlink, parse_address,
                                 signing_state, spin_receive, udp_socket)


class LinkError(RuntimeError):
    """The vehicle did not answer as the protocol requires."""


class VehicleLink:
    """One UDP socket to one vehicle (system ``target_system``, component 1)."""

    def __init__(self, address: str, system: int = 1, component: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER,
                 mav_type: int = mavlink.MAV_TYPE_ONBOARD_CONTROLLER, target_system: int = 1, bind_host: str = "127.0.0.1",
                 key: bytes | None = None):
        mode, host, port = parse_address(address, "udpout")
        if mode != "udpout":
            raise ValueError(f"connect to a vehicle with udpout:HOST:PORT, got '{address}'")
        self.target = (host, port)
        self.target_system = target_system
        self.mav_type = mav_type
        self.sock = udp_socket(bind_host, 0)
        self.local_address = self.sock.getsockname()
        self._readable = select.poll()  #: whether a datagram waits, without receiving it
        self._readable.register(self.sock, select.POLLIN)
        #: with a key every frame we send is signed, and of the vehicle's only heartbeats may be unsigned;
        #: one signing clock for both ways, so the vehicle's signed frames resynchronise a lagging one
        signing = signing_state(key, accept_unsigned=UNSIGNED_OK.__contains__) if key else None
        self.enc = Encoder(system, component, signing=signing)
        self.hot = None if key else HotFrames(self.enc)
        self.parser = DatagramParser(signing=signing)
        #: what other addresses send is only counted: it never reaches the signing state or the caller
        self.strangers = DatagramParser(wanted=())
        self.foreign = 0  #: datagrams from addresses other than the vehicle's (counted, then dropped)
        self.datagrams = 0
        #: messages the vehicle routed from other systems that an exchange skipped (never an answer to us)
        self.foreign_messages = 0
        self.vehicle_signs = False  #: the vehicle's heartbeat was signed (known after wait_heartbeat)
        #: s to watch for a datagram without sleeping before a receive blocks (--spin-us; 0: block at once)
        self.spin = 0.0

    # -- raw I/O ----------------------------------------------------------------------------------

    def send(self, msg) -> None:
        self.send_frame(self.enc.pack(msg))

    def send_frame(self, frame: bytes) -> None:
        try:
            self.sock.sendto(frame, self.target)
        except OSError:
            pass  # the vehicle is gone; the caller notices the silence

    def receive(self, timeout: float) -> list:
        """The messages of the next datagram from the vehicle within ``timeout`` s ([] if none)."""
        data = self.receive_datagram(timeout)
        return self.parser.parse(data) if data is not None else []

    def receive_datagram(self, timeout: float) -> bytes | None:
        """The next datagram from the vehicle within ``timeout`` s, or None.

        One datagram per call: each of the vehicle's samples is one datagram, and a single
        blocking receive per sample is the cheapest loop Python can run. Datagrams from any
        other address are counted and dropped unread (a replayed signed frame from a stranger
        must not move the signing state, nor a forged sample reach the controller). Without a
        timeout an empty socket is seen by a poll, not by the exception of a failed receive (a
        third of the cost: the controller drains its socket before each answer).
        """
        deadline = time.monotonic() + timeout
        flags = socket.MSG_DONTWAIT if timeout <= 0 else 0
        spin = self.spin if not flags else 0.0
        while True:
            if flags and not self._readable.poll(0):
                return None
            try:
                received = spin_receive(self.sock, min(spin, timeout)) if spin else None
                spin = 0.0  # (once: after a foreign datagram, block)
                data, address = received or self.sock.recvfrom(MAX_DATAGRAM, flags)
            except (BlockingIOError, InterruptedError, socket.timeout):
                if flags or time.monotonic() >= deadline:
                    return None
                continue
            except OSError:
                if time.monotonic() >= deadline:
                    return None
                continue
            self.datagrams += 1
            if address != self.target:
                self.foreign += 1  # only the vehicle speaks to us; anything else is ignored
                self.strangers.parse(data)
                continue
            return data

    def replies(self, timeout: float) -> list:
        """The messages of the next datagram within ``timeout`` s that the vehicle itself sent
        (system ``target_system``, component 1). What it routes from other systems is counted
        (``foreign_messages``) and dropped: a forged PARAM_VALUE or COMMAND_ACK queued before the
        vehicle's own must not answer a request of ours."""
        replies = []
        for msg in self.receive(timeout):
            if msg.get_srcSystem() == self.target_system and msg.get_srcComponent() == 1:
                replies.append(msg)
            else:
                self.foreign_messages += 1
        return replies

    @property
    def bad_frames(self) -> int:
        """Corrupted or truncated frames received, from the vehicle or from anyone else."""
        return self.parser.bad + self.strangers.bad

    def only(self, message_ids) -> None:
        """From now on decode only these message ids (others are skipped unparsed)."""
        old = self.parser
        self.parser = DatagramParser(message_ids, signing=self.enc.mav.signing if self.enc.signed else None)
        self.parser.bad, self.parser.unknown, self.parser.messages = old.bad, old.unknown, old.messages

    def heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(self.mav_type, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                    mavlink.MAV_STATE_ACTIVE, 3))

    # -- exchanges --------------------------------------------------------------------------------

    def wait_heartbeat(self, timeout: float = 10.0):
        """Announce ourselves and wait for the vehicle's HEARTBEAT (system ``target_system``,
        component 1; the heartbeats of other systems it routes do not count); with a key, a signed one.

        A vehicle ignores a peer whose frames carry a signature it cannot verify, so with a key and
        no answer for a second we also announce ourselves unsigned (a vehicle accepts unsigned
        heartbeats): a vehicle signing with another key then shows as frames with a wrong
        signature, one that does not sign as unsigned heartbeats, and the error says which."""
        deadline = time.monotonic() + timeout
        started, next_beat, unsigned_beats = time.monotonic(), 0.0, 0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_beat:
                self.heartbeat()
                if self.enc.signed and self.datagrams == 0 and time.monotonic() - started >= 1.0:
                    self._unsigned_heartbeat()
                next_beat = time.monotonic() + 0.5
            for msg in self.replies(0.1):
                if msg.get_type() == "HEARTBEAT":
                    if self.enc.signed and not msg.get_signed():
                        unsigned_beats += 1
                        continue
                    self.vehicle_signs = bool(msg.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED)
                    return msg
        where = f"{self.target[0]}:{self.target[1]} within {timeout:g} s"
        signing = self.parser.mav.signing
        if self.enc.signed and (self.parser.bad_signatures or unsigned_beats or signing.reject_count):
            raise LinkError(f"no signed heartbeat from {where}: key mismatch, or the vehicle is not signing "
                            f"({self.parser.bad_signatures} frames with a wrong signature, {unsigned_beats} unsigned "
                            f"heartbeats, {signing.reject_count} other unsigned frames refused)")
        raise LinkError(f"no heartbeat from {where} (is sim-vehicle running there?)")

    def _unsigned_heartbeat(self) -> None:
        signing = self.enc.mav.signing
        signing.sign_outgoing = False
        try:
            self.heartbeat()
        finally:
            signing.sign_outgoing = True

    @property
    def needs_key(self) -> bool:
        """The vehicle signs its frames and we have no key: it takes no change from us."""
        return self.vehicle_signs and not self.enc.signed

    def _unanswered(self, what: str) -> LinkError:
        """The error for a request the vehicle did not answer; it names a missing key if that is why."""
        if self.needs_key:
            what += ": the vehicle signs its frames and accepts changes only signed with its key (--signing-key)"
        return LinkError(what)

    def fetch_params(self, timeout: float = 5.0) -> dict[str, float]:
        """The vehicle's whole parameter list (PARAM_REQUEST_LIST, re-sent while no PARAM_VALUE
        comes; missing ones re-read by index), so a lossy link only makes it slower."""
        request = mavlink.MAVLink_param_request_list_message(self.target_system, 1)
        self.send(request)
        values: dict[str, float] = {}
        count, deadline, last_rx = None, time.monotonic() + timeout, time.monotonic()
        while time.monotonic() < deadline:
            for msg in self.replies(0.05):
                if msg.get_type() == "PARAM_VALUE":
                    values[msg.param_id] = msg.param_value
                    count = msg.param_count
                    last_rx = time.monotonic()
            if count is not None and len(values) >= count:
                return values
            if count is None and time.monotonic() - last_rx > 0.3:  # the request (or every answer) was lost
                self.send(request)
                last_rx = time.monotonic()
            elif count is not None and time.monotonic() - last_rx > 0.3:
                known = set(values)
                for i, spec in enumerate(conv.PARAMS):
                    if spec.name not in known and i < count:
                        self.send(mavlink.MAVLink_param_request_read_message(self.target_system, 1, b"", i))
                last_rx = time.monotonic()
        raise LinkError(f"parameter list incomplete after {timeout:g} s: {len(values)} of {count}")

    def set_param(self, name: str, value: float, timeout: float = 1.0, retries: int = 3) -> float:
        """PARAM_SET and wait for the PARAM_VALUE echo; returns the value the vehicle holds."""
        for _ in range(retries):
            self.send(mavlink.MAVLink_param_set_message(self.target_system, 1, name.encode(), float(value),
                                                        mavlink.MAV_PARAM_TYPE_REAL32))
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                for msg in self.replies(0.05):
                    if msg.get_type() == "PARAM_VALUE" and msg.param_id == name:
                        return msg.param_value
        raise self._unanswered(f"no PARAM_VALUE for {name} after {retries} tries")

    def set_params(self, values: dict[str, float]) -> dict[str, float]:
        """Set several parameters; returns the values the vehicle confirmed (float32: 0.64 comes
        back as 0.6399999857), raises LinkError if the vehicle refused any."""
        confirmed, refused = {}, {}
        for name, value in values.items():
            got = confirmed[name] = self.set_param(name, value)
            if not math.isclose(got, value, rel_tol=1e-6, abs_tol=1e-9):
                refused[name] = got
        if refused:
            raise LinkError(f"vehicle refused {sorted(refused)}")
        return confirmed

    def command(self, command: int, *params: float, timeout: float = 1.0, retries: int = 3) -> int:
        """COMMAND_LONG and wait for its COMMAND_ACK; returns the MAV_RESULT."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(retries):
            self.send(mavlink.MAVLink_command_long_message(self.target_system, 1, command, attempt, *p))
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                for msg in self.replies(0.05):
                    if msg.get_type() == "COMMAND_ACK" and msg.command == command:
                        return msg.result
        raise self._unanswered(f"no COMMAND_ACK for command {command} after {retries} tries")

    def arm(self, arm: bool = True) -> None:
        result = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise LinkError(f"{'arming' if arm else 'disarming'} refused (MAV_RESULT {result})")

    def close(self) -> None:
        self.sock.close()


def ground_link(address: str, key: bytes | None = None) -> VehicleLink:
    """A link for ground tools (demo, TUI, campaigns, tests): system 255, a GCS."""
    return VehicleLink(address, system=255, component=mavlink.MAV_COMP_ID_MISSIONPLANNER, mav_type=mavlink.MAV_TYPE_GCS,
                       key=key)
