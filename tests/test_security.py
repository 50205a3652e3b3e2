"""MAVLink 2 signing, the system-id allow-list and the loopback default (real processes, UDP)."""

from __future__ import annotations

import json
import os
import socket
import stat
import subprocess
import sys

import pytest

from mavlink_helpers import VehicleProcess, connected_ground_link, run_fly
from quadftc.link.codec import Encoder, load_key, mavlink
from quadftc.link.mavlink import ground_link


@pytest.fixture
def keys(tmp_path):
    paths = []
    for name in ("key", "other"):
        path = tmp_path / name
        result = subprocess.run([sys.executable, "-m", "quadftc", "keygen", str(path)], capture_output=True, text=True)
        assert result.returncode == 0, result.stderr
        paths.append(path)
    return paths


def test_keygen_writes_a_private_key(keys):
    path = keys[0]
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert len(load_key(path)) == 32 and load_key(path) != load_key(keys[1])
    again = subprocess.run([sys.executable, "-m", "quadftc", "keygen", str(path)], capture_output=True, text=True)
    assert again.returncode == 2 and "Traceback" not in again.stderr  # never overwrites a key


def test_signed_controller_flies_a_signed_vehicle(keys, tmp_path):
    v = VehicleProcess("--signing-key", str(keys[0]))
    try:
        out = tmp_path / "fly.json"
        result = run_fly(v, "--signing-key", str(keys[0]), "--trajectory", "hover", "--duration", "2",
                         "--json", str(out), "--quiet")
        assert result.returncode == 0, result.stderr
        assert not json.loads(out.read_text())["controllers"]["nlesoppftc"]["diverged"]
    finally:
        stats = v.stats()
    assert stats["commands_applied"] == 2000 and stats["signed_ok"] > 2000 and stats["bad_signatures"] == 0


def test_unsigned_wrongly_signed_and_replayed_changes_are_refused(keys):
    v = VehicleProcess("--signing-key", str(keys[0]))
    key = load_key(keys[0])
    try:
        trusted = connected_ground_link(v)
        trusted_key = ground_link(v.address, key)
        trusted_key.wait_heartbeat(5)
        assert trusted_key.set_param("SIM_D_Z", -1.0) == -1.0
        # unsigned and wrongly signed PARAM_SETs: the vehicle answers nothing, the value stays
        for enc in (Encoder(255, 190), Encoder(255, 190, load_key(keys[1]))):
            trusted.sock.sendto(enc.pack(mavlink.MAVLink_param_set_message(1, 1, b"SIM_D_Z", -9.0, 9)), trusted.target)
        # a replay of a genuine signed frame
        signer = Encoder(255, 190, key, link_id=7)  # another signed stream (streams must not share link ids)
        frame = signer.pack(mavlink.MAVLink_param_set_message(1, 1, b"SIM_D_Z", -2.0, 9))
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.bind(("127.0.0.1", 0))
        raw.sendto(frame, ("127.0.0.1", v.port))
        assert trusted_key.fetch_params()["SIM_D_Z"] == -2.0
        assert trusted_key.set_param("SIM_D_Z", -3.0) == -3.0
        raw.sendto(frame, ("127.0.0.1", v.port))  # the same bytes again, from another address
        raw.close()
        assert trusted_key.fetch_params()["SIM_D_Z"] == -3.0
        # unsigned commands are refused too (no ACK comes back); heartbeats and reading still work
        with pytest.raises(Exception, match="no COMMAND_ACK"):
            trusted.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, timeout=0.3, retries=1)
        assert trusted.fetch_params()["SIM_D_Z"] == -3.0
        trusted.close()
        trusted_key.close()
    finally:
        stats = v.stats()
    # one unsigned PARAM_SET and one COMMAND_LONG; one forged signature; one replay
    assert stats["refused_unsigned"] >= 2 and stats["bad_signatures"] == 1 and stats["replays"] == 1


def test_allow_list_of_system_ids(tmp_path):
    v = VehicleProcess("--allow-sysid", "1")
    try:
        gcs = connected_ground_link(v)  # system 255: not on the list
        assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mavlink.MAV_RESULT_DENIED
        assert gcs.set_param("SIM_D_Z", -4.0) == 0.0  # refused: the vehicle keeps its value
        gcs.close()
        out = tmp_path / "fly.json"
        result = run_fly(v, "--trajectory", "hover", "--duration", "1", "--json", str(out), "--quiet")  # system 1
        assert result.returncode == 0, result.stderr
    finally:
        stats = v.stats()
    assert stats["refused_sysid"] >= 2 and stats["commands_applied"] == 1000


@pytest.mark.parametrize("args", [("--listen", "udpin:0.0.0.0:0"), ("--px4-sim", "tcpin:0.0.0.0:0")])
def test_binding_beyond_loopback_needs_an_explicit_option(args):
    result = subprocess.run([sys.executable, "-m", "sim_vehicle", *args, "--duration", "0.1"],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2 and "--allow-remote" in result.stderr


def test_bad_key_file_is_one_clear_line(tmp_path):
    bad = tmp_path / "bad.key"
    bad.write_text("not a key")
    result = subprocess.run([sys.executable, "-m", "sim_vehicle", "--signing-key", str(bad), "--duration", "0.1"],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2 and "64 hexadecimal digits" in result.stderr and "Traceback" not in result.stderr


def test_a_port_in_use_is_one_clear_line():
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    try:
        result = subprocess.run([sys.executable, "-m", "sim_vehicle", "--listen",
                                 f"udpin:127.0.0.1:{taken.getsockname()[1]}", "--duration", "0.1"],
                                capture_output=True, text=True, timeout=30)
    finally:
        taken.close()
    assert result.returncode == 2 and "already in use" in result.stderr and "Traceback" not in result.stderr
