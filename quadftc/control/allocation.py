"""Rotor-level control allocation with saturation: roll/pitch first, then thrust, then yaw.

The cascade asks for four channel values U1 (N) and U2..U4 (N m). Rotors that each give only
0..T_max N cannot produce every combination, and clipping each channel on its own (or each rotor
after the mixer, as the vehicle does) lets a yaw demand take thrust and roll/pitch away, or a
torque demand take away the thrust that holds the vehicle up. :class:`RotorAllocator` finds rotor
thrusts T_i in [0, T_max,i] that give up the demands in a strict order of priority:

1. **roll and pitch** (U2, U3). If the pair is not attainable with any thrust and yaw, it is
   scaled down along its own direction to the edge of the attainable set; then each axis is
   raised back towards its own demand as far as the other allows (so an axis the rotors cannot
   serve in one direction, such as negative pitch with rotor 1 of the "+" frame lost, does not
   take the other axis down with it). For the healthy "+" frame this is clipping each axis to
   +-L T_max.
2. **collective thrust** (U1): the demand clamped to the range that some yaw torque allows with
   (1) kept.
3. **yaw** (U4): the demand clamped to the range that keeps (1) and (2).

The result is what the rotors produce through the mixer (eq. 2); it equals the demand whenever
the demand is feasible.

Why this order. The attitude loop is the inner loop: a vehicle that loses roll/pitch authority
loses its thrust direction, and with it the position loop. Yaw is last because psi does not
enter the thrust direction and because yaw is expensive: with C_d/C_t = 0.024 m the 0.19 N m
that the `paper-motors` rotors can give at most needs two rotors at 4 N and two at 0. This is
the order of PX4's multicopter allocation, ``ControlAllocationSequentialDesaturation``
(PX4-Autopilot, src/modules/control_allocator/ControlAllocation/): ``mixAirmodeRP`` mixes roll,
pitch and thrust without yaw and desaturates along the thrust vector; ``mixYaw`` then adds yaw and
desaturates along the yaw vector; the default ``mixAirmodeDisabled`` (MC_AIRMODE 0) never raises
thrust for roll/pitch but reduces roll, then pitch, instead. Differences here: each stage is
solved exactly (a 1-D range, not PX4's gain-and-half-gain passes); roll/pitch are served with
thrust and yaw free (as airmode RP/RPY), and thrust with yaw free, so thrust is never lowered to
keep a yaw torque, where PX4 first fixes yaw at 0 and later lets yaw use 15 % above the top of
the range before lowering thrust.

Rotor loss. :meth:`RotorAllocator.set_rotor_max` lowers a rotor's limit (a known loss of
effectiveness) or sets it to 0 (rotor lost). Nothing else changes: with three rotors left, stages
1 and 2 use up every degree of freedom, so yaw is given up entirely and the yaw torque is what
thrust, roll and pitch leave (the relaxed hover of Mueller and D'Andrea, ICRA 2014; Sun et al.
2020).

:meth:`RotorAllocator.allocate` works on plain floats and fills caller-given lists; the set-up
(:class:`RotorAllocator`, :meth:`~RotorAllocator.set_rotor_max`) is not for the hot path.
"""

from __future__ import annotations

import math

from quadftc.common.airframe import Airframe
from quadftc.common.datafiles import is_real

_TINY = 1e-12  #: coefficients below this (N per N, N per N m) count as zero


class AllocationError(ValueError):
    """A rotor limit or an airframe that this allocator cannot use."""


class RotorAllocator:
    """Prioritised allocation of U1..U4 to the four rotors of ``airframe`` (module docstring).

    ``rotor_max`` (4 values, N) defaults to the airframe's ``motor_thrust_max`` for every rotor;
    an airframe with channel limits only needs it given.
    """

    def __init__(self, airframe: Airframe, rotor_max=None):
        if rotor_max is None:
            if airframe.motor_thrust_max is None:
                raise AllocationError(f"airframe '{airframe.name}': no per-motor limit (motor_thrust_max) to allocate against")
            rotor_max = (airframe.motor_thrust_max,) * 4
        if len(rotor_max) != 4:
            raise AllocationError(f"rotor_max needs 4 values, got {len(rotor_max)}")
        self.mixer = airframe.mixer
        p = airframe.unmixer  # row i: rotor i; column j: channel j
        self._thrust = tuple(p[i][0] for i in range(4))  #: N of each rotor per N of U1
        self._roll = tuple(p[i][1] for i in range(4))  #: N per N m of U2
        self._pitch = tuple(p[i][2] for i in range(4))  #: N per N m of U3
        self._yaw = tuple(p[i][3] for i in range(4))  #: N per N m of U4
        self.rotor_max = [_limit(v) for v in rotor_max]  #: N, upper bound of each rotor (0: lost)
        self._halfplanes: tuple = ()
        self._update_attainable()
        # scratch for the thrust stage (bounds on yaw of the form a + b U1)
        self._lower_a, self._lower_b = [0.0] * 4, [0.0] * 4
        self._upper_a, self._upper_b = [0.0] * 4, [0.0] * 4

    def set_rotor_max(self, index: int, thrust_max: float) -> None:
        """Set the upper bound of rotor ``index`` (0..3) to ``thrust_max`` N; 0 means lost."""
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < 4:
            raise AllocationError(f"rotor index must be 0..3, got {index!r}")
        self.rotor_max[index] = _limit(thrust_max)
        self._update_attainable()

    def _update_attainable(self) -> None:
        """Half-planes n_r U2 + n_p U3 <= h whose intersection is the attainable roll/pitch set.

        With U1 and U4 free that set is the zonotope sum_i [0, T_max,i] g_i, g_i = rotor i's
        column of the roll and pitch rows of the mixer. Its edges are normal to the g_i; h is the
        support function sum_i max(0, n . g_i) T_max,i. The axis normals are added so that a
        degenerate set (rotors lost) is still bounded; they are supporting, so they cut nothing.
        """
        rows = self.mixer
        gens = [(rows[1][i] * self.rotor_max[i], rows[2][i] * self.rotor_max[i]) for i in range(4)]
        normals = [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)]
        for gr, gp in gens:
            if abs(gr) + abs(gp) > _TINY:
                normals += [(-gp, gr), (gp, -gr)]
        self._halfplanes = tuple((nr, np_, sum(max(0.0, nr * gr + np_ * gp) for gr, gp in gens))
                                 for nr, np_ in normals)

    def allocate(self, demand: list, thrusts: list) -> None:
        """Allocate the 4-list ``demand`` (U1 in N, U2..U4 in N m) to the rotors.

        Fills ``thrusts`` with T_1..T_4 (N, each in [0, rotor_max]) and overwrites ``demand`` with
        what those thrusts produce through the mixer (eq. 2).
        """
        top = self.rotor_max
        u2, u3 = demand[1], demand[2]
        # 1. roll and pitch: scale into the attainable set, then raise each axis back
        scale = 1.0
        for nr, np_, h in self._halfplanes:
            a = nr * u2 + np_ * u3
            if a > h:
                scale = min(scale, h / a)
        roll, pitch = scale * u2, scale * u3
        lo, hi = -math.inf, math.inf
        for nr, np_, h in self._halfplanes:
            lo, hi = _clip(lo, hi, nr, h - np_ * pitch)
        if lo <= hi:
            roll = min(max(u2, lo), hi)
        lo, hi = -math.inf, math.inf
        for nr, np_, h in self._halfplanes:
            lo, hi = _clip(lo, hi, np_, h - nr * roll)
        if lo <= hi:
            pitch = min(max(u3, lo), hi)
        base = thrusts  # scratch: rotor thrusts of what is allocated so far
        cr, cp, ct, cy = self._roll, self._pitch, self._thrust, self._yaw
        for i in range(4):
            base[i] = cr[i] * roll + cp[i] * pitch
        # 2. thrust: rotor i needs 0 <= base_i + U1 ct_i + U4 cy_i <= top_i for some U4; as bounds
        # on U4 these are a + b U1, and U1 is feasible while every lower bound is below every upper
        la, lb, ua, ub = self._lower_a, self._lower_b, self._upper_a, self._upper_b
        lo, hi = -math.inf, math.inf
        for i in range(4):
            w = cy[i]
            if abs(w) <= _TINY:  # yaw does not move this rotor: a direct bound on U1
                lo, hi = _clip(lo, hi, -ct[i], base[i])
                lo, hi = _clip(lo, hi, ct[i], top[i] - base[i])
                la[i] = ua[i] = lb[i] = ub[i] = math.nan
                continue
            at_zero, at_top = -base[i] / w, (top[i] - base[i]) / w
            slope = -ct[i] / w
            if w > 0.0:
                la[i], ua[i] = at_zero, at_top
            else:
                la[i], ua[i] = at_top, at_zero
            lb[i] = ub[i] = slope
        for i in range(4):
            if la[i] != la[i]:  # nan: no yaw bound from this rotor
                continue
            for j in range(4):
                if ua[j] == ua[j]:
                    lo, hi = _clip(lo, hi, lb[i] - ub[j], ua[j] - la[i])
        thrust = min(max(demand[0], lo), hi) if lo <= hi else 0.5 * (lo + hi)
        # 3. yaw in what is left
        lo, hi = -math.inf, math.inf
        for i in range(4):
            base[i] += ct[i] * thrust
            lo, hi = _clip(lo, hi, -cy[i], base[i])
            lo, hi = _clip(lo, hi, cy[i], top[i] - base[i])
        yaw = min(max(demand[3], lo), hi) if lo <= hi else 0.5 * (lo + hi)
        for i in range(4):
            thrusts[i] = min(max(base[i] + cy[i] * yaw, 0.0), top[i])
        for r in range(4):
            row = self.mixer[r]
            demand[r] = row[0] * thrusts[0] + row[1] * thrusts[1] + row[2] * thrusts[2] + row[3] * thrusts[3]


def _limit(value) -> float:
    if not (is_real(value) and value >= 0.0):  # (math.isfinite(10**400) raises OverflowError)
        raise AllocationError(f"a rotor limit must be a finite number >= 0 N, got {value!r}")
    return float(value)


def _clip(lo: float, hi: float, a: float, b: float) -> tuple[float, float]:
    """[lo, hi] intersected with {x : a x <= b}; with a ~ 0 the constraint does not involve x."""
    if a > _TINY:
        return lo, min(hi, b / a)
    if a < -_TINY:
        return max(lo, b / a), hi
    return lo, hi
