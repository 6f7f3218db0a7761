"""``EgmTickSource``: where the loop that the robot drives puts each cycle's message.

As in Drake's ``LcmDrivenLoop``, the loop outside the diagram waits for the driving
message, stores it in a system's state and advances the diagram to the message's time
(:mod:`drake_pathfollow.egm.driven_loop`). This is that system: it holds the newest
EgmRobot and a small record of the cycle (was there a new message, how many robot cycles
went unanswered, how long the robot has been silent, is a stop requested), which the
receiver and the supervisor read.
"""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

__all__ = ["EgmTickSource", "EgmTick", "TICK_FRESH", "TICK_CYCLES", "TICK_MISSED",
           "TICK_SILENCE", "TICK_STOP", "TICK_RESTARTED", "TICK_SILENCE_ENDED",
           "TICK_SIZE"]

# Layout of the ``tick`` output.
# 1.0 when this cycle brings a new EgmRobot (0.0 on a tick made during a silence).
TICK_FRESH = 0
# Robot cycles since the previous tick's message (1 on time; more when datagrams were
# lost or the PC was too late for some).
TICK_CYCLES = 1
# Robot cycles right before this one that got no answer.
TICK_MISSED = 2
# Wall time since the newest message arrived, s (0 on a fresh tick).
TICK_SILENCE = 3
# Non-zero once a stop has been requested: the code of the supervisor's reason for it
# (SupervisorReason: kStopRequested for a signal, SIGINT or SIGTERM; the loop's own
# kRobotPeriodMismatch or kRunStopped); 1.0 (True) is a stop request too.
TICK_STOP = 4
# 1.0 when this cycle's message begins a sequence the controller restarted (a new EGM
# session: the transport took up a far seqno).
TICK_RESTARTED = 5
# On the fresh tick whose message ends a silence (ticks were made without one since the
# previous message): the wall time between the two messages' arrivals, s; else 0. The
# silence as the run says it, so that the outage rule judges the same figure (the last
# silent tick came a few cycles before the message: 0.063 s judged, 0.071 s said).
TICK_SILENCE_ENDED = 6
TICK_SIZE = 7


@dataclasses.dataclass(frozen=True)
class EgmTick:
    """One cycle as the loop saw it."""

    message: object = None  # the newest EgmRobot, or None before the first
    fresh: bool = False
    cycles: int = 1
    missed: int = 0
    silence: float = 0.0
    stop: bool | int = False  # TICK_STOP: False, True or a stop's reason code
    restarted: bool = False  # TICK_RESTARTED
    silence_ended: float = 0.0  # TICK_SILENCE_ENDED

    def Vector(self) -> np.ndarray:
        vector = np.zeros(TICK_SIZE)
        vector[TICK_FRESH] = float(self.fresh)
        vector[TICK_CYCLES] = float(self.cycles)
        vector[TICK_MISSED] = float(self.missed)
        vector[TICK_SILENCE] = float(self.silence)
        vector[TICK_STOP] = float(self.stop)
        vector[TICK_RESTARTED] = float(self.restarted)
        vector[TICK_SILENCE_ENDED] = float(self.silence_ended)
        return vector


class EgmTickSource(LeafSystem):
    """The cycle's message and record, set by the driving loop.

    .. pydrake_system::

        name: EgmTickSource
        output_ports:
        - egm_robot
        - tick

    ``egm_robot`` (abstract): the newest EgmRobot, None before the first. ``tick``
    (``TICK_SIZE``, layout ``TICK_*``). Both come from abstract state that
    :meth:`Push` sets between simulator advances; outputs depend on it alone.
    """

    def __init__(self):
        super().__init__()
        self._record = self.DeclareAbstractState(AbstractValue.Make(EgmTick()))
        state_only = {self.abstract_state_ticket(self._record)}
        self._egm_robot = self.DeclareAbstractOutputPort(
            "egm_robot", lambda: AbstractValue.Make(None),
            lambda context, output: output.set_value(self.Record(context).message),
            prerequisites_of_calc=state_only)
        self._tick = self.DeclareVectorOutputPort(
            "tick", TICK_SIZE,
            lambda context, output: output.SetFromVector(self.Record(context).Vector()),
            prerequisites_of_calc=state_only)

    def get_egm_robot_output_port(self):
        return self._egm_robot

    def get_tick_output_port(self):
        return self._tick

    def Record(self, context) -> EgmTick:
        return context.get_abstract_state(self._record).get_value()

    def Push(self, context, tick: EgmTick) -> None:
        """Makes ``tick`` this cycle's record (``context``: this system's)."""
        context.get_mutable_abstract_state(self._record).set_value(tick)
