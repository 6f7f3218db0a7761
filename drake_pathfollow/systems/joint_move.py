"""JointMoveSource and CommandSelector: bring a real arm from wherever it is to the start
pose in joint space, then hand the station over to the path-following chain."""

import numpy as np
from pydrake.systems.framework import LeafSystem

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

# JointMoveSource's state after q_start and q_goal: where each field is.
_T0, _DURATION, _SET, _HELD, _HOLDS = range(5)


class JointMoveSource(LeafSystem):
    """A synchronised quintic joint move from q_start to q_goal, starting at t0, that
    pauses while the station holds the arm and goes on from where the arm stands.

    .. pydrake_system::

        name: JointMoveSource
        input_ports:
        - position_measured
        - hold (optional)
        output_ports:
        - position
        - velocity

    Until a move is set it echoes ``position_measured`` at zero speed (the arm is held
    where it is, whatever it is, while the run waits for the robot). With a move set by
    :meth:`SetMove`: q_start at rest before t0, the quintic, q_goal at rest after t0 + T.

    With ``period`` it has a ``hold`` input (> 0.5 while the station holds the arm: the
    EGM watchdog's state) and looks at it every ``period`` (at ``offset``). While held
    it echoes ``position_measured`` at zero speed, as before a move. The move's clock
    does not stop for the hold, so picking the quintic up where it was would put the
    reference ahead of the held arm (the watchdog refuses to pass that, and would end
    the run); instead, the first look after the hold re-plans the rest of the move from
    the measurement at rest to q_goal, as :func:`MoveDuration` times it with the given
    limits and ``fraction``. :meth:`EndTime` then moves on, and :meth:`HoldCount`
    counts the holds.
    """

    def __init__(self, num_joints: int = 6, *, period: float | None = None,
                 offset: float = 0.0, velocity_limit=None, acceleration_limit=None,
                 fraction: float = MOVE_FRACTION):
        super().__init__()
        self._n = num_joints
        self._measured = self.DeclareVectorInputPort("position_measured", num_joints)
        # [q_start (n), q_goal (n), then at 2n + _T0 ... _HOLDS: t0, T, 1 once a move is
        # set, 1 while held, holds so far].
        self._move = self.DeclareDiscreteState(np.concatenate(
            [np.zeros(2 * num_joints), [0.0, 1.0, 0.0, 0.0, 0.0]]))
        self._hold = None
        if period is not None:
            if not period > 0:
                raise ValueError(f"JointMoveSource: period must be > 0 s, got {period}")
            limits = [None if limit is None else np.asarray(limit, float).reshape(-1)
                      for limit in (velocity_limit, acceleration_limit)]
            if any(limit is None or limit.shape != (num_joints,) or not np.all(limit > 0)
                   for limit in limits):
                raise ValueError(
                    "JointMoveSource: with a period (to re-plan after a hold) it needs "
                    f"velocity_limit and acceleration_limit, {num_joints} values > 0 each")
            if not 0 < fraction <= 1:
                raise ValueError(f"JointMoveSource: fraction must be in (0, 1], got "
                                 f"{fraction}")
            self._velocity_limit, self._acceleration_limit = limits
            self._fraction = float(fraction)
            self._hold = self.DeclareVectorInputPort("hold", 1)
            self.DeclarePeriodicDiscreteUpdateEvent(period_sec=period, offset_sec=offset,
                                                    update=self._LookAtHold)
        self._position = self.DeclareVectorOutputPort("position", num_joints,
                                                      self._CalcPosition)
        self._velocity = self.DeclareVectorOutputPort("velocity", num_joints,
                                                      self._CalcVelocity)

    def get_hold_input_port(self):
        if self._hold is None:
            raise RuntimeError("JointMoveSource: built without a period, it has no hold "
                               "input")
        return self._hold

    def SetMove(self, context, q_start, q_goal, t0: float, duration: float) -> None:
        if not duration > 0:
            raise ValueError(f"JointMoveSource: duration must be > 0, got {duration}")
        context.SetDiscreteState(self._move, np.concatenate(
            [np.asarray(q_start, float), np.asarray(q_goal, float),
             [t0, duration, 1.0, 0.0, 0.0]]))

    def EndTime(self, context) -> float:
        """When the move (as now planned) ends, s; it moves on after a hold."""
        t0, T = self._Field(context, _T0), self._Field(context, _DURATION)
        return float(t0 + T)

    def IsHeld(self, context) -> bool:
        return bool(self._Field(context, _HELD) > 0.5)

    def HoldCount(self, context) -> int:
        """How many holds the move has been through."""
        return int(self._Field(context, _HOLDS))

    def _State(self, context) -> np.ndarray:
        return context.get_discrete_state(self._move).value()

    def _Field(self, context, field: int) -> float:
        return self._State(context)[2 * self._n + field]

    def _LookAtHold(self, context, discrete_state):
        n = self._n
        state = self._State(context)
        move, fields = state.copy(), state[2 * n:]
        if fields[_SET] < 0.5:
            return
        held = self._hold.HasValue(context) and self._hold.Eval(context)[0] > 0.5
        if held and fields[_HELD] < 0.5:
            move[2 * n + _HELD] = 1.0
            move[2 * n + _HOLDS] += 1.0
        elif not held and fields[_HELD] > 0.5:
            q_now = self._measured.Eval(context)
            move[:n] = q_now
            move[2 * n + _T0] = context.get_time()
            move[2 * n + _DURATION] = MoveDuration(
                q_now, move[n:2 * n], self._velocity_limit, self._acceleration_limit,
                fraction=self._fraction)
            move[2 * n + _HELD] = 0.0
        else:
            return
        discrete_state.get_mutable_vector(self._move).SetFromVector(move)

    def _Scaling(self, context):
        move = self._State(context)
        fields = move[2 * self._n:]
        if fields[_SET] < 0.5 or fields[_HELD] > 0.5:
            q = self._measured.Eval(context)
            return q, q, 0.0, 0.0
        q0, q1 = move[:self._n], move[self._n:2 * self._n]
        t0, T = fields[_T0], fields[_DURATION]
        x = min(max((context.get_time() - t0) / T, 0.0), 1.0)
        s = x ** 3 * (10 - 15 * x + 6 * x * x)
        ds = 30 * x * x * (1 - x) ** 2 / T
        return q0, q1, s, ds

    def _CalcPosition(self, context, output):
        q0, q1, s, _ = self._Scaling(context)
        output.SetFromVector(q0 + s * (q1 - q0))

    def _CalcVelocity(self, context, output):
        q0, q1, _, ds = self._Scaling(context)
        output.SetFromVector(ds * (q1 - q0))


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
