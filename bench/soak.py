"""Soak: the real-time 500 Hz loop for a set time, with deadline misses, latency, memory, messages.

Starts sim-vehicle (real time, 500 Hz physics and telemetry) and quadftc fly (NLESOPPFTC, a
figure-eight, for the whole run), samples both processes' resident memory every 10 s from /proc,
and at the end prints the vehicle's counters: deadline misses, command latency p50/p99 (sample
sent -> its command received), message counts, and the memory growth of each process.
With ``--busy N`` it first starts N CPU-bound processes (busy loops) beside the flight, and stops
them at the end. Usage: python bench/soak.py [--minutes 10] [--busy 2]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

from quadftc.demo import start_vehicle, stop_process


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--busy", type=int, default=0, help="CPU-bound processes to run beside the flight")
    args = ap.parse_args()
    seconds = args.minutes * 60.0
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)]
    vehicle, port = start_vehicle("paper", None, ("--mode", "realtime", "--armed", "--rate", "500",
                                                  "--telemetry-rate", "500"))
    fly = subprocess.Popen([sys.executable, "-m", "quadftc", "fly", "--connect", f"udpout:127.0.0.1:{port}",
                            "--trajectory", "figure8", "--duration", str(seconds + 3600), "--quiet"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    memory = []
    start = time.monotonic()
    try:
        time.sleep(5.0)  # settle: imports, first samples
        while time.monotonic() - start < seconds:
            memory.append((round(time.monotonic() - start), rss_mb(vehicle.pid), rss_mb(fly.pid)))
            time.sleep(10.0)
    finally:
        fly_alive = fly.poll() is None
        fly.kill()
        fly.wait()
        output = stop_process(vehicle, timeout=30.0)
        for loop in busy:
            loop.kill()
            loop.wait()
    lines = [line for line in output.splitlines() if line.startswith("stats: ")]
    if not lines:
        raise SystemExit(f"the vehicle printed no stats line (exit code {vehicle.returncode}): {output!r}")
    stats = json.loads(lines[0][len("stats: "):])
    first, last = memory[0], memory[-1]
    ticks = stats["samples"]
    print(f"soak: {seconds / 60:.1f} min of real time at 500 Hz beside {args.busy} busy loops, controller alive to the "
          f"end: {fly_alive}; vehicle diverged: {stats.get('diverged', False)}, crashed: {stats.get('crashed', False)}")
    print(f"ticks {ticks}, deadline misses {stats['deadline_misses']} ({100 * stats['deadline_misses'] / ticks:.3f} %)")
    print(f"command latency p50 {stats['latency_ms_p50']:.3f} ms, p99 {stats['latency_ms_p99']:.3f} ms")
    print(f"messages: received {stats['messages']}, commands applied {stats['commands_applied']}, "
          f"failsafes {stats['failsafes']}, bad frames {stats['bad_frames']}")
    print(f"memory (RSS, MB) vehicle {first[1]:.1f} -> {last[1]:.1f}, controller {first[2]:.1f} -> {last[2]:.1f} "
          f"(from t = {first[0]} s to {last[0]} s)")


if __name__ == "__main__":
    main()
