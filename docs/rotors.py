"""Rotor-level allocation and the loss of a rotor: the tables and figures of
docs/reproduction.md, "Rotor-level allocation" and "Loss of a whole rotor".

Part ``allocation``: flies case1/case3 and case1-motors/case3-motors in process
(quadftc.flight.fly, 1 kHz), NLESOPPFTC and SMCFTC with and without
``Safeguards.allocate_rotors``, INDI (which allocates by itself), and prints one Markdown row per
flight (ITAE x, y, z, phi, theta, psi; divergence time).
Part ``loss``: flies rotor-loss and rotor-loss-hover (rotor 1 off at 8 s, airframe
paper-motors-8n) with NLESOPPFTC and allocation, and with INDI; the controller is told of the
loss at once or later, and either gives up its torques (CascadeController.set_rotor_max) or
keeps its attitude law (only the allocator told; INDI's only way). Prints one row per flight. Needs matplotlib (Agg backend).

    python docs/rotors.py [--out docs/img] [--part allocation|loss|all]

Figures:

- motors_rotors.png   case1-motors, NLESOPPFTC: the rotor thrusts T_1..T_4 that the command asks
                      for (inverse mixer of U), channel clipping against rotor-level allocation
- motors_case3.png    case3-motors, NLESOPPFTC informed: z, psi and |e_xy| on `paper` and on
                      `paper-motors` with and without allocation
- rotor_loss.png      the rotor-loss flights: horizontal path, distance to the reference, e_z
                      and yaw rate
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from figures import HERE, REF, col, onset, save  # noqa: E402
from quadftc.common.airframe import channels_to_motors, load_airframe, motors_to_channels  # noqa: E402
from quadftc.control.contract import ChannelFaults  # noqa: E402
from quadftc.control.registry import build_controller  # noqa: E402
from quadftc.flight import fly  # noqa: E402
from quadftc.scenario import load_scenario  # noqa: E402
from sim_vehicle.faults import MotorFault  # noqa: E402
from sim_vehicle.vehicle import Vehicle  # noqa: E402

CHANNELS = ("x", "y", "z", "phi", "theta", "psi")
ALLOCATE = {"safeguards": {"allocate_rotors": True}}
LINES = {"paper": dict(color="k", lw=1.0, ls=":", label="paper airframe"),
         "off": dict(color="tab:red", lw=1.1, label="paper-motors, channels clipped"),
         "on": dict(color="tab:blue", lw=1.4, label="paper-motors, rotor allocation")}


def on_airframe(scenario_name: str, airframe: str):
    return dataclasses.replace(load_scenario(scenario_name), airframe=load_airframe(airframe))


def flight(scenario, controller: str, informed: bool, allocate: bool):
    """A cascade in its tuned gains, with or without rotor-level allocation; INDI in its default
    configuration, which allocates whenever the airframe has rotor limits."""
    if controller == "indi":
        return fly(scenario, controller, informed=informed)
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
            for controller in ("nlesoppftc", "smcftc", "indi"):
                for informed in (True, False):
                    if case == "case1" and not informed:
                        continue  # no faults: blind and informed are the same flight
                    if scenario.airframe.motor_thrust_max is None and allocate:
                        continue
                    if controller == "indi" and scenario.airframe.motor_thrust_max is not None and not allocate:
                        continue  # INDI has no channel-clipping variant on rotor limits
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


# -- loss of a rotor ------------------------------------------------------------------------------

TILT_LIMIT = math.radians(85.0)  #: the divergence criterion of quadftc.metrics


def fly_rotor_loss(controller: str, scenario_name: str, told_after: float | None, give_up_torques: bool = True) -> dict:
    """Fly a rotor-loss scenario with NLESOPPFTC (tuned, informed, allocation) or INDI (informed,
    its own allocation); the controller is told ``told_after`` s after the rotor stops (None:
    never): NLESOPPFTC gives up its torques, or only its allocator is told; INDI has only the
    latter. Returns time series at 100 Hz."""
    scenario = load_scenario(scenario_name)
    af = scenario.airframe
    loss = next(f for f in scenario.faults() if isinstance(f, MotorFault) and f.kind == "off")
    vehicle = Vehicle(af, scenario.faults(), dt=1e-3, initial_state=scenario.initial_state)
    cascade = controller != "indi"
    ctl = build_controller(controller, af, "tuned" if cascade else None, True, ALLOCATE if cascade else None)
    tell = ctl.set_rotor_max if give_up_torques else ctl.allocator.set_rotor_max
    to_channels = (lambda c: motors_to_channels(af, *c)) if ctl.output == "rotors" else (lambda c: c)
    trajectory = scenario.trajectory()
    y, ref, faults = [0.0] * 12, [0.0] * 12, ChannelFaults.healthy()
    vehicle.measure(y)
    trajectory.sample(0.0, ref)
    ctl.reset(0.0, y, ref)
    told = told_after is None
    out = {k: [] for k in ("t", "x", "y", "z", "x_d", "y_d", "z_d", "r", "tilt")}
    diverged = None
    for k in range(int(round(scenario.duration * 1000))):
        t = vehicle.t
        if not told and t >= loss.start + told_after:
            tell(loss.index, 0.0)
            told = True
        vehicle.measure(y)
        trajectory.sample(t, ref)
        vehicle.faults.channel_status(t, faults.tau, faults.bias)
        vehicle.set_command(*to_channels(ctl.step(t, y, ref, faults)))
        vehicle.step()
        s = vehicle.state
        if k % 10 == 0:
            tilt = math.acos(min(1.0, math.cos(s[6]) * math.cos(s[7])))  # body z from vertical
            for key, value in zip(out, (t, s[0], s[1], s[2], ref[0], ref[1], ref[2], s[11], tilt)):
                out[key].append(value)
        if vehicle.halted or abs(s[6]) > TILT_LIMIT or abs(s[7]) > TILT_LIMIT:  # crashed, diverged, or tipped over
            diverged = vehicle.t
            break
    out["distance"] = [math.dist(a, b) for a, b in zip(zip(out["x"], out["y"], out["z"]),
                                                       zip(out["x_d"], out["y_d"], out["z_d"]))]
    out["e_z"] = [a - b for a, b in zip(out["z"], out["z_d"])]
    out["diverged"], out["loss_time"] = diverged, loss.start
    return out


LOSS_RUNS = (  # controller, scenario, told after (s), torques given up, line style
    ("nlesoppftc", "rotor-loss-hover", 0.0, True, dict(color="tab:blue", lw=1.4)),
    ("nlesoppftc", "rotor-loss-hover", 0.02, True, dict(color="tab:green", lw=1.2)),
    ("nlesoppftc", "rotor-loss-hover", 0.1, True, dict(color="tab:olive", lw=1.0, ls="--")),
    ("nlesoppftc", "rotor-loss-hover", 0.02, False, dict(color="tab:red", lw=1.0)),
    ("indi", "rotor-loss-hover", 0.02, False, dict(color="tab:brown", lw=1.0, ls="-.")),
    ("nlesoppftc", "rotor-loss", 0.0, True, dict(color="tab:purple", lw=1.4)),
    ("nlesoppftc", "rotor-loss", 0.02, False, dict(color="tab:orange", lw=1.0)),
    ("indi", "rotor-loss", 0.0, False, dict(color="tab:pink", lw=1.0, ls="-.")),
)
NAMES = {"nlesoppftc": "NLESOPPFTC", "indi": "INDI"}


def loss_label(controller: str, name: str, told_after: float, give_up: bool) -> str:
    return (f"{name}, {NAMES[controller]} told after {told_after * 1000:.0f} ms, "
            f"{'torques given up' if give_up else 'attitude law kept'}")


def loss_table() -> list:
    print("| scenario, controller told after | controller | torques | max distance 8-20 s (m) | first > 1 m (s) | "
          "max abs e_z 8-20 s (m) | yaw rate at end (rad/s) | diverged |")
    print("|---|---|---|---|---|---|---|---|")
    runs = []
    for controller, name, told_after, give_up, style in LOSS_RUNS:
        r = fly_rotor_loss(controller, name, told_after, give_up)
        after = [i for i, t in enumerate(r["t"]) if t >= r["loss_time"]]
        beyond = next((f"{r['t'][i]:.2f}" for i in after if r["distance"][i] > 1.0), "-")
        end = "" if r["diverged"] is None else f"† {r['diverged']:.2f} s"
        torques = "given up" if give_up else "attitude law kept"
        print(f"| {name}, {told_after * 1000:.0f} ms | {NAMES[controller]} | {torques} | "
              f"{max(r['distance'][i] for i in after):.3g} | "
              f"{beyond} | {max(abs(r['e_z'][i]) for i in after):.3g} | {r['r'][-1]:.1f} | {end} |", flush=True)
        runs.append((loss_label(controller, name, told_after, give_up), r, style))
    return runs


def loss_figure(runs, out: Path) -> None:
    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5))
    (hover, paper, dist), (ez, yaw, tilt) = axes
    for label, r, style in runs:
        shown = [i for i, t in enumerate(r["t"]) if t >= 6.0]
        ax = hover if label.startswith("rotor-loss-hover") else paper
        ax.plot([r["x"][i] for i in shown], [r["y"][i] for i in shown], label=label, **style)
        for ax, key in ((dist, "distance"), (ez, "e_z"), (yaw, "r"), (tilt, "tilt")):
            ax.plot(r["t"], r[key], **style)
    reference = next(r for label, r, _ in runs if label.startswith("rotor-loss,"))
    paper.plot(reference["x_d"], reference["y_d"], **REF)
    hover.plot([0.0], [0.0], "k+", ms=14, label="hover point")
    hover.set_title("rotor-loss-hover: horizontal path, 6-20 s")
    paper.set_title("rotor-loss (paper trajectory): horizontal path, 6-20 s")
    for ax in (hover, paper):
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=7, loc="best")
    dist.axhline(1.0, color="k", lw=0.8, ls=":")
    dist.set_ylim(0.0, 6.0)
    dist.set_ylabel("distance to the reference position (m)")
    ez.set_ylim(-0.3, 0.3)
    ez.set_ylabel("$e_z$ (m)")
    yaw.set_ylabel(r"yaw rate $\dot\psi$ (rad/s)")
    tilt.set_ylabel("tilt of the body z axis (rad)")
    tilt.set_ylim(0.0, 1.6)
    for ax in (dist, ez, yaw, tilt):
        ax.set_xlabel("t (s)")
        ax.set_xlim(6.0, 20.0)
        onset(ax)
    fig.suptitle("Rotor 1 off at 8 s, paper-motors-8n, NLESOPPFTC tuned with rotor-level allocation and INDI "
                 "(the curves of a diverged flight end at the divergence)")
    save(fig, out, "rotor_loss.png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=HERE / "img", help="output folder (default docs/img)")
    ap.add_argument("--part", choices=("allocation", "loss", "all"), default="all", help="what to fly (default all)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.part in ("allocation", "all"):
        runs = table()
        rotors_figure(runs[("case1", "case1-motors, channels clipped", "nlesoppftc", True)],
                      runs[("case1", "case1-motors, rotor allocation", "nlesoppftc", True)], args.out)
        case3_figure(runs[("case3", "case3-motors faults on paper", "nlesoppftc", True)],
                     runs[("case3", "case3-motors, channels clipped", "nlesoppftc", True)],
                     runs[("case3", "case3-motors, rotor allocation", "nlesoppftc", True)], args.out)
    if args.part in ("loss", "all"):
        loss_figure(loss_table(), args.out)


if __name__ == "__main__":
    main()
