import signal

import pytest
from hypothesis import settings

from quadftc.common.airframe import load_airframe

#: every random source seeded: Hypothesis draws the same examples on every run and machine (its
#: per-test fixed seed; no example database carried over from earlier runs), as every other
#: random stream of the suite is seeded
settings.register_profile("seeded", derandomize=True, database=None)
settings.load_profile("seeded")


@pytest.fixture(autouse=True)
def sigint_as_ctrl_c():
    """The tests stop processes with SIGINT as a user's Ctrl-C does. A non-interactive shell starts
    a background job (`.ci/run &`, nohup) with SIGINT ignored, its children inherit that, and Python
    then installs no KeyboardInterrupt handler, so a SIGINT sent would be lost (seen: a fly that
    ran on for 60 s, a vehicle killed without its stats). With Ctrl-C's handler in the test
    process, what a test starts gets SIG_DFL (exec resets a handler) and handles SIGINT."""
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(scope="session")
def paper_airframe():
    return load_airframe("paper")


@pytest.fixture
def vehicle():
    """start(*options) -> a sim-vehicle process (mavlink_helpers.VehicleProcess), stopped at the end."""
    from mavlink_helpers import VehicleProcess

    procs = []

    def start(*extra):
        procs.append(VehicleProcess(*extra))
        return procs[-1]

    yield start
    for v in procs:
        v.stop()
