"""INDI beside NLESOPPFTC and SMCFTC: the table and figure of docs/reproduction.md, "A third
controller: INDI".

Flies the paper's cases 1-3, informed and blind, with the three controllers in process
(quadftc.flight.fly, 1 kHz, each controller's default configuration, the scenarios' yardstick)
and prints one Markdown row per flight: ITAE x, y, z, phi, theta, psi, the time inside the x, y,
z funnels, the roll energy and whether it diverged. Needs matplotlib (Agg backend).

    python docs/indi.py [--out docs/img]

Figure:

- indi_case3.png  case 3, blind: attitude errors e_phi, e_theta and e_z of the three controllers,
                  and INDI's estimate of the roll and pitch effectiveness (g_phi, g_theta) against
                  the fraction 1 - tau that the vehicle keeps
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from figures import CHANNELS, HERE, STYLE, SYMBOL, UNITS, col, onset, save  # noqa: E402
from quadftc.flight import fly  # noqa: E402
from quadftc.scenario import load_scenario  # noqa: E402

CONTROLLERS = ("nlesoppftc", "smcftc", "indi")
CASES = ("case1", "case2", "case3")
LABEL = {"nlesoppftc": "NLESOPPFTC", "smcftc": "SMCFTC", "indi": "**INDI**"}


def row(case: str, informed: bool, controller: str, m: dict) -> str:
    itae = " | ".join(f"{m['itae'][c]:.3g}" for c in CHANNELS)
    inside = " / ".join(f"{100 * m['funnel_inside_fraction'][c]:.0f}" for c in ("x", "y", "z"))
    diverged = f"† {m['divergence_time']:.2f} s" if m["diverged"] else "no"
    return (f"| {case[-1]} | {'informed' if informed else 'blind'} | {LABEL[controller]} | {itae} | {inside} | "
            f"{m['energy']['U2']:.3g} | {diverged} |")


def table() -> dict:
    """Fly every case, mode and controller, print the rows; return the case-3 blind flights."""
    print("| case | mode | controller | ITAE x | y | z | phi | theta | psi | inside funnel x / y / z (%) "
          "| energy U2 (N m s) | diverged |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    keep = {}
    for case in CASES:
        scenario = load_scenario(case)
        for informed in (True, False):
            for controller in CONTROLLERS:
                result = fly(scenario, controller, informed=informed)
                print(row(case, informed, controller, result.metrics), flush=True)
                if case == "case3" and not informed:
                    keep[controller] = result
    return keep


def kept_fraction(scenario, times: list[float], channel: int) -> list[float]:
    """1 - tau of channel ``channel`` (0 thrust .. 3 yaw) that the vehicle applies at each time."""
    faults, tau, bias = scenario.faults(), [0.0] * 4, [0.0] * 4
    kept = []
    for t in times:
        faults.channel_status(t, tau, bias)
        kept.append(1.0 - tau[channel])
    return kept


def case3_figure(runs: dict, out: Path) -> None:
    scenario = load_scenario("case3")
    fig, axes = plt.subplots(4, 1, figsize=(9.0, 9.5), sharex=True)
    for ax, ch in zip(axes, ("phi", "theta", "z")):
        for name, r in runs.items():
            ax.plot(col(r, "t"), col(r, f"e_{ch}"), **STYLE[name])
        late = [v for r in runs.values() for t, v in zip(col(r, "t"), col(r, f"e_{ch}")) if t >= 6.0]
        pad = 0.08 * (max(late) - min(late)) + 1e-4
        ax.set_ylim(min(late) - pad, max(late) + pad)
        ax.set_ylabel(f"$e_{{{SYMBOL[ch]}}}$ ({UNITS[ch]})")
    indi = runs["indi"]
    t = col(indi, "t")
    ax = axes[3]
    for ch, channel, color in (("phi", 1, "tab:green"), ("theta", 2, "tab:purple")):
        ax.plot(t, col(indi, f"g_{ch}"), color=color, lw=1.3, label=f"INDI estimate $g_{{{SYMBOL[ch]}}}$")
        ax.plot(t, kept_fraction(scenario, t, channel), color=color, lw=0.9, ls="--",
                label=f"$1 - \\tau_{{{SYMBOL[ch]}}}$ of the vehicle")
    ax.set_ylabel("effectiveness (of nominal)")
    ax.legend(loc="lower left", fontsize=8, ncol=2)
    for ax in axes:
        onset(ax)
        ax.grid(alpha=0.3)
        ax.set_xlim(6.0, 20.0)
    axes[0].legend(loc="upper left", fontsize=8, ncol=3)
    axes[0].set_title("Case 3, blind (no fault status), 6-20 s")
    axes[-1].set_xlabel("t (s)")
    save(fig, out, "indi_case3.png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=HERE / "img", help="output folder (default docs/img)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    case3_figure(table(), args.out)


if __name__ == "__main__":
    main()
