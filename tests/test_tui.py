"""The TUI: pure helpers, and pilot-driven runs against a real sim-vehicle on a free port."""

from __future__ import annotations

import asyncio
import os
import re
import socket
import subprocess
import sys
import time

import pytest

from mavlink_helpers import VehicleProcess
from quadftc.common.mavlink import conventions as conv
from quadftc.common.mavlink.codec import mavlink
from textual.widgets import Label

from quadftc.tui.app import (OFF_START, QuadftcTui, fault_state, fault_summary, saturation_time, toggle_changes,
                             write_recent_csv)
from quadftc.tui.model import VehicleMonitor, group_of, group_title, parse_assignments, parse_failure
from quadftc.tui.plot import LABEL_WIDTH, LinePlot

SIZE = (160, 48)


# --- helpers -------------------------------------------------------------------------------------------------

def test_parse_failure_names_and_numbers():
    assert parse_failure("motor off 2") == (101, 1, 2)
    assert parse_failure("gyro stuck") == (0, 2, 0)
    assert parse_failure("101 4 1") == (101, 4, 1)
    for bad, needle in (("motor", "expected"), ("engine off", "unknown unit"), ("motor melt", "unknown failure"),
                        ("motor off x", "instance")):
        with pytest.raises(ValueError, match=needle):
            parse_failure(bad)


def test_parse_assignments():
    assert parse_assignments("sim_cf1_tau=0.5, SIM_CF1_EN=1") == {"SIM_CF1_TAU": 0.5, "SIM_CF1_EN": 1.0}
    for bad in ("SIM_CF1_TAU", "SIM_CF1_TAU=abc", "SIM_CF1_TAU=nan", ""):
        with pytest.raises(ValueError):
            parse_assignments(bad)


def test_the_vehicle_status_names_a_crash_and_a_divergence():
    monitor = VehicleMonitor("udpout:127.0.0.1:9")  # not started: its heartbeat handler alone
    try:
        for state, shown in ((mavlink.MAV_STATE_ACTIVE, "active"), (mavlink.MAV_STATE_CRITICAL, "FAILSAFE"),
                             (mavlink.MAV_STATE_FLIGHT_TERMINATION, "CRASHED"), (mavlink.MAV_STATE_EMERGENCY, "DIVERGED")):
            monitor._on_heartbeat(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR,
                                                                    mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, state, 3))
            assert monitor.status == shown
    finally:
        monitor.link.close()


def _params(**changes):
    values = conv.default_values()
    values.update(changes)
    return values


def test_toggle_changes_per_kind_of_fault():
    assert toggle_changes("CF1", _params(), 3.0) == {"SIM_CF1_EN": 1.0}
    assert toggle_changes("CF1", _params(SIM_CF1_EN=1.0), 3.0) == {"SIM_CF1_EN": 0.0}
    assert toggle_changes("MOT2", _params(), 3.0) == {"SIM_MOT2_TYPE": 3.0}
    assert toggle_changes("MOT2", _params(SIM_MOT2_TYPE=2.0), 3.0) == {"SIM_MOT2_TYPE": 0.0}
    assert toggle_changes("ENGINE", _params(), 0.0) == {"SIM_ENGINE_MUL": 0.5, "SIM_ENGINE_FAIL": 1.0}
    assert toggle_changes("S_ROLL", _params(), 3.0) == {}  # nothing set: nothing to switch on
    on = _params(SIM_S_ROLL_BIAS=0.1)
    assert fault_state("S_ROLL", on, 3.0) == "ON"
    assert toggle_changes("S_ROLL", on, 3.0) == {"SIM_S_ROLL_START": OFF_START}
    off = _params(SIM_S_ROLL_BIAS=0.1, SIM_S_ROLL_START=OFF_START)
    assert fault_state("S_ROLL", off, 3.0) == "off"
    assert toggle_changes("S_ROLL", off, 3.0) == {"SIM_S_ROLL_START": 3.0, "SIM_S_ROLL_STOP": 0.0}
    later = _params(SIM_D_Z=-5.0, SIM_D_Z_START=8.0)
    assert fault_state("D_Z", later, 3.0) == "from 8 s" and fault_state("D_Z", later, 9.0) == "ON"
    assert fault_summary(list(conv.GROUPS["D_Z"]), later) == "offset=-5 START=8"


def test_saturation_time():
    assert saturation_time([0.0, 0.1, 0.2, 0.3], [0.2, 1.0, -1.0, 0.5]) == pytest.approx(0.2)


def _raster_text(title: str, xs, ys, x_range, width: int, height: int) -> list[str]:
    plot = LinePlot()
    plot.show(title, [(xs, ys, "y", None)], x_range)
    return ["".join(segment.text for segment in line) for line in plot.rasterise(width, height)]


@pytest.mark.parametrize("low, high", [(-1.1, 1.1 + 7.26e-6), (-7210.0, 2360.0), (-0.0093, 0.00458), (2e-7, 9e-7),
                                       (-3.2e6, 9.9e6)])
def test_y_labels_fit_their_column_and_read_as_the_axis_values(low, high):
    """Top, middle and bottom labels: at most LABEL_WIDTH - 1 characters, each the value of its row
    to within 1 % of the span (a label cut short, '-7.21e+0', would read as -7.21)."""
    lines = _raster_text("t", [0.0, 1.0], [low, high], (0.0, 1.0), 40, 12)
    rows = lines[1:-2]
    labels = {r: line[:LABEL_WIDTH - 1].strip() for r, line in enumerate(rows) if line[:LABEL_WIDTH - 1].strip()}
    assert all(line[LABEL_WIDTH - 1] == "|" for line in rows)
    pad = 0.05 * (high - low)
    top, bottom = high + pad, low - pad
    expected = {0: top, len(rows) // 2: 0.5 * (top + bottom), len(rows) - 1: bottom}
    assert set(labels) == set(expected)
    for r, text in labels.items():
        assert len(text) <= LABEL_WIDTH - 1
        assert float(text) == pytest.approx(expected[r], abs=0.01 * (top - bottom)), (r, text)


def test_x_axis_title_and_legend_are_never_cut_mid_word():
    title = "e_x in its funnel +-rho (paper frame)"
    wide = _raster_text(title, [1234.5, 1254.5], [0.0, 1.0], (1234.5, 1254.5), 60, 8)
    assert wide[0] == title and wide[-2].split() == ["1234.5", "1254.5", "s"]
    narrow = _raster_text(title, [1234.5, 1254.5], [0.0, 1.0], (1234.5, 1254.5), 20, 8)
    assert narrow[0] == title[:19] + "…"
    assert narrow[-2].split() == ["1254.5", "s"] and len(narrow[-2]) <= 20  # the end time whole, the start left out
    plot = LinePlot()
    names = ["roll", "pitch", "yaw", "phi_d", "theta_d", "psi_d"]
    plot.show("attitude", [([0.0, 1.0], [0.0, 1.0], name, None) for name in names], (0.0, 1.0))
    legend = "".join(segment.text for segment in plot.rasterise(40, 8)[-1])
    assert legend.split() == names and len(legend) <= 40  # moved left rather than cut


# --- the app against a real vehicle ---------------------------------------------------------------------------

async def _until(pilot, predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        await pilot.pause(0.1)
    raise AssertionError(f"timed out waiting for {what}")


async def _prompt(pilot, app, key: str, text: str) -> None:
    """Open the prompt with ``key`` (i: inject, e: edit), type ``text`` into it once it is there, enter."""
    await pilot.press(key)
    await _until(pilot, lambda: app.screen.query("#prompt-input"), 30, "the prompt")
    app.screen.query_one("#prompt-input").value = text
    await pilot.press("enter")


def _independent_read(port: int, name: str) -> float:
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=251)
    try:
        conn.mav.heartbeat_send(6, 8, 0, 0, 0)
        assert conn.wait_heartbeat(timeout=5)
        conn.mav.param_request_read_send(1, 1, name.encode(), -1)
        msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=5, condition=f"PARAM_VALUE.param_id == '{name}'")
        assert msg is not None
        return msg.param_value
    finally:
        conn.close()


@pytest.fixture
def flying_vehicle():
    # paced lockstep, not real time: a busy machine slows this flight down instead of making it diverge
    vehicle = VehicleProcess("--mode", "lockstep", "--speed", "1", "--armed", "--telemetry-rate", "250")
    flight = subprocess.Popen([sys.executable, "-m", "quadftc", "fly", "--connect", vehicle.address,
                               "--trajectory", "circle", "--duration", "300", "--quiet"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    yield vehicle
    flight.kill()
    flight.wait(timeout=10)
    vehicle.stop()


@pytest.mark.slow
def test_tui_shows_live_telemetry_and_toggles_faults(flying_vehicle, tmp_path):
    vehicle = flying_vehicle

    async def scenario():
        app = QuadftcTui(vehicle.address, save_dir=tmp_path)
        async with app.run_test(size=SIZE) as pilot:
            await _until(pilot, lambda: app.snap and app.snap.connected and len(app.rows) >= 27, 60, "connection")
            await _until(pilot, lambda: len(app.snap.diag["td"]) > 20, 60, "controller diagnostics")
            first = app.snap.series["north"][-1]
            await _until(pilot, lambda: app.snap.series["north"][-1] != first and app.snap.sim_time > 1.0, 60,
                         "the vehicle moving on its circle")
            assert "nlesoppftc" in app.snap.controller
            assert app.rows[0] == "CF1"

            await pilot.press("t")  # the first row, the thrust channel fault
            await _until(pilot, lambda: app.snap.changes.get("SIM_CF1_EN") and
                         app.snap.changes["SIM_CF1_EN"].status == "confirmed", 30, "confirmation")
            table = app.query_one("#faults")
            await _until(pilot, lambda: str(table.get_cell("CF1", "change")) == "confirmed", 30, "confirmed in the table")
            assert _independent_read(vehicle.port, "SIM_CF1_EN") == 1.0

            await _prompt(pilot, app, "e", "SIM_CF1_EN=5")  # a refused change: EN must be 0 or 1
            await _until(pilot, lambda: app.snap.changes["SIM_CF1_EN"].status.startswith("refused"), 30, "refusal")
            await _until(pilot, lambda: str(table.get_cell("CF1", "change")).startswith("refused"), 30,
                         "refused in the table")
            assert _independent_read(vehicle.port, "SIM_CF1_EN") == 1.0

            await _prompt(pilot, app, "i", "gyro wrong")  # inject a failure, confirmed by COMMAND_ACK
            key = f"cmd {420}"
            await _until(pilot, lambda: key in app.snap.changes and app.snap.changes[key].status == "confirmed", 30, "ACK")
            assert _independent_read(vehicle.port, "SIM_S_P_BIAS") == pytest.approx(0.1)

            await pilot.press("s")
            await _until(pilot, lambda: len(list(tmp_path.iterdir())) >= 2, 30, "the saved files")
            saved = sorted(p.suffix for p in tmp_path.iterdir())
            assert saved == [".csv", ".svg"]

    asyncio.run(scenario())


def test_main_screen_screenshot_at_a_fixed_size(tmp_path):
    """Nobody answers on the discard port: a deterministic screen."""

    async def scenario():
        app = QuadftcTui("udpout:127.0.0.1:9", save_dir=tmp_path)
        async with app.run_test(size=SIZE) as pilot:
            # wait for the whole screen (header, plots, footer) to be drawn, however busy the machine
            await _until(pilot, lambda: all(text in app.export_screenshot() for text in texts), 60, "the screen drawn")
            return app.export_screenshot()

    texts = ("waiting&#160;for&#160;a&#160;heartbeat", "position&#160;NED", "attitude&#160;(deg)",
             "commands&#160;/&#160;limit", "toggle&#160;fault", "inject&#160;failure", "screenshot+CSV", "quit")
    svg = asyncio.run(scenario())
    rows = {int(n) for n in re.findall(r'-line-(\d+)"', svg)}
    assert SIZE[1] - 2 <= len(rows) <= SIZE[1]  # about one clip path per terminal row: the size held


def _log_text(app) -> str:
    return "\n".join(strip.text for strip in app.query_one("#events").lines)


def test_brackets_show_as_typed_and_a_bad_inject_says_why_in_the_event_log(tmp_path):
    """'[INSTANCE]' in the help and the inject prompt is text, not markup; input that cannot be sent
    goes to the event log with its reason (not only to a toast)."""

    async def scenario():
        app = QuadftcTui("udpout:127.0.0.1:9", save_dir=tmp_path)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("question_mark")
            await pilot.pause(0.2)
            shown = [str(app.screen.query_one("#help").render())]
            await pilot.press("x")  # any key closes the help
            await pilot.press("i")
            await pilot.pause(0.2)
            shown.append(str(app.screen.query_one(Label).render()))
            await pilot.press("escape")
            await _prompt(pilot, app, "i", "motor melt")
            await pilot.pause(0.3)
            return shown, _log_text(app)

    (help_text, prompt), log = asyncio.run(scenario())
    assert "UNIT TYPE [INSTANCE]" in help_text and "UNIT TYPE [INSTANCE]" in prompt
    assert "inject 'motor melt' not sent: unknown failure type 'melt'" in log


def test_panels_keep_apart_and_a_long_fault_reads_whole(tmp_path):
    """Neighbouring plots have a gap (their titles do not run together), the fault column fits its
    titles, the values column is wide, and the line under the panel shows the selected fault whole."""
    long = {"SIM_CF1_EN": 1.0, "SIM_CF1_TAU": 0.5, "SIM_CF1_TAU_A": 0.2, "SIM_CF1_TAU_W": 3.0, "SIM_CF1_BIAS": -0.25,
            "SIM_CF1_START": 8.0, "SIM_CF1_STOP": 12.5}

    async def scenario():
        app = QuadftcTui("udpout:127.0.0.1:9", save_dir=tmp_path)
        async with app.run_test(size=SIZE) as pilot:
            with app.monitor.lock:  # as if the vehicle had sent its parameters
                app.monitor.params.update(conv.default_values(), **long)
            await _until(pilot, lambda: app.rows, 5, "fault rows")
            await pilot.pause(0.3)
            regions = {n: app.query_one(f"#plot-{n}").region for n in ("pos", "att", "err", "obs", "cmd")}
            table = app.query_one("#faults")
            widths = {column.key.value: column.width for column in table.columns.values()}
            titles = [group_title(g) for g in app.rows]
            return regions, widths, titles, str(app.query_one("#fault-detail").render())

    regions, widths, titles, detail = asyncio.run(scenario())
    assert regions["att"].x > regions["pos"].right and regions["obs"].x > regions["err"].right
    assert regions["err"].y > regions["pos"].bottom and regions["cmd"].y > regions["err"].bottom
    assert widths["fault"] >= max(map(len, titles)) and widths["values"] >= 24
    summary = fault_summary(list(conv.GROUPS["CF1"]), {**conv.default_values(), **long})
    assert len(summary) > widths["values"] and detail == f"channel fault thrust: from 8 s; {summary}"


def test_a_lockstep_vehicle_s_fault_panel_fills_without_r_and_refusals_say_why():
    """A lockstep vehicle, no controller, and a receive buffer of some 20 datagrams (the kernel
    doubles the 8 KiB asked): the parameter list cannot arrive in one burst, as when a busy
    machine's buffer is full; the TUI asks for what is missing until every fault row is there.
    Then injections the vehicle refuses are in the event log with the MAV_RESULT and its meaning."""
    vehicle = VehicleProcess("--mode", "lockstep")
    groups = {group_of(spec.name) for spec in conv.PARAMS if spec.name.startswith("SIM_")}

    async def scenario():
        app = QuadftcTui(vehicle.address)
        app.monitor.link.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8192)
        async with app.run_test(size=SIZE) as pilot:
            await _until(pilot, lambda: app.snap and app.snap.connected, 10, "connection")
            await _until(pilot, lambda: len(app.snap.params) == len(conv.PARAMS), 30, "the whole parameter list")
            await pilot.pause(0.3)
            assert set(app.rows) == groups
            await _prompt(pilot, app, "i", "motor off 9")
            await _until(pilot, lambda: "DENIED" in _log_text(app), 10, "DENIED")
            await _prompt(pilot, app, "i", "battery off")
            await _until(pilot, lambda: "UNSUPPORTED" in _log_text(app), 10, "UNSUPPORTED")
            return list(app.monitor.events)

    try:
        log = asyncio.run(scenario())
    finally:
        vehicle.stop()
    assert any(line.endswith("INJECT_FAILURE motor off 9 (101 1 9): refused, MAV_RESULT_DENIED: the vehicle has no "
                             "such instance, or a value is invalid") for line in log)
    assert any(line.endswith("INJECT_FAILURE battery off (100 1 0): refused, MAV_RESULT_UNSUPPORTED: the vehicle does "
                             "not simulate this unit or failure type") for line in log)


@pytest.mark.slow
def test_tui_survives_the_vehicle_going_away_and_coming_back():
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    listen = ("--listen", f"udpin:127.0.0.1:{port}", "--mode", "realtime")

    async def scenario():
        vehicle = VehicleProcess(*listen)
        app = QuadftcTui(f"udpout:127.0.0.1:{port}")
        try:
            async with app.run_test(size=SIZE) as pilot:
                await _until(pilot, lambda: app.snap and app.snap.connected, 10, "connection")
                vehicle.stop()
                await _until(pilot, lambda: not app.snap.connected, 8, "disconnection")
                assert "DISCONNECTED" in str(app.query_one("#status").render())
                vehicle = VehicleProcess(*listen)
                await _until(pilot, lambda: app.snap.connected, 10, "reconnection")
                await _until(pilot, lambda: len(app.snap.params) == len(conv.PARAMS), 10, "parameters again")
                assert any("reconnected" in line for line in app.monitor.events)
        finally:
            vehicle.stop()

    asyncio.run(scenario())


def test_recent_data_csv(tmp_path):
    from quadftc.tui.model import VehicleMonitor
    monitor = VehicleMonitor("udpout:127.0.0.1:9")
    try:
        for k in range(3):
            for key, series in monitor.series.items():
                series.append(float(k))
        path = tmp_path / "recent.csv"
        write_recent_csv(monitor.snapshot(), path)
        lines = path.read_text().splitlines()
        assert lines[0] == "t,north,east,down,roll,pitch,yaw" and lines[3].startswith("2.0,")
    finally:
        monitor.link.close()


def test_a_vehicle_that_restarts_is_no_lost_packets():
    """A vehicle that reboots starts its sequence numbers again: the jump is not counted as lost
    datagrams (it used to add up to 255), real gaps are, and the event log says it restarted."""
    from quadftc.common.mavlink.codec import DatagramParser, Encoder

    monitor = VehicleMonitor("udpout:127.0.0.1:9")  # no vehicle: the messages are handed to it
    enc, parser = Encoder(1, 1), DatagramParser()

    def feed(ms: int) -> None:
        for msg in (mavlink.MAVLink_local_position_ned_message(ms, 0, 0, 0, 0, 0, 0),
                    mavlink.MAVLink_attitude_message(ms, 0, 0, 0, 0, 0, 0)):
            for parsed in parser.parse(enc.pack(msg)):
                monitor._handle(parsed)

    try:
        for ms in range(0, 3000, 10):  # 300 samples, 600 frames: seq 0..87 after wrapping twice
            feed(ms)
        enc.mav.seq = (enc.mav.seq + 3) % 256  # three datagrams lost on the way
        feed(3000)
        assert monitor.lost == 3
        enc.mav.seq = 0  # rebooted: a new boot's first frames
        feed(20)
        feed(30)
        assert monitor.lost == 3 and monitor.sim_time == pytest.approx(0.03)
        assert any("restarted" in line for line in monitor.events)
    finally:
        monitor.link.close()
