"""How the metrics degrade with link faults: loss 0/5/20/50 % and latency 0-50 ms (lockstep).

For each controller, loss rate and added latency (SIM_LINK_LOSS, SIM_LINK_DELAY, set over MAVLink
before the flight; independent losses, seed 1), flies the circle trajectory for ``--seconds`` in
lockstep and prints a Markdown table of position RMSE, attitude RMSE and divergence. Lockstep makes
every cell repeat exactly.
Usage: python bench/robustness.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from quadftc.demo import start_vehicle, stop_process
from quadftc.link.mavlink import ground_link

LOSSES = (0.0, 0.05, 0.2, 0.5)
DELAYS_MS = (0.0, 5.0, 10.0, 20.0, 50.0)


def fly(controller: str, loss: float, delay_ms: float, seconds: float, gains: str | None = None) -> dict:
    vehicle, port = start_vehicle("paper", None, ())
    try:
        link = ground_link(f"udpout:127.0.0.1:{port}")
        link.wait_heartbeat(10.0)
        link.set_params({"SIM_LINK_LOSS": loss, "SIM_LINK_DELAY": delay_ms})
        link.close()
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "fly.json"
            result = subprocess.run([sys.executable, "-m", "quadftc", "fly", "--connect", f"udpout:127.0.0.1:{port}",
                                     "--controller", controller, "--trajectory", "circle", "--duration", str(seconds),
                                     "--json", str(out), "--quiet", *(["--gains", gains] if gains else [])],
                                    capture_output=True, text=True, timeout=600)
            if result.returncode not in (0, 1):
                raise RuntimeError(result.stderr)
            return json.loads(out.read_text())["controllers"][controller]
    finally:
        stop_process(vehicle)


def cell(m: dict) -> str:
    pos = max(m["rmse"][k] for k in ("x", "y", "z"))
    att = max(m["rmse"][k] for k in ("phi", "theta", "psi"))
    text = f"{pos:.3f} / {att:.4f}"
    return text + (f" **div {m['divergence_time']:.1f} s**" if m["diverged"] else "")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--controller", action="append", help="controller[:gain file], repeatable "
                    "(default nlesoppftc, smcftc, nlesoppftc:rotorpy-px4)")
    args = ap.parse_args()
    for entry in args.controller or ("nlesoppftc", "smcftc", "nlesoppftc:rotorpy-px4"):
        controller, _, gains = entry.partition(":")
        label = f"{controller} with --gains {gains}" if gains else controller
        print(f"\n{label}: worst position RMSE (m) / worst attitude RMSE (rad), circle, {args.seconds:g} s\n")
        print("| loss \\ latency | " + " | ".join(f"{d:g} ms" for d in DELAYS_MS) + " |")
        print("|---" * (len(DELAYS_MS) + 1) + "|")
        for loss in LOSSES:
            row = [cell(fly(controller, loss, d, args.seconds, gains or None)) for d in DELAYS_MS]
            print(f"| {100 * loss:g} % | " + " | ".join(row) + " |", flush=True)


if __name__ == "__main__":
    main()
