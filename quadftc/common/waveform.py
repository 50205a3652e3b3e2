"""Time functions for fault values: a small declarative vocabulary, never ``eval``.

Every fault value (tau_i, u_i^f, a sensor bias, a disturbance ...) is a :class:`Waveform`, a
callable ``w(t) -> float`` of simulated time t in seconds. The vocabulary:

=========  ===========================================  ==========================================
kind       value at time t                              spec (TOML / dict form)
=========  ===========================================  ==========================================
constant   ``value``                                    ``{constant = 0.5}`` or a bare number
step       0 before ``at``, ``value`` from ``at`` on     ``{step = {at = 8, value = 4}}``
ramp       ``slope * (t - start)`` from ``start`` on,    ``{ramp = {start = 8, slope = 0.1,
           held at its value at ``stop``                 stop = 12}}``
sine       ``offset + amplitude*sin(omega*t + phase)``   ``{sine = {offset = 0.5, amplitude = 0.2,
           (omega in rad/s, phase in rad, t global)      omega = 1.0, phase = 0}}``
sum        sum of the terms                              ``{sum = [spec, spec, ...]}``
window     ``of(t)`` for ``start <= t < stop``, else 0   ``{window = {start = 8, of = spec}}``
=========  ===========================================  ==========================================

The paper's case 3 fault tau_z = 0.5 + 0.2 sin t from t = 8 s is
``{window = {start = 8, of = {sine = {offset = 0.5, amplitude = 0.2, omega = 1}}}}``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

INF = math.inf


class WaveformError(ValueError):
    """A bad waveform spec; the message gives the path of the offending field."""


class Waveform:
    """A scalar function of simulated time, t in s."""

    def __call__(self, t: float) -> float:  # pragma: no cover - interface
        raise NotImplementedError

    def to_spec(self) -> Any:
        """The declarative form that :func:`parse_waveform` reads back."""
        raise NotImplementedError  # pragma: no cover - interface


@dataclass(frozen=True)
class Constant(Waveform):
    value: float

    def __call__(self, t: float) -> float:
        return self.value

    def to_spec(self) -> Any:
        return {"constant": self.value}


@dataclass(frozen=True)
class Step(Waveform):
    at: float
    value: float

    def __call__(self, t: float) -> float:
        return self.value if t >= self.at else 0.0

    def to_spec(self) -> Any:
        return {"step": {"at": self.at, "value": self.value}}


@dataclass(frozen=True)
class Ramp(Waveform):
    start: float
    slope: float
    stop: float = INF

    def __call__(self, t: float) -> float:
        if t <= self.start:
            return 0.0
        return self.slope * (min(t, self.stop) - self.start)

    def to_spec(self) -> Any:
        spec = {"start": self.start, "slope": self.slope}
        if self.stop != INF:
            spec["stop"] = self.stop
        return {"ramp": spec}


@dataclass(frozen=True)
class Sine(Waveform):
    offset: float = 0.0
    amplitude: float = 0.0
    omega: float = 1.0
    phase: float = 0.0

    def __call__(self, t: float) -> float:
        return self.offset + self.amplitude * math.sin(self.omega * t + self.phase)

    def to_spec(self) -> Any:
        return {"sine": {"offset": self.offset, "amplitude": self.amplitude, "omega": self.omega, "phase": self.phase}}


@dataclass(frozen=True)
class Sum(Waveform):
    terms: tuple[Waveform, ...]

    def __call__(self, t: float) -> float:
        total = 0.0
        for term in self.terms:
            total += term(t)
        return total

    def to_spec(self) -> Any:
        return {"sum": [term.to_spec() for term in self.terms]}


@dataclass(frozen=True)
class Window(Waveform):
    of: Waveform
    start: float = -INF
    stop: float = INF

    def __call__(self, t: float) -> float:
        return self.of(t) if self.start <= t < self.stop else 0.0

    def to_spec(self) -> Any:
        spec: dict[str, Any] = {"of": self.of.to_spec()}
        if self.start != -INF:
            spec["start"] = self.start
        if self.stop != INF:
            spec["stop"] = self.stop
        return {"window": spec}


ZERO = Constant(0.0)


def _num(value: Any, path: str, *, infinite_ok: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise WaveformError(f"{path}: expected a number, got {value!r}")
    try:
        x = float(value)
    except OverflowError:
        raise WaveformError(f"{path}: number out of range, got {value!r}") from None
    if math.isnan(x) or (math.isinf(x) and not infinite_ok):
        raise WaveformError(f"{path}: expected a finite number, got {value!r}")
    return x


def _fields(body: Any, path: str, required: tuple[str, ...], optional: Mapping[str, float]) -> dict[str, float]:
    if not isinstance(body, Mapping):
        raise WaveformError(f"{path}: expected a table of fields, got {body!r}")
    unknown = set(body) - set(required) - set(optional)
    if unknown:
        raise WaveformError(f"{path}: unknown field(s) {sorted(unknown)}; allowed: {list(required) + list(optional)}")
    out = dict(optional)
    for key in required:
        if key not in body:
            raise WaveformError(f"{path}: missing field '{key}'")
    for key, value in body.items():
        out[key] = _num(value, f"{path}.{key}", infinite_ok=key in ("start", "stop"))
    if out.get("stop", INF) < out.get("start", -INF):
        raise WaveformError(f"{path}.stop: must not be less than start")
    return out


def parse_waveform(spec: Any, path: str = "waveform") -> Waveform:
    """Build a :class:`Waveform` from its declarative spec (see the module docstring)."""
    if isinstance(spec, Waveform):
        return spec
    if isinstance(spec, (int, float)) and not isinstance(spec, bool):
        return Constant(_num(spec, path))
    if not isinstance(spec, Mapping) or len(spec) != 1:
        raise WaveformError(f"{path}: expected a number or a table with exactly one of {sorted(_KINDS)}, got {spec!r}")
    (kind, body), = spec.items()
    if kind not in _KINDS:
        raise WaveformError(f"{path}: unknown waveform kind '{kind}'; known: {sorted(_KINDS)}")
    return _KINDS[kind](body, f"{path}.{kind}")


def _parse_window(body: Any, path: str) -> Waveform:
    if not isinstance(body, Mapping):
        raise WaveformError(f"{path}: expected a table with fields 'of', 'start', 'stop'")
    if "of" not in body:
        raise WaveformError(f"{path}: missing field 'of'")
    rest = {k: v for k, v in body.items() if k != "of"}
    bounds = _fields(rest, path, (), {"start": -INF, "stop": INF})
    return Window(parse_waveform(body["of"], f"{path}.of"), bounds["start"], bounds["stop"])


def _parse_sum(body: Any, path: str) -> Waveform:
    if not isinstance(body, list) or not body:
        raise WaveformError(f"{path}: expected a non-empty list of waveforms")
    return Sum(tuple(parse_waveform(term, f"{path}[{i}]") for i, term in enumerate(body)))


_KINDS = {
    "constant": lambda body, path: Constant(_num(body, path)),
    "step": lambda body, path: Step(**_fields(body, path, ("at", "value"), {})),
    "ramp": lambda body, path: Ramp(**_fields(body, path, ("start", "slope"), {"stop": INF})),
    "sine": lambda body, path: Sine(**_fields(body, path, (), {"offset": 0.0, "amplitude": 0.0, "omega": 1.0, "phase": 0.0})),
    "sum": _parse_sum,
    "window": _parse_window,
}
