"""How far the case-3 metrics move when the controller's measurements move by a tiny amount.

For each flight of ``quadftc reproduce --all`` and each noise level sigma, flies case 3 in process
with Gaussian noise of standard deviation sigma (m, m/s, rad, rad/s) on all 12 measured signals
(sensor noise faults, one seed per flight) and prints, per metric group, the largest deviation
from the noise-free flight over the seeds: relative for ITAE, RMSE and energy, in seconds for
the times on a limit and the divergence time, as a fraction for funnel containment.

It answers two questions (docs/reproduction.md, docs/running.md):

- below which perturbation the metrics respond in proportion to it, which sizes the tolerances of
  the golden file (tests/data/golden_case3.json);
- how far the metrics move for perturbations of the size of float32 rounding, which the MAVLink
  telemetry applies to every sample (``quadftc demo`` against ``quadftc reproduce``).

Usage: python bench/sensitivity.py [--sigma 1e-12 1e-8] [--seeds 6] [--runs tuned-informed ...]
       [--controller nlesoppftc smcftc] [--start S] [--detail]
"""

from __future__ import annotations

import argparse
import dataclasses
import math

from quadftc.flight import fly
from quadftc.reproduce import ALL_RUNS
from quadftc.scenario import load_scenario
from sim_vehicle.faults import SIGNALS

RELATIVE = ("itae", "rmse", "energy")
ABSOLUTE = ("saturation_time", "funnel_inside_fraction")
RUN_NAMES = {f"{config}-{'informed' if informed else 'blind'}": (config, informed) for config, informed in ALL_RUNS}


def with_noise(scenario, sigma: float, seed: int, start: float = 0.0):
    """The scenario with Gaussian noise of ``sigma`` on every measured signal from ``start`` (s)."""
    noise = [{"kind": "sensor", "signal": s, "type": "noise", "value": sigma, "seed": seed, "start": start}
             for s in SIGNALS]
    return dataclasses.replace(scenario, fault_specs=[*scenario.fault_specs, *noise])


def deviations(metrics: dict, base: dict) -> dict[str, tuple[float, str]]:
    """Per group, the largest deviation of ``metrics`` from ``base`` and the metric it is on."""
    out = {}
    for group in RELATIVE + ABSOLUTE:
        worst = (0.0, "")
        for key, ref in base[group].items():
            got = metrics[group][key]
            dev = abs(got - ref) / abs(ref) if group in RELATIVE and ref else abs(got - ref)
            worst = max(worst, (dev, key))
        out[group] = worst
    a, b = metrics["divergence_time"], base["divergence_time"]
    out["divergence_time"] = (0.0 if a == b else math.inf if None in (a, b) else abs(a - b), "")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sigma", type=float, nargs="+", default=[1e-12, 1e-8])
    parser.add_argument("--seeds", type=int, default=6)
    parser.add_argument("--runs", nargs="+", choices=tuple(RUN_NAMES), default=list(RUN_NAMES))
    parser.add_argument("--controller", nargs="+", choices=("nlesoppftc", "smcftc"), default=["nlesoppftc", "smcftc"])
    parser.add_argument("--start", type=float, default=0.0,
                        help="noise from this time, s (default 0; 0.001 spares the first sample)")
    parser.add_argument("--detail", action="store_true", help="also print the largest deviation of every metric")
    args = parser.parse_args()
    scenario = load_scenario("case3")
    groups = RELATIVE + ABSOLUTE + ("divergence_time",)
    print(f"largest deviation over {args.seeds} seeds, noise from t = {args.start:g} s "
          f"(relative for {', '.join(RELATIVE)}; absolute otherwise)\n")
    print("| flight | sigma | " + " | ".join(groups) + " |")
    print("|---|---|" + "---|" * len(groups))
    detail = []
    for run in args.runs:
        config, informed = RUN_NAMES[run]
        for controller in args.controller:
            base = fly(scenario, controller, config, informed).metrics
            for sigma in args.sigma:
                flights = [fly(with_noise(scenario, sigma, seed, args.start), controller, config, informed).metrics
                           for seed in range(1, args.seeds + 1)]
                worst = {g: max(deviations(m, base)[g] for m in flights) for g in groups}
                cells = [f"{v:.1e} ({k})" if k else f"{v:.1e}" for v, k in (worst[g] for g in groups)]
                print(f"| {controller} {run} | {sigma:g} | " + " | ".join(cells) + " |", flush=True)
                if args.detail:
                    for group in RELATIVE + ABSOLUTE:
                        for key, ref in base[group].items():
                            spread = max(abs(m[group][key] - ref) for m in flights)
                            rel = spread / abs(ref) if group in RELATIVE and ref else spread
                            detail.append(f"| {controller} {run} | {sigma:g} | {group}.{key} | {ref:.4g} | {rel:.1e} |")
    if detail:
        print("\n| flight | sigma | metric | noise-free | largest deviation |\n|---|---|---|---|---|")
        print("\n".join(detail))


if __name__ == "__main__":
    main()
