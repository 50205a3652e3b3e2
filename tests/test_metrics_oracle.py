"""The flight metrics (quadftc.metrics) against closed forms and an independent implementation.

FlightMetrics integrates with the left rectangle rule, one record per step of dt. For any
integrand f sampled at t_k = k dt, sum f(t_k) dt differs from the integral over [0, T] by at most
dt times the total variation of f on [0, T] (each step's error is at most dt times f's variation
within it). Every analytic tolerance below is that bound, worked out per case; the flight is
then recomputed from its CSV log with numpy's trapezoid rule on the same samples, which differs
from the rectangle sum by at most one step of the integrand (dt max|f|).
"""

import csv
import math

import numpy as np
import pytest

from quadftc.control.funnel import Funnel
from quadftc.flight import fly
from quadftc.metrics import ERROR_CHANNELS, INPUT_CHANNELS, FlightMetrics
from quadftc.scenario import load_scenario

DT = 1e-3  #: s
T = 2.5  #: s, length of the analytic flights (not 2 s or 1.5 s, where T^2 / 2 = T or T^3 / 3)
N = int(round(T / DT))
FREQUENCY = 2.0  #: Hz of the sine signals
PERIODS = int(round(FREQUENCY * T))  #: whole periods of them in T
W = 2 * math.pi * FREQUENCY  #: rad/s


def record_flight(airframe, error_of_t, command_of_t, funnels=None, t0: float = 0.0, tilt=(0.0, 0.0)) -> dict:
    """Record N steps of the error and command signals (functions of time since t0)."""
    metrics = FlightMetrics(airframe, funnels)
    for k in range(N):
        tau = k * DT
        assert metrics.record(t0 + tau, DT, error_of_t(tau), command_of_t(tau), tilt)
    return metrics.result()


def hover(airframe):
    return lambda tau: (airframe.hover_thrust, 0.0, 0.0, 0.0)


def zeros(tau):
    return (0.0,) * 6


# --- analytic cases --------------------------------------------------------------------------------

@pytest.mark.parametrize("t0", [0.0, 7.5])
def test_itae_of_a_constant_error_is_c_t_squared_over_two(paper_airframe, t0):
    """ITAE weights |e| with the time since the start of the flight (not the clock's time):
    c T^2 / 2; the integrand c t varies by c T, so the tolerance is c T dt."""
    c = (0.3, -0.2, 1.5, 0.05, -0.1, 0.4)
    result = record_flight(paper_airframe, lambda tau: c, hover(paper_airframe), t0=t0)
    for name, ci in zip(ERROR_CHANNELS, c):
        assert result["itae"][name] == pytest.approx(abs(ci) * T * T / 2, abs=abs(ci) * T * DT)
    assert result["duration"] == pytest.approx(T)


def test_itae_of_a_ramp_error_is_t_cubed_over_three(paper_airframe):
    """e = s t: ITAE = s T^3 / 3, integrand s t^2 of variation s T^2."""
    s = 0.25
    result = record_flight(paper_airframe, lambda tau: (s * tau,) * 6, hover(paper_airframe))
    assert result["itae"]["x"] == pytest.approx(s * T ** 3 / 3, abs=s * T * T * DT)


def test_rmse_of_a_sine_is_its_amplitude_over_root_two(paper_airframe):
    """Over whole periods: a / sqrt 2; with an offset c: sqrt(c^2 + a^2/2). The integrand a^2
    (c + a sin)^2 varies by at most 2 (a + c)^2 per half period, so the mean square is within
    4 PERIODS (a + c)^2 dt / T and the RMSE within that over twice the RMSE."""
    a, c = 0.8, 0.3
    result = record_flight(paper_airframe, lambda tau: (a * math.sin(W * tau), c + a * math.sin(W * tau), 0, 0, 0, 0),
                           hover(paper_airframe))
    bound = 4 * PERIODS * (a + c) ** 2 * DT / T
    assert result["rmse"]["x"] == pytest.approx(a / math.sqrt(2), abs=bound / (2 * a / math.sqrt(2)))
    rms = math.sqrt(c * c + a * a / 2)
    assert result["rmse"]["y"] == pytest.approx(rms, abs=bound / (2 * rms))
    assert result["rmse"]["z"] == 0.0


def test_energy_and_saturated_time_of_a_known_command(paper_airframe):
    """U1 at its limit for 0.5 s, then hover; U2 a sine of 1.5 x its limit L, clipped; U3 at -L
    from 0.2 s to 0.7 s; U4 = 0. Energy: U1 16 x 0.5 + m g (T - 0.5); U2 over whole periods L T times
    the mean of |clip(1.5 sin)|, (2/pi) (1.5 (1 - cos s0) + pi/2 - s0) with s0 = asin(2/3),
    varying by 2 L per half period; U3 0.5 L. Saturated: U1 0.5 s, U2 the time with
    |sin| >= 2/3, (1 - 2 s0/pi) T, U3 0.5 s; each edge of a saturated interval costs one dt."""
    af = paper_airframe
    lim = af.torque_max

    def command(tau):
        u1 = af.thrust_max if tau < 0.5 else af.hover_thrust
        u2 = min(max(1.5 * lim[0] * math.sin(W * tau), -lim[0]), lim[0])
        u3 = -lim[1] if 0.2 <= tau < 0.7 else 0.0
        return (u1, u2, u3, 0.0)

    result = record_flight(af, zeros, command)
    energy, saturated = result["energy"], result["saturation_time"]
    assert energy["U1"] == pytest.approx(af.thrust_max * 0.5 + af.hover_thrust * (T - 0.5), abs=af.thrust_max * DT)
    s0 = math.asin(1 / 1.5)
    clipped_mean = (2 / math.pi) * (1.5 * (1 - math.cos(s0)) + (math.pi / 2 - s0))
    assert energy["U2"] == pytest.approx(lim[0] * clipped_mean * T, abs=2 * PERIODS * 2 * lim[0] * DT)
    assert energy["U3"] == pytest.approx(lim[1] * 0.5, abs=2 * lim[1] * DT)
    assert energy["U4"] == 0.0
    assert saturated["U1"] == pytest.approx(0.5, abs=DT)
    assert saturated["U2"] == pytest.approx((1 - 2 * s0 / math.pi) * T, abs=4 * PERIODS * DT)  # 4 edges a period
    assert saturated["U3"] == pytest.approx(0.5, abs=2 * DT)
    assert saturated["U4"] == 0.0


def test_zero_thrust_counts_as_saturated_at_the_lower_limit(paper_airframe):
    af = paper_airframe
    result = record_flight(af, zeros, lambda tau: (af.thrust_min if tau < 1.0 else af.hover_thrust, 0, 0, 0))
    assert result["saturation_time"]["U1"] == pytest.approx(1.0, abs=DT)


def test_containment_of_a_constant_error_in_a_shrinking_funnel(paper_airframe):
    """e = c > 0 in rho(t) = (rho0 - rho_inf) e^-lt + rho_inf leaves it when rho = c (b = 1):
    t* = ln((rho0 - rho_inf)/(c - rho_inf)) / l. Inside fraction t*/T, first exit t*, each
    within one step."""
    rho0, rho_inf, rate, c = 1.0, 0.05, 1.5, 0.3
    funnels = [Funnel(rho0, rho_inf, rate) for _ in range(6)]
    result = record_flight(paper_airframe, lambda tau: (c,) * 6, hover(paper_airframe), funnels, t0=3.0)
    t_exit = math.log((rho0 - rho_inf) / (c - rho_inf)) / rate
    assert result["funnel_inside_fraction"]["x"] == pytest.approx(t_exit / T, abs=DT / T)
    assert result["funnel_first_exit"]["x"] == pytest.approx(3.0 + t_exit, abs=DT)


def test_containment_of_a_sine_in_an_asymmetric_constant_funnel(paper_airframe):
    """A funnel of constant width 1 (rho0 = rho_inf) anchored on e(0) = 0 spans (-M, 1). For
    e = 2 sin(w t) the time inside is where -M < 2 sin < 1: per period (asin(1/2) + asin(M/2)) * 2
    / (2 pi) of it; the first exit is at asin(1/2) / w. 4 crossings a period, one dt each."""
    m_factor = 0.4
    funnels = [Funnel(1.0, 1.0, 1.0, m_factor=m_factor) for _ in range(6)]
    result = record_flight(paper_airframe, lambda tau: (2 * math.sin(W * tau),) * 6, hover(paper_airframe), funnels)
    fraction = (math.asin(0.5) + math.asin(m_factor / 2)) / math.pi
    assert result["funnel_inside_fraction"]["psi"] == pytest.approx(fraction, abs=4 * PERIODS * DT / T)
    assert result["funnel_first_exit"]["psi"] == pytest.approx(math.asin(0.5) / W, abs=DT)


def test_an_error_that_stays_inside_has_no_exit(paper_airframe):
    funnels = [Funnel(1.0, 0.5, 1.0) for _ in range(6)]
    result = record_flight(paper_airframe, lambda tau: (0.1,) * 6, hover(paper_airframe), funnels)
    assert result["funnel_inside_fraction"]["z"] == pytest.approx(1.0)
    assert result["funnel_first_exit"]["z"] is None


@pytest.mark.parametrize("tilt_deg,diverged", [(84.5, False), (85.5, True)])
def test_divergence_at_the_documented_85_degree_tilt(paper_airframe, tilt_deg, diverged):
    metrics = FlightMetrics(paper_airframe)
    ok = metrics.record(0.0, DT, (0.0,) * 6, (10.0, 0, 0, 0), (0.0, -math.radians(tilt_deg)))
    assert ok is not diverged
    assert metrics.result()["diverged"] is diverged
    if diverged:
        assert metrics.result()["divergence_reason"] == "tilt beyond 85 deg"


@pytest.mark.parametrize("errors,command,reason", [
    ((0.0, 50.5, 0, 0, 0, 0), (10.0, 0, 0, 0), "position error beyond 50 m"),
    ((0.0, 0.0, 0, math.nan, 0, 0), (10.0, 0, 0, 0), "non-finite value"),
    ((0.0,) * 6, (10.0, math.inf, 0, 0), "non-finite value"),
])
def test_divergence_reasons(paper_airframe, errors, command, reason):
    metrics = FlightMetrics(paper_airframe)
    assert metrics.record(1.0, DT, (0.0,) * 6, (10.0, 0, 0, 0))
    assert not metrics.record(1.25, DT, errors, command)
    result = metrics.result()
    assert result["divergence_reason"] == reason and result["divergence_time"] == 1.25
    assert result["duration"] == pytest.approx(DT)  # the diverged step is not integrated


# --- a logged flight, recomputed from its CSV by numpy -------------------------------------------

@pytest.fixture(scope="module", params=["nlesoppftc", "smcftc"])
def logged_flight(request, tmp_path_factory):
    """Case 3 for 10 s (its faults start at 8 s), every control step logged to CSV."""
    scenario = load_scenario("case3")
    result = fly(scenario, request.param, duration=10.0, rate_hz=1000.0, log_rate_hz=1000.0)
    path = tmp_path_factory.mktemp("flight") / f"{request.param}.csv"
    result.log.write_csv(path)
    with open(path, newline="") as fh:
        header = next(csv.reader(fh))
    assert tuple(header) == result.log.columns
    table = np.loadtxt(path, delimiter=",", skiprows=1)
    return scenario, result, {name: table[:, i] for i, name in enumerate(header)}


def _one_step_bound(f: np.ndarray, dt: float) -> float:
    """|rectangle sum - trapezoid| over the same N samples is (f_0 + f_{N-1}) dt / 2 <= dt max|f|;
    plus the float rounding of sums of 10^4 terms."""
    return dt * float(np.max(np.abs(f))) + 1e-9 * float(np.sum(np.abs(f))) * dt


def test_the_logged_errors_are_state_minus_reference(logged_flight):
    _, _, col = logged_flight
    for axis in "xyz":
        assert np.allclose(col[f"e_{axis}"], col[axis] - col[f"{axis}_d"], rtol=0, atol=1e-12)
    for angle in ("phi", "theta"):
        assert np.allclose(col[f"e_{angle}"], col[angle] - col[f"{angle}_d"], rtol=0, atol=1e-12)
    wrapped = np.angle(np.exp(1j * (col["psi"] - col["psi_d"])))
    assert np.allclose(col["e_psi"], wrapped, rtol=0, atol=1e-9)


def test_flight_metrics_agree_with_numpy_on_the_csv(logged_flight):
    scenario, result, col = logged_flight
    metrics, af = result.metrics, scenario.airframe
    t = col["t"]
    dt = float(np.median(np.diff(t)))
    assert dt == pytest.approx(1e-3) and not metrics["diverged"]
    assert metrics["duration"] == pytest.approx(len(t) * dt)
    rel = t - t[0]
    for name in ERROR_CHANNELS:
        e = np.abs(col[f"e_{name}"])
        weighted = rel * e
        assert metrics["itae"][name] == pytest.approx(np.trapezoid(weighted, t), abs=_one_step_bound(weighted, dt))
        mean_square = metrics["rmse"][name] ** 2 * metrics["duration"]
        assert mean_square == pytest.approx(np.trapezoid(e * e, t), abs=_one_step_bound(e * e, dt))
    limits = (af.thrust_max, *af.torque_max)
    for name, limit in zip(INPUT_CHANNELS, limits):
        u = col[name]
        assert metrics["energy"][name] == pytest.approx(np.trapezoid(np.abs(u), t), abs=_one_step_bound(u, dt))
        saturated = (np.abs(u) >= limit * (1 - 1e-9)) | ((u <= af.thrust_min) if name == "U1" else False)
        assert metrics["saturation_time"][name] == pytest.approx(np.trapezoid(saturated * 1.0, t), abs=dt * 1.0001)
    assert metrics["saturation_time"]["U1"] > 0.5  # the flight does exercise saturation


def test_funnel_containment_agrees_with_the_closed_form_funnel_on_the_csv(logged_flight):
    """rho(t) of eq. (10) from the configuration and the initialisation rule (e(0) at or beyond
    init_fill of the mouth widens rho0 to |e(0)| / init_fill), recomputed here, not read back."""
    scenario, result, col = logged_flight
    t = col["t"]
    dt = float(np.median(np.diff(t)))
    for name, funnel in zip(ERROR_CHANNELS, scenario.funnels.build()):
        e = col[f"e_{name}"]
        e0, m = e[0], funnel.m_factor
        lower, upper = (m, 1.0) if e0 >= 0 else (1.0, m)
        side = upper if e0 >= 0 else lower
        rho0 = funnel.rho0_nominal
        if abs(e0) >= side * rho0 * funnel.init_fill:
            rho0 = max(abs(e0) / (funnel.init_fill * side), funnel.rho_inf * 1.0001)
        rho = (rho0 - funnel.rho_inf) * np.exp(-funnel.rate * (t - t[0])) + funnel.rho_inf
        assert np.allclose(col[f"rho_{name}"], rho, rtol=1e-12, atol=0)
        inside = (-lower * rho < e) & (e < upper * rho)
        duration = result.metrics["duration"]
        fraction = np.trapezoid(inside * 1.0, t) / duration
        assert result.metrics["funnel_inside_fraction"][name] == pytest.approx(fraction, abs=1.0001 * dt / duration)
        exits = t[~inside]
        first = result.metrics["funnel_first_exit"][name]
        assert (first is None and exits.size == 0) or first == pytest.approx(exits[0], abs=1e-12)
