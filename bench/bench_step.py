"""Time one controller step (both loops, all observers) and one vehicle/dynamics step.

Prints median and p99 in microseconds over a case-3 flight (faults active from 8 s) of every
built-in controller, so the timed work is the real one, and whether NLESOPPFTC's median meets its
target (issue 14: <= 20 us). bench/bench_lockstep.py prints these figures beside the loop's.
``--repeat N`` flies every controller N times, in turn, and keeps each row's smallest median (with
its p99): on a machine shared with other work, the run least disturbed.
Usage: python bench/bench_step.py [--seconds 20] [--repeat 1]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from quadftc.common.airframe import motors_to_channels
from quadftc.control.contract import ChannelFaults
from quadftc.control.registry import BUILTIN, build_controller
from quadftc.scenario import load_scenario
from sim_vehicle.vehicle import Vehicle

CONTROLLER_TARGET_US = 20.0  #: NLESOPPFTC's median step, issue 14.2


def percentile(sorted_values, q):
    return sorted_values[min(len(sorted_values) - 1, int(q * len(sorted_values)))]


def summary(values_ns: list) -> tuple[float, float]:
    """(median, p99) in microseconds."""
    values_ns.sort()
    return statistics.median(values_ns) / 1e3, percentile(values_ns, 0.99) / 1e3


def time_steps(seconds: float, repeat: int = 1) -> dict[str, dict[str, tuple[float, float]]]:
    """Per built-in controller: {"controller", "vehicle", "rk4"} -> (median, p99) in us, over
    ``seconds`` of case 3 at 1 kHz. The vehicle and RK4 rows are measured in each flight. With
    ``repeat`` > 1 the controllers fly in turn that many times; each row keeps its smallest median."""
    figures = {}
    for _ in range(repeat):
        for name, rows in _time_each(seconds).items():
            best = figures.setdefault(name, rows)
            for key, row in rows.items():
                if row[0] < best[key][0]:
                    best[key] = row
    return figures


def _time_each(seconds: float) -> dict[str, dict[str, tuple[float, float]]]:
    """One flight of every built-in controller: its rows of :func:`time_steps`."""
    scenario = load_scenario("case3")
    clock = time.perf_counter_ns
    figures = {}
    for name in BUILTIN:
        af = scenario.airframe
        vehicle = Vehicle(af, scenario.faults(), initial_state=scenario.initial_state)
        ctl = build_controller(name, af, informed=True)
        rotors = ctl.output == "rotors"
        traj = scenario.trajectory()
        y, ref, faults = [0.0] * 12, [0.0] * 12, ChannelFaults.healthy()
        vehicle.measure(y)
        traj.sample(0.0, ref)
        ctl.reset(0.0, y, ref)
        ctl_ns, veh_ns, rk4_ns = [], [], []
        body, d = vehicle.body, [0.0] * 6
        probe = list(vehicle.state)
        for _ in range(int(seconds * 1000)):
            t = vehicle.t
            vehicle.measure(y)
            traj.sample(t, ref)
            vehicle.faults.channel_status(t, faults.tau, faults.bias)
            a = clock()
            out = ctl.step(t, y, ref, faults)
            b = clock()
            cmd = motors_to_channels(af, *out) if rotors else out
            c = clock()
            vehicle.set_command(cmd[0], cmd[1], cmd[2], cmd[3])
            vehicle.step()
            e = clock()
            body.rk4_step(probe, 0.001, cmd[0], cmd[1], cmd[2], cmd[3], 0.0, d)
            f = clock()
            probe[:] = vehicle.state
            ctl_ns.append(b - a)
            veh_ns.append(e - c)
            rk4_ns.append(f - e)
        figures[name] = {"controller": summary(ctl_ns), "vehicle": summary(veh_ns), "rk4": summary(rk4_ns)}
    return figures


def print_steps(figures: dict, repeat: int = 1) -> None:
    if repeat > 1:
        print(f"(each row: the smallest median of {repeat} flights, with its p99)")
    for name, rows in figures.items():
        for label, key in ((f"{name} controller step", "controller"), ("vehicle step (faults+mixer+RK4)", "vehicle"),
                           ("RK4 dynamics step alone", "rk4")):
            median, p99 = rows[key]
            print(f"{label:34s} median {median:7.1f} us   p99 {p99:7.1f} us")
    median = figures["nlesoppftc"]["controller"][0]
    print(f"target: NLESOPPFTC step median <= {CONTROLLER_TARGET_US:g} us: {'met' if median <= CONTROLLER_TARGET_US else 'NOT met'} "
          f"({median:.1f} us)")


def load_average() -> str:
    return "load average " + " / ".join(f"{v:.2f}" for v in os.getloadavg()) + f" on {os.cpu_count()} cores"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds (1 kHz)")
    ap.add_argument("--repeat", type=int, default=1, help="flights of each controller, in turn; the smallest median is kept")
    args = ap.parse_args()
    if args.repeat < 1:
        ap.error("--repeat must be at least 1")
    print(f"before: {load_average()}")
    figures = time_steps(args.seconds, args.repeat)
    print_steps(figures, args.repeat)
    print(f"after: {load_average()}")


if __name__ == "__main__":
    main()
