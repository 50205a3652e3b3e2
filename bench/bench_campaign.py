"""Campaign throughput: simulated seconds per wall second and runs per minute, by worker count.

    python bench/bench_campaign.py [--runs 8] [--duration 10] [--workers 1 2] [--dask] [--repeat 1]

Flies a campaign of ``--runs`` runs of the paper's case 3 (NLESOPPFTC and SMCFTC alternately,
``--duration`` simulated seconds each, the faults from 8 s) with the local process pool at each
``--workers`` count (and with ``--dask`` on a LocalCluster of the largest count), each time into
a fresh results folder, and prints the figures. Every run is a sim-vehicle and a quadftc fly
process in lockstep over UDP, with their start-up (about 1 s of Python imports per run).
"""

from __future__ import annotations

import argparse
import tempfile
import time

from quadftc.campaign.executors import DaskExecutor, LocalExecutor
from quadftc.campaign.runner import run_campaign
from quadftc.campaign.spec import campaign_from_dict


def bench_campaign(runs: int, duration: float):
    return campaign_from_dict({"name": "bench", "runs": [
        {"name": f"case3-{i:03d}", "scenario": "case3", "duration": duration,
         "controller": ("nlesoppftc", "smcftc")[i % 2]} for i in range(runs)]})


def measure(campaign, executor) -> float:
    """Wall seconds to fly the whole campaign on ``executor``."""
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as out, executor:
        started = time.monotonic()
        counts = run_campaign(campaign, out, executor, progress=False)
        wall = time.monotonic() - started
    if counts["ok"] != len(campaign.runs):
        raise SystemExit(f"bench: not every run flew: {dict(counts)}")
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=8, help="runs per campaign (default 8)")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run (default 10)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts (default 1 2)")
    ap.add_argument("--dask", action="store_true", help="also the Dask executor on a LocalCluster")
    ap.add_argument("--repeat", type=int, default=1, help="measurements per configuration (default 1)")
    args = ap.parse_args()
    campaign = bench_campaign(args.runs, args.duration)
    simulated = args.runs * args.duration
    configs = [(f"local, {w} worker{'s' if w > 1 else ''}", LocalExecutor, w) for w in args.workers]
    if args.dask:
        configs.append((f"dask LocalCluster, {max(args.workers)} workers", DaskExecutor, max(args.workers)))
    print(f"{args.runs} runs of case 3, {args.duration:g} s each ({simulated:g} s simulated), lockstep over UDP")
    print(f"{'executor':32} {'wall s':>8} {'sim s / wall s':>15} {'runs / min':>11} {'speed-up':>9}")
    base = None
    for label, kind, workers in configs:
        for _ in range(args.repeat):
            wall = measure(campaign, kind(workers))
            base = base or wall
            print(f"{label:32} {wall:8.1f} {simulated / wall:15.2f} {60 * args.runs / wall:11.1f} "
                  f"{base / wall:9.2f}", flush=True)


if __name__ == "__main__":
    main()
