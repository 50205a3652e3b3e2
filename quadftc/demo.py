"""``quadftc demo``: the paper's case 3 over MAVLink, vehicle and controller as separate processes.

For each controller: start ``sim-vehicle`` (lockstep, on a free loopback port), schedule the
case-3 faults on it over MAVLink (PARAM_SET of the SIM_* parameters, each confirmed by its
PARAM_VALUE, engaging at t = 8 s of simulated time), start ``quadftc fly`` against it, wait,
stop the vehicle. Prints the metrics of both controllers and writes, in ``--out``, one .tlog per
vehicle, the flight CSV and JSON of each controller, and ``demo.json`` with all metrics.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from quadftc.common.model import model_error_text
from quadftc.common.mavlink.conventions import params_for_faults
from quadftc.link.mavlink import ground_link
from quadftc.common.processes import Terminated, child_env, on_termination
from quadftc.reproduce import PAPER_CONTROLLERS, format_table, write_json_atomic
from quadftc.scenario import load_scenario

CONTROLLERS = PAPER_CONTROLLERS  #: flown by default
INTERRUPT_GRACE = 30.0  #: s a child interrupted by Ctrl-C has to write its files and stop before SIGTERM


def file_stem(controller: str) -> str:
    """A controller name as a file name (``package.module:Class`` has characters a file name should not)."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", controller)


class ProcessError(RuntimeError):
    pass


def start_vehicle(airframe: str, tlog: Path | None, extra=()) -> tuple[subprocess.Popen, int]:
    """Start sim-vehicle on a free port; returns the process and its UDP port."""
    cmd = [sys.executable, "-m", "sim_vehicle", "--listen", "udpin:127.0.0.1:0", "--airframe", airframe, *extra]
    if tlog:
        cmd += ["--log", str(tlog)]
    errors = tempfile.TemporaryFile(mode="w+")  # a file, not a pipe: nobody reads it while the vehicle runs
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=errors, text=True, env=child_env())
    line = proc.stdout.readline()
    if "listening on" not in line:
        proc.kill()
        proc.wait()
        errors.seek(0)
        raise ProcessError(f"sim-vehicle did not start: {line.strip() or errors.read().strip()}")
    port = int(line.split("listening on ", 1)[1].split()[0].rsplit(":", 1)[1])
    return proc, port


def stop_process(proc: subprocess.Popen, timeout: float = 5.0) -> str:
    """SIGTERM (it writes what it has and stops), wait, kill if needed; returns what it printed on
    stdout afterwards."""
    if proc.poll() is None:
        proc.terminate()
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out or ""


def run_child(cmd: list[str], timeout: float, what: str) -> subprocess.CompletedProcess:
    """Run ``cmd`` as a child that dies with this process (quadftc.common.processes), its output captured.
    On a timeout (ProcessError) or an interrupt it is stopped with SIGTERM first, so that it
    writes what it has (``quadftc fly``: the partial flight); after Ctrl-C, which the terminal
    sent the child too, it is given :data:`INTERRUPT_GRACE` s to write and stop by itself first
    (a second Ctrl-C cuts that short)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=child_env())
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        raise ProcessError(f"{what} did not finish within {timeout:g} s") from None
    except KeyboardInterrupt as exc:
        if not isinstance(exc, Terminated):
            try:
                proc.communicate(timeout=INTERRUPT_GRACE)
            except subprocess.TimeoutExpired:
                pass  # (signalled alone, not from the terminal): SIGTERM it
        raise
    finally:
        if proc.poll() is None:
            stop_process(proc)
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def stats_line(text: str) -> dict:
    """The ``stats: {...}`` line that sim-vehicle and quadftc fly print at the end ({} if none);
    a NaN or infinity in it (not JSON, which records must be) is read as None."""
    for line in reversed(text.splitlines()):
        if line.startswith("stats: "):
            return json.loads(line[len("stats: "):], parse_constant=lambda _: None)
    return {}


def fly_arguments(controller: str, config: str | None, informed: bool, scenario, model_error: dict | None = None) -> list[str]:
    """The ``quadftc fly`` options that fly ``controller`` through ``scenario`` (its trajectory,
    airframe and funnel yardstick), its model of the airframe scaled by ``model_error``."""
    return ["--controller", controller, *(["--config", config] if config else []),
            "--informed" if informed else "--blind", "--trajectory", scenario.trajectory_spec["name"],
            "--airframe", scenario.airframe.name, "--funnels", json.dumps(scenario.funnels.to_dict()),
            *(["--model-error", model_error_text(model_error)] if model_error else [])]


def fly_one(controller: str, scenario_name: str, out: Path, config: str | None, informed: bool, duration: float | None,
            timeout: float, model_error: dict | None = None) -> dict:
    """One demo flight; returns its metrics (raises ProcessError if a process failed)."""
    scenario = load_scenario(scenario_name)
    stem = file_stem(controller)
    json_path, csv_path = out / f"{stem}.json", out / f"{stem}.csv"
    for stale in (json_path, csv_path, csv_path.with_name(csv_path.name + ".partial")):  # an earlier demo's
        stale.unlink(missing_ok=True)
    vehicle, port = start_vehicle(scenario.airframe.name, out / f"{stem}.tlog")
    try:
        link = ground_link(f"udpout:127.0.0.1:{port}")
        link.wait_heartbeat(10.0)
        link.set_params(params_for_faults(scenario.fault_specs))
        link.close()
        cmd = [sys.executable, "-m", "quadftc", "fly", "--connect", f"udpout:127.0.0.1:{port}",
               *fly_arguments(controller, config, informed, scenario, model_error),
               "--duration", str(duration or scenario.duration), "--json", str(json_path),
               "--csv", str(csv_path), "--quiet"]
        flight = run_child(cmd, timeout, f"quadftc fly ({controller})")
        if flight.returncode not in (0, 1) or not json_path.exists():
            raise ProcessError(f"quadftc fly ({controller}) failed: {flight.stderr.strip() or flight.stdout.strip()}")
        return json.loads(json_path.read_text())["controllers"][controller]
    finally:
        stats = stop_process(vehicle)
        (out / f"{stem}.vehicle-stats.txt").write_text(stats)


def run_demo(out: Path, config: str | None = None, informed: bool = True, duration: float | None = None,
             scenario: str = "case3", timeout: float = 120.0, controllers=CONTROLLERS, model_error: dict | None = None) -> int:
    out.mkdir(parents=True, exist_ok=True)
    results, failures = {}, []
    started = time.monotonic()

    def write_summary(complete: bool) -> None:
        """demo.json as things stand: at the start (no results: an earlier demo's summary is gone,
        and a killed demo leaves one that says so), after each flight, at the end."""
        write_json_atomic(out / "demo.json", {"case": scenario, "config": config, "informed": informed,
                                             "complete": complete, "controllers": results, "failures": failures})

    write_summary(complete=False)
    try:
        for controller in controllers:
            t = time.monotonic()
            print(f"{controller}: flying {scenario} over MAVLink (sim-vehicle and quadftc fly in lockstep) ...",
                  flush=True)
            try:
                results[controller] = fly_one(controller, scenario, out, config, informed, duration, timeout, model_error)
                print(f"{controller}: flown over MAVLink in {time.monotonic() - t:.1f} s", flush=True)
            except (ProcessError, OSError, RuntimeError) as exc:
                failures.append(f"{controller}: {exc}")
                print(f"{controller}: FAILED: {exc}", flush=True)
            write_summary(complete=False)
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: the flight in progress wrote its partial files
        write_summary(complete=False)
        print(f"demo interrupted: {len(results)} of {len(controllers)} flights finished; outputs in {out}/ "
              "(demo.json and the interrupted flight's JSON say \"complete\": false)", file=sys.stderr)
        raise
    write_summary(complete=len(results) == len(controllers))
    if results:
        mode = "fault-informed" if informed else "blind"
        print(f"\n{scenario} over MAVLink (lockstep), configuration '{config or 'default'}', {mode}")
        print(format_table("3" if scenario == "case3" else "", results))
    print(f"\noutputs in {out}/ (tlogs, CSV, JSON); {time.monotonic() - started:.1f} s in all")
    diverged = [n for n, m in results.items() if m["diverged"]]
    for name in diverged:
        failures.append(f"{name}: diverged at {results[name]['divergence_time']:.2f} s ({results[name]['divergence_reason']})")
    if failures:
        print("demo failed:\n  " + "\n  ".join(failures), file=sys.stderr)
        return 1
    return 0


def run_demo_tui(out: Path, config: str | None = None, informed: bool = True, duration: float | None = None,
                 scenario: str = "case3", watch=None, controller: str = CONTROLLERS[0], model_error: dict | None = None) -> int:
    """The demo at the wall clock's pace with the TUI attached: ``controller`` flies case 3 (faults
    at t = 8 s) while the TUI shows it; quitting the TUI stops the controller and the vehicle.
    ``watch``, given the vehicle's address, runs the TUI (default: in this terminal;
    docs/tui_screenshot.py drives it).

    The vehicle runs paced lockstep (``--speed 1``), not real time: the flight is the
    deterministic lockstep flight, and a loaded machine slows it down instead of making it diverge."""
    out.mkdir(parents=True, exist_ok=True)
    result = out / "tui-demo.json"
    result.unlink(missing_ok=True)  # an earlier demo's: not this flight's
    case = load_scenario(scenario)
    vehicle, port = start_vehicle(case.airframe.name, out / "tui-demo.tlog", ("--mode", "lockstep", "--speed", "1",
                                                                                    "--idle-timeout", "0"))
    address = f"udpout:127.0.0.1:{port}"
    flight = None
    try:
        link = ground_link(address)
        link.wait_heartbeat(10.0)
        link.set_params(params_for_faults(case.fault_specs))
        link.close()
        flight = subprocess.Popen([sys.executable, "-m", "quadftc", "fly", "--connect", address,
                                   *fly_arguments(controller, config, informed, case, model_error),
                                   "--duration", str(duration or case.duration), "--json",
                                   str(result), "--quiet"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=child_env())
        (watch or _watch_in_this_terminal)(address)
    finally:
        if flight is not None and flight.poll() is None:
            stop_process(flight)
        stop_process(vehicle)
    flight = json.loads(result.read_text()) if result.exists() else {"complete": False}
    if flight["complete"]:
        metrics = flight["controllers"][controller]
        print(format_table("3" if scenario == "case3" else "", {controller: metrics}))
        return 1 if metrics["diverged"] else 0
    print("the flight did not finish before the TUI was closed" + (f" (what it flew: {result})" if result.exists() else ""))
    return 0


def _watch_in_this_terminal(address: str) -> None:
    """The TUI on ``address``; SIGTERM quits it as q does, so that the demo then stops everything."""
    from quadftc.tui.app import QuadftcTui

    app = QuadftcTui(address)
    with on_termination(app.exit):
        app.run()
