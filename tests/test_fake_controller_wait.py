"""The fake controller waits for the PC as a RAPID program that starts EGM does: before
the first correction it keeps sending for ``wait_for_pc`` (``--wait-for-pc-s``, 30 s by
default), and only from the first correction on does the comm timeout count. The README
starts it before ``run``, which takes seconds to import and plan before it listens."""

import argparse
import math
import re
import select
import subprocess
import sys
import time

import numpy as np
import pytest

from drake_pathfollow.egm.fake_controller.cli import (
    AddFakeControllerArguments,
    ConfigFromArguments,
)
from drake_pathfollow.egm.fake_controller.config import FakeControllerConfig
from drake_pathfollow.egm.messages import EgmRobot, MakeEgmSensor, ParseEgmRobot

# A FakeController sending to the pc fixture's socket (conftest), as the fake
# controller's own tests make it.
from test_fake_controller import PERIOD, _Controller

CLI = [sys.executable, "-m", "drake_pathfollow.cli"]


def _Drain(sock, timeout=0.0) -> list[tuple[bytes, tuple]]:
    """Every datagram waiting on ``sock``; waits up to ``timeout`` for the first one."""
    datagrams = []
    while select.select([sock], [], [], timeout if not datagrams else 0.0)[0]:
        datagrams.append(sock.recvfrom(65536))
    return datagrams


def _Answer(pc, data: bytes, sender, seqno: int) -> None:
    """Answers the EgmRobot ``data`` with a correction holding its joints."""
    message = EgmRobot()
    message.ParseFromString(data)
    position = ParseEgmRobot(message).position
    pc.sendto(MakeEgmSensor(seqno=seqno, tm_ms=4 * seqno, position=position,
                            velocity=np.zeros(6)).SerializeToString(), sender)


# --- one cycle at a time (a synthetic clock) ------------------------------------------


def test_a_pc_that_never_answers_ends_the_session_after_the_wait(pc):
    controller = _Controller(pc, comm_timeout=0.1, wait_for_pc=0.5)
    # Cycles at t < 0.5 s run (k = 0..124), though 0.1 s is the comm timeout; the one
    # due at 0.5 s ends the session and sends nothing more.
    running = [controller.step(k * PERIOD) for k in range(150)]
    received = _Drain(pc, timeout=0.05)
    controller.close()
    assert running == [True] * 125 + [False] * 25
    assert len(received) == 125
    assert controller.summary.end_reason == "no_pc"
    assert controller.summary.applied == 0


def test_the_comm_timeout_counts_from_the_first_correction(pc):
    controller = _Controller(pc, comm_timeout=0.1, wait_for_pc=1.0)
    # 0.6 s unanswered, six comm timeouts: the controller still offers the session.
    for k in range(150):
        assert controller.step(k * PERIOD), k
    (data, sender), *_ = _Drain(pc, timeout=1.0)
    _Answer(pc, data, sender, seqno=0)
    assert select.select([controller.udp_socket], [], [], 1.0)[0], "no answer arrived"
    # Read at t_150 = 0.6 s; then nothing: the comm timeout ends it 0.1 s later.
    assert controller.step(150 * PERIOD)
    assert controller.summary.applied == 1
    assert controller.step(0.6999)
    assert not controller.step(0.7001)
    controller.close()
    assert controller.summary.end_reason == "comm_timeout"


@pytest.mark.parametrize("value", [0.0, -1.0, math.nan])
def test_a_wait_that_is_not_positive_is_refused(value):
    with pytest.raises(ValueError, match=r"^wait_for_pc must be > 0 s"):
        FakeControllerConfig(wait_for_pc=value)


def test_the_wait_option_is_in_seconds_and_defaults_to_30():
    parser = argparse.ArgumentParser()
    AddFakeControllerArguments(parser)
    assert ConfigFromArguments(parser.parse_args([])).wait_for_pc == 30.0
    assert ConfigFromArguments(
        parser.parse_args(["--wait-for-pc-s", "2.5"])).wait_for_pc == 2.5
    assert math.isinf(ConfigFromArguments(
        parser.parse_args(["--wait-for-pc-s", "inf"])).wait_for_pc)


# --- the command, in its own process ---------------------------------------------------


def _FakeController(pc, *options):
    return subprocess.Popen([*CLI, "fake-controller", "--target",
                             f"127.0.0.1:{pc.getsockname()[1]}", *options],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _Finish(process, timeout=30.0):
    try:
        out, err = process.communicate(timeout=timeout)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 0, err
    return out


def _Counter(summary: str, name: str) -> int:
    return int(re.search(rf" {name}=(\d+)", summary).group(1))


def test_a_pc_that_answers_seconds_after_the_controller_starts_gets_a_session(pc):
    # The README's order: the fake controller first, with its defaults (1 s comm
    # timeout); the PC answers only 2.5 s after the first datagram, then for 1 s, then
    # stops, as `run` does once the path is done.
    fake = _FakeController(pc)
    try:
        assert _Drain(pc, timeout=30.0), "the fake controller never sent"
        first = time.monotonic()
        while time.monotonic() < first + 2.5:
            _Drain(pc, timeout=0.1)
        answered = 0
        while time.monotonic() < first + 3.5:
            for data, sender in _Drain(pc, timeout=0.1):
                _Answer(pc, data, sender, seqno=answered)
                answered += 1
    finally:
        out = _Finish(fake)
    assert answered > 0, "the fake controller stopped sending before the PC answered"
    summary = out.strip().splitlines()[-1]
    assert "(comm timeout): session ended" in out, out
    assert " end=comm_timeout " in summary, summary
    # Every answer is a new seqno: each is accepted (applied or superseded), none
    # rejected.
    applied, superseded = _Counter(summary, "applied"), _Counter(summary, "superseded")
    assert applied + superseded == answered, summary


def test_a_pc_that_never_answers_ends_the_command_with_a_clear_line(pc):
    fake = _FakeController(pc, "--wait-for-pc-s", "1.5")
    out = _Finish(fake)
    port = pc.getsockname()[1]
    assert (f"fake-controller: no correction from the PC within 1.5 s: is "
            f"drake-pathfollow run listening on 127.0.0.1:{port}? session ended") in out
    summary = out.strip().splitlines()[-1]
    assert " end=no_pc " in summary, summary
    # The deadlines before 1.5 s (k = 0..374) ran or were counted missed, at 4 ms each.
    assert (_Counter(summary, "generated") + _Counter(summary, "missed_deadlines")
            == round(1.5 / PERIOD)), summary
