"""JointMoveSource and CommandSelector: bring a real arm from wherever it is to the start
pose in joint space, then hand the station over to the path-following chain."""

import heapq
import math

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable, JointIndex
from pydrake.systems.framework import LeafSystem

from drake_pathfollow.control.joint_vectors import ElapsedPeriods
from drake_pathfollow.control.braking import BrakeStep

# Quintic time scaling s(x) = 10x³ − 15x⁴ + 6x⁵: zero speed and acceleration at both
# ends; peak ds/dx = 15/8, peak |d²s/dx²| = 10/√3.
_PEAK_SPEED = 15.0 / 8.0
_PEAK_ACCELERATION = 10.0 / np.sqrt(3.0)


def MoveDuration(q_start, q_goal, velocity_limit, acceleration_limit, *,
                 fraction: float = 0.25, minimum: float = 0.5, tcp_speed=None,
                 tcp_speed_limit: float = math.inf) -> float:
    """The shortest quintic move in which no joint exceeds ``fraction`` of its velocity
    or acceleration limit, s (at least ``minimum``); with ``tcp_speed`` (a
    :class:`MoveTcpSpeed`) stretched until the TCP's speed along it is at most
    ``tcp_speed_limit`` (m/s) too. The quintic's shape is fixed, so the TCP speed at
    every point of the move scales as 1/T: the stretch is exact, T = bound / limit, with
    the bound :meth:`MoveTcpSpeed.PeakFactors` gives (never below the speed sampled)."""
    if not 0 < fraction <= 1:
        raise ValueError(f"MoveDuration: fraction must be in (0, 1], got {fraction}")
    if not tcp_speed_limit > 0:
        raise ValueError(f"MoveDuration: tcp_speed_limit must be > 0 m/s, got "
                         f"{tcp_speed_limit}")
    distance = np.abs(np.asarray(q_goal, float) - np.asarray(q_start, float))
    by_speed = _PEAK_SPEED * distance / (fraction * np.asarray(velocity_limit, float))
    by_acceleration = np.sqrt(_PEAK_ACCELERATION * distance
                              / (fraction * np.asarray(acceleration_limit, float)))
    duration = float(max(minimum, by_speed.max(), by_acceleration.max()))
    if tcp_speed is not None and math.isfinite(tcp_speed_limit):
        _, bound = tcp_speed.PeakFactors(q_start, q_goal)
        duration = max(duration, bound / tcp_speed_limit)
    return duration


class MoveTcpSpeed:
    """The TCP's speed along a quintic joint move, by forward kinematics of the
    controller's model of the arm (``plant``, its TCP frame ``frame_E``).

    Along q(x) = q0 + s(x)·Δq (x = t/T) the TCP moves at |J(q)·Δq|·s'(x)/T: a shape
    factor g(x) = |J(q(x))·Δq|·s'(x) (m) over the duration. :meth:`PeakFactors`
    samples g and bounds it between the samples. Every joint between the base and the
    TCP is revolute, so with R the chain's length (the sum of the distances from each
    joint's origin to the next, and from the last to the TCP: no joint axis is farther
    from the TCP) and L = Σ|Δq_j|: |dp/ds| ≤ R·L and |d²p/ds²| ≤ R·L² (each
    ∂²p/∂q_j∂q_k is an axis crossed with a lever ≤ R), hence |g'(x)| ≤ G =
    R·L·(L·(15/8)² + 10/√3), and between two samples Δx apart g exceeds the larger of
    them by at most G·Δx/2. From 32 even intervals, the interval whose bound is highest
    is halved until no bound exceeds the largest sample by more than
    ``relative_slack`` of it (or ``max_samples`` have been taken: the bound is then
    looser, the move only slower). Only the intervals near the peak need halving: a
    median of 280 samples over random moves of the IRB 120 (5 ms), at most 512 (20 ms,
    5 EGM cycles), where an even grid at 1 % took ~1000 for every move, ~30 ms, twice
    at each move's start: the EGM loop then left 15 cycles unanswered, a hold of the PC
    "falling behind" before the arm moved, on every run. The defaults' 5 % slack makes
    a move capped by the TCP speed at most 5 % slower than it could be (13 % where
    512 samples do not reach it). The last few moves' factors are remembered, so that
    the peak said of a planned move costs nothing.
    """

    def __init__(self, plant, frame_E, *, relative_slack: float = 0.05,
                 max_samples: int = 512):
        if not relative_slack > 0:
            raise ValueError(f"MoveTcpSpeed: relative_slack must be > 0, got "
                             f"{relative_slack}")
        if not (isinstance(max_samples, int) and max_samples >= 16):
            raise ValueError(f"MoveTcpSpeed: max_samples must be an integer >= 16, got "
                             f"{max_samples}")
        self._plant = plant
        self._frame_E = frame_E
        self._context = plant.CreateDefaultContext()
        self._relative_slack = float(relative_slack)
        self._max_samples = max_samples
        self._chain = _RevoluteChain(plant, frame_E.body())
        self._reach = None
        self._remembered = {}
        # Jacobians evaluated so far: what bounding moves has cost (bench_move_plan).
        self.evaluations = 0

    @property
    def reach(self) -> float:
        """R: the chain's length from the first joint's origin to the TCP, m."""
        if self._reach is None:
            self._reach = self._ChainLength()
        return self._reach

    def Speed(self, q, dq_dt) -> float:
        """The TCP's speed at joint angles ``q`` moving at ``dq_dt``, m/s."""
        return float(np.linalg.norm(self._Jacobian(q) @ np.asarray(dq_dt, float)))

    def PeakFactors(self, q_start, q_goal) -> tuple[float, float]:
        """(largest sample of g, bound on g over the whole move), m: the move's peak TCP
        speed over a duration T is the first / T, and at most the second / T."""
        q0 = np.asarray(q_start, float)
        dq = np.asarray(q_goal, float) - q0
        key = (q0.tobytes(), dq.tobytes())
        if key in self._remembered:
            return self._remembered[key]
        L = float(np.abs(dq).sum())
        if L == 0.0:
            return 0.0, 0.0
        G = self.reach * L * (L * _PEAK_SPEED ** 2 + _PEAK_ACCELERATION)
        x = np.linspace(0.0, 1.0, 33)
        g = [self._ShapeFactor(q0, dq, xi) for xi in x]
        largest = max(g)
        # Max-heap of (−bound, left, right, g(left), g(right)) over the intervals.
        heap = [(-(max(ga, gb) + G * (b - a) / 2.0), a, b, ga, gb)
                for a, b, ga, gb in zip(x[:-1], x[1:], g[:-1], g[1:])]
        heapq.heapify(heap)
        samples = len(x)
        while (-heap[0][0] > largest * (1.0 + self._relative_slack)
               and samples < self._max_samples):
            _, a, b, ga, gb = heapq.heappop(heap)
            m = 0.5 * (a + b)
            gm = self._ShapeFactor(q0, dq, m)
            samples += 1
            largest = max(largest, gm)
            half = G * (m - a) / 2.0
            heapq.heappush(heap, (-(max(ga, gm) + half), a, m, ga, gm))
            heapq.heappush(heap, (-(max(gm, gb) + half), m, b, gm, gb))
        result = (largest, max(largest, -heap[0][0]))
        if len(self._remembered) >= 8:
            self._remembered.pop(next(iter(self._remembered)))
        self._remembered[key] = result
        return result

    def _ShapeFactor(self, q0, dq, x: float) -> float:
        """g(x) = |J(q0 + s(x)·Δq)·Δq|·s'(x), m."""
        s = x ** 3 * (10 - 15 * x + 6 * x * x)
        ds = 30 * x * x * (1 - x) ** 2
        return ds * float(np.linalg.norm(self._Jacobian(q0 + s * dq) @ dq))

    def _Jacobian(self, q) -> np.ndarray:
        self.evaluations += 1
        plant, context = self._plant, self._context
        plant.SetPositions(context, np.asarray(q, float))
        world = plant.world_frame()
        return plant.CalcJacobianTranslationalVelocity(
            context, JacobianWrtVariable.kQDot, self._frame_E, np.zeros(3), world, world)

    def _ChainLength(self) -> float:
        # Each term joins two points fixed in one body: the same at any joint angles.
        plant, context = self._plant, self._context
        plant.SetPositions(context, np.zeros(plant.num_positions()))
        points = [self._frame_E.CalcPoseInWorld(context).translation()]
        points += [joint.frame_on_child().CalcPoseInWorld(context).translation()
                   for joint in self._chain]
        return float(sum(np.linalg.norm(a - b) for a, b in zip(points, points[1:])))


def _RevoluteChain(plant, body) -> list:
    """The joints from ``body`` in to the world that move (revolute; welds skipped),
    TCP side first; ValueError for any other kind (the bound holds for revolute ones)."""
    by_child = {}
    for index in range(plant.num_joints()):
        joint = plant.get_joint(JointIndex(index))
        by_child[joint.child_body().index()] = joint
    chain = []
    while body.index() in by_child:
        joint = by_child[body.index()]
        if joint.num_positions() > 0:
            if joint.type_name() != "revolute":
                raise ValueError(f"MoveTcpSpeed: joint {joint.name()} is "
                                 f"{joint.type_name()}; only revolute joints are bounded")
            chain.append(joint)
        body = joint.parent_body()
    return chain


# Fraction of the joints' speed and acceleration limits a move uses by default.
MOVE_FRACTION = 0.25

# JointMoveSource's state: q_start, q_goal, the output q and v (n each), then these.
_T0, _DURATION, _SET, _HELD, _HOLDS = range(5)
# Values of the _SET field: no move yet, echoing position_measured; held where HoldAt
# put it; a move set (SetMove).
_ECHO, _HELD_AT, _MOVE_SET = 0.0, -1.0, 1.0


class JointMoveSource(LeafSystem):
    """A synchronised quintic joint move from q_start to q_goal, starting at t0, that
    brakes while the station holds the arm and goes on from where its command stopped
    (its braked reference, at rest: never from the measurement).

    .. pydrake_system::

        name: JointMoveSource
        input_ports:
        - position_measured
        - hold (optional)
        - station_position_command (optional)
        - station_velocity_command (optional)
        output_ports:
        - position
        - velocity

    Every ``period`` (at ``offset``) it computes its reference for that time and keeps
    it as state; the outputs are that state, so what the station is sent is exactly
    what the source said. Until a move is set by :meth:`SetMove` (or :meth:`PlanMove`)
    it echoes ``position_measured`` at zero speed, or once :meth:`HoldAt` has put it
    somewhere (where the robot's first message said the arm is) holds there: the arm is
    held where it is while the run waits for the robot. With a move: q_start at rest before t0, the quintic's
    position at each tick, q_goal exactly and at rest after t0 + T.

    The velocity sent with a position is the step just taken over the tick's interval
    h (robot cycles since the last tick times ``period``): v_k = (q_k − q_{k−1}) / h, as
    the path chain's (q_k = q_{k−1} + h·v_k), so that each position reference is the
    previous one plus speedRef times the time between them. That is the quintic's mean
    speed over the step: never above its peak, and its changes never above its peak
    acceleration times h (a divided difference; for equal steps). A hold keeps the same
    relation (:func:`BrakeStep`).

    With ``tcp_speed`` (a :class:`MoveTcpSpeed`) the move's duration is stretched until
    the TCP's speed is at most ``tcp_speed_limit`` (m/s; the station's
    ``max_move_tcp_speed``), at :meth:`PlanMove` and when the move is re-planned after
    a hold.

    While ``hold`` is > 0.5 (the station holds the arm: the EGM supervisor's state) it
    decelerates its last reference at ``brake_acceleration`` (default:
    ``acceleration_limit``; the builder passes the joints' own limits) by
    :func:`~drake_pathfollow.control.braking.BrakeStep`, the law the supervisor and the
    diff IK brake by, so all three hold the same command; it never steps to the
    measurement. With ``station_position_command`` and ``station_velocity_command``
    connected (the station's own command: the EGM station's) it brakes from those
    instead while held, so that it also goes on from where the station re-anchored its command
    (the EGM supervisor brakes from where an arm that ran on through a silence stands).
    Once the hold has ended and its reference is at rest, it re-plans the
    rest of the move from there to q_goal, as :func:`MoveDuration` times it with the
    given limits, ``fraction`` and TCP speed limit. :meth:`EndTime` then moves on, and
    :meth:`HoldCount` counts the holds.
    """

    def __init__(self, num_joints: int = 6, *, period: float = 0.004,
                 offset: float = 0.0, velocity_limit=None, acceleration_limit=None,
                 fraction: float = MOVE_FRACTION, brake_acceleration=None,
                 tcp_speed: MoveTcpSpeed | None = None,
                 tcp_speed_limit: float = math.inf):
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
        if not tcp_speed_limit > 0:
            raise ValueError(f"JointMoveSource: tcp_speed_limit must be > 0 m/s, got "
                             f"{tcp_speed_limit}")
        self._fraction = float(fraction)
        self._period = float(period)
        self._tcp_speed = tcp_speed
        self._tcp_speed_limit = float(tcp_speed_limit)
        self._measured = self.DeclareVectorInputPort("position_measured", n)
        self._hold = self.DeclareVectorInputPort("hold", 1)
        self._station_position = self.DeclareVectorInputPort("station_position_command", n)
        self._station_velocity = self.DeclareVectorInputPort("station_velocity_command", n)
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

    def HoldAt(self, context, q) -> None:
        """Until a move is set, the reference stays at ``q`` at rest instead of echoing
        ``position_measured``: commanding each reading walks the arm by whatever the
        reading differs from the servo's own position (noise as a random walk; a bias b,
        b every cycle), which feedback, data and not truth, must not do."""
        n = self._n
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (n,) or not np.all(np.isfinite(q)):
            raise ValueError(f"JointMoveSource.HoldAt: q must be {n} finite numbers, "
                             f"got {q}")
        move = self._State(context).copy()
        move[2 * n:3 * n] = q
        move[3 * n:4 * n] = 0.0
        move[4 * n + _SET] = _HELD_AT
        context.SetDiscreteState(self._move, move)

    def SetMove(self, context, q_start, q_goal, t0: float, duration: float) -> None:
        """Plans the move; the reference follows it from the next tick (now: q_start
        at rest)."""
        if not duration > 0:
            raise ValueError(f"JointMoveSource: duration must be > 0, got {duration}")
        q_start = np.asarray(q_start, float)
        context.SetDiscreteState(self._move, np.concatenate(
            [q_start, np.asarray(q_goal, float), q_start, np.zeros(self._n),
             [t0, duration, _MOVE_SET, 0.0, 0.0]]))

    def PlanMove(self, context, q_start, q_goal, t0: float) -> float:
        """Sets the shortest move from ``q_start`` to ``q_goal`` at ``t0`` within the
        source's joint limits, fraction and TCP speed limit (:func:`MoveDuration`);
        returns its duration, s."""
        duration = self._Duration(q_start, q_goal)
        self.SetMove(context, q_start, q_goal, t0, duration)
        return duration

    def PeakJointSpeed(self, context) -> np.ndarray:
        """Each joint's peak speed in the move as now planned, rad/s (15/8·|Δq|/T)."""
        n = self._n
        move = self._State(context)
        return _PEAK_SPEED * np.abs(move[n:2 * n] - move[:n]) / move[4 * n + _DURATION]

    def PeakTcpSpeed(self, context) -> tuple[float, float] | None:
        """The move as now planned: (its largest TCP speed sampled by FK, the bound on
        it), m/s (:meth:`MoveTcpSpeed.PeakFactors`); None without ``tcp_speed``."""
        if self._tcp_speed is None:
            return None
        n = self._n
        move = self._State(context)
        sampled, bound = self._tcp_speed.PeakFactors(move[:n], move[n:2 * n])
        duration = move[4 * n + _DURATION]
        return sampled / duration, bound / duration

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
        if x == 1.0:
            # At the goal exactly (q0 + 1·(q1 − q0) may differ from q1 in the last bit).
            return q1.copy(), np.zeros(n)
        s = x ** 3 * (10 - 15 * x + 6 * x * x)
        ds = 30 * x * x * (1 - x) ** 2 / T
        return q0 + s * (q1 - q0), ds * (q1 - q0)

    def _Duration(self, q_start, q_goal) -> float:
        return MoveDuration(q_start, q_goal, self._velocity_limit, self._acceleration_limit,
                            fraction=self._fraction, tcp_speed=self._tcp_speed,
                            tcp_speed_limit=self._tcp_speed_limit)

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
        if fields[_SET] == _HELD_AT:
            q_next, v_next = q, np.zeros(n)
        elif fields[_SET] == _ECHO:
            q_next = (self._measured.Eval(context) if self._measured.HasValue(context)
                      else q)
            v_next = np.zeros(n)
        elif held or (fields[_HELD] > 0.5 and np.any(v)):
            if fields[_HELD] < 0.5:
                fields[_HELD] = 1.0
                fields[_HOLDS] += 1.0
            if held and self._station_position.HasValue(context):
                # The same law from where the station holds its command now.
                q, v = (self._station_position.Eval(context),
                        self._station_velocity.Eval(context))
            q_next, v_next = BrakeStep(q, v, self._brake_acceleration, step)
        else:
            if fields[_HELD] > 0.5:
                # The hold is over and the reference at rest: the rest of the move
                # from here.
                move[:n] = q
                fields[_T0] = now
                fields[_DURATION] = self._Duration(q, move[n:2 * n])
                fields[_HELD] = 0.0
                move[4 * n:] = fields
            q_next = self._QuinticAt(move, now)[0]
            # The step just taken over its interval (the class docstring says why).
            v_next = (q_next - q) / step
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
        - path_selected

    The mode is discrete state (0: joint move, 1: path following), switched by
    :meth:`SetMode` between simulator advances. ``path_selected`` (1) is 1.0 in path
    following, else 0.0: the path chain's ``active``, so that it idles (computes
    nothing) while the move's references are the ones sent.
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
        self._path_selected = self.DeclareVectorOutputPort(
            "path_selected", 1, lambda c, o: o.SetAtIndex(0, float(self._PathSelected(c))),
            prerequisites_of_calc={self.discrete_state_ticket(self._mode)})

    def get_path_selected_output_port(self):
        return self._path_selected

    def SetMode(self, context, mode: int) -> None:
        if mode not in (self.MOVE, self.PATH):
            raise ValueError(f"CommandSelector: mode must be 0 (move) or 1 (path), got {mode}")
        context.SetDiscreteState(self._mode, np.array([float(mode)]))

    def _PathSelected(self, context) -> bool:
        return context.get_discrete_state(self._mode).value()[0] > 0.5

    def _Pick(self, context, kind):
        source = "path" if self._PathSelected(context) else "move"
        return self._inputs[f"{source}_{kind}"].Eval(context)
