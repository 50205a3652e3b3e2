"""What the vehicle and the controller agree on over MAVLink, with no MAVLink code in it.

- Control group 0 (SET_ACTUATOR_CONTROL_TARGET): controls[0..2] = roll, pitch, yaw torque (FRD)
  divided by the airframe's torque limits (-1..1), controls[3] = thrust / thrust limit (0..1).
- Parameters (names of at most 16 characters): the airframe limits (read-only, ``QF_*``) and every
  fault of the vehicle (``SIM_*``, ArduPilot style). Fault parameters are in the MAVLink frames
  (NED/FRD, SI units); the vehicle converts them to the paper frame with quadftc.common.frames.
- Diagnostics: the controller node publishes DEBUG_FLOAT_ARRAY ``QFTC``: the loop's
  :data:`DIAG_LOOP_FIELDS` (paper frame), then the controller's own diagnostics. Their names are
  announced in a STATUSTEXT (:func:`layout_text`), and ``array_id`` names that announcement, so a
  viewer shows whatever controller flies (docs/mavlink.md, "Diagnostics").

Fault parameter groups (``n`` = 1..4, ``SIG`` = X Y Z VX VY VZ ROLL PTCH YAW P Q R,
``AX`` = X Y Z ROLL PTCH YAW). A *waveform group* ``NAME`` is the five parameters
``NAME`` (offset), ``NAME_A`` (amplitude), ``NAME_W`` (omega, rad/s), ``NAME_P`` (phase, rad),
``NAME_R`` (ramp rate, per s from START), meaning
``value(t) = NAME + NAME_A sin(NAME_W t + NAME_P) + NAME_R (t - START)``:

======================  ==================================================================
SIM_CFn_EN              1 enables channel fault n (1 thrust, 2 roll, 3 pitch, 4 yaw), eq. (3)
SIM_CFn_TAU (group)     loss of effectiveness tau_n (clipped to 0..1)
SIM_CFn_BIAS (group)    additive fault u_n^f, N (thrust) or N m (torques)
SIM_CFn_START/_STOP     active window, s (STOP <= START: no end)
SIM_MOTn_TYPE           0 none, 1 loss of effectiveness, 2 stuck, 3 off (motor n)
SIM_MOTn_VAL            LOE fraction 0..1, or stuck thrust N (< 0: stuck where it is)
SIM_MOTn_START/_STOP    active window, s
SIM_ENGINE_FAIL         ArduPilot: bitmask of motors (bit 0 = motor 1) scaled by ...
SIM_ENGINE_MUL          ... this thrust multiplier (1 = healthy)
SIM_S_SIG_BIAS          sensor bias (m, m/s, rad, rad/s)
SIM_S_SIG_DRIFT         sensor drift rate (unit/s from START)
SIM_S_SIG_SCALE         sensor scale factor (1 = healthy)
SIM_S_SIG_NOISE         Gaussian noise standard deviation
SIM_S_SIG_FRZ           1 freezes the reading
SIM_S_SIG_DROP          probability of losing each sample, 0..1
SIM_S_SIG_START/_STOP   active window of that signal's faults, s
SIM_D_AX (group)        disturbance d, m/s^2 (X, Y, Z) or rad/s^2 (ROLL, PTCH, YAW)
SIM_D_AX_START/_STOP    active window, s
SIM_LINK_*              link faults (sim_vehicle.linkfault.LinkFault): loss, burst, delay, jitter, dup
======================  ==================================================================
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

from quadftc.common.frames import AXIS_SIGN, CHANNEL_SIGN, SIGNAL_SIGN
from quadftc.common.waveform import Constant, Ramp, Sine, Sum, Waveform, Window, parse_waveform

CONTROL_GROUP = 0
#: Hz, the most samples per simulated second (QF_TLM_HZ): a sample's time_boot_ms counts milliseconds
MAX_SAMPLE_RATE = 1000.0
LOCKSTEP_MODE, REALTIME_MODE = 0, 1  #: sim-vehicle's HEARTBEAT custom_mode: how its clock runs
SENSOR_NAMES = ("X", "Y", "Z", "VX", "VY", "VZ", "ROLL", "PTCH", "YAW", "P", "Q", "R")
SIGNALS = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r")
AXIS_NAMES = ("X", "Y", "Z", "ROLL", "PTCH", "YAW")
AXES = ("x", "y", "z", "phi", "theta", "psi")
CHANNELS = ("thrust", "roll", "pitch", "yaw")
MOTOR_TYPES = (None, "loe", "stuck", "off")
WAVE_SUFFIXES = ("", "_A", "_W", "_P", "_R")
BIG = 1e6

DIAG_NAME = "QFTC"
#: the loop's part of every diagnostics array, first: tracking errors, the yardstick's funnels, the
#: controller's attitude target (rad) and the command U1..U4 (N, N m)
DIAG_LOOP_FIELDS = (
    "e_x", "e_y", "e_z", "e_phi", "e_theta", "e_psi",
    "rho_x", "rho_y", "rho_z", "rho_phi", "rho_theta", "rho_psi",
    "phi_d", "theta_d", "psi_d", "U1", "U2", "U3", "U4",
)
DIAG_FLOATS = 58  #: DEBUG_FLOAT_ARRAY.data
LAYOUT_PREFIX = "QFTC layout "
STATUSTEXT_CHARS = 50  #: STATUSTEXT.text: a longer text goes in chunks (id, chunk_seq)


def layout_text(label: str, panels: str) -> tuple[int, str]:
    """The announcement of a diagnostics layout, ``QFTC layout ID LABEL; PANELS`` (``panels`` as
    quadftc.control.contract.DiagnosticsLayout.encode), and ID, the array_id of the arrays that
    follow it: 1..65535, a checksum of label and panels (the same layout, the same id)."""
    label = label.replace(";", ",")
    array_id = zlib.crc32(f"{label};{panels}".encode()) % 65535 + 1
    return array_id, f"{LAYOUT_PREFIX}{array_id} {label}; {panels}"


def parse_layout_text(text: str) -> tuple[int, str, str]:
    """(array_id, label, panels) of a :func:`layout_text`; ValueError for anything else."""
    if not text.startswith(LAYOUT_PREFIX):
        raise ValueError("not a diagnostics layout")
    head, sep, panels = text[len(LAYOUT_PREFIX):].partition("; ")
    ident, _, label = head.partition(" ")
    if not sep or not ident.isdigit() or layout_text(label, panels)[0] != int(ident):
        raise ValueError(f"a damaged diagnostics layout: {text[:60]!r}")
    return int(ident), label, panels


def statustext_chunks(text: str) -> list[str]:
    """``text`` cut into STATUSTEXT chunks; the last is shorter than STATUSTEXT_CHARS (possibly
    empty), which marks the end of the sequence."""
    data = text.encode()
    return [data[i:i + STATUSTEXT_CHARS].decode(errors="replace") for i in range(0, len(data) + 1, STATUSTEXT_CHARS)]


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (<= 16 chars), default, bounds, whether integer-valued or read-only."""

    name: str
    default: float
    group: str
    doc: str
    lo: float = -BIG
    hi: float = BIG
    integer: bool = False
    readonly: bool = False

    def check(self, value: float) -> str:
        """'' if ``value`` is acceptable, else the reason it is not."""
        if self.readonly:
            return f"{self.name} is read-only"
        if not math.isfinite(value):
            return f"{self.name} must be finite"
        if not self.lo <= value <= self.hi:
            return f"{self.name} must lie in [{self.lo:g}, {self.hi:g}]"
        if self.integer and value != int(value):
            return f"{self.name} must be an integer"
        return ""


def _wave(prefix: str, group: str, what: str, offset_range=(-BIG, BIG)) -> list[ParamSpec]:
    lo, hi = offset_range
    return [ParamSpec(prefix, 0.0, group, f"{what}: offset", lo, hi),
            ParamSpec(prefix + "_A", 0.0, group, f"{what}: sine amplitude"),
            ParamSpec(prefix + "_W", 0.0, group, f"{what}: sine angular frequency, rad/s", -1e4, 1e4),
            ParamSpec(prefix + "_P", 0.0, group, f"{what}: sine phase, rad", -1e3, 1e3),
            ParamSpec(prefix + "_R", 0.0, group, f"{what}: ramp rate from START, per s")]


def _window(prefix: str, group: str) -> list[ParamSpec]:
    return [ParamSpec(prefix + "_START", 0.0, group, "active from this simulated time, s", 0.0, BIG),
            ParamSpec(prefix + "_STOP", 0.0, group, "inactive from this time, s (<= START: never)", 0.0, BIG)]


def _build_specs() -> tuple[ParamSpec, ...]:
    specs = [
        ParamSpec("QF_THR_MIN", 0.0, "limits", "thrust lower limit, N", readonly=True),
        ParamSpec("QF_THR_MAX", 0.0, "limits", "thrust upper limit (controls[3] = 1), N", readonly=True),
        ParamSpec("QF_TRQ_ROLL", 0.0, "limits", "roll torque limit (controls[0] = 1), N m", readonly=True),
        ParamSpec("QF_TRQ_PITCH", 0.0, "limits", "pitch torque limit (controls[1] = 1), N m", readonly=True),
        ParamSpec("QF_TRQ_YAW", 0.0, "limits", "yaw torque limit (controls[2] = 1), N m", readonly=True),
        ParamSpec("QF_RATE_HZ", 0.0, "limits", "physics rate, Hz", readonly=True),
        ParamSpec("QF_TLM_HZ", 0.0, "limits", "samples per simulated second", readonly=True),
    ]
    for n, ch in enumerate(CHANNELS, start=1):
        g, p = f"CF{n}", f"SIM_CF{n}"
        specs.append(ParamSpec(p + "_EN", 0.0, g, f"enable the {ch} channel fault (eq. 3)", 0, 1, integer=True))
        specs += _wave(p + "_TAU", g, f"{ch} loss of effectiveness tau")
        specs += _wave(p + "_BIAS", g, f"{ch} additive fault u^f")
        specs += _window(p, g)
    for n in range(1, 5):
        g, p = f"MOT{n}", f"SIM_MOT{n}"
        specs.append(ParamSpec(p + "_TYPE", 0.0, g, f"motor {n} fault: 0 none, 1 LOE, 2 stuck, 3 off", 0, 3, integer=True))
        specs.append(ParamSpec(p + "_VAL", 0.0, g, "LOE fraction 0..1 or stuck thrust N (< 0: where it is)", -1, BIG))
        specs += _window(p, g)
    specs.append(ParamSpec("SIM_ENGINE_FAIL", 0.0, "ENGINE", "motors scaled by SIM_ENGINE_MUL (bit 0 = motor 1)", 0, 15, integer=True))
    specs.append(ParamSpec("SIM_ENGINE_MUL", 1.0, "ENGINE", "thrust multiplier of the failed motors", 0.0, 1.0))
    for name in SENSOR_NAMES:
        g, p = f"S_{name}", f"SIM_S_{name}"
        specs += [ParamSpec(p + "_BIAS", 0.0, g, f"{name} sensor bias"),
                  ParamSpec(p + "_DRIFT", 0.0, g, f"{name} sensor drift rate, per s"),
                  ParamSpec(p + "_SCALE", 1.0, g, f"{name} sensor scale factor"),
                  ParamSpec(p + "_NOISE", 0.0, g, f"{name} Gaussian noise std", 0.0, BIG),
                  ParamSpec(p + "_FRZ", 0.0, g, f"1 freezes the {name} reading", 0, 1, integer=True),
                  ParamSpec(p + "_DROP", 0.0, g, "probability of losing a sample", 0.0, 1.0)]
        specs += _window(p, g)
    for name in AXIS_NAMES:
        g, p = f"D_{name}", f"SIM_D_{name}"
        specs += _wave(p, g, f"{name} disturbance (m/s^2 or rad/s^2)")
        specs += _window(p, g)
    specs += [
        ParamSpec("SIM_LINK_LOSS", 0.0, "LINK",
                  "probability of losing a telemetry sample (down) and an actuator command (up), each drawn", 0.0, 1.0),
        ParamSpec("SIM_LINK_BURST", 1.0, "LINK",
                  "mean length of a loss burst, datagrams (1, or below 1/(1-LOSS): independent)", 1.0, 1e4),
        ParamSpec("SIM_LINK_DELAY", 0.0, "LINK", "added command latency, ms of simulated time", 0.0, 1e4),
        ParamSpec("SIM_LINK_JITTER", 0.0, "LINK", "random extra latency 0..JITTER, ms (reorders)", 0.0, 1e4),
        ParamSpec("SIM_LINK_DUP", 0.0, "LINK", "probability of sending a sample twice", 0.0, 1.0),
        ParamSpec("SIM_LINK_SEED", 1.0, "LINK", "seed of the link fault's random draws (another value starts them again)", 0, 2**31 - 1, integer=True),
    ]
    assert all(len(s.name) <= 16 for s in specs), [s.name for s in specs if len(s.name) > 16]
    return tuple(specs)


PARAMS: tuple[ParamSpec, ...] = _build_specs()
PARAM_BY_NAME = {s.name: s for s in PARAMS}
PARAM_INDEX = {s.name: i for i, s in enumerate(PARAMS)}
GROUPS: dict[str, tuple[str, ...]] = {}
for _s in PARAMS:
    GROUPS.setdefault(_s.group, ())
    GROUPS[_s.group] += (_s.name,)


def default_values() -> dict[str, float]:
    return {s.name: s.default for s in PARAMS}


# --- parameters -> paper-frame fault specs (sim_vehicle.faults form) --------------------------------

def _waveform(values, prefix: str, start: float, sign: float = 1.0) -> Waveform:
    ofs, amp, omega, phase, rate = (values[prefix + s] for s in WAVE_SUFFIXES)
    terms = []
    if ofs:
        terms.append(Constant(sign * ofs))
    if amp:
        terms.append(Sine(0.0, sign * amp, omega, phase))
    if rate:
        terms.append(Ramp(start, sign * rate))
    if not terms:
        return Constant(0.0)
    return terms[0] if len(terms) == 1 else Sum(tuple(terms))


def _window_fields(values, prefix: str) -> dict:
    start, stop = values[prefix + "_START"], values[prefix + "_STOP"]
    out = {"start": start}
    if stop > start:
        out["stop"] = stop
    return out


def _wave_is_zero(values, prefix: str) -> bool:
    return not any(values[prefix + s] for s in ("", "_A", "_R"))


def group_fault_specs(group: str, values) -> list[dict]:
    """The paper-frame fault specs (sim_vehicle.faults.parse_fault form) of one parameter group."""
    if group.startswith("CF"):
        n = int(group[2:])
        p = f"SIM_CF{n}"
        if not values[p + "_EN"]:
            return []
        win = _window_fields(values, p)
        sign = CHANNEL_SIGN[n - 1]
        return [{"kind": "channel", "channel": CHANNELS[n - 1],
                 "tau": _waveform(values, p + "_TAU", win["start"]).to_spec(),
                 "bias": _waveform(values, p + "_BIAS", win["start"], sign).to_spec(), **win}]
    if group.startswith("MOT"):
        n = int(group[3:])
        p = f"SIM_MOT{n}"
        kind = MOTOR_TYPES[int(values[p + "_TYPE"])]
        if kind is None:
            return []
        spec = {"kind": "motor", "motor": n, "type": kind, **_window_fields(values, p)}
        if kind == "loe" or (kind == "stuck" and values[p + "_VAL"] >= 0):
            spec["value"] = values[p + "_VAL"]
        return [spec]
    if group == "ENGINE":
        mask, mul = int(values["SIM_ENGINE_FAIL"]), values["SIM_ENGINE_MUL"]
        if mul >= 1.0:
            return []
        return [{"kind": "motor", "motor": n, "type": "loe", "value": 1.0 - mul}
                for n in range(1, 5) if mask & (1 << (n - 1))]
    if group.startswith("S_"):
        name = group[2:]
        i = SENSOR_NAMES.index(name)
        p = f"SIM_S_{name}"
        win = _window_fields(values, p)
        base = {"kind": "sensor", "signal": SIGNALS[i], **win}
        out = []  # in the order of SENSOR_FIELDS, the order the vehicle applies them in
        if values[p + "_BIAS"]:
            out.append({**base, "type": "bias", "value": SIGNAL_SIGN[i] * values[p + "_BIAS"]})
        if values[p + "_DRIFT"]:
            out.append({**base, "type": "drift", "value": SIGNAL_SIGN[i] * values[p + "_DRIFT"]})
        if values[p + "_SCALE"] != 1.0:
            out.append({**base, "type": "scale", "value": values[p + "_SCALE"]})
        if values[p + "_NOISE"]:
            out.append({**base, "type": "noise", "value": values[p + "_NOISE"], "seed": 7919 * (i + 1)})
        if values[p + "_FRZ"]:
            out.append({**base, "type": "freeze"})
        if values[p + "_DROP"]:
            out.append({**base, "type": "dropout", "value": values[p + "_DROP"], "seed": 104729 * (i + 1)})
        return out
    if group.startswith("D_"):
        name = group[2:]
        i = AXIS_NAMES.index(name)
        p = f"SIM_D_{name}"
        if _wave_is_zero(values, p):
            return []
        win = _window_fields(values, p)
        return [{"kind": "disturbance", "axis": AXES[i],
                 "value": _waveform(values, p, win["start"], AXIS_SIGN[i]).to_spec(), **win}]
    return []


def _windowed(spec: dict, key: str) -> Window:
    return Window(parse_waveform(spec[key]), spec["start"], spec.get("stop", math.inf))


def channel_fault_windows(values) -> list[tuple[Waveform, Waveform] | None]:
    """For the controller's fault status: per channel (tau, bias) as windowed paper-frame waveforms."""
    out = []
    for n in range(1, 5):
        specs = group_fault_specs(f"CF{n}", values)
        out.append((_windowed(specs[0], "tau"), _windowed(specs[0], "bias")) if specs else None)
    return out


def disturbance_windows(values) -> list[Waveform | None]:
    """The injected disturbance d per axis (x, y, z, phi, theta, psi; paper frame), or None."""
    out = []
    for name in AXIS_NAMES:
        specs = group_fault_specs(f"D_{name}", values)
        out.append(_windowed(specs[0], "value") if specs else None)
    return out


# --- paper-frame fault specs -> parameters (to inject a scenario over MAVLink) ---------------------

class NotRepresentable(ValueError):
    """A fault spec that the parameter vocabulary cannot express."""


#: sensor fault type -> its SIM_S_SIG_* parameter, in the one order in which the vehicle applies the
#: faults of a signal (group_fault_specs), whatever order they were listed in
SENSOR_FIELDS = {"bias": "_BIAS", "drift": "_DRIFT", "scale": "_SCALE", "noise": "_NOISE", "freeze": "_FRZ",
                 "dropout": "_DROP"}
#: The pairs of sensor fault types whose order on one signal matters (constant values, one window):
#: scale multiplies what bias, drift and noise add, or not; freeze holds the value at onset, which
#: a drift (0 at onset) or noise applied after it moves on. Bias, drift and noise add (commute),
#: freeze after a constant bias or scale holds what they give, dropout changes no value.
_ORDER_MATTERS = {frozenset(pair) for pair in (("scale", "bias"), ("scale", "drift"), ("scale", "noise"),
                                               ("freeze", "drift"), ("freeze", "noise"))}


def _acts(kind: str, value: float) -> bool:
    """Whether a sensor fault changes the reading at all (bias or drift 0, scale 1, noise <= 0 do not)."""
    return not ((kind in ("bias", "drift") and value == 0) or (kind == "scale" and value == 1)
                or (kind == "noise" and value <= 0))


def sensor_order_conflict(faults: list[tuple[str, float]]) -> tuple[int, int] | None:
    """The first pair ``(i, j)``, i < j, of the sensor faults (type, constant value) of one signal, in
    the order they are listed (in process, the order they apply in), whose effect differs when the
    vehicle applies them in SENSOR_FIELDS order; None if the vehicle's order gives the same reading.

    A fault that does not change the reading (bias or drift 0, scale 1, noise <= 0) is in no conflict.
    """
    rank = list(SENSOR_FIELDS)
    acting = [(i, kind) for i, (kind, value) in enumerate(faults) if _acts(kind, value)]
    for a, (i, first) in enumerate(acting):
        for j, second in acting[a + 1:]:
            if rank.index(first) > rank.index(second) and frozenset((first, second)) in _ORDER_MATTERS:
                return i, j
    return None


def sensor_order_message(signal: str, first: str, first_at: str, second: str) -> str:
    """Why sensor fault type ``first`` (at ``first_at``) then ``second`` on ``signal`` cannot be sent."""
    return (f"on signal {signal}, {first} ({first_at}) then {second} is not what the vehicle flies: it applies the sensor "
            f"faults of a signal in the order {', '.join(SENSOR_FIELDS)}, and {second} then {first} gives a "
            f"different reading (docs/faults.md, Stages and their order)")


def _wave_params(spec, prefix: str, start: float, sign: float, where: str) -> dict[str, float]:
    w = parse_waveform(spec, where)
    terms = w.terms if isinstance(w, Sum) else (w,)
    out = {prefix + s: 0.0 for s in WAVE_SUFFIXES}
    sines = 0
    for term in terms:
        if isinstance(term, Constant):
            out[prefix] += sign * term.value
        elif isinstance(term, Sine):
            sines += 1
            out[prefix] += sign * term.offset
            out[prefix + "_A"], out[prefix + "_W"], out[prefix + "_P"] = sign * term.amplitude, term.omega, term.phase
        elif isinstance(term, Ramp) and term.start == start and math.isinf(term.stop):
            out[prefix + "_R"] += sign * term.slope
        else:
            raise NotRepresentable(f"{where}: {term.to_spec()} has no parameter form")
    if sines > 1:
        raise NotRepresentable(f"{where}: more than one sine has no parameter form")
    return out


def _window_params(spec, prefix: str, where: str) -> dict[str, float]:
    start, stop = float(spec.get("start", 0.0)), float(spec.get("stop", 0.0))
    if start < 0 or math.isinf(start):
        raise NotRepresentable(f"{where}.start: must be a time >= 0 s for {prefix}_START")
    return {prefix + "_START": start, prefix + "_STOP": 0.0 if math.isinf(stop) else stop}


def params_for_faults(specs: list[dict], path: str = "faults") -> dict[str, float]:
    """Parameters (NED/FRD) that make the vehicle apply the paper-frame fault ``specs``.

    Supports one fault per channel, motor, sensor signal and kind, and disturbance axis, with the
    waveform vocabulary of the parameters, and the sensor faults of a signal in an order whose
    effect is the vehicle's (:func:`sensor_order_conflict`); raises NotRepresentable otherwise,
    with a message that starts with the fault's place, ``PATH[i]`` (``path`` names the list).
    """
    out: dict[str, float] = {}
    set_by: dict[str, int] = {}  #: parameter -> index of the fault that set it
    sensor_faults: dict[str, list[tuple[int, str, float]]] = {}  #: signal -> (index, type, value), as listed

    def put(items: dict):
        for k, v in items.items():
            shared_window = k.endswith(("_START", "_STOP")) and out.get(k) == v  # the faults of a sensor signal
            if k in out and not shared_window:
                raise NotRepresentable(
                    f"{where}: sets {k}, which {path}[{set_by[k]}] set: the parameters hold one fault per channel, motor "
                    "and disturbance axis, one per type on each sensor signal, and one window per sensor signal")
            out[k], set_by[k] = v, set_by.get(k, i)

    for i, spec in enumerate(specs):
        where = f"{path}[{i}]"
        kind = spec.get("kind")
        if kind == "channel":
            n = CHANNELS.index(spec["channel"]) + 1
            p = f"SIM_CF{n}"
            win = _window_params(spec, p, where)
            put({p + "_EN": 1.0, **win})
            put(_wave_params(spec.get("tau", 0.0), p + "_TAU", win[p + "_START"], 1.0, where + ".tau"))
            put(_wave_params(spec.get("bias", 0.0), p + "_BIAS", win[p + "_START"], CHANNEL_SIGN[n - 1], where + ".bias"))
        elif kind == "motor":
            p = f"SIM_MOT{int(spec['motor'])}"
            kind_index = MOTOR_TYPES.index(spec["type"])
            value = spec.get("value", -1.0 if spec["type"] == "stuck" else 0.0)
            if not isinstance(value, (int, float)):
                raise NotRepresentable(f"{where}.value: only a constant has a parameter form")
            put({p + "_TYPE": float(kind_index), p + "_VAL": float(value), **_window_params(spec, p, where)})
        elif kind == "sensor":
            i_sig = SIGNALS.index(spec["signal"])
            p = f"SIM_S_{SENSOR_NAMES[i_sig]}"
            field = SENSOR_FIELDS[spec["type"]]
            value = spec.get("value", 1.0)
            if not isinstance(value, (int, float)):
                raise NotRepresentable(f"{where}.value: only a constant has a parameter form")
            sign = SIGNAL_SIGN[i_sig] if field in ("_BIAS", "_DRIFT") else 1.0
            put({p + field: sign * float(value), **_window_params(spec, p, where)})
            sensor_faults.setdefault(spec["signal"], []).append((i, spec["type"], float(value)))
        elif kind == "disturbance":
            i_ax = AXES.index(spec["axis"])
            p = f"SIM_D_{AXIS_NAMES[i_ax]}"
            win = _window_params(spec, p, where)
            put(win)
            put(_wave_params(spec["value"], p, win[p + "_START"], AXIS_SIGN[i_ax], where + ".value"))
        else:
            raise NotRepresentable(f"{where}.kind: {kind!r} has no parameter form")
    for signal, listed in sensor_faults.items():
        conflict = sensor_order_conflict([(kind, value) for _, kind, value in listed])
        if conflict:
            (i, first, _), (j, second, _) = (listed[k] for k in conflict)
            raise NotRepresentable(f"{path}[{j}]: {sensor_order_message(signal, first, f'{path}[{i}]', second)}; "
                                   f"list {second} before {first}")
    return out


# --- control group 0 --------------------------------------------------------------------------------

def normalise_command(u1: float, u2: float, u3: float, u4: float, limits, out: list) -> None:
    """Paper-frame U1..U4 (N, N m) -> controls[0..3] of group 0 in ``out`` (FRD, normalised).

    ``limits`` = (thrust_max, roll_max, pitch_max, yaw_max) as the vehicle publishes them.
    """
    thrust_max, roll_max, pitch_max, yaw_max = limits
    out[0] = CHANNEL_SIGN[1] * u2 / roll_max
    out[1] = CHANNEL_SIGN[2] * u3 / pitch_max
    out[2] = CHANNEL_SIGN[3] * u4 / yaw_max
    out[3] = u1 / thrust_max


def denormalise_controls(controls, limits) -> tuple[float, float, float, float]:
    """Inverse of :func:`normalise_command`: group-0 controls -> paper-frame U1..U4."""
    thrust_max, roll_max, pitch_max, yaw_max = limits
    return (controls[3] * thrust_max,
            CHANNEL_SIGN[1] * controls[0] * roll_max,
            CHANNEL_SIGN[2] * controls[1] * pitch_max,
            CHANNEL_SIGN[3] * controls[2] * yaw_max)
