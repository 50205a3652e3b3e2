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
from quadftc.link import conventions as conv
from quadftc.tui.app import (OFF_START, QuadftcTui, fault_state, fault_summary, saturation_time, toggle_changes,
                             write_recent_csv)
from quadftc.tui.model import parse_assignments, parse_failure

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


# --- the app against a real vehicle ---------------------------------------------------------------------------

async def _until(pilot, predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        await pilot.pause(0.1)
    raise AssertionError(f"timed out waiting for {what}")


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
    vehicle = VehicleProcess("--mode", "realtime", "--armed", "--telemetry-rate", "250")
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
            await _until(pilot, lambda: app.snap and app.snap.connected and len(app.rows) >= 27, 10, "connection")
            await _until(pilot, lambda: len(app.snap.diag["td"]) > 20, 15, "controller diagnostics")
            first = app.snap.series["north"][-1]
            await pilot.pause(1.5)
            assert app.snap.series["north"][-1] != first  # the vehicle moves on its circle
            assert "nlesoppftc" in app.snap.controller and app.snap.sim_time > 1.0
            assert app.rows[0] == "CF1"

            await pilot.press("t")  # the first row, the thrust channel fault
            await _until(pilot, lambda: app.snap.changes.get("SIM_CF1_EN") and
                         app.snap.changes["SIM_CF1_EN"].status == "confirmed", 5, "confirmation")
            table = app.query_one("#faults")
            assert table.get_cell("CF1", "change") == "confirmed"
            assert _independent_read(vehicle.port, "SIM_CF1_EN") == 1.0

            await pilot.press("e")  # a refused change: EN must be 0 or 1
            await pilot.pause(0.2)
            app.screen.query_one("#prompt-input").value = "SIM_CF1_EN=5"
            await pilot.press("enter")
            await _until(pilot, lambda: app.snap.changes["SIM_CF1_EN"].status.startswith("refused"), 5, "refusal")
            await pilot.pause(0.2)
            assert table.get_cell("CF1", "change").startswith("refused")
            assert _independent_read(vehicle.port, "SIM_CF1_EN") == 1.0

            await pilot.press("i")  # inject a failure, confirmed by COMMAND_ACK
            await pilot.pause(0.2)
            app.screen.query_one("#prompt-input").value = "gyro wrong"
            await pilot.press("enter")
            key = f"cmd {420}"
            await _until(pilot, lambda: key in app.snap.changes and app.snap.changes[key].status == "confirmed", 5, "ACK")
            assert _independent_read(vehicle.port, "SIM_S_P_BIAS") == pytest.approx(0.1)

            await pilot.press("s")
            await pilot.pause(0.3)
            saved = sorted(p.suffix for p in tmp_path.iterdir())
            assert saved == [".csv", ".svg"]

    asyncio.run(scenario())


def test_main_screen_screenshot_at_a_fixed_size(tmp_path):
    """Nobody answers on the discard port: a deterministic screen."""

    async def scenario():
        app = QuadftcTui("udpout:127.0.0.1:9", save_dir=tmp_path)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.pause(0.5)
            svg = app.export_screenshot()
            return svg

    svg = asyncio.run(scenario())
    for text in ("waiting&#160;for&#160;a&#160;heartbeat", "position&#160;NED", "attitude&#160;(deg)",
                 "commands&#160;/&#160;limit", "toggle&#160;fault", "inject&#160;failure", "screenshot+CSV", "quit"):
        assert text in svg, text
    rows = {int(n) for n in re.findall(r'-line-(\d+)"', svg)}
    assert SIZE[1] - 2 <= len(rows) <= SIZE[1]  # about one clip path per terminal row: the size held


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
