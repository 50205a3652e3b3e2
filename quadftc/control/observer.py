"""The fal function (eq. 19) and the nonlinear extended state observer, one per channel (eqs. 18, 20).

Each channel is a second-order system  v' = a_known + D  where v is the measured rate (a velocity
component or an Euler-angle rate), a_known the acceleration the controller's model predicts from
its last command, and D the lumped unknown (disturbance d plus every model error; in blind mode
also the actuator faults). The observer (forward Euler, step dt):

    sigma = z1 - v,   fe = fal(sigma, alpha, h)
    z1'   = a_known + z2 - beta1 fe
    z2'   = -beta2 fe,            D_hat = z2

Correction to the printed text: the paper writes sigma = z1 - eps' (the transformed error rate)
while z1' follows the dynamics of e'; the two are inconsistent, so the observer here runs on the
physical rate, whose dynamics a_known describes exactly. D_hat then estimates D_X of eq. (29).
Linearised (eq. 25) the poles solve s^2 + beta1 lambda s + beta2 lambda = 0, lambda = h^(alpha-1)
inside |sigma| <= h. Forward Euler is stable only while dt times the fastest pole stays below
about 2, so a call with a longer dt (a slower controller) is split into sub-steps of at most
``max_step`` s, the measurement and input held: the observer then behaves the same at any rate.
"""

from __future__ import annotations

import math


def fal(sigma: float, alpha: float, h: float) -> float:
    """Eq. (19): sigma / h^(1-alpha) for |sigma| <= h, |sigma|^alpha sign(sigma) beyond."""
    if -h <= sigma <= h:
        return sigma / h ** (1.0 - alpha)
    return math.copysign(abs(sigma) ** alpha, sigma)


class NLESO:
    """Second-order NLESO for one channel. Gains beta1 (1/s), beta2 (1/s^2); alpha in (0,1); h > 0."""

    def __init__(self, beta1: float, beta2: float, alpha: float = 0.5, h: float = 0.01, max_step: float = 1e-3):
        if not (beta1 > 0 and beta2 > 0 and 0 < alpha < 1 and h > 0 and max_step > 0):
            raise ValueError("NLESO needs beta1, beta2 > 0, 0 < alpha < 1, h > 0, max_step > 0")
        self.beta1, self.beta2, self.alpha, self.h = beta1, beta2, alpha, h
        self.max_step = max_step
        self._one_step = max_step * 1.000001  #: dt up to this is one Euler step
        self._linear = h ** (1.0 - alpha)  #: fal's divisor inside |sigma| <= h
        self.z1 = 0.0  #: estimate of the rate v
        self.z2 = 0.0  #: estimate of the lumped unknown D

    def reset(self, rate: float) -> None:
        """Start from the measured rate with no disturbance estimate."""
        self.z1, self.z2 = rate, 0.0

    def update(self, dt: float, rate: float, a_known: float) -> float:
        """Advance dt (s) on the measured rate (Euler sub-steps of at most max_step); returns D_hat."""
        if dt <= self._one_step:  # the usual case: one step, fal written out
            z1, z2, h = self.z1, self.z2, self.h
            sigma = z1 - rate
            if -h <= sigma <= h:
                fe = sigma / self._linear
            elif sigma > 0.0:  # |sigma|^alpha sign(sigma) by its sign (no abs, copysign calls)
                fe = sigma ** self.alpha
            else:
                fe = -(-sigma) ** self.alpha
            self.z1 = z1 + dt * (a_known + z2 - self.beta1 * fe)
            self.z2 = z2 = z2 - dt * self.beta2 * fe
            return z2
        n = math.ceil(dt / self.max_step - 1e-6)
        h = dt / n
        alpha, width, beta1, beta2 = self.alpha, self.h, self.beta1, self.beta2
        z1, z2 = self.z1, self.z2
        for _ in range(n):
            fe = fal(z1 - rate, alpha, width)
            z1 += h * (a_known + z2 - beta1 * fe)
            z2 -= h * beta2 * fe
        self.z1, self.z2 = z1, z2
        return z2
