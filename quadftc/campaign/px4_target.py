"""Campaign runs flown by PX4 SITL (``target = "px4"``): sim-vehicle, PX4 and the run's fault schedule.

A PX4 run is a mission of quadftc.px4sitl: PX4 arms, takes off to ``px4.altitude``, holds its
position and lands at ``duration`` s after the take-off command, while the run's faults act on the
vehicle; its t = 0 (fault windows, event times) is the take-off command. The PX4 build is the one
in QUADFTC_PX4_DIR on the machine that flies the run. The record's metrics are the mission's
judgement from the vehicle's truth log (``tracking.rmse_horizontal`` ...); a crash is recorded as
``diverged``. Files kept: vehicle.tlog, truth.csv, px4.log, flight.json (the whole result).
"""

from __future__ import annotations

import json
import socket
import time

from quadftc.campaign.runner import RunOutcome
from quadftc.campaign.model import RunSpec
from quadftc.campaign.scratch import scratch_folder
from quadftc.demo import ProcessError
from quadftc.px4sitl import PX4_DIR_VARIABLE, Mission, find_px4, fly_mission

PX4_RUN_FILES = ("vehicle.tlog", "truth.csv", "px4.log", "flight.json")
#: what a PX4 run's record keeps as its metrics (the rest stays in flight.json)
PX4_METRIC_KEYS = ("tracking", "max_height", "landed_at_end", "hold_point")


def fly_px4_run(run: RunSpec, timeout: float | None = None) -> RunOutcome:
    """Fly one PX4 run; never raises for a failed run (the record says why)."""
    started = time.monotonic()
    record = {"name": run.name, "status": "failed", "error": "", "secondary_errors": [], "metrics": None,
              "events": [], "vehicle_stats": {}, "fly_stats": {}, "host": socket.gethostname(), "spec": run.to_dict()}
    files: dict[str, bytes] = {}
    px4_dir = find_px4()
    if px4_dir is None:
        record["error"] = (f"no PX4 SITL build: set {PX4_DIR_VARIABLE} to a folder with run-px4 "
                           "(such as ../shared/thirdparty/px4-sitl)")
    else:
        mission = Mission(altitude=run.px4["altitude"], hold=run.duration, settle=run.px4["settle"],
                          schedule=tuple(run.schedule), airframe=run.airframe, speed=run.px4["speed"],
                          sensor_seed=run.seed)
        with scratch_folder(f"px4-{run.name}") as tmp:
            try:
                result = fly_mission(px4_dir, tmp, mission, timeout)
            except (ProcessError, OSError) as exc:
                result = {"status": "failed", "error": str(exc)}
            (tmp / "flight.json").write_text(json.dumps(result, indent=1))
            files = {name: (tmp / name).read_bytes() for name in PX4_RUN_FILES if (tmp / name).exists()}
        status = {"ok": "ok", "crashed": "diverged"}.get(result["status"], "failed")
        record.update(status=status, error=result.get("error", ""), events=result.get("events", []),
                      vehicle_stats=result.get("vehicle_stats", {}),
                      metrics={k: result[k] for k in PX4_METRIC_KEYS if k in result} or None)
    record["wall_s"] = round(time.monotonic() - started, 3)
    return RunOutcome(record, files)
