"""The simulated ABB controller in EGM joint mode: ``SimEgmRobot``.

Every EGM cycle (``egm_period``, 4 ms) the controller samples the joint position and
speed references, clamps them to the joint limits (and flags that on
``limit_status``), delays and lags them with
:class:`~drake_pathfollow.egm.egm_lag.EgmLagModel`, and reports the joints it
measured at that cycle. Between cycles the command is the lag's exact solution for the
held, speed-interpolated reference, so the servo follows a continuous command.

Dynamic mode: a MultibodyPlant (time step ``plant_time_step``, 1 ms) of robot, tool and
welded workpiece, driven through its actuators by inverse dynamics with gravity
compensation on a robot+tool model (PD gains ``servo_kp``/``servo_kd``, and
``servo_ki`` through Drake's InverseDynamicsController when it is not 0; see
:func:`_AddServo`). The servo's desired speed and acceleration are
the command's differences over one plant step (:meth:`EgmLagModel.servo_reference`), so
below the joints' effort limits the arm lands on the command at every plant step and the
servo adds no lag beyond rounding. Above them the plant clamps the torque, the arm falls
behind, and ``limit_status`` flags the joints that saturated. Tool and workpiece do not touch
(their collisions are filtered): the references are positions, not forces. Nor do the
arm's own links and the tool touch each other (filtered too): their collision shapes are
coarse primitives (the IRB 1200's upper arm and forearm boxes overlap for joint 3 above
41.5 deg, well inside its limits), and the real arm's limits keep its links apart.

Kinematic mode: no dynamics; the measured joints are the lagged command itself, sampled
at the cycle. The arm is still drawn (MultibodyPositionToGeometryPose).
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import CollisionFilterDeclaration, SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import (
    AddMultibodyPlantSceneGraph,
    DiscreteContactApproximation,
    ExternallyAppliedSpatialForce,
    MultibodyPlant,
)
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.controllers import InverseDynamics, InverseDynamicsController
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem, OutputPort
from pydrake.systems.primitives import (
    ConstantVectorSource,
    Demultiplexer,
    LinearSystem,
    MatrixGain,
    Multiplexer,
)
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from drake_pathfollow.control.joint_vectors import NUM_JOINTS, CheckJointVector
from drake_pathfollow.models import (
    AddDrakePathfollowPackage,
    AddModelOf,
    AddRobotAndTool,
    FirstLinkName,
    GetRobotLimits,
    HomePositions,
    IsOwnModel,
    MakeRobotPlant,
    ModelFileBroken,
    ROBOT_JOINT_NAMES,
    TcpFrame,
    WORKPIECE_MODELS,
    WorkpieceModelFile,
)
from drake_pathfollow.scenario import SimEgmStation
from drake_pathfollow.egm.egm_lag import (
    EgmLagModel,
    JointLimitEnforcer,
    ServoReferenceFromState,
    ServoReferencesOverCycle,
    StepsPerCycle,
)

# Layout of ``limit_status``, flags (1.0 or 0.0) per joint for the last EGM cycle, so a
# reader at every cycle sees every event once: the cycle clamped the joint's position
# reference into the limits, its speed reference to the max speed, its position step to
# max speed times the cycle, ...
LIMIT_STATUS_POSITION = slice(0, NUM_JOINTS)
LIMIT_STATUS_VELOCITY = slice(NUM_JOINTS, 2 * NUM_JOINTS)
LIMIT_STATUS_STEP = slice(2 * NUM_JOINTS, 3 * NUM_JOINTS)
# ... and in a plant step of the cycle before, the servo asked the joint for more torque
# than its effort limit (the plant applies the limit, so the arm falls behind the
# command). Always 0 in kinematic mode.
LIMIT_STATUS_EFFORT = slice(3 * NUM_JOINTS, 4 * NUM_JOINTS)
LIMIT_STATUS_SIZE = 4 * NUM_JOINTS
# Name of the workpiece body in every workpiece model.
WORKPIECE_BODY_NAME = "workpiece"


def _CheckPositions(q, lower, upper, name="q") -> np.ndarray:
    q = CheckJointVector(name, q, len(lower))
    for i, value in enumerate(q):
        if not lower[i] <= value <= upper[i]:
            raise ValueError(
                f"{name}[{i}] = {value} rad is outside the joint limits "
                f"[{lower[i]}, {upper[i]}]")
    return q


class EgmReferenceFilter(LeafSystem):
    """What the ABB controller does with EGM joint references: samples them every cycle,
    clamps them (:class:`JointLimitEnforcer`), delays and lags them
    (:class:`EgmLagModel`).

    .. pydrake_system::

        name: EgmReferenceFilter
        input_ports:
        - position_reference
        - velocity_reference
        output_ports:
        - servo_command
        - position_commanded
        - velocity_commanded
        - limit_status

    ``servo_command`` [q; v; a] (3 × 6) is the lag's exact continuous command at the
    context time as a servo stepping every ``plant_time_step`` needs it
    (:meth:`EgmLagModel.servo_reference`: v and a are differences over that step);
    ``position_commanded`` and ``velocity_commanded`` are the command at the last cycle
    (what :meth:`EgmLagModel.step` returned); ``limit_status`` flags the joints whose
    references the last cycle clamped (the first three blocks of ``LIMIT_STATUS_*``).
    Outputs depend on state and time only (no direct feedthrough).
    """

    def __init__(self, config: SimEgmStation, limits: JointLimitEnforcer,
                 initial_positions):
        super().__init__()
        n = limits.num_joints
        self._period = config.egm_period
        # The servo's step: the command is differenced over it (servo_reference).
        self._servo_time_step = config.plant_time_step
        # Plant steps in a cycle (a whole number for the dynamic station, which this
        # filter's servo command serves; the kinematic station never asks for it).
        self._steps_per_cycle = round(config.egm_period / config.plant_time_step)
        self._table_key, self._table = None, None
        self._enforcer = limits
        # A scratch model stepped through the context's state; the state lives there.
        self._model = EgmLagModel(n, config.egm_period, config.delay, config.time_constant)
        q0 = _CheckPositions(initial_positions, limits.lower, limits.upper,
                             "initial_positions")
        self._model.reset(q0)
        self._position_reference = self.DeclareVectorInputPort("position_reference", n)
        self._velocity_reference = self.DeclareVectorInputPort("velocity_reference", n)
        self._lag_state = self.DeclareDiscreteState(self._model.get_state())
        self._cycle_time = self.DeclareDiscreteState(np.zeros(1))
        self._previous_position = self.DeclareDiscreteState(q0)
        self._limit_flags = self.DeclareDiscreteState(np.zeros(3 * n))
        # The first cycle is one period after the start: the state at the start is the
        # rest set by SetInitialPositions (EgmLagModel.reset), which step() advances.
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=config.egm_period, offset_sec=config.egm_period,
            update=self._UpdateCycle)
        # Each output lists what it reads (and time only where it reads time).
        lag_state = {self.discrete_state_ticket(self._lag_state)}
        # One port for the servo's three vectors: one evaluation per plant step.
        self._servo_command = self.DeclareVectorOutputPort(
            "servo_command", 3 * n, self._CalcServoCommand,
            prerequisites_of_calc=lag_state | {
                self.discrete_state_ticket(self._cycle_time), self.time_ticket()})
        self._position_commanded = self.DeclareVectorOutputPort(
            "position_commanded", n, self._CalcPositionCommanded,
            prerequisites_of_calc=lag_state)
        self._velocity_commanded = self.DeclareVectorOutputPort(
            "velocity_commanded", n, self._CalcVelocityCommanded,
            prerequisites_of_calc=lag_state)
        self._limit_status = self.DeclareVectorOutputPort(
            "limit_status", 3 * n, self._CalcLimitStatus,
            prerequisites_of_calc={self.discrete_state_ticket(self._limit_flags)})

    @property
    def num_joints(self) -> int:
        return self._enforcer.num_joints

    def SetInitialPositions(self, context, q) -> None:
        """At rest at ``q`` from the context's time on: no jump, no queued motion."""
        q = _CheckPositions(q, self._enforcer.lower, self._enforcer.upper)
        self._model.reset(q)
        context.SetDiscreteState(self._lag_state, self._model.get_state())
        context.SetDiscreteState(self._cycle_time, [context.get_time()])
        context.SetDiscreteState(self._previous_position, q)
        context.SetDiscreteState(self._limit_flags, np.zeros(3 * self.num_joints))

    def _UpdateCycle(self, context, discrete_state) -> None:
        clamped = self._enforcer.clamp(
            self._position_reference.Eval(context),
            self._velocity_reference.Eval(context),
            q_previous=context.get_discrete_state(self._previous_position).value(),
            period=self._period)
        self._model.set_state(context.get_discrete_state(self._lag_state).value())
        self._model.step(clamped.position, clamped.velocity)
        flags = np.concatenate(
            [clamped.position_clamped, clamped.velocity_clamped, clamped.step_clamped])
        discrete_state.set_value(self._lag_state, self._model.get_state())
        discrete_state.set_value(self._cycle_time, [context.get_time()])
        discrete_state.set_value(self._previous_position, clamped.position)
        discrete_state.set_value(self._limit_flags, flags.astype(float))

    def _Elapsed(self, context) -> float:
        # Clipped: before the first cycle the command rests, and rounding of the event
        # time must not extrapolate past one cycle.
        elapsed = context.get_time() - context.get_discrete_state(self._cycle_time)[0]
        return min(max(elapsed, 0.0), self._period)

    def _Command(self, context) -> np.ndarray:
        # [y(t_k); dy/dt(t_k⁻)] leads the EgmLagModel state vector.
        return context.get_discrete_state(self._lag_state).value()[:2 * self.num_joints]

    def _CalcServoCommand(self, context, output) -> None:
        state = context.get_discrete_state(self._lag_state).value()
        elapsed = self._Elapsed(context)
        step = self._servo_time_step
        k = round(elapsed / step)
        if abs(elapsed - k * step) <= 1e-9 * step and 0 <= k <= self._steps_per_cycle:
            # At a plant step (every call in a run): the row of the cycle's table, made
            # once per cycle. ServoReferenceFromState four times a cycle was a third of
            # the dynamic station's time (45 µs a call).
            output.SetFromVector(self._CycleTable(state)[k])
            return
        output.SetFromVector(np.concatenate(ServoReferenceFromState(
            state, elapsed, step, num_joints=self.num_joints, period=self._period,
            time_constant=self._model.time_constant)))

    def _CycleTable(self, state) -> np.ndarray:
        # Keyed by the lag state's values, so the table is the state's whatever the
        # context (a clone, a second simulator): a function of them, remembered.
        key = state.tobytes()
        if key != self._table_key:
            self._table = ServoReferencesOverCycle(
                state, self._servo_time_step, num_joints=self.num_joints,
                period=self._period, time_constant=self._model.time_constant)
            self._table_key = key
        return self._table

    def _CalcPositionCommanded(self, context, output) -> None:
        output.SetFromVector(self._Command(context)[:self.num_joints])

    def _CalcVelocityCommanded(self, context, output) -> None:
        output.SetFromVector(self._Command(context)[self.num_joints:])

    def _CalcLimitStatus(self, context, output) -> None:
        output.SetFromVector(context.get_discrete_state(self._limit_flags).value())


class EgmMeasurementSampler(LeafSystem):
    """Samples the arm's joint state once per EGM cycle, as the controller reports it.

    .. pydrake_system::

        name: EgmMeasurementSampler
        input_ports:
        - state
        output_ports:
        - position_measured
        - velocity_measured
    """

    def __init__(self, num_joints: int, period: float, initial_positions,
                 offset: float | None = None):
        super().__init__()
        self._num_joints = num_joints
        self._state_input = self.DeclareVectorInputPort("state", 2 * num_joints)
        self._sample = self.DeclareDiscreteState(
            np.concatenate([initial_positions, np.zeros(num_joints)]))
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=period, offset_sec=period if offset is None else offset,
            update=self._UpdateSample)
        self._position_measured = self.DeclareVectorOutputPort(
            "position_measured", num_joints, self._CalcPositionMeasured,
            prerequisites_of_calc={self.xd_ticket()})
        self._velocity_measured = self.DeclareVectorOutputPort(
            "velocity_measured", num_joints, self._CalcVelocityMeasured,
            prerequisites_of_calc={self.xd_ticket()})

    def SetSample(self, context, q, v) -> None:
        context.SetDiscreteState(self._sample, np.concatenate([q, v]))

    def _UpdateSample(self, context, discrete_state) -> None:
        discrete_state.set_value(self._sample, self._state_input.Eval(context))

    def _CalcPositionMeasured(self, context, output) -> None:
        output.SetFromVector(context.get_discrete_state(self._sample).value()[
            :self._num_joints])

    def _CalcVelocityMeasured(self, context, output) -> None:
        output.SetFromVector(context.get_discrete_state(self._sample).value()[
            self._num_joints:])


class EffortSaturationMonitor(Diagram):
    """Flags, per joint, whether the commanded joint torque exceeded the joint's effort
    limit in any plant step of the last EGM cycle.

    .. pydrake_system::

        name: EffortSaturationMonitor
        input_ports:
        - generalized_force
        output_ports:
        - saturation_flags

    At each cycle time t_k (k >= 1) the output becomes the flags of the plant steps in
    [t_{k-1}, t_k). The torques of those steps are kept by a shift register stepped
    with the plant (a discrete LinearSystem, in C++) and checked once a cycle
    (_CycleSaturationFlags): a Python check at every plant step cost four callbacks a
    cycle, a sixth of the dynamic station's time.
    """

    def __init__(self, effort_limits, time_step: float, period: float):
        super().__init__()
        effort_limits = np.asarray(effort_limits, dtype=float)
        n = effort_limits.size
        steps = StepsPerCycle(period, time_step)
        builder = DiagramBuilder()
        # x = [u(t - h); u(t - 2h); …; u(t - N h)]: each step shifts the blocks down
        # and samples the torque into the first.
        shift = np.eye(steps * n, k=-n)
        sample = np.vstack([np.eye(n), np.zeros(((steps - 1) * n, n))])
        self._register = builder.AddNamedSystem("effort_register", LinearSystem(
            A=shift, B=sample, C=np.eye(steps * n), D=np.zeros((steps * n, n)),
            time_period=time_step))
        self._check = builder.AddNamedSystem(
            "effort_check", _CycleSaturationFlags(effort_limits, steps, period))
        builder.Connect(self._register.get_output_port(), self._check.get_input_port())
        builder.ExportInput(self._register.get_input_port(), "generalized_force")
        builder.ExportOutput(self._check.get_output_port(), "saturation_flags")
        builder.BuildInto(self)

    def Reset(self, context) -> None:
        """No torque seen, no flag set (``context`` is this diagram's)."""
        self.GetMutableSubsystemContext(self._register, context).SetDiscreteState(
            np.zeros(self._register.num_states()))
        self.GetMutableSubsystemContext(self._check, context).SetDiscreteState(
            np.zeros(self._check.get_output_port().size()))


class _CycleSaturationFlags(LeafSystem):
    """At each cycle time (from one period on), the joints whose torque exceeded its
    limit in any of the ``steps`` plant steps the input holds ([u(t − h); …;
    u(t − N h)]): the flags of the cycle that ends then."""

    def __init__(self, effort_limits, steps: int, period: float):
        super().__init__()
        self._effort_limits = np.asarray(effort_limits, dtype=float)
        n = self._effort_limits.size
        self._forces = self.DeclareVectorInputPort("forces", steps * n)
        self._steps = steps
        self._flags = self.DeclareDiscreteState(np.zeros(n))
        # At each cycle time the register still holds that cycle's steps: the
        # simultaneous updates read the state from before any of them.
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=period, offset_sec=period, update=self._UpdateCycle)
        self.DeclareStateOutputPort("saturation_flags", self._flags)

    def _UpdateCycle(self, context, discrete_state) -> None:
        forces = self._forces.Eval(context).reshape(self._steps, -1)
        saturated = (np.abs(forces) > self._effort_limits).any(axis=0)
        discrete_state.set_value(self._flags, saturated.astype(float))


class TcpPoseFromPositions(LeafSystem):
    """Forward kinematics of the TCP frame E: X_WE from the robot's joint positions.

    .. pydrake_system::

        name: TcpPoseFromPositions
        input_ports:
        - position
        output_ports:
        - X_WE

    ``plant`` holds only the robot's degrees of freedom (everything else welded).
    """

    def __init__(self, plant: MultibodyPlant):
        super().__init__()
        self._plant = plant
        # A scratch context for FK; the position comes from the input on every call.
        self._plant_context = plant.CreateDefaultContext()
        self._frame_E = TcpFrame(plant)
        self._position = self.DeclareVectorInputPort("position", plant.num_positions())
        # Depends on the positions only (not on time): the FK, and everything the control
        # chain computes from it, is then computed once per EGM cycle, not at every step.
        self._X_WE = self.DeclareAbstractOutputPort(
            "X_WE", lambda: AbstractValue.Make(RigidTransform()), self._CalcX_WE,
            prerequisites_of_calc={self.all_input_ports_ticket()})

    def _CalcX_WE(self, context, output) -> None:
        self._plant.SetPositions(self._plant_context, self._position.Eval(context))
        output.set_value(self._frame_E.CalcPoseInWorld(self._plant_context))


class TcpAppliedForce(LeafSystem):
    """A spatial force on the TCP, as the plant's applied spatial force input takes it.

    .. pydrake_system::

        name: TcpAppliedForce
        input_ports:
        - F_E_W
        output_ports:
        - spatial_forces

    ``F_E_W`` (6): [τ; f] on the tool at E's origin, expressed in W (N·m, N); left
    unconnected it is zero. ``spatial_forces``: one ExternallyAppliedSpatialForce on the
    body the TCP frame ``frame_E`` (of the simulated plant) is fixed to, at E's origin.
    """

    def __init__(self, frame_E):
        super().__init__()
        self._body_index = frame_E.body().index()
        self._p_BoEo_B = frame_E.GetFixedPoseInBodyFrame().translation()
        self._force_port = self.DeclareVectorInputPort("F_E_W", 6)
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._CalcSpatialForces,
            prerequisites_of_calc={self._force_port.ticket()})

    def _CalcSpatialForces(self, context, output) -> None:
        if not self._force_port.HasValue(context):
            output.set_value([])
            return
        F = self._force_port.Eval(context)
        if not np.any(F):
            output.set_value([])
            return
        force = ExternallyAppliedSpatialForce()
        force.body_index = self._body_index
        force.p_BoBq_B = self._p_BoEo_B
        force.F_Bq_W = SpatialForce(tau=F[:3], f=F[3:])
        output.set_value([force])


def _AddServo(builder: DiagramBuilder, robot_plant: MultibodyPlant,
              config: SimEgmStation, servo_command, state) -> OutputPort:
    """The servo of the dynamic mode: inverse dynamics of ``robot_plant`` at the desired
    acceleration a + kp (q_d − q) + kd (v_d − v) (+ ki ∫(q_d − q)), from
    ``servo_command`` [q_d; v_d; a] and the arm's ``state`` [q; v]. Returns its
    generalized force output.

    With ``servo_ki`` = 0 (the default) the PD law is a constant matrix on
    [servo_command; state] and the servo has no state: Drake's
    InverseDynamicsController would carry its PID's integral as continuous state even
    at ki = 0, and the simulator then integrates it with error control between plant
    steps, evaluating the servo command (Python) about three times per step and
    costing as much again inside Drake, for a term multiplied by zero. With ki > 0
    the InverseDynamicsController is used as it is.
    """
    n = NUM_JOINTS
    kp, kd = config.servo_kp, config.servo_kd
    if config.servo_ki > 0:
        gains = np.ones(n)
        controller = builder.AddNamedSystem("servo", InverseDynamicsController(
            robot_plant, kp=kp * gains, ki=config.servo_ki * gains, kd=kd * gains,
            has_reference_acceleration=True))
        builder.Connect(state, controller.get_input_port_estimated_state())
        split = builder.AddNamedSystem("servo_command_split",
                                       Demultiplexer([2 * n, n]))
        builder.Connect(servo_command, split.get_input_port())
        builder.Connect(split.get_output_port(0),
                        controller.get_input_port_desired_state())
        builder.Connect(split.get_output_port(1),
                        controller.get_input_port_desired_acceleration())
        return controller.get_output_port_control()
    I = np.eye(n)
    # a_desired = D [q_d; v_d; a; q; v].
    D = np.hstack((kp * I, kd * I, I, -kp * I, -kd * I))
    stack = builder.AddNamedSystem("servo_inputs", Multiplexer([3 * n, 2 * n]))
    builder.Connect(servo_command, stack.get_input_port(0))
    builder.Connect(state, stack.get_input_port(1))
    pd = builder.AddNamedSystem("servo_pd", MatrixGain(D))
    builder.Connect(stack.get_output_port(), pd.get_input_port())
    inverse_dynamics = builder.AddNamedSystem("servo", InverseDynamics(robot_plant))
    builder.Connect(state, inverse_dynamics.get_input_port_estimated_state())
    builder.Connect(pd.get_output_port(),
                    inverse_dynamics.get_input_port_desired_acceleration())
    return inverse_dynamics.get_output_port_generalized_force()


def _AddWorkpiece(plant: MultibodyPlant, workpiece: str, X_WP: RigidTransform):
    """Welds the workpiece body to the world at X_WP; returns its model instance (None
    for "none")."""
    if workpiece == "none":
        return None
    if workpiece not in WORKPIECE_MODELS and not IsOwnModel(workpiece):
        raise ValueError(
            f"workpiece '{workpiece}' is not one of {('none', *WORKPIECE_MODELS)}, nor a "
            "path to an .sdf file")
    parser = Parser(plant)
    AddDrakePathfollowPackage(parser)
    instances = AddModelOf(parser, "workpiece", workpiece)
    if len(instances) != 1:
        raise ModelFileBroken(f"{WorkpieceModelFile(workpiece)}: {len(instances)} models "
                              "in it; a workpiece's file holds one")
    (instance,) = instances
    # An own workpiece's first link is its frame P (the shipped ones' is "workpiece").
    body = (FirstLinkName(WorkpieceModelFile(workpiece)) if IsOwnModel(workpiece)
            else WORKPIECE_BODY_NAME)
    plant.WeldFrames(plant.world_frame(),
                     plant.GetBodyByName(body, instance).body_frame(), X_WP)
    return instance


def _ExcludeWorkpieceContact(plant: MultibodyPlant, scene_graph: SceneGraph,
                             workpiece_instance) -> None:
    # The arm follows position references without force control, and a sanding pad is
    # compliant, not the rigid body of its model: rigid contact forces between tool and
    # workpiece would be neither. The workpiece is there to be seen, not touched.
    if workpiece_instance is None:
        return
    workpiece_bodies = [plant.get_body(index)
                        for index in plant.GetBodyIndices(workpiece_instance)]
    other_bodies = [plant.get_body(index)
                    for instance in range(plant.num_model_instances())
                    if ModelInstanceIndex(instance) != workpiece_instance
                    for index in plant.GetBodyIndices(ModelInstanceIndex(instance))]
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeBetween(
            plant.CollectRegisteredGeometries(workpiece_bodies),
            plant.CollectRegisteredGeometries(other_bodies)))


def _ExcludeArmSelfContact(plant: MultibodyPlant, scene_graph: SceneGraph,
                           instances) -> None:
    # Coarse primitives of neighbouring links overlap in poses the real arm reaches
    # without touching itself (module docstring); contact forces between them would
    # push the simulated arm off its command.
    bodies = [plant.get_body(index) for instance in instances
              for index in plant.GetBodyIndices(instance)]
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeWithin(
            plant.CollectRegisteredGeometries(bodies)))


class SimEgmRobot(Diagram):
    """The simulated ABB controller and arm in EGM joint mode.

    .. pydrake_system::

        name: SimEgmRobot
        input_ports:
        - position_reference
        - velocity_reference
        - tcp_applied_force (dynamic mode only, optional)
        output_ports:
        - position_measured
        - velocity_measured
        - X_WE_measured
        - limit_status
        - position_commanded
        - velocity_commanded
        - query_object

    ``position_reference`` (rad) and ``velocity_reference`` (rad/s) are sampled every
    ``egm_period``; ``tcp_applied_force`` (6, [τ; f] in N·m, N, on the tool at the TCP,
    expressed in W; zero when unconnected) pushes the arm (TcpAppliedForce); ``position_measured`` and ``velocity_measured`` are the joints at the
    last cycle; ``X_WE_measured`` (RigidTransform) is the TCP pose of
    ``position_measured``; ``limit_status`` (24) flags, for the last cycle, clamped
    references per joint and, in dynamic mode, saturated joint torques (layout
    ``LIMIT_STATUS_*``);
    ``position_commanded``/``velocity_commanded`` are the lag's command at the last
    cycle, which the servo follows; ``query_object`` is the SceneGraph's, for drawing.
    The default context starts at rest at ``initial_positions`` (home if None); call
    :meth:`SetInitialPositions` at a cycle time (t = 0) to start elsewhere.
    """

    def __init__(self, config: SimEgmStation, *, robot: str = "irb120",
                 tool: str = "sanding_tool", workpiece: str = "none",
                 X_WP: RigidTransform = RigidTransform(), initial_positions=None):
        super().__init__()
        self.config = config
        self.kinematic = config.kinematic
        if not config.kinematic:
            # The servo reference is exact only at plant steps that fall on cycle times.
            try:
                StepsPerCycle(config.egm_period, config.plant_time_step)
            except ValueError:
                raise ValueError(
                    f"egm_period ({config.egm_period} s) must be a whole number of "
                    f"plant_time_step ({config.plant_time_step} s)") from None
        builder = DiagramBuilder()
        # The controller's model: robot and tool alone (the workpiece is welded to the
        # world, so it changes no joint dynamics), also used for the TCP's FK.
        self.robot_plant = MakeRobotPlant(robot, tool)
        limits = GetRobotLimits(self.robot_plant, _RobotInstance(self.robot_plant))
        self.limits = limits
        q0 = HomePositions(robot) if initial_positions is None else initial_positions
        q0 = _CheckPositions(q0, limits.position_lower, limits.position_upper,
                             "initial_positions")
        enforcer = JointLimitEnforcer(limits.position_lower, limits.position_upper,
                                      limits.velocity)
        self.reference_filter = builder.AddNamedSystem(
            "egm_reference_filter", EgmReferenceFilter(config, enforcer, q0))
        builder.ExportInput(self.reference_filter.GetInputPort("position_reference"),
                            "position_reference")
        builder.ExportInput(self.reference_filter.GetInputPort("velocity_reference"),
                            "velocity_reference")

        if self.kinematic:
            # A plant only for geometry: never simulated, never in the diagram.
            self.scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
            self.plant = MultibodyPlant(0.0)
            self.plant.RegisterAsSourceForSceneGraph(self.scene_graph)
            self.robot_instance, _ = AddRobotAndTool(self.plant, robot, tool)
            _AddWorkpiece(self.plant, workpiece, X_WP)
            self.plant.Finalize()
            to_pose = builder.AddNamedSystem(
                "position_to_geometry_pose",
                MultibodyPositionToGeometryPose(self.plant))
            builder.Connect(self.reference_filter.GetOutputPort("position_commanded"),
                            to_pose.get_input_port())
            builder.Connect(
                to_pose.get_output_port(),
                self.scene_graph.get_source_pose_port(self.plant.get_source_id()))
            measured_position = self.reference_filter.GetOutputPort("position_commanded")
            measured_velocity = self.reference_filter.GetOutputPort("velocity_commanded")
            self.sampler = None
            self.controller = None
            self.effort_monitor = None
            effort_flags = builder.AddNamedSystem(
                "no_effort_saturation", ConstantVectorSource(np.zeros(NUM_JOINTS))
            ).get_output_port()
        else:
            self.plant, self.scene_graph = AddMultibodyPlantSceneGraph(
                builder, time_step=config.plant_time_step)
            self.plant.set_name("plant")
            # TAMSI, not the default (lagged SAP): nothing here touches (every contact
            # is filtered, below) and the references are clamped inside the joint
            # limits, so both take the same step (the helix run's metrics equal to
            # 1e-13), and TAMSI's costs a quarter less of the station's time (the
            # helix loop 2.40 -> 3.16x real time, the station alone 3.5 -> 4.7x).
            self.plant.set_discrete_contact_approximation(
                DiscreteContactApproximation.kTamsi)
            # Live ports: the servo and the EGM sampler at t_n read the state x_n. Sampled
            # ports would show them the result of the step taken at t_n (x_{n+1}), and
            # the measurement would run one plant step ahead of the arm.
            self.plant.SetUseSampledOutputPorts(False)
            self.robot_instance, tool_instance = AddRobotAndTool(self.plant, robot, tool)
            workpiece_instance = _AddWorkpiece(self.plant, workpiece, X_WP)
            self.plant.Finalize()
            _ExcludeWorkpieceContact(self.plant, self.scene_graph, workpiece_instance)
            _ExcludeArmSelfContact(self.plant, self.scene_graph,
                                   (self.robot_instance, tool_instance))
            self.plant.SetDefaultPositions(self.robot_instance, q0)
            state_output = self.plant.get_state_output_port(self.robot_instance)
            servo_force = _AddServo(builder, self.robot_plant, config,
                                    self.reference_filter.GetOutputPort("servo_command"),
                                    state_output)
            self.controller = servo_force.get_system()
            builder.Connect(servo_force,
                            self.plant.get_actuation_input_port(self.robot_instance))
            effort_limits = [self.plant.get_joint_actuator(index).effort_limit()
                             for index in self.plant.GetJointActuatorIndices(
                                 self.robot_instance)]
            self.effort_monitor = builder.AddNamedSystem(
                "effort_saturation_monitor",
                EffortSaturationMonitor(effort_limits, config.plant_time_step,
                                        config.egm_period))
            builder.Connect(servo_force,
                            self.effort_monitor.GetInputPort("generalized_force"))
            effort_flags = self.effort_monitor.GetOutputPort("saturation_flags")
            # A force on the tool (a push, disturbances.pushes): the arm yields to it as
            # its servo lets it.
            tcp_force = builder.AddNamedSystem("tcp_applied_force",
                                               TcpAppliedForce(TcpFrame(self.plant, tool_instance)))
            builder.Connect(tcp_force.GetOutputPort("spatial_forces"),
                            self.plant.get_applied_spatial_force_input_port())
            builder.ExportInput(tcp_force.GetInputPort("F_E_W"), "tcp_applied_force")
            self.sampler = builder.AddNamedSystem(
                "measurement_sampler",
                # Half a plant step before the cycle, where the plant's state is already
                # x(t_k): a sample time that coincided with a plant step would fall
                # before or after that step by float rounding (k·0.004 vs n·0.001), so
                # some cycles would report the arm one plant step early, a ±25 %
                # jitter in the measured speed.
                EgmMeasurementSampler(
                    NUM_JOINTS, config.egm_period, q0,
                    offset=config.egm_period - 0.5 * config.plant_time_step))
            builder.Connect(state_output, self.sampler.GetInputPort("state"))
            measured_position = self.sampler.GetOutputPort("position_measured")
            measured_velocity = self.sampler.GetOutputPort("velocity_measured")

        tcp_pose = builder.AddNamedSystem("tcp_pose",
                                          TcpPoseFromPositions(self.robot_plant))
        builder.Connect(measured_position, tcp_pose.GetInputPort("position"))
        builder.ExportOutput(measured_position, "position_measured")
        builder.ExportOutput(measured_velocity, "velocity_measured")
        builder.ExportOutput(tcp_pose.GetOutputPort("X_WE"), "X_WE_measured")
        limit_status = builder.AddNamedSystem(
            "limit_status", Multiplexer([3 * NUM_JOINTS, NUM_JOINTS]))
        builder.Connect(self.reference_filter.GetOutputPort("limit_status"),
                        limit_status.get_input_port(0))
        builder.Connect(effort_flags, limit_status.get_input_port(1))
        builder.ExportOutput(limit_status.get_output_port(), "limit_status")
        builder.ExportOutput(self.reference_filter.GetOutputPort("position_commanded"),
                             "position_commanded")
        builder.ExportOutput(self.reference_filter.GetOutputPort("velocity_commanded"),
                             "velocity_commanded")
        builder.ExportOutput(self.scene_graph.get_query_output_port(), "query_object")
        builder.BuildInto(self)
        self.set_name("sim_egm_robot")

    def SetInitialPositions(self, context, q) -> None:
        """At rest at ``q`` (rad): the plant, the sampled measurement, and the lag's
        output, held input and delay line, so the arm starts without a jump; every
        ``limit_status`` flag back to 0.
        ``context`` is this diagram's context."""
        limits = self.limits
        q = _CheckPositions(q, limits.position_lower, limits.position_upper)
        self.reference_filter.SetInitialPositions(
            self.GetMutableSubsystemContext(self.reference_filter, context), q)
        if not self.kinematic:
            plant_context = self.GetMutableSubsystemContext(self.plant, context)
            self.plant.SetPositions(plant_context, self.robot_instance, q)
            self.plant.SetVelocities(plant_context, self.robot_instance,
                                     np.zeros(NUM_JOINTS))
            self.sampler.SetSample(
                self.GetMutableSubsystemContext(self.sampler, context), q,
                np.zeros(NUM_JOINTS))
            self.effort_monitor.Reset(
                self.GetMutableSubsystemContext(self.effort_monitor, context))


def _RobotInstance(plant: MultibodyPlant):
    # The robot is the model instance that owns the joints (the tool has none).
    return plant.GetJointByName(ROBOT_JOINT_NAMES[0]).model_instance()


def FindSimEgmRobot(station: Diagram) -> SimEgmRobot:
    """The SimEgmRobot inside ``station`` (or ``station`` itself)."""
    if isinstance(station, SimEgmRobot):
        return station
    if station.HasSubsystemNamed("sim_egm_robot"):
        return station.GetSubsystemByName("sim_egm_robot")
    raise ValueError(f"'{station.get_name()}' has no subsystem named 'sim_egm_robot'")


def SetInitialPositions(station: Diagram, station_context, q) -> None:
    """Puts the simulated arm of ``station`` at rest at ``q`` (rad).
    ``station_context`` is ``station``'s own context (root or not)."""
    sim_robot = FindSimEgmRobot(station)
    context = (station_context if sim_robot is station
               else station.GetMutableSubsystemContext(sim_robot, station_context))
    sim_robot.SetInitialPositions(context, q)
