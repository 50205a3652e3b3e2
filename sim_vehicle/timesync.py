"""MAVLink TIMESYNC: the vehicle answers a time-synchronisation request with its clock.

The protocol (https://mavlink.io/en/services/timesync.html): a request carries tc1 = 0 and ts1 =
the requester's clock (ns); the answer mirrors ts1 and carries tc1 = the answering component's
clock (ns). The requester then has the round trip (its clock on arrival minus ts1) and the offset
between the clocks (tc1 minus the midpoint of ts1 and the arrival). The vehicle's clock is its
simulated time, the clock of every sample's time_usec, at least 1 ns since tc1 = 0 marks a
request; in real time it counts on from the last step by the wall time since that step was due
(VehicleServer.clock), so that an answer between two steps is not up to a step behind. A
TIMESYNC with tc1 != 0 is an answer, not for the vehicle to answer (two vehicles answering
each other's answers would never stop); it is counted as ignored. The dialect here
(pymavlink's common) carries no target fields in TIMESYNC: the answer goes to the address the
request came from.
"""

from __future__ import annotations

from quadftc.common.mavlink.codec import mavlink


def on_timesync(server, msg, address) -> None:
    """Answer the TIMESYNC request ``msg`` from ``address`` with the vehicle's clock (ns)."""
    if msg.tc1 != 0:
        server.counters.ignored += 1
        return
    server.counters.timesync_answers += 1
    server.send_msg(mavlink.MAVLink_timesync_message(max(1, round(server.clock() * 1e9)), msg.ts1), address)
