"""A controller from a package outside quadftc: found by the registry (entry point and
``module:Class``), flown in process, over MAVLink (sim-vehicle + quadftc fly processes), by
``quadftc demo``, ``reproduce`` and a campaign, and shown by the TUI (its monitor and its
controller plot) with the layout it announces."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mavlink_helpers import VehicleProcess, run_fly
from quadftc.common.airframe import load_airframe
from quadftc.control import registry
from quadftc.control.contract import Controller
from quadftc.flight import fly
from quadftc.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
TEMPLATE = ROOT / "quadftc" / "control" / "template.py"
PACKAGE = "qftc_userpkg"
ENTRY = "userpd"


@pytest.fixture
def user_package(tmp_path, monkeypatch):
    """A throw-away distribution in ``tmp_path``: package qftc_userpkg with the template's
    controller (a copy, so the template needs nothing of quadftc but the contract), a broken
    entry point and a non-controller, installed as far as importlib.metadata can tell (a
    dist-info with entry points), on sys.path and on the PYTHONPATH of child processes."""
    package = tmp_path / PACKAGE
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "ctl.py").write_text(TEMPLATE.read_text())
    (package / "broken.py").write_text("raise ImportError('this plug-in is broken')\n")
    (package / "other.py").write_text("class NotAController:\n    def __init__(self, *args, **kwargs):\n        pass\n")
    info = tmp_path / f"{PACKAGE}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {PACKAGE}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[quadftc.controllers]\n{ENTRY} = {PACKAGE}.ctl:PDController\n"
                                           f"userbroken = {PACKAGE}.broken:Controller\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path), str(ROOT), os.environ.get("PYTHONPATH", "")]))
    yield tmp_path
    for name in [m for m in sys.modules if m.startswith(PACKAGE)]:
        del sys.modules[name]


def test_the_registry_finds_builtins_plugins_and_module_paths(user_package, paper_airframe):
    assert registry.available()[:3] == ("nlesoppftc", "smcftc", "indi") and ENTRY in registry.available()
    by_entry = registry.build_controller(ENTRY, paper_airframe)
    by_path = registry.build_controller(f"{PACKAGE}.ctl:PDController", paper_airframe, "soft", informed=False)
    assert isinstance(by_entry, Controller) and type(by_entry) is type(by_path)
    assert (by_path.kp, by_path.informed) == (1.0, False)
    assert registry.configs(ENTRY) == ("default", "soft") and registry.configs("nlesoppftc") == ("tuned", "paper")
    with pytest.raises(registry.ControllerNotFound, match="unknown controller 'pid'; known: nlesoppftc, smcftc, indi, "):
        registry.resolve("pid")
    with pytest.raises(registry.ControllerNotFound, match="entry point qftc_userpkg.broken:Controller.*broken"):
        registry.resolve("userbroken")
    with pytest.raises(registry.ControllerNotFound, match="has no attribute PID"):
        registry.resolve(f"{PACKAGE}.ctl:PID")
    with pytest.raises(registry.ControllerNotFound, match="without name, informed, output, layout, attitude_target"):
        registry.build_controller(f"{PACKAGE}.other:NotAController", paper_airframe)
    with pytest.raises(ValueError, match="unknown configuration 'tuned' for userpd; known: default, soft"):
        registry.build_controller(ENTRY, paper_airframe, "tuned")
    with pytest.raises(ValueError, match="pd: unknown gains"):
        registry.build_controller(ENTRY, paper_airframe, gains={"k9": 1.0})


def test_a_plugin_controller_flies_in_process_with_its_diagnostics_logged(user_package):
    result = fly(load_scenario("case1"), ENTRY, duration=5.0)
    assert result.config == "default" and not result.metrics["diverged"]
    assert result.log.columns[-3:] == ("a_x", "a_y", "a_z")
    assert abs(result.log.rows[-1][result.log.columns.index("e_z")]) < 0.1  # it tracks
    # the diagnostics logged are the controller's: a_z = z_d'' + kp e_z' ... is what eq. (6) turned into U1
    af = load_airframe("paper")
    row = dict(zip(result.log.columns, result.log.rows[-1]))
    lift = row["a_z"] + af.gravity
    assert row["U1"] == pytest.approx(af.mass * lift / (math.cos(row["phi"]) * math.cos(row["theta"])), rel=1e-9)


def test_a_plugin_controller_flies_over_mavlink_and_the_tui_shows_its_panels(user_package, tmp_path):
    """sim-vehicle and ``quadftc fly --controller userpd`` as processes; the TUI's monitor, one more
    peer, learns the plug-in's layout from its announcement and shows its series."""
    from quadftc.tui.app import controller_panel
    from quadftc.tui.model import VehicleMonitor

    vehicle = VehicleProcess()
    monitor = VehicleMonitor(vehicle.address)
    monitor.start()
    out, csv_path = tmp_path / "fly.json", tmp_path / "fly.csv"
    try:
        deadline = time.monotonic() + 20
        while not monitor.snapshot().connected and time.monotonic() < deadline:
            time.sleep(0.05)
        result = run_fly(vehicle, "--controller", ENTRY, "--duration", "4", "--json", str(out), "--csv", str(csv_path),
                         "--quiet")
        assert result.returncode == 0, result.stderr
        deadline = time.monotonic() + 10
        while not monitor.snapshot().layout.panels and time.monotonic() < deadline:
            time.sleep(0.05)
        snap = monitor.snapshot()
    finally:
        monitor.stop()
        vehicle.stop()
    doc = json.loads(out.read_text())
    assert doc["config"] == "default" and set(doc["controllers"]) == {ENTRY}
    over_udp = doc["controllers"][ENTRY]
    local = fly(load_scenario("case1"), ENTRY, duration=4.0).metrics
    assert over_udp["duration"] == pytest.approx(local["duration"], abs=1e-9) and not over_udp["diverged"]
    for group in ("itae", "rmse", "energy"):
        for key, value in local[group].items():
            assert over_udp[group][key] == pytest.approx(value, rel=2e-3, abs=1e-6), (group, key)
    assert csv_path.read_text().splitlines()[0].endswith("U1,U2,U3,U4,a_x,a_y,a_z")
    assert snap.controller == "pd fault-informed"
    assert [p.title for p in snap.layout.panels] == ["desired acceleration a_d"]
    assert len(snap.diag["a_z"]) == len(snap.diag["td"]) > 0 and any(v != 0.0 for v in snap.diag["a_x"])
    title, lines = controller_panel(snap.layout, 0, 2, snap.diag)  # the TUI's controller plot, as it draws it
    assert title == "desired acceleration a_d (m/s^2)" and [name for _, name in lines] == ["a_x", "a_y", "a_z"]
    assert lines[2][0] is snap.diag["a_z"]


@pytest.mark.slow
def test_a_plugin_controller_in_the_demo(user_package, tmp_path):
    """``quadftc demo --controller package.module:Class``: the plug-in flies case 3 over MAVLink (two
    processes, the faults set as parameters first) as it does in process, beside a built-in."""
    plugin = f"{PACKAGE}.ctl:PDController"
    out = tmp_path / "demo"
    demo = subprocess.run([sys.executable, "-m", "quadftc", "demo", "--controller", plugin, "--controller", "indi",
                           "--duration", "2", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert demo.returncode == 0, demo.stderr
    doc = json.loads((out / "demo.json").read_text())
    assert list(doc["controllers"]) == [plugin, "indi"] and doc["complete"]
    stem = "qftc_userpkg.ctl_PDController"  # the name as a file name
    assert (out / f"{stem}.csv").read_text().splitlines()[0].endswith("U1,U2,U3,U4,a_x,a_y,a_z")
    assert (out / f"{stem}.tlog").stat().st_size > 0
    local = fly(load_scenario("case3"), plugin, duration=2.0).metrics
    over_udp = doc["controllers"][plugin]
    for group in ("itae", "rmse"):
        for key, value in local[group].items():
            assert over_udp[group][key] == pytest.approx(value, rel=2e-3, abs=1e-6), (group, key)


def test_a_plugin_controller_in_reproduce_and_a_campaign(user_package, tmp_path):
    from quadftc.campaign.executors import make_executor
    from quadftc.campaign.runner import run_campaign
    from quadftc.campaign.spec import campaign_from_dict

    reproduce = subprocess.run([sys.executable, "-m", "quadftc", "reproduce", "--case", "1", "--controller",
                                f"{PACKAGE}.ctl:PDController", "--controller", "nlesoppftc", "--duration", "1",
                                "--json", str(tmp_path / "r.json")], capture_output=True, text=True, timeout=120)
    assert reproduce.returncode == 0, reproduce.stderr
    doc = json.loads((tmp_path / "r.json").read_text())
    assert list(doc["controllers"]) == [f"{PACKAGE}.ctl:PDController", "nlesoppftc"]
    assert doc["config"] == "default/tuned"
    campaign = campaign_from_dict({"name": "plug", "runs": [{"name": "pd", "controller": ENTRY, "config": "soft",
                                                            "trajectory": "hover", "duration": 1.0}]}, "plug.toml")
    counts = run_campaign(campaign, tmp_path / "campaign", make_executor("local", 1), progress=False)
    assert counts["ok"] == 1, counts
    record = json.loads((tmp_path / "campaign" / "runs" / "pd.json").read_text())
    assert record["metrics"]["duration"] == pytest.approx(1.0, abs=2e-3)


def test_the_campaign_report_finds_a_plugins_disturbance_estimate_by_its_layout(user_package):
    """The report's observer figure draws the fields a controller's layout marks as estimating the
    injected disturbance, whatever their names; a controller without such a panel, or one that
    cannot be built here (a PX4 run), has none."""
    from quadftc.campaign.model import RunSpec
    from quadftc.campaign.report import _disturbance_estimate
    from quadftc.control.contract import AXES

    (user_package / PACKAGE / "estimating.py").write_text(
        "from quadftc.control.contract import DiagnosticsLayout, Panel\n"
        f"from {PACKAGE}.ctl import PDController\n\n"
        "class Estimating(PDController):\n"
        "    layout = DiagnosticsLayout((Panel('d estimate', tuple(f'est_{a}' for a in "
        "('x', 'y', 'z', 'phi', 'theta', 'psi')), per_axis=True, truth='disturbance'),))\n")

    def run(controller, config="default", **fields):
        return RunSpec("r", "g", controller, config, {}, True, "paper", "paper", 1.0, 1, [], **fields)

    assert _disturbance_estimate(run(f"{PACKAGE}.estimating:Estimating")) == tuple(f"est_{a}" for a in AXES)
    assert _disturbance_estimate(run("nlesoppftc", "tuned")) == tuple(f"dhat_{a}" for a in AXES)
    assert _disturbance_estimate(run(ENTRY)) == () and _disturbance_estimate(run("indi")) == ()
    assert _disturbance_estimate(run("px4", "", target="px4")) == ()
