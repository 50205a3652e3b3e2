"""CPU cost of the TUI while it watches a flight: one core's share, at the default 10 Hz redraw.

Starts sim-vehicle (real time, 1 kHz physics, 250 Hz telemetry) and quadftc fly (circle), runs
the TUI headless (textual's test driver: everything but the terminal write) for ``--seconds``,
and prints the process CPU time (all its threads: UI and MAVLink) over wall time.
Usage: python bench/bench_tui.py [--seconds 20] [--rate 10]
"""

from __future__ import annotations

import argparse
import asyncio
import subprocess
import sys
import time

from quadftc.demo import start_vehicle, stop_process
from quadftc.tui.app import QuadftcTui


async def watch(address: str, seconds: float, rate: float) -> tuple[float, float, int]:
    app = QuadftcTui(address, rate=rate)
    async with app.run_test(size=(160, 48)) as pilot:
        while not (app.snap and app.snap.connected and len(app.snap.diag["td"]) > 10):
            await pilot.pause(0.2)
        cpu0, wall0 = time.process_time(), time.perf_counter()
        await pilot.pause(seconds)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        return cpu, wall, len(app.snap.series["t"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=10.0, help="redraws per second")
    args = ap.parse_args()
    vehicle, port = start_vehicle("paper", None, ("--mode", "realtime", "--armed", "--telemetry-rate", "250"))
    address = f"udpout:127.0.0.1:{port}"
    flight = subprocess.Popen([sys.executable, "-m", "quadftc", "fly", "--connect", address, "--trajectory", "circle",
                               "--duration", "600", "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        cpu, wall, points = asyncio.run(watch(address, args.seconds, args.rate))
    finally:
        stop_process(flight)
        stop_process(vehicle)
    print(f"TUI at {args.rate:g} Hz redraw: {100 * cpu / wall:.1f} % of one core over {wall:.1f} s "
          f"({points} telemetry points in its history)")


if __name__ == "__main__":
    main()
