"""Helpers for the tests that kill processes and check that nothing outlives them (Linux /proc)."""

from __future__ import annotations

import os
import time


def descendants(pid: int) -> list[tuple[int, str]]:
    """The processes below ``pid`` (from /proc), with their command lines."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    children.setdefault(int(fh.read().rsplit(")", 1)[1].split()[1]), []).append(int(entry))
            except OSError:
                continue
    out, todo = [], list(children.get(pid, []))
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/cmdline") as fh:
                out.append((p, fh.read().replace("\0", " ")))
        except OSError:
            continue
        todo += children.get(p, [])
    return out


def running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has stopped
    except OSError:
        return False


def still_running(processes, deadline: float = 20.0) -> list[tuple[int, str]]:
    """Wait (at most ``deadline`` s) until none of ``processes`` ((pid, command line)) runs; returns
    those that still do."""
    end = time.monotonic() + deadline
    while (alive := [p for p in processes if running(p[0])]) and time.monotonic() < end:
        time.sleep(0.1)
    return alive


def wait_for(predicate, what: str, deadline: float = 60.0, poll: float = 0.05):
    """The first true value of ``predicate()`` within ``deadline`` s; AssertionError otherwise."""
    end = time.monotonic() + deadline
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"no {what} within {deadline:g} s")
