"""Regenerate the figures of docs/reproduction.md (docs/img/*.png).

Flies the paper's case 3 in process (quadftc.flight.fly, 1 kHz, log at 100 Hz) and plots the
FlightLog columns (quadftc.loop.FlightLog: the loop's, then the controller's diagnostics). Needs matplotlib (Agg backend, no display).

    python docs/figures.py [--out docs/img] [--config tuned|paper]

Figures (case 3, configuration 'tuned', fault-informed unless said otherwise):

- case3_trajectory3d.png  3D trajectory of both controllers against X_d
- case3_position.png      x, y, z against X_d
- case3_attitude.png      phi, theta, psi against the (filtered) phi_d, theta_d and psi_d
- case3_funnels.png       the six tracking errors inside the prescribed funnel +-rho(t)
- case3_observer.png      NLESOPPFTC's D_hat with the injected disturbance d for reference
- case3_blind.png         tracking errors, informed vs blind (NLESOPPFTC and SMCFTC)
- case3_funnels_paper.png the funnel figure with the gains as printed (configuration 'paper')
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from quadftc.flight import fly  # noqa: E402
from quadftc.scenario import load_scenario  # noqa: E402

HERE = Path(__file__).resolve().parent
CHANNELS = ("x", "y", "z", "phi", "theta", "psi")
UNITS = {"x": "m", "y": "m", "z": "m", "phi": "rad", "theta": "rad", "psi": "rad"}
DHAT_UNITS = {"x": "m/s$^2$", "y": "m/s$^2$", "z": "m/s$^2$", "phi": "rad/s$^2$", "theta": "rad/s$^2$",
              "psi": "rad/s$^2$"}
SYMBOL = {"x": "x", "y": "y", "z": "z", "phi": r"\phi", "theta": r"\theta", "psi": r"\psi"}
STYLE = {"nlesoppftc": dict(color="tab:blue", lw=1.4, label="NLESOPPFTC"),
         "smcftc": dict(color="tab:red", lw=1.1, label="SMCFTC"),
         "indi": dict(color="tab:green", lw=1.2, label="INDI")}
REF = dict(color="k", lw=1.0, ls="--", label="reference", zorder=3)
FAULT_ONSET = 8.0


def col(result, name: str) -> list[float]:
    assert name in result.log.columns, name
    return result.log.column(name)


def onset(ax) -> None:
    ax.axvline(FAULT_ONSET, color="0.6", lw=0.8, ls=":")


def save(fig, out: Path, name: str) -> None:
    fig.tight_layout()
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    print(f"wrote {out / name}")


def trajectory3d(runs, out: Path) -> None:
    fig = plt.figure(figsize=(7.0, 6.0))
    ax = fig.add_subplot(projection="3d")
    any_run = next(iter(runs.values()))
    ax.plot(col(any_run, "x_d"), col(any_run, "y_d"), col(any_run, "z_d"), **REF)
    for name, r in runs.items():
        ax.plot(col(r, "x"), col(r, "y"), col(r, "z"), **STYLE[name])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title("Case 3, 3D trajectory (faults from 8 s)")
    ax.legend(loc="upper left")
    save(fig, out, "case3_trajectory3d.png")


def position(runs, out: Path) -> None:
    fig, axes = plt.subplots(3, 1, figsize=(8.0, 7.0), sharex=True)
    any_run = next(iter(runs.values()))
    t = col(any_run, "t")
    for ax, ch in zip(axes, ("x", "y", "z")):
        ax.plot(t, col(any_run, f"{ch}_d"), **REF)
        for name, r in runs.items():
            ax.plot(col(r, "t"), col(r, ch), **STYLE[name])
        onset(ax)
        ax.set_ylabel(f"${ch}$ (m)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", ncol=3, fontsize=8)
    axes[0].set_title("Case 3, position tracking")
    axes[-1].set_xlabel("t (s)")
    save(fig, out, "case3_position.png")


def attitude(runs, out: Path) -> None:
    fig, axes = plt.subplots(3, 2, figsize=(11.0, 7.0), sharex=True)
    for j, (name, r) in enumerate(runs.items()):
        t = col(r, "t")
        for i, ch in enumerate(("phi", "theta", "psi")):
            ax = axes[i, j]
            ax.plot(t, col(r, f"{ch}_d"), **REF)
            ax.plot(t, col(r, ch), **STYLE[name])
            onset(ax)
            ax.set_ylabel(f"${SYMBOL[ch]}$ (rad)")
            ax.grid(alpha=0.3)
        axes[0, j].set_title(f"{STYLE[name]['label']}: attitude vs desired")
        axes[0, j].legend(loc="upper right", fontsize=8)
        axes[-1, j].set_xlabel("t (s)")
    save(fig, out, "case3_attitude.png")


def funnels(runs, out: Path, filename: str = "case3_funnels.png", title: str = "") -> None:
    fig, axes = plt.subplots(3, 2, figsize=(11.0, 8.0), sharex=True)
    any_run = next(iter(runs.values()))
    t = col(any_run, "t")
    for k, ch in enumerate(CHANNELS):
        ax = axes[k % 3, k // 3]
        rho = col(any_run, f"rho_{ch}")
        ax.plot(t, rho, color="tab:green", ls="--", lw=1.0, label=r"$\pm\rho(t)$ (prescribed)")
        ax.plot(t, [-v for v in rho], color="tab:green", ls="--", lw=1.0)
        for name, r in runs.items():
            ax.plot(col(r, "t"), col(r, f"e_{ch}"), **STYLE[name])
        onset(ax)
        ax.set_ylabel(f"$e_{{{SYMBOL[ch]}}}$ ({UNITS[ch]})")
        ax.grid(alpha=0.3)
        if ch in ("phi", "theta"):
            ax.set_ylim(-0.3, 0.3)
        elif ch == "psi":
            ax.set_ylim(-1.2, 1.2)
        else:  # zoom on the steady state and the fault onset
            zoom = ax.inset_axes([0.45, 0.12, 0.52, 0.45])
            zoom.plot(t, rho, color="tab:green", ls="--", lw=1.0)
            zoom.plot(t, [-v for v in rho], color="tab:green", ls="--", lw=1.0)
            for name, r in runs.items():
                zoom.plot(col(r, "t"), col(r, f"e_{ch}"), **STYLE[name])
            zoom.axvline(FAULT_ONSET, color="0.6", lw=0.8, ls=":")
            zoom.set_xlim(5.0, 20.0)
            zoom.set_ylim(-2.0 * rho[-1], 2.0 * rho[-1])
            zoom.tick_params(labelsize=7)
            zoom.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[0, 0].set_title(f"{title}Position errors and prescribed funnels (inset: 5-20 s)")
    axes[0, 1].set_title(f"{title}Attitude errors and prescribed funnels")
    axes[-1, 0].set_xlabel("t (s)")
    axes[-1, 1].set_xlabel("t (s)")
    save(fig, out, filename)


def observer(result, scenario, out: Path) -> None:
    faults = scenario.faults()
    t = col(result, "t")
    d = [0.0] * 6
    injected = []
    for tk in t:
        faults.disturbances(tk, d)
        injected.append(list(d))
    fig, axes = plt.subplots(3, 2, figsize=(11.0, 7.0), sharex=True)
    for k, ch in enumerate(CHANNELS):
        ax = axes[k % 3, k // 3]
        ax.plot(t, [row[k] for row in injected], color="k", ls="--", lw=1.0, label="injected d")
        dhat = col(result, f"dhat_{ch}")
        ax.plot(t, dhat, color="tab:blue", lw=1.2, label=r"$\hat D$ (NLESO)")
        late = [v for tk, v in zip(t, dhat) if tk > 1.0] + [row[k] for row in injected]
        lo, hi = min(late), max(late)
        pad = max(0.15 * (hi - lo), 0.01)
        ax.set_ylim(lo - pad, hi + pad)  # the start-up transient of the first second is clipped
        onset(ax)
        ax.set_ylabel(f"$\\hat D_{{{SYMBOL[ch]}}}$ ({DHAT_UNITS[ch]})")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper left", fontsize=8)
    axes[0, 0].set_title("NLESOPPFTC position observers (first 1 s clipped)")
    axes[0, 1].set_title("NLESOPPFTC attitude observers (first 1 s clipped)")
    axes[-1, 0].set_xlabel("t (s)")
    axes[-1, 1].set_xlabel("t (s)")
    save(fig, out, "case3_observer.png")


def blind(runs, out: Path) -> None:
    styles = {("nlesoppftc", True): dict(color="tab:blue", lw=1.3, label="NLESOPPFTC informed"),
              ("nlesoppftc", False): dict(color="tab:cyan", lw=1.1, ls="--", label="NLESOPPFTC blind"),
              ("smcftc", True): dict(color="tab:red", lw=1.1, label="SMCFTC informed"),
              ("smcftc", False): dict(color="tab:orange", lw=1.1, ls="--", label="SMCFTC blind")}
    fig, axes = plt.subplots(3, 2, figsize=(11.0, 8.0), sharex=True)
    for k, ch in enumerate(CHANNELS):
        ax = axes[k % 3, k // 3]
        for key, r in runs.items():
            ax.plot(col(r, "t"), col(r, f"e_{ch}"), **styles[key])
        onset(ax)
        ax.set_ylabel(f"$e_{{{SYMBOL[ch]}}}$ ({UNITS[ch]})")
        ax.grid(alpha=0.3)
        ax.set_xlim(6.0, 20.0)
        late = [v for r in runs.values() for tk, v in zip(col(r, "t"), col(r, f"e_{ch}")) if tk >= 6.0]
        lo, hi = min(late), max(late)
        pad = 0.08 * (hi - lo) + 1e-4
        ax.set_ylim(lo - pad, hi + pad)
    axes[0, 0].legend(loc="upper left", fontsize=8, ncol=2)
    axes[0, 0].set_title("Case 3 position errors, 6-20 s: informed vs blind")
    axes[0, 1].set_title("Case 3 attitude errors, 6-20 s: informed vs blind")
    axes[-1, 0].set_xlabel("t (s)")
    axes[-1, 1].set_xlabel("t (s)")
    save(fig, out, "case3_blind.png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=HERE / "img", help="output folder (default docs/img)")
    ap.add_argument("--config", choices=("tuned", "paper"), default="tuned", help="gain set (default tuned)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario("case3")
    informed = {name: fly(scenario, name, args.config, informed=True) for name in ("nlesoppftc", "smcftc")}
    trajectory3d(informed, args.out)
    position(informed, args.out)
    attitude(informed, args.out)
    funnels(informed, args.out)
    observer(informed["nlesoppftc"], scenario, args.out)
    both = {(name, True): r for name, r in informed.items()}
    for name in ("nlesoppftc", "smcftc"):
        both[(name, False)] = fly(scenario, name, args.config, informed=False)
    blind(both, args.out)
    if args.config == "tuned":  # the printed gains, for contrast
        paper = {name: fly(scenario, name, "paper", informed=True) for name in ("nlesoppftc", "smcftc")}
        funnels(paper, args.out, "case3_funnels_paper.png", "Paper gains: ")


if __name__ == "__main__":
    main()
