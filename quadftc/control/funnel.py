"""Prescribed performance (PPC): the funnel rho(t) of eq. (10) and the error transform of eqs. (11)-(16).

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


class Funnel:
    """Performance function rho(t) = (rho0 - rho_inf) exp(-l t) + rho_inf (eq. 10) and the transform.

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
        self.start(0.0, 0.0)

    def start(self, t0: float, e0: float) -> None:
        """Anchor the funnel at time t0 (s) on the initial error e0; applies the init rule."""
        self._anchor(t0, e0)
        self.prescribed_t0, self.prescribed_rho0 = self.t0, self.rho0
        self.widened = self.rho0 != self.rho0_nominal
        self.first_exit = math.inf
        self.exits = 0
        self.inside = True
        self.rho, self.rho_dot, self.rho_ddot = self.bound(t0)
        self.eps = self.eps_dot = self.chi = self.chi_dot = self.w = 0.0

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

    def bound(self, t: float) -> tuple[float, float, float]:
        """rho, rho', rho'' at time t (s) of the funnel in force."""
        decay = (self.rho0 - self.rho_inf) * math.exp(-self.rate * max(t - self.t0, 0.0))
        return decay + self.rho_inf, -self.rate * decay, self.rate * self.rate * decay

    def prescribed(self, t: float) -> float:
        """rho(t) of the funnel prescribed at the first anchoring (for containment metrics)."""
        decay = (self.prescribed_rho0 - self.rho_inf) * math.exp(-self.rate * max(t - self.prescribed_t0, 0.0))
        return decay + self.rho_inf

    def lower(self) -> float:
        """Current lower bound of the error (after :meth:`transform`)."""
        return -self.a * self.rho

    def upper(self) -> float:
        """Current upper bound of the error (after :meth:`transform`)."""
        return self.b * self.rho

    def transform(self, t: float, e: float, e_dot: float) -> float:
        """Update eps, eps', chi, chi' for error e and its rate at time t; returns the error used.

        The returned error equals e inside the funnel and the clamped error outside it.
        """
        rho, rho_d, self.rho_ddot = self.bound(t)
        a, b = self.a, self.b
        v = e / rho
        was_inside, self.inside = self.inside, -a < v < b
        if not self.inside:
            if was_inside:
                self.exits += 1
            if t < self.first_exit:
                self.first_exit = t
            if self.on_exit == "rebase" and self.init_fill is not None:
                self._anchor(t, e)
                a, b = self.a, self.b
                rho, rho_d, self.rho_ddot = self.bound(t)
                v = e / rho
        self.rho, self.rho_dot = rho, rho_d
        lo, hi = -a * self.v_limit, b * self.v_limit
        if v < lo:
            v = lo
        elif v > hi:
            v = hi
        e = v * rho
        w = e_dot - e * rho_d / rho
        inv_lo, inv_hi = 1.0 / (v + a), 1.0 / (b - v)
        xi = 0.5 * (inv_lo + inv_hi)
        xi_prime = 0.5 * (inv_hi * inv_hi - inv_lo * inv_lo)
        self.eps = 0.5 * math.log((v + a) / (b - v))
        self.chi = xi / rho
        self.chi_dot = (xi_prime * w - xi * rho_d) / (rho * rho)
        self.eps_dot = self.chi * w
        self.w = w
        return e

    def error_accel(self, e: float, e_dot: float, eps_ddot: float) -> float:
        """e'' that makes eps'' equal ``eps_ddot`` (eq. 16 solved for e'').

        Call after :meth:`transform`, with the error it returned.
        """
        rho = self.rho
        g = self.rho_dot / rho
        return (eps_ddot - self.chi_dot * self.w) / self.chi + e_dot * g + e * self.rho_ddot / rho - e * g * g


def transform_error(v: float, a: float = 1.0, b: float = 1.0) -> float:
    """eps = E^-1(v) of eq. (14) for the normalised error v in (-a, b)."""
    return 0.5 * math.log((v + a) / (b - v))


def inverse_transform(eps: float, a: float = 1.0, b: float = 1.0) -> float:
    """v = E(eps) of eq. (12): the normalised error from the transformed one."""
    ep, em = math.exp(eps), math.exp(-eps)
    return (b * ep - a * em) / (ep + em)
