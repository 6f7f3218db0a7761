"""The fake controller's datagrams on the network: the simulated link its EgmRobot
datagrams go out through, which can lose, duplicate, reorder and delay them, and the
drain of the datagrams waiting on one of its sockets."""

import heapq
import random

from drake_pathfollow.egm.fake_controller.config import FakeControllerConfig
from drake_pathfollow.egm.fake_controller.summary import FakeControllerSummary

# A flood must not keep one cycle draining for ever; the rest waits for the next cycle.
MAX_DATAGRAMS_PER_CYCLE = 1000


def ReceiveWaiting(udp_socket, buffer_size: int):
    """Yields the datagrams waiting on the non-blocking ``udp_socket``, each read into
    ``buffer_size`` bytes, until none is left or MAX_DATAGRAMS_PER_CYCLE reads were
    made."""
    for _ in range(MAX_DATAGRAMS_PER_CYCLE):
        try:
            data, _sender = udp_socket.recvfrom(buffer_size)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            # ICMP port unreachable from an earlier send surfaces here on Linux; the
            # PC not listening yet is not an error of this cycle.
            continue
        yield data


class SimulatedNetwork:
    """The link from the controller to the PC, after ``udp_socket``: each datagram is
    lost, sent twice or swapped with the next one with the config's probabilities
    (``loss``, ``duplicate``, ``reorder``, drawn from a generator seeded with ``seed``),
    and held ``network_delay`` plus uniform 0..``jitter`` before it goes on the wire.
    What it does is counted in ``summary``."""

    def __init__(self, config: FakeControllerConfig, summary: FakeControllerSummary,
                 udp_socket, target: tuple[str, int]):
        self.config = config
        self.summary = summary
        self.udp_socket = udp_socket
        self._target = target
        self._random = random.Random(config.seed)
        # (release time, order, datagram) and a datagram held back to be sent after the
        # next one (reorder).
        self._in_flight = []
        self._order = 0
        self._held_for_reorder = None

    def Send(self, datagram: bytes, now: float) -> None:
        """Puts ``datagram`` on the link at ``now``; it goes out at a :meth:`Flush` once
        its delay has passed (or never, if lost)."""
        config, summary = self.config, self.summary
        if self._random.random() < config.loss:
            summary.dropped_by_loss += 1
            return
        copies = [datagram]
        if self._random.random() < config.duplicate:
            copies.append(datagram)
            summary.duplicated += 1
        if self._held_for_reorder is not None:
            copies += self._held_for_reorder
            self._held_for_reorder = None
        elif self._random.random() < config.reorder:
            self._held_for_reorder = copies
            summary.reordered += 1
            return
        for copy in copies:
            release = now + config.network_delay + self._random.uniform(0.0, config.jitter)
            heapq.heappush(self._in_flight, (release, self._order, copy))
            self._order += 1

    def Flush(self, now: float) -> None:
        """Sends every datagram whose network delay has passed at ``now``."""
        while self._in_flight and self._in_flight[0][0] <= now:
            _, _, datagram = heapq.heappop(self._in_flight)
            try:
                self.udp_socket.sendto(datagram, self._target)
                self.summary.sent += 1
            except OSError:
                # Nobody listening (ICMP unreachable) or a full buffer: lost on the way.
                pass

    def NextRelease(self) -> float | None:
        """When the next delayed datagram is due (None: none is held)."""
        return self._in_flight[0][0] if self._in_flight else None

    def Held(self) -> int:
        """Datagrams the link still holds: delayed, or held back to be reordered."""
        return len(self._in_flight) + len(self._held_for_reorder or [])
