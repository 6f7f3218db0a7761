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

This module is the Drake system: ports, state, events, the Jacobian and the hold. The
maths it calls lives in ``drake_pathfollow.control``: the checked configuration
(:mod:`~drake_pathfollow.control.differential_ik_parameters`), the velocity bounds
(:mod:`~drake_pathfollow.control.differential_ik_bounds`) and the solver back-ends
(:mod:`~drake_pathfollow.control.differential_ik_solvers`). The names that used to be
defined here are still importable from here.

The common tick takes the closed-form route of :class:`DifferentialIK` (its docstring
says why it gives the general route's answer), with the velocity box in plain floats,
and the outputs are state output ports: a third of the general route's cost (#13).
"""

import math
import time

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import LeafSystem

from drake_pathfollow.control.braking import BrakeStep
from drake_pathfollow.control.differential_ik_bounds import (
    BrakingVelocity,
    BrakingVelocityBounds,
    JointVelocityBounds,
    StepLimitsInFloats,
)
from drake_pathfollow.control.differential_ik_parameters import DifferentialIKParameters
from drake_pathfollow.control.differential_ik_solution import (
    DifferentialIKSolution,
    DifferentialIKStatus,
)
from drake_pathfollow.control.differential_ik_solvers import (
    DrakeDifferentialIKSolver,
    MakeDifferentialIKSolver,
    WellConditionedStep,
)
from drake_pathfollow.control.joint_vectors import CheckJointVector, ElapsedPeriods
from drake_pathfollow.systems.activity import IsActive

# The TCP's origin in E, where the Jacobian is taken, and the Jacobian's variables.
_ORIGIN = np.zeros(3)
_ORIGIN.flags.writeable = False
_WRT_V = JacobianWrtVariable.kV

# Re-exported: callers import the status codes and the braking bound from here.
__all__ = ["BrakingVelocityBounds", "DifferentialIK", "DifferentialIKParameters",
           "DifferentialIKSolution", "DifferentialIKStatus"]


# Tool turn rate above which a step is integrated with the midpoint Jacobian, rad/s
# (below it Euler's drift, ½ ω² r T per second, is under a micrometre per second).
_MIDPOINT_TURN_RATE = 0.05
_TURN_RATE_SQUARED = _MIDPOINT_TURN_RATE ** 2
# The status port's value for kSolutionFound.
_SOLUTION_FOUND = float(DifferentialIKStatus.kSolutionFound)

class DifferentialIK(LeafSystem):
    """Joint velocity and position commands that realise a desired TCP twist.

    .. pydrake_system::

        name: DifferentialIK
        input_ports:
        - V_WE_desired
        - position_measured
        - hold (optional)
        - active (optional)
        - station_position_command (optional)
        - station_velocity_command (optional)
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

    ``active`` (optional; unconnected: always active) idles it while ≤ 0.5 (the chain
    idles while a real arm is first brought to the start pose; SetInitialPositions
    starts it afresh at the path): ``V_WE_desired`` is not evaluated, nothing is solved
    and the commands stay as they are; only the time of the update is kept.

    ``hold`` (optional; > 0.5 while the station holds the arm) replaces the solve by
    the ``hold`` parameter's commands (:meth:`_HeldCommands`): "brake" (decelerate by
    the station's law), "follow_command" (the same law from
    ``station_position_command`` and ``station_velocity_command``, the station's own
    command, which must then be connected) or "follow_measurement" (at rest where the
    arm stands).

    The Jacobian is evaluated at the position command by default (``jacobian_at``): the
    velocity command is executed when the arm gets there, the controller's lag later
    than the measurement. Linearising at the measurement instead maps the twist with a
    Jacobian one lag out of date; with the wrist turning at ~1 rad/s and the TCP 0.115 m
    from it, that turned the TCP's velocity up to 45° off its travel axis in a bend
    (vertical_stretch scenario: 2.6 mm cross-track; 0.03 mm at the command). With
    ``jacobian_at="midpoint"`` (what the diagram builds) the step is solved again with
    the Jacobian at the middle of the step, q_command + ½ h q̇, where the tool turns:
    integrated with the Jacobian at its start (Euler) a tool turning at ω about a wrist
    r away drifts off its twist by ½ ω² r h per second (0.3 mm/s sideways in the
    vertical stretch's bends at 8 mm/s, held 0.1 mm off the path by the converging
    path; 1 µm with the midpoint). The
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

    The common tick takes a short cut with the same answer (to round-off, ~1e-15 rad/s):
    with all six components enforced and Drake's back-end, a J that is certainly well
    conditioned (:class:`WellConditionedStep`, no SVD) gets the closed-form optimum
    directly, on J and V in W, without rotating them into E. That is the same problem:
    with R̂ = diag(R_EW, R_EW), orthogonal, J_E = R̂ J_W and V_E = R̂ V_W, so
    J_E q̇ = α V_E ⇔ J_W q̇ = α V_W (the same LP), σ(J_E) = σ(J_W) (the same
    conditioning), and J_E⁻¹V_E = J_W⁻¹V_W (the same vertex). Any other case (a
    conditioning the cheap test cannot decide, no α, α below the stuck threshold, input
    that is not finite) takes the general route, in E, with the SVD, exactly as it is
    described above.

    Every argument after ``frame_E`` goes into a :class:`DifferentialIKParameters`, which
    checks it (ValueError naming it); the solver is built from those parameters
    (``MakeDifferentialIKSolver``).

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
            (refused here, see ReconstructAlpha), while tightened OSQP fails more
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
        # Checks every other argument (ValueError naming it).
        self._parameters = parameters = DifferentialIKParameters(
            num_joints=n, limits=limits, period=period,
            nominal_positions=nominal_positions, offset=offset,
            end_effector_velocity_flag=end_effector_velocity_flag,
            joint_centering_gain=joint_centering_gain, solver=solver,
            maximum_scaling_to_report_stuck=maximum_scaling_to_report_stuck,
            brake_before_position_limits=brake_before_position_limits,
            jacobian_at=jacobian_at, fallback=fallback, hold=hold,
            max_step_periods=max_step_periods)
        self._solver = MakeDifferentialIKSolver(parameters)

        self._plant = plant
        self._frame_E = frame_E
        # Short names for what the update reads most.
        self._num_joints = n
        self._period = parameters.period
        self._lower = parameters.position_lower
        self._upper = parameters.position_upper
        self._velocity_limit = parameters.velocity_limit
        self._acceleration_limit = parameters.acceleration_limit
        # Scratch space only: every update overwrites the positions before any query.
        # (Hence one DifferentialIK per thread; the station's plant is never touched.)
        self._plant_context = plant.CreateDefaultContext()
        self._world = plant.world_frame()
        self._all_flags = bool(parameters.flags.all())
        # The closed-form route of the common tick (see the class docstring), in W.
        backend = self._solver.backend
        self._closed_form_route = (
            self._all_flags and isinstance(backend, DrakeDifferentialIKSolver)
            and backend.closed_form)
        self._well_conditioned_step = WellConditionedStep(n)
        self._step_limits = StepLimitsInFloats(parameters)
        self._stuck_threshold = parameters.maximum_scaling_to_report_stuck
        self._midpoint = parameters.jacobian_at == "midpoint"
        self._jacobian_at_measured = parameters.jacobian_at == "measured"
        self._one_period_steps = parameters.max_step_periods == 1
        self._tick_compute_times: list[float] = []
        # (context time, wall seconds) of the chain's evaluation in this tick's publish,
        # added to the update's own time (see tick_compute_times).
        self._chain_seconds = (math.nan, 0.0)

        self._V_WE_desired_port = self.DeclareVectorInputPort("V_WE_desired", 6)
        self._position_measured_port = self.DeclareVectorInputPort(
            "position_measured", n)
        # Optional: > 0.5 while the station holds the arm (e.g. the EGM watchdog after a
        # silence). The commands then do what ``hold`` says (_HeldCommands), so that
        # when the hold ends they continue from where the station's command stands.
        self._hold_port = self.DeclareVectorInputPort("hold", 1)
        self._active_port = self.DeclareVectorInputPort("active", 1)
        # Optional, read while held with hold "follow_command": the station's own
        # command (the EGM supervisor's, what the robot is sent).
        self._station_position_port = self.DeclareVectorInputPort(
            "station_position_command", n)
        self._station_velocity_port = self.DeclareVectorInputPort(
            "station_velocity_command", n)

        # Overwritten at initialisation from position_measured or by SetInitialPositions.
        initial_q = np.clip(plant.GetDefaultPositions(), self._lower, self._upper)
        self._position_index = self.DeclareDiscreteState(initial_q)
        self._velocity_index = self.DeclareDiscreteState(n)
        self._alpha_index = self.DeclareDiscreteState(np.ones(1))
        self._status_index = self.DeclareDiscreteState(
            np.array([float(DifferentialIKStatus.kSolutionFound)]))
        # Context time of the last update (NaN before the first); kept only with
        # max_step_periods > 1, the one case that reads it (_StepTime).
        self._last_update_index = self.DeclareDiscreteState(np.array([math.nan]))

        # Outputs are state groups: no direct feedthrough, no algebraic loop through a
        # station whose measurement depends on the command, and no Python callback.
        self._velocity_command_port = self.DeclareStateOutputPort(
            "velocity_command", self._velocity_index)
        self._position_command_port = self.DeclareStateOutputPort(
            "position_command", self._position_index)
        self._alpha_port = self.DeclareStateOutputPort("alpha", self._alpha_index)
        self._status_port = self.DeclareStateOutputPort("status", self._status_index)

        self.DeclareInitializationDiscreteUpdateEvent(self._Initialize)
        # At the update's own time: Drake handles a time's publish events before its
        # discrete updates, and a diagram's publish events in the order its systems
        # were added, so this runs before the recorder's publish (added after the
        # chain) evaluates the chain, and times it (tick_compute_times).
        self.DeclarePeriodicPublishEvent(self._period, parameters.offset, self._StartTick)
        self.DeclarePeriodicDiscreteUpdateEvent(
            self._period, parameters.offset, self._UpdateCommands)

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
        return self._solver.name

    def get_parameters(self):
        """The checked DifferentialIKParameters this system was made with."""
        return self._parameters

    def SetInitialPositions(self, context, q, velocity_command=None):
        """Starts the position command at ``q`` (rad), α = 1.

        ``velocity_command`` (rad/s, default zero: at rest) is the command of the
        previous cycle, from which the acceleration limit counts.
        Raises ValueError if ``q`` is not finite or outside the position limits (the QP
        could then never move the joint back), or ``velocity_command`` exceeds the
        velocity limits."""
        q = CheckJointVector("q", q, self._num_joints)
        self._CheckWithinLimits(q)
        if velocity_command is None:
            velocity_command = np.zeros(self._num_joints)
        velocity_command = CheckJointVector(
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
        q = CheckJointVector("position_measured", self._position_measured_port.Eval(context),
                        self._num_joints)
        self._CheckWithinLimits(q)
        discrete_state.set_value(self._position_index, q)
        discrete_state.set_value(self._velocity_index, np.zeros(self._num_joints))
        discrete_state.set_value(self._alpha_index, np.ones(1))
        discrete_state.set_value(
            self._status_index, np.array([float(DifferentialIKStatus.kSolutionFound)]))

    def tick_compute_times(self) -> list[float]:
        """Compute time of each control tick so far (not the ticks the station held), s:
        the whole chain on one measurement, projection + path controller + this
        system's update. What ``tick_compute_p50_s`` / ``_p99_s`` report.

        Where the chain is computed: Drake handles the publish events of a time before
        its discrete updates, so at the tick the recorder's publish, which reads the
        controller's outputs, computes the projection and the command before this
        system's update, and a timer in the update alone saw only the solve. Hence
        this system's publish event at the tick, which evaluates ``V_WE_desired`` (the
        projection and the command, cached for everyone after it) and times that; a
        diagram dispatches a time's publish events in the order its systems were added,
        and BuildPathFollowingDiagram adds the chain before the recorder. A tick's time
        is that plus this system's update (the solve, the commands). Not counted: the
        station's plant step at the same time, the recorder's row, and Drake's
        dispatch between the publish and the update, which are not the chain's. An
        update forced without the publish (a unit test) evaluates the chain itself,
        inside its own timed span."""
        return list(self._tick_compute_times)

    def _Held(self, context) -> bool:
        port = self._hold_port
        return port.HasValue(context) and port.Eval(context)[0] > 0.5

    def _StartTick(self, context):
        # HasValue evaluates the port, and so the chain, into its cache (for the update
        # and the recorder after it): inside the timed span. Held or not: the recorder
        # reads the chain every tick anyway, and the update drops a held tick's time.
        start = time.perf_counter()
        if not IsActive(self._active_port, context):
            return
        if self._V_WE_desired_port.HasValue(context):
            self._chain_seconds = (context.get_time(), time.perf_counter() - start)

    def get_hold_input_port(self):
        return self._hold_port

    def get_station_position_command_input_port(self):
        return self._station_position_port

    def get_station_velocity_command_input_port(self):
        return self._station_velocity_port

    def _HeldCommands(self, context, state, h):
        """(position, velocity) commands while the station holds the arm, by ``hold``:

        - "brake": decelerate from the last command at the acceleration limit, as the
          station's supervisor does with what it sent: the command stays where the robot
          was told to go, and resuming continues from there;
        - "follow_command": the same law from the station's own command (its inputs,
          as the station holds it now): the command the station makes next, also where
          the station re-anchored its command (the EGM supervisor brakes from where an
          arm that ran on through a silence stands);
        - "follow_measurement": the arm stopped where it is (a stall): follow it at
          rest."""
        mode = self._parameters.hold
        if mode == "follow_command":
            ports = (self._station_position_port, self._station_velocity_port)
            for port in ports:
                if not port.HasValue(context):
                    raise RuntimeError(
                        f"DifferentialIK: hold 'follow_command' needs its "
                        f"'{port.get_name()}' input connected")
            return BrakeStep(ports[0].Eval(context), ports[1].Eval(context),
                             self._acceleration_limit, h, self._lower, self._upper)
        if mode == "brake":
            return BrakeStep(state.get_value(self._position_index),
                             state.get_value(self._velocity_index),
                             self._acceleration_limit, h, self._lower, self._upper)
        return (np.clip(self._position_measured_port.Eval(context), self._lower,
                        self._upper), np.zeros(self._num_joints))

    def get_active_input_port(self):
        return self._active_port

    def _StepTime(self, last: float, now: float) -> float:
        """period, or the whole periods since the last update (at ``last``; now ``now``)
        up to max_step_periods: a loop driven by the robot's messages skips the cycles
        it was too late for, and the commands must still advance at the rate they say
        (q̇·elapsed)."""
        return self._period * ElapsedPeriods(last, now, self._period,
                                             self._parameters.max_step_periods)

    def _UpdateCommands(self, context, discrete_state):
        start = time.perf_counter()
        now = context.get_time()
        state = context.get_discrete_state()
        if self._one_period_steps:
            # ElapsedPeriods is 1 whatever the gap: one period, no time to keep.
            h = self._period
        else:
            h = self._StepTime(float(state.get_value(self._last_update_index)[0]), now)
            discrete_state.get_mutable_value(self._last_update_index)[0] = now
        if not IsActive(self._active_port, context):
            return
        if self._Held(context):
            position, velocity = self._HeldCommands(context, state, h)
            discrete_state.set_value(self._position_index, position)
            discrete_state.set_value(self._velocity_index, velocity)
            discrete_state.set_value(self._alpha_index, np.zeros(1))
            discrete_state.set_value(self._status_index, np.array(
                [float(DifferentialIKStatus.kHeldByStation)]))
            return
        q_command = state.get_value(self._position_index)
        v_previous = state.get_value(self._velocity_index)
        V_WE_desired = self._V_WE_desired_port.Eval(context)
        q_jacobian = (self._position_measured_port.Eval(context)
                      if self._jacobian_at_measured else q_command)
        step = None
        if self._closed_form_route:
            step = self._ClosedFormStep(q_jacobian, q_command, v_previous, V_WE_desired, h)
        if step is None:
            solution = self._GeneralStep(q_jacobian, q_command, v_previous, V_WE_desired, h)
            velocity, alpha, status = (solution.velocity, solution.alpha,
                                       float(solution.status))
        else:
            (velocity, alpha), status = step, _SOLUTION_FOUND
        q_next = q_command + h * velocity
        # The constraints already keep q_next inside; the clip only removes the solver's
        # round-off (~1e-15 rad) so that a limit is never crossed even by that.
        q_next = np.minimum(np.maximum(q_next, self._lower), self._upper)
        discrete_state.set_value(self._position_index, q_next)
        discrete_state.set_value(self._velocity_index, velocity)
        discrete_state.get_mutable_value(self._alpha_index)[0] = alpha
        discrete_state.get_mutable_value(self._status_index)[0] = status
        chain_time, chain_seconds = self._chain_seconds
        seconds = time.perf_counter() - start
        self._tick_compute_times.append(
            seconds + chain_seconds if chain_time == now else seconds)

    def _TurnsFast(self, V_WE_desired) -> bool:
        """Whether the step is solved again at its midpoint (jacobian_at="midpoint"):
        the tool turns faster than _MIDPOINT_TURN_RATE."""
        w_x, w_y, w_z = V_WE_desired[0], V_WE_desired[1], V_WE_desired[2]
        return self._midpoint and w_x * w_x + w_y * w_y + w_z * w_z > _TURN_RATE_SQUARED

    def _GeneralStep(self, q_jacobian, q_command, v_previous, V_WE_desired, h):
        """The step by the general route: the back-end with its fallbacks, in E."""
        # The bounds depend on the command alone: one set for both solves below.
        bounds = JointVelocityBounds(self._parameters, q_command, h)
        solution = self._Solve(q_jacobian, q_command, v_previous, V_WE_desired, h, bounds)
        if (solution.status == DifferentialIKStatus.kSolutionFound
                and self._TurnsFast(V_WE_desired)):
            # Integrated with the Jacobian at the start of the step (Euler), a tool
            # turning at ω about a wrist r away drifts off its twist by ½ ω² r T per
            # second: 0.3 mm/s sideways in the vertical stretch's bends at 8 mm/s, which
            # the converging path could only hold 0.1 mm off the path. The Jacobian at
            # the step's middle makes the step second-order.
            midpoint = self._Solve(q_command + 0.5 * h * solution.velocity, q_command,
                                   v_previous, V_WE_desired, h, bounds)
            if midpoint.status == DifferentialIKStatus.kSolutionFound:
                solution = midpoint
        return solution

    def _ClosedFormStep(self, q_jacobian, q_command, v_previous, V_WE_desired, h):
        """The step (q̇, α) by the closed form in W (the class docstring says why it is
        the general route's answer), or None when its first solve is not decided there
        (the general route then takes the whole step). A midpoint solve the closed form
        cannot decide is the general route's."""
        V_list, q_list, v_list = (V_WE_desired.tolist(), q_command.tolist(),
                                  v_previous.tolist())
        # A sum is finite only if every term is; the general route reports the rest.
        if not math.isfinite(sum(V_list) + sum(q_list) + sum(v_list) + (
                sum(q_jacobian.tolist()) if self._jacobian_at_measured else 0.0)):
            return None
        lower, upper = self._step_limits(q_list, v_list, h)
        step = self._well_conditioned_step(self._JacobianInWorld(q_jacobian),
                                           V_WE_desired, lower, upper)
        if step is None or step[1] < self._stuck_threshold:
            return None
        # _TurnsFast, on the list already made.
        w_x, w_y, w_z = V_list[0], V_list[1], V_list[2]
        if self._midpoint and w_x * w_x + w_y * w_y + w_z * w_z > _TURN_RATE_SQUARED:
            q_midpoint = q_command + 0.5 * h * step[0]
            midpoint = self._well_conditioned_step.WithTheSameTwist(
                self._JacobianInWorld(q_midpoint), lower, upper)
            if midpoint is not None and midpoint[1] >= self._stuck_threshold:
                return midpoint
            solution = self._Solve(q_midpoint, q_command, v_previous, V_WE_desired, h,
                                   JointVelocityBounds(self._parameters, q_command, h))
            if solution.status == DifferentialIKStatus.kSolutionFound:
                return solution.velocity, solution.alpha
        return step

    def _JacobianInWorld(self, q):
        """J_WE_W at q (F-ordered, as Drake returns it)."""
        plant, plant_context, world = self._plant, self._plant_context, self._world
        plant.SetPositions(plant_context, q)
        return plant.CalcJacobianSpatialVelocity(plant_context, _WRT_V, self._frame_E,
                                                 _ORIGIN, world, world)

    def Solve(self, q_measured, q_command, v_previous, V_WE_desired, step=None):
        """One differential IK solve, outside the systems framework (e.g. a warm-up).

        q_measured sets the Jacobian (the system passes the position command there
        unless ``jacobian_at="measured"``); q_command and v_previous set the position,
        braking and acceleration limits; ``step`` is the time step (default: period).
        Returns a :class:`DifferentialIKSolution`; never NaN: on failure the velocity
        brakes towards zero and α is 0."""
        h = self._period if step is None else float(step)
        return self._Solve(q_measured, q_command, v_previous, V_WE_desired, h,
                           JointVelocityBounds(self._parameters, q_command, h))

    def _Solve(self, q_jacobian, q_command, v_previous, V_WE_desired, h, bounds):
        """Solve with the Jacobian at ``q_jacobian`` and the velocity bounds
        ``bounds`` = (v_lower, v_upper) of ``q_command`` (JointVelocityBounds)."""
        v_previous = np.asarray(v_previous, dtype=float)
        V_WE_desired = np.asarray(V_WE_desired, dtype=float)
        q_jacobian = np.asarray(q_jacobian, dtype=float)
        if not (np.isfinite(V_WE_desired).all() and np.isfinite(q_jacobian).all()):
            return DifferentialIKSolution(
                BrakingVelocity(v_previous, self._acceleration_limit, h), 0.0,
                DifferentialIKStatus.kInvalidInput)
        J, V = self._EnforcedJacobianAndTwist(q_jacobian, V_WE_desired)
        v_lower, v_upper = bounds
        return self._solver.Solve(q_command, v_previous, V, J, v_lower, v_upper, h)

    def _EnforcedJacobianAndTwist(self, q, V_WE_desired):
        """J and V of the enforced twist components at q, rows expressed in E."""
        self._plant.SetPositions(self._plant_context, q)
        world = self._world
        # R_EW = R_WEᵀ (what RotationMatrix.inverse() returns, without the object).
        R_EW = self._frame_E.CalcRotationMatrixInWorld(self._plant_context).matrix().T
        J_WE_W = self._plant.CalcJacobianSpatialVelocity(
            self._plant_context, JacobianWrtVariable.kV, self._frame_E, _ORIGIN,
            world, world)
        # Flags select components expressed in E (as Drake's own wrapper does), so that
        # "free rotation about the approach axis" is one flag whatever the tool pose.
        J_WE_E = np.vstack((R_EW @ J_WE_W[:3], R_EW @ J_WE_W[3:]))
        V_WE_E = np.concatenate((R_EW @ V_WE_desired[:3], R_EW @ V_WE_desired[3:]))
        if self._all_flags:
            return J_WE_E, V_WE_E
        flags = self._parameters.flags
        return J_WE_E[flags], V_WE_E[flags]

