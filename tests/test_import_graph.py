"""The dependency direction, from the source (every import, at module level or in a function):
the vehicle (sim_vehicle) stands on the shared foundation only, never on quadftc's controllers,
loop, links or command line; the foundation on neither side; campaigns never on the vehicle's
server; controllers never on the vehicle."""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("quadftc", "sim_vehicle")
#: the code both sides use, in one package: the model, the failure mapping, airframes, frames,
#: waveforms, data files, the MAVLink codec, conventions and tlog, process and argument helpers
FOUNDATION = ("quadftc.common",)
#: the vehicle's MAVLink side, which no quadftc module may need
VEHICLE_SERVER = ("sim_vehicle.server", "sim_vehicle.peers", "sim_vehicle.telemetry", "sim_vehicle.parameters",
                  "sim_vehicle.linkfault", "sim_vehicle.px4_server", "sim_vehicle.ardupilot_server",
                  "sim_vehicle.simulator_side", "sim_vehicle.cli")


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@cache
def modules() -> dict[str, Path]:
    return {_module_name(p): p for package in PACKAGES for p in (ROOT / package).rglob("*.py")}


@cache
def imports(name: str) -> frozenset[str]:
    """The project modules ``name`` imports directly (with the packages they are in)."""
    found = set()
    for node in ast.walk(ast.parse(modules()[name].read_text())):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            targets = [f"{node.module}.{alias.name}" if f"{node.module}.{alias.name}" in modules() else node.module
                       for alias in node.names]
        else:
            continue
        for target in targets:
            parts = target.split(".")
            found.update(".".join(parts[:k]) for k in range(1, len(parts) + 1) if ".".join(parts[:k]) in modules())
    return frozenset(found - {name})


def reachable(start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for nxt in imports(todo.pop()):
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


def in_foundation(name: str) -> bool:
    return name == "quadftc" or any(name == f or name.startswith(f + ".") for f in FOUNDATION)


def test_the_graph_sees_imports_in_functions_too():
    assert "sim_vehicle.px4_server" in imports("sim_vehicle.cli")  # imported inside main()
    assert "quadftc.control.registry" in reachable("quadftc.cli")


def test_the_vehicle_stands_on_the_foundation_only():
    for name in (m for m in modules() if m.startswith("sim_vehicle")):
        outside = sorted(m for m in reachable(name) if m.startswith("quadftc") and not in_foundation(m))
        assert not outside, f"{name} imports {outside}"


def test_the_foundation_imports_neither_side():
    for name in (m for m in modules() if in_foundation(m) and m != "quadftc"):
        beyond = sorted(m for m in reachable(name) if m.startswith("sim_vehicle") or not in_foundation(m))
        assert not beyond, f"{name} imports {beyond}"


def test_campaigns_and_controllers_do_not_need_the_vehicles_server():
    for name in (m for m in modules() if m.startswith(("quadftc.campaign", "quadftc.control", "quadftc.loop",
                                                       "quadftc.metrics", "quadftc.node"))):
        server = sorted(m for m in reachable(name) if m in VEHICLE_SERVER)
        assert not server, f"{name} imports {server}"
    for name in (m for m in modules() if m.startswith("quadftc.control")):
        vehicle = sorted(m for m in reachable(name) if m.startswith("sim_vehicle"))
        assert not vehicle, f"{name} imports the vehicle: {vehicle}"
