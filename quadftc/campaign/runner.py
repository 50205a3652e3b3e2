"""One run (a sim-vehicle and a ``quadftc fly`` process), the results store, and the campaign loop.

A run flies in a temporary folder of whichever machine executes it and comes back as a
:class:`RunOutcome` (its record and the bytes of its files), so that one process, the
campaign's, writes the results folder::

    DIR/campaign.json        the expanded campaign (every run's spec), rewritten by each `run`
    DIR/runs/NAME/           a run's files: vehicle.tlog, series.csv (quadftc.loop.FlightLog columns),
                             flight.json (the metrics and the schedule as `quadftc fly` wrote them)
    DIR/runs/NAME.json       a run's record, written last and atomically: a run is finished
                             exactly when this file exists
    DIR/.lock                held (flock) by the one `campaign run` writing the folder

A killed campaign loses only the runs in flight; running it again flies those that have no
record and reuses the others (after checking that their flight spec is unchanged). A record that
cannot be read (truncated by a crash, hand-edited) stops ``run`` with one line unless
``retry_failed``, which sets it aside as NAME.json.unreadable and flies the run again; the
report leaves such a run out and says so.
"""

from __future__ import annotations

import fcntl
import functools
import json
import os
import shutil
import socket
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from quadftc.campaign.model import METRIC_NAMES, Campaign, CampaignError, RunSpec
from quadftc.campaign.scratch import scratch_folder
from quadftc.campaign.warm import discard_pair, warm_pair
from quadftc.common.model import model_error_text
from quadftc.demo import ProcessError, run_child, start_vehicle, stats_line, stop_process
from quadftc.px4sitl import mission_timeout
from quadftc.reproduce import write_json_atomic

RUN_FILES = ("vehicle.tlog", "series.csv", "flight.json")
STATUSES = ("ok", "diverged", "failed")
LOCK_FILE = ".lock"  #: in the results folder: held by the campaign process that writes it
UNREADABLE = ".unreadable"  #: suffix a record that cannot be read is set aside with (retry_failed)


@dataclass
class RunOutcome:
    """A finished run: ``record`` (JSON-able; ``status`` is one of STATUSES) and its files' bytes."""

    record: dict
    files: dict[str, bytes]


class RunError(RuntimeError):
    """A run that did not produce a flight."""


def default_timeout(run: RunSpec) -> float:
    """Wall-clock seconds a run may take: 60 s of start-up slack plus 5 s per simulated second (a
    PX4 run: quadftc.px4sitl.mission_timeout)."""
    if run.target == "px4":
        return mission_timeout(run.duration)
    return 60.0 + 5.0 * run.duration


def fly_run(run: RunSpec, timeout: float | None = None, warm: bool = True) -> RunOutcome:
    """Fly one run: sim-vehicle (lockstep, free loopback port) and ``quadftc fly`` with the run's
    schedule, which the controller sends over MAVLink at the exact simulated times. ``warm``: on
    this worker's warm pair (quadftc.campaign.warm), rebooted after the run; else on two new
    processes, stopped after it.

    Never raises for a failed run: the outcome records the failure and its error (and a warm pair
    is discarded, so that the next run starts a new one). A run with target = "px4" is flown by
    PX4 SITL instead (quadftc.campaign.px4_target).
    """
    if run.target == "px4":
        from quadftc.campaign.px4_target import fly_px4_run  # it builds on this module

        return fly_px4_run(run, timeout)
    started = time.monotonic()
    record = {"name": run.name, "status": "failed", "error": "", "secondary_errors": [], "metrics": None,
              "events": [], "vehicle_stats": {}, "fly_stats": {}, "host": socket.gethostname(), "spec": run.to_dict()}
    with scratch_folder(f"run-{run.name}") as tmp:
        try:
            record.update(_fly(run, tmp, timeout or default_timeout(run), warm))
        except (RunError, ProcessError, OSError) as exc:
            record["error"] = str(exc)  # the first cause; what went wrong after it in its notes
            record["secondary_errors"] = list(getattr(exc, "__notes__", ()))
        finally:
            if warm and record["status"] == "failed":
                discard_pair()  # whatever went wrong must not reach the next run
        files = {name: (tmp / name).read_bytes() for name in RUN_FILES if (tmp / name).exists()}
    record["wall_s"] = round(time.monotonic() - started, 3)
    return RunOutcome(record, files)


def fly_options(run: RunSpec, tmp: Path) -> list[str]:
    """The ``quadftc fly`` options of ``run`` but --connect, its input and output files in ``tmp``."""
    (tmp / "schedule.json").write_text(json.dumps({"events": run.schedule}))
    (tmp / "gains.json").write_text(json.dumps(run.gains))
    return ["--controller", run.controller, "--config", run.config, "--informed" if run.informed else "--blind",
            "--trajectory", run.trajectory, "--airframe", run.airframe, "--duration", repr(run.duration),
            "--gains", f"@{tmp / 'gains.json'}", "--schedule", f"@{tmp / 'schedule.json'}",
            "--funnels", run.funnels if isinstance(run.funnels, str) else json.dumps(run.funnels),
            *(["--model-error", model_error_text(run.model_error)] if run.model_error else []),
            "--json", str(tmp / "flight.json"), "--csv", str(tmp / "series.csv"), "--quiet"]


def _fly(run: RunSpec, tmp: Path, timeout: float, warm: bool) -> dict:
    options = fly_options(run, tmp)
    problems = []  #: what went wrong besides the run's first cause (its record's secondary_errors)
    if warm:
        fly, vehicle_out, problems = warm_pair(run.airframe).fly(options, tmp, timeout)
    else:
        vehicle, port = start_vehicle(run.airframe, tmp / "vehicle.tlog")
        try:
            fly = run_child([sys.executable, "-m", "quadftc", "fly", "--connect", f"udpout:127.0.0.1:{port}", *options],
                            timeout, "quadftc fly")
        finally:
            vehicle_out = stop_process(vehicle)
    out, err = fly.stdout, fly.stderr
    if fly.returncode not in (0, 1) or not (tmp / "flight.json").exists():
        lines = (err or out).strip().splitlines()
        failed = RunError(f"quadftc fly exited with status {fly.returncode}: {lines[-1] if lines else 'no output'}")
        for problem in problems:
            failed.add_note(problem)
        raise failed
    flight = json.loads((tmp / "flight.json").read_text())
    metrics, events = flight["controllers"][run.controller], flight["events"]
    result = {"status": "diverged" if metrics["diverged"] else "ok", "metrics": metrics, "events": events,
              "vehicle_stats": stats_line(vehicle_out), "fly_stats": stats_line(out), "secondary_errors": problems}
    if len(events) < len(run.schedule) and not metrics["diverged"]:
        result.update(status="failed", error=f"only {len(events)} of {len(run.schedule)} events were sent")
    return result


# --- the results folder ----------------------------------------------------------------------------------

class ResultStore:
    """The results folder of one campaign (layout in the module docstring). One writer at a time:
    :meth:`open` takes the folder's lock, which the kernel releases when the writer ends, however."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.runs = self.root / "runs"
        self.lock_fd: int | None = None

    def open(self) -> "ResultStore":
        """Create the folder, take its lock (CampaignError if another process writes it), and
        remove what an interrupted commit left (hidden temporaries)."""
        self.runs.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.root / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise CampaignError(f"{self.root}: another campaign run (pid {holder}) is writing this folder; "
                                "wait for it to end, or use another --out") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.lock_fd = fd
        for leftover in self.runs.glob(".*"):
            shutil.rmtree(leftover) if leftover.is_dir() else leftover.unlink()
        return self

    def close(self) -> None:
        """Release the lock (a process that ends releases it too)."""
        if self.lock_fd is not None:
            os.close(self.lock_fd)
            self.lock_fd = None

    def read(self) -> tuple[dict[str, dict], dict[str, str]]:
        """The record of every finished run by name, and what is wrong with each file in the
        place of a record that is not one (unreadable, or not of the shape fly_run writes), by name."""
        good, bad = {}, {}
        for path in sorted(self.runs.glob("[!.]*.json")):
            try:
                record = json.loads(path.read_text())
            except (OSError, ValueError, RecursionError) as exc:  # ValueError: bad JSON or UTF-8
                bad[path.stem] = f"unreadable run record ({type(exc).__name__}: {exc})"
                continue
            problem = record_problem(record)
            if problem:
                bad[path.stem] = f"not a run record ({problem})"
            else:
                good[path.stem] = record
        return good, bad

    def records(self) -> dict[str, dict]:
        """The record of every finished run, by name (CampaignError naming the first file that is not one)."""
        good, bad = self.read()
        if bad:
            raise self.unreadable_error(bad)
        return good

    def unreadable_error(self, bad: dict[str, str]) -> CampaignError:
        """The error that names the first of ``bad`` (:meth:`read`) and the way on."""
        name, problem = next(iter(bad.items()))
        return CampaignError(f"{self.runs / name}.json: {problem}; fly the run again with --retry-failed "
                             f"(the file is kept as {name}.json{UNREADABLE}), or delete it")

    def set_aside(self, name: str) -> Path:
        """Move the file in the place of run ``name``'s record to NAME.json.unreadable; its new path."""
        aside = self.runs / f"{name}.json{UNREADABLE}"
        os.replace(self.runs / f"{name}.json", aside)
        return aside

    def commit(self, outcome: RunOutcome) -> None:
        """Store a finished run: its files first (a folder renamed into place), then its record,
        each step on disk (fsync) before the next, so that a crash or a power cut at any point
        leaves either the run finished (its record beside its files) or no record (the run flies
        again; the next commit replaces what it left). A record already there (--retry-failed:
        the run failed before) goes first, so that it never stands beside the new files."""
        name = outcome.record["name"]
        staging, final, record = self.runs / f".{name}.tmp", self.runs / name, self.runs / f"{name}.json"
        shutil.rmtree(staging, ignore_errors=True)
        staging.mkdir()
        for filename, data in outcome.files.items():
            with open(staging / filename, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        _fsync_folder(staging)
        if record.exists():
            record.unlink()
            _fsync_folder(self.runs)
        shutil.rmtree(final, ignore_errors=True)  # files of a run that never got its record
        staging.rename(final)
        _fsync_folder(self.runs)
        write_json_atomic(record, outcome.record)
        _fsync_folder(self.runs)  # the record's name on disk too: the run is finished for good

    def save_campaign(self, campaign: Campaign) -> None:
        """Write the campaign; CampaignError if the folder holds the results of another one (by name)."""
        try:
            before = json.loads((self.root / "campaign.json").read_text()).get("name")
        except (OSError, ValueError, RecursionError, AttributeError):
            before = None  # none yet, or unreadable: rewritten
        if isinstance(before, str) and before != campaign.name:
            raise CampaignError(f"{self.root}: holds the results of campaign '{before}', not '{campaign.name}'; "
                                "use another --out")
        write_json_atomic(self.root / "campaign.json", campaign.to_dict())

    def load_campaign(self) -> Campaign:
        path = self.root / "campaign.json"
        try:
            return Campaign.from_dict(json.loads(path.read_text()))
        except FileNotFoundError:
            raise CampaignError(f"{self.root}: not a campaign results folder (no campaign.json)") from None
        except (OSError, ValueError, KeyError, TypeError, AttributeError, RecursionError) as exc:
            raise CampaignError(f"{path}: unreadable ({type(exc).__name__}: {exc}); `quadftc campaign run` with "
                                "the campaign's file into this folder writes it again") from None


def _fsync_folder(folder: Path) -> None:
    """Put a folder's entries (files created, renamed, removed in it) on disk."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def record_problem(record) -> str:
    """What makes ``record`` (parsed JSON) not a run record of the shape fly_run writes; '' if nothing."""
    if not isinstance(record, dict):
        return f"expected a JSON object, got {type(record).__name__}"
    if record.get("status") not in STATUSES:
        return f"status {record.get('status')!r} is not one of {', '.join(STATUSES)}"
    for key, kind in (("spec", dict), ("error", str)):
        if not isinstance(record.get(key), kind):
            return f"{key}: expected a JSON {'object' if kind is dict else 'string'}"
    metrics = record.get("metrics")
    if metrics is None:
        return ""
    if not isinstance(metrics, dict):
        return "metrics: expected null or an object"
    for group in dict.fromkeys(m.split(".")[0] for m in METRIC_NAMES):
        values = metrics.get(group, {})
        if not isinstance(values, dict) or not all(
                v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in values.values()):
            return f"metrics.{group}: expected an object of numbers"
    return ""


def check_resumable(campaign: Campaign, records: dict[str, dict], root: Path) -> None:
    """Refuse to mix: a finished run must have been flown with the spec the campaign now gives it."""
    for run in campaign.runs:
        record = records.get(run.name)
        if record is None:
            continue
        now = run.flight()
        before = {k: record.get("spec", {}).get(k) for k in now}
        changed = [k for k in now if before[k] != now[k]]
        if changed:
            raise CampaignError(f"{root}: run '{run.name}' was flown with another {changed[0]} "
                                f"({before[changed[0]]!r}, now {now[changed[0]]!r}); use another --out, "
                                f"or delete {root / 'runs' / run.name}.json to fly it again")


# --- the campaign loop ---------------------------------------------------------------------------------

def run_campaign(campaign: Campaign, out: str | Path, executor, timeout: float | None = None,
                 retry_failed: bool = False, progress: bool = True, warm: bool = True) -> Counter:
    """Fly every run of ``campaign`` that ``out`` has no record of, on ``executor``
    (quadftc.campaign.executors), committing each as it ends; ``warm``: each worker reuses its
    warm pair of processes (quadftc.campaign.warm), else every run starts two new ones.

    Returns the count of the campaign's runs per status, plus ``skipped`` (finished before) and
    ``flown``. ``retry_failed`` flies the failed runs again.
    """
    store = ResultStore(out).open()
    try:
        records, unreadable = store.read()
        if unreadable and not retry_failed:
            raise store.unreadable_error(unreadable)
        check_resumable(campaign, records, store.root)
        store.save_campaign(campaign)
        for name, problem in unreadable.items():  # retry_failed: not finished, flown again
            aside = store.set_aside(name)
            print(f"campaign {campaign.name}: {store.runs / name}.json: {problem}; set aside as {aside.name}, "
                  "the run flies again", file=sys.stderr)
        todo = [r for r in campaign.runs if r.name not in records
                or (retry_failed and records[r.name]["status"] == "failed")]
        names = {r.name for r in todo}
        counts = Counter(records[r.name]["status"] for r in campaign.runs if r.name in records and r.name not in names)
        counts["skipped"] = sum(counts[s] for s in STATUSES)
        bar = Progress(campaign.name, len(todo), enabled=progress)
        try:
            patience = max((timeout or default_timeout(r) for r in todo), default=0.0) + 60.0  # runs stop themselves
            for outcome in executor.map(functools.partial(fly_run, timeout=timeout, warm=warm), todo, patience):
                store.commit(outcome)
                counts[outcome.record["status"]] += 1
                counts["flown"] += 1
                bar.update(outcome.record)
        finally:
            bar.close()
    finally:
        store.close()
    return counts


class Progress:
    """A progress bar (tqdm: runs done, failed, time left) and one line per finished run on stderr."""

    def __init__(self, name: str, total: int, enabled: bool = True):
        from tqdm import tqdm

        self.tqdm, self.enabled = tqdm, enabled
        self.total, self.done, self.failed, self.started = total, 0, 0, time.monotonic()
        self.bar = tqdm(total=total, desc=name, unit="run", file=sys.stderr, dynamic_ncols=True,
                        disable=not (enabled and total and sys.stderr.isatty()))

    def update(self, record: dict) -> None:
        self.done += 1
        self.failed += record["status"] == "failed"
        self.bar.set_postfix(failed=self.failed, refresh=False)
        self.bar.update(1)
        if self.enabled:
            left = (time.monotonic() - self.started) / self.done * (self.total - self.done)
            detail = f": {record['error']}" if record["error"] else ""
            self.tqdm.write(f"[{self.done}/{self.total}] {record['name']}: {record['status']} in "
                            f"{record['wall_s']:.1f} s{detail} ({self.failed} failed, "
                            f"{self.tqdm.format_interval(left)} left)", file=sys.stderr)

    def close(self) -> None:
        self.bar.close()
