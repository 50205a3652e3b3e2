"""Lockstep frames per second of ``sim-vehicle --ardupilot-json``: a peer that speaks as ArduPilot
SITL does (one servo packet, wait for the JSON line, the next packet) hovers the ``jmavsim`` quad
at 400 Hz; frames per second of wall time and simulated seconds per wall second, with the load
average (the machine is shared).

Usage: python bench/bench_ardupilot_json.py [--frames 4000] [--rate 400]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import struct
import time

from quadftc.demo import start_vehicle, stop_process

SERVO_16 = struct.Struct("<HHI16H")
HOVER_PWM = 1490  #: us: 0.8 kg on four 4 N rotors (output 0.49)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=4000)
    ap.add_argument("--rate", type=int, default=400, help="frame_rate sent, Hz")
    args = ap.parse_args()
    proc, _ = start_vehicle("jmavsim", None, ("--ardupilot-json", "udpin:127.0.0.1:0", "--initial", "0", "0", "-5"))
    try:
        port = int(proc.stdout.readline().split("udp:127.0.0.1:")[1].split()[0])
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(10.0)
        pwm = [HOVER_PWM] * 4 + [0] * 12
        start = time.perf_counter()
        for k in range(args.frames):
            sock.sendto(SERVO_16.pack(18458, args.rate, k, *pwm), ("127.0.0.1", port))
            line = sock.recv(65000)
        wall = time.perf_counter() - start
        last = json.loads(line)
    finally:
        stop_process(proc)
    print(f"frames: {args.frames} at {args.rate} Hz in {wall:.2f} s of wall time: {args.frames / wall:.0f} frames/s, "
          f"{last['timestamp'] / wall:.2f} simulated s per wall s (load average {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
