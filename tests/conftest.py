import pytest

from quadftc.airframe import load_airframe


@pytest.fixture(scope="session")
def paper_airframe():
    return load_airframe("paper")
