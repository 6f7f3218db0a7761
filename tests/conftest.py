"""Fixtures shared by the test modules."""

import socket

import pytest

from drake_pathfollow.models import ModelsDirectory


@pytest.fixture(scope="session")
def kinematic_gear_flank(tmp_path_factory):
    # The 7 mm gear flank at 2 mm/s on the kinematic station: a whole run in seconds.
    text = (ModelsDirectory() / "scenarios" / "gear_flank.yaml").read_text()
    text = text.replace("station: !SimEgmStation", "station: !SimEgmStation\n  kinematic: true")
    filename = tmp_path_factory.mktemp("scenario") / "gear_flank_kinematic.yaml"
    filename.write_text(text)
    return filename


@pytest.fixture
def pc():
    """The PC's UDP socket on loopback: the address a fake controller sends to (the fake
    controller's tests)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    yield sock
    sock.close()
