"""The only module that imports pymavlink: MAVLink 2 encoding and datagram parsing.

pymavlink is pure Python here (about 3.5 us to pack, 6 us to parse a message); both processes
parse whole datagrams and reset the parser between datagrams, so a truncated or corrupted
datagram can never poison the next one.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import struct
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402  (MAVLINK20 must be set first)
from pymavlink.generator.mavcrc import mcrf4xx, x25crc  # noqa: E402

BAD_DATA = mavlink.MAVLink_bad_data
UNKNOWN = mavlink.MAVLink_unknown
MAX_DATAGRAM = 65535
RECEIVE_SLICE = 0.02  #: s, the kernel receive timeout (SO_RCVTIMEO) of :func:`udp_socket`


def udp_socket(host: str, port: int) -> socket.socket:
    """A blocking UDP socket bound to (host, port) whose receives give up after RECEIVE_SLICE.

    One blocking recvfrom per datagram (no select, no draining EAGAIN) is what keeps a Python
    lockstep loop close to the round-trip limit of the loopback; use MSG_DONTWAIT to poll.
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((host, port))
    usec = int(RECEIVE_SLICE * 1e6)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("ll", usec // 1_000_000, usec % 1_000_000))
    return sock


def spin_receive(sock: socket.socket, seconds: float):
    """The next datagram on ``sock`` as (data, address) if one arrives within ``seconds``, watched
    without sleeping; None otherwise.

    A busy wait: a process that sleeps in the kernel is woken by the datagram at a cost of about
    7 us of loopback round trip per hop on these machines (bench/bench_lockstep.py's echoes), which a
    lockstep loop pays twice a cycle. Worth it only with a free core for each spinning process
    (``--spin-us`` of sim-vehicle and quadftc fly, off by default); give up after a peer's cycle,
    then block as usual. It watches by receiving (MSG_DONTWAIT), not by polling first: the datagram
    is read by the call that sees it, one system call sooner (about 1.5 us a hop here). An error
    the socket reports (an ICMP port unreachable) ends the wait as None too: the caller's own
    receive follows.
    """
    receive, clock = sock.recvfrom, time.monotonic
    end = clock() + seconds
    while True:
        try:
            return receive(MAX_DATAGRAM, socket.MSG_DONTWAIT)
        except BlockingIOError:
            if clock() >= end:
                return None
        except OSError:
            return None


#: messages a signing vehicle accepts unsigned (MAVLink's advice; PX4 keeps heartbeats unsigned)
UNSIGNED_OK = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
#: messages that change the vehicle, refused unsigned when a key is set
PROTECTED = frozenset({mavlink.MAVLINK_MSG_ID_PARAM_SET, mavlink.MAVLINK_MSG_ID_COMMAND_LONG,
                       mavlink.MAVLINK_MSG_ID_COMMAND_INT, mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET,
                       mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS})
_EPOCH_2015 = 1420070400  #: MAVLink signing timestamps count 10 us units from 2015-01-01 UTC
NEW_STREAM_WINDOW = 6_000_000  #: a new stream's first timestamp may lie this far (one minute) behind our clock


class SigningKeyError(ValueError):
    """A signing key file that cannot be used."""


def load_key(path) -> bytes:
    """A MAVLink 2 signing key: a file holding 64 hexadecimal digits (32 bytes), see ``quadftc keygen``."""
    try:
        text = open(path).read().strip()
    except OSError as exc:
        raise SigningKeyError(f"{path}: cannot read signing key: {exc.strerror}") from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise SigningKeyError(f"{path}: a signing key is 64 hexadecimal digits (32 bytes); make one with 'quadftc keygen'")
    return key


def signing_state(key: bytes, link_id: int = 0, accept_unsigned=None):
    """The signing state of one link for ``key``: one clock for what it sends and what it checks.

    Its clock starts now (in 10 us units since 2015) and, as the MAVLink signing rules ask, goes up
    by one for every frame signed and jumps to the timestamp of any newer correctly signed frame
    received, so a peer whose clock lags is resynchronised by the first signed frame it gets. A
    frame not newer than the last one of its stream (link id, system, component) is a replay.
    Give the same state to the :class:`Encoder` s and :class:`DatagramParser` s of one link.
    ``accept_unsigned(msg_id) -> bool`` decides which unsigned messages pass (None: none)."""
    state = mavlink.MAVLinkSigning()
    state.secret_key = key
    state.link_id = link_id
    state.sign_outgoing = True
    state.timestamp = int((time.time() - _EPOCH_2015) * 1e5)
    if accept_unsigned is not None:
        state.allow_unsigned_callback = lambda _mav, msg_id: accept_unsigned(msg_id)
    return state


def _field(value, bits: int) -> int:
    """``value`` as an unsigned integer of ``bits`` bits (a MAVLink signing field), else ValueError
    (OverflowError for an infinite number)."""
    number = int(value)
    if number != value or not 0 <= number < 1 << bits:
        raise ValueError(f"{value!r:.30} is not an integer of {bits} bits")
    return number


class SigningStore:
    """The signing clock and the last timestamp of every stream seen, kept in ``KEYFILE.timestamp``
    so that a restarted process neither signs with an older clock nor accepts frames captured
    before it stopped (the MAVLink signing rules: store the timestamp regularly, start from the
    larger of it and the system clock).

    The file is JSON, ``{"timestamp": T, "streams": [[link id, system, component, T], ...]}``
    (T in 10 us units since 2015), replaced atomically; a save merges what the file already holds
    (the larger of each value), so processes sharing a key file do not undo each other.
    """

    def __init__(self, key_path):
        self.path = f"{key_path}.timestamp"
        self.saved = None  #: (clock, number of streams) at the last save: nothing new, no write
        self.failed = ""  #: why the last save failed ('' if it did not)
        self._writer: threading.Thread | None = None

    def _read(self) -> tuple[int, dict]:
        """The stored clock and streams; SigningKeyError for a file that is not what :meth:`save`
        writes (any value out of its field's range: ids of 8 bits, timestamps of 48)."""
        try:
            with open(self.path) as f:
                document = json.load(f)
            streams = {(_field(link, 8), _field(system, 8), _field(comp, 8)): _field(ts, 48)
                       for link, system, comp, ts in document["streams"]}
            return _field(document["timestamp"], 48), streams
        except FileNotFoundError:
            return 0, {}
        except (OSError, ValueError, TypeError, KeyError, OverflowError, RecursionError) as exc:
            raise SigningKeyError(f"{self.path}: unreadable signing timestamps ({type(exc).__name__}: {exc}); restore "
                                  "it, or delete it to accept again anything signed in the last minute") from None

    def load(self, state) -> None:
        """Advance ``state`` to what was stored (raises SigningKeyError for a corrupt file)."""
        clock, streams = self._read()
        state.timestamp = max(state.timestamp, clock)
        for stream, ts in streams.items():
            state.stream_timestamps[stream] = max(ts, state.stream_timestamps.get(stream, 0))

    def save(self, state) -> bool:
        """Store ``state`` now (after any save still running); False, with the reason in
        ``failed``, if it cannot."""
        if self._writer is not None:
            self._writer.join()
        self._write(*self._snapshot(state))
        return not self.failed

    def save_in_background(self, state) -> None:
        """Store a copy of ``state`` on a thread of its own (a write and fsync take milliseconds,
        more than a control loop may wait), unless nothing changed or a save is still running."""
        if self._writer is not None and self._writer.is_alive():
            return
        snapshot = self._snapshot(state)
        if snapshot[2] == self.saved and not self.failed:
            return
        self._writer = threading.Thread(target=self._write, args=snapshot, name="signing-store", daemon=True)
        self._writer.start()

    @staticmethod
    def _snapshot(state) -> tuple:
        return state.timestamp, dict(state.stream_timestamps), (state.timestamp, len(state.stream_timestamps))

    def _write(self, clock: int, streams: dict, version: tuple) -> None:
        try:
            stored_clock, stored = self._read()
        except SigningKeyError:
            stored_clock, stored = 0, {}  # replaced by what we hold
        for stream, ts in streams.items():
            stored[stream] = max(ts, stored.get(stream, 0))
        document = {"timestamp": max(clock, stored_clock), "streams": [[*k, v] for k, v in sorted(stored.items())]}
        temporary = f"{self.path}.{os.getpid()}.tmp"
        try:
            with open(temporary, "w") as f:
                json.dump(document, f)
                f.flush()
                os.fsync(f.fileno())
            os.replace(temporary, self.path)
        except OSError as exc:
            self.failed = f"cannot store signing timestamps in {self.path}: {exc.strerror}"
            try:
                os.unlink(temporary)
            except OSError:
                pass
            return
        self.saved, self.failed = version, ""


class Encoder:
    """Packs messages from one (system, component) with its own sequence numbers; signs them with
    ``signing`` (a :func:`signing_state`, which may be shared: several encoders then sign on one
    clock) or with a state of its own for ``key``. A signing encoder cannot use :class:`HotFrames`."""

    def __init__(self, system: int, component: int, key: bytes | None = None, link_id: int = 0, signing=None):
        self.mav = mavlink.MAVLink(None, system, component)
        if signing is None and key is not None:
            signing = signing_state(key, link_id)
        self.signed = signing is not None
        if signing is not None:
            self.mav.signing = signing

    def pack(self, msg) -> bytes:
        """The frame of ``msg``; advances the sequence number (msg.pack alone does not)."""
        mav = self.mav
        frame = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        return frame


_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_BYTE = tuple(bytes((i,)) for i in range(256))  #: each CRC_EXTRA as the byte the checksum ends with
_UNWANTED = object()


def _x25(buf: bytes, initial: int) -> int:
    """pymavlink's pure-Python CRC, where fastcrc is missing (``initial`` is always 0xFFFF here)."""
    return x25crc(buf).crc


_crc16 = mcrf4xx if mcrf4xx is not None else _x25  #: CRC-16/MCRF4XX(buf, 0xFFFF) of a MAVLink frame


class HotFrames:
    """Hand-framed MAVLink 2 for the few messages of the control loop, byte for byte what
    pymavlink would send (payload truncation, sequence numbers shared with ``encoder``) at a
    fraction of its cost. Values go in and come out in wire order (``cls.ordered_fieldnames``,
    arrays flattened). Unsigned frames only: anything else is left to pymavlink.
    """

    #: per message class: (struct of the header and the whole payload, payload size, CRC_EXTRA byte)
    _layouts: dict = {}

    def __init__(self, encoder: "Encoder"):
        self.mav = encoder.mav

    def pack(self, cls, *wire_values) -> bytes:
        layout = self._layouts.get(cls)
        if layout is None:
            layout = self._layouts[cls] = (struct.Struct(_HEADER.format + cls.unpacker.format.lstrip("<")),
                                           cls.unpacker.size, _BYTE[cls.crc_extra])
        whole, size, extra = layout
        mav = self.mav
        seq, msgid = mav.seq, cls.id
        mav.seq = (seq + 1) & 0xFF
        frame = whole.pack(0xFD, size, 0, 0, seq, mav.srcSystem, mav.srcComponent, msgid & 0xFFFF, msgid >> 16,
                           *wire_values)
        if frame[-1] == 0:  # MAVLink 2 truncation: no trailing zero bytes, but at least one byte of payload
            payload = frame[10:].rstrip(b"\0") or b"\0"
            frame = _HEADER.pack(0xFD, len(payload), 0, 0, seq, mav.srcSystem, mav.srcComponent, msgid & 0xFFFF,
                                 msgid >> 16) + payload
        return frame + _CRC.pack(_crc16(frame[1:] + extra, 0xFFFF))

    @staticmethod
    def unpack(data: bytes, classes: dict):
        """[(msg id, wire values or None)] for a datagram made only of clean unsigned frames whose
        ids are keys of ``classes`` (a None class: skip that frame undecoded); None otherwise."""
        out, i, n = [], 0, len(data)
        while i < n:
            if n - i < 12 or data[i] != 0xFD or data[i + 2] != 0:
                return None
            plen = data[i + 1]
            end = i + 12 + plen
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            cls = classes.get(msgid, _UNWANTED)
            if end > n or cls is _UNWANTED:
                return None
            if cls is None:
                out.append((msgid, None))
            else:
                unpacker = cls.unpacker
                if _CRC.unpack_from(data, end - 2)[0] != _crc16(data[i + 1:end - 2] + _BYTE[cls.crc_extra], 0xFFFF):
                    return None
                if plen == unpacker.size:
                    out.append((msgid, unpacker.unpack_from(data, i + 10)))
                elif plen < unpacker.size:
                    out.append((msgid, unpacker.unpack(data[i + 10:end - 2] + bytes(unpacker.size - plen))))
                else:
                    return None
            i = end
        return out


class DatagramParser:
    """Parses one UDP datagram at a time into messages; counts what it had to drop.

    With ``wanted`` (a set of message ids), well-formed MAVLink 2 frames of other ids are skipped
    by their header alone, before any CRC or decoding: the controller decodes only the two
    messages of each sample it needs.
    """

    def __init__(self, wanted=None, signing=None):
        self.mav = mavlink.MAVLink(None, 0, 0)
        self.mav.robust_parsing = True
        self.key = None
        if signing is not None:  # shared between parsers, so a replay from another address is caught too
            self.mav.signing = signing
            self.key = signing.secret_key
        self.bad_signatures = 0  #: signed frames whose signature is wrong, dropped before pymavlink sees them
        #: how far (s) the timestamp of the last correctly signed frame refused as too old lay behind
        #: our clock (a replay, or a signer whose clock lags), None if none; the caller resets it
        self.refused_lag = None
        self.wanted = frozenset(wanted) if wanted is not None else None
        self.messages = 0  #: valid messages decoded
        self.bad = 0  #: corrupted, truncated or unparseable frames and stray bytes
        self.unknown = 0  #: frames with a message id outside the dialect
        self.skipped = 0  #: frames left undecoded because their id is not wanted

    def parse(self, data: bytes) -> list:
        """Valid messages of ``data`` (bad data and unknown ids are counted and left out)."""
        if self.key is not None:
            data = self._verified_frames(data)
        if self.wanted is not None:
            data = self._select_frames(data)
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False
        try:
            found = mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed frames even in robust mode
            self.bad += 1
            return []
        out = []
        for msg in found:
            if isinstance(msg, BAD_DATA):
                self.bad += 1
            elif isinstance(msg, UNKNOWN):
                self.unknown += 1
            else:
                out.append(msg)
        if mav.buf_len():  # a frame cut short at the end of the datagram
            self.bad += 1
        self.messages += len(out)
        return out

    def _verified_frames(self, data: bytes) -> bytes:
        """Drop signed frames with a wrong signature, and anything not cleanly framed.

        pymavlink records a stream's timestamp *before* it checks the signature, so one forged
        frame with a large timestamp would make the genuine sender's next frames look like replays.
        Checking the signature first keeps forged frames from touching that state. A correctly signed
        frame that the timestamp rules will refuse is noted in ``refused_lag`` (pymavlink counts it).
        """
        keep, i, n = [], 0, len(data)
        clock, latest = self.mav.signing.timestamp, {}  # as pymavlink will have them at each frame
        while i < n:
            if n - i < 12 or data[i] != 0xFD:
                self.bad += 1
                break
            signed = data[i + 2] & 1
            end = i + 12 + data[i + 1] + (13 if signed else 0)
            if end > n:
                self.bad += 1
                break
            if signed and hashlib.sha256(self.key + data[i:end - 6]).digest()[:6] != data[end - 6:end]:
                self.bad_signatures += 1
            else:
                if signed:
                    clock = self._note_timestamp(data, i, end, clock, latest)
                keep.append(data[i:end])
            i = end
        return b"".join(keep)

    def _note_timestamp(self, data: bytes, i: int, end: int, clock: int, latest: dict) -> int:
        """Apply the MAVLink timestamp rules to the correctly signed frame data[i:end], given our
        ``clock`` and the streams' ``latest`` timestamps of this datagram's earlier frames; note a
        refusal's lag. Returns the clock after the frame."""
        stream = (data[end - 13], data[i + 5], data[i + 6])
        ts = int.from_bytes(data[end - 12:end - 6], "little")
        last = latest.get(stream, self.mav.signing.stream_timestamps.get(stream))
        if (ts <= last) if last is not None else (ts + NEW_STREAM_WINDOW < clock):
            self.refused_lag = (clock - ts) / 1e5
            return clock
        latest[stream] = ts
        return max(clock, ts)

    def _select_frames(self, data: bytes) -> bytes:
        """The wanted frames of ``data`` (and, verbatim, anything that is not a clean v2 frame)."""
        keep, i, n, wanted = [], 0, len(data), self.wanted
        while i + 10 <= n and data[i] == 0xFD:
            end = i + 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
            if end > n:
                break
            if (data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16) in wanted:
                keep.append(data[i:end])
            else:
                self.skipped += 1
            i = end
        if i < n:
            keep.append(data[i:])  # not a clean frame: let pymavlink judge (and count) it
        return b"".join(keep)


def parse_address(text: str, default_mode: str) -> tuple[str, str, int]:
    """``udpin:HOST:PORT`` / ``udpout:HOST:PORT`` (or ``HOST:PORT``) -> (mode, host, port)."""
    if text.count(":") >= 2:
        mode, host_port = text.split(":", 1)
    else:
        mode, host_port = default_mode, text
    host, _, port = host_port.rpartition(":")
    if mode not in ("udpin", "udpout") or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"bad address '{text}': expected udpin:HOST:PORT or udpout:HOST:PORT")
    return mode, host, int(port)
