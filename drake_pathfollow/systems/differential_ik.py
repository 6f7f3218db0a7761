"""Differential inverse kinematics: the desired TCP twist to joint commands (DESIGN.md §5).

Every EGM cycle the :class:`DifferentialIK` system turns the twist the path controller
wants, V_WE_desired, into a joint velocity command q̇ and its integral, the joint position
command q, with the QP of Drake's ``DoDifferentialInverseKinematics``::

    max α  (and, in the null space of J, stay near the nominal posture)
    s.t.  J(q) q̇ = α V_desired          the direction of the twist is kept,
          0 ≤ α ≤ 1                     the speed may only shrink,
          joint position, velocity and acceleration limits over one period.

α is the speed scaling the limits forced; it leaves on its own port so that a speed
that drops is seen and counted, never silent.
"""

import enum
import math
import time
from dataclasses import dataclass

import numpy as np

from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsParameters,
    DifferentialInverseKinematicsStatus,
    DoDifferentialInverseKinematics,
)
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.solvers import ClarabelSolver, MathematicalProgram
from pydrake.systems.framework import LeafSystem

from drake_pathfollow.control.braking import BrakeStep


class DifferentialIKStatus(enum.IntEnum):
    """Codes on the ``status`` output port.

    0..2 are Drake's ``DifferentialInverseKinematicsStatus`` values, so a code read off a
    log means the same as in Drake's documentation.
    """

    # The QP was solved and α ≥ maximum_scaling_to_report_stuck.
    kSolutionFound = 0
    # The QP has no solution (e.g. the acceleration limits cannot bring the previous
    # command into the kept direction within one period) or the solver failed.
    kNoSolutionFound = 1
    # Solved, but α < maximum_scaling_to_report_stuck: a singularity or a limit leaves
    # (almost) no motion along the desired direction.
    kStuck = 2
    # V_WE_desired or position_measured held NaN or inf.
    kInvalidInput = 3
    # No velocity within the limits keeps the twist's direction (the direction turned
    # faster than the joints can accelerate); the command is the twist closest to it
    # within the limits (``fallback="closest"``).
    kClosestWithinLimits = 4
    # The station holds the arm (its watchdog): the commands follow the measurement.
    kHeldByStation = 5


@dataclass(frozen=True)
class DifferentialIKSolution:
    """One solve: joint velocity command, speed scaling α and status."""

    velocity: np.ndarray
    alpha: float
    status: DifferentialIKStatus


def BrakingVelocityBounds(distance_to_lower, distance_to_upper, acceleration, period):
    """Largest joint speeds from which the joint can still stop before its limits.

    The command changes by at most a·h per period h and moves the joint by h·q̇ each
    period. Braking from q̇ = x·a·h (q̇, q̇ − a·h, ..., then the remainder) covers
    a·h²·((j+1)·x − j(j+1)/2), j = floor(x), which is at most
    g(q̇) = a·h²·((x² + x)/2 + 1/8) = (q̇ + a·h/2)² / (2a). Requiring g(q̇) ≤ d gives

        q̇ ≤ sqrt(2·a·d) − a·h/2.

    The bound is invariant: g(q̇ − a·h) = g(q̇) − h·q̇ exactly, so after a step taken at
    the bound, braking by a·h meets the bound at the new distance again, and the QP stays
    feasible all the way to rest at the limit. It also implies q + h·q̇ ≤ q_max. (A plain
    position bound lets the joint arrive too fast to stop within one period, and the QP
    then has no solution.)

    Returns (lower, upper) velocity bounds, lower ≤ 0 ≤ upper.
    """
    half_ah = 0.5 * acceleration * period
    d_lower = np.maximum(np.asarray(distance_to_lower, dtype=float), 0.0)
    d_upper = np.maximum(np.asarray(distance_to_upper, dtype=float), 0.0)
    upper = np.maximum(np.sqrt(2.0 * acceleration * d_upper) - half_ah, 0.0)
    lower = -np.maximum(np.sqrt(2.0 * acceleration * d_lower) - half_ah, 0.0)
    return lower, upper


def _check_vector(name, value, size):
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.size != size:
        raise ValueError(f"{name} must have {size} entries, got {v.size}")
    for i, x in enumerate(v):
        if not math.isfinite(x):
            raise ValueError(f"{name}[{i}] is not finite ({x})")
    return v


class DifferentialIK(LeafSystem):
    """Joint velocity and position commands that realise a desired TCP twist.

    .. pydrake_system::

        name: DifferentialIK
        input_ports:
        - V_WE_desired
        - position_measured
        - hold (optional)
        output_ports:
        - velocity_command
        - position_command
        - alpha
        - status

    ``V_WE_desired`` (6): spatial velocity [ω; v] of the TCP frame E in W, expressed in
    W. ``position_measured`` (6): joint angles, rad.

    ``velocity_command`` (6, rad/s) and ``position_command`` (6, rad) are discrete state
    updated every ``period``: q_cmd ← q_cmd + period·q̇_cmd, so the position command is
    exactly the integral of the velocity command. At initialisation (Simulator
    Initialize) the position command is set to ``position_measured`` (or call
    :meth:`SetInitialPositions`). ``alpha`` (1) is the speed scaling applied (1: none;
    < 1: limits shrank the twist, 0: stopped). ``status`` (1) is a
    :class:`DifferentialIKStatus` code.

    The Jacobian is evaluated at the position command by default (``jacobian_at``): the
    velocity command is executed when the arm gets there, the controller's lag later
    than the measurement. Linearising at the measurement instead maps the twist with a
    Jacobian one lag out of date; with the wrist turning at ~1 rad/s and the TCP 0.115 m
    from it, that turned the TCP's velocity up to 45° off its travel axis in a bend
    (vertical_stretch scenario: 2.6 mm cross-track; 0.03 mm at the command). The
    position limits (and the braking bound, see :func:`BrakingVelocityBounds`) act on
    the position command too, because that is what the robot is sent. The acceleration limit acts on the change of the velocity command.

    When no velocity keeps the direction (the twist's direction turned faster than the
    joints can accelerate), the system by default (``fallback="closest"``) commands the
    velocity within every limit whose twist is closest to the desired one (status
    kClosestWithinLimits, α its projection on the desired twist): the outer loop sees
    the error and corrects it, where braking would throw the tool off the path. When that
    also fails, or with ``fallback="brake"``, or for any other failure, the system brakes: each joint's
    velocity command moves towards zero by the acceleration limit (a·h per period), the
    position command integrates it, and α is 0. From rest that is zero velocity and a
    held position. Braking never speeds a joint up, and the braking bound the previous
    command met keeps it able to stop before its position limit; stopping dead instead
    would step the velocity by more than a·h (a single failed tick on a tool turning at
    4 rad/s was such a step).

    Args:
        plant: the controller's own finalized MultibodyPlant (MakeRobotPlant), not the
            station's: its context is scratch space of this system.
        frame_E: the TCP frame of ``plant``.
        limits: RobotLimits (position_lower, position_upper, velocity, acceleration;
            velocity and acceleration are symmetric magnitudes).
        period: update period, s (the EGM cycle).
        offset: time of the first update, s, in [0, period); e.g. half a period so
            that the update reads measurements the station produced at the cycle start.
        nominal_positions: posture the null space is pulled towards (only acts when
            some twist components are left free), e.g. HomePositions(robot). None: no
            pull, the null-space motion is kept minimal (the plant's default positions
            may be singular, e.g. J5 = 0 on the IRB 120, and are not a safe target).
        end_effector_velocity_flag: which of the 6 components [ω; v] of the twist,
            *expressed in E*, are enforced. E.g. (True, True, False, True, True, True)
            leaves the rotation about the approach axis +Z_E free.
        joint_centering_gain: gain K (1/s) of q̇ = K (q_nominal − q) in the null space;
            ignored without nominal_positions.
        solver: "drake" (DoDifferentialInverseKinematics; α reconstructed from J q̇),
            "mathematical_program" (the same QP built here and solved by Clarabel, with
            α a decision variable) or "auto": "drake" when all six components are
            enforced, else "mathematical_program". Why (benchmarks/results/diff_ik.md):
            with six components J is square and Drake solves an LP with CLP, exact
            and the faster; with a free component Drake switches to OSQP at default
            tolerances, whose answers leave the twist direction by up to ~1e-5 of |V|
            (refused here, see _ReconstructAlpha), while tightened OSQP fails more
            often; Clarabel keeps the direction to ~1e-11 at p99 < 1 ms.
        maximum_scaling_to_report_stuck: α below which the status is kStuck.
        brake_before_position_limits: add the braking bound so that joints decelerate
            within the acceleration limit before reaching a position limit.
    """

    def __init__(self, plant, frame_E, limits, period=0.004, nominal_positions=None, *,
                 offset=0.0, end_effector_velocity_flag=(True,) * 6,
                 joint_centering_gain=1.0, solver="auto",
                 maximum_scaling_to_report_stuck=0.01,
                 brake_before_position_limits=True, jacobian_at="command",
                 fallback="closest", hold="follow_measurement",
                 max_step_periods: int = 1):
        super().__init__()
        if not plant.is_finalized():
            raise ValueError("plant must be finalized")
        n = plant.num_positions()
        if plant.num_velocities() != n:
            raise ValueError(
                f"plant must have as many velocities as positions, got "
                f"{plant.num_velocities()} and {n}")
        if not (period > 0 and math.isfinite(period)):
            raise ValueError(f"period must be > 0 s, got {period}")
        if not (0 <= offset < period):
            raise ValueError(f"offset must be in [0, period), got {offset}")
        if fallback not in ("closest", "brake"):
            raise ValueError(f"fallback '{fallback}' is not one of closest, brake")
        self._fallback = fallback
        if hold not in ("follow_measurement", "brake"):
            raise ValueError(f"hold '{hold}' is not one of follow_measurement, brake")
        self._hold_mode = hold
        if not (isinstance(max_step_periods, int) and max_step_periods >= 1):
            raise ValueError(f"max_step_periods must be an integer >= 1, got "
                             f"{max_step_periods}")
        self._max_step_periods = max_step_periods
        if jacobian_at not in ("command", "measured"):
            raise ValueError(
                f"jacobian_at '{jacobian_at}' is not one of command, measured")
        self._jacobian_at = jacobian_at
        if solver not in ("auto", "drake", "mathematical_program"):
            raise ValueError(
                f"solver '{solver}' is not one of auto, drake, mathematical_program")
        flags = np.asarray(end_effector_velocity_flag, dtype=bool).reshape(-1)
        if flags.size != 6:
            raise ValueError(
                f"end_effector_velocity_flag must have 6 entries, got {flags.size}")
        if not flags.any():
            raise ValueError("end_effector_velocity_flag enforces no twist component")
        if solver == "auto":
            solver = "drake" if flags.all() else "mathematical_program"
        if not (joint_centering_gain >= 0 and math.isfinite(joint_centering_gain)):
            raise ValueError(
                f"joint_centering_gain must be >= 0, got {joint_centering_gain}")
        if not (0 <= maximum_scaling_to_report_stuck < 1):
            raise ValueError(
                "maximum_scaling_to_report_stuck must be in [0, 1), got "
                f"{maximum_scaling_to_report_stuck}")

        self._lower = _check_vector("limits.position_lower", limits.position_lower, n)
        self._upper = _check_vector("limits.position_upper", limits.position_upper, n)
        self._velocity_limit = _check_vector("limits.velocity", limits.velocity, n)
        self._acceleration_limit = _check_vector(
            "limits.acceleration", limits.acceleration, n)
        for i in range(n):
            if not self._lower[i] < self._upper[i]:
                raise ValueError(
                    f"limits.position_lower[{i}] ({self._lower[i]}) must be below "
                    f"limits.position_upper[{i}] ({self._upper[i]})")
            if not self._velocity_limit[i] > 0:
                raise ValueError(f"limits.velocity[{i}] must be > 0")
            if not self._acceleration_limit[i] > 0:
                raise ValueError(f"limits.acceleration[{i}] must be > 0")
        if nominal_positions is None:
            joint_centering_gain = 0.0
            self._nominal = np.zeros(n)
        else:
            self._nominal = _check_vector("nominal_positions", nominal_positions, n)

        self._plant = plant
        self._frame_E = frame_E
        self._num_joints = n
        self._period = float(period)
        # The time step of the solve in progress (a multiple of period, see
        # max_step_periods).
        self._h = self._period
        self._flags = flags
        self._solver_name = solver
        self._stuck_threshold = float(maximum_scaling_to_report_stuck)
        self._brake = bool(brake_before_position_limits)
        # Scratch space only: every update overwrites the positions before any query.
        # (Hence one DifferentialIK per thread; the station's plant is never touched.)
        self._plant_context = plant.CreateDefaultContext()
        self._tick_compute_times: list[float] = []

        self._parameters = DifferentialInverseKinematicsParameters(n, n)
        self._parameters.set_time_step(self._period)
        self._parameters.set_nominal_joint_position(self._nominal)
        self._parameters.set_joint_centering_gain(joint_centering_gain * np.eye(n))
        self._parameters.set_joint_position_limits((self._lower, self._upper))
        self._parameters.set_joint_velocity_limits(
            (-self._velocity_limit, self._velocity_limit))
        self._parameters.set_joint_acceleration_limits(
            (-self._acceleration_limit, self._acceleration_limit))
        self._parameters.set_maximum_scaling_to_report_stuck(self._stuck_threshold)
        self._clarabel = ClarabelSolver()

        self._V_WE_desired_port = self.DeclareVectorInputPort("V_WE_desired", 6)
        self._position_measured_port = self.DeclareVectorInputPort(
            "position_measured", n)
        # Optional: > 0.5 while the station holds the arm (e.g. the EGM watchdog after a
        # silence). The commands then track the measurement at zero speed, so that when
        # the hold ends the reference is where the arm is: no jump, no re-anchoring.
        self._hold_port = self.DeclareVectorInputPort("hold", 1)

        # Overwritten at initialisation from position_measured or by SetInitialPositions.
        initial_q = np.clip(plant.GetDefaultPositions(), self._lower, self._upper)
        self._position_index = self.DeclareDiscreteState(initial_q)
        self._velocity_index = self.DeclareDiscreteState(n)
        self._alpha_index = self.DeclareDiscreteState(np.ones(1))
        self._status_index = self.DeclareDiscreteState(
            np.array([float(DifferentialIKStatus.kSolutionFound)]))
        # Context time of the last update (NaN before the first).
        self._last_update_index = self.DeclareDiscreteState(np.array([math.nan]))

        # Outputs depend on the state alone: no direct feedthrough, no algebraic loop
        # through a station whose measurement depends on the command.
        self._velocity_command_port = self.DeclareVectorOutputPort(
            "velocity_command", n, self._CalcVelocityCommand,
            {self.discrete_state_ticket(self._velocity_index)})
        self._position_command_port = self.DeclareVectorOutputPort(
            "position_command", n, self._CalcPositionCommand,
            {self.discrete_state_ticket(self._position_index)})
        self._alpha_port = self.DeclareVectorOutputPort(
            "alpha", 1, self._CalcAlpha, {self.discrete_state_ticket(self._alpha_index)})
        self._status_port = self.DeclareVectorOutputPort(
            "status", 1, self._CalcStatus,
            {self.discrete_state_ticket(self._status_index)})

        self.DeclareInitializationDiscreteUpdateEvent(self._Initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(
            self._period, float(offset), self._UpdateCommands)

    # Ports.
    def get_V_WE_desired_input_port(self):
        return self._V_WE_desired_port

    def get_position_measured_input_port(self):
        return self._position_measured_port

    def get_velocity_command_output_port(self):
        return self._velocity_command_port

    def get_position_command_output_port(self):
        return self._position_command_port

    def get_alpha_output_port(self):
        return self._alpha_port

    def get_status_output_port(self):
        return self._status_port

    def period(self):
        return self._period

    def solver(self):
        """The backend in use: "drake" or "mathematical_program"."""
        return self._solver_name

    def SetInitialPositions(self, context, q, velocity_command=None):
        """Starts the position command at ``q`` (rad), α = 1.

        ``velocity_command`` (rad/s, default zero: at rest) is the command of the
        previous cycle, from which the acceleration limit counts.
        Raises ValueError if ``q`` is not finite or outside the position limits (the QP
        could then never move the joint back), or ``velocity_command`` exceeds the
        velocity limits."""
        q = _check_vector("q", q, self._num_joints)
        self._CheckWithinLimits(q)
        if velocity_command is None:
            velocity_command = np.zeros(self._num_joints)
        velocity_command = _check_vector(
            "velocity_command", velocity_command, self._num_joints)
        for i in range(self._num_joints):
            if abs(velocity_command[i]) > self._velocity_limit[i]:
                raise ValueError(
                    f"velocity_command[{i}] ({velocity_command[i]:.6g} rad/s) exceeds "
                    f"the velocity limit {self._velocity_limit[i]:.6g}")
        context.SetDiscreteState(self._position_index, q)
        context.SetDiscreteState(self._velocity_index, velocity_command)
        context.SetDiscreteState(self._alpha_index, np.ones(1))
        context.SetDiscreteState(
            self._status_index, np.array([float(DifferentialIKStatus.kSolutionFound)]))

    def _CheckWithinLimits(self, q):
        for i in range(self._num_joints):
            if not self._lower[i] <= q[i] <= self._upper[i]:
                raise ValueError(
                    f"joint {i} position {q[i]:.6g} rad is outside its limits "
                    f"[{self._lower[i]:.6g}, {self._upper[i]:.6g}]")

    def _Initialize(self, context, discrete_state):
        # Unconnected (unit tests without a station): keep the state as it is.
        if not self._position_measured_port.HasValue(context):
            return
        q = _check_vector("position_measured", self._position_measured_port.Eval(context),
                          self._num_joints)
        self._CheckWithinLimits(q)
        discrete_state.set_value(self._position_index, q)
        discrete_state.set_value(self._velocity_index, np.zeros(self._num_joints))
        discrete_state.set_value(self._alpha_index, np.ones(1))
        discrete_state.set_value(
            self._status_index, np.array([float(DifferentialIKStatus.kSolutionFound)]))

    def tick_compute_times(self) -> list[float]:
        """Wall time of each update so far, s. Evaluating ``V_WE_desired`` inside the
        update runs the whole control chain upstream (projection, path controller), so
        this is the compute time of one control tick."""
        return list(self._tick_compute_times)

    def get_hold_input_port(self):
        return self._hold_port

    def _StepTime(self, context) -> float:
        """period, or the whole periods since the last update up to max_step_periods: a
        loop driven by the robot's messages skips the cycles it was too late for, and
        the commands must still advance at the rate they say (q̇·elapsed)."""
        last = context.get_discrete_state(self._last_update_index).GetAtIndex(0)
        if not math.isfinite(last):
            return self._period
        periods = int(round((context.get_time() - last) / self._period))
        return self._period * min(max(periods, 1), self._max_step_periods)

    def _UpdateCommands(self, context, discrete_state):
        h = self._StepTime(context)
        discrete_state.set_value(self._last_update_index, np.array([context.get_time()]))
        if self._hold_port.HasValue(context) and self._hold_port.Eval(context)[0] > 0.5:
            if self._hold_mode == "brake":
                # Decelerate from the last command at the acceleration limit, as the
                # station's supervisor does with what it sent: the command stays where
                # the robot was told to go, and resuming continues from there.
                position, velocity = BrakeStep(
                    context.get_discrete_state(self._position_index).get_value(),
                    context.get_discrete_state(self._velocity_index).get_value(),
                    self._acceleration_limit, h, self._lower, self._upper)
            else:
                # The arm stopped where it is (a stall): follow it at rest.
                position = np.clip(self._position_measured_port.Eval(context),
                                   self._lower, self._upper)
                velocity = np.zeros(self._num_joints)
            discrete_state.set_value(self._position_index, position)
            discrete_state.set_value(self._velocity_index, velocity)
            discrete_state.set_value(self._alpha_index, np.zeros(1))
            discrete_state.set_value(self._status_index, np.array(
                [float(DifferentialIKStatus.kHeldByStation)]))
            return
        start = time.perf_counter()
        q_command = context.get_discrete_state(self._position_index).get_value()
        v_previous = context.get_discrete_state(self._velocity_index).get_value()
        V_WE_desired = self._V_WE_desired_port.Eval(context)
        q_measured = self._position_measured_port.Eval(context)
        q_jacobian = q_command if self._jacobian_at == "command" else q_measured
        solution = self.Solve(q_jacobian, q_command, v_previous, V_WE_desired, step=h)
        self._tick_compute_times.append(time.perf_counter() - start)
        q_next = q_command + h * solution.velocity
        # The constraints already keep q_next inside; the clip only removes the solver's
        # round-off (~1e-15 rad) so that a limit is never crossed even by that.
        q_next = np.clip(q_next, self._lower, self._upper)
        discrete_state.set_value(self._position_index, q_next)
        discrete_state.set_value(self._velocity_index, solution.velocity)
        discrete_state.set_value(self._alpha_index, np.array([solution.alpha]))
        discrete_state.set_value(self._status_index, np.array([float(solution.status)]))

    def Solve(self, q_measured, q_command, v_previous, V_WE_desired, step=None):
        """One differential IK solve, outside the systems framework (tests, benchmarks).

        q_measured sets the Jacobian (the system passes the position command there
        unless ``jacobian_at="measured"``); q_command and v_previous set the position,
        braking and acceleration limits; ``step`` is the time step (default: period).
        Returns a :class:`DifferentialIKSolution`; never NaN: on failure the velocity
        brakes towards zero and α is 0."""
        h = self._period if step is None else float(step)
        if h != self._h:
            self._h = h
            self._parameters.set_time_step(h)
        n = self._num_joints
        v_previous = np.asarray(v_previous, dtype=float)
        step = self._acceleration_limit * h
        stop = (v_previous - np.clip(v_previous, -step, step)
                if np.all(np.isfinite(v_previous)) else np.zeros(n))
        V_WE_desired = np.asarray(V_WE_desired, dtype=float)
        q_measured = np.asarray(q_measured, dtype=float)
        if not (np.all(np.isfinite(V_WE_desired)) and np.all(np.isfinite(q_measured))):
            return DifferentialIKSolution(stop, 0.0, DifferentialIKStatus.kInvalidInput)

        self._plant.SetPositions(self._plant_context, q_measured)
        world = self._plant.world_frame()
        R_EW = self._plant.CalcRelativeTransform(
            self._plant_context, world, self._frame_E).rotation().inverse().matrix()
        J_WE_W = self._plant.CalcJacobianSpatialVelocity(
            self._plant_context, JacobianWrtVariable.kV, self._frame_E, np.zeros(3),
            world, world)
        # Flags select components expressed in E (as Drake's own wrapper does), so that
        # "free rotation about the approach axis" is one flag whatever the tool pose.
        J_WE_E = np.vstack((R_EW @ J_WE_W[:3], R_EW @ J_WE_W[3:]))
        V_WE_E = np.concatenate((R_EW @ V_WE_desired[:3], R_EW @ V_WE_desired[3:]))
        J = J_WE_E[self._flags]
        V = V_WE_E[self._flags]

        v_lower = -self._velocity_limit
        v_upper = self._velocity_limit.copy()
        if self._brake:
            brake_lower, brake_upper = BrakingVelocityBounds(
                q_command - self._lower, self._upper - q_command,
                self._acceleration_limit, h)
            v_lower = np.maximum(v_lower, brake_lower)
            v_upper = np.minimum(v_upper, brake_upper)

        if self._solver_name == "drake":
            velocity, alpha, status = self._SolveWithDrake(
                q_command, v_previous, V, J, v_lower, v_upper)
        else:
            velocity, alpha, status = self._SolveWithMathematicalProgram(
                q_command, v_previous, V, J, v_lower, v_upper)

        if status == DifferentialIKStatus.kSolutionFound and not np.all(
                np.isfinite(velocity)):
            status = DifferentialIKStatus.kNoSolutionFound
        if status == DifferentialIKStatus.kSolutionFound and alpha < self._stuck_threshold:
            status = DifferentialIKStatus.kStuck
        if status == DifferentialIKStatus.kNoSolutionFound and self._fallback == "closest":
            velocity = self._SolveClosest(q_command, v_previous, V, J, v_lower, v_upper)
            if velocity is not None:
                return DifferentialIKSolution(
                    velocity, self._ReconstructAlphaClipped(V, J @ velocity),
                    DifferentialIKStatus.kClosestWithinLimits)
        if status != DifferentialIKStatus.kSolutionFound:
            return DifferentialIKSolution(stop, 0.0, status)
        return DifferentialIKSolution(np.asarray(velocity, dtype=float), alpha, status)

    def _SolveWithDrake(self, q_command, v_previous, V, J, v_lower, v_upper):
        self._parameters.set_joint_velocity_limits((v_lower, v_upper))
        result = DoDifferentialInverseKinematics(
            q_command, v_previous, V, J, self._parameters)
        if result.status == DifferentialInverseKinematicsStatus.kNoSolutionFound:
            return None, 0.0, DifferentialIKStatus.kNoSolutionFound
        velocity = np.asarray(result.joint_velocities, dtype=float)
        alpha = self._ReconstructAlpha(V, J @ velocity)
        if alpha is None:
            return None, 0.0, DifferentialIKStatus.kNoSolutionFound
        return velocity, alpha, DifferentialIKStatus.kSolutionFound

    @staticmethod
    def _ReconstructAlpha(V, JV):
        """α from J q̇ = α V, or None if J q̇ is not along V.

        Drake returns q̇ only. The least-squares α = V·(J q̇) / |V|² is exact when the
        equality constraint holds; the residual check catches a solver that returned a
        q̇ leaving the direction (OSQP's tolerances on the rank-deficient branch)."""
        V_norm_squared = float(V @ V)
        if V_norm_squared == 0.0:
            # Nothing asked: no scaling applied.
            return 1.0
        alpha = float(V @ JV) / V_norm_squared
        # 1e-6 of |V| is 1e-8 m/s at path speeds: far above CLP's round-off (the
        # full-rank branch, ~1e-15), below what would bend the path. OSQP (Drake's
        # branch when J has a null space) misses it on ~2 % of solves: those stop.
        if np.linalg.norm(JV - alpha * V) > 1e-6 * math.sqrt(V_norm_squared):
            return None
        return min(max(alpha, 0.0), 1.0)

    def _SolveWithMathematicalProgram(self, q_command, v_previous, V, J, v_lower,
                                      v_upper):
        n = self._num_joints
        prog = MathematicalProgram()
        v = prog.NewContinuousVariables(n, "v")
        alpha = prog.NewContinuousVariables(1, "alpha")
        # Same weights as Drake's formulation, so that both backends solve one problem.
        prog.AddLinearCost(np.array([-100.0]), 0.0, alpha)
        rank = np.linalg.matrix_rank(J)
        if rank < n:
            # Null-space basis from the SVD: rows of P span ker(J).
            _, _, Vt = np.linalg.svd(J)
            P = Vt[rank:]
            K = self._parameters.get_joint_centering_gain()
            prog.Add2NormSquaredCost(P, P @ K @ (self._nominal - q_command), v)
        prog.AddLinearEqualityConstraint(
            np.hstack((J, -V.reshape(-1, 1))), np.zeros(J.shape[0]),
            np.concatenate((v, alpha)))
        prog.AddBoundingBoxConstraint(0.0, 1.0, alpha)
        bounds = self._StepBounds(q_command, v_previous, v_lower, v_upper)
        if bounds is None:
            return None, 0.0, DifferentialIKStatus.kNoSolutionFound
        lower, upper = bounds
        prog.AddBoundingBoxConstraint(lower, upper, v)
        result = self._clarabel.Solve(prog)
        if not result.is_success():
            return None, 0.0, DifferentialIKStatus.kNoSolutionFound
        alpha_value = min(max(float(result.GetSolution(alpha)[0]), 0.0), 1.0)
        return result.GetSolution(v), alpha_value, DifferentialIKStatus.kSolutionFound

    def _SolveClosest(self, q_command, v_previous, V, J, v_lower, v_upper):
        """The velocity within every limit whose twist is closest to V, or None.

        min |W (J q̇ − V)|² + ε |q̇ − q̇_prev|², W weighting the translation rows by
        1 / (0.1 m) so that 1 mm/s counts as much as 0.01 rad/s; ε = 1e-6 only makes the
        answer unique where J is rank deficient."""
        n = self._num_joints
        bounds = self._StepBounds(q_command, v_previous, v_lower, v_upper)
        if bounds is None:
            return None
        lower, upper = bounds
        weights = np.ones(len(V))
        components = np.flatnonzero(self._flags)
        weights[components >= 3] = 10.0
        prog = MathematicalProgram()
        v = prog.NewContinuousVariables(n, "v")
        prog.Add2NormSquaredCost(weights[:, None] * J, weights * V, v)
        prog.Add2NormSquaredCost(1e-3 * np.eye(n), 1e-3 * v_previous, v)
        prog.AddBoundingBoxConstraint(lower, upper, v)
        result = self._clarabel.Solve(prog)
        if not result.is_success():
            return None
        return np.clip(result.GetSolution(v), lower, upper)

    def _StepBounds(self, q_command, v_previous, v_lower, v_upper):
        """Joint velocity bounds for one period: position limits, velocity (and braking)
        bounds, acceleration from the previous command; None when they are empty."""
        h = self._h
        lower = np.maximum.reduce([
            (self._lower - q_command) / h, v_lower,
            v_previous - self._acceleration_limit * h])
        upper = np.minimum.reduce([
            (self._upper - q_command) / h, v_upper,
            v_previous + self._acceleration_limit * h])
        return None if np.any(lower > upper) else (lower, upper)

    @staticmethod
    def _ReconstructAlphaClipped(V, JV):
        norm2 = float(V @ V)
        return 1.0 if norm2 == 0 else min(max(float(V @ JV) / norm2, 0.0), 1.0)

    # Outputs.
    def _CalcVelocityCommand(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._velocity_index).get_value())

    def _CalcPositionCommand(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._position_index).get_value())

    def _CalcAlpha(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._alpha_index).get_value())

    def _CalcStatus(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._status_index).get_value())
