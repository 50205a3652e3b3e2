"""Runs RotorPy's PX4Multirotor as the simulator of the PX4 simulator MAVLink API (a test peer).

python tests/rotorpy_runner.py PORT SECONDS OUT.jsonl [--params px4|crazyflie]
Listens on tcpin:127.0.0.1:PORT, steps at 250 Hz in lockstep for SECONDS of simulated time, and
writes RotorPy's own state (t, x ENU, v ENU) every 0.02 s to OUT.jsonl, one JSON object a line.

RotorPy's own "lockstep" waits only 10 ms for HIL_ACTUATOR_CONTROLS and then steps with the motors
at zero, so on a busy machine a late answer becomes a motor cut. :class:`BlockingPX4Multirotor`
blocks for each answer instead (a true lockstep, deterministic under any load); when no answer
comes for COMMAND_TIMEOUT s, or the autopilot closes the connection, the run ends.
"""

import json
import socket
import sys
import time

import numpy as np

from rotorpy.vehicles.px4_multirotor import PX4Multirotor

COMMAND_TIMEOUT = 10.0  #: s of wall time without HIL_ACTUATOR_CONTROLS after which the autopilot counts as gone


class AutopilotGone(Exception):
    """No HIL_ACTUATOR_CONTROLS within COMMAND_TIMEOUT."""


class BlockingPX4Multirotor(PX4Multirotor):
    """PX4Multirotor whose lockstep waits for every command (RotorPy's waits 10 ms, then zero motors)."""

    def _fetch_latest_px4_control(self, blocking: bool = True):
        deadline = time.monotonic() + COMMAND_TIMEOUT
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(type="HIL_ACTUATOR_CONTROLS", blocking=True, timeout=0.5)
            if msg is not None:
                return {"cmd_motor_speeds": [c * self.rotor_speed_max for c in msg.controls[:self.num_rotors]]}
            if self._autopilot_closed():
                break
        raise AutopilotGone

    def _autopilot_closed(self) -> bool:
        """True once the autopilot's TCP connection has closed (pymavlink reads EOF as "no data")."""
        port = self.conn.port
        if port is None:
            return False  # not connected yet
        try:
            return port.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b""
        except BlockingIOError:
            return False
        except OSError:
            return True


def main() -> None:
    port, seconds, out = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
    which = sys.argv[5] if len(sys.argv) > 5 and sys.argv[4] == "--params" else "px4"
    if which == "crazyflie":
        from rotorpy.vehicles.crazyflie_params import quad_params
    else:
        from rotorpy.vehicles.px4_sihsim_quadx_params import quad_params
    vehicle = BlockingPX4Multirotor(quad_params, mavlink_url=f"tcpin:127.0.0.1:{port}", lockstep=True)
    vehicle.imu_noise = False
    state = vehicle.initial_state
    control = {"cmd_motor_speeds": np.zeros(4)}
    dt = 0.004
    with open(out, "w") as fh:
        try:
            for k in range(int(round(seconds / dt))):
                state = vehicle.step(state, control, dt)
                if k % 5 == 0:
                    fh.write(json.dumps({"t": round(vehicle.t, 6), "x": state["x"].tolist(),
                                         "v": state["v"].tolist()}) + "\n")
                    fh.flush()
        except AutopilotGone:
            print(f"rotorpy_runner: the autopilot is gone at t = {vehicle.t:.3f} s", flush=True)


if __name__ == "__main__":
    main()
