"""Inputs that must be refused, not acted on: integer command parameters that are not integers,
actuator commands that do not name the vehicle (issue 10, item 6). Real sim-vehicle processes
over UDP on 127.0.0.1."""

from __future__ import annotations

import os
import secrets
import subprocess
import sys
import time

import pytest

from mavlink_helpers import connected_ground_link, run_fly, wait_sample
from quadftc.campaign.runner import ResultStore
from quadftc.campaign.spec import load_campaign
from quadftc.common.mavlink.codec import Encoder, mavlink

MOTOR, GYRO = mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_UNIT_SENSOR_GYRO
OFF, STUCK = mavlink.FAILURE_TYPE_OFF, mavlink.FAILURE_TYPE_STUCK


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


# --- numbers and paths on the command lines (item 7) ----------------------------------------------------

NO_VEHICLE = "udpout:127.0.0.1:9"  # nothing answers there: a run that got past its options fails otherwise

BAD_OPTIONS = [
    (["fly", "--connect", NO_VEHICLE, "--timeout", "0.2", "--duration", "-5"], "--duration"),
    (["fly", "--connect", NO_VEHICLE, "--timeout", "0.2", "--duration", "0"], "--duration"),
    (["fly", "--connect", NO_VEHICLE, "--timeout", "0.2", "--duration", "nan"], "--duration"),
    (["fly", "--connect", NO_VEHICLE, "--timeout", "0.2", "--duration", "inf"], "--duration"),
    (["fly", "--connect", NO_VEHICLE, "--timeout", "nan"], "--timeout"),
    (["fly", "--connect", NO_VEHICLE, "--timeout", "0.2", "--diag-rate", "-1"], "--diag-rate"),
    (["fly", "--connect", NO_VEHICLE, "--timeout", "0.2", "--json", "/nonexistent-folder/f.json"], "--json"),
    (["fly", "--connect", NO_VEHICLE, "--timeout", "0.2", "--csv", "/nonexistent-folder/f.csv"], "--csv"),
    (["fly", "--connect", NO_VEHICLE, "--timeout", "0.2", "--csv", "/"], "--csv"),
    (["reproduce", "--duration", "0"], "--duration"),
    (["reproduce", "--duration", "-5"], "--duration"),
    (["reproduce", "--duration", "1e308"], "--duration"),  # steps = duration x rate overflowed
    (["fly", "--connect", NO_VEHICLE, "--timeout", "0.2", "--duration", "86401"], "--duration"),
    (["reproduce", "--json", "/nonexistent-folder/r.json"], "--json"),
    (["demo", "--duration", "nan"], "--duration"),
    (["demo", "--duration", "1e308"], "--duration"),
    (["tui", "--rate", "0"], "--rate"),
    (["tui", "--rate", "-inf"], "--rate"),
    (["campaign", "run", "paper", "--out", "x", "--timeout", "nan"], "--timeout"),
    (["campaign", "run", "paper", "--out", "x", "--timeout", "1e308"], "--timeout"),  # overflows every wait
    (["campaign", "run", "paper", "--out", "x", "--workers", "0"], "--workers"),
    (["campaign", "run", "paper", "--out", "x", "--workers", "65"], "--workers"),  # 3 processes each
    (["fly", "--connect", NO_VEHICLE, "--timeout", "0.2", "--spin-us", "-1"], "--spin-us"),
    (["fly", "--connect", NO_VEHICLE, "--timeout", "0.2", "--spin-us", "10001"], "--spin-us"),
]


@pytest.mark.parametrize("argv,option", BAD_OPTIONS)
def test_quadftc_refuses_bad_numbers_and_paths_before_it_starts(argv, option, capsys):
    from quadftc.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {option}" in err and "Traceback" not in err, err


@pytest.mark.parametrize("argv,option", [
    (["--duration", "-5"], "--duration"), (["--duration", "nan"], "--duration"), (["--duration", "1e9"], "--duration"),
    (["--rate", "0"], "--rate"),
    (["--rate", "inf"], "--rate"), (["--telemetry-rate", "-1"], "--telemetry-rate"),
    (["--failsafe-timeout", "nan"], "--failsafe-timeout"), (["--initial", "0", "nan", "0"], "--initial"),
    (["--log", "/nonexistent-folder/v.tlog"], "--log"),
    (["--spin-us", "nan"], "--spin-us"), (["--spin-us", "1e9"], "--spin-us"),
])
def test_sim_vehicle_refuses_bad_numbers_and_paths(argv, option, capsys):
    from sim_vehicle.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["--listen", "udpin:127.0.0.1:0", *argv])
    assert exit_info.value.code == 2
    assert f"argument {option}" in capsys.readouterr().err


def _sim_vehicle(*argv: str) -> subprocess.CompletedProcess:
    """sim-vehicle on a free port as a process: one that accepts its options serves until the
    timeout (the test fails), not for ever."""
    return subprocess.run([sys.executable, "-m", "sim_vehicle", "--listen", "udpin:127.0.0.1:0", *argv],
                          capture_output=True, text=True, timeout=30)


@pytest.mark.parametrize("argv", [["--mode", "realtime"], ["--px4-sim", "tcpin:127.0.0.1:0"],
                                  ["--ardupilot-json", "udpin:127.0.0.1:0"]])
def test_sim_vehicle_refuses_a_spin_where_it_would_be_ignored(argv):
    refused = _sim_vehicle("--spin-us", "200", *argv)
    assert refused.returncode == 2
    assert "--spin-us is for the lockstep hub" in refused.stderr


@pytest.mark.parametrize("side", [["--px4-sim", "tcpin:127.0.0.1:0"], ["--ardupilot-json", "udpin:127.0.0.1:0"]])
def test_sim_vehicle_refuses_real_time_for_an_autopilot_that_steps_it(side):
    """An autopilot side steps the vehicle in its own lockstep: a hub announcing real time (its
    HEARTBEAT custom_mode) would tell every peer a clock it does not have."""
    refused = _sim_vehicle("--mode", "realtime", *side)
    assert refused.returncode == 2
    assert "--mode realtime does not apply" in refused.stderr


def test_an_unwritable_output_is_refused_before_the_vehicle_sees_a_command(vehicle, tmp_path):
    v = vehicle()
    result = run_fly(v, "--duration", "1", "--json", str(tmp_path / "missing" / "f.json"))
    assert result.returncode == 2 and "argument --json: cannot write" in result.stderr
    assert v.stats()["commands_applied"] == 0 and "Traceback" not in result.stderr


def _key(path) -> str:
    path.write_text(secrets.token_bytes(32).hex() + "\n")
    return str(path)


@pytest.mark.parametrize("vehicle_signs", [True, False])
def test_a_signing_mismatch_is_named_as_such(vehicle, tmp_path, vehicle_signs):
    v = vehicle(*(["--signing-key", _key(tmp_path / "vehicle.key")] if vehicle_signs else []))
    result = run_fly(v, "--signing-key", _key(tmp_path / "fly.key"), "--timeout", "3", "--duration", "1")
    assert result.returncode == 2
    assert "no signed heartbeat" in result.stderr and "key mismatch, or the vehicle is not signing" in result.stderr
    assert "is sim-vehicle running" not in result.stderr
    assert v.stats()["commands_applied"] == 0


def test_a_keyless_controller_of_a_signing_vehicle_is_told_it_needs_the_key(vehicle, tmp_path):
    v = vehicle("--signing-key", _key(tmp_path / "vehicle.key"))
    result = run_fly(v, "--timeout", "3", "--duration", "1")
    assert result.returncode == 2 and "--signing-key" in result.stderr, result.stderr


def test_a_missing_vehicle_is_still_a_missing_vehicle_with_a_key(tmp_path):
    result = subprocess.run([sys.executable, "-m", "quadftc", "fly", "--connect", NO_VEHICLE, "--signing-key",
                             _key(tmp_path / "fly.key"), "--timeout", "1"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "is sim-vehicle running" in result.stderr, result.stderr


# --- campaign files and results folders ----------------------------------------------------------------

@pytest.mark.parametrize("axis,message", [
    ("{range = [1.0, 1e308], step = 1e-300}", "more than 10000 values"),
    ("{range = [-1e308, 1e308], step = 1.0}", "more than 10000 values"),
    ("{range = [0, 100000], step = 1}", "more than 10000 values"),
])
def test_a_sweep_axis_that_overflows_is_one_clear_line(tmp_path, axis, message):
    path = tmp_path / "sweep.toml"
    path.write_text(f'name = "x"\n[[sweeps]]\nname = "s"\naxes = {{duration = {axis}}}\n')
    result = subprocess.run([sys.executable, "-m", "quadftc.campaign", "run", str(path), "--dry-run"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert f"sweeps[0].axes.'duration': " in result.stderr and message in result.stderr


def test_a_huge_num_range_keeps_its_ends(tmp_path):
    from quadftc.campaign.sweeps import axis_values

    assert axis_values({"range": [-1e308, 1e308], "num": 2}, "axis") == [-1e308, 1e308]


@pytest.mark.parametrize("record, problem", [
    ('[1, 2]', "not a run record"), ('{"status": "fine"}', "not a run record"),
    ('{"status": "ok", "spec": [], "error": ""}', "not a run record"), ('"ok"', "not a run record"),
    ('{"status": "ok", "spec": {}, "error": "", "metrics": {"itae": 3}}', "not a run record"),
    ('{"status": "ok", "spec": {}, "error": "", "metrics": {"rmse": {"x": "big"}}}', "not a run record"),
    # what a crash or a damaged disk leaves: cut short, empty, not UTF-8, nested beyond the parser
    ('{"name": "r", "status": "o', "unreadable run record (JSONDecodeError"), ('', "unreadable run record"),
    (b'\xff\xfe{}', "unreadable run record (UnicodeDecodeError"), ('[' * 100_000, "unreadable run record (RecursionError"),
])
def test_a_run_record_that_cannot_be_read_is_one_clear_line_and_reported_around(tmp_path, record, problem):
    """``run`` stops in one line naming the file and the way on; ``report`` writes what it can read
    and lists the file (the run counts as not run)."""
    campaign = tmp_path / "one.toml"
    campaign.write_text('name = "one"\n[[runs]]\nname = "r"\nduration = 0.5\ntrajectory = "hover"\n')
    out = tmp_path / "out"
    (out / "runs").mkdir(parents=True)
    path = out / "runs" / "r.json"
    path.write_bytes(record if isinstance(record, bytes) else record.encode())
    result = subprocess.run([sys.executable, "-m", "quadftc.campaign", "run", str(campaign), "--out", str(out)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert result.stderr.strip().splitlines() == [result.stderr.strip()]
    assert f"r.json: {problem}" in result.stderr and "fly the run again with --retry-failed" in result.stderr
    ResultStore(out).save_campaign(load_campaign(campaign))
    result = subprocess.run([sys.executable, "-m", "quadftc.campaign", "report", str(out), "--no-figures"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and "Traceback" not in result.stderr, result.stderr
    report = (out / "report" / "report.md").read_text()
    assert "1 runs: 0 ok, 0 diverged, 0 failed, 1 not run." in report
    assert f"- `r`: runs/r.json: {problem}" in report
    assert path.exists()  # nothing was moved or deleted


def test_a_system_error_after_the_checks_is_one_line_naming_the_path(monkeypatch, tmp_path, capsys):
    """An output that passes the argparse checks can still fail when it is made (root passes the
    writability checks on /proc; a disk fills up): the command says which path and why, in that
    order, not Python's "[Errno 2] No such file or directory: 'PATH'"."""
    import quadftc.demo
    from quadftc.cli import main
    from quadftc.common.cliargs import error_text

    missing = tmp_path / "gone" / "out"
    monkeypatch.setattr(quadftc.demo, "run_demo", lambda out, *args, **kwargs: missing.mkdir())
    assert main(["demo", "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err.strip() == f"quadftc demo: {missing}: No such file or directory"
    with pytest.raises(OSError) as renamed:
        os.rename(tmp_path / "absent", tmp_path / "gone" / "there")
    assert error_text(renamed.value) == f"{tmp_path / 'absent'} -> {tmp_path / 'gone' / 'there'}: No such file or directory"
    assert error_text(ValueError("bad --duration")) == "bad --duration"


# --- quadftc fly's JSON options: checked before the vehicle is armed ---------------------------------

@pytest.mark.parametrize("name,params,problem", [
    ("hover", {"z": "1"}, "z must be a number"),  # a TypeError in the controller, after arming
    ("hover", {"z": float("nan")}, "z must be a number"),  # a "divergence" after one sample
    ("hover", {"x": float("inf")}, "x must be a number"),
    ("hover", {"psi": 10 ** 400}, "psi must be a number"),  # float() overflows
    ("hover", {"y": True}, "y must be a number"),
    ("hover", {"height": 1.0}, "unexpected keyword argument 'height'"),
    ("step", {"start": [0.0, 0.0, 1.0]}, "start must be 4 numbers"),
    ("step", {"target": [1.0, 1.0, None, 0.0]}, "target[2] must be a number"),
    ("step", {"at": [1.0]}, "at must be a number"),
    ("circle", {"radius": -1.0}, "radius must be a number from 0"),
    ("circle", {"omega": 1e300}, "omega must be a number"),  # r w^2 overflows to inf
    ("figure8", {"size": "big"}, "size must be a number"),
    ("takeoff-circle", {"climb": 1e-200}, "climb must be a number from 0.01"),  # climb^2 = 0: ZeroDivisionError
    ("takeoff-circle", {"climb": 4.0, "hover_until": 3.0}, "hover_until (3 s) must be at least climb (4 s)"),
    ("paper", {"z": 1.0}, "takes no arguments"),
])
def test_a_bad_trajectory_parameter_is_refused_by_name(name, params, problem):
    from quadftc.reference import make_trajectory

    with pytest.raises(ValueError) as refused:
        make_trajectory(name, **params)
    assert str(refused.value).startswith(f"trajectory '{name}': ") and problem in str(refused.value), refused.value


def test_good_trajectory_parameters_are_kept_as_floats():
    from quadftc.reference import make_trajectory

    step = make_trajectory("step", start=[0, 0, 1, 0], target=(1, 2, 3, 0.5), at=2)
    assert step.start_point == (0.0, 0.0, 1.0, 0.0) and step.target == (1.0, 2.0, 3.0, 0.5) and step.at == 2.0
    assert all(type(v) is float for v in (*step.target, step.at))


@pytest.mark.parametrize("params", ['{"z": "1"}', '{"z": NaN}'])
def test_bad_trajectory_parameters_stop_fly_before_the_vehicle_is_armed(vehicle, params):
    v = vehicle()
    result = run_fly(v, "--trajectory", "hover", "--trajectory-params", params, "--duration", "1")
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert result.stderr.strip() == f"quadftc fly: trajectory 'hover': z must be a number from -1e+06 to 1e+06, got " \
                                    f"{'nan' if 'NaN' in params else repr('1')}"
    stats = v.stats()
    assert stats["command_acks"] == 0 and stats["commands_applied"] == 0  # never armed, never flown


FLY = ["fly", "--connect", NO_VEHICLE, "--timeout", "0.2"]


@pytest.mark.parametrize("argv,message", [
    (["--trajectory-params", "[1, 2]"], "--trajectory-params: expected a JSON object"),  # ** of a list: TypeError
    (["--trajectory-params", "[" * 100_000], "--trajectory-params: not valid JSON: maximum recursion depth"),
    (["--schedule", "[" * 100_000], "--schedule: not valid JSON: maximum recursion depth"),
    (["--gains", "{\"a\": " * 100_000], "--gains: not valid JSON: maximum recursion depth"),
    (["--schedule", '{"events": [{"t": 1, "inject": {"unit": 1' + "0" * 40 + ', "type": 1, "instance": 1}}]}'],
     "schedule.events[0].inject.unit: sim-vehicle does not support this unit"),  # struct.error mid-flight
    (["--schedule", '{"events": [{"t": 1, "inject": {"unit": 999, "type": 1, "instance": 1}}]}'],
     "schedule.events[0].inject.unit: sim-vehicle does not support this unit"),  # refused mid-flight
    (["--schedule", '{"events": [{"t": 1, "inject": {"unit": 101, "type": 1, "instance": 9}}]}'],
     "schedule.events[0].inject.instance: must lie in 0..4, got 9"),
    (["--schedule", '{"events": [{"t": 1, "inject": {"unit": 101, "type": 99, "instance": 1}}]}'],
     "schedule.events[0].inject.type: not supported for this unit"),
    (["--schedule", '{"events": [{"t": 1' + "0" * 400 + ', "set": {"SIM_CF1_EN": 1}}]}'],
     "schedule.events[0].t: expected a time from 0 to 86400 s"),  # OverflowError in float()
    (["--schedule", '{"events": [{"t": 1, "set": {"SIM_CF1_EN": 1' + "0" * 400 + '}}]}'],
     "schedule.events[0].set.SIM_CF1_EN: SIM_CF1_EN must lie in [0, 1]"),  # OverflowError in float()
])
def test_bad_json_options_of_fly_are_one_clear_line(argv, message, capsys):
    """Refused before the vehicle is looked for: a run that got past them would fail with "no heartbeat"."""
    from quadftc.cli import main

    assert main([*FLY, *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"quadftc fly: {message}") and len(err.strip().splitlines()) == 1, err


def test_a_json_option_file_that_is_not_text_is_one_clear_line(tmp_path, capsys):
    from quadftc.cli import main

    (tmp_path / "schedule.json").write_bytes(b"\xff\xfe{}")
    assert main([*FLY, "--schedule", f"@{tmp_path / 'schedule.json'}"]) == 2
    assert capsys.readouterr().err == f"quadftc fly: --schedule: cannot read {tmp_path / 'schedule.json'}: not UTF-8 text\n"


def test_every_injection_a_campaign_may_schedule_passes_the_flys_check():
    """parse_schedule checks injections as sim-vehicle does: what the vehicle takes, it takes."""
    from quadftc.common.failures import MOTOR_FAILURES, MOTOR_INSTANCES, SENSOR_FAILURES, SENSOR_INSTANCES, SENSOR_UNITS
    from quadftc.node import parse_schedule

    good = [(MOTOR, kind, i) for kind in (*MOTOR_FAILURES, mavlink.FAILURE_TYPE_OK) for i in MOTOR_INSTANCES]
    good += [(unit, kind, i) for unit in SENSOR_UNITS for kind in (*SENSOR_FAILURES, mavlink.FAILURE_TYPE_OK)
             for i in SENSOR_INSTANCES]
    events = [{"t": 1.0, "inject": {"unit": u, "type": k, "instance": i}} for u, k, i in good]
    assert [e["inject"] for e in parse_schedule({"events": events})] == [e["inject"] for e in events]


def test_the_demo_tui_help_names_the_controller_it_flies(capsys):
    from quadftc.cli import main
    from quadftc.demo import CONTROLLERS

    with pytest.raises(SystemExit):
        main(["demo", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert f"--tui fly the first --controller (default {CONTROLLERS[0]})" in help_text
