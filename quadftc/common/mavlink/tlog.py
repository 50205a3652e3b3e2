"""Telemetry logs (.tlog): each record is an 8-byte big-endian wall-clock time in microseconds
followed by one raw MAVLink frame, the format that pymavlink's mavlogdump.py, MAVExplorer and
QGroundControl read.

Writing never blocks the caller: records go into an in-memory buffer that a background thread
flushes to disk every ``flush_interval`` seconds (and on close), so a crash loses at most that
interval and everything already written stays readable.
"""

from __future__ import annotations

import struct
import threading
import time

_STAMP = struct.Struct(">Q")


class TlogWriter:
    def __init__(self, path, flush_interval: float = 0.25):
        self._fh = open(path, "wb")
        self._buf = bytearray()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.records = 0
        self._thread = threading.Thread(target=self._flusher, args=(flush_interval,), daemon=True, name="tlog")
        self._thread.start()

    def write(self, frame: bytes, stamp_s: float | None = None) -> None:
        """Queue one MAVLink frame with its wall-clock time (now by default)."""
        stamp = _STAMP.pack(int((time.time() if stamp_s is None else stamp_s) * 1e6))
        with self._lock:
            self._buf += stamp
            self._buf += frame
            self.records += 1

    def _drain(self) -> None:
        with self._lock:
            data, self._buf = self._buf, bytearray()
        if data:
            self._fh.write(data)
            self._fh.flush()

    def _flusher(self, interval: float) -> None:
        while not self._stop.wait(interval):
            self._drain()

    def close(self) -> None:
        if self._fh.closed:
            return
        self._stop.set()
        self._thread.join()
        self._drain()
        self._fh.close()
