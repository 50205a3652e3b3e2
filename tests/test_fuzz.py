"""The fuzz harness (bench/fuzz_link.py), bounded: hostile input changes nothing in the flight."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

HARNESS = Path(__file__).resolve().parent.parent / "bench" / "fuzz_link.py"


@pytest.mark.parametrize("seed", [1, 2])
def test_hostile_input_leaves_the_flight_exactly_as_it_was(seed):
    result = subprocess.run([sys.executable, str(HARNESS), "--seconds", "2", "--seed", str(seed)],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    fuzzed = report["fuzzed"]
    assert "error" not in fuzzed, fuzzed
    assert fuzzed["vehicle_alive_after"]
    assert sum(fuzzed["sent"].values()) > 500 and len(fuzzed["sent"]) >= 10  # every class of input was sent
    assert report["largest_metric_difference"] == 0.0  # lockstep: identical to the clean flight
    vehicle, controller = fuzzed["vehicle"], fuzzed["controller"]
    assert vehicle["commands_applied"] == 2000
    for counter in ("bad_frames", "bad_commands", "unknown_ids", "param_rejected", "bad_values"):
        assert vehicle[counter] > 0, counter  # what was dropped is accounted for
    assert controller["foreign_datagrams"] > 0 and controller["bad_frames"] > 0
