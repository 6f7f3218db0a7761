"""EgmDrivenLoop's robot clock under send jitter of the robot's header.tm: the diagram's
time follows the robot's clock (no drift), since the cycles are counted from the
accumulated tm, never as a sum of rounded steps (which ran 7-20 % fast)."""

import numpy as np
import pytest

from drake_pathfollow.egm.messages import MakeEgmRobot

from test_egm_driven_loop_clock import T0, Cell
from test_egm_station import Q0, T

# The robot's cycle, ms.
T_MS = 1e3 * T
# Messages a run sends: 1.2 s of the robot's cycles.
N = 300


def JitteredSends(sd_ms: float, n: int, seed: int = 7) -> np.ndarray:
    """Send times (ms, from 0) of n messages after the first on a 4 ms schedule, each
    late or early by Gaussian jitter of sd ``sd_ms`` clipped to [-0.45 T, 0.9 T] (as
    /tmp/qa3_egm/robot.py's --jitter-ms), never before the previous one (a sender
    cannot send in the past). header.tm is the send time in whole ms."""
    rng = np.random.default_rng(seed)
    schedule = T_MS * np.arange(n + 1)
    jitter = np.clip(rng.normal(0.0, sd_ms, n + 1), -0.45 * T_MS, 0.9 * T_MS)
    jitter[0] = 0.0
    return np.maximum.accumulate(schedule + jitter)


@pytest.mark.parametrize("sd_ms", [0.5, 1.0, 1.5, 2.0])
def test_the_diagrams_time_follows_a_robot_clock_with_send_jitter(sd_ms):
    sends = JitteredSends(sd_ms, N)
    tm = np.round(sends).astype(int)
    # The command at rest: the scripted robot reports one reading throughout.
    cell = Cell(np.zeros(6))
    try:
        cell.Start()
        cycles = 0
        for k in range(1, N + 1):
            # Loopback: the datagram arrives when it is sent.
            cell.At(1e-3 * sends[k], k, int(tm[k]))
            cycles += cell.Tick().cycles
            # Each message is one robot cycle; a message advances at least one, and
            # the count, round((tm - tm_0) / T) bounded by the seqnos and arrivals,
            # can be ahead of k by no more than the rounded spread of the jitter
            # (clipped to 1.35 T: round(1.35) = 1 cycle), and never behind it.
            assert k <= cycles <= k + 1, (k, cycles)
        time = cell.simulator.get_context().get_time()
        assert cell.loop.counts["tm_disagreements"] == 0
    finally:
        cell.Close()
    # The diagram's time over the robot's: 1 within one cycle in N (plus where in the
    # cycle the loop stops).
    robot_time = 1e-3 * (tm[-1] - tm[0])
    assert abs(time / robot_time - 1.0) <= (1.0 + 1.0) * T / robot_time


def test_a_regular_tm_with_jittered_arrivals_is_counted_one_cycle_a_message():
    # What ABB's controllers do: tm in step, the network jittering the arrivals.
    rng = np.random.default_rng(3)
    # The command at rest: the scripted robot reports one reading throughout.
    cell = Cell(np.zeros(6))
    try:
        cell.Start()
        for k in range(1, N + 1):
            arrival = k * T + 1e-3 * rng.uniform(-0.45 * T_MS, 0.45 * T_MS)
            cell.At(arrival, k, int(k * T_MS))
            assert cell.Tick().cycles == 1
        assert cell.loop.counts["tm_disagreements"] == 0
        assert cell.clock.now == pytest.approx(T0 + arrival)
    finally:
        cell.Close()


def test_a_backlog_queued_before_the_wait_is_dropped():
    # The robot streamed while the PC planned: 40 datagrams queued, seconds old. The wait
    # drops them and takes the next, fresh message (the stale one made the first move
    # tick a hold of 110-170 cycles and anchored the robot's clock in the past).
    cell = Cell(np.zeros(6))
    try:
        import threading

        for k in range(40):
            cell.Send(k, 4 * k)
        # The fresh one, 0.3 s after the wait began (the wait's socket is real-time).
        fresh = threading.Timer(0.3, lambda: cell.robot.socket.sendto(
            MakeEgmRobot(seqno=40, tm_ms=4000, position=Q0,
                         utilization=0.0).SerializeToString(), cell.robot.address))
        fresh.start()
        status = cell.loop.WaitForFirstMessage(2.0)
        fresh.join()
        assert status is not None
        assert cell.loop.counts["stale_discarded"] >= 3
        assert cell.loop._pending.message.header.tm == 4000
    finally:
        cell.Close()
