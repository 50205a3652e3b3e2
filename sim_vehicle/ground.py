"""The ground: a horizontal plane the vehicle rests on, lands on, or crashes into.

Paper frame, z up; the plane is at ``z = height`` (m). The contact model acts after every
integration step of :class:`sim_vehicle.vehicle.Vehicle` (docs/faults.md, "The ground"):

- above the plane the ground does nothing: the vehicle flies on eq. (1) alone;
- a step that ends at or below the plane puts the vehicle *landed*: z on the plane, velocities and
  Euler-angle rates zero, roll and pitch level; while it stays landed, x, y and yaw keep their
  values (the landing gear neither slides, spins nor tips). A landed vehicle whose thrust does not
  exceed its weight stays there; one whose thrust does rises out of the plane in its next step and
  is airborne again;
- the first contact step of an airborne vehicle is a *touchdown*, with its vertical speed (m/s,
  positive down) and tilt (rad). A touchdown faster than ``crash_speed`` or more tilted than
  ``crash_tilt`` is a *crash*.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

CRASH_SPEED = 3.0  #: m/s, default: a drop from 0.46 m; the land failsafe touches down at 0.5 m/s
CRASH_TILT = math.radians(60.0)  #: rad, default: a touchdown beyond it lands on a rotor, not the gear


@dataclass(frozen=True)
class Touchdown:
    """One touchdown: simulated time (s), vertical speed (m/s, positive down), tilt (rad), crash."""

    t: float
    speed: float
    tilt: float
    crashed: bool


@dataclass(frozen=True)
class Ground:
    """A horizontal plane at ``height`` m (paper z) with the touchdown limits of a crash."""

    height: float = 0.0  #: z of the plane, m (paper frame, z up); NED down = -height
    crash_speed: float = CRASH_SPEED  #: touchdown vertical speed above which the vehicle crashes, m/s
    crash_tilt: float = CRASH_TILT  #: touchdown tilt above which the vehicle crashes, rad

    def __post_init__(self):
        if not math.isfinite(self.height):
            raise ValueError(f"ground height must be a finite number of metres, got {self.height!r}")
        if not self.crash_speed > 0.0 or math.isinf(self.crash_speed):
            raise ValueError(f"crash speed must be a positive number of m/s, got {self.crash_speed!r}")
        if not 0.0 < self.crash_tilt <= math.pi:
            raise ValueError(f"crash tilt must lie in (0, pi] rad, got {self.crash_tilt!r}")

    def touchdown(self, t: float, s) -> Touchdown:
        """The touchdown of the 12-state ``s`` that has just reached the plane at time ``t``."""
        speed = max(-s[5], 0.0)
        tilt = math.acos(max(-1.0, min(1.0, math.cos(s[6]) * math.cos(s[7]))))
        return Touchdown(t, speed, tilt, speed > self.crash_speed or tilt > self.crash_tilt)

    def hold(self, s: list) -> None:
        """Put the 12-list state ``s`` at rest on the plane: z on it, level, still; x, y and yaw as they are."""
        s[2] = self.height
        s[3] = s[4] = s[5] = 0.0
        s[6] = s[7] = 0.0
        s[9] = s[10] = s[11] = 0.0
