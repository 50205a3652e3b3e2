"""sim-vehicle's MAVLink side: a hub on one UDP socket that serves every peer at once.

- Telemetry: HEARTBEAT (1 Hz wall clock; a boot's first as soon as it has a peer), and per sample
  LOCAL_POSITION_NED, ATTITUDE and ATTITUDE_QUATERNION (NED/FRD, time_boot_ms = simulated
  time), sent to every peer and ``--out`` target in one datagram.
- Commands: SET_ACTUATOR_CONTROL_TARGET group 0 (quadftc.common.mavlink.conventions); COMMAND_LONG and
  COMMAND_INT, each answered by a COMMAND_ACK: ARM_DISARM, SET_MESSAGE_INTERVAL, REQUEST_MESSAGE,
  REQUEST_AUTOPILOT_CAPABILITIES, INJECT_FAILURE, PREFLIGHT_REBOOT_SHUTDOWN (a reboot: a fresh start
  in the same process, see :meth:`VehicleServer.cmd_reboot`); anything else UNSUPPORTED.
- Parameters: the PARAM protocol over every fault and the airframe limits; a change is
  broadcast to all peers as PARAM_VALUE.
- Routing: a message not addressed to this vehicle (no target, target 0, another system, or
  another component of this system) is forwarded to every other peer, as an autopilot does, and
  handled only if its target is 0 or this vehicle (system and component); never forwarded: one
  that claims the vehicle's own (system, component), or ids another live peer uses (a spoof:
  counted).
- Lockstep: publish a sample, wait for the command whose time_usec echoes it, step, repeat. An
  unanswered sample is re-sent after ``resend_interval`` s of wall time, then at doubling
  intervals up to RESEND_MAX, so a lost datagram costs milliseconds and an idle vehicle stays
  quiet. A sample the vehicle itself loses (a sensor dropout, a SIM_LINK_* loss) holds the last
  command for its step at once; once no sample has gone out for ``resend_interval`` of simulated
  time (:meth:`VehicleServer.link_silent`), each lost sample is waited for like an unanswered
  one, for ``resend_interval`` of wall time: a link that loses everything is a real link's
  silence, never a vehicle racing through its samples (paced, it waits for the pace, as after an
  answer). With ``speed`` X the steps are paced: the sample of simulated time t never leaves before
  (wall time at the start) + t / X, and the physics stays exactly that of unpaced lockstep.
- Real time: step on the wall clock, hold the last command; a watchdog applies the failsafe when
  commands stop (watching from the first command). At most RECEIVE_BATCH datagrams are handled
  per wake-up, and the clock is looked at after each batch.
- The vehicle's own events (sim_vehicle.ground, sim_vehicle.vehicle): a touchdown is reported by
  STATUSTEXT; a crash or a divergence by a STATUSTEXT of severity EMERGENCY, the heartbeat's
  system_status and the stats, and it disarms the vehicle. Arming again clears them.
"""

from __future__ import annotations

import copy
import heapq
import json
import math
import select
import socket
import sys
import time
import traceback
from dataclasses import dataclass

from quadftc.common.failures import FailureRefused, failure_params
from quadftc.common.mavlink import conventions as conv
from quadftc.common.mavlink.codec import (MAX_DATAGRAM, PROTECTED, DatagramParser, HotFrames, SigningStore, mavlink,
                                 signing_state, spin_receive, udp_socket)
from quadftc.common.mavlink.tlog import TlogWriter
from sim_vehicle.failsafe import land_command
from sim_vehicle.linkfault import LinkFault
from sim_vehicle.parameters import Parameters, enum_param, integer_param
from sim_vehicle.peers import TELEMETRY_IDS, Peer, Routing
from sim_vehicle.telemetry import Telemetry
from sim_vehicle.timesync import on_timesync
from sim_vehicle.vehicle import Vehicle

FAILSAFE_ACTIONS = ("land", "cut", "hold")
LATENCY_BINS = 20000  #: 10 us bins up to 200 ms (the last bin holds everything slower)
RESEND_FIRST = 0.005  #: s, lockstep: first re-send of an unanswered sample (what a lost datagram costs)
RESEND_MAX = 0.2  #: s, the re-send interval doubles up to this while nothing answers
RECEIVE_BATCH = 32  #: datagrams handled per turn of the real-time loop: a flood cannot stall the physics
PACE_SLACK = 0.05  #: s, paced lockstep: a lag the vehicle catches up; behind by more, it re-anchors the pace
FORCE_DISARM = 21196.0  #: MAV_CMD_COMPONENT_ARM_DISARM param2 that disarms in flight (as PX4)
COMMAND = mavlink.MAVLink_set_actuator_control_target_message
#: requests the vehicle answers (PARAM_VALUE, COMMAND_ACK, STATUSTEXT): paid from the sender's budget
ANSWERED = frozenset({mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
                      mavlink.MAVLINK_MSG_ID_PARAM_SET, mavlink.MAVLINK_MSG_ID_COMMAND_LONG,
                      mavlink.MAVLINK_MSG_ID_COMMAND_INT, mavlink.MAVLINK_MSG_ID_TIMESYNC})
COMMAND_FRAME = {COMMAND.id: COMMAND}

MAX_MESSAGE_ID = (1 << 24) - 1  #: MAVLink 2 message ids have 24 bits
MAX_BOOT_MS = (1 << 32) - 1  #: time_boot_ms is 32 bits: the simulated clock ends at 49.7 days, and so does the vehicle


@dataclass
class Counters:
    """What the server saw and did; printed as JSON on exit."""

    datagrams: int = 0
    messages: int = 0
    bad_frames: int = 0
    unknown_ids: int = 0
    ignored: int = 0
    timesync_answers: int = 0  #: TIMESYNC requests answered (sim_vehicle.timesync)
    bad_commands: int = 0
    stale_commands: int = 0
    commands_applied: int = 0
    param_sets: int = 0
    param_rejected: int = 0
    command_acks: int = 0
    forwarded: int = 0
    forward_dropped: int = 0  #: messages not routed because their sender exceeded FORWARD_RATE
    requests_dropped: int = 0  #: requests not handled: their sender had spent its REPLY_RATE budget
    replies_dropped: int = 0  #: answer frames not sent (a parameter list cut short by the budget)
    telemetry_dropped: int = 0  #: samples not sent to an unsigned peer of a signed vehicle (its budget)
    peers_evicted: int = 0  #: peers dropped to make room for a new one (unsigned, heard from longest ago)
    spoofed_ids: int = 0  #: messages not routed: they claim the vehicle's ids or another live peer's
    failsafes: int = 0
    samples: int = 0
    deadline_misses: int = 0
    peers_refused: int = 0
    refused_sysid: int = 0  #: protected messages from a system id outside the allow-list
    bad_signatures: int = 0  #: signed frames with a wrong signature (dropped)
    bad_values: int = 0  #: commands with NaN or out-of-range parameters (DENIED)
    command_failures: int = 0  #: commands whose handler failed unexpectedly (a bug: FAILED, traceback on stderr)
    handler_failures: int = 0  #: other messages whose handler failed (the first traceback on stderr)
    other_components: int = 0  #: messages for another component of this system: routed, not handled
    link_lost_down: int = 0  #: samples a link fault lost
    link_lost_up: int = 0  #: commands a link fault lost
    lost_sample_waits: int = 0  #: lockstep: lost samples waited for, the link silent for a re-send interval
    link_duplicated: int = 0
    touchdowns: int = 0  #: contacts with the ground of an airborne vehicle (crashes included)
    crashes: int = 0  #: touchdowns beyond the crash speed or tilt
    divergences: int = 0  #: times the vehicle's state diverged (and was reset)


class VehicleServer(Routing, Telemetry, Parameters):
    """MAVLink hub around a :class:`Vehicle`: its peers and routing (sim_vehicle.peers), telemetry
    (sim_vehicle.telemetry) and parameters (sim_vehicle.parameters), with the physics, the
    commands and the main loop here."""

    def __init__(self, vehicle: Vehicle, listen=("127.0.0.1", 14560), outs=(), mode: str = "lockstep",
                 telemetry_rate: float = 1000.0, armed: bool = False, failsafe: str = "land",
                 failsafe_timeout: float = 0.5, tlog_path=None, resend_interval: float = RESEND_FIRST,
                 system: int = 1, component: int = 1, key: bytes | None = None, allow_sysids=None,
                 signing_store: SigningStore | None = None, speed: float | None = None):
        if mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be lockstep or realtime, got {mode!r}")
        if speed is not None and (mode != "lockstep" or not 0.0 < speed < math.inf):
            raise ValueError("speed paces lockstep and must be a positive number (real time always runs at 1)")
        if failsafe not in FAILSAFE_ACTIONS:
            raise ValueError(f"failsafe must be one of {', '.join(FAILSAFE_ACTIONS)}, got {failsafe!r}")
        rate = 1.0 / vehicle.dt
        if not (0 < telemetry_rate <= min(rate, conv.MAX_SAMPLE_RATE)):
            raise ValueError(f"telemetry rate must lie in (0, {min(rate, conv.MAX_SAMPLE_RATE):g}] Hz: at most the physics "
                             f"rate and {conv.MAX_SAMPLE_RATE:g} Hz (time_boot_ms resolution)")
        self.mode, self.rate = mode, rate
        self.steps_per_sample = max(1, int(round(rate / telemetry_rate)))
        self.failsafe, self.failsafe_timeout = failsafe, failsafe_timeout
        self.resend_interval = resend_interval
        self.speed = speed  #: paced lockstep: simulated seconds per wall second at most (None: unpaced)
        self.system, self.component = system, component
        self.key = key
        #: the clock and the streams' last timestamps survive a restart (saved each second and at exit)
        self.signing_store = signing_store if key else None
        self.allow_sysids = frozenset(allow_sysids) if allow_sysids else None
        self.sock = udp_socket(*listen)
        self.poller = select.poll()  #: lockstep waits on this (to the millisecond; SO_RCVTIMEO is coarser)
        self.poller.register(self.sock, select.POLLIN)
        self.address = self.sock.getsockname()
        self.outs = tuple(outs)
        self.tlog_path = tlog_path
        self.tlog = None
        self.armed_at_boot = armed
        #: the vehicle as it starts, never stepped: a reboot flies a copy of it
        self.pristine_vehicle = copy.deepcopy(vehicle)
        self.rebootable = True  #: MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN allowed (not while --px4-sim or --ardupilot-json steps it)
        self.reboot_requested = False  #: cmd_reboot accepted: reboot once its COMMAND_ACK is sent
        #: lockstep: stop when no command came for this many s of wall time, 0 never (--idle-timeout);
        #: ``idled`` tells that this is why run() returned
        self.idle_timeout = 0.0
        self.idled = False
        #: lockstep: s to watch for the command without sleeping before blocking (--spin-us; 0: block at once)
        self.spin = 0.0
        self.running = True
        self.signing_save_warned = False
        self.boot(vehicle)

    def boot(self, vehicle: Vehicle) -> None:
        """Every state a flight changes, as a fresh start has it: the vehicle (its faults, clock,
        ground and random streams), parameters, link faults, peers, counters, signing state, tlog,
        sample and lockstep state. The constructor and a reboot (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN) call it."""
        self.vehicle, self.armed = vehicle, self.armed_at_boot
        #: wall times of the start or the last reboot (the idle timeout's origin), of the next
        #: heartbeat (1 Hz, the first as soon as there is a peer) and of the next real-time tick:
        #: set by start_serving
        self.boot_wall = self.next_beat = self.next_tick = math.inf
        self.resend_wait = self.resend_interval  #: lockstep: s from the last (re-)send of a sample to the next re-send
        self.pace_anchor = None  #: (wall s, simulated s) the pace counts from; moved on after a stall
        self.flight_start = self.last_step_wall = None  #: (wall s, simulated s) of the first step; wall s of the last
        #: with a key: PARAM_SET, COMMAND_* and actuator commands only when signed (replays refused);
        #: heartbeats and other read-only traffic may stay unsigned. One state for all peers, both
        #: ways: one stream table, and one clock that signs what every peer receives
        key = self.key
        self.signing = signing_state(key, accept_unsigned=lambda msg_id: msg_id not in PROTECTED) if key else None
        if self.signing_store is not None:
            self.signing_store.load(self.signing)
        self.peers: dict[tuple, Peer] = {}
        self.id_owners: dict[tuple, tuple] = {}  #: (system, component) -> address of the peer that uses it
        for host_port in self.outs:
            self.peers[host_port] = self._new_peer(host_port, pinned=True)
        self.counters = Counters()
        self.tlog = TlogWriter(self.tlog_path) if self.tlog_path else None
        af = vehicle.airframe
        self.limits = (af.thrust_max, *af.torque_max)
        self.params = conv.default_values()
        self.params.update({"QF_THR_MIN": af.thrust_min, "QF_THR_MAX": af.thrust_max, "QF_TRQ_ROLL": af.torque_max[0],
                            "QF_TRQ_PITCH": af.torque_max[1], "QF_TRQ_YAW": af.torque_max[2], "QF_RATE_HZ": self.rate,
                            "QF_TLM_HZ": self.rate / self.steps_per_sample})
        self.group_faults: dict[str, tuple] = {}
        self.link = LinkFault()
        self.pending: list = []  #: delayed commands: heap of (simulated time due, order, U1..U4)
        self.measurement = [0.0] * 12
        self.ned = [0.0] * 12
        self._sample_frames = [None, None, None]  #: publish_sample: the frames of a sample the tlog keeps
        self.sample_ms = -1  #: time_boot_ms of the last published sample
        self.awaiting = False  #: lockstep: the last sample still waits for its command
        self.sample_lost = False  #: the last sample was lost (a sensor dropout or the link): nothing will answer it
        self.sent_ms = 0  #: time_boot_ms of the last sample that went out (lockstep: how long the link has been silent)
        self.last_publish_wall = 0.0
        self.publish_wall: dict[int, float] = {}  #: sample ms -> wall time it left (latency, real time)
        self.latency_hist = [0] * LATENCY_BINS  #: command latency histogram, 10 us bins (fixed memory)
        self.last_command_wall = None
        self.in_failsafe = False
        self.touchdowns_seen = vehicle.touchdowns
        self.divergences_seen = vehicle.divergences
        self.first_crash = None  #: the first crash (sim_vehicle.ground.Touchdown), for the stats
        self.first_divergence = None  #: (time s, reason) of the first divergence, for the stats
        #: the peer whose datagram is being handled pays for every frame sent meanwhile (None: a key
        #: holder, or the vehicle's own traffic: not limited)
        self.payer: Peer | None = None
        #: bytes of a whole parameter list to one peer: a PARAM_REQUEST_LIST is handled only when its
        #: sender's budget holds all of it (a list cut short is of no use to anyone)
        self.list_cost = len(conv.PARAMS) * (len(self.param_value(conv.PARAMS[0].name).pack(
            mavlink.MAVLink(None, self.system, self.component))) + (13 if key else 0))

    # -- physics ----------------------------------------------------------------------------------

    def advance(self, publish: bool = True) -> None:
        """Step the physics to the next sample instant and publish it (``publish`` False: step only,
        for a simulator side that sends the UDP telemetry at a lower rate than it steps)."""
        v = self.vehicle
        if round((v.t + v.dt * self.steps_per_sample) * 1000.0) > MAX_BOOT_MS:
            self.end_of_clock()
            return
        if self.flight_start is None:
            self.flight_start = (time.monotonic(), v.t)
        if not self.armed:
            v.set_command(0.0, 0.0, 0.0, 0.0)
        for _ in range(self.steps_per_sample):
            pending = self.pending
            while pending and pending[0][0] <= v.t + 1e-9:
                _, _, u = heapq.heappop(pending)
                if self.armed:
                    v.set_command(*u)
            v.step()
        self.watch_vehicle()
        if publish:
            self.publish_sample()
        self.last_step_wall = self.last_publish_wall if publish else time.monotonic()

    def end_of_clock(self) -> None:
        """The next sample's time_boot_ms would not fit its 32 bits: stop (:meth:`stop`; the
        stats follow as on any exit), saying why once, by STATUSTEXT and on stderr."""
        if self.running:
            text = f"clock at its end ({MAX_BOOT_MS / 1000.0:.0f} s): stopped"
            self.send_statustext(text, mavlink.MAV_SEVERITY_CRITICAL)
            print(f"sim-vehicle: simulated {text} (time_boot_ms has 32 bits)", file=sys.stderr, flush=True)
        self.stop()

    def pace_wait(self, now: float) -> float:
        """Lockstep: wall seconds until the next sample may be published (<= 0: now).

        Paced, the sample of simulated time t leaves no earlier than wall + (t - t_anchor) / speed
        from the anchor (wall, t_anchor). A lag up to PACE_SLACK is caught up; after a longer stall
        (the controller connected late, the machine was busy) the pace counts from now instead, so
        the vehicle never races to make up lost time: a loaded machine slows the flight down.
        """
        if self.speed is None:
            return 0.0
        v = self.vehicle
        tick = v.dt * self.steps_per_sample
        if self.pace_anchor is not None:
            wall, t = self.pace_anchor
            due = wall + (v.t + tick - t) / self.speed
            if now - due <= PACE_SLACK:
                return due - now
        self.pace_anchor = (now, v.t)
        if self.flight_start is None:
            self.flight_start = self.pace_anchor  # the pace and the real-time factor count from here
        return tick / self.speed

    def watch_vehicle(self) -> None:
        """Report what the last steps did to the vehicle (a touchdown, a crash, a divergence) and
        disarm it after a crash, a divergence, or the land failsafe's touchdown. The vehicle's own
        news: charged to no peer's reply budget, whichever command made it step."""
        v = self.vehicle
        if v.divergences == self.divergences_seen and v.touchdowns == self.touchdowns_seen and not self.in_failsafe:
            return  # nothing happened (every step of a flight)
        payer, self.payer = self.payer, None
        try:
            self._report_vehicle()
        finally:
            self.payer = payer

    def _report_vehicle(self) -> None:
        v = self.vehicle
        if v.divergences != self.divergences_seen:
            self.divergences_seen = v.divergences
            self.counters.divergences += 1
            self.first_divergence = self.first_divergence or (v.divergence_time, v.divergence_reason)
            self._emergency(f"diverged at {v.divergence_time:.2f} s: {v.divergence_reason}",
                            "reset at rest, disarmed: arm to fly again")
        if v.touchdowns != self.touchdowns_seen:
            self.touchdowns_seen = v.touchdowns
            touchdown = v.last_touchdown
            self.counters.touchdowns += 1
            if touchdown.crashed:
                self.counters.crashes += 1
                self.first_crash = self.first_crash or touchdown
                self._emergency(f"crashed: touchdown {touchdown.speed:.2f} m/s at {touchdown.t:.2f} s",
                                "motors stopped, disarmed: arm to fly again")
            else:
                self.send_statustext(f"touchdown at {touchdown.speed:.2f} m/s")
        if self.in_failsafe and self.failsafe == "land" and v.landed and self.armed:
            self.set_armed(False, "failsafe land: on the ground, disarmed")

    def _emergency(self, what: str, then: str) -> None:
        self.send_statustext(what, mavlink.MAV_SEVERITY_EMERGENCY)
        self.set_armed(False, then)

    def set_armed(self, arm: bool, text: str) -> None:
        """Arm or disarm, saying ``text``; arming clears a crash or a divergence, disarming a failsafe."""
        self.armed = arm
        if arm:
            self.vehicle.restart()
        else:
            self.in_failsafe = False
        self.send_statustext(text)
        self.heartbeat()

    def apply_failsafe(self) -> None:
        if self.failsafe == "land":
            self.vehicle.set_command(*land_command(self.vehicle))
        elif self.failsafe == "cut":
            self.vehicle.set_command(0.0, 0.0, 0.0, 0.0)

    # -- receiving --------------------------------------------------------------------------------

    def receive(self, block: bool, limit: int = RECEIVE_BATCH) -> None:
        """Handle incoming datagrams: with ``block``, the next one (waiting at most RECEIVE_SLICE);
        without, those already queued, at most ``limit``."""
        flags = 0 if block else socket.MSG_DONTWAIT
        for _ in range(1 if block else limit):
            try:
                data, address = self.sock.recvfrom(MAX_DATAGRAM, flags)
            except (BlockingIOError, InterruptedError, socket.timeout):
                return
            except OSError:
                return  # e.g. ICMP port unreachable reported on the socket
            self.handle_datagram(data, address)

    def handle_datagram(self, data: bytes, address) -> None:
        """One datagram from ``address``: a known peer's command on the fast path, anything else
        parsed, its sender admitted as a peer (or refused), its messages dispatched."""
        self.counters.datagrams += 1
        peer = self.peers.get(address)
        if peer is not None and self.signing is None and self._hot_command(data, address, peer):
            return
        parser = peer.parser if peer else DatagramParser(signing=self.signing)
        messages = parser.parse(data)
        self.counters.bad_frames += parser.bad
        self.counters.unknown_ids += parser.unknown
        self.counters.bad_signatures += parser.bad_signatures
        parser.bad = parser.unknown = parser.bad_signatures = 0
        lag, parser.refused_lag = parser.refused_lag, None
        if not messages and lag is None:
            return
        new = peer is None
        if new:
            peer = self._admit(address, parser, any(msg.get_signed() for msg in messages))
            if peer is None:
                self.counters.peers_refused += 1
                return
        peer.last_rx = time.monotonic()
        peer.sending.level(peer.last_rx)
        try:
            self.payer = None if peer.signed else peer
            if new:
                self.send_statustext(f"new peer {address[0]}:{address[1]}")
            if lag is not None:
                self._tell_lag(peer, lag)
            for msg in messages:
                self.counters.messages += 1
                if msg.get_signed() and not peer.signed:
                    peer.signed, self.payer = True, None
                if self.tlog:
                    self.tlog.write(msg.get_msgbuf())
                self.dispatch(msg, address)
                if self.reboot_requested:  # what follows in this datagram was meant for the old boot
                    break
        finally:
            self.payer = None
        if self.reboot_requested:  # its COMMAND_ACK is out
            self.reboot_requested = False
            self.reboot()

    def _hot_command(self, data: bytes, address, peer: Peer) -> bool:
        """The control loop's fast path: a datagram that is exactly one SET_ACTUATOR_CONTROL_TARGET
        for this vehicle. Returns False to leave anything else to the general path."""
        frames = HotFrames.unpack(data, COMMAND_FRAME)
        if frames is None or len(frames) != 1:
            return False
        values = frames[0][1]
        if (values[10] != self.system or values[11] not in (0, self.component)
                or (self.allow_sysids is not None and data[5] not in self.allow_sysids)):
            return False  # not for us, or from a system id the general path must refuse
        peer.last_rx = time.monotonic()
        self.counters.messages += 1
        if self.tlog:
            self.tlog.write(data)
        self.apply_command(values[0], values[9], values[1:9])
        return True

    def dispatch(self, msg, address) -> None:
        """Route ``msg`` from ``address`` and handle it if it is for this vehicle: target system 0
        or ours, and target component 0 or ours (MAVLink's routing rules; a message for another
        component of our system, the controller's 191 say, is routed only). A handler that fails
        (a bug, a value no frame can carry) is counted and reported; the vehicle serves on."""
        target = getattr(msg, "target_system", 0)
        component = getattr(msg, "target_component", 0)
        ours = target in (0, self.system)
        if (target != self.system or component not in (0, self.component)) and len(self.peers) > 1:
            self.route(msg, address)
        if not ours:
            return
        if component not in (0, self.component):
            self.counters.other_components += 1
            return
        handler = self.HANDLERS.get(msg.get_msgId())
        if handler is None:
            self.counters.ignored += 1
            return
        if msg.get_msgId() in ANSWERED and self.payer is not None and self.payer.sending.tokens < (
                self.list_cost if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST else 1.0):
            self.counters.requests_dropped += 1  # its answers would not fit its budget: not worth handling
            return
        if self.allow_sysids is not None and msg.get_msgId() in PROTECTED and msg.get_srcSystem() not in self.allow_sysids:
            self.counters.refused_sysid += 1
            if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
                self.ack(msg, mavlink.MAV_RESULT_DENIED, address)
            elif msg.get_type() == "PARAM_SET":
                self.send_statustext(f"system {msg.get_srcSystem()} may not set parameters",
                                     mavlink.MAV_SEVERITY_WARNING, address)
                if msg.param_id in self.params:
                    self.send_msg(self.param_value(msg.param_id), address)  # the unchanged value: refused
            return
        try:
            handler(self, msg, address)
        except Exception:  # e.g. an airframe limit beyond float32 in a PARAM_VALUE: OverflowError
            self.counters.handler_failures += 1
            if self.counters.handler_failures == 1:  # the first: a flood must not fill stderr
                print(f"sim-vehicle: handling {msg.get_type()} failed (counted as handler_failures, "
                      "serving on):", file=sys.stderr)
                traceback.print_exc(file=sys.stderr)

    def on_actuator_target(self, msg, address) -> None:
        """A command must name this vehicle: MAVLink 2 truncates trailing zero bytes, so an all-zero
        payload (target 0, time 0: a cut-short or empty frame) would otherwise read as motors off."""
        if msg.target_system != self.system:
            self.counters.bad_commands += 1
            return
        self.apply_command(msg.time_usec, msg.group_mlx, msg.controls)

    def apply_command(self, time_usec: int, group: int, controls) -> None:
        """A group-0 command (normalised controls) answering the sample of ``time_usec``."""
        if group != conv.CONTROL_GROUP or not math.isfinite(controls[0] + controls[1] + controls[2] + controls[3]):
            self.counters.bad_commands += 1
            return
        now = time.monotonic()
        if self.mode == "lockstep":
            if not self.awaiting or time_usec != self.sample_ms * 1000:
                self.counters.stale_commands += 1  # a late or repeated answer: that sample is done
                return
        else:
            if time_usec > self.sample_ms * 1000:  # it cannot answer a sample not yet sent
                self.counters.bad_commands += 1
                return
            sent = self.publish_wall.get(time_usec // 1000)
            if sent is not None:
                self.latency_hist[min(int((now - sent) * 1e5), LATENCY_BINS - 1)] += 1
        if self.in_failsafe:
            self.in_failsafe = False
            self.send_statustext("commands resumed: failsafe cleared")
        self.last_command_wall = now
        if self.link.active and self.link.lost("up"):
            self.counters.link_lost_up += 1  # dropped: the last command holds
        else:
            self.hold_command(conv.denormalise_controls(controls, self.limits))
        if self.mode == "lockstep":
            self.awaiting = False
            if self.speed is None:
                self.advance()  # unpaced: straight on; paced, the run loop steps when the pace allows

    def hold_command(self, u) -> None:
        """Give the vehicle the command U1..U4 (N, N m) through the link's latency (SIM_LINK_DELAY +
        jitter of simulated time): at once, or queued until it is due. A command due at once while
        others are queued is queued too, so that commands act in the order of their due times, of
        two due together the later, whatever the latency was when each was sent (a change of the
        link's delay does not drop the commands in flight)."""
        self.counters.commands_applied += 1
        delay = self.link.latency() if self.link.active else 0.0
        if delay > 0.0 or self.pending:
            heapq.heappush(self.pending, (self.vehicle.t + delay, self.counters.commands_applied, u))
        elif self.armed:
            self.vehicle.set_command(*u)

    # -- commands ---------------------------------------------------------------------------------

    def ack(self, msg, result: int, address) -> None:
        self.counters.command_acks += 1
        self.send_msg(mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                          msg.get_srcComponent()), address)

    def on_command(self, msg, address) -> None:
        handler = self.COMMANDS.get(msg.command)
        try:
            result = handler(self, msg, address) if handler else mavlink.MAV_RESULT_UNSUPPORTED
        except (ValueError, OverflowError):  # NaN, a fraction or out of range where an integer is due
            self.counters.bad_values += 1
            result = mavlink.MAV_RESULT_DENIED
        except Exception:  # a bug in a handler must not take the vehicle down: FAILED, counted, reported
            self.counters.command_failures += 1
            traceback.print_exc(file=sys.stderr)
            result = mavlink.MAV_RESULT_FAILED
        self.ack(msg, result, address)

    def cmd_arm(self, msg, address) -> int:
        arm = integer_param(msg.param1, 0, 1) == 1  # another value, NaN or inf: DENIED, bad_values
        if not arm and self.armed and not self.vehicle.landed and msg.param2 != FORCE_DISARM:
            self.send_statustext("disarm refused: not landed (param2 21196 forces)", mavlink.MAV_SEVERITY_WARNING,
                                 address)
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if arm and self.vehicle.halted:
            self.set_armed(True, "armed: crash or divergence cleared")
        elif arm != self.armed:
            self.set_armed(arm, "armed" if arm else "disarmed")
        return mavlink.MAV_RESULT_ACCEPTED

    def cmd_message_interval(self, msg, address) -> int:
        mid, interval = integer_param(msg.param1, 0, MAX_MESSAGE_ID), msg.param2
        if mid not in TELEMETRY_IDS:
            return mavlink.MAV_RESULT_UNSUPPORTED
        if not math.isfinite(interval):
            return mavlink.MAV_RESULT_DENIED
        decimation = self.peers[address].decimation
        period = 1.0 / self.params["QF_TLM_HZ"]  # s of simulated time between samples (a simulator side may set it)
        if interval == -1:
            decimation[mid] = 1 << 62
        elif interval == 0:
            decimation[mid] = 1
        elif interval > 0:
            decimation[mid] = max(1, int(round(interval * 1e-6 / period)))
        else:
            return mavlink.MAV_RESULT_DENIED
        return mavlink.MAV_RESULT_ACCEPTED

    def autopilot_version(self):
        return mavlink.MAVLink_autopilot_version_message(
            mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT, (0 << 24) | (1 << 16), 0, 0, 0,
            b"quadftc\0", b"\0" * 8, b"\0" * 8, 0, 0, 0, [0] * 18)

    def cmd_request_message(self, msg, address) -> int:
        mid = (integer_param(msg.param1, 0, MAX_MESSAGE_ID) if msg.command == mavlink.MAV_CMD_REQUEST_MESSAGE
               else mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        if mid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            reply = self.autopilot_version()
        elif mid == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            reply = mavlink.MAVLink_home_position_message(0, 0, 0, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0)
        elif mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            self.heartbeat()
            return mavlink.MAV_RESULT_ACCEPTED
        elif mid in TELEMETRY_IDS:
            if not self.counters.samples:  # none has gone out yet (e.g. --px4-sim before its autopilot's first step)
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            reply = self.sample_message(mid)  # the last sample, to the requester alone, whatever its rates
        else:
            return mavlink.MAV_RESULT_UNSUPPORTED
        self.send_msg(reply, address)
        return mavlink.MAV_RESULT_ACCEPTED

    def cmd_inject_failure(self, msg, address) -> int:
        """MAV_CMD_INJECT_FAILURE as SIM_* parameter changes (quadftc.common.failures)."""
        unit, kind = enum_param(msg.param1, "FAILURE_UNIT"), enum_param(msg.param2, "FAILURE_TYPE")
        instance = integer_param(msg.param3, 0, 255)
        try:
            changes = failure_params(unit, kind, instance, self.vehicle.t)
        except FailureRefused as refused:
            return refused.result
        if self.set_params(changes):
            return mavlink.MAV_RESULT_FAILED
        self.send_statustext(f"failure injected: unit {unit} type {kind} instance {instance}")
        return mavlink.MAV_RESULT_ACCEPTED

    def cmd_reboot(self, msg, address) -> int:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN param1 = 1: start again exactly as this process started.

        Nothing is kept (no parameter is persistent), so the vehicle is then what a fresh start with
        the same command line is: parameters at their defaults, no faults, t = 0, the random streams
        at their seeds, no peers but the ``--out`` targets, the counters at zero, at rest where it
        started, armed only with ``--armed``. As a landed autopilot only, unless param6 is
        REBOOT_SHUTDOWN_CONDITIONS_FORCE (20190226): armed and in the air it is TEMPORARILY_REJECTED.
        The boot that ends prints its ``stats:`` line on stdout and closes its tlog; the COMMAND_ACK
        (ACCEPTED) goes out before the reboot, as ArduPilot's does, and the new boot writes a new
        tlog at the same path (move the old one away first to keep it). Other actions are UNSUPPORTED.
        """
        if msg.param1 != mavlink.REBOOT_SHUTDOWN_ACTION_REBOOT or msg.param2 or msg.param3 or not self.rebootable:
            return mavlink.MAV_RESULT_UNSUPPORTED
        param6 = msg.y if msg.get_type() == "COMMAND_INT" else msg.param6  # COMMAND_INT: params 5-7 are x, y, z
        forced = param6 == mavlink.REBOOT_SHUTDOWN_CONDITIONS_FORCE
        if self.armed and not self.vehicle.landed and not forced:
            self.send_statustext("reboot refused: armed in the air (param6 20190226 forces)",
                                 mavlink.MAV_SEVERITY_WARNING, address)
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        self.reboot_requested = True
        return mavlink.MAV_RESULT_ACCEPTED

    def reboot(self) -> None:
        """End this boot (its tlog closed, then its stats on stdout) and start a fresh one
        (cmd_reboot). Whoever waits for the stats line finds the boot's tlog whole: its last
        records were still in the writer's buffer for up to a flush interval before."""
        self._save_signing(now=True)
        if self.tlog:
            self.tlog.close()
        print(f"stats: {self.stats_json()}", flush=True)
        self.boot(copy.deepcopy(self.pristine_vehicle))
        self.start_serving()

    HANDLERS = {
        mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET: on_actuator_target,
        mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: Parameters.on_param_request_list,
        mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ: Parameters.on_param_request_read,
        mavlink.MAVLINK_MSG_ID_PARAM_SET: Parameters.on_param_set,
        mavlink.MAVLINK_MSG_ID_COMMAND_LONG: on_command,
        mavlink.MAVLINK_MSG_ID_COMMAND_INT: on_command,
        mavlink.MAVLINK_MSG_ID_TIMESYNC: on_timesync,
    }
    COMMANDS = {
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM: cmd_arm,
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: cmd_message_interval,
        mavlink.MAV_CMD_REQUEST_MESSAGE: cmd_request_message,
        mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: cmd_request_message,
        mavlink.MAV_CMD_INJECT_FAILURE: cmd_inject_failure,
        mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: cmd_reboot,
    }

    # -- main loop --------------------------------------------------------------------------------

    def _housekeeping(self, now: float) -> None:
        self.heartbeat()
        self._save_signing()
        self.expire_peers(now)

    def clock(self) -> float:
        """The vehicle's clock now, s of simulated time: the last step's time, and in real time the
        wall time since that step was due on top (at most one tick: a late step holds the clock)."""
        t = self.vehicle.t
        if self.mode != "realtime":
            return t
        tick = self.vehicle.dt * self.steps_per_sample
        return t + min(max(time.monotonic() - (self.next_tick - tick), 0.0), tick)  # next_tick: the step after

    def link_silent(self) -> bool:
        """Lockstep: no sample has gone out for a re-send interval of simulated time, so a lost
        sample is waited for (one re-send interval of wall time, as a sample that arrived nowhere)
        instead of stepped through at once. A short run of losses costs no wall time; a link
        that loses everything paces the vehicle at one sample per re-send interval."""
        return self.sample_ms - self.sent_ms >= self.resend_interval * 1000.0

    def run(self, until_sim_time: float = math.inf) -> None:
        """Serve until :meth:`stop`, or until the simulated time reaches ``until_sim_time`` s."""
        self.start_serving()
        tick = self.vehicle.dt * self.steps_per_sample
        try:
            while self.running and self.vehicle.t < until_sim_time:
                now = time.monotonic()
                beat = self.next_beat if self.peers else math.inf  # a boot's first heartbeat waits for a peer
                if now >= beat:
                    self._housekeeping(now)
                    self.next_beat = beat = now + 1.0
                if self.mode == "lockstep":
                    if self.idle_timeout and now - (self.last_command_wall or self.boot_wall) > self.idle_timeout:
                        self.idled = True  # no controller: nobody will ever answer (an orphan)
                        break
                    if self.awaiting:  # wait for the command, re-sending the sample when it is late
                        wait = self.last_publish_wall + self.resend_wait - now
                        if wait <= 0.0:
                            self.resend_sample()
                            self.resend_wait = wait = min(2.0 * self.resend_wait, RESEND_MAX)
                        received = spin_receive(self.sock, min(self.spin, wait)) if self.spin else None
                        if received is not None:
                            self.handle_datagram(*received)
                        elif self.poller.poll(wait * 1000.0):
                            self.receive(block=True)
                    else:  # answered, or the sample was lost: step, as soon as the pace allows
                        wait = self.pace_wait(now)
                        silent = self.sample_lost and self.speed is None and self.link_silent()
                        if silent:  # (paced: the pace is the wait)
                            wait = self.last_publish_wall + self.resend_wait - now
                        if wait <= 0.0 and self.poller.poll(0.0):
                            self.receive(block=False)  # still hear what came before stepping
                        elif wait <= 0.0:
                            self.counters.lost_sample_waits += silent
                            self.advance()
                        elif self.poller.poll(min(wait, beat - now) * 1000.0):
                            self.receive(block=False)
                else:
                    if now >= self.next_tick:
                        late = now - self.next_tick
                        if late > tick:
                            self.counters.deadline_misses += 1
                            if late > 0.1:
                                self.next_tick = now  # resynchronise after a long stall
                        self.watchdog(now)
                        self.advance()
                        self.next_tick += tick
                    timeout = min(beat, self.next_tick) - time.monotonic()
                    if select.select([self.sock], [], [], max(timeout, 0.0))[0]:
                        self.receive(block=False)
        finally:
            self.close()

    def start_serving(self) -> None:
        """The first moments of a boot: the clocks of the heartbeat, the idle timeout and the real-time
        ticks start now, and the sample of t = 0 is published (to the ``outs`` targets: no one else
        is a peer yet)."""
        self.boot_wall = self.next_beat = time.monotonic()
        self.next_tick = self.boot_wall + self.vehicle.dt * self.steps_per_sample
        self.publish_sample()

    def watchdog(self, now: float) -> None:
        """Real time: armed, and no command for ``failsafe_timeout`` s since the last one: the
        failsafe (``hold`` keeps the last command, and says so like the others). It watches from
        the first command on: armed and never commanded, the vehicle holds its initial command
        (hover thrust), the stand MAVSDK or QGC users watch without a controller."""
        if not self.armed or self.last_command_wall is None:
            return
        if now - self.last_command_wall > self.failsafe_timeout:
            if not self.in_failsafe:
                self.in_failsafe = True
                self.counters.failsafes += 1
                self.send_statustext(f"failsafe: no command for {self.failsafe_timeout:g} s, {self.failsafe}",
                                     mavlink.MAV_SEVERITY_CRITICAL)
            self.apply_failsafe()

    def stop(self) -> None:
        self.running = False

    def _save_signing(self, now: bool = False) -> None:
        """Keep the signing state (``now``: wait for it; else in the background); warn once if it fails."""
        store = self.signing_store
        if store is None:
            return
        if now:
            store.save(self.signing)
        else:
            store.save_in_background(self.signing)
        if store.failed and not self.signing_save_warned:
            self.signing_save_warned = True
            print(f"sim-vehicle: {store.failed}: a restart would accept replays of the last minute", file=sys.stderr,
                  flush=True)

    def close(self) -> None:
        self._save_signing(now=True)
        if self.tlog:
            self.tlog.close()
        self.sock.close()

    def stats(self) -> dict:
        out = dict(self.counters.__dict__)
        if self.signing is not None:
            out.update(signed_ok=self.signing.goodsig_count, replays=self.signing.badsig_count,
                       refused_unsigned=self.signing.reject_count)
        v = self.vehicle
        out["sim_time"] = v.t
        if self.speed is not None:
            out["speed"] = self.speed
        if self.flight_start is not None and self.last_step_wall is not None:
            wall, t = self.flight_start
            if self.last_step_wall > wall:  # simulated seconds per wall second while stepping
                out["real_time_factor"] = round((v.t - t) / (self.last_step_wall - wall), 4)
        out["peers"] = len(self.peers)
        if self.tlog is not None:  # what a disk that failed cost the log: records lost, and why ('' while it writes)
            out["tlog_dropped"], out["tlog_failed"] = self.tlog.dropped, self.tlog.failed
        out["landed"] = v.landed
        out["touchdown_speed"] = v.last_touchdown.speed if v.last_touchdown else None
        out["crashed"] = self.first_crash is not None
        out["crash_time"] = self.first_crash.t if self.first_crash else None
        out["crash_speed"] = self.first_crash.speed if self.first_crash else None
        out["diverged"] = self.first_divergence is not None
        out["divergence_time"], out["divergence_reason"] = self.first_divergence or (None, "")
        total = sum(self.latency_hist)
        if total:
            for name, q in (("latency_ms_p50", 0.5), ("latency_ms_p99", 0.99), ("latency_ms_max", 1.0)):
                seen, wanted = 0, q * total
                for k, count in enumerate(self.latency_hist):
                    seen += count
                    if count and seen >= wanted:
                        out[name] = (k + 0.5) * 0.01  # bin centre, ms
                        break
        return out

    def stats_json(self) -> str:
        return json.dumps(self.stats(), sort_keys=True)


