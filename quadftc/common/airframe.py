"""Airframe parameters, input limits and the rotor mixer of the paper's eq. (2).

An airframe is a TOML data file (``quadftc/data/airframes/NAME.toml`` or any path) validated once
at load time; every error names the file and the field. Both the vehicle (the truth) and the
controller (its model of the vehicle) read the same :class:`Airframe`.

Frame: the paper's, z up (see :mod:`quadftc.common.frames`); body x forward, y left, z up (FLU).

Rotors: four, each at (x, y) in the body frame with a ``spin`` of +1 or -1, the sign of its
reaction torque about body z, and an ``output``, the index of its command in a simulator's
``controls[]`` (PX4 simulator API). Without a ``[[rotors]]`` list an airframe has the paper's
cross ("+") layout of eq. (2): 1 on +x, 2 on -y, 3 on -x, 4 on +y, spins -1, +1, -1, +1. The mixer
is then U = A T with rows  U1 = sum T_i,  U2 = sum y_i T_i,  U3 = sum -x_i T_i,
U4 = (C_d/C_t) sum spin_i T_i, which for the cross layout is exactly eq. (2).

``[simulator]`` (optional) describes how a PX4-API simulator flying this airframe reads its
commands and reports its state: see :class:`SimulatorTarget`.

Bounds, in each field's unit: every number lies within +-1e6 (:data:`NUMBER_MAX`; NaN, infinities
and integers beyond a float's range are refused). The fields that must be > 0 (mass, gravity,
inertia, arm_length, thrust_coefficient, drag_coefficient, the upper thrust limit, the torque
limits, motor_thrust_max, rotor_speed_max) must also be at least 1e-12 (:data:`POSITIVE_MIN`), and
so must the torque limits that motor_thrust_max gives through the rotor layout; drag, the rotor
inertia and the lower thrust limit are >= 0; rotor positions may have either sign. The vehicle
publishes the channel limits as float32 parameters (QF_*, docs/mavlink.md) and the ground side
divides by them: within these bounds they neither overflow float32 nor round to 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from quadftc.common.datafiles import is_real, read_toml, shipped

AIRFRAME_DIR = "data/airframes"
#: Bounds of every number of an airframe file, in the field's own unit (kg, m, N, N m, kg m^2 ...):
#: at most this magnitude ...
NUMBER_MAX = 1e6
#: ... and, for the fields that must be > 0, at least this: wide enough for any multirotor (a 30 g
#: Crazyflie's C_d is 7.8e-10 N m/(rad/s)^2), narrow enough that the limits the vehicle publishes
#: as float32 parameters (QF_THR_MAX, QF_TRQ_*; float32 ends at 3.4e38) neither overflow nor round
#: to 0, and that the derived limits (motor_thrust_max through the mixer) stay within float32 too
POSITIVE_MIN = 1e-12


class AirframeError(ValueError):
    """A bad airframe file; the message names the file and the field."""


@dataclass(frozen=True)
class Rotor:
    """One rotor: position x, y (m, body FLU), reaction-torque sign, simulator output index."""

    x: float
    y: float
    spin: int
    output: int


@dataclass(frozen=True)
class SimulatorTarget:
    """How a PX4-simulator-API target reads HIL_ACTUATOR_CONTROLS and fills HIL_STATE_QUATERNION."""

    command: str = "speed"  #: controls[i] is a fraction of the maximum rotor speed ("speed") or thrust ("thrust")
    rotor_speed_max: float = 1000.0  #: rad/s at controls[i] = 1 ("speed")
    body_rates: str = "frd"  #: frame of the reported body rates: "frd" (the API) or "flu"
    altitude: str = "amsl"  #: what the alt field carries: "amsl" altitude (mm) or "ned_z" (mm, down)


def cross_layout(arm: float) -> tuple[Rotor, ...]:
    """The paper's "+" layout of eq. (2)."""
    return (Rotor(arm, 0.0, -1, 0), Rotor(0.0, -arm, 1, 1), Rotor(-arm, 0.0, -1, 2), Rotor(0.0, arm, 1, 3))


def _invert4(m: list[list[float]]) -> tuple[tuple[float, ...], ...]:
    """Inverse of a 4 x 4 matrix (Gauss-Jordan with partial pivoting), load time only."""
    a = [row[:] + [1.0 if i == j else 0.0 for j in range(4)] for i, row in enumerate(m)]
    for c in range(4):
        pivot = max(range(c, 4), key=lambda r: abs(a[r][c]))
        if abs(a[pivot][c]) < 1e-12:
            raise ZeroDivisionError("singular mixer")
        a[c], a[pivot] = a[pivot], a[c]
        inv = 1.0 / a[c][c]
        a[c] = [v * inv for v in a[c]]
        for r in range(4):
            if r != c and a[r][c]:
                f = a[r][c]
                a[r] = [v - f * w for v, w in zip(a[r], a[c])]
    # round off the elimination's last-bit noise, so that simple layouts keep exact entries
    # (0.25, 0) and the hover equilibrium stays exact
    scale = max(abs(v) for row in a for v in row[4:])
    return tuple(tuple(0.0 if abs(v) < 1e-12 * scale else float(f"{v:.14g}") for v in row[4:]) for row in a)


@dataclass(frozen=True)
class Airframe:
    """Physical parameters of a quadrotor (paper Table 1) and its actuator limits.

    Channel limits bound the four paper inputs U1 (thrust, N) and U2..U4 (roll, pitch, yaw torque,
    N m). With ``motor_thrust_max`` set, the limits are per motor instead (the physically
    consistent model): channel limits are then derived from it through the mixer, and the vehicle
    clips each motor's thrust to [0, motor_thrust_max] after mixing.
    """

    name: str
    mass: float  #: m, kg
    gravity: float  #: g, m/s^2
    inertia: tuple[float, float, float]  #: I_x, I_y, I_z, kg m^2
    arm_length: float  #: L, m
    drag_translational: tuple[float, float, float]  #: K_x, K_y, K_z, N/(m/s)
    drag_rotational: tuple[float, float, float]  #: K_phi, K_theta, K_psi, N m/(rad/s) per m of arm
    thrust_coefficient: float  #: C_t, N/(rad/s)^2
    drag_coefficient: float  #: C_d, N m/(rad/s)^2 (not given in the paper; see docs)
    rotor_inertia: float  #: J_r, kg m^2
    thrust_min: float  #: lower bound of U1, N
    thrust_max: float  #: upper bound of U1, N
    torque_max: tuple[float, float, float]  #: |U2|, |U3|, |U4| bounds, N m
    motor_thrust_max: float | None = None  #: per-motor thrust bound, N (None: channel limits only)
    description: str = ""
    rotors: tuple[Rotor, ...] = ()  #: the four rotors (empty: the paper's cross layout)
    simulator: SimulatorTarget = SimulatorTarget()

    def __post_init__(self):
        rotors = self.rotors or cross_layout(self.arm_length)
        object.__setattr__(self, "rotors", rotors)
        ratio = self.drag_coefficient / self.thrust_coefficient
        mix = [[1.0] * 4, [r.y for r in rotors], [-r.x for r in rotors], [ratio * r.spin for r in rotors]]
        object.__setattr__(self, "mixer", tuple(tuple(row) for row in mix))
        object.__setattr__(self, "unmixer", _invert4(mix))
        object.__setattr__(self, "spins", tuple(r.spin for r in rotors))  #: each rotor's spin, in rotor order

    @property
    def hover_thrust(self) -> float:
        """Thrust that balances gravity, N."""
        return self.mass * self.gravity

    @property
    def yaw_ratio(self) -> float:
        """C_d / C_t: yaw torque per newton of rotor thrust, m."""
        return self.drag_coefficient / self.thrust_coefficient

    def clip_channels(self, u1: float, u2: float, u3: float, u4: float) -> tuple[float, float, float, float]:
        """Saturate the four channel inputs to the airframe's channel limits."""
        tx, ty, tz = self.torque_max
        lo, hi = self.thrust_min, self.thrust_max
        # comparisons, not min(max()): the same result in a fifth of the time (a hot path)
        return (lo if u1 < lo else hi if u1 > hi else u1, -tx if u2 < -tx else tx if u2 > tx else u2,
                -ty if u3 < -ty else ty if u3 > ty else u3, -tz if u4 < -tz else tz if u4 > tz else u4)


def channels_to_motors(af: Airframe, u1: float, u2: float, u3: float, u4: float) -> tuple[float, float, float, float]:
    """Inverse of the mixer (eq. 2): rotor thrusts T_i = C_t Omega_i^2 (N) that produce U1..U4."""
    a, b, c, d = af.unmixer
    return (a[0] * u1 + a[1] * u2 + a[2] * u3 + a[3] * u4,
            b[0] * u1 + b[1] * u2 + b[2] * u3 + b[3] * u4,
            c[0] * u1 + c[1] * u2 + c[2] * u3 + c[3] * u4,
            d[0] * u1 + d[1] * u2 + d[2] * u3 + d[3] * u4)


def motors_to_channels(af: Airframe, t1: float, t2: float, t3: float, t4: float) -> tuple[float, float, float, float]:
    """The mixer (eq. 2): channel inputs U1..U4 from rotor thrusts T_i (N)."""
    a, b, c, d = af.mixer
    return (a[0] * t1 + a[1] * t2 + a[2] * t3 + a[3] * t4,
            b[0] * t1 + b[1] * t2 + b[2] * t3 + b[3] * t4,
            c[0] * t1 + c[1] * t2 + c[2] * t3 + c[3] * t4,
            d[0] * t1 + d[1] * t2 + d[2] * t3 + d[3] * t4)


def rotor_speed_residual(af: Airframe, t1: float, t2: float, t3: float, t4: float) -> float:
    """The gyroscopic rotor speed varpi = sum spin_i Omega_i (-O1 + O2 - O3 + O4 for eq. 2), rad/s.

    The paper calls it "the sum of the rotor speeds"; the signed sum is the standard form (equal
    and opposite rotors cancel). Negative thrusts (possible under the paper's channel limits) are
    taken as zero speed.
    """
    k = 1.0 / af.thrust_coefficient
    s1, s2, s3, s4 = af.spins
    return (s1 * math.sqrt((0.0 if t1 < 0.0 else t1) * k) + s2 * math.sqrt((0.0 if t2 < 0.0 else t2) * k)
            + s3 * math.sqrt((0.0 if t3 < 0.0 else t3) * k) + s4 * math.sqrt((0.0 if t4 < 0.0 else t4) * k))


# --- loading -------------------------------------------------------------------------------------


def _number(src: str, table: dict, key: str, *, positive: bool = False, minimum: float | None = None) -> float:
    if key not in table:
        raise AirframeError(f"{src}: missing field '{key}'")
    value = table[key]
    if not is_real(value, NUMBER_MAX):
        raise AirframeError(f"{src}: field '{key}' must be a finite number of magnitude at most {NUMBER_MAX:g}, "
                            f"got {value!r}")
    if positive and value <= 0:
        raise AirframeError(f"{src}: field '{key}' must be > 0, got {value!r}")
    if positive and value < POSITIVE_MIN:
        raise AirframeError(f"{src}: field '{key}' must be at least {POSITIVE_MIN:g}, got {value!r}")
    if minimum is not None and value < minimum:
        raise AirframeError(f"{src}: field '{key}' must be >= {minimum}, got {value!r}")
    return float(value)


def _triple(src: str, table: dict, key: str, *, positive: bool = False, minimum: float | None = None) -> tuple[float, float, float]:
    value = table.get(key)
    if not isinstance(value, list) or len(value) != 3:
        raise AirframeError(f"{src}: field '{key}' must be a list of 3 numbers, got {value!r}")
    items = {f"{key}[{i}]": v for i, v in enumerate(value)}
    return tuple(_number(src, items, k, positive=positive, minimum=minimum) for k in items)  # type: ignore[return-value]


def _table(src: str, data: dict, key: str) -> dict:
    value = data.get(key)
    if not isinstance(value, dict):
        raise AirframeError(f"{src}: missing table [{key}]")
    return value


def airframe_from_dict(data: dict, source: str = "<airframe>") -> Airframe:
    """Build and validate an :class:`Airframe` from the parsed TOML document."""
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise AirframeError(f"{source}: field 'name' must be a non-empty string")
    body = _table(source, data, "body")
    drag = _table(source, data, "drag")
    rotor = _table(source, data, "rotor")
    limits = _table(source, data, "limits")
    b, d, r, lim = (f"{source}: [{t}]" for t in ("body", "drag", "rotor", "limits"))
    ct = _number(r, rotor, "thrust_coefficient", positive=True)
    cd = _number(r, rotor, "drag_coefficient", positive=True)
    arm = _number(b, body, "arm_length", positive=True)
    rotors = _rotors(source, data.get("rotors"), arm)
    motor_max = None
    if "motor_thrust_max" in limits:
        if "thrust" in limits or "torque" in limits:
            raise AirframeError(f"{lim}: give either 'motor_thrust_max' or 'thrust'+'torque', not both")
        motor_max = _number(lim, limits, "motor_thrust_max", positive=True)
        thrust_min, thrust_max = 0.0, 4.0 * motor_max
        # the largest torque each axis gets with every motor in [0, max] and the others at 0
        torque_max = (motor_max * sum(max(r.y, 0.0) for r in rotors),
                      motor_max * sum(max(-r.x, 0.0) for r in rotors),
                      motor_max * cd / ct * sum(max(r.spin, 0) for r in rotors))
        if min(torque_max) < POSITIVE_MIN:  # the GCS divides by them (QF_TRQ_*)
            raise AirframeError(f"{lim}: 'motor_thrust_max' gives torque limits {', '.join(f'{v:g}' for v in torque_max)}"
                                f" N m through the rotor layout; each must be at least {POSITIVE_MIN:g}")
    else:
        thrust = limits.get("thrust")
        if not isinstance(thrust, list) or len(thrust) != 2:
            raise AirframeError(f"{lim}: field 'thrust' must be [min, max] in N, got {thrust!r}")
        thrust_min = _number(lim, {"thrust[0]": thrust[0]}, "thrust[0]", minimum=0.0)
        thrust_max = _number(lim, {"thrust[1]": thrust[1]}, "thrust[1]", positive=True)
        if thrust_max <= thrust_min:
            raise AirframeError(f"{lim}: field 'thrust' needs min < max, got {thrust!r}")
        torque_max = _triple(lim, limits, "torque", positive=True)
    try:
        return Airframe(
            name=name,
            description=str(data.get("description", "")),
            mass=_number(b, body, "mass", positive=True),
            gravity=_number(b, body, "gravity", positive=True),
            inertia=_triple(b, body, "inertia", positive=True),
            arm_length=arm,
            drag_translational=_triple(d, drag, "translational", minimum=0.0),
            drag_rotational=_triple(d, drag, "rotational", minimum=0.0),
            thrust_coefficient=ct,
            drag_coefficient=cd,
            rotors=rotors,
            simulator=_simulator(source, data.get("simulator", {})),
            rotor_inertia=_number(r, rotor, "inertia", minimum=0.0),
            thrust_min=thrust_min,
            thrust_max=thrust_max,
            torque_max=torque_max,
            motor_thrust_max=motor_max,
        )
    except ZeroDivisionError:
        raise AirframeError(f"{source}: the rotors give a singular mixer (is the arm length or a position ~0?)") from None


def _rotors(source: str, table, arm: float) -> tuple[Rotor, ...]:
    if table is None:
        return cross_layout(arm)
    if not isinstance(table, list) or len(table) != 4:
        raise AirframeError(f"{source}: [[rotors]] must list exactly 4 rotors")
    out = []
    for i, rotor in enumerate(table):
        where = f"{source}: rotors[{i}]"
        if not isinstance(rotor, dict) or set(rotor) - {"position", "spin", "output"}:
            raise AirframeError(f"{where}: expected fields position = [x, y], spin = +1/-1, output = N")
        pos = rotor.get("position")
        if not isinstance(pos, list) or len(pos) != 2:
            raise AirframeError(f"{where}: field 'position' must be [x, y] in m (body x forward, y left)")
        x = _number(where, {"position[0]": pos[0]}, "position[0]")
        y = _number(where, {"position[1]": pos[1]}, "position[1]")
        spin, output = rotor.get("spin"), rotor.get("output", i)
        if spin not in (1, -1) or isinstance(spin, bool):
            raise AirframeError(f"{where}: field 'spin' must be 1 or -1 (sign of the reaction torque about body z up)")
        if isinstance(output, bool) or not isinstance(output, int) or not 0 <= output < 16:
            raise AirframeError(f"{where}: field 'output' must be an index 0..15 of HIL_ACTUATOR_CONTROLS.controls")
        out.append(Rotor(x, y, spin, output))
    if len({r.output for r in out}) != 4:
        raise AirframeError(f"{source}: rotors: every rotor needs its own output")
    try:
        ratio = 1.0
        _invert4([[1.0] * 4, [r.y for r in out], [-r.x for r in out], [ratio * r.spin for r in out]])
    except ZeroDivisionError:
        raise AirframeError(f"{source}: rotors: this layout cannot produce independent thrust, roll, pitch and yaw") from None
    return tuple(out)


def _simulator(source: str, table) -> SimulatorTarget:
    where = f"{source}: [simulator]"
    if not isinstance(table, dict) or set(table) - {"command", "rotor_speed_max", "body_rates", "altitude"}:
        raise AirframeError(f"{where}: allowed fields are command, rotor_speed_max, body_rates, altitude")
    choices = {"command": ("speed", "thrust"), "body_rates": ("frd", "flu"), "altitude": ("amsl", "ned_z")}
    values = {}
    for key, allowed in choices.items():
        if key in table:
            if table[key] not in allowed:
                raise AirframeError(f"{where}: field '{key}' must be one of {', '.join(allowed)}, got {table[key]!r}")
            values[key] = table[key]
    if "rotor_speed_max" in table:
        values["rotor_speed_max"] = _number(where, table, "rotor_speed_max", positive=True)
    return SimulatorTarget(**values)


def builtin_airframes() -> list[str]:
    """Names of the airframes shipped with the package."""
    return shipped(AIRFRAME_DIR)


def load_airframe(name_or_path: str | Path) -> Airframe:
    """Load a shipped airframe by name (``paper``) or any TOML file by path."""
    data, source = read_toml(name_or_path, AIRFRAME_DIR, "airframe", AirframeError)
    return airframe_from_dict(data, source)
