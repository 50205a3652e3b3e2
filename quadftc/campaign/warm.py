"""The warm pool: a campaign worker keeps one sim-vehicle and one controller process and reuses
them from run to run, instead of starting two Python processes per run (docs/campaigns.md, The
warm pool).

- The controller side is ``quadftc fly --serve`` (:func:`serve`): a process that has imported
  everything ``quadftc fly`` needs and then, for each request it reads on stdin, forks a child
  that runs ``quadftc fly`` with the request's options. Each run so starts from a pristine copy
  of the same warm process: nothing of a run (controller, loop, metrics, reference, output
  files, sockets) can leak into the next.
- The vehicle side is one ``sim-vehicle`` process, rebooted after each run with
  MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (forced): that restores exactly the state of a fresh start
  with the same command line (docs/mavlink.md, Commands). The reboot closes the finished boot's
  tlog, which the pair moved into the run's folder just before, and then prints its stats: the
  line the pair waits for, so the run's files are read whole.
- :class:`WarmPair` drives the two for a worker; a run that fails or times out, a process that
  died, a reboot that was not acknowledged, or a run with another airframe (a vehicle argument)
  stops the pair, and the next run starts a new one.

Every child dies with its parent (quadftc.common.processes): the vehicle and the fly server with
the worker, each forked flight with the fly server. A pair's folder (its vehicle's tlog) is a
quadftc.campaign.scratch folder: removed when the pair stops, or if its worker was killed
outright, by the next scratch folder made on the machine.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from multiprocessing.util import Finalize
from pathlib import Path

from quadftc.campaign.scratch import ScratchFolder
from quadftc.common.mavlink.codec import mavlink
from quadftc.common.processes import child_env, die_with_parent
from quadftc.demo import ProcessError, start_vehicle
from quadftc.link.mavlink import LinkError, ground_link

READY = "fly server ready"  #: the first line ``quadftc fly --serve`` prints once it can fork flights
REBOOT_TIMEOUT = 10.0  #: s of wall time for the vehicle to acknowledge a reboot and print its stats
START_TIMEOUT = 60.0  #: s of wall time for the fly server to import what it needs
#: what ``quadftc fly`` imports when it runs (quadftc.cli._fly), imported once by the fly server
FLY_MODULES = ("quadftc.common.airframe", "quadftc.common.model", "quadftc.link.mavlink", "quadftc.link.px4sim",
               "quadftc.link.px4", "quadftc.node", "quadftc.reference", "quadftc.reproduce")


# --- the controller side: quadftc fly --serve -----------------------------------------------------

def serve(stdin=None, stdout=None) -> int:
    """``quadftc fly --serve``: import what a flight needs, say READY, then for each JSON line on
    ``stdin`` ``{"argv": [fly options], "stdout": PATH, "stderr": PATH}`` fork a child that runs
    ``quadftc fly`` with those options, its stdout and stderr written to those files. Answers two
    JSON lines per request: ``{"pid": N}`` when the child started, ``{"status": S}`` (its exit
    status; negative: killed by that signal) when it ended. Ends at the end of ``stdin``."""
    import importlib

    from quadftc.control.registry import BUILTIN, resolve

    for module in FLY_MODULES:
        importlib.import_module(module)
    for name in BUILTIN:
        resolve(name)
    stdin, stdout = stdin or sys.stdin, stdout or sys.stdout
    print(READY, file=stdout, flush=True)
    for line in stdin:
        try:
            request = json.loads(line)
            argv, out, err = list(map(str, request["argv"])), str(request["stdout"]), str(request["stderr"])
        except (ValueError, KeyError, TypeError, RecursionError) as exc:
            print(json.dumps({"error": f"bad request: {exc}"}), file=stdout, flush=True)
            continue
        try:
            child = os.fork()
        except OSError as exc:  # out of processes or memory: this request fails, the server goes on
            print(json.dumps({"error": f"cannot fork: {exc}"}), file=stdout, flush=True)
            continue
        if child == 0:
            _fly_child(argv, out, err)  # never returns
        print(json.dumps({"pid": child}), file=stdout, flush=True)
        _, status = os.waitpid(child, 0)
        print(json.dumps({"status": os.waitstatus_to_exitcode(status)}), file=stdout, flush=True)
    return 0


def _fly_child(argv: list[str], out: str, err: str) -> None:
    """In the forked child: stdin from /dev/null, stdout and stderr to the files, die with the
    server, run ``quadftc fly``, exit with its status."""
    status = 70  # EX_SOFTWARE, if anything below fails before the flight answers for itself
    try:
        die_with_parent(os.getppid())
        for fd, path, flags in ((0, os.devnull, os.O_RDONLY), (1, out, os.O_WRONLY | os.O_CREAT | os.O_TRUNC),
                                (2, err, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)):
            target = os.open(path, flags, 0o644)
            os.dup2(target, fd)
            os.close(target)
        from quadftc.cli import main

        status = main(["fly", *argv])
    except SystemExit as exc:  # argparse: bad options (2), --help (0)
        status = exc.code if isinstance(exc.code, int) else 1
    except BaseException as exc:  # noqa: BLE001  a child must never return into the server's loop
        print(f"quadftc fly --serve: {type(exc).__name__}: {exc}", file=sys.stderr)
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status if isinstance(status, int) else 70)


# --- the worker side ------------------------------------------------------------------------------

class Lines:
    """The lines a child prints on a pipe, read by a thread, so that waiting for one can time out."""

    def __init__(self, pipe):
        self.queue: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, args=(pipe,), daemon=True, name="child-lines").start()

    def _read(self, pipe) -> None:
        for line in pipe:
            self.queue.put(line)
        self.queue.put(None)  # end of file: the child is gone

    def next(self, timeout: float, what: str) -> str:
        """The next line (ProcessError on end of file or after ``timeout`` s)."""
        try:
            line = self.queue.get(timeout=timeout)
        except queue.Empty:
            raise ProcessError(f"{what}: nothing within {timeout:g} s") from None
        if line is None:
            raise ProcessError(f"{what}: the process ended")
        return line


class WarmPair:
    """A sim-vehicle and a ``quadftc fly --serve`` kept from run to run (module docstring)."""

    def __init__(self, airframe: str):
        self.airframe = airframe  #: the vehicle's --airframe: runs with another need another pair
        self.runs = 0  #: runs flown by this pair
        self.scratch = ScratchFolder("pair")
        self.folder = self.scratch.path
        self.tlog = self.folder / "vehicle.tlog"
        self.server = self.vehicle = self.link = None
        self.vehicle_output: str | None = None  #: all the vehicle printed after its last reboot, once stopped
        try:
            self.server = subprocess.Popen([sys.executable, "-m", "quadftc", "fly", "--serve"], stdin=subprocess.PIPE,
                                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                                           env=child_env())
            self.server_lines = Lines(self.server.stdout)
            vehicle, self.port = start_vehicle(airframe, self.tlog)
            self.vehicle_lines, self.vehicle = Lines(vehicle.stdout), vehicle
            line = self.server_lines.next(START_TIMEOUT, "quadftc fly --serve")
            if line.strip() != READY:
                raise ProcessError(f"quadftc fly --serve did not start: {line.strip()}")
            self.link = ground_link(f"udpout:127.0.0.1:{self.port}")
        except BaseException:
            self.stop()
            raise

    def alive(self) -> bool:
        return self.server.poll() is None and self.vehicle.poll() is None

    def fly(self, argv: list[str], folder: Path, timeout: float) -> tuple[subprocess.CompletedProcess, str, list[str]]:
        """Fly ``quadftc fly`` with ``argv`` (and --connect to this vehicle), its files and the
        vehicle's tlog in ``folder``, then reboot the vehicle; returns the flight's exit status and
        output (as demo.run_child), what the vehicle printed for it, and what else went wrong
        (e.g. no tlog to keep; the run's ``secondary_errors``). After a flight that failed, or a
        reboot that did not happen, the vehicle is stopped instead (the pair is then no longer
        alive). ProcessError on a timeout (with what else went wrong as its notes): stop the pair."""
        argv = ["--connect", f"udpout:127.0.0.1:{self.port}", *argv]
        out, err = folder / "fly.out", folder / "fly.err"
        self.server.stdin.write(json.dumps({"argv": argv, "stdout": str(out), "stderr": str(err)}) + "\n")
        self.server.stdin.flush()
        child = self._reply(REBOOT_TIMEOUT, "quadftc fly --serve", "pid")
        self.runs += 1
        try:
            status = self._reply(timeout, "quadftc fly", "status")
        except ProcessError:
            timed_out = ProcessError(f"quadftc fly did not finish within {timeout:g} s")
            _stop_pid(child)  # SIGTERM: it writes its partial flight
            for problem in self._keep_tlog(folder):
                timed_out.add_note(problem)  # the timeout stays the run's error
            raise timed_out from None
        problems = []
        flight = subprocess.CompletedProcess(argv, status, _read_output(out, problems), _read_output(err, problems))
        problems += self._keep_tlog(folder)  # the vehicle writes on into it until it closes it
        if flight.returncode in (0, 1):  # flown (1: diverged): the vehicle answered to the end
            try:
                return flight, self._reboot(), problems
            except (LinkError, ProcessError) as exc:
                problems.append(f"no reboot: {exc}")
        # a flight that failed (the pair is not reused after it, whatever went wrong), or a reboot
        # that did not happen: the vehicle stops as in a cold run, and prints its stats
        return flight, self._stop_vehicle(), problems

    def _keep_tlog(self, folder: Path) -> list[str]:
        """Move the vehicle's tlog into ``folder``; [] or what prevented it (a vehicle that died
        before writing it, a file removed under it)."""
        try:
            os.replace(self.tlog, folder / "vehicle.tlog")
        except OSError as exc:
            return [f"the vehicle's tlog could not be kept: {exc}"]
        return []

    def _reply(self, timeout: float, what: str, key: str) -> int:
        """The integer ``key`` of the fly server's next answer (ProcessError on anything else, e.g.
        its ``{"error": ...}``, or after ``timeout`` s)."""
        line = self.server_lines.next(timeout, what)
        try:
            value = json.loads(line)[key]
        except (ValueError, KeyError, TypeError):
            value = None
        if not isinstance(value, int):
            raise ProcessError(f"{what}: answered {line.strip()!r}, not its {key}")
        return value

    def _reboot(self) -> str:
        """Reboot the vehicle; the stats line it printed for the boot that ended."""
        result = self.link.command(mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, mavlink.REBOOT_SHUTDOWN_ACTION_REBOOT,
                                   0, 0, 0, 0, mavlink.REBOOT_SHUTDOWN_CONDITIONS_FORCE,
                                   timeout=REBOOT_TIMEOUT, retries=1)  # one try: a repeated reboot would print twice
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise ProcessError(f"sim-vehicle refused the reboot (MAV_RESULT {result})")
        line = self.vehicle_lines.next(REBOOT_TIMEOUT, "sim-vehicle's stats at its reboot")
        if not line.startswith("stats: "):
            raise ProcessError(f"sim-vehicle printed {line.strip()!r} at its reboot, not its stats")
        return line

    def _stop_vehicle(self) -> str:
        """SIGTERM to the vehicle (SIGKILL if it lingers); what it printed since the last reboot."""
        if self.vehicle_output is None:
            if self.vehicle.poll() is None:
                self.vehicle.terminate()
            try:
                self.vehicle.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.vehicle.kill()
                self.vehicle.wait()
            self.vehicle_output = "".join(iter(self.vehicle_lines.queue.get, None))  # to the end of its output
        return self.vehicle_output

    def stop(self) -> None:
        """Stop both processes (SIGTERM, then SIGKILL) and remove the pair's folder."""
        if self.link is not None:
            self.link.close()
        if self.server is not None:
            try:
                self.server.stdin.close()  # end of requests: it exits, and a flight it forked dies with it
            except OSError:  # a request it died before reading is still buffered: EPIPE on the flush
                pass
            try:
                self.server.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.server.kill()
                self.server.wait()
        if self.vehicle is not None:
            self._stop_vehicle()
        self.scratch.remove()


def _read_output(path: Path, problems: list[str]) -> str:
    """What a flight wrote to ``path`` ('' if it could not be read, noted in ``problems``: a child
    that failed before opening its files)."""
    try:
        return path.read_text(errors="replace")
    except OSError as exc:
        problems.append(f"the flight's output could not be read: {exc}")
        return ""


def _stop_pid(pid: int, patience: float = 5.0) -> None:
    """SIGTERM to a process that is not our child (a flight the fly server forked), SIGKILL if it
    is still there after ``patience`` s."""
    deadline = time.monotonic() + patience
    try:
        os.kill(pid, signal.SIGTERM)
        while time.monotonic() < deadline:
            os.kill(pid, 0)
            time.sleep(0.05)
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


_pair: WarmPair | None = None  #: this worker process's pair


def warm_pair(airframe: str) -> WarmPair:
    """This worker's pair for a vehicle of ``airframe``: the one it has if that is alive and
    flies that airframe, else a new one."""
    global _pair
    if _pair is not None and (_pair.airframe != airframe or not _pair.alive()):
        discard_pair()
    if _pair is None:
        _pair = WarmPair(airframe)
    return _pair


def discard_pair() -> None:
    """Stop this worker's pair (after a failure: the next run starts a new one)."""
    global _pair
    if _pair is not None:
        pair, _pair = _pair, None
        pair.stop()


#: a worker that ends stops its pair and removes its folder (multiprocessing runs this in pool and
#: Dask worker processes, where atexit handlers are not run; the children would die with it anyway)
Finalize(None, discard_pair, exitpriority=10)
