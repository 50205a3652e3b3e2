"""Prescribed performance (PPC): the funnel rho(t) of eq. (10) and the error transform of eqs. (11)-(16).

:class:`Funnel` holds a funnel (its parameters, its anchoring, its exits); the transform below is
computed, once per step and channel, by the law that owns the funnel
(quadftc.control.sliding.TerminalPPCLaw.accel, NLESOPPFTC's hot path).

With v = e/rho, the funnel is  -a < v < b  where (eq. 9) a = M, b = 1 if e(0) >= 0 and a = 1,
b = M otherwise (0 < M <= 1). The transformation E(eps) = (b e^eps - a e^-eps)/(e^eps + e^-eps)
maps R onto (-a, b) (eq. 12); its inverse (eqs. 13-14, the paper prints the a = b = 1 case) is

    eps = 1/2 ln((v + a)/(b - v)),   xi = d eps/dv = 1/2 (1/(v + a) + 1/(b - v))

and with w = e' - e rho'/rho (so v' = w/rho) and chi = xi/rho (eq. 15):

    eps'  = chi w
    eps'' = chi' w + chi (e'' - e' rho'/rho - e rho''/rho + e rho'^2/rho^2)         (eq. 16)
    chi'  = xi'(v) w/rho^2 - xi rho'/rho^2,   xi'(v) = 1/2 (1/(b - v)^2 - 1/(v + a)^2)

Safeguards (documented options):
- initialisation: if |e(0)| is at or beyond the funnel mouth, ``init_fill`` < 1 widens rho0 so
  that e(0) sits at that fraction of the bound (``init_fill=None`` refuses with ValueError);
- exit (``on_exit``): ``"rebase"`` (default) re-anchors the funnel on the current error with the
  initialisation rule (nominal mouth rho0, widened if needed) and decays again from there; ``"clamp"`` keeps the funnel and
  clamps v to ``v_limit`` of the bound, so eps stays finite but the gain xi grows by about
  1/(1 - v_limit). Either way the exit is counted (``exits``, ``first_exit``) and the prescribed
  funnel of the first anchoring stays available for metrics (:meth:`prescribed`).
"""

from __future__ import annotations

import math
from math import exp


class Funnel:
    """Performance function rho(t) = (rho0 - rho_inf) exp(-l t) + rho_inf (eq. 10), its bounds a, b and clamp of v.

    Parameters: ``rho0`` and ``rho_inf`` in the error's unit, ``rate`` l in 1/s, ``m_factor`` M
    (dimensionless), ``init_fill`` and ``v_limit`` fractions of the bound.
    """

    def __init__(self, rho0: float, rho_inf: float, rate: float, m_factor: float = 1.0,
                 init_fill: float | None = 0.9, v_limit: float = 0.995, on_exit: str = "rebase"):
        if not (rho0 > 0 and rho_inf > 0 and rate > 0 and 0 < m_factor <= 1 and 0 < v_limit < 1):
            raise ValueError("funnel needs rho0, rho_inf, rate > 0, 0 < M <= 1, 0 < v_limit < 1")
        if init_fill is not None and not 0 < init_fill < 1:
            raise ValueError("init_fill must lie in (0, 1) or be None")
        if on_exit not in ("rebase", "clamp"):
            raise ValueError(f"on_exit must be 'rebase' or 'clamp', got {on_exit!r}")
        self.on_exit = on_exit
        self.rho0_nominal, self.rho_inf, self.rate = rho0, rho_inf, rate
        self.m_factor, self.init_fill, self.v_limit = m_factor, init_fill, v_limit
        self.neg_rate, self.rate_sq = -rate, rate * rate  #: -l and l^2: rho' and rho'' per unit of decay
        #: (a + b)/2 and 1/(a + b), the same for either sign of e(0)
        self.half_sum, self.inv_sum = 0.5 * (1.0 + m_factor), 1.0 / (1.0 + m_factor)
        self._rebase = on_exit == "rebase" and init_fill is not None
        self.start(0.0, 0.0)

    def start(self, t0: float, e0: float) -> None:
        """Anchor the funnel at time t0 (s) on the initial error e0; applies the init rule."""
        self._anchor(t0, e0)
        self.prescribed_t0, self.prescribed_rho0 = self.t0, self.rho0
        self.widened = self.rho0 != self.rho0_nominal
        self.first_exit = math.inf
        self.exits = 0
        self.inside = True  #: the error was inside the funnel at the last step (exits count changes of it)

    def _anchor(self, t0: float, e0: float) -> None:
        self.t0 = t0
        if e0 >= 0:
            self.a, self.b = self.m_factor, 1.0
        else:
            self.a, self.b = 1.0, self.m_factor
        bound = self.b if e0 >= 0 else self.a
        self.rho0 = self.rho0_nominal
        if abs(e0) >= bound * self.rho0 * (self.init_fill or 1.0):
            if self.init_fill is None:
                raise ValueError(f"|e(0)| = {abs(e0):g} is outside the funnel mouth {bound * self.rho0:g}")
            self.rho0 = max(abs(e0) / (self.init_fill * bound), self.rho_inf * 1.0001)
        self.span = self.rho0 - self.rho_inf  #: rho0 - rho_inf of the funnel in force
        self.skew = self.a - self.b  #: a - b: (v + a) - (b - v) = 2 v + a - b
        self.v_lo, self.v_hi = -self.a * self.v_limit, self.b * self.v_limit  #: the clamp of v (on_exit)

    def bound(self, t: float) -> tuple[float, float, float]:
        """rho, rho', rho'' at time t (s) of the funnel in force."""
        decay = self.span * exp(self.neg_rate * max(t - self.t0, 0.0))
        return decay + self.rho_inf, self.neg_rate * decay, self.rate_sq * decay

    def prescribed(self, t: float) -> float:
        """rho(t) of the funnel prescribed at the first anchoring (for containment metrics)."""
        decay = (self.prescribed_rho0 - self.rho_inf) * math.exp(-self.rate * max(t - self.prescribed_t0, 0.0))
        return decay + self.rho_inf

    def exited(self, t: float, e: float) -> bool:
        """Count an exit of error e at time t; with ``on_exit="rebase"`` re-anchor (returns True)."""
        if self.inside:
            self.exits += 1
        if t < self.first_exit:
            self.first_exit = t
        if self._rebase:
            self._anchor(t, e)
            return True
        return False

