"""The control math: PPC transform, fal/NLESO, sliding laws (finite differences), the cascade."""

import math
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadftc.control import nlesoppftc
from quadftc.control.funnel import Funnel
from quadftc.control.observer import NLESO, fal
from quadftc.control.sliding import TWO_OVER_PI, LinearSlidingLaw, TerminalPPCLaw
from quadftc.reference import make_trajectory
from sim_vehicle.vehicle import Vehicle


# --- PPC -----------------------------------------------------------------------------------------

def transform_error(v: float, a: float = 1.0, b: float = 1.0) -> float:
    """eps = E^-1(v) = 1/2 ln((v + a)/(b - v)) of eq. (14) for the normalised error v in (-a, b)
    (the oracle's), as 1/2 (ln(a/b) + ln(1 + v/a) - ln(1 - v/b)): a log of the quotient loses the
    digits of a small eps (the quotient rounds near 1), log1p keeps them as the law's atanh does."""
    return 0.5 * (math.log(a / b) + math.log1p(v / a) - math.log1p(-v / b))


def inverse_transform(eps: float, a: float = 1.0, b: float = 1.0) -> float:
    """v = E(eps) of eq. (12): the normalised error from the transformed one (the oracle's)."""
    ep, em = math.exp(eps), math.exp(-eps)
    return (b * ep - a * em) / (ep + em)


@settings(max_examples=300, deadline=None)
@given(v=st.floats(-0.999, 0.999), m=st.floats(0.2, 1.0))
def test_transform_and_inverse_agree(v, m):
    lo = m if v >= 0 else 1.0
    hi = 1.0 if v >= 0 else m
    v = max(min(v, hi * 0.999), -lo * 0.999)
    assert inverse_transform(transform_error(v, lo, hi), lo, hi) == pytest.approx(v, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(a=st.floats(-0.99, 0.99), b=st.floats(-0.99, 0.99))
def test_transform_is_strictly_monotone(a, b):
    lo, hi = sorted((a, b))
    if hi - lo < 1e-12:
        hi = lo + 1e-6
    assert transform_error(lo) < transform_error(hi)


def test_funnel_bound_matches_eq_11():
    f = Funnel(2.0, 0.01, 0.8)
    f.start(0.0, 0.5)
    rho, rho_d, rho_dd = f.bound(1.5)
    assert rho == pytest.approx((2.0 - 0.01) * math.exp(-1.2) + 0.01)
    assert rho_d == pytest.approx(-0.8 * (2.0 - 0.01) * math.exp(-1.2))
    assert rho_dd == pytest.approx(0.64 * (2.0 - 0.01) * math.exp(-1.2))


def sig(x: float, p: float) -> float:
    """Sign-preserving power |x|^p sign(x) (the oracle's)."""
    return math.copysign(abs(x) ** p, x)


def delta(s: float) -> float:
    """Eq. (33): the continuous switching function (2/pi) arctan(s) (the oracle's)."""
    return TWO_OVER_PI * math.atan(s)


class Transform:
    """Eqs. (11)-(16) as quadftc.control.funnel's docstring prints them, written plainly on a
    funnel (its exit rule applied as a law applies it): the oracle of TerminalPPCLaw.accel."""

    def __init__(self, f: Funnel, t: float, e: float, e_dot: float):
        rho, rho_d, rho_dd = f.bound(t)
        a, b = f.a, f.b
        v = e / rho
        inside = -a < v < b
        if not inside and f.exited(t, e):
            a, b = f.a, f.b
            rho, rho_d, rho_dd = f.bound(t)
            v = e / rho
        f.inside = inside
        v = min(max(v, -a * f.v_limit), b * f.v_limit)
        self.e = e = v * rho  #: the error used (clamped to the funnel)
        self.rho, self.rho_d, self.rho_dd = rho, rho_d, rho_dd
        self.w = w = e_dot - e * rho_d / rho
        inv_lo, inv_hi = 1.0 / (v + a), 1.0 / (b - v)
        xi = 0.5 * (inv_lo + inv_hi)
        xi_prime = 0.5 * (inv_hi * inv_hi - inv_lo * inv_lo)
        self.eps = transform_error(v, a, b)
        self.chi = xi / rho
        self.chi_dot = (xi_prime * w - xi * rho_d) / (rho * rho)
        self.eps_dot = self.chi * w

    def error_accel_terms(self, e_dot: float, eps_ddot: float) -> tuple[float, ...]:
        """The terms of eq. (16) solved for e'', whose sum is the e'' that makes eps'' equal
        ``eps_ddot``: (eps'' - chi' w)/chi, e' g, e rho''/rho, -e g^2 with g = rho'/rho."""
        e, rho = self.e, self.rho
        g = self.rho_d / rho
        return (eps_ddot - self.chi_dot * self.w) / self.chi, e_dot * g, e * self.rho_dd / rho, -e * g * g

    def error_accel(self, e_dot: float, eps_ddot: float) -> float:
        """e'' that makes eps'' equal ``eps_ddot`` (eq. 16 solved for e'')."""
        return sum(self.error_accel_terms(e_dot, eps_ddot))


def test_funnel_derivatives_match_finite_differences():
    """eps' = chi w and eps'' of eq. (17) against numerical derivatives along e(t) = 0.4 cos 3t."""
    f = Funnel(1.0, 0.1, 1.0)
    f.start(0.0, 0.4)
    e = lambda t: 0.4 * math.cos(3 * t)
    ed = lambda t: -1.2 * math.sin(3 * t)
    edd = lambda t: -3.6 * math.cos(3 * t)
    h, t = 1e-5, 0.7

    def eps_at(tt):
        x = Transform(f, tt, e(tt), ed(tt))
        return x.eps, x.eps_dot

    (em, edm), (ep, edp) = eps_at(t - h), eps_at(t + h)
    x = Transform(f, t, e(t), ed(t))
    assert x.eps_dot == pytest.approx((ep - em) / (2 * h), rel=1e-6)
    eps_ddot = (edp - edm) / (2 * h)
    # error_accel inverts eq. (17): asking for the true eps'' must give back the true e''
    assert x.error_accel(ed(t), eps_ddot) == pytest.approx(edd(t), rel=1e-5)


def test_funnel_initialisation_widens_when_error_is_at_the_mouth():
    f = Funnel(1.0, 0.01, 0.9, init_fill=0.9)
    f.start(0.0, -2.0)
    assert f.widened and f.rho0 == pytest.approx(2.0 / 0.9)
    strict = Funnel(1.0, 0.01, 0.9, init_fill=None)
    with pytest.raises(ValueError, match="outside the funnel"):
        strict.start(0.0, -1.0)


@pytest.mark.parametrize("policy", ["rebase", "clamp"])
def test_leaving_the_funnel_never_gives_nan(policy):
    law = TerminalPPCLaw(Funnel(1.0, 0.1, 1.0, on_exit=policy), b=2.0, c=1.0, n=23, m=25, k1=5.0, k2=2.0)
    f = law.funnel
    law.start(0.0, 0.0)
    assert math.isfinite(law.accel(5.0, 3.0, 10.0))  # far outside rho(5) ~ 0.1
    assert f.exits == 1 and f.first_exit == 5.0 and math.isfinite(law.s)
    if policy == "rebase":
        assert f.rho0 > 3.0 and f.t0 == 5.0
        assert f.prescribed(5.0) < 0.2  # the yardstick keeps the prescribed funnel
    else:
        x = Transform(Funnel(1.0, 0.1, 1.0, on_exit=policy), 5.0, 3.0, 10.0)
        assert x.e == pytest.approx(f.v_limit * x.rho)
        assert all(math.isfinite(v) for v in (x.eps, x.eps_dot, x.chi, x.chi_dot, x.error_accel(10.0, -1.0)))


# --- fal and NLESO -------------------------------------------------------------------------------

@pytest.mark.parametrize("alpha,h", [(0.5, 0.01), (0.25, 0.1), (0.8, 2.0)])
def test_fal_is_continuous_at_h(alpha, h):
    for sign in (1.0, -1.0):
        inside = fal(sign * h, alpha, h)
        outside = fal(sign * h * (1 + 1e-12), alpha, h)
        assert inside == pytest.approx(outside, rel=1e-9)
        assert inside == pytest.approx(sign * h ** alpha)
    assert fal(0.0, alpha, h) == 0.0
    assert fal(4 * h, alpha, h) == pytest.approx((4 * h) ** alpha)


def test_nleso_converges_to_a_constant_disturbance():
    obs = NLESO(40.0, 4000.0, 0.5, 0.01)
    obs.reset(0.0)
    v, dt, D = 0.0, 1e-3, 3.0
    for k in range(3000):
        u = -2.0 * v + math.sin(k * dt)  # some known input
        obs.update(dt, v, u)
        v += dt * (u + D)
    assert obs.z2 == pytest.approx(D, abs=1e-3)
    assert obs.z1 == pytest.approx(v, abs=1e-4)


# --- sliding laws: s' equals the reaching law (finite differences) ---------------------------------

def _double_integrator_fd(law, e0=0.6, ed0=-0.3, dt=1e-5, steps=40000):
    """Run e'' = law.accel on an exact double integrator; return max |FD(s') - reaching law|."""
    law.start(0.0, e0)
    e, ed, t = e0, ed0, 0.0
    worst, scale = 0.0, 0.0
    law.accel(t, e, ed)
    for _ in range(steps):
        s_prev = law.s
        a = law.accel(t, e, ed)
        s_now = law.s
        wanted = -law.k1 * s_now - law.k2 * (delta(s_now) if isinstance(law, TerminalPPCLaw)
                                              else math.copysign(1.0, s_now) * (s_now != 0))
        # exact integration of e'' = a over dt
        e, ed, t = e + ed * dt + 0.5 * a * dt * dt, ed + a * dt, t + dt
        law.accel(t, e, ed)
        fd = (law.s - s_now) / dt
        worst = max(worst, abs(fd - wanted))
        scale = max(scale, abs(wanted))
        law.s = s_prev
    return worst, scale


def test_terminal_ppc_law_sliding_derivative_equals_reaching_law():
    law = TerminalPPCLaw(Funnel(1.0, 0.05, 1.0), b=2.0, c=1.0, n=23, m=25, k1=5.0, k2=2.0)
    worst, scale = _double_integrator_fd(law)
    assert scale > 1.0
    assert worst < 1e-3 * scale


ROUNDING = 1e-12  #: the law against its oracle, relative to the magnitudes of the summed terms


@pytest.mark.parametrize("policy", ["rebase", "clamp"])
@settings(max_examples=60, deadline=None)
@given(samples=st.lists(st.tuples(st.floats(0.0, 0.01), st.floats(-3.0, 3.0), st.floats(-20.0, 20.0)),
                        min_size=1, max_size=40),
       m=st.sampled_from([1.0, 0.5]))
def test_terminal_ppc_law_is_the_funnel_transform_the_law_and_eq_16(policy, samples, m):
    """The law's one-pass hot path against its parts written plainly: the transform (the oracle
    above), eqs. (30)-(34) as quadftc.control.sliding's docstring prints them, eq. (16) solved.
    The law computes eq. (16) rewritten with fewer operations, so the two agree to rounding: to
    1e-12 of the sum of the magnitudes of the terms (seen: under 1e-14; a wrong or missing term is off
    by about its own size). Exits and re-anchoring are equal exactly."""
    gains = dict(b=2.0, c=1.5, n=23, m=25, k1=5.0, k2=2.0)
    law = TerminalPPCLaw(Funnel(1.0, 0.05, 1.0, m_factor=m, on_exit=policy), **gains)
    parts = Funnel(1.0, 0.05, 1.0, m_factor=m, on_exit=policy)
    law.start(0.0, samples[0][1] * 0.1)
    parts.start(0.0, samples[0][1] * 0.1)
    t = 0.0
    for dt, e, e_dot in samples:
        t += dt
        x = Transform(parts, t, e, e_dot)
        eps, eps_dot, p = x.eps, x.eps_dot, law.p
        s = eps_dot + law.b * eps + law.c * sig(eps, p)
        terminal_rate = law.c * p * max(abs(eps), law.eps_floor) ** (p - 1.0) * eps_dot
        eps_ddot = -law.k1 * s - law.k2 * delta(s) - law.b * eps_dot - terminal_rate
        terms = x.error_accel_terms(e_dot, eps_ddot)
        assert law.accel(t, e, e_dot) == pytest.approx(sum(terms), rel=0.0, abs=ROUNDING * sum(map(abs, terms)))
        assert law.s == pytest.approx(s, rel=0.0, abs=ROUNDING * (abs(eps_dot) + abs(law.b * eps) + abs(law.c * sig(eps, p))))
        f = law.funnel
        assert (f.inside, f.exits, f.first_exit, f.t0, f.rho0) == (parts.inside, parts.exits, parts.first_exit,
                                                                   parts.t0, parts.rho0)


def test_linear_law_sliding_derivative_equals_reaching_law_away_from_zero():
    law = LinearSlidingLaw(lam=2.0, k1=3.0, k2=0.5)
    worst, scale = _double_integrator_fd(law, steps=5000)  # stays on one side of s = 0
    assert scale > 1.0
    assert worst < 1e-3 * scale


def test_closed_loop_yaw_sliding_variable_follows_the_reaching_law(paper_airframe):
    """Full vehicle (RK4, 10 kHz) and NLESOPPFTC without observers: d s_psi/dt = -k1 s - k2 delta(s)."""
    cfg = replace(nlesoppftc.TUNED, observers=False)
    ctl = nlesoppftc.build(paper_airframe, cfg)
    veh = Vehicle(paper_airframe, dt=1e-4, initial_state=[1.0, 2.0, 5.0] + [0.0] * 9)
    traj = make_trajectory("paper")
    y, ref = [0.0] * 12, [0.0] * 12
    veh.measure(y)
    traj.sample(0.0, ref)
    ctl.reset(0.0, y, ref)
    law = ctl.laws[5]
    s_hist = []
    for _ in range(3000):
        veh.measure(y)
        traj.sample(veh.t, ref)
        cmd = ctl.step(veh.t, y, ref)
        s_hist.append(law.s)
        veh.set_command(*cmd)
        veh.step()
    dt = veh.dt
    checked = 0
    for k in range(200, len(s_hist) - 1):
        fd = (s_hist[k + 1] - s_hist[k]) / dt
        wanted = -law.k1 * s_hist[k] - law.k2 * delta(s_hist[k])
        if abs(wanted) > 1e-2:
            assert fd == pytest.approx(wanted, rel=2e-2, abs=2e-3)
            checked += 1
    assert checked > 100


def test_sig_preserves_sign_and_delta_is_bounded():
    assert sig(-8.0, 1 / 3) == pytest.approx(-2.0)
    assert sig(8.0, 1 / 3) == pytest.approx(2.0)
    assert abs(delta(1e9)) < 1.0 and delta(-1.0) == pytest.approx(-0.5)


def test_nleso_is_rate_independent_through_substeps():
    """A 4 ms call equals four 1 ms calls with the input held, and stays stable at fast gains."""
    a, b = NLESO(180.0, 32400.0), NLESO(180.0, 32400.0)
    a.reset(0.0)
    b.reset(0.0)
    for k in range(500):
        v = math.sin(0.01 * k)
        a.update(4e-3, v, 1.0)
        for _ in range(4):
            b.update(1e-3, v, 1.0)
    assert a.z2 == pytest.approx(b.z2, rel=1e-12)
    assert abs(a.z2) < 10.0
