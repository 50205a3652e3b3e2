"""The fault model of the simulated vehicle: each kind one small class, all combinable at once.

Stages, in the order the vehicle applies them in every step (see docs/faults.md)::

    controller command U1..U4
      -> channel limits (airframe)
      -> channel faults      ChannelFault   U_i^f = U_i (1 - tau_i) + u_i^f      (paper eq. 3)
      -> mixer (eq. 2, inverse: U -> rotor thrusts T_1..T_4)
      -> motor faults        MotorFault     loss of effectiveness, stuck, off
      -> motor limits (airframe, when per-motor limits are set)
      -> dynamics (eq. 1)    + Disturbance  d added to the accelerations

    truth state -> sensor faults  SensorFault  bias, drift, scale, noise, freeze, dropout
                -> what the vehicle reports (the truth itself is never altered)

Conventions (paper frame, z up):

- channels :data:`CHANNELS` ``thrust, roll, pitch, yaw``: the paper's U1 (N), U2..U4 (N m);
- motors 1..4 (rotor thrusts T_i in N, list index i - 1), numbered as in
  :mod:`quadftc.common.airframe`;
- signals :data:`SIGNALS`: index 0..11 of the 12-float measurement (m, m/s, rad, rad/s; ``p, q, r``
  are the Euler-angle rates);
- disturbance axes :data:`AXES`: ``x, y, z`` in m/s^2, ``phi, theta, psi`` in rad/s^2.

Every fault value is a :class:`quadftc.common.waveform.Waveform` evaluated at the global simulated time t
(s), not at the time since the fault's onset. Every fault has an active window
``start <= t < stop`` (default: always) outside which it does nothing.

The per-step methods (``apply*``, :meth:`FaultSet.measure`, :meth:`FaultSet.disturbances`,
:meth:`FaultSet.channel_status`) run at the vehicle rate (1 kHz): they fill caller-owned lists
in place and allocate no lists or dicts. :meth:`FaultSet.add` and :meth:`FaultSet.remove` rebuild
the per-stage tuples and swap them in, so a step running concurrently sees either the old or the
new set, never a half-built one.
"""

from __future__ import annotations

import math
import random
from typing import Any, ClassVar, Iterable, Iterator, Mapping

from quadftc.common.waveform import ZERO, Constant, Waveform, WaveformError, parse_waveform

INF = math.inf

CHANNELS = ("thrust", "roll", "pitch", "yaw")
"""Channel names: the paper's inputs U1 (N), U2, U3, U4 (N m)."""
MOTORS = (1, 2, 3, 4)
"""Motor numbers; rotor thrust T_i (N) is list index i - 1."""
SIGNALS = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r")
"""Measurement names, index 0..11 of the 12-float measurement (m, m/s, rad, rad/s)."""
AXES = ("x", "y", "z", "phi", "theta", "psi")
"""Disturbance axes: x, y, z in m/s^2; phi, theta, psi in rad/s^2."""
STAGES = ("channel", "motor", "sensor", "disturbance")
"""Fault stages, also the ``kind`` field of a fault spec."""
MOTOR_KINDS = ("loe", "stuck", "off")
SENSOR_KINDS = ("bias", "drift", "scale", "noise", "freeze", "dropout")

_ZERO6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class FaultError(ValueError):
    """A bad fault spec or argument; the message starts with the path of the offending field."""


# --- validation helpers --------------------------------------------------------------------------


def _clip01(x: float) -> float:
    return 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)


def _choice(value: Any, path: str, names: tuple[str, ...], what: str) -> str:
    if not isinstance(value, str) or value not in names:
        raise FaultError(f"{path}: unknown {what} {value!r}; expected one of {', '.join(names)}")
    return value


def _time(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FaultError(f"{path}: expected a time in s, got {value!r}")
    try:
        value = float(value)
    except OverflowError:
        raise FaultError(f"{path}: number out of range") from None
    if math.isnan(value):
        raise FaultError(f"{path}: expected a time in s, got nan")
    return value


def _wave(spec: Any, path: str) -> Waveform:
    try:
        return parse_waveform(spec, path)
    except WaveformError as exc:
        raise FaultError(str(exc)) from None
    except OverflowError:
        raise FaultError(f"{path}: number out of range") from None


def _wave_spec(w: Waveform) -> Any:
    """A waveform's spec, a constant written as a bare number."""
    return w.value if isinstance(w, Constant) else w.to_spec()


# --- the faults ----------------------------------------------------------------------------------


class Fault:
    """Common interface: a stage, an active window ``[start, stop)`` in s, ``reset`` and ``to_spec``."""

    stage: ClassVar[str] = ""

    def __init__(self, start: float, stop: float, path: str):
        self.start = _time(start, f"{path}.start")  #: onset, s (inclusive)
        self.stop = _time(stop, f"{path}.stop")  #: end, s (exclusive)
        if not self.start < self.stop:
            raise FaultError(f"{path}.stop: must be later than start ({self.start}), got {self.stop}")

    def is_active(self, t: float) -> bool:
        """True for ``start <= t < stop`` (t in s)."""
        return self.start <= t < self.stop

    def reset(self) -> None:
        """Forget any internal memory (held values, random streams), as at the start of a run."""

    def to_spec(self) -> dict[str, Any]:
        """The dict (TOML) form that :func:`parse_fault` reads back."""
        raise NotImplementedError  # pragma: no cover - interface

    def _window_spec(self, spec: dict[str, Any]) -> dict[str, Any]:
        if self.start != -INF:
            spec["start"] = self.start
        if self.stop != INF:
            spec["stop"] = self.stop
        return spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.to_spec()!r})"


class ChannelFault(Fault):
    """Actuator fault on one channel, the paper's eq. (3): ``U_i^f = U_i (1 - tau_i) + u_i^f``.

    ``tau`` (dimensionless, clipped to [0, 1] at every step) is the loss of effectiveness;
    ``bias`` is the additive fault u_i^f in the channel's unit (N for thrust, N m for the torques).
    """

    stage = "channel"

    def __init__(self, channel: str, tau: Any = ZERO, bias: Any = ZERO, start: float = -INF, stop: float = INF,
                 *, path: str = "ChannelFault"):
        super().__init__(start, stop, path)
        self.channel = _choice(channel, f"{path}.channel", CHANNELS, "channel")
        self.index = CHANNELS.index(self.channel)  #: index into U1..U4
        self.tau = _wave(tau, f"{path}.tau")  #: tau_i(t), 1
        self.bias = _wave(bias, f"{path}.bias")  #: u_i^f(t), N or N m

    def apply(self, t: float, u: list) -> None:
        """Apply eq. (3) to the 4-list ``u`` (U1 N, U2..U4 N m) in place."""
        if self.start <= t < self.stop:
            i = self.index
            u[i] = u[i] * (1.0 - _clip01(self.tau(t))) + self.bias(t)

    def to_spec(self) -> dict[str, Any]:
        spec: dict[str, Any] = {"kind": "channel", "channel": self.channel}
        if self.tau != ZERO:
            spec["tau"] = _wave_spec(self.tau)
        if self.bias != ZERO:
            spec["bias"] = _wave_spec(self.bias)
        return self._window_spec(spec)


class MotorFault(Fault):
    """Fault of one rotor, acting on its thrust T_i (N) after the mixer.

    kinds: ``loe`` T_i *= 1 - clip(value(t), 0, 1) (loss of effectiveness);
    ``stuck`` T_i = value(t) N, or, with no value, the thrust it had at the first active step
    (remembered until :meth:`reset`); ``off`` T_i = 0.
    """

    stage = "motor"

    def __init__(self, motor: int, kind: str, value: Any = None, start: float = -INF, stop: float = INF,
                 *, path: str = "MotorFault"):
        super().__init__(start, stop, path)
        if isinstance(motor, bool) or not isinstance(motor, int) or motor not in MOTORS:
            raise FaultError(f"{path}.motor: expected a motor number 1, 2, 3 or 4, got {motor!r}")
        self.motor = motor
        self.index = motor - 1  #: index into T_1..T_4
        self.kind = _choice(kind, f"{path}.type", MOTOR_KINDS, "motor fault type")
        if kind == "loe" and value is None:
            raise FaultError(f"{path}.value: missing required field (loss of effectiveness 0..1 for type 'loe')")
        if kind == "off" and value is not None:
            raise FaultError(f"{path}.value: not allowed for type 'off'")
        self.value = None if value is None else _wave(value, f"{path}.value")  #: 1 (loe) or N (stuck)
        self._held: float | None = None

    def apply(self, t: float, thrusts: list) -> None:
        """Apply the fault to the 4-list of rotor thrusts (N) in place."""
        if not (self.start <= t < self.stop):
            return
        i = self.index
        kind = self.kind
        if kind == "loe":
            thrusts[i] *= 1.0 - _clip01(self.value(t))
        elif kind == "stuck":
            if self.value is not None:
                thrusts[i] = self.value(t)
            else:
                if self._held is None:
                    self._held = thrusts[i]
                thrusts[i] = self._held
        else:
            thrusts[i] = 0.0

    def reset(self) -> None:
        self._held = None

    def to_spec(self) -> dict[str, Any]:
        spec: dict[str, Any] = {"kind": "motor", "motor": self.motor, "type": self.kind}
        if self.value is not None:
            spec["value"] = _wave_spec(self.value)
        return self._window_spec(spec)


class SensorFault(Fault):
    """Fault of one reported signal y (a 12-list index, see :data:`SIGNALS`); the truth is untouched.

    kinds: ``bias`` y += value(t); ``drift`` y += value(t) * (t - start), value a rate per s
    (needs a finite start); ``scale`` y *= value(t); ``noise`` y += N(0, value(t)^2), value the
    standard deviation (<= 0: no noise); ``freeze`` y held at the value it had at the first active step
    (remembered until :meth:`reset`); ``dropout`` the sample is lost with probability
    clip(value(t), 0, 1) (default 1).

    ``noise`` and ``dropout`` draw from their own ``random.Random`` seeded from
    ``(seed, signal, type)``, so the streams are reproducible, restart on :meth:`reset`, and faults
    on different signals are independent even with the same seed.
    """

    stage = "sensor"

    _NEEDS_VALUE = ("bias", "drift", "scale", "noise")
    _RANDOM = ("noise", "dropout")

    def __init__(self, signal: str, kind: str, value: Any = None, start: float = -INF, stop: float = INF,
                 seed: int = 0, *, path: str = "SensorFault"):
        super().__init__(start, stop, path)
        self.signal = _choice(signal, f"{path}.signal", SIGNALS, "signal")
        self.index = SIGNALS.index(self.signal)  #: index into the 12-float measurement
        self.kind = _choice(kind, f"{path}.type", SENSOR_KINDS, "sensor fault type")
        if value is None:
            if kind in self._NEEDS_VALUE:
                raise FaultError(f"{path}.value: missing required field for type '{kind}'")
            if kind == "dropout":
                value = 1.0
        elif kind == "freeze":
            raise FaultError(f"{path}.value: not allowed for type 'freeze'")
        if kind == "drift" and not math.isfinite(self.start):
            raise FaultError(f"{path}.start: type 'drift' needs a finite start (y += value * (t - start))")
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise FaultError(f"{path}.seed: expected an integer, got {seed!r}")
        self.value = None if value is None else _wave(value, f"{path}.value")
        self.seed = seed
        self._rng = random.Random(self._stream())
        self._held: float | None = None

    def _stream(self) -> str:
        return f"{self.seed}/{self.signal}/{self.kind}"

    def apply(self, t: float, y: list) -> bool:
        """Apply the fault to the 12-list ``y`` in place; False if the sample is dropped."""
        if not (self.start <= t < self.stop):
            return True
        i = self.index
        kind = self.kind
        if kind == "bias":
            y[i] += self.value(t)
        elif kind == "drift":
            y[i] += self.value(t) * (t - self.start)
        elif kind == "scale":
            y[i] *= self.value(t)
        elif kind == "noise":
            sigma = self.value(t)
            if sigma > 0.0:
                y[i] += self._rng.gauss(0.0, sigma)
        elif kind == "freeze":
            if self._held is None:
                self._held = y[i]
            y[i] = self._held
        else:  # dropout
            return not (self._rng.random() < _clip01(self.value(t)))
        return True

    def reset(self) -> None:
        self._held = None
        self._rng.seed(self._stream())

    def to_spec(self) -> dict[str, Any]:
        spec: dict[str, Any] = {"kind": "sensor", "signal": self.signal, "type": self.kind}
        if self.value is not None:
            spec["value"] = _wave_spec(self.value)
        if self.kind in self._RANDOM:
            spec["seed"] = self.seed
        return self._window_spec(spec)


class Disturbance(Fault):
    """External disturbance d on one axis: m/s^2 for x, y, z; rad/s^2 for phi, theta, psi."""

    stage = "disturbance"

    def __init__(self, axis: str, value: Any, start: float = -INF, stop: float = INF,
                 *, path: str = "Disturbance"):
        super().__init__(start, stop, path)
        self.axis = _choice(axis, f"{path}.axis", AXES, "axis")
        self.index = AXES.index(self.axis)  #: index into d
        self.value = _wave(value, f"{path}.value")  #: d(t), m/s^2 or rad/s^2

    def apply(self, t: float, d: list) -> None:
        """Add value(t) to the 6-list ``d`` in place."""
        if self.start <= t < self.stop:
            d[self.index] += self.value(t)

    def to_spec(self) -> dict[str, Any]:
        return self._window_spec({"kind": "disturbance", "axis": self.axis, "value": _wave_spec(self.value)})


# --- the set -------------------------------------------------------------------------------------


class FaultSet:
    """Any number of faults of all stages at once; within a stage they apply in insertion order."""

    def __init__(self, faults: Iterable[Fault] = ()):
        self._faults: tuple[Fault, ...] = ()
        self._channel: tuple[ChannelFault, ...] = ()
        self._motor: tuple[MotorFault, ...] = ()
        self._sensor: tuple[SensorFault, ...] = ()
        self._disturbance: tuple[Disturbance, ...] = ()
        for fault in faults:
            self.add(fault)

    # management (not on the hot path)

    def _rebuild(self, faults: tuple[Fault, ...]) -> None:
        self._faults = faults
        self._channel = tuple(f for f in faults if isinstance(f, ChannelFault))
        self._motor = tuple(f for f in faults if isinstance(f, MotorFault))
        self._sensor = tuple(f for f in faults if isinstance(f, SensorFault))
        self._disturbance = tuple(f for f in faults if isinstance(f, Disturbance))

    def add(self, fault: Fault) -> Fault:
        """Append a fault (returned, for chaining); adding the same object twice is an error."""
        if not isinstance(fault, (ChannelFault, MotorFault, SensorFault, Disturbance)):
            raise TypeError(f"not a fault: {fault!r}")
        if fault in self:
            raise ValueError(f"fault already in the set: {fault!r}")
        self._rebuild(self._faults + (fault,))
        return fault

    def remove(self, fault: Fault) -> None:
        """Remove that fault object; ValueError if it is not in the set."""
        if fault not in self:
            raise ValueError(f"fault not in the set: {fault!r}")
        self._rebuild(tuple(f for f in self._faults if f is not fault))

    def clear(self) -> None:
        """Remove every fault."""
        self._rebuild(())

    @property
    def faults(self) -> tuple[Fault, ...]:
        """All faults, in insertion order."""
        return self._faults

    def active(self, t: float) -> tuple[Fault, ...]:
        """The faults active at t (s); allocates, so not for the hot path."""
        return tuple(f for f in self._faults if f.start <= t < f.stop)

    def reset(self) -> None:
        """Reset every fault's memory (held values, random streams)."""
        for f in self._faults:
            f.reset()

    def to_spec(self) -> list[dict[str, Any]]:
        """The list form that :func:`parse_faults` reads back."""
        return [f.to_spec() for f in self._faults]

    def __len__(self) -> int:
        return len(self._faults)

    def __iter__(self) -> Iterator[Fault]:
        return iter(self._faults)

    def __contains__(self, fault: object) -> bool:
        return any(f is fault for f in self._faults)

    def __repr__(self) -> str:
        return f"FaultSet({list(self._faults)!r})"

    # per-step (hot path)

    def apply_channels(self, t: float, u: list) -> None:
        """Apply the channel faults to the 4-list U1 (N), U2..U4 (N m) in place."""
        for f in self._channel:
            f.apply(t, u)

    def apply_motors(self, t: float, thrusts: list) -> None:
        """Apply the motor faults to the 4-list of rotor thrusts T_1..T_4 (N) in place."""
        for f in self._motor:
            f.apply(t, thrusts)

    def measure(self, t: float, truth, out: list) -> bool:
        """Copy the 12 truth floats into ``out`` and apply the sensor faults; False if any dropped."""
        out[:] = truth
        ok = True
        for f in self._sensor:
            if not f.apply(t, out):
                ok = False
        return ok

    def disturbances(self, t: float, d: list) -> None:
        """Fill the 6-list ``d`` (m/s^2 x3, rad/s^2 x3) with the sum of the active disturbances."""
        d[:] = _ZERO6
        for f in self._disturbance:
            f.apply(t, d)

    def channel_status(self, t: float, tau: list, bias: list) -> None:
        """Fill the 4-lists ``tau`` and ``bias`` with the combined channel fault at t (paper Fig. 2).

        All active channel faults together map U_i to ``U_i (1 - tau[i]) + bias[i]``: for faults
        k = 1..n on a channel in order, 1 - tau = prod_k (1 - tau_k) and
        bias = sum_k u_k^f prod_{j > k} (1 - tau_j).
        """
        tau[0] = tau[1] = tau[2] = tau[3] = 1.0  # accumulates the kept fraction 1 - tau
        bias[0] = bias[1] = bias[2] = bias[3] = 0.0
        for f in self._channel:
            if f.start <= t < f.stop:
                i = f.index
                keep = 1.0 - _clip01(f.tau(t))
                tau[i] *= keep
                bias[i] = bias[i] * keep + f.bias(t)
        tau[0] = 1.0 - tau[0]
        tau[1] = 1.0 - tau[1]
        tau[2] = 1.0 - tau[2]
        tau[3] = 1.0 - tau[3]


# --- parsing -------------------------------------------------------------------------------------

_COMMON = ("kind", "start", "stop")
_FIELDS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {  # kind -> (required, optional)
    "channel": (("channel",), ("tau", "bias")),
    "motor": (("motor", "type"), ("value",)),
    "sensor": (("signal", "type"), ("value", "seed")),
    "disturbance": (("axis", "value"), ()),
}


def parse_fault(spec: Mapping, path: str = "fault") -> Fault:
    """Build one fault from its dict / TOML form; :class:`FaultError` names the bad field.

    Examples: ``{kind = "channel", channel = "thrust", tau = 0.25, bias = 1.0, start = 8}``,
    ``{kind = "motor", motor = 2, type = "off", start = 5}``,
    ``{kind = "sensor", signal = "phi", type = "noise", value = 0.01, seed = 3}``,
    ``{kind = "disturbance", axis = "z", value = 5.0, start = 8}``.
    """
    if not isinstance(spec, Mapping):
        raise FaultError(f"{path}: expected a table describing a fault, got {spec!r}")
    if "kind" not in spec:
        raise FaultError(f"{path}.kind: missing required field; expected one of {', '.join(STAGES)}")
    kind = _choice(spec["kind"], f"{path}.kind", STAGES, "fault kind")
    required, optional = _FIELDS[kind]
    allowed = _COMMON[:1] + required + optional + _COMMON[1:]
    for key in spec:
        if key not in allowed:
            raise FaultError(f"{path}.{key}: unknown field for kind '{kind}'; allowed: {', '.join(allowed)}")
    for key in required:
        if key not in spec:
            raise FaultError(f"{path}.{key}: missing required field for kind '{kind}'")
    if kind == "sensor" and "seed" in spec and spec["type"] in SENSOR_KINDS and spec["type"] not in SensorFault._RANDOM:
        raise FaultError(f"{path}.seed: only applies to sensor types noise and dropout")
    window = {"start": spec.get("start", -INF), "stop": spec.get("stop", INF), "path": path}
    if kind == "channel":
        return ChannelFault(spec["channel"], spec.get("tau", ZERO), spec.get("bias", ZERO), **window)
    if kind == "motor":
        return MotorFault(spec["motor"], spec["type"], spec.get("value"), **window)
    if kind == "sensor":
        return SensorFault(spec["signal"], spec["type"], spec.get("value"), seed=spec.get("seed", 0), **window)
    return Disturbance(spec["axis"], spec["value"], **window)


def parse_faults(specs: Any, path: str = "faults") -> FaultSet:
    """Build a :class:`FaultSet` from a list of fault specs (``[[faults]]`` tables in TOML)."""
    if isinstance(specs, (str, bytes, Mapping)) or not isinstance(specs, (list, tuple)):
        raise FaultError(f"{path}: expected a list of fault tables, got {specs!r}")
    return FaultSet(parse_fault(spec, f"{path}[{i}]") for i, spec in enumerate(specs))
