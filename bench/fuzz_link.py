"""Fuzz harness: hostile datagrams at sim-vehicle and quadftc fly while a lockstep flight runs.

Classes of input (seeded): random bytes, truncated and bit-flipped frames, valid frames with NaN,
Inf and out-of-range values (commands, parameters, COMMAND_LONG), wrong target ids, unknown
message ids, and floods (bursts of datagrams). None of it is input the processes may act on, so
the flight must end as a clean flight does: the harness flies hover twice (clean, then fuzzed),
and prints JSON with what it sent, both processes' counters, and the largest metric difference.

Usage: python bench/fuzz_link.py [--seconds 4] [--seed 1] [--rate 2000]   (datagrams per second)
"""

from __future__ import annotations

import argparse
import json
import math
import random
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from quadftc.demo import start_vehicle, stop_process
from quadftc.common.mavlink.codec import Encoder, mavlink

CLASSES = ("random", "truncated", "flipped", "nan_command", "inf_command", "nan_param", "range_param",
           "unknown_param", "nan_command_long", "unknown_command", "wrong_target", "unknown_id", "flood")


def hostile(rng: random.Random, enc: Encoder) -> tuple[str, list[bytes]]:
    """One hostile input: its class and the datagrams that carry it."""
    kind = rng.choice(CLASSES)
    good = enc.pack(mavlink.MAVLink_attitude_message(rng.randrange(10**6), 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
    bad_number = rng.choice([math.nan, math.inf, -math.inf, 1e38, -1e38])
    if kind == "random":
        data = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))]
    elif kind == "truncated":
        data = [good[: rng.randrange(1, len(good))]]
    elif kind == "flipped":
        frame = bytearray(good)
        frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
        data = [bytes(frame)]
    elif kind in ("nan_command", "inf_command"):
        value = math.nan if kind == "nan_command" else rng.choice([math.inf, -math.inf])
        controls = [rng.uniform(-1, 1) for _ in range(8)]
        controls[rng.randrange(4)] = value
        data = [enc.pack(mavlink.MAVLink_set_actuator_control_target_message(rng.randrange(10**7), 0, 1, 1, controls))]
    elif kind == "nan_param":
        data = [enc.pack(mavlink.MAVLink_param_set_message(1, 1, b"SIM_CF1_TAU", math.nan, 9))]
    elif kind == "range_param":
        name, value = rng.choice([(b"SIM_CF1_EN", 7.0), (b"SIM_S_ROLL_DROP", 2.0), (b"QF_THR_MAX", 1.0),
                                  (b"SIM_MOT1_TYPE", 9.0), (b"SIM_D_Z", bad_number)])
        data = [enc.pack(mavlink.MAVLink_param_set_message(1, 1, name, value, 9))]
    elif kind == "unknown_param":
        data = [enc.pack(mavlink.MAVLink_param_set_message(1, 1, b"SIM_NOPE_%d" % rng.randrange(99), 1.0, 9))]
    elif kind == "nan_command_long":
        command = rng.choice([mavlink.MAV_CMD_INJECT_FAILURE, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                              mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM])
        params = [rng.choice([math.nan, math.inf, 1e30, -7.0]) for _ in range(7)]
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            params[0] = math.nan  # never a valid disarm: the flight must go on
        data = [enc.pack(mavlink.MAVLink_command_long_message(1, 1, command, 0, *params))]
    elif kind == "unknown_command":
        data = [enc.pack(mavlink.MAVLink_command_long_message(1, 1, 30000 + rng.randrange(1000), 0, *([0.0] * 7)))]
    elif kind == "wrong_target":
        data = [enc.pack(mavlink.MAVLink_param_set_message(42, 1, b"SIM_CF1_EN", 1.0, 9))]
    elif kind == "unknown_id":
        msgid = 60000 + rng.randrange(100)
        data = [bytes([0xFD, 2, 0, 0, 0, 77, 1, msgid & 0xFF, msgid >> 8 & 0xFF, 0, 1, 2, 0, 0])]
    else:  # flood
        data = [good] * rng.randrange(20, 60)
    return kind, data


def fuzz(targets, seconds: float, seed: int, rate: float, sent: dict, stop: threading.Event) -> None:
    rng = random.Random(seed)
    enc = Encoder(77, 1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    deadline = time.monotonic() + seconds
    while not stop.is_set() and time.monotonic() < deadline:
        kind, datagrams = hostile(rng, enc)
        for data in datagrams:
            for target in targets:
                sock.sendto(data, target)
        sent[kind] = sent.get(kind, 0) + len(datagrams)
        time.sleep(1.0 / rate)
    sock.close()


def flight(seconds: float, fuzz_seed: int | None, rate: float) -> dict:
    vehicle, port = start_vehicle("paper", None, ())
    sent, stop = {}, threading.Event()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "fly.json"
        cmd = [sys.executable, "-m", "quadftc", "fly", "--connect", f"udpout:127.0.0.1:{port}", "--trajectory",
               "hover", "--duration", str(seconds), "--json", str(out)]
        fly = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        first = fly.stdout.readline()
        controller = ("127.0.0.1", int(first.split(" -> ")[0].rsplit(":", 1)[1]))
        worker = None
        if fuzz_seed is not None:
            worker = threading.Thread(target=fuzz, args=([("127.0.0.1", port), controller], 600, fuzz_seed, rate,
                                                         sent, stop))
            worker.start()
        stdout, stderr = fly.communicate(timeout=600)
        stop.set()
        if worker:
            worker.join()
        alive = vehicle.poll() is None
        vehicle_stats = json.loads([l for l in stop_process(vehicle).splitlines() if l.startswith("stats: ")][0][7:])
        if fly.returncode != 0:
            return {"error": stderr.strip(), "vehicle_alive": alive}
        return {"metrics": json.loads(out.read_text())["controllers"]["nlesoppftc"], "sent": sent,
                "vehicle": vehicle_stats, "controller": json.loads(stdout.strip().splitlines()[-1][7:]),
                "vehicle_alive_after": alive}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=4.0, help="simulated seconds of each flight")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rate", type=float, default=500.0, help="hostile inputs per second (each to both processes)")
    args = ap.parse_args()
    clean = flight(args.seconds, None, args.rate)
    fuzzed = flight(args.seconds, args.seed, args.rate)
    report = {"clean": clean, "fuzzed": fuzzed}
    if "metrics" in clean and "metrics" in fuzzed:
        diffs = [abs(clean["metrics"][g][k] - fuzzed["metrics"][g][k]) for g in ("itae", "rmse", "energy")
                 for k in clean["metrics"][g]]
        report["largest_metric_difference"] = max(diffs)
    print(json.dumps(report, indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
