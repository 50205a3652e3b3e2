"""The truth-log format: the vehicle's true state as CSV (``sim-vehicle --truth-log FILE.csv``).

sim-vehicle writes it (sim_vehicle.truth_log); ground-side tools read it here, to judge a flight
by what really happened rather than by what the sensors or the autopilot believed. One row per
sample, columns :data:`COLUMNS`: simulated time t (s), position and velocity (NED, m, m/s),
attitude (ZYX, rad), body rates (FRD, rad/s), the four rotor thrusts acting (N), armed and
landed (0/1).
"""

from __future__ import annotations

COLUMNS = ("t", "north", "east", "down", "vn", "ve", "vd", "roll", "pitch", "yaw", "p", "q", "r",
           "thrust1", "thrust2", "thrust3", "thrust4", "armed", "landed")


def read_truth_log(path) -> list[dict]:
    """The rows of a truth log as dicts of floats; a partial last line (the writer was killed) is skipped."""
    rows = []
    with open(path) as fh:
        header = fh.readline().strip().split(",")
        if tuple(header) != COLUMNS:
            raise ValueError(f"{path}: not a truth log (columns {header[:4]}...)")
        for line in fh:
            values = line.strip().split(",")
            if len(values) == len(COLUMNS):
                try:
                    rows.append(dict(zip(COLUMNS, map(float, values))))
                except ValueError:
                    pass
    return rows
