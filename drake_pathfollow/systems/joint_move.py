"""JointMoveSource and CommandSelector: bring a real arm from wherever it is to the start
pose in joint space, then hand the station over to the path-following chain."""

import numpy as np
from pydrake.systems.framework import LeafSystem

from drake_pathfollow.control.joint_vectors import ElapsedPeriods
from drake_pathfollow.control.braking import BrakeStep

# Quintic time scaling s(x) = 10x³ − 15x⁴ + 6x⁵: zero speed and acceleration at both
# ends; peak ds/dx = 15/8, peak |d²s/dx²| = 10/√3.
_PEAK_SPEED = 15.0 / 8.0
_PEAK_ACCELERATION = 10.0 / np.sqrt(3.0)


def MoveDuration(q_start, q_goal, velocity_limit, acceleration_limit, *,
                 fraction: float = 0.25, minimum: float = 0.5) -> float:
    """The shortest quintic move in which no joint exceeds ``fraction`` of its velocity
    or acceleration limit, s (at least ``minimum``)."""
    if not 0 < fraction <= 1:
        raise ValueError(f"MoveDuration: fraction must be in (0, 1], got {fraction}")
    distance = np.abs(np.asarray(q_goal, float) - np.asarray(q_start, float))
    by_speed = _PEAK_SPEED * distance / (fraction * np.asarray(velocity_limit, float))
    by_acceleration = np.sqrt(_PEAK_ACCELERATION * distance
                              / (fraction * np.asarray(acceleration_limit, float)))
    return float(max(minimum, by_speed.max(), by_acceleration.max()))


# Fraction of the joints' speed and acceleration limits a move uses by default.
MOVE_FRACTION = 0.25

# JointMoveSource's state: q_start, q_goal, the output q and v (n each), then these.
_T0, _DURATION, _SET, _HELD, _HOLDS = range(5)


class JointMoveSource(LeafSystem):
    """A synchronised quintic joint move from q_start to q_goal, starting at t0, that
    brakes while the station holds the arm and goes on from where its command stopped.

    .. pydrake_system::

        name: JointMoveSource
        input_ports:
        - position_measured
        - hold (optional)
        output_ports:
        - position
        - velocity

    Every ``period`` (at ``offset``) it computes its reference for that time and keeps
    it as state; the outputs are that state, so what the station is sent is exactly
    what the source said. Until a move is set by :meth:`SetMove` it echoes
    ``position_measured`` at zero speed (the arm is held where it is while the run waits
    for the robot). With a move: q_start at rest before t0, the quintic, q_goal at rest
    after t0 + T.

    While ``hold`` is > 0.5 (the station holds the arm: the EGM supervisor's state) it
    decelerates its last reference at ``brake_acceleration`` (default:
    ``acceleration_limit``; the builder passes the joints' own limits) by
    :func:`~drake_pathfollow.control.braking.BrakeStep`, the law the supervisor and the
    diff IK brake by, so all three hold the same command; it never steps to the
    measurement. Once the hold has ended and its reference is at rest, it re-plans the
    rest of the move from there to q_goal, as :func:`MoveDuration` times it with the
    given limits and ``fraction``. :meth:`EndTime` then moves on, and :meth:`HoldCount`
    counts the holds.
    """

    def __init__(self, num_joints: int = 6, *, period: float = 0.004,
                 offset: float = 0.0, velocity_limit=None, acceleration_limit=None,
                 fraction: float = MOVE_FRACTION, brake_acceleration=None):
        super().__init__()
        n = self._n = num_joints
        if not period > 0:
            raise ValueError(f"JointMoveSource: period must be > 0 s, got {period}")
        limits = [np.full(n, np.inf) if limit is None
                  else np.asarray(limit, float).reshape(-1)
                  for limit in (velocity_limit, acceleration_limit)]
        if any(limit.shape != (n,) or not np.all(limit > 0) for limit in limits):
            raise ValueError(
                f"JointMoveSource: velocity_limit and acceleration_limit must be "
                f"{n} values > 0 each")
        if not 0 < fraction <= 1:
            raise ValueError(f"JointMoveSource: fraction must be in (0, 1], got "
                             f"{fraction}")
        self._velocity_limit, self._acceleration_limit = limits
        # A hold brakes at the joints' own limits, as the station's supervisor does
        # (not at the move's gentler fraction): both then hold the same command.
        self._brake_acceleration = (self._acceleration_limit if brake_acceleration is None
                                    else np.asarray(brake_acceleration, float).reshape(-1))
        self._fraction = float(fraction)
        self._period = float(period)
        self._measured = self.DeclareVectorInputPort("position_measured", n)
        self._hold = self.DeclareVectorInputPort("hold", 1)
        self._move = self.DeclareDiscreteState(np.concatenate(
            [np.zeros(4 * n), [0.0, 1.0, 0.0, 0.0, 0.0]]))
        self._last_tick = self.DeclareDiscreteState([np.nan])
        self.DeclarePeriodicDiscreteUpdateEvent(period_sec=period, offset_sec=offset,
                                                update=self._Update)
        self.DeclareInitializationDiscreteUpdateEvent(self._Update)
        self._position = self.DeclareVectorOutputPort(
            "position", n, lambda context, output: output.SetFromVector(
                self._State(context)[2 * n:3 * n]),
            prerequisites_of_calc={self.discrete_state_ticket(self._move)})
        self._velocity = self.DeclareVectorOutputPort(
            "velocity", n, lambda context, output: output.SetFromVector(
                self._State(context)[3 * n:4 * n]),
            prerequisites_of_calc={self.discrete_state_ticket(self._move)})

    def get_hold_input_port(self):
        return self._hold

    def SetMove(self, context, q_start, q_goal, t0: float, duration: float) -> None:
        """Plans the move; the reference follows it from the next tick (now: q_start
        at rest)."""
        if not duration > 0:
            raise ValueError(f"JointMoveSource: duration must be > 0, got {duration}")
        q_start = np.asarray(q_start, float)
        context.SetDiscreteState(self._move, np.concatenate(
            [q_start, np.asarray(q_goal, float), q_start, np.zeros(self._n),
             [t0, duration, 1.0, 0.0, 0.0]]))

    def EndTime(self, context) -> float:
        """When the move (as now planned) ends, s; it moves on after a hold."""
        return float(self._Field(context, _T0) + self._Field(context, _DURATION))

    def IsHeld(self, context) -> bool:
        """True while held, and after a hold until the move has been re-planned."""
        return bool(self._Field(context, _HELD) > 0.5)

    def HoldCount(self, context) -> int:
        """How many holds the move has been through."""
        return int(self._Field(context, _HOLDS))

    def Quintic(self, context, t: float):
        """(q, v) of the planned move at time ``t`` (no hold)."""
        return self._QuinticAt(self._State(context), t)

    def _QuinticAt(self, move, t: float):
        n = self._n
        q0, q1 = move[:n], move[n:2 * n]
        t0, T = move[4 * n + _T0], move[4 * n + _DURATION]
        x = min(max((t - t0) / T, 0.0), 1.0)
        s = x ** 3 * (10 - 15 * x + 6 * x * x)
        ds = 30 * x * x * (1 - x) ** 2 / T
        return q0 + s * (q1 - q0), ds * (q1 - q0)

    def _State(self, context) -> np.ndarray:
        return context.get_discrete_state(self._move).value()

    def _Field(self, context, field: int) -> float:
        return self._State(context)[4 * self._n + field]

    def _Update(self, context, discrete_state):
        n = self._n
        move = self._State(context).copy()
        fields = move[4 * n:]
        now = context.get_time()
        last = context.get_discrete_state(self._last_tick).GetAtIndex(0)
        step = self._period * ElapsedPeriods(last, now, self._period)
        discrete_state.get_mutable_vector(self._last_tick).SetAtIndex(0, now)
        held = self._hold.HasValue(context) and self._hold.Eval(context)[0] > 0.5
        q, v = move[2 * n:3 * n], move[3 * n:4 * n]
        if fields[_SET] < 0.5:
            q_next = (self._measured.Eval(context) if self._measured.HasValue(context)
                      else q)
            v_next = np.zeros(n)
        elif held or (fields[_HELD] > 0.5 and np.any(v)):
            if fields[_HELD] < 0.5:
                fields[_HELD] = 1.0
                fields[_HOLDS] += 1.0
            q_next, v_next = BrakeStep(q, v, self._brake_acceleration, step)
        else:
            if fields[_HELD] > 0.5:
                # The hold is over and the reference at rest: the rest of the move
                # from here.
                move[:n] = q
                fields[_T0] = now
                fields[_DURATION] = MoveDuration(
                    q, move[n:2 * n], self._velocity_limit, self._acceleration_limit,
                    fraction=self._fraction)
                fields[_HELD] = 0.0
                move[4 * n:] = fields
            q_next, v_next = self._QuinticAt(move, now)
        move[2 * n:3 * n], move[3 * n:4 * n] = q_next, v_next
        move[4 * n:] = fields
        discrete_state.get_mutable_vector(self._move).SetFromVector(move)


class CommandSelector(LeafSystem):
    """Passes either the joint move's or the path chain's references to the station.

    .. pydrake_system::

        name: CommandSelector
        input_ports:
        - move_position
        - move_velocity
        - path_position
        - path_velocity
        output_ports:
        - position_reference
        - velocity_reference

    The mode is discrete state (0: joint move, 1: path following), switched by
    :meth:`SetMode` between simulator advances.
    """

    MOVE = 0
    PATH = 1

    def __init__(self, num_joints: int = 6, mode: int = 1):
        super().__init__()
        self._inputs = {name: self.DeclareVectorInputPort(name, num_joints) for name in (
            "move_position", "move_velocity", "path_position", "path_velocity")}
        self._mode = self.DeclareDiscreteState(np.array([float(mode)]))
        self.DeclareVectorOutputPort("position_reference", num_joints,
                                     lambda c, o: o.SetFromVector(self._Pick(c, "position")))
        self.DeclareVectorOutputPort("velocity_reference", num_joints,
                                     lambda c, o: o.SetFromVector(self._Pick(c, "velocity")))

    def SetMode(self, context, mode: int) -> None:
        if mode not in (self.MOVE, self.PATH):
            raise ValueError(f"CommandSelector: mode must be 0 (move) or 1 (path), got {mode}")
        context.SetDiscreteState(self._mode, np.array([float(mode)]))

    def _Pick(self, context, kind):
        source = "path" if context.get_discrete_state(self._mode).value()[0] > 0.5 else "move"
        return self._inputs[f"{source}_{kind}"].Eval(context)
