"""The ``quadftc`` command and its sub-commands."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import sys
import threading
import time

from quadftc.common.airframe import AirframeError
from quadftc.common.cliargs import DURATION, NON_NEGATIVE, POSITIVE, SPIN_HELP, SPIN_US, error_text, output_file, output_folder
from quadftc.control.registry import BUILTIN as BUILTIN_CONTROLLERS, DEFAULT_CONTROLLER
from quadftc.reference import TRAJECTORIES
from quadftc.scenario import ScenarioError


def _reproduce(args) -> int:
    from quadftc.reproduce import (ALL_RUNS, CASES, PAPER_CONTROLLERS, all_runs_json, format_table, run_case, to_json,
                                   write_json_atomic)

    controllers = tuple(dict.fromkeys(args.controller)) if args.controller else PAPER_CONTROLLERS
    case = "2-noise" if (args.case == "2" and args.noise) else args.case
    if args.noise and args.case != "2":
        print("quadftc reproduce: --noise applies to case 2 only", file=sys.stderr)
        return 2
    if args.all and (args.config is not None or args.blind):
        print("quadftc reproduce: --all flies every configuration and mode; drop --config and --blind", file=sys.stderr)
        return 2
    runs, diverged = [], False
    for config, informed in ALL_RUNS if args.all else ((args.config, not args.blind),):
        results = run_case(case, controllers, config, informed, args.duration,
                           progress=lambda text: print(text, file=sys.stderr, flush=True), model_error=args.model_error)
        mode = "fault-informed" if informed else "blind"
        config = "/".join(dict.fromkeys(r.config for r in results.values()))
        runs.append(to_json(case, results, config, informed) | ({"model_error": args.model_error} if args.model_error else {}))
        diverged = diverged or any(r.metrics["diverged"] for r in results.values())
        if args.json:  # after every run, before its table: an interrupted --all leaves the runs flown so far
            write_json_atomic(args.json, all_runs_json(case, runs) if args.all else runs[0])
        print(f"case {case} ({CASES[case]}), configuration '{config}', {mode}")
        print(format_table(case, {name: r.metrics for name, r in results.items()}), flush=True)
    if args.json:
        print(f"wrote {args.json}")
    return 1 if diverged and args.strict else 0


def _measured(value: float) -> float | None:
    """A figure of the stats line, or None (JSON null) where nothing was measured (NaN)."""
    return value if math.isfinite(value) else None


def _fly(args) -> int:
    if args.serve:
        from quadftc.campaign.warm import serve

        return serve()
    from quadftc.common.airframe import load_airframe
    from quadftc.common.model import perturbed
    from quadftc.control.registry import build_controller, configs
    from quadftc.link.mavlink import LinkError, VehicleLink
    from quadftc.node import ControllerNode
    from quadftc.reference import make_trajectory
    from quadftc.reproduce import format_table, write_json_atomic

    from quadftc.common.mavlink.codec import load_key
    from quadftc.link.px4sim import Px4SimLink, SimulatorLost
    from quadftc.link.px4 import Px4Driver
    from quadftc.node import OffboardNode, Px4SimNode, parse_schedule
    from quadftc.common.processes import exit_status

    airframe = load_airframe(args.airframe)
    if args.link == "offboard":
        args.blind = True  # PX4 does not know the vehicle's channel faults (quadftc.node.OffboardNode)
    config = configs(args.controller)[0] if args.config is None else args.config
    controller = build_controller(args.controller, perturbed(airframe, **(args.model_error or {})), config,
                                  informed=not args.blind,
                                  gains=_gains_arg(args.gains) if args.gains else None)
    funnels = _funnels_arg(args.funnels)
    schedule = parse_schedule(_json_arg(args.schedule, "--schedule")) if args.schedule else None
    params = _json_arg(args.trajectory_params, "--trajectory-params") if args.trajectory_params else {}
    if not isinstance(params, dict):
        raise ValueError(f"--trajectory-params: expected a JSON object of keyword parameters, got {params!r:.60}")
    trajectory = make_trajectory(args.trajectory, **params)
    try:
        if args.latency_compensation is not None and args.link != "mavlink":
            raise ValueError("--latency-compensation needs the quadftc MAVLink link (--link mavlink)")
        if args.link == "offboard":
            if schedule:
                raise ValueError("--schedule needs the quadftc MAVLink link (set the vehicle's faults on its own hub)")
            driver = Px4Driver(args.connect, target_system=args.target_system, manual_control=False)
            link = driver.link
            node = OffboardNode(driver, controller, trajectory, args.duration, airframe, funnels,
                                rate=args.offboard_rate, log_rate=100.0 if args.csv else 0.0)
        elif args.link == "px4-sim":
            if schedule:
                raise ValueError("--schedule needs the quadftc MAVLink link (the PX4 simulator API has no fault protocol)")
            link = Px4SimLink(args.connect, airframe, connect_timeout=args.timeout)
            node = Px4SimNode(link, controller, trajectory, args.duration, airframe, funnels,
                              log_rate=100.0 if args.csv else 0.0)
        else:
            link = VehicleLink(args.connect, key=load_key(args.signing_key) if args.signing_key else None)
            link.spin = args.spin_us * 1e-6
            node = ControllerNode(link, controller, trajectory, args.duration, airframe, funnels,
                                  diag_rate=args.diag_rate, schedule=schedule,
                                  log_rate=100.0 if args.csv else 0.0,  # keep rows only for the CSV
                                  compensation=args.latency_compensation,
                                  model_airframe=perturbed(airframe, **(args.model_error or {})))
    except SimulatorLost as exc:
        print(f"quadftc fly: {exc}", file=sys.stderr)
        return 2
    if args.csv:
        node.log.stream(args.csv)  # rows reach PATH.partial as they are flown (quadftc.loop.FlightLog)
    stopped, status = "", 0  # why the flight ended before its duration, and the exit status that says so
    started = False  # set-up done: the flight flies; an interruption before it still writes the (empty) flight
    try:
        if not args.quiet and args.link == "mavlink":
            print(f"controller on {link.local_address[0]}:{link.local_address[1]} -> {args.connect}", flush=True)
        try:
            node.setup(heartbeat_timeout=args.timeout)
        except LinkError as exc:
            print(f"quadftc fly: {exc}", file=sys.stderr)
            if args.csv:
                node.log.abandon()
            link.close()
            return 2
        started = True
        node.run()
    except LinkError as exc:  # the vehicle went silent, or refused a schedule event
        stopped, status = str(exc), 2
    except KeyboardInterrupt as exc:  # Ctrl-C, SIGTERM, SIGHUP, the parent's death (quadftc.common.processes)
        stopped = f"interrupted by {_signal_name(exc)}{'' if started else ' before the flight started'}"
        status = exit_status(exc)
    # the files first, whole: a signal now (a second Ctrl-C, the demo's SIGTERM) waits until they are
    # written; then the vehicle is handed back (finish() may wait seconds for one that is gone), a
    # signal cutting that short; and a stdout that is gone (a closed pipe, a parent killed) costs nothing
    late = None  # a signal after the flight, while its files were written or the vehicle handed back
    try:
        try:
            with _signals_held():
                if stopped:
                    node.wall_end = time.monotonic()
                metrics = node.metrics.result()
                document = {"case": args.trajectory, "config": config, "informed": not args.blind,
                            **({"model_error": args.model_error} if args.model_error else {}), "complete": not stopped,
                            "incomplete_reason": stopped, "controllers": {args.controller: metrics},
                            "events": node.executed}
                if args.json:
                    write_json_atomic(args.json, document)
                if args.csv:
                    node.log.save(incomplete=stopped)
        except KeyboardInterrupt as exc:
            late = exc
    finally:  # a file that could not be written (OSError) leaves the vehicle handed back all the same
        try:
            if (stopped or late) and args.link != "offboard":
                link.close()  # no disarm: the vehicle may be gone; its failsafe or idle timeout takes over
            else:
                node.finish()  # offboard, also when stopped: PX4 is handed back its own position control
        except KeyboardInterrupt as exc:
            late = late or exc
    mode = "fault-informed" if not args.blind else "blind"
    if not args.quiet and not stopped:
        print(f"{args.controller} ({config}, {mode}) flew {metrics['duration']:.3f} s of simulated time")
        print(format_table("", {args.controller: metrics}))
    wall = max(node.wall_end - node.wall_start, 1e-9)
    stats = {"samples": node.samples, "bad_samples": node.bad_samples, "implausible_samples": node.implausible_samples,
             "foreign_messages": node.foreign_messages,
             "repeated_samples": node.repeated_samples, "skipped_samples": node.skipped_samples,
             "wall_s": round(wall, 4),
             "cycles_per_s": round(node.samples / wall, 1)}
    if args.link == "px4-sim":
        stats.update(bad_frames=link.bad, motor_saturations=link.saturated, stale_steps=link.stale_steps,
                     state_interval_us=link.state_interval_us)
    elif args.link == "offboard":
        stats.update(bad_frames=link.bad_frames, offboard_at=node.offboard_at, lag_ms_max=node.lag_ms_max,
                     lag_ms_mean=round(node.lag_ms_sum / max(node.samples, 1), 2))
    else:
        age = node.sample_age
        predictor = node.loop.predictor
        stats.update(bad_frames=link.bad_frames, unknown_ids=link.parser.unknown, foreign_datagrams=link.foreign,
                     foreign_messages=node.foreign_messages + link.foreign_messages,  # in flight + in exchanges
                     **{f"horizon_ms{suffix}": round(getattr(predictor, name) * 1000.0, 3) if predictor else 0.0
                        for suffix, name in (("", "horizon"), ("_min", "horizon_min"), ("_max", "horizon_max"))},
                     horizon_changes=predictor.changes if predictor else 0,
                     horizon_clamped=predictor.clamped if predictor else 0,
                     round_trip_ms=round(node.round_trip * 1000.0, 3) if node.round_trip is not None else None,
                     **{f"sample_{kind}_ms_{name}": _measured(histogram.percentile_ms(q))
                        for kind, histogram in (("age", age), ("delay", age.delays))
                        for name, q in (("p50", 0.5), ("p99", 0.99), ("max", 1.0))})
    print(f"stats: {json.dumps(stats, sort_keys=True)}", flush=True)
    if stopped:
        written = [path for path in (args.json, args.csv) if path]
        print(f"quadftc fly: {stopped}; the flight stopped after {metrics['duration']:.3f} of {args.duration:g} s"
              + (f", partial flight in {' and '.join(written)} (complete: false)" if written else ""), file=sys.stderr)
        return status
    if late is not None:
        print(f"quadftc fly: interrupted by {_signal_name(late)} after the flight (its files are complete)",
              file=sys.stderr)
        return exit_status(late)
    return 1 if metrics["diverged"] else 0


def _signal_name(interrupt: KeyboardInterrupt) -> str:
    """The signal an interrupt stands for (quadftc.common.processes.Terminated names it)."""
    return str(interrupt) or "SIGINT"


@contextlib.contextmanager
def _signals_held():
    """Within the block SIGINT, SIGTERM and SIGHUP wait: when it ends, not inside it, a SIGTERM or
    SIGHUP received raises quadftc.common.processes.Terminated, else a SIGINT KeyboardInterrupt."""
    from quadftc.common.processes import on_termination

    if threading.current_thread() is not threading.main_thread():  # (a command run in a thread: no signals there)
        yield
        return
    interrupted = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: interrupted.append(signum))
    try:
        with on_termination(lambda: None):  # SIGTERM, SIGHUP: Terminated as the block ends
            yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if interrupted:
        raise KeyboardInterrupt


def _tui(args) -> int:
    from quadftc.common.mavlink.codec import load_key, parse_address
    from quadftc.tui.app import QuadftcTui

    parse_address(args.connect, "udpout")  # a bad address is a user error, not a traceback
    key = load_key(args.signing_key) if args.signing_key else None
    from quadftc.common.processes import on_termination

    app = QuadftcTui(args.connect, rate=args.rate, key=key)
    with on_termination(app.exit):  # SIGTERM quits the TUI as q does
        app.run()
    return 0


def _keygen(args) -> int:
    import os
    import secrets

    fd = os.open(args.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(secrets.token_bytes(32).hex() + "\n")
    print(f"wrote a new MAVLink 2 signing key to {args.path} (keep it secret; give it to every process with "
          "--signing-key)")
    return 0


def _gains_arg(text: str) -> dict:
    """--gains: inline JSON, @FILE.json, or the name of a shipped gain file (quadftc/data/gains)."""
    from quadftc.common.datafiles import read_toml, shipped

    if text in shipped("data/gains") or text.endswith(".toml"):
        return read_toml(text, "data/gains", "gain file", ValueError)[0]
    return _json_arg(text, "--gains")


def _funnels_arg(text: str | None):
    """--funnels: a shipped yardstick's name, a TOML path, or an inline JSON table (quadftc.metrics)."""
    from quadftc.metrics import load_yardstick, yardstick_from_dict

    if text is None:
        return load_yardstick()
    if text.lstrip().startswith("{"):
        return yardstick_from_dict(_json_arg(text, "--funnels"), "--funnels")
    return load_yardstick(text)


def _json_arg(text: str, option: str):
    """A JSON document given inline or as @FILE / a path to a .json file."""
    from pathlib import Path

    source = text[1:] if text.startswith("@") else text
    if text.startswith("@") or source.endswith(".json"):
        try:
            text = Path(source).read_text()
        except OSError as exc:
            raise ValueError(f"{option}: cannot read {source}: {exc.strerror}") from None
        except UnicodeDecodeError:
            raise ValueError(f"{option}: cannot read {source}: not UTF-8 text") from None
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as exc:  # (JSONDecodeError; an integer of over 4300 digits; nested too deep)
        raise ValueError(f"{option}: not valid JSON: {exc}") from None


def _demo(args) -> int:
    from pathlib import Path

    from quadftc.demo import CONTROLLERS as DEMO_CONTROLLERS, run_demo

    if args.tui:
        from quadftc.demo import run_demo_tui

        return run_demo_tui(Path(args.out), args.config, not args.blind, args.duration,
                            controller=(args.controller or DEMO_CONTROLLERS)[0], model_error=args.model_error)
    return run_demo(Path(args.out), args.config, not args.blind, args.duration,
                    controllers=tuple(dict.fromkeys(args.controller)) if args.controller else DEMO_CONTROLLERS,
                    model_error=args.model_error)


CONTROLLER_HELP = (f"a controller: a built-in name ({', '.join(BUILTIN_CONTROLLERS)}), an installed plug-in's name (entry point group "
                   "quadftc.controllers) or package.module:Class (docs/controllers.md)")


def _controller_name(text: str) -> str:
    """A controller name that resolves (quadftc.control.registry), or a usage error."""
    from quadftc.control.registry import resolve

    try:
        resolve(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _add_controller(p, default: str) -> None:
    p.add_argument("--controller", action="append", type=_controller_name, metavar="NAME",
                   help=f"{CONTROLLER_HELP}; repeat for several (default {default})")


def _latency_compensation(text: str) -> float | str:
    """``auto`` or a horizon in ms (> 0) -> "auto" or seconds."""
    if text == "auto":
        return text
    try:
        ms = float(text)
    except ValueError:
        ms = math.nan
    if not 0.0 < ms < 1e4:
        raise argparse.ArgumentTypeError(f"expected auto or a latency in ms (0 < MS < 10000), got {text!r}")
    return ms / 1000.0


def _model_error(text: str) -> dict[str, float]:
    from quadftc.common.model import parse_model_error

    try:
        return parse_model_error(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _add_model_error(p) -> None:
    p.add_argument("--model-error", type=_model_error, metavar="mass=F,inertia=F,drag=F", default=None,
                   help="the controller's model of the airframe has its mass, inertia and drag coefficients scaled "
                        "by these factors (any of the three; the vehicle keeps its own): a model-mismatch study")


def _add_mode(p) -> None:
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--informed", dest="blind", action="store_false",
                      help="the controller is told tau and u^f (the paper's Fig. 2; default)")
    mode.add_argument("--blind", dest="blind", action="store_true", help="the controller relies on its observer only")
    p.set_defaults(blind=False)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="quadftc", description="Fault-tolerant quadrotor control testbed "
                                     "(NLESO + PPC + NFTSMC of Mai et al. 2024, an SMC baseline and INDI).")
    sub = parser.add_subparsers(dest="command", required=True)

    rep = sub.add_parser("reproduce", help="run one of the paper's simulation cases in process, for both controllers",
                         description="Fly the paper's case 1 (no faults), 2 (constant faults) or 3 (time-varying "
                                     "faults) in one process and print the metrics beside the paper's tables.")
    rep.add_argument("--case", choices=("1", "2", "3"), default="3", help="paper case (default 3)")
    rep.add_argument("--noise", action="store_true", help="case 2 with Gaussian noise on the attitude measurements")
    _add_controller(rep, "the paper's two, nlesoppftc and smcftc")
    rep.add_argument("--config", default=None, help="named configuration (gain set) of each controller: for the paper's "
                     "controllers 'paper' as printed, 'tuned' for the paper's input limits (default: each controller's own, "
                     "tuned for these)")
    _add_mode(rep)
    _add_model_error(rep)
    rep.add_argument("--duration", type=DURATION, default=None, help="seconds to fly (default: the case's 20 s)")
    rep.add_argument("--all", action="store_true",
                     help="fly every configuration in every mode (tuned and paper, informed and blind), one table each")
    rep.add_argument("--json", metavar="PATH", type=output_file, help="write the metrics as JSON (with --all: every run)")
    rep.add_argument("--strict", action="store_true", help="exit 1 if any flight diverged")
    rep.set_defaults(func=_reproduce)

    fly = sub.add_parser("fly", help="fly a running sim-vehicle (or any vehicle speaking our MAVLink conventions)",
                         description="Wait for the vehicle's heartbeat, read its limits and fault parameters, arm, fly "
                                     "the trajectory for the duration (vehicle time), print the metrics.")
    fly.add_argument("--link", choices=("mavlink", "px4-sim", "offboard"), default="mavlink",
                     help="mavlink: a quadftc sim-vehicle (SET_ACTUATOR_CONTROL_TARGET); px4-sim: be the autopilot of a "
                          "PX4 simulator API simulator (HIL_* over TCP; RotorPy, jMAVSim, Gazebo, sim-vehicle --px4-sim); "
                          "offboard: the position loop of a flying PX4 in OFFBOARD mode (SET_ATTITUDE_TARGET; blind)")
    fly.add_argument("--connect", default="udpout:127.0.0.1:14560", metavar="ADDRESS",
                     help="the vehicle: udpout:HOST:PORT (mavlink, offboard: PX4's MAVLink port) or tcp:HOST:PORT "
                          "(px4-sim) (default %(default)s)")
    fly.add_argument("--target-system", type=int, default=1, metavar="ID",
                     help="offboard: PX4's system id (MAV_SYS_ID; PX4 SITL instance N has N + 1; default 1)")
    fly.add_argument("--offboard-rate", type=POSITIVE, default=100.0, metavar="HZ",
                     help="offboard: position-loop rate, Hz of PX4's clock (it streams the state at it; default 100)")
    fly.add_argument("--controller", default=DEFAULT_CONTROLLER, type=_controller_name, metavar="NAME",
                     help=f"{CONTROLLER_HELP} (default %(default)s)")
    fly.add_argument("--config", default=None, help="named configuration of the controller (default: its own; "
                     "nlesoppftc and smcftc: tuned)")
    fly.add_argument("--funnels", metavar="NAME|PATH|JSON", help="the prescribed funnels that judge the flight's errors "
                     "(funnel containment): a shipped yardstick (tuned, paper), a TOML file or inline JSON (default tuned)")
    _add_mode(fly)
    _add_model_error(fly)
    fly.add_argument("--trajectory", default="paper", choices=tuple(TRAJECTORIES),
                     help="the reference to fly (quadftc/reference.py; default paper)")
    fly.add_argument("--trajectory-params", metavar="JSON",
                     help="keyword parameters of the trajectory, e.g. '{\"radius\": 0.5, \"z\": 1.0}'")
    fly.add_argument("--airframe", default="paper", help="the controller's model of the vehicle (default paper)")
    fly.add_argument("--duration", type=DURATION, default=20.0, help="simulated seconds to fly (default 20)")
    fly.add_argument("--timeout", type=POSITIVE, default=10.0, help="seconds to wait for the vehicle's heartbeat")
    fly.add_argument("--diag-rate", type=NON_NEGATIVE, default=20.0,
                     help="DEBUG_FLOAT_ARRAY diagnostics per simulated second, 0 for none (default 20)")
    fly.add_argument("--gains", metavar="JSON", help="override fields of the configuration: inline JSON, @FILE.json, "
                     "a .toml file or a shipped gain file by name (rotorpy-px4), "
                     "e.g. '{\"z\": {\"k1\": 5}, \"beta_attitude\": [120, 14400]}'")
    fly.add_argument("--schedule", metavar="JSON", help="fault events to send at simulated times, inline JSON or "
                     "@FILE: {\"events\": [{\"t\": 8, \"set\": {\"SIM_CF1_EN\": 1}}, "
                     "{\"t\": 9, \"inject\": {\"unit\": 101, \"type\": 1, \"instance\": 1}}]}")
    fly.add_argument("--signing-key", metavar="FILE", help="sign every frame with this MAVLink 2 key (and accept "
                     "only signed frames from the vehicle but its heartbeats)")
    fly.add_argument("--latency-compensation", type=_latency_compensation, metavar="auto|MS", default=None,
                     help="predict the state at the time the command acts, MS ms after the sample (auto: the "
                          "vehicle's SIM_LINK_DELAY + SIM_LINK_JITTER/2, followed as they change, plus in real time "
                          "the TIMESYNC round trip), with the controller's model and the commands in flight "
                          "(quadftc.latency; default off)")
    fly.add_argument("--spin-us", type=SPIN_US, default=0.0, metavar="US", help=SPIN_HELP + " (--link mavlink)")
    fly.add_argument("--json", metavar="PATH", type=output_file, help="write the metrics as JSON (the form of reproduce)")
    fly.add_argument("--csv", metavar="PATH", type=output_file, help="write the flight's time series as CSV")
    fly.add_argument("--quiet", action="store_true", help="print only the final stats line")
    fly.add_argument("--serve", action="store_true",
                     help="fly many flights from one warm process (a campaign's warm pool): read one JSON request "
                          "per line on stdin, {\"argv\": [fly options], \"stdout\": PATH, \"stderr\": PATH}, and "
                          "fly each in a forked copy of this process; the other options are ignored "
                          "(docs/campaigns.md, The warm pool)")
    fly.set_defaults(func=_fly)

    demo = sub.add_parser("demo", help="the demo flight: case 3 over MAVLink, both controllers, two processes each",
                          description="Start sim-vehicle and the controller as two processes on free loopback ports, "
                                      "fly the paper's case 3 in lockstep with the faults injected over MAVLink at "
                                      "t = 8 s, for both controllers; print the metrics; write tlogs, CSV and JSON.")
    demo.add_argument("--out", default="demo-out", type=output_folder, help="output folder (default %(default)s)")
    _add_controller(demo, "nlesoppftc and smcftc; --tui flies the first")
    demo.add_argument("--config", default=None, help="named configuration of each controller (default: its own)")
    _add_mode(demo)
    _add_model_error(demo)
    demo.add_argument("--duration", type=DURATION, default=None, help="simulated seconds (default 20)")
    demo.add_argument("--tui", action="store_true",
                      help="fly the first --controller (default nlesoppftc) at the wall clock's pace (lockstep, sim-vehicle --speed 1) with the TUI "
                           "attached (q quits and stops everything)")
    demo.set_defaults(func=_demo)

    tui = sub.add_parser("tui", help="watch a running vehicle and toggle its faults live",
                         description="A terminal UI that is one more MAVLink peer of a running sim-vehicle: live plots, "
                                     "the fault panel (from the vehicle's parameters), failure injection. Press ? for keys.")
    tui.add_argument("--connect", default="udpout:127.0.0.1:14560", metavar="udpout:HOST:PORT",
                     help="the vehicle's address (default %(default)s)")
    tui.add_argument("--rate", type=POSITIVE, default=10.0, help="redraws per second (default 10)")
    tui.add_argument("--signing-key", metavar="FILE", help="sign every frame with this MAVLink 2 key")
    tui.set_defaults(func=_tui)

    keygen = sub.add_parser("keygen", help="write a new MAVLink 2 signing key file (32 random bytes as 64 hex digits)")
    keygen.add_argument("path", help="the key file to create (it must not exist)")
    keygen.set_defaults(func=_keygen)

    from quadftc.campaign.cli import add_parser as add_campaign_parser

    add_campaign_parser(sub)
    return parser


def main(argv=None) -> int:
    from quadftc.common.processes import die_with_parent, exit_status, raise_on_termination

    raise_on_termination()  # SIGTERM and SIGHUP stop every command as Ctrl-C does
    die_with_parent()  # started by quadftc demo or a campaign: stop when it dies
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except BrokenPipeError:  # stdout closed by its reader (| head): quiet, as a Unix tool killed by SIGPIPE
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # nothing left to flush at exit
        return 128 + signal.SIGPIPE
    except (AirframeError, ScenarioError, ValueError, OSError) as exc:
        print(f"quadftc {args.command}: {error_text(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print(f"quadftc {args.command}: interrupted{f' by {exc}' if str(exc) else ''}", file=sys.stderr)
        return exit_status(exc)


if __name__ == "__main__":
    sys.exit(main())
