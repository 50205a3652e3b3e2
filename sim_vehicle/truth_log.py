"""Writing the vehicle's true state as CSV (``sim-vehicle --truth-log FILE.csv``, the format of
quadftc.common.truthlog): what really happened, whatever the sensors and the autopilot believed.

Rows go to a buffered file that the caller flushes about once a second, so a crash or a kill
loses at most the last second and everything before stays readable.
"""

from __future__ import annotations

from quadftc.common.frames import paper_to_ned
from quadftc.common.truthlog import COLUMNS


class TruthLog:
    """Append the vehicle's true state to a CSV file."""

    def __init__(self, path):
        self.file = open(path, "w", buffering=1 << 16)
        self.file.write(",".join(COLUMNS) + "\n")
        self.ned = [0.0] * 12

    def write(self, vehicle, armed: bool) -> None:
        """One row for ``vehicle`` (sim_vehicle.vehicle.Vehicle) now."""
        n = self.ned
        paper_to_ned(vehicle.state, n)
        thr = vehicle.motor_thrust
        self.file.write(f"{vehicle.t:.6f},{n[0]:.6f},{n[1]:.6f},{n[2]:.6f},{n[3]:.5f},{n[4]:.5f},{n[5]:.5f},"
                        f"{n[6]:.6f},{n[7]:.6f},{n[8]:.6f},{n[9]:.5f},{n[10]:.5f},{n[11]:.5f},"
                        f"{thr[0]:.4f},{thr[1]:.4f},{thr[2]:.4f},{thr[3]:.4f},{int(armed)},{int(vehicle.landed)}\n")

    def flush(self) -> None:
        self.file.flush()

    def close(self) -> None:
        if not self.file.closed:
            self.file.close()

