"""Telemetry logs (.tlog): each record is an 8-byte big-endian wall-clock time in microseconds
followed by one raw MAVLink frame, the format that pymavlink's mavlogdump.py, MAVExplorer and
QGroundControl read.

Writing never blocks the caller: records go into an in-memory buffer that a background thread
flushes to disk every ``flush_interval`` seconds (and on close), so a crash loses at most that
interval and everything already written stays readable. A disk that fails (full, gone) never
stops the process either (quadftc.common.lossylog): the writer warns once on stderr, and from
then on drops what it is given (``dropped`` counts the records lost, ``failed`` says why). A
disk that hangs (a write that does not return) costs bounded memory and time: beyond
``buffer_limit`` bytes waiting (BUFFER_LIMIT, 8 MiB) records are dropped and counted until the
disk takes them again, said once on stderr; close() waits ``close_timeout`` s (CLOSE_TIMEOUT)
for the write in progress, then gives up on it, counting what still waits as dropped (the hung
write itself lands if the disk ever returns it; then the thread closes the file).
"""

from __future__ import annotations

import struct
import sys
import threading
import time

from quadftc.common.lossylog import LossyLog

_STAMP = struct.Struct(">Q")
BUFFER_LIMIT = 8 << 20  #: bytes waiting for the disk beyond which records are dropped
CLOSE_TIMEOUT = 5.0  #: s close() waits for a write in progress


class TlogWriter(LossyLog):
    def __init__(self, path, flush_interval: float = 0.25, buffer_limit: int = BUFFER_LIMIT,
                 close_timeout: float = CLOSE_TIMEOUT):
        super().__init__("tlog", path)
        self._fh = open(path, "wb")
        self._buf = bytearray()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.records = 0  #: records given to write()
        self._queued = 0  #: records in the buffer
        self._behind = False  #: the buffer has reached buffer_limit (said once on stderr)
        self.buffer_limit, self.close_timeout = buffer_limit, close_timeout
        self._thread = threading.Thread(target=self._flusher, args=(flush_interval,), daemon=True, name="tlog")
        self._thread.start()

    def write(self, frame: bytes, stamp_s: float | None = None) -> None:
        """Queue one MAVLink frame with its wall-clock time (now by default)."""
        stamp = _STAMP.pack(int((time.time() if stamp_s is None else stamp_s) * 1e6))
        with self._lock:
            self.records += 1
            if self.failed or len(self._buf) >= self.buffer_limit:
                self.dropped += 1
                if not self.failed and not self._behind:
                    self._behind = True
                    print(f"tlog: {self.path}: the disk has not taken the last {self.buffer_limit} bytes; "
                          "records are dropped (and counted) until it does", file=sys.stderr, flush=True)
                return
            self._buf += stamp
            self._buf += frame
            self._queued += 1

    def _take(self) -> tuple[bytearray, int]:
        """The buffer's bytes and their count of records, leaving it empty."""
        with self._lock:
            data, self._buf = self._buf, bytearray()
            taken, self._queued = self._queued, 0
        return data, taken

    def _drain(self) -> None:
        data, taken = self._take()
        if not data:
            return
        if not self.failed:
            try:
                self._fh.write(data)
                self._fh.flush()
                return
            except OSError as exc:
                self.fail(exc)
        with self._lock:
            self.dropped += taken

    def _flusher(self, interval: float) -> None:
        """Drain every ``interval`` s; once stopped, drain what is left and close the file."""
        while not self._stop.wait(interval):
            self._drain()
        self._drain()
        self.close_file(self._fh)

    def close(self) -> None:
        """Flush what is left and close the file, waiting at most ``close_timeout`` s for a
        write in progress; never raises (a failure, a write that hung, is in ``failed``)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(self.close_timeout)
        if self._thread.is_alive():  # hung in a write: the thread closes the file if it returns
            self.fail(f"a write did not return in {self.close_timeout:g} s")
            lost = self._take()[1]
            with self._lock:
                self.dropped += lost
