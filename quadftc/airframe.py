"""Airframe parameters, input limits and the rotor mixer of the paper's eq. (2).

An airframe is a TOML data file (``quadftc/data/airframes/NAME.toml`` or any path) validated once
at load time; every error names the file and the field. Both the vehicle (the truth) and the
controller (its model of the vehicle) read the same :class:`Airframe`.

Frame: the paper's, z up (see :mod:`quadftc.frames`). Cross ("+") configuration, motors numbered
as in eq. (2): 1 on +x, 2 on -y, 3 on -x, 4 on +y; motors 2 and 4 spin so that their reaction
torque is +z, motors 1 and 3 the opposite way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from quadftc.datafiles import read_toml, shipped

AIRFRAME_DIR = "data/airframes"


class AirframeError(ValueError):
    """A bad airframe file; the message names the file and the field."""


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
        return (
            min(max(u1, self.thrust_min), self.thrust_max),
            min(max(u2, -tx), tx),
            min(max(u3, -ty), ty),
            min(max(u4, -tz), tz),
        )


def channels_to_motors(af: Airframe, u1: float, u2: float, u3: float, u4: float) -> tuple[float, float, float, float]:
    """Inverse of eq. (2): rotor thrusts T_i = C_t * Omega_i^2 (N) that produce U1..U4."""
    base = 0.25 * u1
    roll = u2 / (2.0 * af.arm_length)
    pitch = u3 / (2.0 * af.arm_length)
    yaw = u4 / (4.0 * af.yaw_ratio)
    return (base - pitch - yaw, base - roll + yaw, base + pitch - yaw, base + roll + yaw)


def motors_to_channels(af: Airframe, t1: float, t2: float, t3: float, t4: float) -> tuple[float, float, float, float]:
    """Eq. (2): channel inputs U1..U4 from rotor thrusts T_i (N)."""
    return (
        t1 + t2 + t3 + t4,
        af.arm_length * (t4 - t2),
        af.arm_length * (t3 - t1),
        af.yaw_ratio * (-t1 + t2 - t3 + t4),
    )


def rotor_speed_residual(af: Airframe, t1: float, t2: float, t3: float, t4: float) -> float:
    """The gyroscopic rotor speed varpi = -Omega_1 + Omega_2 - Omega_3 + Omega_4, rad/s.

    The paper calls it "the sum of the rotor speeds"; the signed sum is the standard form (equal
    and opposite rotors cancel). Negative thrusts (possible under the paper's channel limits) are
    taken as zero speed.
    """
    k = 1.0 / af.thrust_coefficient
    w1 = math.sqrt(max(t1, 0.0) * k)
    w2 = math.sqrt(max(t2, 0.0) * k)
    w3 = math.sqrt(max(t3, 0.0) * k)
    w4 = math.sqrt(max(t4, 0.0) * k)
    return -w1 + w2 - w3 + w4


# --- loading -------------------------------------------------------------------------------------


def _number(src: str, table: dict, key: str, *, positive: bool = False, minimum: float | None = None) -> float:
    if key not in table:
        raise AirframeError(f"{src}: missing field '{key}'")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise AirframeError(f"{src}: field '{key}' must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise AirframeError(f"{src}: field '{key}' must be > 0, got {value!r}")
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
    motor_max = None
    if "motor_thrust_max" in limits:
        if "thrust" in limits or "torque" in limits:
            raise AirframeError(f"{lim}: give either 'motor_thrust_max' or 'thrust'+'torque', not both")
        motor_max = _number(lim, limits, "motor_thrust_max", positive=True)
        thrust_min, thrust_max = 0.0, 4.0 * motor_max
        torque_max = (arm * motor_max, arm * motor_max, 2.0 * motor_max * cd / ct)
    else:
        thrust = limits.get("thrust")
        if not isinstance(thrust, list) or len(thrust) != 2:
            raise AirframeError(f"{lim}: field 'thrust' must be [min, max] in N, got {thrust!r}")
        thrust_min = _number(lim, {"thrust[0]": thrust[0]}, "thrust[0]", minimum=0.0)
        thrust_max = _number(lim, {"thrust[1]": thrust[1]}, "thrust[1]", positive=True)
        if thrust_max <= thrust_min:
            raise AirframeError(f"{lim}: field 'thrust' needs min < max, got {thrust!r}")
        torque_max = _triple(lim, limits, "torque", positive=True)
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
        rotor_inertia=_number(r, rotor, "inertia", minimum=0.0),
        thrust_min=thrust_min,
        thrust_max=thrust_max,
        torque_max=torque_max,
        motor_thrust_max=motor_max,
    )


def builtin_airframes() -> list[str]:
    """Names of the airframes shipped with the package."""
    return shipped(AIRFRAME_DIR)


def load_airframe(name_or_path: str | Path) -> Airframe:
    """Load a shipped airframe by name (``paper``) or any TOML file by path."""
    data, source = read_toml(name_or_path, AIRFRAME_DIR, "airframe", AirframeError)
    return airframe_from_dict(data, source)
