"""Flight metrics: ITAE, RMSE, energy, funnel containment, time at saturation, divergence.

Accumulated online, one :meth:`FlightMetrics.record` per control step (rectangle rule):

- ITAE_i = integral of t |e_i| dt (t from the start of the flight), RMSE_i = sqrt(mean e_i^2);
- energy_j = integral of |U_j| dt of the command sent (N s, N m s), as Table 3's footnote b;
- funnel containment: fraction of the time with e_i strictly inside a *prescribed* funnel, the
  same for every controller (the paper's Fig. 11 draws the SMCFTC errors in the PPC bounds
  too), and the first exit time;
- time at saturation: time with the command on a channel limit;
- divergence: a non-finite value, a position error beyond ``max_position_error`` (m) or a tilt
  beyond ``max_tilt`` (rad), or a failure of the vehicle (:meth:`FlightMetrics.end`: a crash into
  the ground, a diverged state); the time it was first seen is kept and recording stops.

The errors are the metrics' own (:func:`tracking_errors`, from a state and the reference), and the
prescribed funnels are a :class:`Yardstick` of the scenario, never a controller's: every
controller is judged by the same ones.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from quadftc.common.airframe import Airframe
from quadftc.control.cascade import wrap_angle
from quadftc.control.contract import AXES
from quadftc.control.funnel import Funnel
from quadftc.common.datafiles import is_real, read_toml, shipped

ERROR_CHANNELS = AXES
INPUT_CHANNELS = ("U1", "U2", "U3", "U4")
YARDSTICK_DIR = "data/funnels"
DEFAULT_YARDSTICK = "tuned"


def tracking_errors(state, ref, attitude_target, out: list) -> None:
    """The six tracking errors (x, y, z, phi, theta, psi) of a paper-frame 12-state against the
    reference (m) and the controller's attitude target phi_d, theta_d, psi_d (rad; the yaw error
    wrapped to [-pi, pi)), as the paper defines them."""
    for i in range(3):
        out[i] = state[i] - ref[i]
    out[3] = state[6] - attitude_target[0]
    out[4] = state[7] - attitude_target[1]
    out[5] = wrap_angle(state[8] - attitude_target[2])


class YardstickError(ValueError):
    """A bad funnel yardstick; the message names the file and the field."""


@dataclass(frozen=True)
class FunnelSpec:
    """One prescribed funnel rho(t) = (rho0 - rho_inf) exp(-rate t) + rho_inf (quadftc.control.funnel):
    rho0, rho_inf in the axis' unit (m, rad), rate in 1/s, m_factor M of eq. (9)."""

    rho0: float
    rho_inf: float
    rate: float
    m_factor: float = 1.0


@dataclass(frozen=True)
class Yardstick:
    """The six prescribed funnels (x, y, z, phi, theta, psi) of funnel containment, anchored on the
    initial errors with ``init_fill`` (a mouth too narrow for e(0) is widened to put it there)."""

    name: str
    funnels: tuple[FunnelSpec, ...]
    init_fill: float = 0.9
    description: str = ""

    def to_dict(self) -> dict:
        """The document form (:func:`yardstick_from_dict` reads it back)."""
        return {"name": self.name, "description": self.description, "init_fill": self.init_fill,
                **{axis: dataclasses.asdict(f) for axis, f in zip(AXES, self.funnels)}}

    def build(self) -> list[Funnel]:
        """Fresh funnels for one flight (a funnel keeps its anchoring)."""
        return [Funnel(f.rho0, f.rho_inf, f.rate, f.m_factor, init_fill=self.init_fill) for f in self.funnels]


def yardstick_from_dict(data: dict, source: str = "<funnels>") -> Yardstick:
    """Validate a yardstick document: ``init_fill``, ``description`` and a table per axis."""
    unknown = set(data) - {"name", "description", "init_fill", *AXES}
    if unknown:
        raise YardstickError(f"{source}: unknown field(s) {sorted(unknown)}")
    specs = []
    for axis in AXES:
        table = data.get(axis)
        if not isinstance(table, dict) or set(table) - {"rho0", "rho_inf", "rate", "m_factor"}:
            raise YardstickError(f"{source}: field '{axis}' must be a table of rho0, rho_inf, rate (and m_factor)")
        try:
            spec = FunnelSpec(**{k: _positive(v, f"{source}: {axis}.{k}") for k, v in table.items()})
            Funnel(spec.rho0, spec.rho_inf, spec.rate, spec.m_factor)
        except TypeError:
            raise YardstickError(f"{source}: field '{axis}' needs rho0, rho_inf and rate") from None
        except ValueError as exc:
            raise YardstickError(f"{source}: field '{axis}': {exc}") from None
        specs.append(spec)
    fill = data.get("init_fill", 0.9)
    if isinstance(fill, bool) or not isinstance(fill, (int, float)) or not 0 < fill < 1:
        raise YardstickError(f"{source}: field 'init_fill' must lie in (0, 1), got {fill!r}")
    name = data.get("name", Path(source).stem)
    return Yardstick(str(name), tuple(specs), float(fill), str(data.get("description", "")))


def _positive(value, where: str) -> float:
    if not (is_real(value) and value > 0):  # (10**400 is below math.inf, but no float)
        raise YardstickError(f"{where}: expected a positive number, got {value!r}")
    return float(value)


def builtin_yardsticks() -> list[str]:
    return shipped(YARDSTICK_DIR)


def load_yardstick(name_or_path: str | Path = DEFAULT_YARDSTICK) -> Yardstick:
    """A shipped yardstick by name (``tuned``, ``paper``) or a TOML file by path."""
    data, source = read_toml(name_or_path, YARDSTICK_DIR, "funnel yardstick", YardstickError)
    return yardstick_from_dict({"name": Path(str(name_or_path)).stem, **data}, source)


class FlightMetrics:
    """Online accumulators of one flight."""

    def __init__(self, airframe: Airframe, funnels: list[Funnel] | None = None,
                 max_position_error: float = 50.0, max_tilt: float = math.radians(85.0)):
        self.airframe = airframe
        self.limits = (airframe.thrust_max, *airframe.torque_max)
        self.funnels = funnels
        self.max_position_error, self.max_tilt = max_position_error, max_tilt
        self.t0 = None
        self.duration = 0.0
        self.itae = [0.0] * 6
        self.sq = [0.0] * 6
        self.energy = [0.0] * 4
        self.saturation = [0.0] * 4
        self.inside = [0.0] * 6
        self.first_exit = [math.inf] * 6
        self.samples = 0
        self.diverged = False
        self.divergence_time = math.inf
        self.divergence_reason = ""

    def start(self, t0: float, errors) -> None:
        """Anchor time and the prescribed funnels on the initial errors."""
        self.t0 = t0
        if self.funnels:
            for f, e in zip(self.funnels, errors):
                f.start(t0, e)

    def record(self, t: float, dt: float, errors, command, tilt: tuple[float, float] = (0.0, 0.0)) -> bool:
        """Add one step of length dt (s); returns False once the flight has diverged."""
        if self.diverged:
            return False
        if self.t0 is None:
            self.start(t, errors)
        reason = self._divergence(errors, command, tilt)
        if reason:
            self.diverged, self.divergence_time, self.divergence_reason = True, t, reason
            return False
        rel = t - self.t0
        self.duration += dt
        self.samples += 1
        for i in range(6):
            e = abs(errors[i])
            self.itae[i] += rel * e * dt
            self.sq[i] += e * e * dt
        limits, thrust_min = self.limits, self.airframe.thrust_min
        for j in range(4):
            u = command[j]
            self.energy[j] += abs(u) * dt
            if abs(u) >= limits[j] * (1.0 - 1e-9) or (j == 0 and u <= thrust_min):
                self.saturation[j] += dt
        if self.funnels:
            for i, f in enumerate(self.funnels):
                rho = f.prescribed(t)
                if -f.a * rho < errors[i] < f.b * rho:
                    self.inside[i] += dt
                elif t < self.first_exit[i]:
                    self.first_exit[i] = t
        return True

    def end(self, t: float, reason: str) -> None:
        """Mark the flight as diverged at t (s) for a reason seen outside the metrics (the vehicle
        crashed or diverged); recording stops. A flight already diverged keeps its first reason."""
        if not self.diverged:
            self.diverged, self.divergence_time, self.divergence_reason = True, t, reason

    def _divergence(self, errors, command, tilt) -> str:
        total = errors[0] + errors[1] + errors[2] + errors[3] + errors[4] + errors[5]
        total += command[0] + command[1] + command[2] + command[3] + tilt[0] + tilt[1]
        if not math.isfinite(total):  # a NaN or an infinity anywhere makes the sum non-finite
            return "non-finite value"
        if max(abs(errors[0]), abs(errors[1]), abs(errors[2])) > self.max_position_error:
            return f"position error beyond {self.max_position_error:g} m"
        if max(abs(tilt[0]), abs(tilt[1])) > self.max_tilt:
            return f"tilt beyond {math.degrees(self.max_tilt):.0f} deg"
        return ""

    def result(self) -> dict:
        """The metrics as the JSON form of ``quadftc reproduce`` (infinities become None, and so do
        the means of a flight that recorded no step: strict JSON has no NaN)."""
        d = self.duration or math.nan

        def finite(v):
            return v if math.isfinite(v) else None

        out = {
            "itae": dict(zip(ERROR_CHANNELS, self.itae)),
            "rmse": {k: finite(math.sqrt(v / d)) for k, v in zip(ERROR_CHANNELS, self.sq)},
            "energy": dict(zip(INPUT_CHANNELS, self.energy)),
            "saturation_time": dict(zip(INPUT_CHANNELS, self.saturation)),
            "duration": self.duration,
            "diverged": self.diverged,
            "divergence_time": finite(self.divergence_time),
            "divergence_reason": self.divergence_reason,
        }
        if self.funnels:
            out["funnel_inside_fraction"] = {k: finite(v / d) for k, v in zip(ERROR_CHANNELS, self.inside)}
            out["funnel_first_exit"] = {k: finite(v) for k, v in zip(ERROR_CHANNELS, self.first_exit)}
        return out
