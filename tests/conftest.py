import pytest

from quadftc.common.airframe import load_airframe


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
