"""The controller as a MAVLink process: telemetry in, SET_ACTUATOR_CONTROL_TARGET out.

The node answers complete samples (a LOCAL_POSITION_NED and an ATTITUDE with the same
time_boot_ms) with one command whose time_usec echoes the sample, so the same loop serves a
lockstep vehicle (which waits for it) and a real-time one (which holds it). Time is the
vehicle's: lockstep runs as fast as the loop allows with no change here.

Two rules make the loop survive its transport, in both modes:

- Idempotent answers: a sample that arrives again (the lockstep vehicle re-sends the sample it
  waits for when the command was lost) gets the command already computed for it, re-sent; the
  controller is not stepped again and nothing is recorded (``repeated_samples``).
- Newest first: everything queued on the socket is read before answering, and only the newest
  complete sample is answered; older ones are counted (``skipped_samples``) and dropped. In real
  time a controller that fell behind acts on the present instead of working through a backlog;
  in lockstep only one sample is ever outstanding (the vehicle publishes the next one only after
  the command for this one), so an older sample in the queue is one already answered.

Fault-informed mode learns the channel fault status from the vehicle's SIM_CF* parameters (the
full list at start, then every PARAM_VALUE broadcast), the MAVLink form of Fig. 2's dashed arrow.
Diagnostics go out as DEBUG_FLOAT_ARRAY at ``diag_rate``: the loop's fields
(quadftc.common.mavlink.conventions.DIAG_LOOP_FIELDS), then the controller's ``diagnostics()``; the names of
the latter are announced by STATUSTEXT (conventions.layout_text) before the first array and then
every LAYOUT_EVERY arrays, so that a viewer that joins late learns them.
Latency compensation (``compensation``, quadftc.latency): the loop gets a state predictor over a
horizon H, the seconds given (fixed for the flight) or, with ``"auto"``, one that follows the link:
the latency of the vehicle's link fault (link_horizon: SIM_LINK_DELAY plus half SIM_LINK_JITTER,
read at set-up, then from every PARAM_VALUE that changes them, whoever set them: a schedule event,
the TUI, any peer; in lockstep the whole latency of a command is that, in simulated time) plus,
with a real-time vehicle (its HEARTBEAT's custom_mode 1), the transport's round trip: the median of
the last 8 TIMESYNC answers (quadftc.latency.ClockSync.median_round_trip, which says why the median
and not the shortest), AUTO_EXCHANGES of them at set-up, then one with each heartbeat, H following
each answer (none answered: the link fault alone). The horizon is held to AUTO_MAX_HORIZON (counted);
a command keeps the horizon it was sent with, so those in flight act when they were predicted to.
A PARAM_VALUE from a peer's change reaches us as the vehicle applies it, so in lockstep the command
answering the sample it was applied before may still be predicted over the old horizon; a schedule
event (below) is exact. Fault-informed mode is then told the channel fault status
at t + H, when the command acts (the SIM_CF* windows are functions of time). Every sample's age on arrival is measured on the
controller's clock (quadftc.latency.SampleAge; meaningful in real time).
A STATUSTEXT of severity EMERGENCY from the vehicle (it crashed or diverged) ends the flight as
diverged. A vehicle that restarted mid-flight (a reboot: its clock began again) ends it with a
LinkError, seen in its TIMESYNC answers (one request a second, in lockstep too:
:meth:`ControllerNode._check_restart`).

A fault *schedule* (:func:`parse_schedule`) is executed by this node: each event is sent to the
vehicle (PARAM_SET confirmed by PARAM_VALUE, or COMMAND_LONG confirmed by COMMAND_ACK) when the
first sample at or after its time arrives, *before* that sample is answered. In lockstep the
vehicle is waiting for the answer, so the event takes effect exactly at its simulated time; only
the peer that answers the samples can guarantee that, which is why campaigns schedule here.
"""

from __future__ import annotations

import math
import time

from quadftc.common.airframe import Airframe
from quadftc.common.cliargs import MAX_DURATION
from quadftc.common.failures import FailureRefused, failure_params
from quadftc.control.contract import Controller
from quadftc.common.frames import ned_to_paper
from quadftc.common.mavlink import conventions as conv
from quadftc.common.mavlink.codec import HotFrames, mavlink
from quadftc.link.mavlink import LinkError, VehicleLink
from quadftc.link.px4sim import SimulatorLost
from quadftc.latency import ClockSync, SampleAge, StatePredictor, link_horizon, measure_round_trips
from quadftc.loop import ControlLoop
from quadftc.metrics import Yardstick, load_yardstick
from quadftc.reference import Trajectory


LPN, ATT = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE
SAMPLE_FRAMES = {LPN: mavlink.MAVLink_local_position_ned_message, ATT: mavlink.MAVLink_attitude_message,
                 mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: None}
COMMAND = mavlink.MAVLink_set_actuator_control_target_message
#: ms of simulated time a sample may lie ahead of the last one answered, beyond the wall time since
#: then: a lockstep vehicle only gets ahead by the samples a link fault lost, a real-time one by the
#: wall clock. A later sample is no vehicle's step (a forgery, or a broken clock): counted, ignored.
MAX_SAMPLE_GAP_MS = 1000
AUTO_EXCHANGES = 8  #: TIMESYNC exchanges at set-up for compensation "auto" in real time (each waits 0.2 s at most)
#: s, the longest horizon "auto" follows the link to (a longer one is held to it and counted): it sizes
#: the ring of commands in flight (502 at 1 kHz), and the prediction costs about 2 us per ms of horizon
#: (bench/latency.py --cost: 222 us at 102.5 ms), so about 1 ms a step here, a quarter of a 250 Hz period
AUTO_MAX_HORIZON = 0.5
DRAIN_LIMIT = 256  #: datagrams read before answering the newest sample among them (a flood cannot stall us)
LAYOUT_EVERY = 50  #: diagnostics arrays between two announcements of their layout
TIMESYNC_PENDING = 4  #: our TIMESYNC requests (one a second) whose answers still count
LINK_LATENCY_PARAMS = ("SIM_LINK_DELAY", "SIM_LINK_JITTER")  #: the parameters "auto" follows (link_horizon)


def parse_schedule(document) -> list[dict]:
    """Validate a schedule ``{"events": [{"t": 8.0, "set": {"SIM_CF1_EN": 1}},
    {"t": 10.0, "inject": {"unit": 101, "type": 1, "instance": 1}}]}``; returns the events by time.
    Every value is checked as sim-vehicle will check it (its parameter's range, the failures it
    simulates: quadftc.common.failures), so that no event is refused, or cannot be sent, mid-flight."""
    if not isinstance(document, dict) or not isinstance(document.get("events"), list):
        raise ValueError("schedule: expected {\"events\": [...]}")
    events = []
    for i, event in enumerate(document["events"]):
        where = f"schedule.events[{i}]"
        if not isinstance(event, dict) or set(event) - {"t", "set", "inject"} or len(event) != 2 or "t" not in event:
            raise ValueError(f"{where}: expected {{t, set}} or {{t, inject}}")
        t = event["t"]
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not 0 <= t <= MAX_DURATION:
            raise ValueError(f"{where}.t: expected a time from 0 to {MAX_DURATION:g} s (the longest flight)")
        if "set" in event:
            values = event["set"]
            if not isinstance(values, dict) or not values:
                raise ValueError(f"{where}.set: expected a table of parameter values")
            for name, value in values.items():
                spec = conv.PARAM_BY_NAME.get(name)
                if spec is None:
                    raise ValueError(f"{where}.set.{name}: unknown parameter")
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ValueError(f"{where}.set.{name}: expected a number")
                try:
                    reason = spec.check(float(value))
                except OverflowError:  # an integer beyond any float
                    reason = f"{name} must lie in [{spec.lo:g}, {spec.hi:g}]"
                if reason:
                    raise ValueError(f"{where}.set.{name}: {reason}")
            events.append({"t": float(t), "set": {k: float(v) for k, v in values.items()}})
        else:
            inject = event["inject"]
            if not isinstance(inject, dict) or set(inject) != {"unit", "type", "instance"} or not all(
                    isinstance(inject[k], int) and not isinstance(inject[k], bool) for k in inject):
                raise ValueError(f"{where}.inject: expected integers unit, type, instance")
            try:  # as sim-vehicle will check it: refused now, not mid-flight
                failure_params(inject["unit"], inject["type"], inject["instance"], float(t))
            except FailureRefused as refused:
                raise ValueError(f"{where}.inject.{refused.field}: {refused}") from None
            events.append({"t": float(t), "inject": dict(inject)})
    return sorted(events, key=lambda e: e["t"])


class ControllerNode:
    """Fly ``controller`` on the vehicle behind ``link`` for ``duration`` simulated seconds.

    ``airframe`` is the vehicle's (its limits judge saturation, its mixer turns a rotor-output
    controller's thrusts into channels); ``funnels`` the yardstick of funnel containment (None:
    the shipped default). ``compensation``: None, a horizon in s, or "auto" (module docstring);
    the predictor uses ``model_airframe``, the controller's model of the vehicle (default
    ``airframe``)."""

    timesync = True  #: a TIMESYNC request with each heartbeat in flight (lockstep too: a restart shows in its answers)

    def __init__(self, link: VehicleLink, controller: Controller, trajectory: Trajectory, duration: float,
                 airframe: Airframe, funnels: Yardstick | None = None, diag_rate: float = 20.0, log_rate: float = 100.0,
                 sample_timeout: float = 5.0, schedule: list[dict] | None = None,
                 compensation: float | str | None = None, model_airframe: Airframe | None = None):
        self.link, self.ctl, self.trajectory, self.duration = link, controller, trajectory, duration
        self.diag_rate, self.log_rate, self.sample_timeout = diag_rate, log_rate, sample_timeout
        self.loop = ControlLoop(controller, trajectory, airframe, funnels or load_yardstick())
        self.metrics, self.log = self.loop.metrics, self.loop.log
        self.layout_id, layout = conv.layout_text(f"{controller.name} {'fault-informed' if controller.informed else 'blind'}",
                                                  controller.layout.encode())
        self.layout_chunks = conv.statustext_chunks(layout)
        self.diagnostics_sent = 0
        self.params: dict[str, float] = {}
        self.limits = (1.0, 1.0, 1.0, 1.0)
        self.fault_windows = [None] * 4
        self.position = self.attitude = None
        self.samples = 0
        self.wall_start = self.wall_end = time.monotonic()  #: s, the flight's wall clock (set again when it starts)
        self.last_ms = -1  #: time_boot_ms of the newest sample taken
        self.answered_ms = -1  #: time_boot_ms of the sample the last command answered
        self.repeated_samples = 0  #: samples that arrived again after their answer: the answer re-sent
        self.skipped_samples = 0  #: samples never answered because a newer one was already queued
        self._repeats_unanswered = 0  #: repeated samples since the last new one (the uplink may be down)
        self.bad_samples = 0  #: samples with a non-finite value, skipped
        self.implausible_samples = 0  #: samples too far ahead of the last one (MAX_SAMPLE_GAP_MS), ignored
        self.foreign_messages = 0  #: messages routed by the vehicle from other systems, ignored
        self.schedule = list(schedule or [])
        self.executed: list[dict] = []  #: schedule events done: {t, sim_time, event, result}
        self.first_period = 1e-3
        self.compensation, self.model_airframe = compensation, model_airframe or airframe
        self.sample_age = SampleAge()
        self.realtime = False  #: the vehicle runs in real time (its HEARTBEAT's custom_mode), not in lockstep
        self.round_trip: float | None = None  #: s, the transport's round trip "auto" adds in real time, the latest
        #: the vehicle's clock against ours (real time: TIMESYNC at set-up for "auto", and each second in flight)
        self.clock_sync = ClockSync()
        self._timesync_sent: list[int] = []  #: ts1 (ns) of our recent TIMESYNC requests: what an answer must mirror
        self._last_answer = (0, -1)  #: (tc1, our clock on arrival) ns of the newest TIMESYNC answer in flight

    def setup(self, heartbeat_timeout: float = 10.0, arm: bool = True) -> None:
        """Wait for the vehicle, read its limits and fault parameters, arm it."""
        self.realtime = self.link.wait_heartbeat(heartbeat_timeout).custom_mode == conv.REALTIME_MODE
        if self.realtime:  # --spin-us is for lockstep: in real time the next sample is a period away,
            self.link.spin = 0.0  # and a busy wait for it would only burn a core
        self.params = self.link.fetch_params()
        try:
            self.limits = tuple(self.params[n] for n in ("QF_THR_MAX", "QF_TRQ_ROLL", "QF_TRQ_PITCH", "QF_TRQ_YAW"))
        except KeyError as exc:
            raise LinkError(f"the vehicle does not publish {exc.args[0]}: not a quadftc sim-vehicle?") from None
        if not all(v > 0 and math.isfinite(v) for v in self.limits):
            raise LinkError(f"the vehicle publishes unusable limits {self.limits}")
        self.fault_windows = conv.channel_fault_windows(self._fault_values())
        self.compensate(self.compensation)
        # the loop reads no ATTITUDE_QUATERNION: one frame less to frame, send and skip per sample
        # (a vehicle that cannot stop it answers so, and sends it on: skipped unread). Only a saving:
        # no answer at all (its COMMAND_ACKs lost) must not end the flight before it starts, unless
        # no command of ours can pass (the key is missing: arming would only fail 3 s later)
        try:
            self.link.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, -1)
        except LinkError:
            if self.link.needs_key:
                raise
        if arm:
            self.link.arm(True)
        self.link.only((LPN, ATT, mavlink.MAVLINK_MSG_ID_PARAM_VALUE, mavlink.MAVLINK_MSG_ID_COMMAND_ACK,
                        mavlink.MAVLINK_MSG_ID_STATUSTEXT, mavlink.MAVLINK_MSG_ID_TIMESYNC))

    def compensate(self, compensation: float | str | None) -> None:
        """Give the loop a state predictor (quadftc.latency) over ``compensation`` s, or for "auto"
        one that follows the link (:meth:`follow_link`), from its latency now; none for None."""
        auto = compensation == "auto"
        if auto and self.realtime:  # the transport's own latency counts too
            self.clock_sync = measure_round_trips(self.link, AUTO_EXCHANGES)
            self.sample_age.offset = self.clock_sync.offset
            self._take_round_trip()
        horizon = self._auto_horizon() if auto else compensation or 0.0
        rate = self.params.get("QF_TLM_HZ", 1000.0)
        # what a vehicle publishes is input: a rate beyond time_boot_ms's resolution would size the
        # ring of commands in flight (max_horizon * rate entries) to whatever it says
        if not (0.0 < rate <= conv.MAX_SAMPLE_RATE and 0.0 <= horizon < math.inf):
            raise LinkError(f"the vehicle publishes an unusable sample rate ({rate:g} Hz) or link latency "
                            f"({horizon * 1000.0:g} ms) for the latency compensation")
        if auto:
            self.loop.predictor = StatePredictor(self.model_airframe, horizon, 1.0 / rate, max_horizon=AUTO_MAX_HORIZON)
        else:
            self.loop.predictor = StatePredictor(self.model_airframe, horizon, 1.0 / rate) if horizon > 0.0 else None

    def _auto_horizon(self) -> float:
        """s: the latency of the vehicle's link fault as its parameters stand, plus the transport's
        round trip (real time)."""
        return link_horizon(self.params) + (self.round_trip or 0.0)

    def _take_round_trip(self) -> None:
        """The transport's round trip from the recent TIMESYNC answers (kept if none came yet)."""
        median = self.clock_sync.median_round_trip
        if median == median:  # (NaN: no answer)
            self.round_trip = median

    def follow_link(self) -> None:
        """With "auto": the horizon of the link as it is now (a parameter changed, a round trip came)."""
        if self.compensation == "auto" and self.loop.predictor is not None:
            self.loop.predictor.set_horizon(self._auto_horizon())

    def _fault_values(self) -> dict[str, float]:
        values = conv.default_values()
        values.update({k: v for k, v in self.params.items() if k in values})
        return values

    def _start_run(self) -> None:
        """Fresh buffers (allocated once, reused every sample) and clocks for a flight."""
        self._ned, self._controls = [0.0] * 12, [0.0] * 8
        self._t0 = self._t_prev = None
        self._done = False
        self._next_beat = self.wall_start = self._last_sample_wall = time.monotonic()

    def _keep_alive(self, silence: str) -> None:
        """Our heartbeat at 1 Hz, and a TIMESYNC request (its answers show a restarted vehicle, and
        in real time the clocks' offset for the samples' delays); LinkError when no new sample came
        for ``sample_timeout`` s."""
        now = time.monotonic()
        if now >= self._next_beat:
            self.link.heartbeat()
            self._next_beat = now + 1.0
            if self.timesync:
                sent = time.monotonic_ns()
                self._timesync_sent = [*self._timesync_sent[-(TIMESYNC_PENDING - 1):], sent]
                self.link.send(mavlink.MAVLink_timesync_message(0, sent))
        if now - self._last_sample_wall > self.sample_timeout:
            if self._repeats_unanswered:
                raise LinkError(f"the vehicle re-sent the sample of t = {self.last_ms / 1000:g} s "
                                f"{self._repeats_unanswered} times in {self.sample_timeout:g} s: our commands do not "
                                "reach it")
            ignored = (f" ({self.implausible_samples} samples ignored: their time jumped more than "
                       f"{MAX_SAMPLE_GAP_MS / 1000:g} s ahead)" if self.implausible_samples else "")
            raise LinkError(f"no {silence} for {self.sample_timeout:g} s{ignored}")

    def run(self) -> dict:
        """Fly; returns the metrics (the same form as ``quadftc reproduce``)."""
        link = self.link
        self._start_run()
        while not self._done:
            self._keep_alive("telemetry from the vehicle")
            data = link.receive_datagram(0.1)
            newest, drained = None, 0
            while data is not None:  # drain the socket: answer only the newest sample queued
                sample = self.sample_in(data)
                if sample is not None:
                    if self.implausible(sample[1][0]):  # a forgery must not displace a genuine sample
                        self.implausible_samples += 1
                    elif newest is None:
                        newest = sample
                    else:
                        self.skipped_samples += 1
                        if sample[1][0] >= newest[1][0]:
                            newest = sample
                drained += 1
                data = link.receive_datagram(0.0) if drained < DRAIN_LIMIT else None
            if newest is not None and not self._done:  # a vehicle failure read while draining ends it
                self.on_sample(*newest)
        self.wall_end = time.monotonic()
        return self.metrics.result()

    def sample_in(self, data: bytes):
        """The complete sample a datagram carries, as wire-order (LOCAL_POSITION_NED, ATTITUDE)
        values, or None; any other message in it is handled here (:meth:`on_message`)."""
        link = self.link
        frames = HotFrames.unpack(data, SAMPLE_FRAMES) if link.hot is not None else None  # signed: verify
        if (frames is not None and len(frames) >= 2 and frames[0][0] == LPN and frames[1][0] == ATT
                and data[5] == link.target_system and data[6] == 1):  # from the vehicle itself
            return frames[0][1], frames[1][1]
        sample = None
        for msg in link.parser.parse(data):
            sample = self.on_message(msg) or sample
        return sample

    def on_message(self, msg):
        """Anything but a hot-path sample: PARAM_VALUE (fault status) or telemetry in another shape;
        returns the sample this message completes, if any.

        Only the vehicle's own messages count: what it routes from other peers (a GCS, a hostile
        sender) must not pass for its telemetry or its fault status."""
        if msg.get_srcSystem() != self.link.target_system or msg.get_srcComponent() != 1:
            self.foreign_messages += 1
            return None
        kind = msg.get_type()
        if kind == "TIMESYNC":
            if msg.tc1 != 0 and msg.ts1 in self._timesync_sent:  # an answer to one of our requests
                self._timesync_sent.remove(msg.ts1)
                now = time.monotonic_ns()
                if self.realtime:  # (a lockstep clock is simulated time: no offset, no round trip to add)
                    self.clock_sync.record(msg.ts1, msg.tc1, now)
                    self.sample_age.offset = self.clock_sync.offset
                self._check_restart(msg.ts1, msg.tc1, now)
                if self.compensation == "auto" and self.realtime:  # the round trip it adds (else round_trip stays None)
                    self._take_round_trip()
                    self.follow_link()
            return None
        if kind == "PARAM_VALUE":
            self.params[msg.param_id] = msg.param_value
            if msg.param_id.startswith("SIM_CF"):
                self.fault_windows = conv.channel_fault_windows(self._fault_values())
            elif msg.param_id in LINK_LATENCY_PARAMS:
                self.follow_link()
            return None
        if kind == "STATUSTEXT":
            if msg.severity == mavlink.MAV_SEVERITY_EMERGENCY and self._t0 is not None and not self._done:
                self.on_vehicle_failure(msg.text)
            return None
        if kind == "LOCAL_POSITION_NED":
            self.position = (msg.time_boot_ms, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        elif kind == "ATTITUDE":
            self.attitude = (msg.time_boot_ms, msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
        else:
            return None
        if self.position is not None and self.attitude is not None and self.position[0] == self.attitude[0]:
            return self.position, self.attitude
        return None

    def _check_restart(self, ts1: int, tc1: int, now: int) -> None:
        """LinkError if the vehicle's clock went back (ns: a TIMESYNC answer's mirrored ts1 and tc1,
        our clock on its arrival): an answer to a request sent after the previous answer came was
        stamped later, so its tc1 can be more than MAX_SAMPLE_GAP_MS behind that one's only if the
        vehicle restarted (a reboot). Its new samples, older than those flown, would be skipped until
        they caught up, then flown on as the same flight (in real time; in lockstep the vehicle waits
        for the answer to its first one, and the flight would end 5 s later as silence). Only the
        vehicle can mirror our ts1, so no forger (nor a forged sample) can end a flight so. The
        price: a restart before an answer stamped more than MAX_SAMPLE_GAP_MS came (the first
        second of a flight, of wall or simulated time) is not told apart from that silence."""
        previous_tc1, previous_arrival = self._last_answer
        if ts1 <= previous_arrival:  # requested before that answer came: no order to judge by
            return
        self._last_answer = (tc1, now)
        if tc1 < previous_tc1 - MAX_SAMPLE_GAP_MS * 1_000_000:
            raise LinkError(f"the vehicle's clock went back from {previous_tc1 * 1e-9:.3f} s to {tc1 * 1e-9:.3f} s "
                            "(TIMESYNC): it restarted (rebooted?) mid-flight")

    def implausible(self, ms: int) -> bool:
        """Whether a sample of time_boot_ms ``ms`` lies further ahead of the last one taken than a
        vehicle can step (MAX_SAMPLE_GAP_MS beyond the wall time since)."""
        gap = ms - self.last_ms
        return (self.last_ms >= 0 and gap > MAX_SAMPLE_GAP_MS
                and gap > MAX_SAMPLE_GAP_MS + 1000.0 * (time.monotonic() - self._last_sample_wall))

    def on_sample(self, pos, att) -> None:
        """One telemetry sample (wire-order LOCAL_POSITION_NED and ATTITUDE values): answer it,
        or, if it is the sample last answered, send that answer again."""
        ms = att[0]
        if pos[0] != ms:
            return
        if ms <= self.last_ms:
            if ms == self.answered_ms:  # our command was lost (or is late): the same answer again
                self.repeated_samples += 1
                self._repeats_unanswered += 1
                self.resend_command()
            elif ms < self.last_ms:
                self.skipped_samples += 1  # older than one already taken: its answer is moot
            return  # else the sample taken last, unanswered (non-finite, or past the end): still not
        if self.implausible(ms):
            self.implausible_samples += 1
            return
        self.last_ms = ms
        self._repeats_unanswered = 0
        ned = self._ned
        ned[0], ned[1], ned[2], ned[3], ned[4], ned[5] = pos[1], pos[2], pos[3], pos[4], pos[5], pos[6]
        ned[6], ned[7], ned[8], ned[9], ned[10], ned[11] = att[1], att[2], att[3], att[4], att[5], att[6]
        self.on_state(ms * 1000, ned)

    def on_state(self, time_usec: int, ned: list) -> None:
        """The state at ``time_usec`` (vehicle clock) as 12 NED/FRD values: control and answer."""
        self._last_sample_wall = now = time.monotonic()
        loop = self.loop
        t = time_usec / 1e6
        if not math.isfinite(sum(ned)):
            self.bad_samples += 1
            self.sample_age.record(now, t)
            return
        ned_to_paper(ned, loop.state)
        if self._t0 is None:
            self._t0 = self._t_prev = t
            self.wall_start = time.monotonic()
            period = 1.0 / self.params.get("QF_TLM_HZ", 1000.0)
            self.first_period = period
            self._log_every = max(1, int(round(1.0 / (self.log_rate * period)))) if self.log_rate > 0 else 0
            self._diag_every = max(1, int(round(1.0 / (self.diag_rate * period)))) if self.diag_rate > 0 else 0
            loop.start(t)
        if t >= self._t0 + self.duration - 1e-9:
            self._done = True
            self.sample_age.record(now, t)
            return
        while self.schedule and self.schedule[0]["t"] <= t + 1e-9:
            self.run_event(self.schedule.pop(0), t)
        tau, bias = loop.faults.tau, loop.faults.bias
        acts = t + loop.predictor.horizon if loop.predictor is not None else t  # the status when the command acts
        for i, window in enumerate(self.fault_windows):
            if window is None:
                tau[i] = bias[i] = 0.0
            else:
                tau[i] = min(max(window[0](acts), 0.0), 1.0)
                bias[i] = window[1](acts)
        self.send_command(time_usec, loop.control(t))
        # off the critical path: the vehicle is stepping while we book-keep
        self.sample_age.record(now, t)
        dt = t - self._t_prev if t > self._t_prev else self.first_period
        self._t_prev = t
        k = self.samples
        self.samples += 1
        if not loop.account(t, dt):
            self._done = True
            return
        if self._log_every and k % self._log_every == 0:
            loop.log_row(t)
        if self._diag_every and k % self._diag_every == 0:
            self.send_diagnostics(time_usec // 1000, t)

    def on_vehicle_failure(self, text: str) -> None:
        """The vehicle crashed or diverged (its EMERGENCY STATUSTEXT): the flight ends as diverged at
        the last sample's time."""
        self.metrics.end(self._t_prev, f"vehicle: {text}")
        self._done = True

    def send_command(self, time_usec: int, cmd: list) -> None:
        """SET_ACTUATOR_CONTROL_TARGET, group 0, echoing the sample's time."""
        conv.normalise_command(cmd[0], cmd[1], cmd[2], cmd[3], self.limits, self._controls)
        self.answered_ms = time_usec // 1000
        self.resend_command()

    def resend_command(self) -> None:
        """(Re-)send the last command: the normalised controls kept from :meth:`send_command`,
        framed anew (a fresh sequence number; signed, a fresh signing timestamp)."""
        c, link, time_usec = self._controls, self.link, self.answered_ms * 1000
        if link.hot is not None:
            link.send_frame(link.hot.pack(COMMAND, time_usec, c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7],
                                          conv.CONTROL_GROUP, link.target_system, 1))
        else:  # signed: pymavlink frames it
            link.send(COMMAND(time_usec, conv.CONTROL_GROUP, link.target_system, 1, c))

    def run_event(self, event: dict, t: float) -> None:
        """Send one schedule event and wait for the vehicle to confirm it; LinkError if it refuses
        (the event is recorded in ``executed`` first)."""
        if "set" in event:
            try:  # the fault status is what the vehicle holds (float32), not what was asked
                self.params.update(self.link.set_params(event["set"]))
                result = "accepted"
            except LinkError as exc:
                result = f"refused: {exc}"
                self.params.update(self.link.fetch_params())
            self.fault_windows = conv.channel_fault_windows(self._fault_values())
        else:
            e = event["inject"]
            code = self.link.command(mavlink.MAV_CMD_INJECT_FAILURE, e["unit"], e["type"], e["instance"])
            result = mavlink.enums["MAV_RESULT"][code].name if code in mavlink.enums["MAV_RESULT"] else str(code)
            if code == mavlink.MAV_RESULT_ACCEPTED:  # its parameters changed: refresh the fault status
                self.params.update(self.link.fetch_params())
                self.fault_windows = conv.channel_fault_windows(self._fault_values())
        self.follow_link()  # (the link's latency may be among what changed)
        self.executed.append({"t": event["t"], "sim_time": t, "event": event, "result": result})
        if result not in ("accepted", "MAV_RESULT_ACCEPTED"):  # the flight would not be the one asked for
            what = ", ".join(f"{k} = {v:g}" for k, v in (event.get("set") or event["inject"]).items())
            raise LinkError(f"the vehicle refused the schedule event at t = {event['t']:g} s ({what}): {result}")

    def send_diagnostics(self, ms: int, t: float) -> None:
        """One DEBUG_FLOAT_ARRAY of the step just accounted; the layout's STATUSTEXT first, every
        LAYOUT_EVERY arrays."""
        link = self.link
        if self.diagnostics_sent % LAYOUT_EVERY == 0:
            for seq, text in enumerate(self.layout_chunks):
                link.send(mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_DEBUG, text.encode(), self.layout_id, seq))
        self.diagnostics_sent += 1
        data = self.loop.diagnostics_array(t)
        data += [0.0] * (conv.DIAG_FLOATS - len(data))
        link.send(mavlink.MAVLink_debug_float_array_message(ms * 1000, conv.DIAG_NAME.encode(), self.layout_id, data))

    def finish(self) -> None:
        """Disarm (best effort: up to 3 s for a vehicle that is gone) and close the link, also when
        interrupted."""
        try:
            self.link.arm(False)
        except LinkError:
            pass
        finally:
            self.link.close()


class Px4SimNode(ControllerNode):
    """The same controller as the autopilot of a PX4-API simulator (quadftc.link.px4sim).

    Every step (a HIL_SENSOR and the HIL_STATE_QUATERNION of the same time_usec, paired by the
    link) is answered with one HIL_ACTUATOR_CONTROLS built from that step's state; a step whose
    state is bad (non-finite, no attitude: counted in ``bad_samples``) with the outputs of the
    step before, since the simulator waits for an answer to each. Time, for the
    trajectory and the metrics, runs from the first step answered: a simulator's clock may start
    anywhere (jMAVSim's lockstep clock starts at the Unix time). There are no fault parameters to
    read: informed mode is told no fault.
    """

    timesync = False  #: the PX4 simulator API has none
    SENSOR_SILENCE = "HIL_SENSOR from the simulator"
    STATE_SILENCE = ("HIL_STATE_QUATERNION for the step the simulator waits on (it must send one each step "
                     "at the interval asked for)")

    def __init__(self, link, controller: Controller, trajectory: Trajectory, duration: float, airframe: Airframe,
                 funnels: Yardstick | None = None, log_rate: float = 100.0, sample_timeout: float = 5.0):
        super().__init__(link, controller, trajectory, duration, airframe, funnels, diag_rate=0.0, log_rate=log_rate,
                         sample_timeout=sample_timeout)
        self.first_usec = None  #: simulator time_usec of the first step answered (t = 0 of the flight)
        self.answered_usec = -1  #: simulator time_usec of the last step answered

    def setup(self, heartbeat_timeout: float = 10.0, arm: bool = True) -> None:
        """Nothing to ask: the simulator started streaming when it saw our heartbeat."""

    def run(self) -> dict:
        link = self.link
        self._start_run()
        self.params = {"QF_TLM_HZ": 1e6 / link.state_interval_us}
        try:
            while not self._done:
                self._keep_alive(self.SENSOR_SILENCE if link.waiting_usec is None else self.STATE_SILENCE)
                for msg in link.receive():
                    usec = link.step_ready(msg)
                    if usec is None or usec <= self.answered_usec or self._done:
                        continue
                    if self.first_usec is None:
                        self.first_usec = usec
                    self.answered_usec = usec
                    link.state_ned(link.state, self._ned)
                    bad = self.bad_samples
                    self.on_state(usec - self.first_usec, self._ned)
                    if self.bad_samples != bad:  # not flown, but the simulator waits: the last outputs again
                        link.send_controls(usec)
        except SimulatorLost as exc:
            raise LinkError(str(exc)) from None
        self.wall_end = time.monotonic()
        return self.metrics.result()

    def send_command(self, time_usec: int, cmd: list) -> None:
        """HIL_ACTUATOR_CONTROLS stamped with the simulator's own time of the step."""
        self.link.send_command(time_usec + self.first_usec, cmd[0], cmd[1], cmd[2], cmd[3])

    def finish(self) -> None:
        self.link.close()


class OffboardNode(ControllerNode):
    """A controller's position loop on the ground, PX4 closing the attitude loop (OFFBOARD mode).

    ``driver`` (quadftc.link.px4.Px4Driver) talks to a flying PX4 (armed, in the air: take off
    first). The controller steps on each LOCAL_POSITION_NED PX4 sends, at ``rate`` Hz of PX4's
    clock (asked for with MAV_CMD_SET_MESSAGE_INTERVAL, as ATTITUDE), with the latest ATTITUDE,
    and answers with SET_ATTITUDE_TARGET: its ``attitude_target`` (the contract's phi_d, theta_d,
    psi_d) as a quaternion and the thrust U1 normalised by the airframe's ``thrust_max``
    (PX4's collective thrust, 0..1: linear in the rotor thrust for motors whose output is a
    thrust fraction, as sim-vehicle's jmavsim airframe and PX4's THR_MDL_FAC = 0). The attitude
    loop's torques are not sent; PX4's attitude and rate controllers make them.

    Frame and time: the flight's origin and heading are PX4's position and yaw at the first
    sample (t = 0), so a trajectory is flown from where the vehicle is, facing where it faces;
    PX4's clock (time_boot_ms: in lockstep SITL the simulator's) times it. Hand-over: setpoints
    stream for HANDOVER s of PX4 time before DO_SET_MODE OFFBOARD (PX4 refuses the switch without
    them); :meth:`finish` hands back to AUTO.LOITER, where PX4 holds its position. Blind: PX4
    does not know the vehicle's channel faults, so the controller is told none.
    """

    HANDOVER = 0.5  #: s of PX4 time of setpoints before the switch to OFFBOARD

    def __init__(self, driver, controller: Controller, trajectory: Trajectory, duration: float, airframe: Airframe,
                 funnels: Yardstick | None = None, rate: float = 100.0, log_rate: float = 100.0,
                 sample_timeout: float = 5.0):
        super().__init__(driver.link, controller, trajectory, duration, airframe, funnels, diag_rate=0.0,
                         log_rate=log_rate, sample_timeout=sample_timeout)
        self.driver, self.rate = driver, rate
        self.params = {"QF_TLM_HZ": rate}
        self.origin = None  #: PX4's (north, east, down, yaw) at t = 0
        self.first_ms = None  #: PX4 time_boot_ms of t = 0
        self.offboard_at = None  #: t (s) when PX4 confirmed OFFBOARD
        self.thrust_max = airframe.thrust_max
        #: PX4 time (ms) from a sample to the setpoint answering it: PX4 does not wait for us, so on
        #: a busy machine or at a high PX4_SIM_SPEED_FACTOR this is the loop's extra delay
        self.lag_ms_max = 0
        self.lag_ms_sum = 0

    def setup(self, heartbeat_timeout: float = 10.0, arm: bool = True) -> None:
        """Wait for PX4, check that it flies, and ask for the position and attitude at ``rate``."""
        d = self.driver
        d.wait_heartbeat(heartbeat_timeout)
        if not d.armed or d.landed not in ("in_air", "undefined"):
            raise LinkError(f"PX4 is {'armed' if d.armed else 'disarmed'} and {d.landed}: offboard control takes "
                            "over a vehicle in the air (take off first)")
        d.request_rate(LPN, self.rate)
        d.request_rate(ATT, self.rate)

    def run(self) -> dict:
        d = self.driver
        self._start_run()
        ned, last_ms = self._ned, -1
        while not self._done:
            d.wait(lambda d: d.position is not None and d.attitude is not None and d.position.time_boot_ms > last_ms,
                   self.sample_timeout, "sending LOCAL_POSITION_NED and ATTITUDE")
            pos, att = d.position, d.attitude
            last_ms = pos.time_boot_ms
            if self.origin is None:
                self.origin, self.first_ms = (pos.x, pos.y, pos.z, att.yaw), last_ms
            n0, e0, d0, yaw0 = self.origin
            c, s = math.cos(yaw0), math.sin(yaw0)
            dn, de = pos.x - n0, pos.y - e0
            ned[0], ned[1], ned[2] = c * dn + s * de, -s * dn + c * de, pos.z - d0
            ned[3], ned[4], ned[5] = c * pos.vx + s * pos.vy, -s * pos.vx + c * pos.vy, pos.vz
            ned[6], ned[7], ned[8] = att.roll, att.pitch, math.remainder(att.yaw - yaw0, 2.0 * math.pi)
            ned[9], ned[10], ned[11] = att.rollspeed, att.pitchspeed, att.yawspeed
            self.on_state((last_ms - self.first_ms) * 1000, ned)
            if self.offboard_at is None and (last_ms - self.first_ms) / 1000.0 >= self.HANDOVER:
                d.set_mode("offboard")
                self.offboard_at = (d.time_boot_ms - self.first_ms) / 1000.0
        self.wall_end = time.monotonic()
        return self.metrics.result()

    def send_command(self, time_usec: int, cmd: list) -> None:
        """SET_ATTITUDE_TARGET of the attitude targets (paper frame -> NED, the flight's heading
        -> PX4's) and the normalised thrust."""
        phi_d, theta_d, psi_d = self.ctl.attitude_target
        d = self.driver
        d.send_attitude_target(phi_d, -theta_d, -psi_d + self.origin[3], cmd[0] / self.thrust_max)
        lag = d.time_boot_ms - (self.first_ms + time_usec // 1000)
        self.lag_ms_sum += lag
        self.lag_ms_max = max(self.lag_ms_max, lag)

    def finish(self) -> None:
        """Hand PX4 back to AUTO.LOITER (it holds where it is; best effort) and close the link, also
        when interrupted."""
        try:
            if self.offboard_at is not None:
                self.driver.set_mode("auto", "loiter")
                self.driver.attitude_target = None  # PX4 holds by itself now: no more setpoints
        except LinkError:
            pass
        finally:
            self.driver.close()
