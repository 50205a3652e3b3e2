"""Time one controller step (both loops, all observers) and one vehicle/dynamics step.

Prints median and p99 in microseconds over a case-3 flight (faults active from 8 s), so the
timed work is the real one. Usage: python bench/bench_step.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import statistics
import time

from quadftc.control.contract import ChannelFaults
from quadftc.control.registry import build_controller
from quadftc.scenario import load_scenario
from sim_vehicle.vehicle import Vehicle


def percentile(sorted_values, q):
    return sorted_values[min(len(sorted_values) - 1, int(q * len(sorted_values)))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds (1 kHz)")
    args = ap.parse_args()
    scenario = load_scenario("case3")
    clock = time.perf_counter_ns
    for name in ("nlesoppftc", "smcftc"):
        af = scenario.airframe
        vehicle = Vehicle(af, scenario.faults())
        ctl = build_controller(name, af, "tuned", informed=True)
        traj = scenario.trajectory()
        y, ref, faults = [0.0] * 12, [0.0] * 12, ChannelFaults.healthy()
        vehicle.measure(y)
        traj.sample(0.0, ref)
        ctl.reset(0.0, y, ref)
        ctl_ns, veh_ns, rk4_ns = [], [], []
        body, d = vehicle.body, [0.0] * 6
        probe = list(vehicle.state)
        for _ in range(int(args.seconds * 1000)):
            t = vehicle.t
            vehicle.measure(y)
            traj.sample(t, ref)
            vehicle.faults.channel_status(t, faults.tau, faults.bias)
            a = clock()
            cmd = ctl.step(t, y, ref, faults)
            b = clock()
            vehicle.set_command(cmd[0], cmd[1], cmd[2], cmd[3])
            vehicle.step()
            c = clock()
            body.rk4_step(probe, 0.001, cmd[0], cmd[1], cmd[2], cmd[3], 0.0, d)
            e = clock()
            probe[:] = vehicle.state
            ctl_ns.append(b - a)
            veh_ns.append(c - b)
            rk4_ns.append(e - c)
        for label, values in ((f"{name} controller step", ctl_ns), ("vehicle step (faults+mixer+RK4)", veh_ns),
                              ("RK4 dynamics step alone", rk4_ns)):
            values.sort()
            print(f"{label:34s} median {statistics.median(values) / 1e3:7.1f} us   p99 {percentile(values, 0.99) / 1e3:7.1f} us"
                  f"   (n={len(values)})")


if __name__ == "__main__":
    main()
