"""``StationHandle``: a built station and the little that differs between kinds.

Every station's diagram exports the same ports (:mod:`~drake_pathfollow.station.
make_station`), so the control diagram is wired once. What is left differs in kind, not
in wiring: how the arm's initial position is set, how a run on the station starts (a
Simulator against the simulated arm; the robot's messages driving the loop on the real
one), what it says about a hold, how it ends and what it counted. Runs call these
methods and never ask which station they have.
"""

import contextlib

import numpy as np
from pydrake.systems.framework import Diagram

from drake_pathfollow.station.sim_egm_robot import SetInitialPositions as SetArmAtRest


# The simulated arm is at rest when no joint's measured speed exceeds this, rad/s: its
# velocity_measured is the model's own, free of noise.
REST_SPEED = 1e-4


class RobotNotReady(RuntimeError):
    """The robot never answered, or it is not in a state to move."""


class StationHandle:
    """The simulated station's behaviour; :class:`~drake_pathfollow.station.
    egm_station_handle.EgmStationHandle` overrides it for the robot."""

    def __init__(self, diagram: Diagram):
        self.diagram = diagram

    def SetInitialPositions(self, root_context, q) -> None:
        """Puts the arm (or, before the robot's first message, what the station assumes
        of it) at rest at ``q`` (rad)."""
        SetArmAtRest(self.diagram, self.diagram.GetMyMutableContextFromRoot(root_context),
                     np.asarray(q, dtype=float))

    def Prepare(self, simulator, *, initial_positions, realtime: bool, transport, say):
        """Before ``simulator.Initialize()``: the simulated arm at rest at
        ``initial_positions``, at wall-clock rate with ``realtime``. (``transport`` and
        ``say`` serve the robot's station.)"""
        self.SetInitialPositions(simulator.get_mutable_context(), initial_positions)
        if realtime:
            simulator.set_target_realtime_rate(1.0)

    def Connect(self, simulator, *, connect_timeout: float, stop_requested, say):
        """After ``simulator.Initialize()``: what advances the run (a Simulator, or what
        quacks like one) and where the arm stands if the station learnt it (rad, else
        None: it is where ``Prepare`` put it)."""
        return simulator, None

    def Running(self):
        """The ``with`` block the run's loop executes in."""
        return contextlib.nullcontext()

    def AtRest(self, root_context) -> bool:
        """Whether the arm is at rest, judged the station's way. A station that judges
        rest over a span of its measurements advances the run (the stepper ``Connect``
        returned) that long first; the simulated one judges its measured velocity now
        (below ``REST_SPEED``) and advances nothing."""
        velocity = self.diagram.GetOutputPort("velocity_measured").Eval(
            self.diagram.GetMyContextFromRoot(root_context))
        return bool(np.abs(velocity).max() < REST_SPEED)

    def DescribeNotAtRest(self, root_context) -> str | None:
        """Why the arm is not at rest by :meth:`AtRest`'s judgement, in words (None: it
        is, or a station that says nothing more)."""
        velocity = self.diagram.GetOutputPort("velocity_measured").Eval(
            self.diagram.GetMyContextFromRoot(root_context))
        i = int(np.argmax(np.abs(velocity)))
        if abs(velocity[i]) < REST_SPEED:
            return None
        return (f"joint {i + 1} still moves at {abs(velocity[i]):.2e} rad/s, at rest "
                f"below {REST_SPEED:g}")

    def EndedByRobot(self, root_context) -> str | None:
        """When the station stopped because the robot stopped following (its program,
        motors or EGM motion ended): what was off, in words; else None. The simulated
        controller never stops."""
        return None

    def HoldCount(self, root_context) -> int:
        """Holds the station has entered so far (0: a station that never holds)."""
        return 0

    def DescribeLastHold(self, root_context) -> str | None:
        """When and why the latest hold began (None: none, or not known)."""
        return None

    def HoldCauseCounts(self, root_context) -> dict[str, int]:
        """Holds entered so far per cause, in words (empty: a station that never
        holds, or does not know why)."""
        return {}

    def DescribeHold(self, root_context) -> str:
        """What holds the arm, in words."""
        return "held"

    def DescribeReady(self, root_context) -> str:
        """The line that says the robot is ready to move (the robot's states, and
        those it does not report)."""
        return "robot ready: the simulated controller"

    def CheckRobotPeriod(self, root_context) -> bool:
        """Whether the robot's cycle is measured and is the station's period (the EGM
        station measures it from the robot's first messages and raises RobotNotReady on
        a mismatch); the simulated controller's cycle is its own."""
        return True

    def SetWaitingForRobot(self, root_context, waiting: bool) -> None:
        """Whether the run waits for the robot to be ready, before anything has moved
        (WaitForRobot): the EGM station then waits a silence out instead of stopping on
        it; from the end of the wait on, a silence is a hold or a stop. (The simulated
        controller is never silent.)"""

    def DescribeNotReady(self, root_context) -> str:
        """What keeps the robot from moving, naming the values it sent; "" if ready."""
        return self.diagram.GetOutputPort("robot_status_text").Eval(
            self.diagram.GetMyContextFromRoot(root_context))

    def Finish(self, error: Exception | None, say) -> dict | None:
        """At the end of a run (``error``: what ended it, or None): brings the arm to rest
        if the run failed, closes the connection; returns what the station counted (as
        metrics keys) or None."""
        return None

    def Close(self) -> None:
        """Releases what the station holds open (idempotent)."""
