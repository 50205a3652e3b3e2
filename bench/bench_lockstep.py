"""Closed-loop lockstep cycles per second over UDP, beside a bare pymavlink echo, and real-time latency.

0. Steps (bench/bench_step.py): the median and p99 of every built-in controller's step and of the
   vehicle's step, in the same run, so that all of issue 14.2's figures come from one machine state.

1. Echo (the practical limit): this process packs what sim-vehicle sends per sample
   (LOCAL_POSITION_NED + ATTITUDE + ATTITUDE_QUATERNION in one datagram) and sends it to an echo
   process that parses it and answers with one SET_ACTUATOR_CONTROL_TARGET, which this process
   parses: round trips per second over loopback UDP.
2. Lockstep: sim-vehicle --mode lockstep and quadftc fly (NLESOPPFTC, hover) as two processes;
   cycles per second = samples answered / wall time of the flight, as quadftc fly reports.
3. Real time: sim-vehicle --mode realtime at 500 Hz with quadftc fly; command latency p50/p99
   (sample sent -> its command received, measured by the vehicle) and deadline misses.

Ends with a summary: every figure side by side, the load average before and after, and whether
each target of issue 14.2 is met (NLESOPPFTC step median <= 20 us; lockstep >= 50 % of the
hand-framed echo).

Usage: python bench/bench_lockstep.py [--echo-cycles 20000] [--seconds 10] [--realtime-seconds 10]
       [--repeat 3] [--step-seconds 20]
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

from quadftc.demo import start_vehicle, stop_process
from quadftc.common.mavlink.codec import DatagramParser, Encoder, HotFrames, mavlink

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_step import load_average, print_steps, time_steps  # noqa: E402  (a sibling script)

LOCKSTEP_TARGET = 0.5  #: lockstep cycles per hand-framed echo round trip, issue 14.2

ECHO = r"""
import socket, sys
from quadftc.common.mavlink.codec import DatagramParser, Encoder, HotFrames, mavlink
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); sock.bind(("127.0.0.1", 0))
print(sock.getsockname()[1], flush=True)
parser, enc = DatagramParser(), Encoder(1, 191)
hot, HOT = HotFrames(enc), sys.argv[1] == "hot"
SAMPLE = {32: mavlink.MAVLink_local_position_ned_message, 30: mavlink.MAVLink_attitude_message, 31: None}
CMD = mavlink.MAVLink_set_actuator_control_target_message
while True:
    data, addr = sock.recvfrom(65535)
    if not data:
        break
    if HOT:
        ms = HotFrames.unpack(data, SAMPLE)[0][1][0]
        sock.sendto(hot.pack(CMD, ms * 1000, *([0.1] * 8), 0, 1, 1), addr)
    else:
        ms = parser.parse(data)[0].time_boot_ms
        sock.sendto(enc.pack(CMD(ms * 1000, 0, 1, 1, [0.1] * 8)), addr)
"""


def echo_rate(cycles: int, hot: bool = False) -> float:
    """Round trips per second of a bare echo: pymavlink's codec on both ends, or (hot) the
    hand-framed codec that sim-vehicle and quadftc fly use on their hot path."""
    proc = subprocess.Popen([sys.executable, "-c", ECHO, "hot" if hot else "pymavlink"], stdout=subprocess.PIPE, text=True)
    try:
        port = int(proc.stdout.readline())
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        enc, parser = Encoder(1, 1), DatagramParser()
        fast = HotFrames(enc)
        command = {mavlink.MAVLink_set_actuator_control_target_message.id: mavlink.MAVLink_set_actuator_control_target_message}
        start = time.perf_counter()
        for k in range(cycles):
            if hot:
                sample = (fast.pack(mavlink.MAVLink_local_position_ned_message, k, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3)
                          + fast.pack(mavlink.MAVLink_attitude_message, k, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03)
                          + fast.pack(mavlink.MAVLink_attitude_quaternion_message, k, 1.0, 0.0, 0.0, 0.0, 0.01, 0.02,
                                      0.03, 0.0, 0.0, 0.0, 0.0))
            else:
                sample = (enc.pack(mavlink.MAVLink_local_position_ned_message(k, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3))
                          + enc.pack(mavlink.MAVLink_attitude_message(k, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03))
                          + enc.pack(mavlink.MAVLink_attitude_quaternion_message(k, 1.0, 0.0, 0.0, 0.0, 0.01, 0.02,
                                                                                 0.03, (0, 0, 0, 0))))
            sock.sendto(sample, ("127.0.0.1", port))
            data, _ = sock.recvfrom(65535)
            if hot:
                HotFrames.unpack(data, command)
            else:
                parser.parse(data)
        elapsed = time.perf_counter() - start
        sock.sendto(b"", ("127.0.0.1", port))
        return cycles / elapsed
    finally:
        proc.kill()
        proc.wait()


def closed_loop(seconds: float, *vehicle_args: str) -> tuple[dict, dict]:
    """Fly hover for ``seconds`` of vehicle time; returns (fly stats, vehicle stats)."""
    vehicle, port = start_vehicle("paper", None, vehicle_args)
    try:
        fly = subprocess.run([sys.executable, "-m", "quadftc", "fly", "--connect", f"udpout:127.0.0.1:{port}",
                              "--trajectory", "hover", "--duration", str(seconds), "--quiet"],
                             capture_output=True, text=True, timeout=600)
        if fly.returncode != 0:
            raise RuntimeError(fly.stderr)
        fly_stats = json.loads(fly.stdout.strip().splitlines()[-1][len("stats: "):])
    finally:
        out = stop_process(vehicle)
    vehicle_stats = json.loads([line for line in out.splitlines() if line.startswith("stats: ")][0][len("stats: "):])
    return fly_stats, vehicle_stats


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--echo-cycles", type=int, default=20000)
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds of the lockstep flight (1 kHz)")
    ap.add_argument("--realtime-seconds", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=3, help="interleaved repetitions of echo and lockstep")
    ap.add_argument("--step-seconds", type=float, default=20.0, help="simulated seconds of each step timing (1 kHz)")
    args = ap.parse_args()
    before = load_average()
    steps = time_steps(args.step_seconds)

    echoes, hots, rates, ratios, hot_ratios = [], [], [], [], []
    for _ in range(args.repeat):  # interleaved, so that all three see the same machine load
        echo = echo_rate(args.echo_cycles)
        hot = echo_rate(args.echo_cycles, hot=True)
        fly, _ = closed_loop(args.seconds)
        rate = fly["cycles_per_s"]
        echoes.append(echo)
        hots.append(hot)
        rates.append(rate)
        ratios.append(rate / echo)
        hot_ratios.append(rate / hot)
        print(f"  run: pymavlink echo {echo:6.0f}/s, hand-framed echo {hot:6.0f}/s, lockstep {rate:6.0f} cycles/s "
              f"({fly['samples']} cycles in {fly['wall_s']:.2f} s)")
    fly, veh = closed_loop(args.realtime_seconds, "--mode", "realtime", "--armed", "--rate", "500",
                           "--telemetry-rate", "500")
    med = statistics.median
    print(f"\n== side by side (before: {before}) ==")
    print_steps(steps)
    print(f"bare pymavlink echo over UDP          {med(echoes):8.0f} round trips/s  (median of {args.repeat})")
    print(f"bare hand-framed echo over UDP        {med(hots):8.0f} round trips/s")
    print(f"closed-loop lockstep (vehicle+NLESO)  {med(rates):8.0f} cycles/s       ({med(rates) / 1000:.1f}x real time at 1 kHz)")
    print(f"ratio to the pymavlink echo           {med(ratios):8.0%}  (median)")
    print(f"ratio to the hand-framed echo         {med(hot_ratios):8.0%}  (median)")
    print(f"target: lockstep >= {LOCKSTEP_TARGET:.0%} of the hand-framed echo: "
          f"{'met' if med(hot_ratios) >= LOCKSTEP_TARGET else 'NOT met'} ({med(hot_ratios):.0%})")
    print(f"real time 500 Hz: command latency p50 {veh['latency_ms_p50']:.3f} ms, p99 {veh['latency_ms_p99']:.3f} ms; "
          f"deadline misses {veh['deadline_misses']} of {veh['samples']} ticks; commands {veh['commands_applied']}")
    print(f"after: {load_average()}")


if __name__ == "__main__":
    main()
