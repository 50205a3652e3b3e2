"""The ``sim-vehicle`` command: the simulated quadrotor as a MAVLink 2 vehicle over UDP."""

from __future__ import annotations

import argparse
import errno
import json
import signal
import sys

from quadftc.common.airframe import AirframeError, builtin_airframes, load_airframe
from quadftc.common.cliargs import (DURATION, FINITE, NON_NEGATIVE, POSITIVE, SPIN_HELP, SPIN_US, error_text, number,
                                   output_file)
from quadftc.common.mavlink.conventions import MAX_SAMPLE_RATE
from quadftc.common.mavlink.codec import SigningStore, load_key, parse_address
from quadftc.common.processes import die_with_parent
from sim_vehicle.ground import CRASH_SPEED, Ground
from sim_vehicle.server import FAILSAFE_ACTIONS, VehicleServer
from sim_vehicle.vehicle import Vehicle


IDLE_TIMEOUT = 60.0  #: s, default of --idle-timeout
FAILSAFE_TIMEOUT = 0.5  #: s, default of --failsafe-timeout
#: Hz, --rate: below, a step (0.1 s) is longer than the vehicle's fastest motion; above, one
#: sample costs up to 10,000 steps at the lowest telemetry rate
RATE_RANGE = (10.0, 10_000.0)
MIN_TELEMETRY_RATE = 1.0  #: Hz, --telemetry-rate's lower bound (the upper: MAX_SAMPLE_RATE and --rate)
IDLED = 3  #: exit status of a lockstep vehicle that stopped for want of a controller


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sim-vehicle",
        description="A simulated quadrotor (Mai et al. 2024 model) speaking MAVLink 2 over UDP. Any number of "
                    "peers (controller, TUI, MAVSDK, MAVProxy) may talk to it; faults are parameters (SIM_*) "
                    "and MAV_CMD_INJECT_FAILURE. See docs/mavlink.md.")
    p.add_argument("--listen", default="udpin:127.0.0.1:14560", metavar="udpin:HOST:PORT",
                   help="address to listen on; port 0 picks a free one (default %(default)s)")
    p.add_argument("--out", action="append", default=[], metavar="udpout:HOST:PORT",
                   help="also push telemetry to this address (repeatable), e.g. a MAVSDK or QGC listener")
    p.add_argument("--airframe", default="paper", help=f"airframe name ({', '.join(builtin_airframes())}) or TOML path")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep: advance only when the command answering each sample arrives (as fast as the "
                        "loop allows); realtime: run on the wall clock and hold the last command (default %(default)s)")
    p.add_argument("--speed", type=POSITIVE, default=None, metavar="X",
                   help="lockstep: never run faster than X times real time (1: the wall clock's pace, like "
                        "PX4_SIM_SPEED_FACTOR); the physics stays that of unpaced lockstep (default: unpaced)")
    p.add_argument("--rate", type=number(float, at_least=RATE_RANGE[0], at_most=RATE_RANGE[1]), default=1000.0,
                   help=f"physics rate, Hz, {RATE_RANGE[0]:g} to {RATE_RANGE[1]:g} (default %(default)s)")
    p.add_argument("--telemetry-rate", type=number(float, at_least=MIN_TELEMETRY_RATE, at_most=MAX_SAMPLE_RATE),
                   default=None,
                   help=f"samples per second of simulated time, {MIN_TELEMETRY_RATE:g} to {MAX_SAMPLE_RATE:g} and at most "
                        "--rate, rounded to a whole number of physics steps per sample (300 at 1000 Hz: 333.3, "
                        "which QF_TLM_HZ then says) (default: the physics rate, capped at 1000; with --px4-sim 250, "
                        "PX4 SITL's simulator rate)")
    p.add_argument("--log", metavar="FILE.tlog", type=output_file, help="write every frame sent and received to a .tlog")
    p.add_argument("--armed", action="store_true", help="start armed (otherwise arm with MAV_CMD_COMPONENT_ARM_DISARM)")
    p.add_argument("--failsafe", choices=FAILSAFE_ACTIONS, default="land",
                   help="real time: what to do when commands stop: land (descend at 0.5 m/s, attitude levelled, "
                        "disarm on touchdown), cut (motors off), hold (keep the last command) (default %(default)s)")
    p.add_argument("--failsafe-timeout", type=POSITIVE, default=FAILSAFE_TIMEOUT,
                   help="real time: seconds without a command before the failsafe, counted from the first command "
                        "(default %(default)s)")
    p.add_argument("--initial", nargs=3, type=FINITE, default=(0.0, 0.0, 0.0), metavar=("N", "E", "D"),
                   help="initial position in NED, m, at or above the ground (default 0 0 0: on the ground)")
    p.add_argument("--ground-altitude", type=FINITE, default=0.0, metavar="M",
                   help="height of the ground plane above the origin, m (NED down = -M; default %(default)s)")
    p.add_argument("--crash-speed", type=POSITIVE, default=CRASH_SPEED, metavar="M/S",
                   help="a touchdown faster than this (vertical speed) is a crash: motors stopped, disarmed "
                        "(default %(default)s)")
    p.add_argument("--duration", type=DURATION, default=None, help="stop after this many simulated seconds")
    p.add_argument("--idle-timeout", type=NON_NEGATIVE, default=IDLE_TIMEOUT, metavar="S",
                   help="lockstep: exit (status 3) when no command came for S s of wall time, so that a vehicle "
                        "whose controller is gone does not wait for ever; 0: never (default %(default)g)")
    p.add_argument("--spin-us", type=SPIN_US, default=0.0, metavar="US", help=SPIN_HELP)
    p.add_argument("--px4-sim", metavar="tcpin:HOST:PORT",
                   help="also be the simulator side of the PX4 simulator MAVLink API: wait for a PX4-API autopilot "
                        "(PX4 SITL, quadftc fly --link px4-sim) on this TCP address and run in lockstep with it "
                        "(HIL_SENSOR + HIL_STATE_QUATERNION out, HIL_ACTUATOR_CONTROLS in, at --telemetry-rate); "
                        "port 0 picks a free one")
    p.add_argument("--ardupilot-json", metavar="udpin:HOST:PORT",
                   help="be the physics of ArduPilot SITL over its JSON interface instead: answer each servo packet "
                        "(arducopter --model JSON:127.0.0.1 sends them to port 9002) with one step and the JSON state, "
                        "in lockstep at ArduPilot's frame rate; the airframe's rotors set the ArduPilot quad frame "
                        "(printed at start-up); the UDP telemetry at --telemetry-rate (default 250); port 0 picks a free one")
    p.add_argument("--sensor-seed", type=int, default=0, metavar="N",
                   help="--px4-sim: seed of the sensors' noise and biases (HIL_SENSOR, HIL_GPS; default %(default)s)")
    p.add_argument("--truth-log", metavar="FILE.csv", type=output_file,
                   help="--px4-sim, --ardupilot-json: write the true state of every sample (NED, rotor thrusts, armed, landed) to a CSV")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing key (64 hex digits, 'quadftc keygen FILE'): then PARAM_SET, COMMAND_LONG/INT "
                        "and actuator commands are accepted only signed with it, replays are refused, and every frame "
                        "sent is signed; heartbeats may stay unsigned. The signing timestamps are kept in "
                        "FILE.timestamp, so replays are refused across restarts too")
    p.add_argument("--allow-sysid", metavar="ID,ID", help="only these system ids may set parameters, send commands or "
                   "command the actuators (e.g. 1,255)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow --listen / --px4-sim / --ardupilot-json on an address other than 127.0.0.1: anyone who can reach it can then "
                        "read the telemetry and, without --signing-key, inject faults and fly the vehicle")
    p.add_argument("--list-params", action="store_true", help="print every parameter as a Markdown table and exit")
    return p


def _autopilot_address(args) -> tuple:
    """(option, host, port) of --px4-sim (tcpin:) or --ardupilot-json (udpin:), () for neither."""
    for where, text, scheme in (("--px4-sim", args.px4_sim, "tcpin"), ("--ardupilot-json", args.ardupilot_json, "udpin")):
        if text:
            mode, _, rest = text.partition(":")
            host, _, port = rest.partition(":")
            if mode != scheme or not host or not port.isdigit() or int(port) > 65535:
                raise ValueError(f"{where} takes {scheme}:HOST:PORT, got '{text}'")
            return where, host, int(port)
    return ()


def params_table() -> str:
    """Every parameter of the vehicle as a Markdown table (docs/mavlink.md includes it)."""
    from quadftc.common.mavlink.conventions import PARAMS

    set_by = {"QF_RATE_HZ": "`--rate`", "QF_TLM_HZ": "`--telemetry-rate`"}  # the other QF_*: the airframe
    rows = ["| name | default | range | meaning |", "|---|---|---|---|"]
    for spec in PARAMS:
        rng = "read-only" if spec.readonly else f"{spec.lo:g} .. {spec.hi:g}" + (" (integer)" if spec.integer else "")
        default = set_by.get(spec.name, "airframe") if spec.readonly else f"{spec.default:g}"
        rows.append(f"| `{spec.name}` | {default} | {rng} | {spec.doc} |")
    return "\n".join(rows)


def main(argv=None) -> int:
    die_with_parent()  # started by quadftc demo or a campaign: stop when it dies
    args = build_parser().parse_args(argv)
    if args.list_params:
        print(params_table())
        return 0
    try:
        mode, host, port = parse_address(args.listen, "udpin")
        outs = []
        for text in args.out:
            _, out_host, out_port = parse_address(text, "udpout")
            outs.append((out_host, out_port))
        if mode != "udpin":
            raise ValueError("--listen takes a udpin: address")
        if args.px4_sim and args.ardupilot_json:
            raise ValueError("--px4-sim and --ardupilot-json: one autopilot API at a time")
        if args.mode != "lockstep" and (args.px4_sim or args.ardupilot_json):
            raise ValueError("--px4-sim and --ardupilot-json step the vehicle when the autopilot asks (its lockstep): "
                             "--mode realtime does not apply to them")
        if args.spin_us and (args.mode != "lockstep" or args.px4_sim or args.ardupilot_json):
            raise ValueError("--spin-us is for the lockstep hub's own loop (the wait for quadftc fly's command), "
                             "not for --mode realtime, --px4-sim or --ardupilot-json")
        autopilot = _autopilot_address(args)
        if not args.allow_remote:
            for where, addr_host in [("--listen", host)] + ([autopilot[:2]] if autopilot else []):
                if addr_host not in ("127.0.0.1", "localhost"):
                    raise ValueError(f"{where} on {addr_host} exposes the vehicle beyond this machine; "
                                     "add --allow-remote if that is what you want (see docs/mavlink.md, Security)")
        key = load_key(args.signing_key) if args.signing_key else None
        allow = None
        if args.allow_sysid:
            try:
                allow = {int(v) for v in args.allow_sysid.split(",")}
            except ValueError:
                allow = set()
            if not allow or not all(1 <= v <= 255 for v in allow):
                raise ValueError(f"--allow-sysid takes system ids (1 to 255) separated by commas, got '{args.allow_sysid}'")
        airframe = load_airframe(args.airframe)
        n, e, d = args.initial
        ground = Ground(args.ground_altitude, args.crash_speed)
        # --ardupilot-json: one step per servo packet (the hub publishes a sample per step, the server
        # thins them out); ArduPilot's frame rate sets the step
        rate = min(args.rate, 1000.0) if args.ardupilot_json else args.rate
        vehicle = Vehicle(airframe, dt=1.0 / rate, initial_state=[n, -e, -d] + [0.0] * 9, ground=ground)
        telemetry_rate = rate if args.ardupilot_json else args.telemetry_rate or min(args.rate, 250.0 if args.px4_sim else 1000.0)
        server = VehicleServer(vehicle, (host, port), outs, args.mode, telemetry_rate, args.armed, args.failsafe,
                               args.failsafe_timeout, args.log, key=key, allow_sysids=allow,
                               signing_store=SigningStore(args.signing_key) if key else None, speed=args.speed)
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            print(f"sim-vehicle: {args.listen} is already in use: choose another port (port 0 picks a free one)",
                  file=sys.stderr)
        else:
            print(f"sim-vehicle: {error_text(exc)}", file=sys.stderr)
        return 2
    except (ValueError, AirframeError) as exc:
        print(f"sim-vehicle: {exc}", file=sys.stderr)
        return 2
    side = truth_log = None  # the autopilot's simulator side (sim_vehicle.simulator_side), its truth log
    if autopilot:
        from sim_vehicle.truth_log import TruthLog

        where, autopilot_host, autopilot_port = autopilot
        try:
            truth_log = TruthLog(args.truth_log) if args.truth_log else None
            if args.px4_sim:
                from sim_vehicle.px4_server import Px4ApiServer
                from sim_vehicle.sensors import SensorModel

                side = Px4ApiServer(server, (autopilot_host, autopilot_port), SensorModel(seed=args.sensor_seed),
                                    truth_log)
            else:
                from sim_vehicle.ardupilot_server import TELEMETRY_RATE, ArduPilotJsonServer

                side = ArduPilotJsonServer(server, (autopilot_host, autopilot_port), truth_log,
                                           min(args.telemetry_rate or TELEMETRY_RATE, 1000.0))
        except (ValueError, OSError) as exc:
            print(f"sim-vehicle: {where}: {error_text(exc)}", file=sys.stderr)
            if truth_log is not None:
                truth_log.close()
            server.close()
            return 2
    server.idle_timeout = args.idle_timeout
    server.spin = args.spin_us * 1e-6
    for signum in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, lambda *_: server.stop())
    print(f"sim-vehicle listening on {server.address[0]}:{server.address[1]} ({args.mode}, {airframe.name})", flush=True)
    if args.px4_sim:
        print(f"px4-sim listening on tcp:{side.address[0]}:{side.address[1]}", flush=True)
    elif args.ardupilot_json:
        print(f"ardupilot-json listening on udp:{side.address[0]}:{side.address[1]} ({side.describe()})", flush=True)
    until = args.duration if args.duration is not None else float("inf")
    try:
        (side or server).run(until)
    except KeyboardInterrupt:
        pass
    stats = server.stats()
    if side is not None:
        stats["px4_sim" if args.px4_sim else "ardupilot_json"] = side.counters
    if truth_log is not None:  # what a disk that failed cost it, as for the tlog
        stats["truth_log_dropped"], stats["truth_log_failed"] = truth_log.dropped, truth_log.failed
    print(f"stats: {json.dumps(stats, sort_keys=True)}", flush=True)
    if server.idled:
        print(f"sim-vehicle: no command for {args.idle_timeout:g} s in lockstep: stopped (--idle-timeout)",
              file=sys.stderr)
        return IDLED
    return 0


if __name__ == "__main__":
    sys.exit(main())
