"""The control-loop core, the same for a flight in process (quadftc.flight) and over MAVLink
(quadftc.node): a controller (quadftc.control.contract), its reference, the metrics and the log.

Per control step the caller (which owns the vehicle or the link) does::

    loop.state[:] = measured 12-state; loop.faults.tau/bias = channel fault status
    command = loop.control(t)            # U1..U4 (N, N m), sent at once
    ok = loop.account(t, dt, truth)      # metrics on the true state if known, else the measured one
    loop.log_row(t, truth)               # at the log rate;  loop.diagnostics_array(t) at the diag rate

:meth:`ControlLoop.start` resets the controller on the first sample. The tracking errors are the
loop's own (quadftc.metrics.tracking_errors, against the controller's attitude target), the funnels
those of the scenario's yardstick; nothing but the contract is read from the controller.
Everything is preallocated; :meth:`control` and :meth:`account` allocate nothing.

With a ``predictor`` (quadftc.latency.StatePredictor, latency compensation) the controller is
stepped at t + H on the state predicted for then and the reference of then, H the predictor's
horizon at this step (``auto`` changes it between steps: quadftc.node); the metrics stay on the measured state at t, against the attitude target of the command
acting at t (the one computed H earlier; its yaw kept relative to the reference's psi_d, so that a
lost sample, which leaves an older command acting, does not count the reference's turn since as
a yaw error).
"""

from __future__ import annotations

import csv
import io
import math
import os
import sys
import threading
from pathlib import Path

from quadftc.common.airframe import Airframe, motors_to_channels
from quadftc.control.contract import AXES, ChannelFaults, Controller
from quadftc.latency import StatePredictor
from quadftc.metrics import FlightMetrics, Yardstick, tracking_errors
from quadftc.reference import Trajectory

NAN = math.nan
#: the loop's own columns of a flight log; a controller's diagnostics follow them
LOOP_LOG_COLUMNS = (
    "t", "x", "y", "z", "phi", "theta", "psi",
    "x_d", "y_d", "z_d", "phi_d", "theta_d", "psi_d",
    *(f"e_{a}" for a in AXES), *(f"rho_{a}" for a in AXES),
    "U1", "U2", "U3", "U4",
)


class FlightLog:
    """Decimated time series of a flight: :data:`LOOP_LOG_COLUMNS`, then the controller's
    diagnostics (its ``layout.fields``), one tuple per row in ``rows``.

    In memory by default (quadftc.flight, reproduce, the figures read ``rows`` and :meth:`column`).
    After :meth:`stream` (``quadftc fly --csv``) the rows go to disk as they come instead: a
    background thread appends them to ``PATH.partial`` every ``flush_interval`` s and drops them
    from ``rows`` (which then holds only those not yet written: memory stays bounded, however long
    the flight), so a process killed outright (SIGKILL, the OOM killer) leaves a readable CSV of
    all but its last interval; :meth:`save` completes it and renames it to PATH. Whoever appends
    to ``rows`` does nothing more for it: the thread takes the rows (a list's append and slice
    deletion are atomic under the GIL)."""

    def __init__(self, columns: tuple[str, ...] = LOOP_LOG_COLUMNS):
        self.columns = columns
        self.rows: list = []
        self._stream: _CsvStream | None = None

    def column(self, name: str) -> list[float]:
        k = self.columns.index(name)
        return [row[k] for row in self.rows]

    def stream(self, path, flush_interval: float = 0.5) -> None:
        """From now on write the rows to ``PATH.partial`` in the background (the class docstring);
        :meth:`save` completes the file. Raises OSError if the file cannot be created."""
        self._stream = _CsvStream(self, Path(path), flush_interval)

    def save(self, incomplete: str = "") -> None:
        """Complete the streamed file: the rows not yet written, then for a flight that stopped
        early (``incomplete``: why) the comment line ``# incomplete: ...`` (numpy and
        ``pandas.read_csv(comment="#")`` skip it), then rename it to PATH at once (a crash leaves
        the old PATH or the whole new one). Raises OSError if the disk failed meanwhile (the
        partial file keeps what was written)."""
        stream, self._stream = self._stream, None
        stream.save(incomplete)

    def abandon(self) -> None:
        """Stop streaming and remove the partial file (nothing was flown)."""
        stream, self._stream = self._stream, None
        stream.abandon()

    def write_csv(self, path, incomplete: str = "") -> None:
        """The rows in memory as the CSV file ``path`` (as :meth:`save` leaves it), written atomically."""
        _CsvStream(self, Path(path), None).save(incomplete)


class _CsvStream:
    """The file behind :meth:`FlightLog.stream`: ``PATH.partial``, a header, then the rows of
    ``log`` in complete lines (each drain is one write() of whole lines, so a kill never cuts
    one), by a daemon thread every ``flush_interval`` s (None: no thread, all at :meth:`save`).
    A disk that fails stops the file (the error is raised by :meth:`save`); the rows are dropped
    all the same, so memory stays bounded."""

    def __init__(self, log: FlightLog, path: Path, flush_interval: float | None):
        self.log, self.path, self.partial = log, path, path.with_name(path.name + ".partial")
        self.error: OSError | None = None
        self._fh = open(self.partial, "wb", buffering=0)  # one write() per drain: whole lines or nothing
        self._write(self._lines([log.columns]))
        self._stop = threading.Event()
        self._thread = None
        if flush_interval is not None:
            self._thread = threading.Thread(target=self._flusher, args=(flush_interval,), daemon=True, name="csv")
            self._thread.start()

    @staticmethod
    def _lines(rows) -> bytes:
        text = io.StringIO()
        csv.writer(text).writerows(rows)
        return text.getvalue().encode()

    def _write(self, data: bytes) -> None:
        if self.error is None and data:
            try:
                self._fh.write(data)
            except OSError as exc:
                self.error = exc
                print(f"cannot write {self.partial}: {exc.strerror or exc}; the CSV stops here (the flight goes on)",
                      file=sys.stderr, flush=True)

    def _drain(self) -> None:
        rows = self.log.rows
        n = len(rows)
        if n:
            chunk = rows[:n]
            del rows[:n]  # only the rows taken: the loop may have appended more meanwhile
            self._write(self._lines(chunk))

    def _flusher(self, interval: float) -> None:
        while not self._stop.wait(interval):
            self._drain()

    def _close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self._drain()

    def save(self, incomplete: str) -> None:
        self._close()
        if incomplete:
            self._write(f"# incomplete: {incomplete}\n".encode())
        try:
            if self.error is None:
                os.fsync(self._fh.fileno())  # on disk before the rename: a power cut leaves the old file or the new
        except OSError as exc:
            self.error = exc
        finally:
            self._fh.close()
        if self.error is not None:
            raise OSError(self.error.errno, self.error.strerror, str(self.partial))
        os.chmod(self.partial, 0o644)
        os.replace(self.partial, self.path)

    def abandon(self) -> None:
        self._close()
        self._fh.close()
        self.partial.unlink(missing_ok=True)


class ControlLoop:
    """One flight of ``controller`` along ``trajectory`` on a vehicle of ``airframe`` (the
    vehicle's, for the metrics' limits and the mixer of a rotor-output controller), judged by
    ``yardstick``."""

    def __init__(self, controller: Controller, trajectory: Trajectory, airframe: Airframe, yardstick: Yardstick,
                 predictor: StatePredictor | None = None):
        self.controller, self.trajectory, self.airframe = controller, trajectory, airframe
        self.predictor = predictor  #: latency compensation (None: the controller sees the measurement)
        self.predicted = [0.0] * 12  #: the state the predictor gives the controller
        self.reference_ahead = [0.0] * 12  #: the reference at t + H, the controller's
        self.effective = [0.0] * 4  #: U1..U4 the vehicle should feel, for the predictor
        self._target_sent = [0.0] * 3  #: phi_d, theta_d, psi_d - psi_d(reference) of a command sent
        self._target_acting = [0.0] * 3  #: the attitude target of the command acting, for the metrics
        self.funnels = yardstick.build()
        self.metrics = FlightMetrics(airframe, self.funnels)
        self.log = FlightLog(LOOP_LOG_COLUMNS + controller.layout.fields)
        self.state = [0.0] * 12  #: the measured state the controller sees (the caller fills it)
        self.reference = [0.0] * 12
        self.faults = ChannelFaults.healthy()  #: the channel fault status (the caller fills it)
        self.errors = [0.0] * 6  #: tracking errors of the last :meth:`account` (or :meth:`start`)
        self.command = [0.0] * 4  #: U1..U4 of the last :meth:`control`, N and N m
        self._rotors = controller.output == "rotors"

    def start(self, t: float) -> None:
        """The first sample (``state`` filled) at time t (s): reset the controller, anchor the funnels."""
        ctl, ref, pred = self.controller, self.reference, self.predictor
        self.trajectory.sample(t, ref)
        if pred is None:
            ctl.reset(t, self.state, ref)
        else:
            ahead = self.reference_ahead
            self.trajectory.sample(t + pred.horizon, ahead)
            pred.reset(t, self.state, (self.airframe.hover_thrust, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            pred.predict(t, self.state, self.predicted)
            ctl.reset(t + pred.horizon, self.predicted, ahead)
        tracking_errors(self.state, ref, self.attitude_target(t), self.errors)
        self.metrics.start(t, self.errors)

    def attitude_target(self, t: float):
        """phi_d, theta_d, psi_d (rad) of the command acting at time t (s, the time of the last
        :meth:`control`): the controller's last, or with a predictor the one computed H before."""
        if self.predictor is None:
            return self.controller.attitude_target
        sent, acting = self.predictor.target_at(t), self._target_acting
        acting[0], acting[1], acting[2] = sent[0], sent[1], sent[2] + self.reference[9]
        return acting

    def control(self, t: float) -> list:
        """The command for the state in ``state`` at time t (s): U1..U4 (N, N m), a list the loop
        reuses."""
        ctl, cmd, pred = self.controller, self.command, self.predictor
        self.trajectory.sample(t, self.reference)
        faults = self.faults if ctl.informed else None
        if pred is None:
            out = ctl.step(t, self.state, self.reference, faults)
        else:
            pred.observe(t, self.state)
            pred.predict(t, self.state, self.predicted)
            self.trajectory.sample(t + pred.horizon, self.reference_ahead)
            out = ctl.step(t + pred.horizon, self.predicted, self.reference_ahead, faults)
        if self._rotors:
            cmd[0], cmd[1], cmd[2], cmd[3] = motors_to_channels(self.airframe, out[0], out[1], out[2], out[3])
        else:
            cmd[0], cmd[1], cmd[2], cmd[3] = out[0], out[1], out[2], out[3]
        if pred is not None:  # what the vehicle will feel: eq. (3) with the fault status if the controller knows it
            eff = self.effective
            for i in range(4):
                eff[i] = cmd[i] if faults is None else (1.0 - faults.tau[i]) * cmd[i] + faults.bias[i]
            target, sent = ctl.attitude_target, self._target_sent
            sent[0], sent[1], sent[2] = target[0], target[1], target[2] - self.reference_ahead[9]
            pred.push(t, eff, sent)
        return cmd

    def account(self, t: float, dt: float, truth=None) -> bool:
        """Record the step of length dt (s) in the metrics, with the errors of ``truth`` (the true
        state, in process) or of the measured state; False once the flight has diverged."""
        state = self.state if truth is None else truth
        tracking_errors(state, self.reference, self.attitude_target(t), self.errors)
        return self.metrics.record(t, dt, self.errors, self.command, (state[6], state[7]))

    def log_row(self, t: float, truth=None) -> None:
        """Append one row of the log for the step last accounted (``truth`` as in :meth:`account`)."""
        s, ref, ctl = self.state if truth is None else truth, self.reference, self.controller
        self.log.rows.append((t, s[0], s[1], s[2], s[6], s[7], s[8], ref[0], ref[1], ref[2],
                              *self.attitude_target(t), *self.errors, *(f.prescribed(t) for f in self.funnels),
                              *self.command, *self._diagnostics()))

    def diagnostics_array(self, t: float) -> list[float]:
        """The diagnostics of the step last accounted, as they travel in DEBUG_FLOAT_ARRAY
        (quadftc.common.mavlink.conventions.DIAG_LOOP_FIELDS, then the controller's layout)."""
        ctl = self.controller
        return [*self.errors, *(f.prescribed(t) for f in self.funnels), *self.attitude_target(t), *self.command,
                *self._diagnostics()]

    def _diagnostics(self):
        """The controller's diagnostics in its layout's order (NaN for a name it did not give)."""
        values = self.controller.diagnostics()
        return (values.get(name, NAN) for name in self.controller.layout.fields)
