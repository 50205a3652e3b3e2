"""``quadftc tui``: watch a flight and toggle faults live (textual).

The app is one more MAVLink peer of the vehicle (quadftc.tui.model.VehicleMonitor); the
controller never runs in it. Plots redraw at ``rate`` Hz (10 by default) from a snapshot of the
monitor; every fault change is shown pending until the vehicle confirms or refuses it.
"""

from __future__ import annotations

import bisect
import csv
import math
import time
from pathlib import Path

from rich.text import Text
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Grid, Horizontal, Vertical
from textual.css.query import NoMatches
from textual.screen import ModalScreen
from textual.widgets import DataTable, Footer, Header, Input, Label, RichLog, Static

from quadftc.common.mavlink import conventions as conv
from quadftc.tui.plot import COLORS, LinePlot
from quadftc.tui.model import (CHANNELS, DIAG_SERIES, SERIES, Snapshot, VehicleMonitor, group_of, group_title,
                               parse_assignments, parse_failure, reference_ned)


def literal(text: str) -> str:
    """``text`` for a markup string, shown as it is: every '[' escaped (rich's and textual's
    escape() leave '[INSTANCE]' alone, and textual's markup still takes it for a tag)."""
    return text.replace("[", r"\[")


WINDOW_S = 20.0  #: seconds of history on the plots
OFF_START = conv.BIG  #: START of a sensor/disturbance group switched off (it would begin in 1e6 s)
INJECT_SYNTAX = "UNIT TYPE [INSTANCE], e.g. 'motor off 1', 'gyro stuck', 'gps wrong', '101 1 2'"
SIDE_WIDTH = 74  #: cells of the fault panel and event log
#: the fault panel's columns and their widths; "values" takes what the others leave (fault_columns)
FAULT_COLUMNS = (("fault", 20), ("state", 8), ("values", 0), ("change", 10))
HELP = f"""\
[b]quadftc tui[/b]: one more MAVLink peer of the vehicle; the controller runs elsewhere.

  [b]up/down[/b]  select a fault in the fault panel (its rows come from the vehicle's
           parameters; the line below the panel shows the selected one in full)
  [b]t[/b]        toggle the selected fault on or off
  [b]e[/b]        edit the selected fault's parameters: NAME=VALUE ...
           (a waveform: NAME, NAME_A, NAME_W, NAME_P, NAME_R)
  [b]i[/b]        inject a failure (MAV_CMD_INJECT_FAILURE):
           {literal(INJECT_SYNTAX)}
  [b]c[/b]        next channel (x, y, z, phi, theta, psi) for the error and controller plots
  [b]p[/b]        next panel of the controller's diagnostics (it announces them)
  [b]s[/b]        save a screenshot (SVG) and the recent data (CSV) in the current folder
  [b]r[/b]        ask the vehicle for its parameters again
  [b]?[/b]        this help        [b]q[/b]  quit

A change shows 'pending' until the vehicle answers: 'confirmed', 'refused (...)' or
'lost'; refusals and their reasons go to the event log.
Position and attitude are in NED/FRD; errors, funnels and the controller's panels are
in the paper frame (z up), from its node's DEBUG_FLOAT_ARRAY diagnostics.

Press any key to close."""


class HelpScreen(ModalScreen):
    def compose(self) -> ComposeResult:
        yield Static(HELP, id="help")

    def on_key(self, event) -> None:
        self.app.pop_screen()


class PromptScreen(ModalScreen[str]):
    """One line of input; dismissed with its text (Enter) or None (Escape)."""

    BINDINGS = [Binding("escape", "cancel", "cancel")]

    def __init__(self, title: str, value: str = ""):
        super().__init__()
        self.title_text, self.value = title, value

    def compose(self) -> ComposeResult:
        with Vertical(id="prompt"):
            yield Label(self.title_text, markup=False)
            yield Input(value=self.value, id="prompt-input")

    def on_input_submitted(self, event: Input.Submitted) -> None:
        self.dismiss(event.value)

    def action_cancel(self) -> None:
        self.dismiss(None)


class QuadftcTui(App):
    """The live view of one vehicle."""

    TITLE = "quadftc"
    CSS = """
    #main { height: 1fr; }
    #plots { width: 1fr; grid-size: 2 3; grid-rows: 1fr 1fr 1fr; grid-gutter: 1 2; padding-right: 1; }
    #plot-cmd { column-span: 2; }
    #side { width: %d; }
    #faults { height: auto; max-height: 70%%; width: 1fr; }
    #fault-detail { height: auto; max-height: 4; width: 1fr; background: $boost; }
    #events { height: 1fr; width: 1fr; border-top: solid $accent; }
    #status { height: 1; background: $boost; }
    #help, #prompt { width: 92; height: auto; padding: 1 2; border: thick $accent; background: $surface; }
    HelpScreen, PromptScreen { align: center middle; }
    """ % SIDE_WIDTH
    BINDINGS = [
        Binding("t", "toggle", "toggle fault"),
        Binding("e", "edit", "edit fault"),
        Binding("i", "inject", "inject failure"),
        Binding("c", "channel", "channel"),
        Binding("p", "panel", "panel"),
        Binding("s", "save", "screenshot+CSV"),
        Binding("r", "refresh", "reload params"),
        Binding("question_mark", "help", "help", key_display="?"),
        Binding("q", "quit", "quit"),
    ]

    def __init__(self, address: str, rate: float = 10.0, save_dir: str | Path = ".", key: bytes | None = None):
        super().__init__()
        self.monitor = VehicleMonitor(address, key)
        self.rate = rate
        self.save_dir = Path(save_dir)
        self.channel = 0
        self.panel = 0  #: which panel of the controller's layout the controller plot shows
        self.snap: Snapshot | None = None
        self.rows: list[str] = []
        self.cells: dict[str, tuple] = {}  #: last texts shown per fault row
        self.detail = ""  #: the text under the fault panel
        self.drawn_at = None  #: (telemetry, diagnostics) lengths and channel of the last plot redraw

    def compose(self) -> ComposeResult:
        yield Header()
        with Horizontal(id="main"):
            with Grid(id="plots"):
                for name in ("pos", "att", "err", "obs", "cmd"):
                    yield LinePlot(id=f"plot-{name}")
            with Vertical(id="side"):
                yield DataTable(id="faults", cursor_type="row", zebra_stripes=True)
                yield Static("", id="fault-detail", markup=False)
                yield RichLog(id="events", wrap=True, markup=False, max_lines=400)
        yield Static("", id="status")
        yield Footer()

    def on_mount(self) -> None:
        table = self.query_one("#faults", DataTable)
        for column, width in fault_columns(SIDE_WIDTH - table.styles.scrollbar_size_vertical, table.cell_padding):
            table.add_column(column, key=column, width=width)
        self.monitor.start()
        self.set_interval(1.0 / self.rate, self.redraw)
        self.redraw()

    def on_unmount(self) -> None:
        self.monitor.stop()

    # -- drawing ----------------------------------------------------------------------------------

    def redraw(self) -> None:
        try:
            self._redraw()
        except NoMatches:  # the timer fired while the app shuts down
            pass

    def _redraw(self) -> None:
        snap = self.snap = self.monitor.snapshot()
        log = self.query_one("#events", RichLog)
        for line in snap.events:
            log.write(line)
        self.query_one("#status", Static).update(self.status_line(snap))
        self.update_faults(snap)
        self.update_detail()
        self.draw_plots(snap)

    @staticmethod
    def status_line(s: Snapshot) -> str:
        address = literal(s.address)
        if not s.ever_connected:
            return f" waiting for a heartbeat from {address} ..."
        link = f"[green]connected[/] to {address}" if s.connected else f"[red]DISCONNECTED[/] from {address}"
        armed = "[b]ARMED[/]" if s.armed else "disarmed"
        return (f" {link} | {s.mode} | {armed} | {literal(s.status)} | t = {s.sim_time:.2f} s | {s.rate:.0f} msg/s | "
                f"lost {s.lost} | controller: {literal(s.controller)}")

    def update_faults(self, s: Snapshot) -> None:
        groups: dict[str, list[str]] = {}
        for name in s.params:
            if name.startswith("SIM_"):
                groups.setdefault(group_of(name), []).append(name)
        table = self.query_one("#faults", DataTable)
        order = sorted(groups, key=_group_order)
        if order != self.rows:
            table.clear()
            for group in order:
                table.add_row(_cell(group_title(group)), "", "", "", key=group)
            self.rows = order
            self.cells = {}
        for group in order:
            names = groups[group]
            pending = [s.changes[n].status for n in names if n in s.changes]
            cells = (fault_state(group, s.params, s.sim_time), fault_summary(names, s.params), _worst(pending))
            if self.cells.get(group) != cells:  # touch the table only where something changed
                for column, text in zip(("state", "values", "change"), cells):
                    table.update_cell(group, column, _cell(text))
                self.cells[group] = cells

    def update_detail(self) -> None:
        """The selected fault in full under the panel (its columns cut long values short)."""
        group = self._selected()
        text = ""
        if group is not None and group in self.cells:
            state, values, change = self.cells[group]
            text = f"{group_title(group)}: {state}; {values or 'defaults'}"
            text += f"; last change: {change}" if change else ""
        if text != self.detail:
            self.query_one("#fault-detail", Static).update(text)
            self.detail = text

    def draw_plots(self, s: Snapshot) -> None:
        t, d = s.series, s.diag
        stamp = (t["t"][-1] if t["t"] else None, d["td"][-1] if d["td"] else None, self.channel, self.panel)
        if stamp == self.drawn_at:
            return  # nothing new to show
        self.drawn_at = stamp
        lo = max((t["t"][-1] if t["t"] else 0.0) - WINDOW_S, t["t"][0] if t["t"] else 0.0)
        ch = CHANNELS[self.channel]
        ref = reference_ned(t, d)
        self._plot("pos", "position NED (m), reference dimmed", t["t"], lo,
                   [(t["north"], "N"), (t["east"], "E"), (t["down"], "D")],
                   ref["t"], [(ref["north"], "N ref"), (ref["east"], "E ref"), (ref["down"], "D ref")])
        deg = 180.0 / math.pi
        sign = (1.0, -1.0, -1.0)  # paper frame -> FRD for the desired angles
        self._plot("att", "attitude (deg), desired dimmed", t["t"], lo,
                   [([v * deg for v in t[k]], k) for k in ("roll", "pitch", "yaw")],
                   d["td"], [([sg * v * deg for v in d[k]], k) for sg, k in zip(sign, ("phi_d", "theta_d", "psi_d"))])
        rho = d[f"rho_{ch}"]
        self._plot("err", f"e_{ch} in its funnel +-rho (paper frame)", d["td"], lo,
                   [(d[f"e_{ch}"], f"e_{ch}"), (rho, "+rho"), ([-v for v in rho], "-rho")])
        title, lines = controller_panel(s.layout, self.panel, self.channel, d)
        self._plot("obs", title, d["td"], lo, lines)
        limits = [s.params.get(n, 0.0) for n in ("QF_THR_MAX", "QF_TRQ_ROLL", "QF_TRQ_PITCH", "QF_TRQ_YAW")]
        norm = [[u / lim for u in d[f"U{j + 1}"]] if lim > 0 else [] for j, lim in enumerate(limits)]
        sat = [saturation_time(d["td"], series) for series in norm]
        title = "commands / limit: " + ", ".join(f"U{j + 1} sat {v:.1f} s" for j, v in enumerate(sat))
        self._plot("cmd", title, d["td"], lo, [(series, f"U{j + 1}") for j, series in enumerate(norm)])

    def _plot(self, name: str, title: str, times, lo: float, lines, ref_times=(), refs=()) -> None:
        """Show the last WINDOW_S of ``lines`` (and dimmed ``refs`` on their own times)."""
        widget = self.query_one(f"#plot-{name}", LinePlot)
        points = max(2 * widget.size.width, 40)  # about what the braille canvas can show
        series = []
        for stamps, group, dim in ((times, lines, ""), (ref_times, refs, "dim ")):
            first = bisect.bisect_left(stamps, lo)
            step = max(1, (len(stamps) - first) // points)
            for k, (values, label) in enumerate(group):
                if len(values) == len(stamps) and first < len(stamps):
                    series.append((stamps[first::step], values[first::step], label, dim + COLORS[k % len(COLORS)]))
        end = times[-1] if times else lo + WINDOW_S
        widget.show(title, series, (lo, end))

    # -- actions ----------------------------------------------------------------------------------

    def _selected(self) -> str | None:
        table = self.query_one("#faults", DataTable)
        if not self.rows or table.cursor_row is None or table.cursor_row >= len(self.rows):
            return None
        return self.rows[table.cursor_row]

    def action_toggle(self) -> None:
        group, snap = self._selected(), self.snap
        if group is None or snap is None:
            self.notify("no fault selected (the vehicle's parameters have not arrived yet?)", severity="warning")
            return
        changes = toggle_changes(group, snap.params, snap.sim_time)
        if not changes:
            self.notify(f"{group_title(group)}: set a value first (e)", severity="warning", markup=False)
            return
        self.monitor.set_params(changes)

    def action_edit(self) -> None:
        group, snap = self._selected(), self.snap
        if group is None or snap is None:
            return
        names = [n for n in snap.params if group_of(n) == group]
        text = " ".join(f"{n}={snap.params[n]:g}" for n in names)

        def done(value: str | None) -> None:
            if value is None:
                return
            try:
                wanted = parse_assignments(value)
            except ValueError as exc:
                self._refuse_input(f"{group_title(group)}: '{value}' not sent", exc)
                return
            changed = {n: v for n, v in wanted.items() if snap.params.get(n) != v}
            if changed:
                self.monitor.set_params(changed)

        self.push_screen(PromptScreen(f"{group_title(group)}: NAME=VALUE ... (Enter sends, Escape cancels)", text),
                         done)

    def action_inject(self) -> None:
        def done(value: str | None) -> None:
            if value is None:
                return
            try:
                unit, kind, instance = parse_failure(value)
            except ValueError as exc:
                self._refuse_input(f"inject '{value}' not sent", exc)
                return
            self.monitor.inject(unit, kind, instance, " ".join(value.split()))

        self.push_screen(PromptScreen(f"inject failure: {INJECT_SYNTAX}"), done)

    def _refuse_input(self, what: str, reason: Exception) -> None:
        """Input that could not become a request: a toast and a line in the event log, with the reason."""
        self.monitor.note(f"{what}: {reason}")
        self.notify(f"{what}: {reason}", severity="error", markup=False)

    def action_channel(self) -> None:
        self.channel = (self.channel + 1) % len(CHANNELS)
        self.redraw()

    def action_panel(self) -> None:
        panels = self.snap.layout.panels if self.snap is not None else ()
        self.panel = (self.panel + 1) % max(len(panels), 1)
        self.redraw()

    def action_refresh(self) -> None:
        self.monitor.refresh()

    def action_help(self) -> None:
        self.push_screen(HelpScreen())

    def action_save(self) -> None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        svg = self.save_screenshot(f"quadftc-{stamp}.svg", str(self.save_dir))
        data = self.save_dir / f"quadftc-{stamp}.csv"
        write_recent_csv(self.monitor.snapshot(), data)
        self.notify(f"saved {svg} and {data}", markup=False)


# --- pure helpers (tested without a terminal) -------------------------------------------------------

_KNOWN_ORDER = {group: k for k, group in enumerate(conv.GROUPS)}


def _group_order(group: str) -> tuple:
    """The vehicle's own parameter order for known groups, other vehicles' parameters after them."""
    return (0, _KNOWN_ORDER[group], "") if group in _KNOWN_ORDER else (1, 0, group)


def fault_columns(width: int, padding: int = 1) -> list[tuple[str, int]]:
    """FAULT_COLUMNS for a table ``width`` cells wide: "values" gets what the other columns and
    the cells' padding (``padding`` each side) leave."""
    fixed = sum(w for _, w in FAULT_COLUMNS) + 2 * padding * len(FAULT_COLUMNS)
    return [(name, w or max(width - fixed, 8)) for name, w in FAULT_COLUMNS]


def _cell(text: str) -> Text:
    """A table cell shown as it is (never read as markup), cut with an ellipsis."""
    return Text(text, no_wrap=True, overflow="ellipsis")


def _worst(statuses: list[str]) -> str:
    for word in ("refused", "lost", "pending"):
        for status in statuses:
            if status.startswith(word):
                return status
    return "confirmed" if statuses else ""


def fault_state(group: str, params: dict, now: float) -> str:
    """'ON', 'from T s', 'ended', or 'off' for a fault group of the vehicle's parameters."""
    if group not in conv.GROUPS:
        return f"{params.get(group, 0.0):g}"
    values = {name: params.get(name, conv.PARAM_BY_NAME[name].default) for name in conv.GROUPS[group]}
    if group not in conv.GROUPS:
        return f"{params.get(group, 0.0):g}"
    if not conv.group_fault_specs(group, values):
        return "off"
    names = conv.GROUPS[group]
    start = next((values[n] for n in names if n.endswith("_START")), 0.0)
    stop = next((values[n] for n in names if n.endswith("_STOP")), 0.0)
    if start >= OFF_START:
        return "off"
    if now < start:
        return f"from {start:g} s"
    if stop > start and now >= stop:
        return "ended"
    return "ON"


def fault_summary(names: list[str], params: dict) -> str:
    """The parameters of a group that differ from their defaults, shortened."""
    parts = []
    for name in names:
        spec = conv.PARAM_BY_NAME.get(name)
        value = params[name]
        if spec is None or value != spec.default:
            short = name[len(f"SIM_{spec.group}"):].lstrip("_") or "offset" if spec else name
            parts.append(f"{short}={value:g}")
    return " ".join(parts)


def toggle_changes(group: str, params: dict, now: float) -> dict[str, float]:
    """The parameter changes that switch a fault group on or off ({} if there is nothing to switch)."""
    get = params.get
    if group.startswith("CF"):
        name = f"SIM_{group}_EN"
        return {name: 0.0 if get(name, 0.0) else 1.0}
    if group.startswith("MOT"):
        name = f"SIM_{group}_TYPE"
        return {name: 0.0 if get(name, 0.0) else 3.0}
    if group == "ENGINE":
        if get("SIM_ENGINE_MUL", 1.0) < 1.0:
            return {"SIM_ENGINE_MUL": 1.0}
        return {"SIM_ENGINE_MUL": 0.5, "SIM_ENGINE_FAIL": get("SIM_ENGINE_FAIL", 0.0) or 1.0}
    if group in conv.GROUPS:  # sensors and disturbances: switch their window
        prefix = f"SIM_{group}"
        state = fault_state(group, params, now)
        if state == "ON" or state.startswith("from"):
            return {prefix + "_START": OFF_START}
        values = conv.default_values()
        values.update({k: v for k, v in params.items() if k in values})
        values.update({prefix + "_START": now, prefix + "_STOP": 0.0})
        if not conv.group_fault_specs(group, values):
            return {}  # nothing set in this group: nothing to switch on
        return {prefix + "_START": now, prefix + "_STOP": 0.0}
    return {group: 0.0 if get(group, 0.0) else 1.0}  # a parameter of another vehicle: 0 <-> 1


def controller_panel(layout, panel: int, channel: int, diag: dict) -> tuple[str, list]:
    """Title and lines of the controller plot: panel ``panel`` of the controller's announced
    ``layout``, on axis ``channel`` if its fields are per axis, with the injected disturbance if
    the panel estimates it."""
    if not layout.panels:
        return "controller diagnostics: none announced (yet)", []
    p = layout.panels[panel % len(layout.panels)]
    unit = f" ({p.unit})" if p.unit else ""
    if not p.per_axis:
        return f"{p.title}{unit}", [(diag[name], name) for name in p.fields]
    ch = CHANNELS[channel]
    lines = [(diag[p.fields[channel]], p.fields[channel])]
    if p.truth == "disturbance":
        lines.append((diag[f"d_{ch}"], f"d_{ch} injected"))
    return f"{p.title} {ch}{unit}", lines


def saturation_time(times: list, normalised: list, level: float = 0.999) -> float:
    """Seconds with |U / limit| at or beyond ``level`` in the diagnostics' history."""
    total = 0.0
    for k in range(1, min(len(times), len(normalised))):
        if abs(normalised[k]) >= level:
            total += times[k] - times[k - 1]
    return total


def write_recent_csv(s: Snapshot, path: Path) -> None:
    """The telemetry and diagnostics history as CSV (two blocks with their own time columns)."""
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(SERIES)
        writer.writerows(zip(*(s.series[k] for k in SERIES)))
        writer.writerow([])
        columns = (*DIAG_SERIES, *s.layout.fields)
        writer.writerow(columns)
        writer.writerows(zip(*(s.diag[k] for k in columns)))
