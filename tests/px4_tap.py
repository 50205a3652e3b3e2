"""A recording TCP relay between a PX4-API simulator and its autopilot (a test instrument).

The autopilot connects to the tap's port; the tap connects to the simulator (retrying while it
starts) and relays bytes both ways unchanged, decoding a copy of each direction with pymavlink on
its own. It records what the simulator itself sent and what the autopilot answered, so a test can
judge a flight without trusting the link under test:

- ``states``: every HIL_STATE_QUATERNION, as (time_usec, lat, lon, alt, vx, vy, vz, q0, q1, q2, q3)
  in the wire's units (degE7, mm, cm/s);
- ``sensors``: the time_usec of every HIL_SENSOR;
- ``controls``: every HIL_ACTUATOR_CONTROLS, as (time_usec, c0, c1, c2, c3);
- ``order``: every message in the order it crossed the tap, as (direction "sim" or "autopilot",
  name, time_usec or None).

In lockstep the relay changes nothing but wall time.
"""

from __future__ import annotations

import select
import socket
import threading
import time

from pymavlink.dialects.v20 import common as mavlink


class Px4Tap(threading.Thread):
    """Relay 127.0.0.1:<port> (autopilot side) to 127.0.0.1:``sim_port`` (the simulator)."""

    def __init__(self, sim_port: int, connect_timeout: float = 60.0):
        super().__init__(daemon=True)
        self.sim_port, self.connect_timeout = sim_port, connect_timeout
        self.listener = socket.socket()
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(1)
        self.port = self.listener.getsockname()[1]
        self.states: list[tuple] = []
        self.sensors: list[int] = []
        self.controls: list[tuple] = []
        self.order: list[tuple[str, str, int | None]] = []
        self.error: str | None = None
        self._stopping = threading.Event()
        self._parsers = {"sim": mavlink.MAVLink(None), "autopilot": mavlink.MAVLink(None)}
        for parser in self._parsers.values():
            parser.robust_parsing = True

    def stop(self) -> None:
        self._stopping.set()
        self.join(timeout=10)

    def run(self) -> None:
        try:
            self._relay()
        except OSError as exc:
            self.error = f"tap: {exc}"
        finally:
            self.listener.close()

    def _connect_sim(self) -> socket.socket:
        deadline = time.monotonic() + self.connect_timeout
        while True:
            try:
                return socket.create_connection(("127.0.0.1", self.sim_port), timeout=1.0)
            except OSError:
                if time.monotonic() > deadline or self._stopping.is_set():
                    raise
                time.sleep(0.2)

    def _relay(self) -> None:
        self.listener.settimeout(0.5)
        while not self._stopping.is_set():
            try:
                autopilot, _ = self.listener.accept()
                break
            except socket.timeout:
                continue
        else:
            return
        sim = self._connect_sim()
        peers = {sim: (autopilot, "sim"), autopilot: (sim, "autopilot")}
        for s in peers:
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.settimeout(None)
        try:
            while not self._stopping.is_set():
                for s in select.select(list(peers), [], [], 0.2)[0]:
                    other, side = peers[s]
                    try:
                        data = s.recv(65536)
                    except ConnectionResetError:  # a peer that closes with data unread resets: it left
                        return
                    if not data:
                        return
                    other.sendall(data)
                    self._record(side, data)
        finally:
            sim.close()
            autopilot.close()

    def _record(self, side: str, data: bytes) -> None:
        for msg in self._parsers[side].parse_buffer(data) or []:
            kind = msg.get_type()
            self.order.append((side, kind, getattr(msg, "time_usec", None)))
            if kind == "HIL_STATE_QUATERNION":
                self.states.append((msg.time_usec, msg.lat, msg.lon, msg.alt, msg.vx, msg.vy, msg.vz,
                                    *msg.attitude_quaternion))
            elif kind == "HIL_SENSOR":
                self.sensors.append(msg.time_usec)
            elif kind == "HIL_ACTUATOR_CONTROLS":
                self.controls.append((msg.time_usec, *msg.controls[:4]))
