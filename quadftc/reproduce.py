"""``quadftc reproduce``: the paper's simulation cases for both controllers, beside its tables."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

from quadftc.control.registry import configs
from quadftc.flight import FlightResult, fly
from quadftc.scenario import load_scenario

CASES = {"1": "case1", "2": "case2", "2-noise": "case2-noise", "3": "case3"}

#: Table 3 of the paper (case 3): ITAE per channel and energy per input.
TABLE3 = {
    "nlesoppftc": {"itae": {"x": 0.837, "y": 0.810, "z": 5.873, "phi": 0.434, "theta": 0.690, "psi": 0.028},
                   "energy": {"U1": 8.524, "U2": 1066.0, "U3": 1156.0, "U4": 0.488}},
    "smcftc": {"itae": {"x": 2.255, "y": 2.929, "z": 65.690, "phi": 4.066, "theta": 0.783, "psi": 0.128},
               "energy": {"U1": 8.698, "U2": 2.527e4, "U3": 2.264e4, "U4": 0.507}},
}
#: Table 2 of the paper (case 2 with noise): RMSE "normalised to eliminate the effect of magnitude".
TABLE2 = {
    "nlesoppftc": {"z": 0.0, "phi": 5.11e-2, "theta": 5.31e-2, "psi": 1.83e-9},
    "smcftc": {"z": 1.44e-1, "phi": 7.57e-2, "theta": 8.17e-2, "psi": 9.84e-3},
}


#: The flights of ``quadftc reproduce --all``: each gain set in each mode (config, informed), for both
#: controllers; the golden file of the regression tests (tests/data/golden_case3.json) holds them.
ALL_RUNS = (("tuned", True), ("tuned", False), ("paper", True), ("paper", False))


#: the paper's controllers, the default of ``quadftc reproduce``
PAPER_CONTROLLERS = ("nlesoppftc", "smcftc")


def yardstick_for(config: str | None) -> str | None:
    """The funnels that judge a reproduction with gain set ``config``: the paper's printed funnels
    for the paper's gains, the scenario's (tuned) otherwise; the same for every controller."""
    return "paper" if config == "paper" else None


def run_case(case: str, controllers=PAPER_CONTROLLERS, config: str | None = None, informed: bool = True,
             duration: float | None = None, progress=None, model_error: dict | None = None) -> dict[str, FlightResult]:
    """Fly one case for each controller (registry names) in process, in configuration ``config``
    (None: each controller's default), with the controllers' model of the airframe scaled by
    ``model_error`` (quadftc.flight.fly); ``progress(text)``, if given, is told of each flight
    before it starts (a flight takes seconds of computing)."""
    scenario = load_scenario(CASES[case])
    results = {}
    for name in controllers:
        if progress is not None:
            shown = config or configs(name)[0]
            progress(f"flying case {case}: {name}, '{shown}', {'fault-informed' if informed else 'blind'} ...")
        results[name] = fly(scenario, name, config, informed, duration, funnels=yardstick_for(config),
                            model_error=model_error)
    return results


def to_json(case: str, results: dict[str, FlightResult], config: str, informed: bool) -> dict:
    """The JSON form of one run (one gain set and mode, one or both controllers)."""
    return {"case": case, "scenario": CASES[case], "config": config, "informed": informed,
            "controllers": {name: r.metrics for name, r in results.items()}}


def all_runs_json(case: str, runs: list[dict]) -> dict:
    """The JSON form of ``--all``: the runs of :data:`ALL_RUNS` flown so far, each as :func:`to_json`."""
    return {"case": case, "scenario": CASES[case], "runs": runs}


def write_json_atomic(path: str | Path, document: dict) -> None:
    """Write JSON so that a crash leaves either the old file or the whole new one."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent or ".", prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(document, fh, indent=2, allow_nan=False)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())  # on disk before the rename: a power cut leaves the old file or the new
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return f"{v:.4g}"


def format_table(case: str, results: dict[str, dict]) -> str:
    """Plain-text table of metrics per controller name, with the paper's values beside ours:
    Table 3 (ITAE, energy) for case 3, Table 2 (normalised RMSE) for case 2 with noise."""
    names = list(results)
    table = TABLE3 if case == "3" else TABLE2 if case == "2-noise" else {}
    paper_names = [n for n in names if n in table]
    head = ["metric", *names, *(f"paper {n}" for n in paper_names)]
    rows = []

    def add(title: str, values: list, paper: list | None = None):
        rows.append([title, *(_fmt(v) for v in values),
                     *(_fmt(v) for v in (paper or [None] * len(paper_names)))])

    for key in ("x", "y", "z", "phi", "theta", "psi"):
        add(f"itae {key}", [results[n]["itae"][key] for n in names],
            [table[n]["itae"][key] for n in paper_names] if case == "3" else None)
    for key in ("U1", "U2", "U3", "U4"):
        add(f"energy {key}", [results[n]["energy"][key] for n in names],
            [table[n]["energy"][key] for n in paper_names] if case == "3" else None)
    for key in ("x", "y", "z", "phi", "theta", "psi"):
        add(f"rmse {key}", [results[n]["rmse"][key] for n in names],
            [table[n].get(key) for n in paper_names] if case == "2-noise" else None)
    for key in ("x", "y", "z", "phi", "theta", "psi"):
        add(f"inside funnel {key}", [results[n]["funnel_inside_fraction"][key] for n in names])
    for key in ("U1", "U2", "U3", "U4"):
        add(f"saturated s {key}", [results[n]["saturation_time"][key] for n in names])
    rows.append(["diverged", *(_diverged(results[n]) for n in names), *([""] * len(paper_names))])
    width = [max(len(r[i]) for r in [head] + rows) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, width)).rstrip() for r in [head] + rows]
    lines.insert(1, "  ".join("-" * w for w in width))
    if case == "3":
        lines.append("paper columns: Table 3 of Mai et al. 2024 (its energies are not comparable: docs/reproduction.md)")
    elif case == "2-noise":
        lines.append("paper columns: Table 2, RMSE 'normalised' in a way the paper does not define (not comparable)")
    return "\n".join(lines)


def _diverged(m: dict) -> str:
    if not m["diverged"]:
        return "no"
    return f"yes, at {m['divergence_time']:.2f} s ({m['divergence_reason']})"
