"""The ``quadftc`` command and its sub-commands."""

from __future__ import annotations

import argparse
import sys

from quadftc.airframe import AirframeError
from quadftc.flight import CONTROLLERS
from quadftc.scenario import ScenarioError


def _reproduce(args) -> int:
    from quadftc.reproduce import CASES, format_table, run_case, to_json, write_json_atomic

    controllers = tuple(CONTROLLERS) if args.controller == "both" else (args.controller,)
    case = "2-noise" if (args.case == "2" and args.noise) else args.case
    if args.noise and args.case != "2":
        print("quadftc reproduce: --noise applies to case 2 only", file=sys.stderr)
        return 2
    informed = not args.blind
    results = run_case(case, controllers, args.config, informed, args.duration)
    mode = "fault-informed" if informed else "blind"
    print(f"case {case} ({CASES[case]}), configuration '{args.config}', {mode}")
    print(format_table(case, results))
    if case == "3":
        print("\npaper columns: Table 3 of Mai et al. 2024; see docs/reproduction.md for what is comparable.")
    if args.json:
        write_json_atomic(args.json, to_json(case, results, args.config, informed))
        print(f"wrote {args.json}")
    return 1 if any(r.metrics["diverged"] for r in results.values()) and args.strict else 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="quadftc", description="Fault-tolerant quadrotor control testbed "
                                     "(NLESO + PPC + NFTSMC of Mai et al. 2024, and an SMC baseline).")
    sub = parser.add_subparsers(dest="command", required=True)

    rep = sub.add_parser("reproduce", help="run one of the paper's simulation cases in process, for both controllers",
                         description="Fly the paper's case 1 (no faults), 2 (constant faults) or 3 (time-varying "
                                     "faults) in one process and print the metrics beside the paper's tables.")
    rep.add_argument("--case", choices=("1", "2", "3"), default="3", help="paper case (default 3)")
    rep.add_argument("--noise", action="store_true", help="case 2 with Gaussian noise on the attitude measurements")
    rep.add_argument("--controller", choices=("both", *CONTROLLERS), default="both",
                     help="controller to fly (default both)")
    rep.add_argument("--config", choices=("tuned", "paper"), default="tuned",
                     help="gain set: 'paper' as printed, 'tuned' for the paper's input limits (default)")
    mode = rep.add_mutually_exclusive_group()
    mode.add_argument("--informed", dest="blind", action="store_false",
                      help="the controller is told tau and u^f (the paper's Fig. 2; default)")
    mode.add_argument("--blind", dest="blind", action="store_true", help="the controller relies on its observer only")
    rep.add_argument("--duration", type=float, default=None, help="seconds to fly (default: the case's 20 s)")
    rep.add_argument("--json", metavar="PATH", help="write the metrics as JSON")
    rep.add_argument("--strict", action="store_true", help="exit 1 if any flight diverged")
    rep.set_defaults(func=_reproduce, blind=False)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (AirframeError, ScenarioError, ValueError, OSError) as exc:
        print(f"quadftc {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"quadftc {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
