"""Writing the vehicle's true state as CSV (``sim-vehicle --truth-log FILE.csv``, the format of
quadftc.common.truthlog): what really happened, whatever the sensors and the autopilot believed.

Rows go to a buffered file that the caller flushes about once a second, so a crash or a kill
loses at most the last second and everything before stays readable. A disk that fails (full,
gone) never stops the vehicle (quadftc.common.lossylog): the log warns once on stderr, closes
the file, and from then on counts the rows it drops (``dropped``: those it still buffered and
every later one; ``failed`` says why), which sim-vehicle's stats line reports.
"""

from __future__ import annotations

from quadftc.common.frames import paper_to_ned
from quadftc.common.lossylog import LossyLog
from quadftc.common.truthlog import COLUMNS


class TruthLog(LossyLog):
    """Append the vehicle's true state to a CSV file."""

    def __init__(self, path):
        super().__init__("truth log", path)
        self.file = open(path, "w", buffering=1 << 16)
        self.unflushed = 0  #: rows written since the last flush (lost with the buffer if the disk fails)
        self.ned = [0.0] * 12
        self._put(",".join(COLUMNS) + "\n")

    def write(self, vehicle, armed: bool) -> None:
        """One row for ``vehicle`` (sim_vehicle.vehicle.Vehicle) now."""
        if self.failed:
            self.dropped += 1
            return
        n = self.ned
        paper_to_ned(vehicle.state, n)
        thr = vehicle.motor_thrust
        self.unflushed += 1
        self._put(f"{vehicle.t:.6f},{n[0]:.6f},{n[1]:.6f},{n[2]:.6f},{n[3]:.5f},{n[4]:.5f},{n[5]:.5f},"
                  f"{n[6]:.6f},{n[7]:.6f},{n[8]:.6f},{n[9]:.5f},{n[10]:.5f},{n[11]:.5f},"
                  f"{thr[0]:.4f},{thr[1]:.4f},{thr[2]:.4f},{thr[3]:.4f},{int(armed)},{int(vehicle.landed)}\n")

    def _put(self, text: str) -> None:
        """``text`` into the file's buffer (which writes to disk when full)."""
        try:
            self.file.write(text)
        except OSError as exc:
            self._lose(exc)

    def _lose(self, exc: OSError) -> None:
        """The disk failed: the log stops, with the rows still buffered."""
        self.fail(exc)
        self.dropped += self.unflushed
        self.unflushed = 0
        self.close_file(self.file)

    def flush(self) -> None:
        if self.failed:
            return
        try:
            self.file.flush()
            self.unflushed = 0
        except OSError as exc:
            self._lose(exc)

    def close(self) -> None:
        """Flush and close; never raises (a failure is in ``failed``)."""
        if not self.file.closed:
            self.flush()
            self.close_file(self.file)
