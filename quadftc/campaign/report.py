"""``quadftc campaign report DIR``: summary tables, the paper's tables beside ours, and figures.

Written into ``DIR/report/`` (or ``--out``):

- ``runs.csv`` / ``runs.md``: one row per run: its fields, status and metrics;
- ``groups.csv`` / ``groups.md``: per controller x group (the scenario, sweep or run name):
  counts by status and the mean metrics of the runs that neither failed nor diverged;
- ``paper_table3.*`` / ``paper_table2.*``: for runs of the scenarios ``case3`` and
  ``case2-noise``, the paper's Table 3 (ITAE, energy) and Table 2 (RMSE) beside our values;
- ``figures/``: per group of runs outside sweeps, the figure set of the paper's Section 4 (3D
  trajectory, position and attitude tracking, errors in their prescribed funnels, observer
  estimation error, commands), and per sweep the metrics against the swept fields (a heat map
  for two numeric axes, curves otherwise);
- ``report.md``: all of it on one page.

Metric names are those of the metrics JSON (docs/running.md): ``itae.z`` is ITAE of z (m s).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from quadftc.common.airframe import load_airframe
from quadftc.campaign.runner import STATUSES, ResultStore
from quadftc.campaign.model import PX4_METRICS, Campaign, RunSpec, Sweep
from quadftc.common.mavlink import conventions as conv
from quadftc.control.registry import build_controller
from quadftc.metrics import ERROR_CHANNELS, INPUT_CHANNELS
from quadftc.reproduce import TABLE2, TABLE3
from sim_vehicle.faults import parse_faults

#: the metrics of the summary tables, as "group.key" of the metrics JSON
TABLE_METRICS = (tuple(f"itae.{c}" for c in ERROR_CHANNELS) + tuple(f"rmse.{c}" for c in ERROR_CHANNELS)
                 + tuple(f"energy.{u}" for u in INPUT_CHANNELS)
                 + tuple(f"funnel_inside_fraction.{c}" for c in ERROR_CHANNELS))
#: scenario -> (file stem, title, the paper's values by controller, the metrics compared)
PAPER_TABLES = {
    "case3": ("paper_table3", "Table 3 (case 3): ITAE and energy", TABLE3,
              tuple(f"itae.{c}" for c in ERROR_CHANNELS) + tuple(f"energy.{u}" for u in INPUT_CHANNELS)),
    "case2-noise": ("paper_table2", "Table 2 (case 2 with noise): RMSE", {k: {"rmse": v} for k, v in TABLE2.items()},
                    tuple(f"rmse.{c}" for c in ("z", "phi", "theta", "psi"))),
}
PAPER_NOTES = {
    "case3": "The paper's energies are not comparable with ours (docs/reproduction.md).",
    "case2-noise": "The paper 'normalises' its RMSE in a way it does not define: not comparable "
                   "(docs/reproduction.md). "
                   "Over MAVLink the controller's metrics are of the state it measures, so with noise on the attitude "
                   "its attitude RMSE is mostly the noise (sd 0.022 rad); `quadftc reproduce --case 2 --noise` gives "
                   "the metrics of the true state.",
}
FAMILIES = {"itae": "ITAE (m s, rad s)", "rmse": "RMSE (m, rad)", "energy": "Energy (N s, N m s)",
            "funnel_inside_fraction": "Funnel containment (fraction of the flight inside the prescribed funnel)"}
UNITS = {"x": "m", "y": "m", "z": "m", "phi": "rad", "theta": "rad", "psi": "rad"}
ACCEL_UNITS = {"x": "m/s$^2$", "y": "m/s$^2$", "z": "m/s$^2$", "phi": "rad/s$^2$", "theta": "rad/s$^2$",
               "psi": "rad/s$^2$"}
COMMAND_UNITS = {"U1": "N", "U2": "N m", "U3": "N m", "U4": "N m"}


@dataclass
class RunResult:
    """A run of the campaign and what it produced (``record`` None: not flown yet)."""

    spec: RunSpec
    record: dict | None
    folder: Path

    @property
    def status(self) -> str:
        return self.record["status"] if self.record else "not run"

    def metric(self, name: str) -> float:
        """A metric by "group.key" (NaN if the run produced none)."""
        group, key = name.split(".")
        value = ((self.record or {}).get("metrics") or {}).get(group, {}).get(key)
        return math.nan if value is None else float(value)

    def series(self) -> dict[str, list[float]] | None:
        """The time series (quadftc.loop.FlightLog columns, 100 Hz) or None; of a flight that stopped early, what it flew.
        ValueError if the file is cut short (its last line has no newline: a number in it may be cut too)."""
        path = self.folder / "series.csv"
        if not path.exists():
            return None
        with open(path, newline="") as fh:
            lines = [line for line in fh if not line.startswith("#")]  # "# incomplete: ..."
        if lines and not lines[-1].endswith("\n"):
            raise ValueError(f"incomplete: its last line is cut short (no newline at its end): {lines[-1][-40:]!r}")
        rows = list(csv.reader(lines))
        return {name: [float(r[k]) for r in rows[1:]] for k, name in enumerate(rows[0])}


def load_results(root: str | Path) -> tuple[Campaign, list[RunResult], list[str]]:
    """The campaign of a results folder, each of its runs with its record if finished, and what
    could not be read (a record, a time series: one line each; those runs are left out)."""
    store = ResultStore(root)
    campaign = store.load_campaign()
    records, bad = store.read()
    unreadable = [f"`{name}`: runs/{name}.json: {problem}" for name, problem in bad.items()]
    return campaign, [RunResult(r, records.get(r.name), store.runs / r.name) for r in campaign.runs], unreadable


def write_report(root: str | Path, out: str | Path | None = None, figures: bool = True,
                 wrote: Callable[[Path], None] = lambda path: None) -> Path:
    """Write the report of a results folder; returns its folder. ``wrote`` is called with each
    table and figure as it is written (a figure takes a second or more), before report.md."""
    campaign, results, unreadable = load_results(root)
    out = Path(out) if out else Path(root) / "report"
    out.mkdir(parents=True, exist_ok=True)
    sections = [f"# Campaign {campaign.name}", "", *([campaign.description, ""] if campaign.description else []),
                _status_line(results), ""]
    after_status = len(sections)
    failed = [r for r in results if r.status == "failed"]
    if failed:
        sections += ["## Failed runs", ""] + [f"- `{r.spec.name}`: {r.record['error']}" for r in failed] + [""]
    columns, rows = _group_table(results)
    _write_table(out / "groups", columns, rows, wrote)
    sections += ["## Per group", "", "Controller x group ([groups.csv](groups.csv)); the metrics are means over the "
                 "runs that neither failed nor diverged (a diverged run's metrics cover only the time before it "
                 "diverged). Every run: [runs.md](runs.md) ([runs.csv](runs.csv)).", "",
                 _markdown(*_select(columns, rows, ("group", "controller", "runs", *STATUSES))), ""]
    for family, title in FAMILIES.items():
        wanted = ("group", "controller", *(m for m in TABLE_METRICS if m.startswith(family + ".")))
        sections += [f"### {title}", "", _markdown(*_select(columns, rows, wanted)), ""]
    _write_table(out / "runs", *_run_table(results), wrote)
    px4_runs = [r for r in results if r.spec.target == "px4"]
    if px4_runs:
        table = _write_table(out / "px4_runs", *_px4_table(px4_runs), wrote)
        sections += ["## PX4 runs", "", "PX4 SITL flew sim-vehicle (target = \"px4\"): tracking of the hold point, m, "
                     "judged from the vehicle's truth log from `settle` s after the take-off command to the land "
                     "command; north, east, down are the mean offsets (docs/simulators.md).", "", table, ""]
    for scenario, (stem, title, paper, metrics) in PAPER_TABLES.items():
        runs = [r for r in results if r.spec.scenario == scenario and r.record and r.record["metrics"]]
        if runs:
            table = _write_table(out / stem, *_paper_table(runs, paper, metrics), wrote)
            sections += [f"## The paper's {title}", "", table, "", PAPER_NOTES[scenario], ""]
    if figures:
        sections += _figures(campaign, results, out / "figures", wrote, unreadable)
    if unreadable:  # after the figures, which may find a series unreadable; shown under the counts
        sections[after_status:after_status] = [
            "## Unreadable files", "", "A run whose record is unreadable counts as not run here (`quadftc campaign "
            "run --retry-failed` flies it again):", "", *(f"- {u}" for u in unreadable), ""]
    (out / "report.md").write_text("\n".join(sections).rstrip() + "\n")
    return out


def _status_line(results: list[RunResult]) -> str:
    counts = {s: sum(r.status == s for r in results) for s in (*STATUSES, "not run")}
    return f"{len(results)} runs: " + ", ".join(f"{n} {s}" for s, n in counts.items() if n or s in STATUSES) + "."


# --- tables --------------------------------------------------------------------------------------------

def _run_table(results: list[RunResult]) -> tuple[list[str], list[list]]:
    columns = ["name", "group", "controller", "config", "informed", "sweep values", "status", *TABLE_METRICS,
               "divergence time", "error"]
    rows = []
    for r in results:
        s, rec = r.spec, r.record or {}
        metrics = rec.get("metrics") or {}
        sweep = "; ".join(f"{k} = {v}" for k, v in s.sweep["values"].items()) if s.sweep else ""
        rows.append([s.name, s.group, s.controller, s.config, s.informed, sweep, r.status,
                     *(r.metric(m) for m in TABLE_METRICS), metrics.get("divergence_time"), rec.get("error", "")])
    return columns, rows


def _px4_table(results: list[RunResult]) -> tuple[list[str], list[list]]:
    columns = ["name", "group", "status", *(m.split(".")[1] for m in PX4_METRICS), "max height", "error"]
    rows = [[r.spec.name, r.spec.group, r.status, *(r.metric(m) for m in PX4_METRICS),
             ((r.record or {}).get("metrics") or {}).get("max_height"), (r.record or {}).get("error", "")]
            for r in results]
    return columns, rows


def _group_table(results: list[RunResult]) -> tuple[list[str], list[list]]:
    columns = ["group", "controller", "runs", *STATUSES, *TABLE_METRICS]
    groups: dict[tuple[str, str], list[RunResult]] = {}
    for r in results:
        groups.setdefault((r.spec.group, r.spec.controller), []).append(r)
    rows = []
    for (group, controller), members in groups.items():
        good = [r for r in members if r.status == "ok"]
        means = [math.fsum(r.metric(m) for r in good) / len(good) if good else math.nan for m in TABLE_METRICS]
        rows.append([group, controller, len(members), *(sum(r.status == s for r in members) for s in STATUSES), *means])
    return columns, rows


def _paper_table(runs: list[RunResult], paper: dict, metrics: tuple[str, ...]) -> tuple[list[str], list[list]]:
    columns = ["metric", *(f"paper {c}" for c in paper), *(r.spec.name for r in runs)]
    rows = []
    for m in metrics:
        group, key = m.split(".")
        rows.append([m, *(paper[c][group][key] for c in paper), *(r.metric(m) for r in runs)])
    return columns, rows


def _write_table(stem: Path, columns: list[str], rows: list[list], wrote: Callable[[Path], None]) -> str:
    """Write ``stem``.csv (full precision) and ``stem``.md (4 significant digits); returns the Markdown."""
    with open(stem.with_suffix(".csv"), "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        writer.writerows([["" if v is None or (isinstance(v, float) and math.isnan(v)) else v for v in row]
                          for row in rows])
    markdown = _markdown(columns, rows)
    stem.with_suffix(".md").write_text(markdown + "\n")
    wrote(stem.with_suffix(".csv"))
    wrote(stem.with_suffix(".md"))
    return markdown


def _markdown(columns: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    return "\n".join(lines + ["| " + " | ".join(_cell(v) for v in row) + " |" for row in rows])


def _select(columns: list[str], rows: list[list], wanted) -> tuple[list[str], list[list]]:
    index = [columns.index(c) for c in wanted]
    return [columns[i] for i in index], [[row[i] for i in index] for row in rows]


def _cell(value) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value).replace("|", "\\|")


# --- figures -------------------------------------------------------------------------------------------

def _figures(campaign: Campaign, results: list[RunResult], folder: Path, wrote: Callable[[Path], None],
             unreadable: list[str]) -> list[str]:
    """Draw every figure; returns the Markdown section that shows them. A time series that cannot
    be read is not drawn, and said so in ``unreadable``."""
    try:
        import matplotlib
    except ImportError:
        return ["Figures skipped: matplotlib is not installed (pip install 'quadftc[figures]')."]
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    lines = ["## Figures", ""]
    groups: dict[str, list[tuple[RunResult, dict]]] = {}
    for r in results:
        # a failed run is not a result: its partial series (if any) stays in its folder, undrawn
        try:
            series = r.series() if r.spec.sweep is None and r.status != "failed" else None
        except (OSError, ValueError, IndexError) as exc:  # a file damaged after the run was stored
            unreadable.append(f"`{r.spec.name}`: runs/{r.spec.name}/series.csv: unreadable "
                              f"({type(exc).__name__}: {exc}); not drawn")
            continue
        if series:
            groups.setdefault(r.spec.group, []).append((r, series))
    for group, runs in groups.items():
        lines += [f"### {group}", ""]
        for kind, draw in GROUP_FIGURES.items():
            fig = draw(plt, group, runs)
            if fig is not None:
                lines.append(_save(plt, fig, folder / f"{group}_{kind}.png", wrote))
        lines.append("")
    for sweep in campaign.sweeps:
        members = [r for r in results if r.spec.sweep and r.spec.sweep["name"] == sweep.name]
        lines += [f"### Sweep {sweep.name}", "",
                  _save(plt, _sweep_figure(plt, sweep, members), folder / f"sweep_{sweep.name}.png", wrote), ""]
    return lines


def _save(plt, fig, path: Path, wrote: Callable[[Path], None]) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    wrote(path)
    return f"![{path.name}](figures/{path.name})"


def _event_times(runs) -> list[float]:
    """When faults were set or engage (event times and SIM_*_START values), for dotted markers."""
    times = set()
    for r, _ in runs:
        for event in r.spec.schedule:
            times.add(event["t"])
            times.update(v for k, v in event.get("set", {}).items() if k.endswith("_START"))
    return sorted(t for t in times if t > 0)


def _panels(plt, runs, names: tuple[str, ...], title: str, draw, ylabel):
    """A figure of one panel per name (3 rows, or 2 x 2 for four); ``draw(ax, name, k, run, series)``
    for each run, fault markers, labels; ``ylabel(name)`` gives each panel's label. Returns the figure
    and its axes by name."""
    rows, cols = (2, 2) if len(names) == 4 else (3, len(names) // 3)
    fig, axes = plt.subplots(rows, cols, figsize=(5.6 * cols, 2.3 * rows + 0.7), sharex=True, squeeze=False)
    order = axes.flat if len(names) == 4 else axes.T.flat  # U1 U2 / U3 U4; x y z | phi theta psi
    marks = _event_times(runs)
    by_name = dict(zip(names, order))
    for name, ax in by_name.items():
        for k, (r, series) in enumerate(runs):
            draw(ax, name, k, r, series)
        for t in marks:
            ax.axvline(t, color="0.6", lw=0.8, ls=":")
        ax.set_ylabel(ylabel(name))
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(loc="best", fontsize=7)
    fig.suptitle(title)
    return fig, by_name


def _fit(axes: dict, values: dict[str, list[float]]) -> None:
    """Set each panel's y range to its ``values`` (padded): the data that matter, not limits far away
    or a start-up transient."""
    for name, ax in axes.items():
        low, high = min(values[name]), max(values[name])
        pad = 0.1 * (high - low) or 0.1 * max(abs(high), 1e-3)
        ax.set_ylim(low - pad, high + pad)


def _color(k: int) -> str:
    return f"C{k % 10}"


def _trajectory3d(plt, group, runs):
    fig = plt.figure(figsize=(7.0, 6.0))
    ax = fig.add_subplot(projection="3d")
    first = runs[0][1]
    ax.plot(first["x_d"], first["y_d"], first["z_d"], color="k", ls="--", lw=1.0, label="reference")
    for k, (r, s) in enumerate(runs):
        ax.plot(s["x"], s["y"], s["z"], color=_color(k), lw=1.2, label=r.spec.name)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{group}: 3D trajectory")
    ax.legend(loc="upper left", fontsize=7)
    return fig


def _position(plt, group, runs):
    def draw(ax, ch, k, r, s):
        if k == 0:
            ax.plot(s["t"], s[f"{ch}_d"], color="k", ls="--", lw=1.0, label="reference")
        ax.plot(s["t"], s[ch], color=_color(k), lw=1.2, label=r.spec.name)
    return _panels(plt, runs, ("x", "y", "z"), f"{group}: position tracking", draw, lambda ch: f"{ch} (m)")[0]


def _attitude(plt, group, runs):
    def draw(ax, ch, k, r, s):
        ax.plot(s["t"], s[f"{ch}_d"], color=_color(k), ls="--", lw=0.9, label=f"{r.spec.name} desired")
        ax.plot(s["t"], s[ch], color=_color(k), lw=1.2, label=r.spec.name)
    return _panels(plt, runs, ("phi", "theta", "psi"), f"{group}: attitude tracking (dashed: desired)", draw,
                   lambda ch: f"$\\{ch}$ (rad)")[0]


def _errors(plt, group, runs):
    """The errors in their funnels, with an inset on the last three quarters of a flight of 5 s or more."""
    end = max(s["t"][-1] for _, s in runs)
    insets: dict = {}

    def draw(ax, ch, k, r, s):
        t, e, rho = s["t"], s[f"e_{ch}"], s[f"rho_{ch}"]
        if end >= 5.0 and ax not in insets:
            insets[ax] = ax.inset_axes([0.45, 0.1, 0.52, 0.42])
            insets[ax].set_xlim(0.25 * end, end)
            insets[ax].tick_params(labelsize=6)
            insets[ax].grid(alpha=0.3)
        for target in (ax, insets.get(ax)):
            if target is not None:
                target.plot(t, rho, color=_color(k), ls="--", lw=0.8, label=r"$\pm\rho$ prescribed" if k == 0 else None)
                target.plot(t, [-v for v in rho], color=_color(k), ls="--", lw=0.8)
                target.plot(t, e, color=_color(k), lw=1.2, label=r.spec.name)
        ax.set_ylim(-1.3 * max(rho), 1.3 * max(rho))
        if ax in insets:
            insets[ax].set_ylim(-2.0 * rho[-1], 2.0 * rho[-1])
    title = f"{group}: tracking errors in the prescribed funnels" + (" (insets: from 25 %)" if end >= 5.0 else "")
    return _panels(plt, runs, ERROR_CHANNELS, title, draw, lambda ch: f"$e_{{{_symbol(ch)}}}$ ({UNITS[ch]})")[0]


def _disturbance_estimate(run: RunSpec) -> tuple[str, ...]:
    """The six diagnostics (x..psi) in which the run's controller estimates the injected
    disturbance: the per-axis panel of its layout marked ``truth = "disturbance"``
    (quadftc.control.contract.Panel); () if it has none or cannot be built here."""
    try:
        controller = build_controller(run.controller, load_airframe(run.airframe), run.config, run.informed, run.gains)
    except ValueError:  # a PX4 run, a plug-in not installed here, an airframe file gone (AirframeError)
        return ()
    return next((p.fields for p in controller.layout.panels if p.per_axis and p.truth == "disturbance"), ())


def _observer(plt, group, runs):
    """D_hat - d of the runs whose controller estimates the disturbance (its layout says in which
    fields) and did (SMCFTC's layout has the cascade's D_hat, all zero); the y ranges leave out the
    first 20 % (at most 1 s)."""
    estimates = {r.spec.name: _disturbance_estimate(r.spec) for r, _ in runs}
    observed = [(r, s) for r, s in runs
                if estimates[r.spec.name] and any(v for name in estimates[r.spec.name] for v in s.get(name, ()))]
    if not observed:
        return None
    errors = {}
    for r, s in observed:
        d = _injected_disturbance(r.spec, s["t"])
        errors[r.spec.name] = {ch: [dh - row[i] for dh, row in zip(s[name], d)]
                               for i, (ch, name) in enumerate(zip(ERROR_CHANNELS, estimates[r.spec.name]))}

    def draw(ax, ch, k, r, s):
        ax.plot(s["t"], errors[r.spec.name][ch], color=_color(k), lw=1.1, label=r.spec.name)
    fig, axes = _panels(plt, observed, ERROR_CHANNELS, f"{group}: observer estimation error $\\hat D - d$ (d: "
                        "injected disturbance; blind, D also holds the channel faults; start-up clipped)", draw,
                        lambda ch: f"$\\hat D_{{{_symbol(ch)}}} - d$ ({ACCEL_UNITS[ch]})")
    _fit(axes, {ch: [v for r, s in observed for t, v in zip(s["t"], errors[r.spec.name][ch])
                     if t >= min(1.0, 0.2 * s["t"][-1])] for ch in ERROR_CHANNELS})
    return fig


def _commands(plt, group, runs):
    limits = {r.spec.name: _limits(r.spec.airframe) for r, _ in runs}

    def draw(ax, u, k, r, s):
        ax.plot(s["t"], s[u], color=_color(k), lw=1.0, label=r.spec.name)
        for bound in limits[r.spec.name][INPUT_CHANNELS.index(u)]:
            ax.axhline(bound, color=_color(k), ls="--", lw=0.7)
    fig, axes = _panels(plt, runs, INPUT_CHANNELS, f"{group}: commands (dashed: limits, where in range)", draw,
                        lambda u: f"{u} ({COMMAND_UNITS[u]})")
    _fit(axes, {u: [v for _, s in runs for v in s[u]] for u in INPUT_CHANNELS})
    return fig


GROUP_FIGURES = {"trajectory3d": _trajectory3d, "position": _position, "attitude": _attitude, "errors": _errors,
                 "observer": _observer, "commands": _commands}


def _symbol(ch: str) -> str:
    return f"\\{ch}" if ch in ("phi", "theta", "psi") else ch


def _limits(airframe: str) -> list[tuple[float, float]]:
    af = load_airframe(airframe)
    return [(af.thrust_min, af.thrust_max)] + [(-m, m) for m in af.torque_max]


def _injected_disturbance(run: RunSpec, times: list[float]) -> list[list[float]]:
    """The disturbance d(t) (paper frame) that the run's schedule set on the vehicle, at ``times``."""
    values, segments = conv.default_values(), []
    for event in run.schedule:
        if "set" in event:
            values.update(event["set"])
            specs = [s for g in conv.GROUPS if g.startswith("D_") for s in conv.group_fault_specs(g, values)]
            segments.append((event["t"], parse_faults(specs)))
    out, d = [], [0.0] * 6
    for t in times:
        active = [fs for start, fs in segments if start <= t + 1e-9]
        if active:
            active[-1].disturbances(t, d)
        out.append(list(d) if active else [0.0] * 6)
    return out


def _sweep_figure(plt, sweep: Sweep, runs: list[RunResult]):
    """The sweep's metrics against its numeric axes: heat maps for two numeric axes of a product,
    curves (one line per value of the other axes) otherwise. Diverged runs are marked x."""
    values = {a: [r.spec.sweep["values"][a] for r in runs] for a in sweep.axes}
    numeric = [a for a in sweep.axes if all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                               for v in values[a])]
    others = [a for a in sweep.axes if a not in numeric]

    def label(r):
        return ", ".join(f"{a} = {r.spec.sweep['values'][a]}" for a in others) or sweep.name

    series: dict[str, list[RunResult]] = {}
    for r in runs:
        series.setdefault(label(r), []).append(r)
    if len(numeric) == 2 and sweep.combine == "product":
        return _heat_maps(plt, sweep, numeric, series)
    xs = numeric or [None]
    fig, axes = plt.subplots(len(sweep.metrics), len(xs), figsize=(5.0 * len(xs), 2.6 * len(sweep.metrics) + 0.6),
                             squeeze=False)
    for i, metric in enumerate(sweep.metrics):
        for j, axis in enumerate(xs):
            ax = axes[i, j]
            for k, (name, members) in enumerate(series.items()):
                points = sorted((r.spec.sweep["values"][axis] if axis else k, r.metric(metric), r.status)
                                for r in members)
                style = "-o" if len(numeric) == 1 else "o"
                ax.plot([p[0] for p in points], [p[1] if p[2] == "ok" else math.nan for p in points], style,
                        color=_color(k), ms=4, label=name)
                gone = [p for p in points if p[2] == "diverged"]
                ax.plot([p[0] for p in gone], [p[1] for p in gone], "x", color=_color(k), ms=7)
            ax.set_xlabel(axis or "")
            ax.set_ylabel(metric)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=7)
    fig.suptitle(f"Sweep {sweep.name} (x: diverged, metrics before divergence)")
    return fig


def _heat_maps(plt, sweep: Sweep, numeric: list[str], series: dict[str, list[RunResult]]):
    ax_x, ax_y = numeric
    fig, axes = plt.subplots(len(sweep.metrics), len(series), figsize=(4.8 * len(series), 3.4 * len(sweep.metrics)),
                             squeeze=False)
    for i, metric in enumerate(sweep.metrics):
        for j, (name, members) in enumerate(series.items()):
            xs = sorted({r.spec.sweep["values"][ax_x] for r in members})
            ys = sorted({r.spec.sweep["values"][ax_y] for r in members})
            grid = [[math.nan] * len(xs) for _ in ys]
            ax = axes[i, j]
            for r in members:
                col, row = xs.index(r.spec.sweep["values"][ax_x]), ys.index(r.spec.sweep["values"][ax_y])
                if r.status == "ok":
                    grid[row][col] = r.metric(metric)
                elif r.status == "diverged":
                    ax.text(col, row, "x", ha="center", va="center", color="k")
            known = [v for row in grid for v in row if not math.isnan(v)]
            wide = known and min(known) > 0 and max(known) > 100 * min(known)  # orders of magnitude: log colours
            image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", norm="log" if wide else None)
            fig.colorbar(image, ax=ax, label=metric)
            ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs])
            ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
            ax.set_xlabel(ax_x)
            ax.set_ylabel(ax_y)
            ax.set_title(name, fontsize=9)
    fig.suptitle(f"Sweep {sweep.name} (x: diverged)")
    return fig
