"""Sliding surfaces and reaching laws, as per-channel laws that demand an error acceleration e''.

A channel law turns the tracking error e (and e') of one channel into the e'' that makes its
sliding variable s obey the reaching law. The cascade (quadftc.control.cascade) turns e'' into
thrust and torques. Two laws share that interface:

:class:`TerminalPPCLaw` (the paper's, eqs. 30-34 and 43-49), on the PPC transformed error eps:

    s   = eps' + b eps + c sig(eps)^(n/m)                   (fast non-singular terminal surface)
    s'  = eps'' + b eps' + c (n/m) |eps|^(n/m - 1) eps'
    s'  = -k1 s - k2 delta(s),   delta(s) = (2/pi) arctan(s)  (reaching law, sgn replaced by delta)

  so eps'' = -k1 s - k2 delta(s) - b eps' - c (n/m) |eps|^(n/m-1) eps', and e'' follows from
  eq. (16) (quadftc.control.funnel). sig(x)^p = |x|^p sign(x) keeps the sign for any n/m (the paper
  needs odd n, m for that). |eps|^(n/m - 1) is unbounded at eps = 0; it is evaluated at
  max(|eps|, eps_floor) (default 1e-6, a bound of 3.0 for n/m = 23/25).

:class:`LinearSlidingLaw` (the SMCFTC baseline): s = e' + lambda e, s' = -k1 s - k2 sw(s),
  with sw the sign function (default, the conventional law) or a saturation of width ``layer``.
"""

from __future__ import annotations

import math
from math import atan, atanh, exp

from quadftc.control.funnel import Funnel

TWO_OVER_PI = 2.0 / math.pi  #: of delta(s) = (2/pi) arctan(s), eq. (33)


class TerminalPPCLaw:
    """PPC + fast non-singular terminal sliding mode for one channel (the paper's law).

    Gains: b, c (1/s), exponent n/m in (0, 1), k1 (1/s), k2 (1/s^2 on eps).
    """

    def __init__(self, funnel: Funnel, b: float, c: float, n: int, m: int, k1: float, k2: float,
                 eps_floor: float = 1e-6):
        if not (b > 0 and c > 0 and 0 < n < m and k1 > 0 and k2 >= 0 and eps_floor > 0):
            raise ValueError("terminal law needs b, c, k1 > 0, k2 >= 0, 0 < n < m, eps_floor > 0")
        self.funnel = funnel
        self.b, self.c, self.p, self.k1, self.k2 = b, c, n / m, k1, k2
        self.eps_floor = eps_floor
        self.s = 0.0  #: sliding variable at the last call
        #: constants of accel: c n/m, -k1, eps_floor^(n/m - 1)
        self._cp, self._neg_k1, self._floor_slope = c * self.p, -k1, eps_floor ** (self.p - 1.0)
        self._k2_delta = k2 * TWO_OVER_PI  # k2 delta(s) = (2 k2/pi) arctan(s)

    def start(self, t0: float, e0: float) -> None:
        """Anchor the funnel on the initial error."""
        self.funnel.start(t0, e0)

    def accel(self, t: float, e: float, e_dot: float) -> float:
        """Error acceleration e'' demanded at time t for error e, rate e_dot.

        One pass, NLESOPPFTC's hot path (six calls a step): rho(t) of the funnel (eq. 10,
        :meth:`Funnel.bound`), its exit rule (:meth:`Funnel.exited`), the transform to eps, eps'
        (eqs. 11-15, quadftc.control.funnel), the law above, and eq. (16) solved for e''. That
        solution, ``e'' = (eps'' - chi' w)/chi + e' g + e rho''/rho - e g^2`` with g = rho'/rho, is
        computed rewritten with fewer operations (the same value up to rounding;
        tests/test_control.py holds it to those parts written plainly):

        - chi = xi/rho and chi' = xi'(v) w/rho^2 - xi rho'/rho^2 give chi' w/chi = (xi'/xi) w v' - g w,
          where v' = w/rho and xi'/xi = 1/(b - v) - 1/(v + a) (quadftc.control.funnel's xi, xi');
        - e' = w + e g turns e' g - e g^2 into g w, and rho''/rho = l^2 decay/rho = -l g;

        so ``e'' = eps'' rho/xi - (1/(b - v) - 1/(v + a)) w v' + g (2 w - l e)``, with eps' = xi v'.
        |eps|^(n/m - 1) is |eps|^(n/m)/|eps| (one power for both), eps_floor^(n/m - 1) below the floor.
        """
        f = self.funnel
        elapsed = t - f.t0
        if elapsed < 0.0:
            elapsed = 0.0
        neg_rate = f.neg_rate  # -l
        decay = f.span * exp(neg_rate * elapsed)
        rho = decay + f.rho_inf
        a, b = f.a, f.b
        v = e / rho
        inside = -a < v < b
        if not inside and f.exited(t, e):
            a, b = f.a, f.b
            decay = f.span  # anchored at t: exp(0) = 1
            rho = decay + f.rho_inf
            v = e / rho
        f.inside = inside
        if v < f.v_lo:  # clamped to the funnel: e too
            v = f.v_lo
            e = v * rho
        elif v > f.v_hi:
            v = f.v_hi
            e = v * rho
        g = neg_rate * decay / rho  # rho'/rho
        w = e_dot - e * g
        v_dot = w / rho
        low, high = v + a, b - v
        cross = 1.0 / (low * high)
        xi = f.half_sum * cross  # 0.5 (1/(v + a) + 1/(b - v)) = ((a + b)/2) / ((v + a)(b - v))
        # eps = 1/2 ln(low/high) = atanh((low - high)/(low + high)) with low - high = 2 v + a - b
        # and low + high = a + b: half the cost of log here, and the digits of a small v are kept
        spread = 2.0 * v + f.skew
        eps = atanh(spread * f.inv_sum)
        eps_dot = xi * v_dot
        if eps >= 0.0:
            size = eps
            sig = size ** self.p  # sig(eps)^(n/m)
        else:
            size = -eps
            sig = -size ** self.p
        k = self.b
        self.s = s = eps_dot + k * eps + self.c * sig
        # |eps|^(n/m - 1) = sig/eps, floored; b eps' + c (n/m) |eps|^(n/m - 1) eps' as one product
        slope = sig / eps if size >= self.eps_floor else self._floor_slope
        eps_ddot = self._neg_k1 * s - self._k2_delta * atan(s) - (k + self._cp * slope) * eps_dot
        # xi'/xi = 1/(b - v) - 1/(v + a) = ((v + a) - (b - v)) / ((v + a)(b - v)) = spread cross
        return eps_ddot * rho / xi - spread * cross * w * v_dot + g * (2.0 * w + neg_rate * e)


class LinearSlidingLaw:
    """Conventional sliding mode for one channel: s = e' + lam e (the SMCFTC baseline).

    Gains: lam (1/s), k1 (1/s), k2 (error units/s^2); ``layer`` > 0 replaces sign(s) by
    sat(s/layer) (boundary layer), 0 keeps the pure sign function.
    """

    funnel = None

    def __init__(self, lam: float, k1: float, k2: float, layer: float = 0.0):
        if not (lam > 0 and k1 > 0 and k2 >= 0 and layer >= 0):
            raise ValueError("linear sliding law needs lam, k1 > 0, k2 >= 0, layer >= 0")
        self.lam, self.k1, self.k2, self.layer = lam, k1, k2, layer
        self.s = 0.0

    def start(self, t0: float, e0: float) -> None:
        """No memory to anchor."""

    def accel(self, t: float, e: float, e_dot: float) -> float:
        """Error acceleration e'' demanded for error e, rate e_dot."""
        s = e_dot + self.lam * e
        self.s = s
        if self.layer > 0.0:
            switch = min(max(s / self.layer, -1.0), 1.0)
        else:
            switch = (s > 0.0) - (s < 0.0)
        return -self.lam * e_dot - self.k1 * s - self.k2 * switch
