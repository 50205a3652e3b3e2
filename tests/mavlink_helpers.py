"""Helpers for the tests that run real processes over UDP on 127.0.0.1."""

from __future__ import annotations

import subprocess
import sys
import time

from quadftc.demo import start_vehicle, stop_process
from quadftc.common.mavlink.codec import mavlink
from quadftc.link.mavlink import ground_link


class VehicleProcess:
    """A sim-vehicle subprocess on a free port, stopped (and its stats kept) by :meth:`stop`."""

    def __init__(self, *extra: str, airframe: str = "paper", tlog=None):
        self.proc, self.port = start_vehicle(airframe, tlog, extra)
        self.address = f"udpout:127.0.0.1:{self.port}"
        self.final_output = ""

    def stop(self) -> str:
        if self.proc.poll() is None or not self.final_output:
            self.final_output = stop_process(self.proc)
        return self.final_output

    def stats(self) -> dict:
        import json
        for line in self.stop().splitlines():
            if line.startswith("stats: "):
                return json.loads(line[len("stats: "):])
        raise AssertionError(f"no stats line in {self.final_output!r}")


def wait_sample(link, timeout=5.0):
    """The next complete telemetry sample (LOCAL_POSITION_NED, ATTITUDE) with the same time."""
    pos = att = None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for msg in link.receive(0.05):
            if msg.get_type() == "LOCAL_POSITION_NED":
                pos = msg
            elif msg.get_type() == "ATTITUDE":
                att = msg
            if pos is not None and att is not None and pos.time_boot_ms == att.time_boot_ms:
                return pos, att
    raise AssertionError("no telemetry sample")


def drive_lockstep(link, controls, samples: int):
    """Answer ``samples`` lockstep samples with fixed group-0 ``controls``; returns the last sample."""
    last = None
    for _ in range(samples):
        pos, att = wait_sample(link)
        if last is not None and att.time_boot_ms <= last[1].time_boot_ms:
            continue
        last = (pos, att)
        link.send(mavlink.MAVLink_set_actuator_control_target_message(att.time_boot_ms * 1000, 0, 1, 1,
                                                                      list(controls) + [0.0] * (8 - len(controls))))
    return last


def wait_for(link, predicate, what, timeout):
    """The first message from ``link`` for which ``predicate`` holds (heartbeats sent meanwhile)."""
    deadline = time.monotonic() + timeout
    next_beat = 0.0
    while time.monotonic() < deadline:
        if time.monotonic() > next_beat:
            link.heartbeat()
            next_beat = time.monotonic() + 1.0
        for msg in link.receive(0.1):
            if predicate(msg):
                return msg
    raise AssertionError(f"no {what} within {timeout} s")


def wait_text(link, needle, timeout):
    """The first STATUSTEXT containing ``needle``."""
    return wait_for(link, lambda m: m.get_type() == "STATUSTEXT" and needle in m.text, f"STATUSTEXT {needle!r}", timeout)


def connected_ground_link(vehicle: VehicleProcess):
    link = ground_link(vehicle.address)
    link.wait_heartbeat(10.0)
    return link


def run_fly(vehicle: VehicleProcess, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "quadftc", "fly", "--connect", vehicle.address, *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
