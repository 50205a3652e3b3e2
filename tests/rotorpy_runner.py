"""Runs RotorPy's PX4Multirotor as the simulator of the PX4 simulator MAVLink API (a test peer).

python tests/rotorpy_runner.py PORT SECONDS OUT.jsonl [--params px4|crazyflie]
Listens on tcpin:127.0.0.1:PORT, steps at 250 Hz in lockstep for SECONDS of simulated time, and
writes RotorPy's own state (t, x ENU, v ENU) every 0.02 s to OUT.jsonl, one JSON object a line.
"""

import json
import sys

import numpy as np

from rotorpy.vehicles.px4_multirotor import PX4Multirotor


def main() -> None:
    port, seconds, out = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
    which = sys.argv[5] if len(sys.argv) > 5 and sys.argv[4] == "--params" else "px4"
    if which == "crazyflie":
        from rotorpy.vehicles.crazyflie_params import quad_params
    else:
        from rotorpy.vehicles.px4_sihsim_quadx_params import quad_params
    vehicle = PX4Multirotor(quad_params, mavlink_url=f"tcpin:127.0.0.1:{port}", lockstep=True)
    vehicle.imu_noise = False
    state = vehicle.initial_state
    control = {"cmd_motor_speeds": np.zeros(4)}
    dt = 0.004
    with open(out, "w") as fh:
        for k in range(int(round(seconds / dt))):
            state = vehicle.step(state, control, dt)
            if k % 5 == 0:
                fh.write(json.dumps({"t": round(vehicle.t, 6), "x": state["x"].tolist(), "v": state["v"].tolist()}) + "\n")
                fh.flush()


if __name__ == "__main__":
    main()
