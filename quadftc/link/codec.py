"""The only module that imports pymavlink: MAVLink 2 encoding and datagram parsing.

pymavlink is pure Python here (about 3.5 us to pack, 6 us to parse a message); both processes
parse whole datagrams and reset the parser between datagrams, so a truncated or corrupted
datagram can never poison the next one.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402  (MAVLINK20 must be set first)

BAD_DATA = mavlink.MAVLink_bad_data
UNKNOWN = mavlink.MAVLink_unknown
MAX_DATAGRAM = 65535


class Encoder:
    """Packs messages from one (system, component) with its own sequence numbers."""

    def __init__(self, system: int, component: int):
        self.mav = mavlink.MAVLink(None, system, component)

    def pack(self, msg) -> bytes:
        return msg.pack(self.mav)


class DatagramParser:
    """Parses one UDP datagram at a time into messages; counts what it had to drop."""

    def __init__(self):
        self.mav = mavlink.MAVLink(None, 0, 0)
        self.mav.robust_parsing = True
        self.messages = 0  #: valid messages decoded
        self.bad = 0  #: corrupted, truncated or unparseable frames and stray bytes
        self.unknown = 0  #: frames with a message id outside the dialect

    def parse(self, data: bytes) -> list:
        """Valid messages of ``data`` (bad data and unknown ids are counted and left out)."""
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
