"""Inputs that must be refused, not acted on: integer command parameters that are not integers,
actuator commands that do not name the vehicle (issue 10, item 6). Real sim-vehicle processes
over UDP on 127.0.0.1."""

from __future__ import annotations

import time

import pytest

from mavlink_helpers import VehicleProcess, connected_ground_link, wait_sample
from quadftc.link.codec import Encoder, mavlink

MOTOR, GYRO = mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_UNIT_SENSOR_GYRO
OFF, STUCK = mavlink.FAILURE_TYPE_OFF, mavlink.FAILURE_TYPE_STUCK


@pytest.fixture
def vehicle():
    procs = []

    def start(*extra):
        procs.append(VehicleProcess(*extra))
        return procs[-1]

    yield start
    for v in procs:
        v.stop()


def _command_int(link, command: int, *params: float, timeout: float = 3.0) -> int:
    """COMMAND_INT (param1..4 floats, x y z zero) and its COMMAND_ACK's result."""
    p = list(params) + [0.0] * (4 - len(params))
    link.send(mavlink.MAVLink_command_int_message(link.target_system, 1, 0, command, 0, 0, *p, 0, 0, 0.0))
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for msg in link.receive(0.05):
            if msg.get_type() == "COMMAND_ACK" and msg.command == command:
                return msg.result
    raise AssertionError(f"no COMMAND_ACK for {command}")


@pytest.mark.parametrize("params", [
    (MOTOR + 0.5, OFF, 1),          # int() would make it motor 101
    (MOTOR, OFF + 0.9, 1),          # ... OFF
    (MOTOR, OFF, -0.5),             # ... instance 0: every motor off
    (MOTOR, OFF, 1.25),
    (GYRO - 0.4, STUCK, 0),         # ... the gyro
    (50, OFF, 0),                   # not a FAILURE_UNIT
    (MOTOR, 17, 1),                 # not a FAILURE_TYPE
    (MOTOR, OFF, 1e12),
    (float("inf"), OFF, 1),
])
def test_inject_failure_with_a_non_integer_or_out_of_range_parameter_is_denied(vehicle, params):
    v = vehicle()
    link = connected_ground_link(v)
    before = link.fetch_params()
    assert link.command(mavlink.MAV_CMD_INJECT_FAILURE, *params) == mavlink.MAV_RESULT_DENIED
    assert _command_int(link, mavlink.MAV_CMD_INJECT_FAILURE, *params) == mavlink.MAV_RESULT_DENIED
    assert link.fetch_params() == before  # nothing injected
    # the same with integers is a real injection (what the refused values would have been truncated to)
    assert link.command(mavlink.MAV_CMD_INJECT_FAILURE, MOTOR, OFF, 0) == mavlink.MAV_RESULT_ACCEPTED
    link.close()
    assert v.stats()["bad_values"] == 2


@pytest.mark.parametrize("command,params", [
    (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (mavlink.MAVLINK_MSG_ID_ATTITUDE + 0.5, 10000)),
    (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (-1, 10000)),
    (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (2.0 ** 24, 10000)),
    (mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION + 0.3,)),
    (mavlink.MAV_CMD_REQUEST_MESSAGE, (-0.5,)),
])
def test_message_ids_must_be_integers(vehicle, command, params):
    v = vehicle()
    link = connected_ground_link(v)
    assert link.command(command, *params) == mavlink.MAV_RESULT_DENIED
    assert _command_int(link, command, *params) == mavlink.MAV_RESULT_DENIED
    link.close()
    assert v.stats()["bad_values"] == 2


def _all_zero_command() -> bytes:
    """SET_ACTUATOR_CONTROL_TARGET with every field 0, as MAVLink 2 sends it: the payload truncated
    to one byte (what a payload cut short by a faulty sender also decodes to)."""
    frame = Encoder(1, 191).pack(mavlink.MAVLink_set_actuator_control_target_message(0, 0, 0, 0, [0.0] * 8))
    assert frame[1] == 1  # payload length: truncated
    return frame


def test_an_all_zero_actuator_command_is_not_applied_in_lockstep(vehicle):
    v = vehicle("--armed")
    link = connected_ground_link(v)
    first = wait_sample(link)
    assert first[1].time_boot_ms == 0  # the vehicle waits for the answer to its sample at t = 0
    for _ in range(3):
        link.send_frame(_all_zero_command())
    link.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_ATTITUDE)  # the waiting sample, again
    assert wait_sample(link)[1].time_boot_ms == 0  # still waiting: nothing answered it
    link.close()
    stats = v.stats()
    assert stats["commands_applied"] == 0 and stats["bad_commands"] == 3 and stats["sim_time"] == 0.0


def test_a_command_for_a_sample_not_yet_sent_is_refused_in_real_time(vehicle):
    v = vehicle("--mode", "realtime", "--armed", "--telemetry-rate", "100")
    link = connected_ground_link(v)
    pos, att = wait_sample(link)
    future = (att.time_boot_ms + 3_600_000) * 1000
    for time_usec in (0, future):
        link.send(mavlink.MAVLink_set_actuator_control_target_message(time_usec, 0, 0, 0, [0.0] * 8))  # broadcast
    link.send(mavlink.MAVLink_set_actuator_control_target_message(future, 0, 1, 1, [0.0, 0.0, 0.0, 0.1] + [0.0] * 4))
    link.send(mavlink.MAVLink_set_actuator_control_target_message(att.time_boot_ms * 1000, 0, 1, 1,
                                                                  [0.0, 0.0, 0.0, 0.1] + [0.0] * 4))
    link.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HEARTBEAT)  # all of it has been handled
    link.close()
    stats = v.stats()
    assert stats["bad_commands"] == 3 and stats["commands_applied"] == 1
