"""MAV_CMD_INJECT_FAILURE in terms of the vehicle's fault parameters: what sim-vehicle does with a
failure injection, and what a campaign checks before it schedules one.

A failure (unit, type, instance) becomes changes of SIM_* parameters (quadftc.common.mavlink.conventions):
a motor failure sets SIM_MOTn_*, a sensor failure the SIM_S_<signal>_* of the signals that the
sensor unit stands for; FAILURE_TYPE_OK restores the defaults. Anything else is refused with the
MAV_RESULT the vehicle answers (:class:`FailureRefused`).
"""

from __future__ import annotations

from quadftc.common.mavlink import conventions as conv
from quadftc.common.mavlink.codec import mavlink

#: which measured signals a sensor unit stands for
SENSOR_UNITS = {
    mavlink.FAILURE_UNIT_SENSOR_GYRO: ("P", "Q", "R"),
    mavlink.FAILURE_UNIT_SENSOR_ACCEL: ("ROLL", "PTCH"),
    mavlink.FAILURE_UNIT_SENSOR_MAG: ("YAW",),
    mavlink.FAILURE_UNIT_SENSOR_BARO: ("Z",),
    mavlink.FAILURE_UNIT_SENSOR_GPS: ("X", "Y", "VX", "VY"),
    mavlink.FAILURE_UNIT_SENSOR_VIO: ("X", "Y", "Z", "VX", "VY", "VZ"),
}
#: the kind of each signal (position, velocity, angle, rate): the column of SENSOR_FAILURES' values
SIGNAL_KIND = {"X": 0, "Y": 0, "Z": 0, "VX": 1, "VY": 1, "VZ": 1, "ROLL": 2, "PTCH": 2, "YAW": 2, "P": 3, "Q": 3, "R": 3}
SENSOR_FAILURES = {  # FAILURE_TYPE -> (parameter suffix, value per kind of signal)
    mavlink.FAILURE_TYPE_OFF: ("_SCALE", (0.0, 0.0, 0.0, 0.0)),
    mavlink.FAILURE_TYPE_STUCK: ("_FRZ", (1.0, 1.0, 1.0, 1.0)),
    mavlink.FAILURE_TYPE_GARBAGE: ("_NOISE", (5.0, 2.0, 0.5, 1.0)),
    mavlink.FAILURE_TYPE_WRONG: ("_BIAS", (2.0, 0.5, 0.1, 0.1)),
    mavlink.FAILURE_TYPE_SLOW: ("_DRIFT", (0.1, 0.05, 0.01, 0.005)),
    mavlink.FAILURE_TYPE_INTERMITTENT: ("_DROP", (0.5, 0.5, 0.5, 0.5)),
}
MOTOR_FAILURES = {  # FAILURE_TYPE -> (SIM_MOTn_TYPE, SIM_MOTn_VAL)
    mavlink.FAILURE_TYPE_OFF: (3.0, 0.0),
    mavlink.FAILURE_TYPE_STUCK: (2.0, -1.0),
    mavlink.FAILURE_TYPE_WRONG: (1.0, 0.5),
}
MOTOR_INSTANCES = range(0, 5)  #: 0 = every motor
SENSOR_INSTANCES = range(0, 2)  #: 0 = every instance; the vehicle has one of each sensor
#: MAVLink names without their prefix (SYSTEM_MOTOR, OFF) -> codes
FAILURE_UNITS = {e.name.removeprefix("FAILURE_UNIT_"): k for k, e in mavlink.enums["FAILURE_UNIT"].items()
                 if not e.name.endswith("ENUM_END")}
FAILURE_TYPES = {e.name.removeprefix("FAILURE_TYPE_"): k for k, e in mavlink.enums["FAILURE_TYPE"].items()
                 if not e.name.endswith("ENUM_END")}


class FailureRefused(ValueError):
    """A failure the vehicle does not inject: ``result`` is its MAV_RESULT, ``field`` the part of
    the request at fault (unit, type or instance)."""

    def __init__(self, result: int, field: str, message: str):
        super().__init__(message)
        self.result, self.field = result, field


def failure_params(unit: int, kind: int, instance: int, now: float) -> dict[str, float]:
    """The SIM_* parameter changes that inject failure ``kind`` of ``unit`` (``instance``: which
    one, 0 = all) from simulated time ``now`` (s); FailureRefused if the vehicle does not simulate it."""
    if unit == mavlink.FAILURE_UNIT_SYSTEM_MOTOR:
        types, instances = MOTOR_FAILURES, MOTOR_INSTANCES
    elif unit in SENSOR_UNITS:
        types, instances = SENSOR_FAILURES, SENSOR_INSTANCES
    else:
        supported = [n for n, k in FAILURE_UNITS.items() if k in SENSOR_UNITS or k == mavlink.FAILURE_UNIT_SYSTEM_MOTOR]
        raise FailureRefused(mavlink.MAV_RESULT_UNSUPPORTED, "unit",
                             f"sim-vehicle does not support this unit; supported: {', '.join(supported)}")
    if instance not in instances:
        raise FailureRefused(mavlink.MAV_RESULT_DENIED, "instance",
                             f"must lie in {instances.start}..{instances.stop - 1}, got {instance}")
    if kind != mavlink.FAILURE_TYPE_OK and kind not in types:
        names = ["OK"] + [n for n, k in FAILURE_TYPES.items() if k in types]
        raise FailureRefused(mavlink.MAV_RESULT_UNSUPPORTED, "type",
                             f"not supported for this unit; supported: {', '.join(names)}")
    changes: dict[str, float] = {}
    if unit == mavlink.FAILURE_UNIT_SYSTEM_MOTOR:
        for n in range(1, 5) if instance == 0 else (instance,):
            if kind == mavlink.FAILURE_TYPE_OK:
                changes[f"SIM_MOT{n}_TYPE"] = 0.0
            else:
                mtype, value = MOTOR_FAILURES[kind]
                changes.update({f"SIM_MOT{n}_TYPE": mtype, f"SIM_MOT{n}_VAL": value,
                                f"SIM_MOT{n}_START": now, f"SIM_MOT{n}_STOP": 0.0})
        return changes
    for sig in SENSOR_UNITS[unit]:
        if kind == mavlink.FAILURE_TYPE_OK:
            changes.update({name: conv.PARAM_BY_NAME[name].default for name in conv.GROUPS[f"S_{sig}"]})
        else:
            suffix, values = SENSOR_FAILURES[kind]
            changes.update({f"SIM_S_{sig}{suffix}": values[SIGNAL_KIND[sig]], f"SIM_S_{sig}_START": now,
                            f"SIM_S_{sig}_STOP": 0.0})
    return changes
