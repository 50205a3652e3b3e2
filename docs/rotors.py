"""Rotor-level allocation on the `paper-motors` airframe: the tables and figures of
docs/reproduction.md, "Rotor-level allocation (airframe paper-motors)".

Flies the scenarios in process (quadftc.flight.fly, 1 kHz) with and without
``Safeguards.allocate_rotors`` and prints one Markdown table row per flight (ITAE x, y, z, phi,
theta, psi; divergence time). Needs matplotlib (Agg backend).

    python docs/rotors.py [--out docs/img]

Figures:

- motors_rotors.png   case1-motors, NLESOPPFTC: the rotor thrusts T_1..T_4 that the command asks
                      for (inverse mixer of U), channel clipping against rotor-level allocation
- motors_case3.png    case3-motors, NLESOPPFTC informed: z, psi and |e_xy| on `paper` and on
                      `paper-motors` with and without allocation
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from figures import HERE, REF, col, onset, save  # noqa: E402
from quadftc.airframe import channels_to_motors, load_airframe  # noqa: E402
from quadftc.flight import fly  # noqa: E402
from quadftc.scenario import load_scenario  # noqa: E402

CHANNELS = ("x", "y", "z", "phi", "theta", "psi")
ALLOCATE = {"safeguards": {"allocate_rotors": True}}
LINES = {"paper": dict(color="k", lw=1.0, ls=":", label="paper airframe"),
         "off": dict(color="tab:red", lw=1.1, label="paper-motors, channels clipped"),
         "on": dict(color="tab:blue", lw=1.4, label="paper-motors, rotor allocation")}


def on_airframe(scenario_name: str, airframe: str):
    return dataclasses.replace(load_scenario(scenario_name), airframe=load_airframe(airframe))


def flight(scenario, controller: str, informed: bool, allocate: bool):
    return fly(scenario, controller, "tuned", informed, gains=ALLOCATE if allocate else None)


def row(title: str, result) -> str:
    m = result.metrics
    itae = " | ".join(f"{m['itae'][c]:.3g}" for c in CHANNELS)
    end = f"† {m['divergence_time']:.2f} s" if m["diverged"] else ""
    return f"| {title} | {itae} | {end} |"


def table() -> dict:
    """Fly every combination, print the rows, return the flights the figures need."""
    keep = {}
    print("| run | ITAE x | y | z | phi | theta | psi | diverged |")
    print("|---|---|---|---|---|---|---|---|")
    for case, motors in (("case1", "case1-motors"), ("case3", "case3-motors")):
        paper_faults = on_airframe(motors, "paper")  # the same faults on the paper's channel limits
        runs = [(f"{case} on paper", load_scenario(case), False),
                (f"{motors} faults on paper", paper_faults, False)] if case == "case3" else \
               [(f"{case} on paper", load_scenario(case), False)]
        runs += [(f"{motors}, channels clipped", load_scenario(motors), False),
                 (f"{motors}, rotor allocation", load_scenario(motors), True)]
        if case == "case3":
            runs.append(("case3 faults on paper-motors, rotor allocation", on_airframe("case3", "paper-motors"), True))
        for title, scenario, allocate in runs:
            for controller in ("nlesoppftc", "smcftc"):
                for informed in (True, False):
                    if case == "case1" and not informed:
                        continue  # no faults: blind and informed are the same flight
                    if scenario.airframe.motor_thrust_max is None and allocate:
                        continue
                    r = flight(scenario, controller, informed, allocate)
                    mode = "" if case == "case1" else (" informed" if informed else " blind")
                    print(row(f"{title}: {controller}{mode}", r), flush=True)
                    keep[(case, title, controller, informed)] = r
    return keep


def rotors_figure(off, on, out: Path) -> None:
    """Rotor thrusts the command asks for (case 1 has no faults: command = what the rotors get)."""
    af = load_airframe("paper-motors")
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True, sharey=True)
    for ax, result, title in ((axes[0], off, "channels clipped (the vehicle then clips each rotor)"),
                              (axes[1], on, "rotor-level allocation")):
        t = col(result, "t")
        u = [col(result, f"U{i}") for i in range(1, 5)]
        thrusts = list(zip(*(channels_to_motors(af, *c) for c in zip(*u))))
        for i, series in enumerate(thrusts):
            ax.plot(t, series, lw=0.9, label=f"$T_{i + 1}$")
        ax.axhspan(0.0, af.motor_thrust_max, color="0.92", zorder=0)
        ax.set_title(f"case1-motors, NLESOPPFTC: {title}")
        ax.set_ylabel("rotor thrust asked (N)")
        ax.set_xlim(0.0, 6.0)
        ax.set_ylim(-4.0, 9.0)
    axes[0].legend(ncol=4, loc="upper right")
    axes[1].set_xlabel("t (s)")
    save(fig, out, "motors_rotors.png")


def case3_figure(paper, off, on, out: Path) -> None:
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for key, result in (("paper", paper), ("off", off), ("on", on)):
        t = col(result, "t")
        axes[0].plot(t, col(result, "z"), **LINES[key])
        axes[1].plot(t, col(result, "e_psi"), **LINES[key])
        exy = [(a * a + b * b) ** 0.5 for a, b in zip(col(result, "e_x"), col(result, "e_y"))]
        axes[2].plot(t, exy, **LINES[key])
    axes[0].plot(col(on, "t"), col(on, "z_d"), **REF)
    axes[0].set_ylabel("z (m)")
    axes[0].set_ylim(-20.0, 45.0)
    axes[1].set_ylabel(r"$e_\psi$ (rad)")
    axes[2].set_ylabel(r"$|e_{xy}|$ (m)")
    axes[2].set_yscale("log")
    axes[2].set_xlabel("t (s)")
    axes[0].legend(loc="lower right")
    axes[0].set_title("case3-motors, NLESOPPFTC tuned, informed")
    for ax in axes:
        onset(ax)
    save(fig, out, "motors_case3.png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=HERE / "img", help="output folder (default docs/img)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    runs = table()
    rotors_figure(runs[("case1", "case1-motors, channels clipped", "nlesoppftc", True)],
                  runs[("case1", "case1-motors, rotor allocation", "nlesoppftc", True)], args.out)
    case3_figure(runs[("case3", "case3-motors faults on paper", "nlesoppftc", True)],
                 runs[("case3", "case3-motors, channels clipped", "nlesoppftc", True)],
                 runs[("case3", "case3-motors, rotor allocation", "nlesoppftc", True)], args.out)


if __name__ == "__main__":
    main()
