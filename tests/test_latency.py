"""Latency compensation (quadftc.latency): the state predictor, the sample-age meter, and case 3
flown over a slow lossy link in lockstep (SIM_LINK_* faults, seeded) at 250 and 100 Hz."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

from quadftc.common.airframe import load_airframe
from quadftc.common.model import RigidBody
from quadftc.latency import ClockSync, SampleAge, StatePredictor, link_horizon

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import latency as bench  # noqa: E402  (bench/latency.py: the flights of the table in docs/robustness.md)

AF = load_airframe("paper")
HOVER = (AF.hover_thrust, 0.0, 0.0, 0.0)
LEVEL = (0.0, 0.0, 0.0)


def rest(z: float = 1.0) -> list:
    return [0.0, 0.0, z] + [0.0] * 9


def test_a_command_in_flight_acts_from_its_send_time_plus_the_horizon():
    """At rest and hovering, 10 N more thrust sent H/2 before the sample acts over the last half of
    the horizon only: the predicted climb rate is dU1/m * H/2 (drag makes it a hair less)."""
    horizon, period = 0.05, 0.004
    for sent_before, acting in ((horizon / 2, horizon / 2), (horizon, horizon), (0.0, 0.0)):
        p = StatePredictor(AF, horizon, period, residual_tau=0.0)
        p.reset(0.0, rest(), HOVER, LEVEL)
        if sent_before:
            p.push(1.0 - sent_before, (AF.hover_thrust + 10.0, 0.0, 0.0, 0.0), LEVEL)
        out = [0.0] * 12
        p.predict(1.0, rest(), out)
        assert out[5] == pytest.approx(10.0 / AF.mass * acting, rel=0.02, abs=1e-9)
        assert out[2] == pytest.approx(1.0 + 0.5 * 10.0 / AF.mass * acting ** 2, rel=0.02)


def test_the_prediction_follows_the_model_under_a_sequence_of_commands():
    """Roll torques sent every 4 ms: the prediction over 50 ms equals the model integrated finely
    (RK4 at 0.1 ms) under the same commands, each from its send time + 50 ms."""
    horizon, period = 0.05, 0.004
    p = StatePredictor(AF, horizon, period, residual_tau=0.0)
    start = rest()
    p.reset(0.0, start, HOVER, LEVEL)
    sends = [0.004 * k for k in range(1, 25)]  # 4 ms .. 96 ms
    torque = {t: 0.02 * math.sin(40.0 * t) for t in sends}
    for t in sends:
        p.push(t, (AF.hover_thrust, torque[t], 0.0, 0.0), (t, 0.0, 0.0))  # its send time as its target
    t_now = 0.1
    out = [0.0] * 12
    p.predict(t_now, start, out)
    body, s, tau, h = RigidBody(AF), list(start), t_now, 1e-4
    while tau < t_now + horizon - 1e-12:
        acting = [t for t in sends if t + horizon <= tau + 1e-9]
        u2 = torque[acting[-1]] if acting else 0.0
        body.rk4_step(s, h, AF.hover_thrust, u2, 0.0, 0.0, 0.0, (0.0,) * 6)
        tau += h
    assert out[9] == pytest.approx(s[9], rel=0.02, abs=1e-4)  # roll rate
    assert out[6] == pytest.approx(s[6], rel=0.03, abs=1e-5)  # roll angle
    assert p.target_at(t_now) == pytest.approx([0.048, 0.0, 0.0])  # the command acting now was sent at 48 ms
    assert p.target_at(0.095) == pytest.approx([0.044, 0.0, 0.0])


def _reference_roll(commands, start, t_now, horizon, h=2.5e-4):
    """The state at t_now + horizon from ``start`` at t_now, integrated by RK4 in steps of h under
    ``commands`` [(acting time, roll torque)] in send order: at each instant the command with the
    latest acting time at or before it acts (of two together, the later sent), as the vehicle's
    queue of delayed commands applies them; also that command's index at t_now."""
    def acting(tau):
        due = [(acts, k) for k, (acts, _) in enumerate(commands) if acts <= tau + 1e-9]
        return max(due)[1] if due else None

    body, s, tau = RigidBody(AF), list(start), t_now
    while tau < t_now + horizon - 1e-12:
        k = acting(tau)
        body.rk4_step(s, h, AF.hover_thrust, commands[k][1] if k is not None else 0.0, 0.0, 0.0, 0.0, (0.0,) * 6)
        tau += h
    return s, acting(t_now)


def test_a_horizon_that_changes_leaves_the_commands_in_flight_their_acting_times():
    """A roll torque every 4 ms; the horizon goes 50 -> 10 ms at 48 ms (the new commands act before
    the last ones sent under 50 ms, which act later and take over again) and -> 30 ms at 72 ms. At
    every step the prediction equals the model integrated finely under each command from its send
    time plus the horizon it was sent with, and the attitude target acting is that command's."""
    period = 0.004
    p = StatePredictor(AF, 0.05, period, max_step=1e-5, residual_tau=0.0, max_horizon=0.1)  # fine: no Euler error
    start = rest()
    p.reset(0.0, start, HOVER, LEVEL)
    commands, horizons, out = [], {0.048: 0.01, 0.072: 0.03}, [0.0] * 12
    for k in range(1, 31):
        t = period * k
        p.set_horizon(horizons.get(round(t, 3), p.horizon))
        p.predict(t, start, out)
        s, acting = _reference_roll(commands, start, t, p.horizon)
        assert out[9] == pytest.approx(s[9], rel=0.005, abs=1e-6), t  # roll rate
        assert out[6] == pytest.approx(s[6], rel=0.005, abs=1e-7), t  # roll angle
        assert p.target_at(t)[0] == (commands[acting][0] if acting is not None else 0.0), t
        torque = 0.02 * math.sin(40.0 * t)
        commands.append((t + p.horizon, torque))
        p.push(t, (AF.hover_thrust, torque, 0.0, 0.0), (t + p.horizon, 0.0, 0.0))  # its acting time as its target
    assert sorted(p.acts) == pytest.approx(sorted(a for a, _ in commands)[-p.capacity:])  # the last to act kept
    assert (p.horizon, p.horizon_min, p.horizon_max, p.changes, p.clamped) == (0.03, 0.01, 0.05, 2, 0)


def test_a_horizon_beyond_the_bound_is_held_to_it_and_counted():
    p = StatePredictor(AF, 0.02, 0.004, max_horizon=0.1)
    assert p.capacity == 27 and p.residual_tau == 0.02  # the ring is sized for the bound
    for asked, held in ((0.3, 0.1), (-0.01, 0.0), (math.nan, 0.0), (math.inf, 0.1), (0.05, 0.05)):
        p.set_horizon(asked)
        assert p.horizon == held and p.residual_tau == held
    assert p.clamped == 4 and p.changes == 4  # NaN keeps the horizon: no change
    assert StatePredictor(AF, 0.3, 0.004, max_horizon=0.1).horizon == 0.1
    assert StatePredictor(AF, 0.3, 0.004, max_horizon=0.1).clamped == 1


def test_the_residual_learns_a_disturbance_the_model_does_not_have():
    """Measurements of a vehicle with d_z = 2 m/s^2 under hover thrust: the residual reaches 2 and
    the prediction climbs with it (a predictor without the residual would predict rest)."""
    period, horizon = 0.004, 0.05
    body = RigidBody(AF)
    p = StatePredictor(AF, horizon, period, residual_tau=0.05)
    s = rest()
    p.reset(0.0, s, HOVER, LEVEL)
    d = (0.0, 0.0, 2.0, 0.0, 0.0, 0.0)
    t = 0.0
    for _ in range(250):  # 1 s: 20 time constants
        for _ in range(4):
            body.rk4_step(s, 0.001, *HOVER, 0.0, d)
        t += period
        p.observe(t, s)
        p.push(t, HOVER, LEVEL)
    assert p.residual[2] == pytest.approx(2.0, rel=0.02)
    assert max(abs(p.residual[i]) for i in (0, 1, 3, 4, 5)) < 1e-3
    out = [0.0] * 12
    p.predict(t, s, out)
    assert out[5] - s[5] == pytest.approx(2.0 * horizon, rel=0.05)


def _apparent_acceleration(residual_tau) -> float:
    """Hovering at 100 Hz with H = 0.1 s, d_z = 2 m/s^2 from 0.2 s: the largest rate of change of
    the predicted climb rate, what an observer fed the predicted state takes for an acceleration."""
    period, horizon = 0.01, 0.1
    body, s, out = RigidBody(AF), rest(), [0.0] * 12
    p = StatePredictor(AF, horizon, period, residual_tau=residual_tau)
    p.reset(0.0, s, HOVER, LEVEL)
    t, previous, peak = 0.0, 0.0, 0.0
    for _ in range(100):
        d = (0.0, 0.0, 2.0 if t >= 0.2 else 0.0, 0.0, 0.0, 0.0)
        for _ in range(10):
            body.rk4_step(s, 0.001, *HOVER, 0.0, d)
        t += period
        p.observe(t, s)
        p.predict(t, s, out)
        p.push(t, HOVER, LEVEL)
        peak, previous = max(peak, (out[5] - previous) / period), out[5]
    return peak


def test_the_residual_learns_over_the_horizon_so_the_catch_up_stays_within_the_disturbance():
    """With the default tau = H the prediction's catch-up of a new disturbance d shows an observer
    at most d + d (module docstring); with tau = H / 4 it shows about d (1 + 4) at its peak."""
    assert StatePredictor(AF, 0.1, 0.01).residual_tau == 0.1
    assert 2.0 * 1.5 < _apparent_acceleration(None) <= 2.0 * 2.05
    assert _apparent_acceleration(0.025) > 2.0 * 3.0


def test_the_ring_keeps_what_is_in_flight_and_allocates_nothing_more():
    p = StatePredictor(AF, 0.1, 0.01)
    assert p.capacity == 12  # 10 commands within the horizon, the one acting before them, one spare
    sizes = (len(p.acts), len(p.u1), len(p.targets))
    p.reset(0.0, rest(), HOVER, LEVEL)
    out = [0.0] * 12
    for k in range(1, 500):
        p.observe(0.01 * k, rest())
        p.predict(0.01 * k, rest(), out)
        p.push(0.01 * k, HOVER, LEVEL)
    assert (len(p.acts), len(p.u1), len(p.targets)) == sizes
    assert out == pytest.approx(rest(), abs=1e-9)  # hovering at rest stays at rest


def test_a_stored_command_keeps_the_rotor_speed_residual_of_its_motors():
    """push writes the inverse mixer out instead of calling channels_to_motors (no tuple per
    step): the gyroscopic rotor speed it stores is exactly the one of the airframe's functions."""
    import random

    from quadftc.common.airframe import channels_to_motors, rotor_speed_residual

    rng = random.Random(14)
    p = StatePredictor(AF, 0.05, 0.004)
    for k in range(50):
        command = (rng.uniform(0.0, 16.0), rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0), rng.uniform(-1.0, 1.0))
        p.push(0.004 * k, command, LEVEL)
        assert p.varpi[p.newest] == rotor_speed_residual(AF, *channels_to_motors(AF, *command))


@pytest.mark.parametrize("bad", [dict(horizon=0.0), dict(horizon=math.inf), dict(min_period=0.0),
                                 dict(residual_tau=-1.0)])
def test_bad_predictor_settings_are_refused(bad):
    with pytest.raises(ValueError):
        StatePredictor(AF, **{"horizon": 0.05, "min_period": 0.004, **bad})


def test_sample_age_counts_from_the_least_delayed_sample():
    age = SampleAge()
    for k in range(100):  # vehicle clock 1000 s behind ours; every tenth sample 5 ms late
        age.record(1000.0 + 0.01 * k + (0.005 if k % 10 == 9 else 0.0), 0.01 * k)
    assert age.percentile_ms(0.5) == pytest.approx(0.1)
    assert age.percentile_ms(1.0) == pytest.approx(5.1, abs=0.11)
    assert math.isnan(SampleAge().percentile_ms(0.5))


def test_sample_age_follows_a_vehicle_clock_that_drifts():
    """A real-time vehicle 5 % slower than the wall clock (its real_time_factor 0.95), every sample
    1 ms in transit: with one offset for the whole flight the age would grow to 500 ms after 10 s;
    the two-block minimum keeps it within the drift over two windows (each 0.2 s and at most one
    sample more) and a bin."""
    age = SampleAge(window=0.2)
    for k in range(2500):  # 10 s at 250 Hz
        t = 0.004 * k
        age.record(1000.0 + t / 0.95 + 0.001, t)
    assert age.percentile_ms(1.0) <= 1000.0 * (1 / 0.95 - 1) * 2 * (0.2 + 0.004) + 0.2
    assert age.percentile_ms(0.5) > 1.0  # the drift within a window is not hidden either


def test_clock_sync_keeps_the_offset_of_the_shortest_round_trip():
    """Vehicle clock 5 s ahead of ours; exchanges with 1 ms down and 0.2-3 ms up: the round trips
    are counted, and the offset is the one of the most symmetric (shortest) exchange: 5 s minus
    half its asymmetry."""
    clock = ClockSync()
    for k, up in enumerate((3e-3, 0.2e-3, 1.5e-3, 2e-3)):
        ts1 = int(10e9) + k * 10**8
        tc1 = ts1 + int(5e9) + int(1e6)  # answered 1 ms after the request left, on its clock
        clock.record(ts1, tc1, ts1 + int(1e6) + int(up * 1e9))
    assert clock.round_trips.samples == 4
    assert clock.best_round_trip == pytest.approx(1.2e-3)
    assert clock.offset == pytest.approx(5.0 + (1e-3 - 0.2e-3) / 2)
    assert clock.round_trips.percentile_ms(1.0) == pytest.approx(4.01, abs=0.011)
    clock.record(2 * 10**10, 1, 10**10)  # ts1 from our future: not an answer to us
    assert clock.round_trips.samples == 4


def test_the_vehicle_answers_timesync_with_its_clock():
    """A real-time sim-vehicle over real UDP: a TIMESYNC request (tc1 = 0) is answered with ts1
    mirrored and tc1 its clock, which lies between the times of the samples around it (simulated
    time); an answer (tc1 != 0) sent to it is not answered but counted as ignored."""
    from quadftc.common.mavlink.codec import mavlink
    from quadftc.demo import start_vehicle, stop_process
    from quadftc.link.mavlink import ground_link

    vehicle, port = start_vehicle("paper", None, ("--mode", "realtime", "--telemetry-rate", "250"))
    try:
        link = ground_link(f"udpout:127.0.0.1:{port}")
        link.wait_heartbeat(10.0)
        answers, before, after, deadline = [], None, None, 200
        for ts1 in (1111, 2222):
            before = after = None
            while before is None and deadline:  # the newest sample sent before our request
                deadline -= 1
                before = next((m.time_boot_ms for m in link.receive(1.0) if m.get_type() == "LOCAL_POSITION_NED"), None)
            link.send(mavlink.MAVLink_timesync_message(0, ts1))
            while after is None and deadline:
                deadline -= 1
                for m in link.receive(1.0):
                    if m.get_type() == "TIMESYNC":
                        answers.append((before, m))
                    elif m.get_type() == "LOCAL_POSITION_NED" and answers and answers[-1][1].ts1 == ts1:
                        after = m.time_boot_ms
            assert after is not None, "no answer, or no sample after it"
            sent_before, answer = answers[-1]
            assert answer.ts1 == ts1
            assert sent_before * 1e6 <= answer.tc1 <= (after + 1) * 1e6
        link.send(mavlink.MAVLink_timesync_message(5, 3333))  # an answer, not a request
        link.send(mavlink.MAVLink_timesync_message(0, 4444))  # handled after it, in order
        while deadline and not any(m.ts1 == 4444 for _, m in answers):
            deadline -= 1
            answers += [(None, m) for m in link.receive(1.0) if m.get_type() == "TIMESYNC"]
        link.close()
    finally:
        out = stop_process(vehicle)
    assert [m.ts1 for _, m in answers] == [1111, 2222, 4444]  # 3333 was not answered
    assert json.loads(out.split("stats: ", 1)[1].splitlines()[0])["timesync_answers"] == 3


def test_auto_horizon_in_real_time_adds_the_measured_round_trip():
    """With a real-time vehicle (HEARTBEAT custom_mode 1) `auto` adds to the link fault's latency
    the median round trip of TIMESYNC exchanges at set-up; in lockstep it does not (the transport
    costs no simulated time: test_case3_over_a_slow_link_with_jitter_and_loss)."""
    import subprocess
    import tempfile

    from quadftc.demo import start_vehicle, stop_process
    from quadftc.link.mavlink import ground_link

    vehicle, port = start_vehicle("paper", None, ("--mode", "realtime", "--telemetry-rate", "250"))
    try:
        link = ground_link(f"udpout:127.0.0.1:{port}")
        link.wait_heartbeat(10.0)
        link.set_params({"SIM_LINK_DELAY": 20.0})
        link.close()
        with tempfile.TemporaryDirectory() as tmp:
            result = subprocess.run([sys.executable, "-m", "quadftc", "fly", "--connect", f"udpout:127.0.0.1:{port}",
                                     "--trajectory", "hover", "--duration", "0.3", "--quiet", "--gains",
                                     "nlesoppftc-250hz", "--latency-compensation", "auto",
                                     "--json", str(Path(tmp) / "f.json")],
                                    capture_output=True, text=True, timeout=120)
        assert result.returncode in (0, 1), result.stderr
    finally:
        stop_process(vehicle)
    stats = json.loads(result.stdout.split("stats: ", 1)[1].splitlines()[0])
    assert 0.0 < stats["round_trip_ms"] < 200.0  # 8 answers (each waited for 0.2 s at most)
    assert stats["horizon_ms"] == pytest.approx(20.0 + stats["round_trip_ms"], abs=1e-3)


def test_real_time_sample_delays_are_measured_on_synchronised_clocks():
    """A real-time vehicle behind a proxy that holds every datagram 30 ms each way (real UDP): the
    TIMESYNC round trips are at least 60 ms, and each sample's delay on the clocks they synchronise
    is about 30 ms (none can come sooner; the offset is off by half the asymmetry of the least
    queued exchange at most). The unsynchronised age counts from the least-delayed sample, so the
    delay they all share is not in it. Load only adds to each delay; the bounds below hold for any
    of it while the least queued recent exchange is within 30 ms of symmetric (offset off by 15 ms
    at most): each sample's age is its delay less the least delay of its window, at least 30 ms."""
    import subprocess

    from quadftc.demo import start_vehicle, stop_process
    from udp_proxy import LossyProxy

    vehicle, port = start_vehicle("paper", None, ("--mode", "realtime", "--telemetry-rate", "250"))
    proxy = LossyProxy(port, delay=0.03)
    try:
        result = subprocess.run([sys.executable, "-m", "quadftc", "fly", "--connect", proxy.address, "--trajectory",
                                 "hover", "--duration", "2", "--quiet", "--gains", "nlesoppftc-250hz",
                                 "--latency-compensation", "auto"], capture_output=True, text=True, timeout=120)
        assert result.returncode in (0, 1), result.stderr
    finally:
        proxy.close()
        stop_process(vehicle)
    stats = json.loads(result.stdout.split("stats: ", 1)[1].splitlines()[0])
    assert stats["round_trip_ms"] >= 60.0
    assert 15.0 <= stats["sample_delay_ms_p50"] < 900.0  # an offset seconds off lands at the 1 s cap
    assert stats["sample_age_ms_p50"] <= stats["sample_delay_ms_p50"] - 15.0


@pytest.mark.slow
def test_a_real_time_vehicle_that_reboots_mid_flight_ends_the_flight():
    """A real-time vehicle rebooted mid-flight starts its clock again at 0: its new samples are older
    than those flown, skipped until they catch up, and were then flown on (a disarmed vehicle on the
    ground, the flight's metrics mixing two boots; exit status 0). The next TIMESYNC answer shows the
    vehicle's clock seconds behind the answer before, which no vehicle that kept running can be: the
    flight ends there (exit status 2), long before its duration."""
    import subprocess

    from mavlink_helpers import wait_for
    from quadftc.common.mavlink.codec import mavlink
    from quadftc.demo import start_vehicle
    from quadftc.link.mavlink import ground_link

    vehicle, port = start_vehicle("paper", None, ("--mode", "realtime", "--telemetry-rate", "250"))
    gcs = ground_link(f"udpout:127.0.0.1:{port}")
    fly = None
    try:
        fly = subprocess.Popen([sys.executable, "-m", "quadftc", "fly", "--connect", f"udpout:127.0.0.1:{port}",
                                "--trajectory", "hover", "--duration", "60", "--quiet"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        gcs.wait_heartbeat(10.0)
        # the flight's diagnostics, routed by the vehicle: flying at 5 s of vehicle time
        wait_for(gcs, lambda m: m.get_type() == "DEBUG_FLOAT_ARRAY" and m.time_usec >= 5_000_000, "the flight", 60.0)
        assert gcs.command(mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1, 0, 0, 0, 0,
                           mavlink.REBOOT_SHUTDOWN_CONDITIONS_FORCE) == mavlink.MAV_RESULT_ACCEPTED
        out, err = fly.communicate(timeout=120)
    finally:
        _stop_all(fly, gcs, vehicle)
    assert fly.returncode == 2, err
    assert "rebooted" in out + err
    stats = json.loads(out.split("stats: ", 1)[1].splitlines()[0])
    assert stats["samples"] < 250 * 30  # ended at the reboot, not at 60 s


def test_only_a_vehicle_clock_going_back_between_ordered_answers_is_a_restart(paper_airframe):
    """An answer to a request sent before the previous answer came may be stamped earlier than that
    one (a late answer): no restart. One to a later request stamped more than 1 s earlier is."""
    from quadftc.control.registry import build_controller
    from quadftc.link.mavlink import LinkError, VehicleLink
    from quadftc.node import ControllerNode
    from quadftc.reference import make_trajectory

    link = VehicleLink("udpout:127.0.0.1:9")
    node = ControllerNode(link, build_controller("nlesoppftc", paper_airframe), make_trajectory("hover"), 1.0,
                          paper_airframe)
    s = 10**9
    try:
        node._check_restart(1 * s, 50 * s, 1 * s + 10**6)  # ts1, tc1, arrival (ns)
        node._check_restart(s // 2, 48 * s, 1 * s + 2 * 10**6)  # a late answer, requested at 0.5 s
        node._check_restart(2 * s, 51 * s, 2 * s + 10**6)
        with pytest.raises(LinkError, match="rebooted"):
            node._check_restart(3 * s, s // 10, 3 * s + 10**6)  # 0.1 s: the clock began again
    finally:
        link.close()


def test_clock_sync_follows_the_recent_exchanges():
    """The offset is that of the shortest round trip among the last ``recent`` answers: an old,
    very short one stops counting once it is out of them (a vehicle clock that drifts is followed)."""
    clock = ClockSync(recent=3)
    clock.record(0, int(1e9) + int(5e4), int(1e5))  # 0.1 ms round trip, vehicle 1 s ahead
    for k in range(1, 4):  # then 1 ms round trips, the vehicle 2 s ahead
        ts1 = k * 10**9
        clock.record(ts1, ts1 + int(2e9) + int(5e5), ts1 + int(1e6))
        assert clock.offset == pytest.approx(1.0 if k < 3 else 2.0, abs=1e-6)
    assert clock.best_round_trip == pytest.approx(1e-3) and clock.round_trips.samples == 4
    assert clock.shortest == pytest.approx(1e-4)  # of all, for bench/latency.py


def test_the_round_trips_at_set_up_count_only_the_vehicle_s_own_answers():
    """TIMESYNC carries no target in this dialect, so a vehicle routes a request to its other peers
    and routes their answers back: an answer from another system (a GCS's clock, or a hostile peer's
    chosen one) mirroring our ts1 must not set the offset or the round trip of "auto"."""
    from quadftc.common.mavlink.codec import DatagramParser, Encoder, mavlink
    from quadftc.latency import measure_round_trips

    class Link:  # a VehicleLink's send/receive; each request answered by a GCS first, then the vehicle
        target_system, requests = 1, []

        def send(self, msg):
            self.requests.append(msg.ts1)

        def receive(self, timeout):
            ts1 = self.requests[-1]
            gcs = Encoder(255, 190).pack(mavlink.MAVLink_timesync_message(1, ts1))
            vehicle = Encoder(1, 1).pack(mavlink.MAVLink_timesync_message(ts1 + 10**9, ts1))  # 1 s ahead
            return DatagramParser().parse(gcs + vehicle)

    clock = measure_round_trips(Link(), 2)
    assert clock.round_trips.samples == 2
    assert clock.offset == pytest.approx(1.0, abs=1e-3)


def test_sample_age_counts_each_delay_once_the_offset_is_known():
    age = SampleAge()
    age.record(100.0, 1.0)  # offset unknown: no delay
    age.offset = -98.98  # the vehicle's clock is 98.98 s behind ours: this sample took 20 ms
    age.record(100.0, 1.0)
    assert age.delays.samples == 1 and age.delays.percentile_ms(0.5) == pytest.approx(20.1, abs=0.11)


def test_auto_horizon_is_the_link_delay_plus_half_its_jitter():
    assert link_horizon({"SIM_LINK_DELAY": 50.0, "SIM_LINK_JITTER": 5.0}) == pytest.approx(0.0525)
    assert link_horizon({}) == 0.0


def _inside_after(metrics: dict, transient: float) -> dict:
    """The axes whose error was outside its funnel after ``transient`` s: their last time outside."""
    return {a: t for a, t in metrics["last_exit"].items() if t is not None and t > transient}


@pytest.mark.slow
@pytest.mark.parametrize("rate, one_way_ms", [(250, 25.0), (100, 50.0)])
@pytest.mark.parametrize("controller", ["nlesoppftc", "smcftc"])
def test_case3_over_a_slow_link_with_jitter_and_loss(controller, rate, one_way_ms):
    """The issue's cases: 250 Hz with 25 ms one way each way (50 ms from sample to command), 100 Hz
    with 50 ms (100 ms), 5 ms of jitter and 10 % loss each way, seeded. Compensated: no divergence,
    and after the 3 s start-up every error stays inside its funnel, through the faults' onset at
    8 s (simulated-time quantities from the flight log)."""
    flown = bench.fly(controller, rate, one_way_ms, "auto", 20.0)
    assert not flown["diverged"], flown["divergence_reason"]
    assert flown["duration"] == pytest.approx(20.0, abs=1.5 / rate)
    assert flown["stats"]["horizon_ms"] == pytest.approx(2 * one_way_ms + 2.5)  # no transport in lockstep
    assert flown["stats"]["round_trip_ms"] is None and flown["stats"]["sample_delay_ms_p50"] is None
    assert _inside_after(flown, 3.0) == {}


@pytest.mark.slow
def test_without_compensation_the_same_link_diverges():
    """The premise: uncompensated, NLESOPPFTC diverges on this link within the first second."""
    flown = bench.fly("nlesoppftc", 250, 25.0, None, 3.0)
    assert flown["diverged"] and flown["divergence_time"] < 1.0
    assert flown["stats"]["horizon_ms"] == 0.0


@pytest.mark.parametrize("args, message", [
    (["--latency-compensation", "0"], "expected auto or a latency in ms"),
    (["--latency-compensation", "soon"], "expected auto or a latency in ms"),
    (["--latency-compensation", "auto", "--link", "px4-sim"], "needs the quadftc MAVLink link"),
])
def test_bad_latency_compensation_options_are_one_line_errors(args, message, capsys):
    from quadftc.cli import main
    try:
        status = main(["fly", "--timeout", "0.1", *args])
    except SystemExit as exc:  # argparse's own refusal
        status = exc.code
    assert status == 2
    assert message in capsys.readouterr().err


class _RecordingLink:
    """What ControllerNode.on_state uses of a link, without a vehicle: it keeps what is sent."""

    hot = None
    target_system = 1

    def __init__(self):
        self.sent = []

    def send(self, msg):
        self.sent.append(msg)


@pytest.mark.parametrize("horizon, told", [(None, 0.0), (0.05, 0.5)])
def test_informed_mode_is_told_the_fault_status_when_the_command_acts(horizon, told):
    """A thrust fault from t = 1 s: the sample of 0.96 s answered with a 50 ms horizon acts at
    1.01 s, so the controller is told tau = 0.5; without compensation, the status at 0.96 s."""
    from quadftc.common.mavlink import conventions as conv
    from quadftc.control.registry import build_controller
    from quadftc.node import ControllerNode
    from quadftc.reference import make_trajectory

    node = ControllerNode(_RecordingLink(), build_controller("smcftc", AF), make_trajectory("hover"), 5.0, AF,
                          diag_rate=0.0, log_rate=0.0, compensation=horizon)
    node.params = {**conv.default_values(), "QF_TLM_HZ": 250.0,
                   **conv.params_for_faults([{"kind": "channel", "channel": "thrust", "start": 1.0, "tau": 0.5}])}
    node.fault_windows = conv.channel_fault_windows(node._fault_values())
    node.compensate(horizon)
    node._start_run()
    hover = [0.0, 0.0, -1.0] + [0.0] * 9  # NED: 1 m up, at rest
    node.on_state(900_000, list(hover))
    node.on_state(960_000, list(hover))
    assert node.loop.faults.tau[0] == pytest.approx(told)
    assert len(node.link.sent) == 2  # both samples answered


@pytest.mark.parametrize("published", [{"QF_TLM_HZ": 0.0}, {"QF_TLM_HZ": math.nan}, {"SIM_LINK_DELAY": math.inf},
                                       {"QF_TLM_HZ": 1e30}, {"QF_TLM_HZ": 2000.0}])
def test_unusable_vehicle_parameters_are_a_link_error_not_a_crash(published):
    """The sample rate and link latency come from the vehicle: one it publishes unusable (a rate of
    0 divides by zero, an infinite delay sizes no ring, a rate beyond time_boot_ms's 1 kHz would
    size `auto`'s ring for 0.5 s of it: 1e30 Hz is no list at all) is refused as a LinkError, a
    clear error."""
    from quadftc.control.registry import build_controller
    from quadftc.link.mavlink import LinkError
    from quadftc.node import ControllerNode
    from quadftc.reference import make_trajectory

    node = ControllerNode(_RecordingLink(), build_controller("smcftc", AF), make_trajectory("hover"), 5.0, AF,
                          diag_rate=0.0, log_rate=0.0, compensation="auto")
    node.params = {"QF_TLM_HZ": 250.0, "SIM_LINK_DELAY": 20.0, **published}
    with pytest.raises(LinkError, match="unusable"):
        node.compensate("auto")
    node.params = {"QF_TLM_HZ": 250.0, "SIM_LINK_DELAY": 20.0}
    node.compensate("auto")
    assert node.loop.predictor.horizon == pytest.approx(0.02)


def _received(msg, system: int = 1):
    """``msg`` as the vehicle (system 1, component 1) or another system sends it, parsed."""
    from quadftc.common.mavlink.codec import DatagramParser, Encoder

    return DatagramParser().parse(Encoder(system, 1).pack(msg))[0]


def _param_value(name: str, value: float, system: int = 1):
    """A PARAM_VALUE as the vehicle or another system broadcasts it, parsed."""
    from quadftc.common.mavlink.codec import mavlink

    return _received(mavlink.MAVLink_param_value_message(name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32, 0, 0),
                     system)


@pytest.mark.parametrize("compensation", ["auto", 0.02])
def test_auto_follows_the_link_parameters_the_vehicle_broadcasts(compensation):
    """`auto` starts from the link at set-up (no fault: 0) and follows every PARAM_VALUE of the
    vehicle's SIM_LINK_DELAY and SIM_LINK_JITTER (whoever set them), held to AUTO_MAX_HORIZON and
    counted beyond it; another system's PARAM_VALUE changes nothing. A fixed horizon stays."""
    from quadftc.control.registry import build_controller
    from quadftc.node import AUTO_MAX_HORIZON, ControllerNode
    from quadftc.reference import make_trajectory

    node = ControllerNode(_RecordingLink(), build_controller("smcftc", AF), make_trajectory("hover"), 5.0, AF,
                          diag_rate=0.0, log_rate=0.0, compensation=compensation)
    node.params = {"QF_TLM_HZ": 250.0, "SIM_LINK_DELAY": 0.0, "SIM_LINK_JITTER": 0.0}
    node.compensate(compensation)
    predictor = node.loop.predictor
    horizons = []
    for name, value, system in (("SIM_LINK_DELAY", 40.0, 1), ("SIM_LINK_JITTER", 10.0, 1), ("SIM_LINK_DELAY", 90.0, 7),
                                ("SIM_LINK_DELAY", 1e4, 1), ("SIM_LINK_DELAY", 0.0, 1)):
        node.on_message(_param_value(name, value, system))
        horizons.append(predictor.horizon)
    if compensation == "auto":
        assert horizons == pytest.approx([0.04, 0.045, 0.045, AUTO_MAX_HORIZON, 0.005])
        assert (predictor.changes, predictor.clamped, predictor.horizon_min, predictor.horizon_max) == (
            4, 1, 0.0, AUTO_MAX_HORIZON)
    else:
        assert horizons == [0.02] * 5 and predictor.changes == 0


@pytest.mark.parametrize("compensation", ["auto", 0.02, None])
def test_only_auto_takes_the_round_trip_of_a_timesync_answer_in_flight(compensation):
    """In real time fly asks for TIMESYNC once a second whatever its compensation (the clocks'
    offset); the round trip of an answer, at least the 5 ms since its request, becomes `auto`'s
    horizon and `round_trip` (fly's round_trip_ms); with a fixed horizon or none, round_trip stays
    None (null: nothing was added) and the horizon stays."""
    import time

    from quadftc.common.mavlink.codec import mavlink
    from quadftc.control.registry import build_controller
    from quadftc.node import ControllerNode
    from quadftc.reference import make_trajectory

    node = ControllerNode(_RecordingLink(), build_controller("smcftc", AF), make_trajectory("hover"), 5.0, AF,
                          diag_rate=0.0, log_rate=0.0, compensation=compensation)
    node.params = {"QF_TLM_HZ": 250.0}
    node.compensate(compensation)
    node.realtime = True  # (after the set-up: its exchanges need a vehicle)
    sent = time.monotonic_ns() - 5_000_000
    node._timesync_sent = [sent]
    node.on_message(_received(mavlink.MAVLink_timesync_message(123_000_000, sent)))
    assert node.clock_sync.round_trips.samples == 1  # the answer counted for the offset in every case
    if compensation == "auto":
        assert node.round_trip >= 0.005 and node.loop.predictor.horizon == node.round_trip
    else:
        assert node.round_trip is None
        assert (node.loop.predictor.horizon if node.loop.predictor else None) == compensation


@pytest.mark.slow
def test_auto_follows_a_link_delay_set_mid_flight_in_lockstep():
    """Case 3 at 250 Hz (NLESOPPFTC, its gain file) in lockstep over real UDP with 10 % loss each
    way; fly's own schedule sets SIM_LINK_DELAY from 0 to 40 ms at 4 s (exactly then: the vehicle
    waits for the answer to that sample). With `auto` the horizon follows it once, to 40 ms, and
    the flight does not diverge. With the horizon `auto` fixed at set-up (0 ms: no predictor) the
    same flight, the same until the change, diverges after it."""
    schedule = {"events": [{"t": 4.0, "set": {"SIM_LINK_DELAY": 40.0}}]}
    followed = bench.fly("nlesoppftc", 250, 0.0, "auto", 10.0, jitter_ms=0.0, schedule=schedule)
    assert not followed["diverged"], followed["divergence_reason"]
    assert followed["duration"] == pytest.approx(10.0, abs=1.5 / 250)
    stats = followed["stats"]
    assert (stats["horizon_ms"], stats["horizon_ms_min"], stats["horizon_ms_max"], stats["horizon_changes"],
            stats["horizon_clamped"]) == (40.0, 0.0, 40.0, 1, 0)
    fixed = bench.fly("nlesoppftc", 250, 0.0, None, 10.0, jitter_ms=0.0, schedule=schedule)
    assert fixed["diverged"] and 4.0 < fixed["divergence_time"] < 10.0


def _stop_all(fly, peer, vehicle) -> None:
    """The end of a flight beside a ``peer`` (a GCS link or a proxy), also after a failed wait:
    quadftc fly if it still runs, the peer, the vehicle."""
    from quadftc.demo import stop_process

    if fly is not None and fly.poll() is None:
        stop_process(fly)
    peer.close()
    stop_process(vehicle)


def _hover_auto_250hz(address: str, seconds: float):
    """quadftc fly (a process, its output piped) hovering ``seconds`` s on the vehicle at
    ``address`` with the 250 Hz gains and ``--latency-compensation auto``."""
    import subprocess

    return subprocess.Popen([sys.executable, "-m", "quadftc", "fly", "--connect", address, "--trajectory", "hover",
                             "--duration", str(seconds), "--quiet", "--gains", "nlesoppftc-250hz",
                             "--latency-compensation", "auto"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
def test_auto_follows_the_transport_s_round_trip_in_real_time():
    """A real-time vehicle behind a proxy that holds every datagram 5 ms each way, then 100 ms from
    the flight's 250th command on (1 s into the flight: counted in commands, not samples, so that
    however long the set-up takes, its TIMESYNC exchanges see 5 ms): the flight's TIMESYNC answers
    (one a second) carry the new round trip, and `auto`'s horizon follows it from the set-up's
    (about 10 ms) to the median of the last 8 answers, at least 100 ms once 4 of them carry the new
    one (none can come sooner than 200 ms); no link fault, so the horizon is the round trip. The set-up's
    round trip is wall time: the 100 ms between the two leaves room for a busy machine's delays."""
    import time

    from quadftc.demo import start_vehicle
    from udp_proxy import LossyProxy

    vehicle, port = start_vehicle("paper", None, ("--mode", "realtime", "--telemetry-rate", "250"))
    proxy = LossyProxy(port, delay=0.005)
    fly = None
    try:
        fly = _hover_auto_250hz(proxy.address, 10)
        deadline = time.monotonic() + 120.0  # a generous bound on waiting for the event, not a timed assertion
        while proxy.commands < 250 and fly.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        proxy.delay = 0.1
        out, err = fly.communicate(timeout=180)
    finally:
        _stop_all(fly, proxy, vehicle)
    assert fly.returncode in (0, 1), err
    stats = json.loads(out.split("stats: ", 1)[1].splitlines()[0])
    assert stats["horizon_ms_min"] < 100.0 <= stats["horizon_ms_max"]
    assert stats["round_trip_ms"] >= 100.0
    assert stats["horizon_ms"] == pytest.approx(stats["round_trip_ms"], abs=1e-3)
    assert stats["horizon_changes"] >= 1 and stats["horizon_clamped"] == 0


@pytest.mark.slow
def test_auto_follows_a_link_delay_another_peer_sets_in_lockstep():
    """A GCS beside the flight (real UDP, lockstep, hover at 250 Hz) sets SIM_LINK_DELAY to 40 ms
    once it sees the flight's diagnostics past 2 s: the vehicle's PARAM_VALUE broadcast sets
    `auto`'s horizon from 0 to 40 ms, and the flight goes on to its end without diverging. The
    vehicle is paced at twice real time, so the GCS has about 5 s of wall time to set the delay
    before the flight ends (unpaced, the rest of the flight took about half a second, which a
    GCS descheduled on a busy machine could miss)."""

    from mavlink_helpers import wait_for
    from quadftc.demo import start_vehicle
    from quadftc.link.mavlink import ground_link

    vehicle, port = start_vehicle("paper", None, ("--telemetry-rate", "250", "--speed", "2"))
    gcs = ground_link(f"udpout:127.0.0.1:{port}")
    fly = None
    try:
        gcs.wait_heartbeat(10.0)
        fly = _hover_auto_250hz(f"udpout:127.0.0.1:{port}", 12)
        flying = wait_for(gcs, lambda m: m.get_type() == "DEBUG_FLOAT_ARRAY" and m.time_usec >= 2_000_000,
                          "the flight's diagnostics past 2 s", 60.0)
        assert gcs.set_params({"SIM_LINK_DELAY": 40.0}) == {"SIM_LINK_DELAY": 40.0}
        out, err = fly.communicate(timeout=180)
    finally:
        _stop_all(fly, gcs, vehicle)
    assert fly.returncode == 0, err
    assert flying.time_usec < 12_000_000
    stats = json.loads(out.split("stats: ", 1)[1].splitlines()[0])
    assert (stats["horizon_ms"], stats["horizon_ms_min"], stats["horizon_ms_max"], stats["horizon_changes"]) == (
        40.0, 0.0, 40.0, 1)
