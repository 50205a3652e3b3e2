"""Telemetry logs (.tlog): each record is an 8-byte big-endian wall-clock time in microseconds
followed by one raw MAVLink frame, the format that pymavlink's mavlogdump.py, MAVExplorer and
QGroundControl read.

Writing never blocks the caller: records go into an in-memory buffer that a background thread
flushes to disk every ``flush_interval`` seconds (and on close), so a crash loses at most that
interval and everything already written stays readable. A disk that fails (full, gone) never
stops the process either: the writer warns once on stderr, and from then on drops what it is
given (``dropped`` counts the records lost, ``failed`` says why), so the buffer stays bounded.
"""

from __future__ import annotations

import struct
import sys
import threading
import time

_STAMP = struct.Struct(">Q")


class TlogWriter:
    def __init__(self, path, flush_interval: float = 0.25):
        self._fh = open(path, "wb")
        self._buf = bytearray()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.records = 0  #: records given to write()
        self.dropped = 0  #: records lost to a failed write (and every record given after it)
        self.failed = ""  #: why the log stopped ('' while it writes): the first error of the disk
        self._drained = 0  #: records taken out of the buffer so far
        self._path = path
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
            taken, self._drained = self.records - self._drained, self.records
        if not data:
            return
        if not self.failed:
            try:
                self._fh.write(data)
                self._fh.flush()
                return
            except OSError as exc:
                self._fail(exc)
        self.dropped += taken

    def _fail(self, exc: OSError) -> None:
        """The disk failed: say so once, on stderr."""
        if not self.failed:
            self.failed = f"{self._path}: {exc.strerror or exc}"
            print(f"tlog: cannot write {self.failed}; the log stops here, further records are dropped",
                  file=sys.stderr, flush=True)

    def _flusher(self, interval: float) -> None:
        while not self._stop.wait(interval):
            self._drain()

    def close(self) -> None:
        """Flush what is left and close the file; never raises (a failure is in ``failed``)."""
        if self._fh.closed:
            return
        self._stop.set()
        self._thread.join()
        self._drain()
        try:
            self._fh.close()
        except OSError as exc:  # (the file is closed all the same)
            self._fail(exc)
