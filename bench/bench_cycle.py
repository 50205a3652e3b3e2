"""The work of each side of a lockstep cycle, without the scheduler: both ends in one process.

A lockstep vehicle (sim_vehicle.server.VehicleServer) and the controller node (quadftc.node,
NLESOPPFTC, hover) talk over real loopback sockets, but this process runs them in turn, so no
side ever waits for the other and no process is woken: what is timed is the work alone.

- controller: from the sample datagram read to the command sent (decoding the sample, the drain
  of the socket, the state conversion, the controller's step, the command framed and sent), and
  to the end of its bookkeeping (the metrics, the log, the diagnostics after the send);
- vehicle: from the command read to the next sample sent (decoding, the vehicle's step, the
  sample measured, framed and sent), and to the end of its handling.

It ends with the hand-framed echo of bench/bench_lockstep.py measured in the same run: issue
14.2's 50 % of that echo leaves both parts together about one echo round trip (the loop's own
two hops cost about as much as the echo's). bench/bench_lockstep.py measures the loop as two
processes, where the wake-ups add to this.
Usage: python bench/bench_cycle.py [--cycles 10000] [--echo-cycles 20000]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

from quadftc.common.airframe import load_airframe
from quadftc.common.mavlink import conventions as conv
from quadftc.common.mavlink.codec import mavlink
from quadftc.control.registry import build_controller
from quadftc.link.mavlink import VehicleLink
from quadftc.node import ControllerNode
from quadftc.reference import make_trajectory
from sim_vehicle.server import VehicleServer
from sim_vehicle.vehicle import Vehicle

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_lockstep import echo_rate  # noqa: E402  (sibling scripts)
from bench_step import load_average  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=10000)
    ap.add_argument("--echo-cycles", type=int, default=20000)
    args = ap.parse_args()
    clock = time.perf_counter_ns
    af = load_airframe("paper")
    link = VehicleLink("udpout:127.0.0.1:9")  # its target is the vehicle, set once that has a port
    server = VehicleServer(Vehicle(af), ("127.0.0.1", 0), [link.local_address], "lockstep", 1000.0, True)
    link.target = server.address
    node = ControllerNode(link, build_controller("nlesoppftc", af), make_trajectory("hover"), 3600.0, af)
    node.params = dict(server.params)  # what setup() would have fetched
    node.limits = tuple(node.params[n] for n in ("QF_THR_MAX", "QF_TRQ_ROLL", "QF_TRQ_PITCH", "QF_TRQ_YAW"))
    node.fault_windows = conv.channel_fault_windows(node._fault_values())
    node._start_run()
    # what setup() asks too: no ATTITUDE_QUATERNION (the command, handled, then its COMMAND_ACK read)
    link.send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                        mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, -1, 0, 0, 0, 0, 0))
    server.receive(block=True)
    link.receive_datagram(1.0)
    sent = {}
    link_send, vehicle_send = link.send_frame, server._send

    def command_sent(frame):
        sent["controller"] = clock()
        link_send(frame)

    def sample_sent(data, address):
        sent["vehicle"] = clock()
        vehicle_send(data, address)

    link.send_frame, server._send = command_sent, sample_sent
    print(f"before: {load_average()}")
    server.publish_sample()
    to_send = {"controller": [], "vehicle": []}
    whole = {"controller": [], "vehicle": []}
    for _ in range(args.cycles):
        data = link.receive_datagram(1.0)
        a = clock()
        sample = node.sample_in(data)  # what ControllerNode.run does with one datagram
        link.receive_datagram(0.0)
        node.on_sample(*sample)
        b = clock()
        server.receive(block=True)  # the command first; the diagnostics datagram, if any, next
        c = clock()
        server.receive(block=False)
        to_send["controller"].append(sent["controller"] - a)
        whole["controller"].append(b - a)
        to_send["vehicle"].append(sent["vehicle"] - b)
        whole["vehicle"].append(c - b)
    server.close()
    link.close()
    for side in ("controller", "vehicle"):
        print(f"{side:10s} to its datagram sent: median {statistics.median(to_send[side]) / 1e3:6.1f} us;  "
              f"whole: median {statistics.median(whole[side]) / 1e3:6.1f} us   (n={args.cycles})")
    both = (statistics.median(to_send["controller"]) + statistics.median(to_send["vehicle"])) / 1e3
    round_trip = 1e6 / echo_rate(args.echo_cycles, hot=True)
    print(f"both parts to their datagram {both:6.1f} us; the hand-framed echo's round trip {round_trip:6.1f} us "
          f"(50 % of the echo leaves the parts about one round trip: {both / round_trip:.1f} of it)")
    print(f"after: {load_average()}")


if __name__ == "__main__":
    main()
