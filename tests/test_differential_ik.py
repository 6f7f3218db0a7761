"""DifferentialIK against hand-computed answers on the IRB 120 model.

The Jacobian here is computed independently of the system (CalcJacobianSpatialVelocity on
a context of the test's own), and the expected speed scalings come from the limits by
hand: for a square, full-rank J the QP's answer is q̇ = α J⁻¹V with α the largest value
in [0, 1] that keeps every joint inside its bounds.
"""

import dataclasses

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_pathfollow.control.differential_ik_bounds import JointVelocityBounds
from drake_pathfollow.control.differential_ik_parameters import DifferentialIKParameters
from drake_pathfollow.control.differential_ik_solvers import MakeDifferentialIKSolver
from drake_pathfollow.models import (
    GetRobotLimits,
    HomePositions,
    MakeRobotPlant,
    TcpFrame,
)
from drake_pathfollow.systems.differential_ik import (
    BrakingVelocityBounds,
    DifferentialIK,
    DifferentialIKStatus,
)

PERIOD = 0.004
# Away from limits and from the wrist (q5 = 0) and elbow singularities.
Q_GENERIC = np.array([0.3, 0.2, -0.3, 0.4, 0.7, -0.5])
FREE_ROLL = (True, True, False, True, True, True)


@dataclasses.dataclass
class Robot:
    plant: object
    frame_E: object
    limits: object
    context: object

    def J_WE_W(self, q):
        self.plant.SetPositions(self.context, q)
        world = self.plant.world_frame()
        return self.plant.CalcJacobianSpatialVelocity(
            self.context, JacobianWrtVariable.kV, self.frame_E, np.zeros(3), world, world)

    def R_WE(self, q):
        self.plant.SetPositions(self.context, q)
        return self.plant.CalcRelativeTransform(
            self.context, self.plant.world_frame(), self.frame_E).rotation().matrix()


def MakeRobot() -> Robot:
    """The IRB 120 with the sanding tool (the ``robot`` fixture's)."""
    plant = MakeRobotPlant("irb120", "sanding_tool")
    robot_instance = plant.GetJointByName("joint_1").model_instance()
    return Robot(plant, TcpFrame(plant), GetRobotLimits(plant, robot_instance),
                 plant.CreateDefaultContext())


@pytest.fixture(scope="module")
def robot():
    return MakeRobot()


def MakeSystem(robot, **kwargs):
    return DifferentialIK(robot.plant, robot.frame_E, robot.limits, period=PERIOD,
                          nominal_positions=HomePositions("irb120"), **kwargs)


def FixInputs(dik, context, V_WE_desired, q_measured):
    dik.get_V_WE_desired_input_port().FixValue(context, V_WE_desired)
    dik.get_position_measured_input_port().FixValue(context, q_measured)


def Step(dik, context):
    """Runs one periodic update, as the Simulator does every period."""
    context.get_mutable_discrete_state().SetFrom(
        dik.EvalUniquePeriodicDiscreteUpdate(context))


def Outputs(dik, context):
    return (dik.get_velocity_command_output_port().Eval(context),
            dik.get_position_command_output_port().Eval(context),
            dik.get_alpha_output_port().Eval(context)[0],
            int(dik.get_status_output_port().Eval(context)[0]))


def Cosine(a, b):
    return float(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b))


def test_ports_and_solver_choice(robot):
    dik = MakeSystem(robot)
    assert dik.get_input_port(0).get_name() == "V_WE_desired"
    assert dik.get_input_port(1).get_name() == "position_measured"
    names = [dik.get_output_port(i).get_name() for i in range(dik.num_output_ports())]
    assert names == ["velocity_command", "position_command", "alpha", "status"]
    assert [dik.get_output_port(i).size() for i in range(4)] == [6, 6, 1, 1]
    attribute = MakeSystem(robot, offset=0.002).GetUniquePeriodicDiscreteUpdateAttribute()
    assert (attribute.period_sec(), attribute.offset_sec()) == (PERIOD, 0.002)
    assert dik.solver() == "drake"
    assert MakeSystem(robot, end_effector_velocity_flag=FREE_ROLL).solver() == (
        "mathematical_program")
    # Outputs come from state only: no algebraic loop with the station.
    for i in range(4):
        assert not dik.HasDirectFeedthrough(0, i)
        assert not dik.HasDirectFeedthrough(1, i)


def test_tracks_twist_away_from_limits(robot):
    dik = MakeSystem(robot)
    context = dik.CreateDefaultContext()
    V_WE_desired = np.array([0.011, -0.023, 0.017, 0.013, -0.007, 0.019]) * 0.4
    q_measured = Q_GENERIC
    # The command leads the measurement (controller lag): limits and the Jacobian act on
    # the command, where the velocity will be executed.
    q_command_start = Q_GENERIC + np.array([1.0, -2.0, 3.0, -4.0, 5.0, -6.0]) * 1e-3
    FixInputs(dik, context, V_WE_desired, q_measured)
    dik.SetInitialPositions(context, q_command_start)
    J = robot.J_WE_W(q_command_start)
    assert np.abs(J - robot.J_WE_W(q_measured)).max() > 1e-4  # the choice is visible
    # Hand check that the answer is unscaled: from rest each joint may reach a·h.
    q_dot_exact = np.linalg.solve(J, V_WE_desired)
    assert np.all(np.abs(q_dot_exact) < robot.limits.acceleration * PERIOD)

    Step(dik, context)
    velocity, position, alpha, status = Outputs(dik, context)
    assert status == DifferentialIKStatus.kSolutionFound
    # CLP solves the LP to round-off: |J q̇ − V| ~ cond(J)·eps·|V| ≈ 1e-15; 1e-9 is the
    # accuracy the controller needs (1e-9 m/s over a 100 s path is 0.1 µm).
    np.testing.assert_allclose(J @ velocity, V_WE_desired, rtol=0, atol=1e-9)
    assert alpha == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(position, q_command_start + PERIOD * velocity,
                               rtol=0, atol=1e-15)


def test_the_midpoint_jacobian_keeps_a_turning_tool_on_its_twist(robot):
    # A pure turn about the TCP (v = 0) at 1 rad/s for 0.2 s: the TCP must stay where it
    # is. Each Euler step (the Jacobian at the step's start) moves it by about
    # ½ |ω|² r h² off the twist, r the TCP's distance from the joints that turn it; the
    # Jacobian at the step's middle leaves only the third order, (ω h)² times less.
    V_WE_desired = np.array([0.6, -0.5, 0.62, 0.0, 0.0, 0.0])
    drift = {}
    for where in ("command", "midpoint"):
        dik = MakeSystem(robot, jacobian_at=where)
        context = dik.CreateDefaultContext()
        FixInputs(dik, context, V_WE_desired, Q_GENERIC)
        dik.SetInitialPositions(context, Q_GENERIC)
        # Start at speed: the acceleration limits would otherwise scale the first steps.
        context.get_mutable_discrete_state().get_mutable_vector(1).SetFromVector(
            np.linalg.solve(robot.J_WE_W(Q_GENERIC), V_WE_desired))
        for _ in range(50):
            Step(dik, context)
            assert Outputs(dik, context)[3] == DifferentialIKStatus.kSolutionFound
        plant = robot.plant
        plant.SetPositions(robot.context, Q_GENERIC)
        start = robot.frame_E.CalcPoseInWorld(robot.context).translation()
        plant.SetPositions(robot.context, Outputs(dik, context)[1])
        drift[where] = np.linalg.norm(
            robot.frame_E.CalcPoseInWorld(robot.context).translation() - start)
    omega, h, steps = np.linalg.norm(V_WE_desired[:3]), PERIOD, 50
    # The TCP is 0.1-0.2 m from the wrist: Euler's drift is of order ½ ω² r h² per step.
    assert drift["command"] >= 0.5 * omega**2 * 0.05 * h**2 * steps, drift
    assert drift["midpoint"] <= 10 * (omega * h) * drift["command"], drift


def test_jacobian_at_the_measurement_on_request(robot):
    dik = MakeSystem(robot, jacobian_at="measured")
    context = dik.CreateDefaultContext()
    V_WE_desired = np.array([0.011, -0.023, 0.017, 0.013, -0.007, 0.019]) * 0.4
    q_command_start = Q_GENERIC + np.array([1.0, -2.0, 3.0, -4.0, 5.0, -6.0]) * 1e-3
    FixInputs(dik, context, V_WE_desired, Q_GENERIC)
    dik.SetInitialPositions(context, q_command_start)
    Step(dik, context)
    velocity, _, _, _ = Outputs(dik, context)
    np.testing.assert_allclose(robot.J_WE_W(Q_GENERIC) @ velocity, V_WE_desired, rtol=0,
                               atol=1e-9)
    with pytest.raises(ValueError, match="jacobian_at 'future'"):
        MakeSystem(robot, jacobian_at="future")


def test_velocity_limit_scales_pure_joint_1_twist(robot):
    dik = MakeSystem(robot)
    context = dik.CreateDefaultContext()
    velocity_limit_1 = robot.limits.velocity[0]
    J = robot.J_WE_W(Q_GENERIC)
    # Twist of joint 1 alone at twice its speed limit; the previous command already
    # runs joint 1 at its limit so that only the velocity limit binds: α = 1/2.
    V_WE_desired = J[:, 0] * 2.0 * velocity_limit_1
    FixInputs(dik, context, V_WE_desired, Q_GENERIC)
    dik.SetInitialPositions(context, Q_GENERIC,
                            velocity_command=np.eye(6)[0] * velocity_limit_1)
    Step(dik, context)
    velocity, _, alpha, status = Outputs(dik, context)
    assert status == DifferentialIKStatus.kSolutionFound
    # The LP vertex is exact to round-off of ~|q̇|·eps·cond(J).
    assert alpha == pytest.approx(0.5, abs=1e-9)
    np.testing.assert_allclose(velocity, np.eye(6)[0] * velocity_limit_1, atol=1e-9)
    assert Cosine(J @ velocity, V_WE_desired) == pytest.approx(1.0, abs=1e-12)
    assert np.all(np.abs(velocity) <= robot.limits.velocity * (1 + 1e-12))


def test_acceleration_limit_scales_twist_from_rest(robot):
    dik = MakeSystem(robot)
    context = dik.CreateDefaultContext()
    J = robot.J_WE_W(Q_GENERIC)
    V_WE_desired = np.array([0.3, -0.2, 0.25, 0.1, 0.15, -0.12])
    FixInputs(dik, context, V_WE_desired, Q_GENERIC)
    dik.SetInitialPositions(context, Q_GENERIC)
    Step(dik, context)
    velocity, _, alpha, status = Outputs(dik, context)
    # From rest each joint may change by a_i·h; q̇ = α J⁻¹V, so α is the tightest ratio.
    q_dot_exact = np.linalg.solve(J, V_WE_desired)
    alpha_by_hand = min(1.0, np.min(robot.limits.acceleration * PERIOD
                                    / np.abs(q_dot_exact)))
    assert alpha_by_hand < 0.5
    assert status == DifferentialIKStatus.kSolutionFound
    assert alpha == pytest.approx(alpha_by_hand, rel=1e-9)
    np.testing.assert_allclose(velocity, alpha_by_hand * q_dot_exact, rtol=0, atol=1e-12)
    assert Cosine(J @ velocity, V_WE_desired) == pytest.approx(1.0, abs=1e-12)
    assert np.all(np.abs(velocity) <= robot.limits.acceleration * PERIOD * (1 + 1e-12))


@pytest.mark.parametrize("side", ["upper", "lower"])
def test_braking_bound_is_invariant(side):
    a, h, d = 15.0, PERIOD, 0.02

    def Bound(distance):
        """The speed allowed towards the limit on `side` (the other one 1 rad away)."""
        if side == "upper":
            return BrakingVelocityBounds(np.array([1.0]), np.array([distance]), a, h)[1][0]
        return -BrakingVelocityBounds(np.array([distance]), np.array([1.0]), a, h)[0][0]

    v1 = Bound(d)
    # (v1 + a·h/2)² = 2·a·d by construction; after braking one step the bound holds with
    # equality again at the new distance d − h·v1.
    assert (v1 + a * h / 2) ** 2 == pytest.approx(2 * a * d, rel=1e-12)
    assert Bound(d - h * v1) == pytest.approx(v1 - a * h, rel=1e-12)
    # Closer than a·h²/8 the joint may only stop (never pushed away from the limit).
    assert Bound(a * h * h / 10) == 0.0
    # As far from both limits, the two bounds are the same speed either way.
    lower, upper = BrakingVelocityBounds(np.array([d]), np.array([d]), a, h)
    assert lower[0] == -upper[0] == -v1


def _NearLimit(robot, side, distance):
    """Q_GENERIC with joint 3 `distance` inside its limit on `side`, and the sign of a
    motion towards that limit."""
    q = Q_GENERIC.copy()
    if side == "upper":
        q[2] = robot.limits.position_upper[2] - distance
        return q, 1.0
    q[2] = robot.limits.position_lower[2] + distance
    return q, -1.0


def _BeyondLimit(robot, side, q):
    """How far joint 3 of q is past its limit on `side` (≤ 0: not past it)."""
    if side == "upper":
        return q[2] - robot.limits.position_upper[2]
    return robot.limits.position_lower[2] - q[2]


@pytest.mark.parametrize("solver", ["drake", "mathematical_program"])
@pytest.mark.parametrize("side", ["upper", "lower"])
@pytest.mark.parametrize("brake", [True, False])
def test_position_limit_not_crossed_within_the_step(robot, brake, side, solver):
    # Both backends: Drake's takes the position limits from its parameters, the
    # MathematicalProgram's from this system's own step bounds.
    dik = MakeSystem(robot, brake_before_position_limits=brake, solver=solver)
    # CLP's vertex is exact to round-off; Clarabel's interior point stops at ~1e-8.
    tolerance = 1e-9 if solver == "drake" else 1e-7
    context = dik.CreateDefaultContext()
    distance = 2e-4
    q_start, sign = _NearLimit(robot, side, distance)
    omega = 1.0
    V_WE_desired = robot.J_WE_W(q_start)[:, 2] * sign * omega
    FixInputs(dik, context, V_WE_desired, q_start)
    dik.SetInitialPositions(context, q_start)
    Step(dik, context)
    velocity, position, alpha, status = Outputs(dik, context)
    a_3 = robot.limits.acceleration[2]
    # Bounds on joint 3's speed towards the limit: position d/h = 0.05, acceleration
    # from rest a·h = 0.06 and braking sqrt(2·a·d) − a·h/2 = 0.0475 rad/s.
    bounds = [distance / PERIOD, a_3 * PERIOD]
    if brake:
        bounds.append(np.sqrt(2 * a_3 * distance) - a_3 * PERIOD / 2)
    assert status == DifferentialIKStatus.kSolutionFound
    assert alpha == pytest.approx(min(bounds) / omega, abs=tolerance)
    # q̇ = α J⁻¹V: joint 3 alone, towards the limit.
    np.testing.assert_allclose(velocity, sign * min(bounds) * np.eye(6)[2], atol=tolerance)
    assert _BeyondLimit(robot, side, position) <= 0.0
    if not brake:
        # The position bound is active: the step ends on the limit (to the solver's
        # tolerance over one period).
        assert _BeyondLimit(robot, side, position) == pytest.approx(
            0.0, abs=max(1e-15, tolerance * PERIOD))


@pytest.mark.parametrize("side", ["upper", "lower"])
@pytest.mark.parametrize("brake", [True, False])
def test_driving_into_a_position_limit(robot, brake, side):
    """A joint driven at its limit stops there: never beyond it, and with the braking
    bound within the acceleration limit all the way (without it the QP runs out of
    solutions: the joint arrives too fast to stop in one period)."""
    dik = MakeSystem(robot, brake_before_position_limits=brake)
    context = dik.CreateDefaultContext()
    q, sign = _NearLimit(robot, side, 0.05)
    dik.SetInitialPositions(context, q)
    a_h = robot.limits.acceleration[2] * PERIOD
    omega = 1.0
    statuses = []
    velocity_previous = np.zeros(6)
    for _ in range(150):
        # Kinematic station: the measurement is the command; the twist is joint 3's.
        FixInputs(dik, context, robot.J_WE_W(q)[:, 2] * sign * omega, q)
        Step(dik, context)
        velocity, q, alpha, status = Outputs(dik, context)
        statuses.append(status)
        assert _BeyondLimit(robot, side, q) <= 0.0
        assert np.all(np.isfinite(velocity)) and np.isfinite(alpha)
        if brake:
            # 1e-12: round-off of the LP bounds.
            assert np.all(np.abs(velocity - velocity_previous) <= a_h + 1e-12)
        velocity_previous = velocity
    if brake:
        assert DifferentialIKStatus.kNoSolutionFound not in statuses
        assert statuses[-1] == DifferentialIKStatus.kStuck
        # Stuck once the braking bound is below 0.01·ω: within (0.01 + a·h/2)²/(2a)
        # = 5.3e-5 rad of the limit.
        assert -_BeyondLimit(robot, side, q) < 1e-4
    else:
        assert DifferentialIKStatus.kNoSolutionFound in statuses


def test_position_command_integrates_velocity_and_starts_at_measured(robot):
    builder = DiagramBuilder()
    dik = builder.AddSystem(MakeSystem(robot))
    # Needs several periods of acceleration-limited ramp, so the velocities differ.
    V_WE_desired = np.array([0.05, 0.04, -0.03, 0.02, -0.03, 0.04])
    q_measured = Q_GENERIC
    twist = builder.AddSystem(ConstantVectorSource(V_WE_desired))
    measured = builder.AddSystem(ConstantVectorSource(q_measured))
    builder.Connect(twist.get_output_port(), dik.get_V_WE_desired_input_port())
    builder.Connect(measured.get_output_port(), dik.get_position_measured_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    dik_context = dik.GetMyContextFromRoot(simulator.get_context())
    velocity, position, _, _ = Outputs(dik, dik_context)
    np.testing.assert_array_equal(position, q_measured)
    np.testing.assert_array_equal(velocity, np.zeros(6))
    velocities = []
    for k in range(12):
        # Updates happen at k·h; stopping half-way between sees exactly one more.
        simulator.AdvanceTo((k + 0.5) * PERIOD)
        velocities.append(dik.get_velocity_command_output_port().Eval(dik_context).copy())
    velocities = np.array(velocities)
    assert len({tuple(v) for v in velocities}) > 3
    position = dik.get_position_command_output_port().Eval(dik_context)
    # Sum of 12 terms of size ≤ 1e-3 rad: round-off ≤ 12·eps·|q| ≈ 3e-15.
    np.testing.assert_allclose(position, q_measured + PERIOD * velocities.sum(axis=0),
                               rtol=0, atol=1e-14)


def test_singularity_commands_zero_and_holds(robot):
    dik = MakeSystem(robot)
    context = dik.CreateDefaultContext()
    q_singular = Q_GENERIC.copy()
    q_singular[4] = 0.0  # J5 = 0 aligns the axes of joints 4 and 6.
    J = robot.J_WE_W(q_singular)
    # A twist outside the range of J: the left singular vector of the zero singular value.
    U, singular_values, _ = np.linalg.svd(J)
    assert singular_values[-1] < 1e-12 * singular_values[0]
    V_WE_desired = 0.05 * U[:, -1]
    q_command_start = q_singular + 1e-3
    FixInputs(dik, context, V_WE_desired, q_singular)
    dik.SetInitialPositions(context, q_command_start)
    Step(dik, context)
    velocity, position, alpha, status = Outputs(dik, context)
    assert status in (DifferentialIKStatus.kStuck, DifferentialIKStatus.kNoSolutionFound)
    np.testing.assert_array_equal(velocity, np.zeros(6))
    np.testing.assert_array_equal(position, q_command_start)
    assert alpha == 0.0


def test_failure_while_moving_brakes_within_the_acceleration_limit(robot):
    dik = MakeSystem(robot, fallback="brake")
    context = dik.CreateDefaultContext()
    # The same unreachable twist, but the previous command runs every joint at 0.2 or
    # −0.3 rad/s: the command must brake by a·h per period, not stop dead.
    q_singular = Q_GENERIC.copy()
    q_singular[4] = 0.0
    U, _, _ = np.linalg.svd(robot.J_WE_W(q_singular))
    v_previous = np.array([0.2, -0.3, 0.2, -0.3, 0.2, -0.3])
    FixInputs(dik, context, 0.05 * U[:, -1], q_singular)
    q_command_start = q_singular + 1e-3
    dik.SetInitialPositions(context, q_command_start, velocity_command=v_previous)
    Step(dik, context)
    velocity, position, alpha, status = Outputs(dik, context)
    assert status in (DifferentialIKStatus.kStuck, DifferentialIKStatus.kNoSolutionFound)
    step = robot.limits.acceleration * PERIOD
    np.testing.assert_allclose(velocity, np.sign(v_previous) * np.maximum(
        np.abs(v_previous) - step, 0.0), rtol=0, atol=1e-15)
    np.testing.assert_allclose(position, q_command_start + PERIOD * velocity, atol=1e-15)
    assert alpha == 0.0


def test_closest_twist_within_limits_when_the_direction_cannot_be_kept(robot):
    from scipy.optimize import lsq_linear

    dik = MakeSystem(robot)
    context = dik.CreateDefaultContext()
    J = robot.J_WE_W(Q_GENERIC)
    # Joints moving at 0.5 rad/s one way, asked to reverse: no α > 0 keeps the direction
    # within one period's a·h, and α = 0 (stop) is out of reach too.
    v_previous = np.full(6, 0.5)
    V_WE_desired = -J @ v_previous
    FixInputs(dik, context, V_WE_desired, Q_GENERIC)
    dik.SetInitialPositions(context, Q_GENERIC, velocity_command=v_previous)
    Step(dik, context)
    velocity, _, alpha, status = Outputs(dik, context)
    assert status == DifferentialIKStatus.kClosestWithinLimits
    step = robot.limits.acceleration * PERIOD
    # An independent bounded least-squares solve of the same problem (scipy's).
    W = np.array([1, 1, 1, 10, 10, 10.0])
    A = np.vstack([W[:, None] * J, 1e-3 * np.eye(6)])
    b = np.concatenate([W * V_WE_desired, 1e-3 * v_previous])
    expected = lsq_linear(A, b, bounds=(v_previous - step, v_previous + step),
                          tol=1e-12).x
    # Both solvers meet their optimality tolerances (~1e-8) on a well-conditioned box QP.
    np.testing.assert_allclose(velocity, expected, atol=1e-6)
    assert np.all(np.abs(velocity - v_previous) <= step + 1e-12)
    assert alpha == 0.0  # the closest twist still points away from the desired one


def test_closest_twist_weights_translation_against_rotation(robot):
    from scipy.optimize import lsq_linear

    dik = MakeSystem(robot)
    context = dik.CreateDefaultContext()
    J = robot.J_WE_W(Q_GENERIC)
    # Every joint runs at 0.5 rad/s; the twist asks joints 1–3 to keep to about that
    # and joints 4–6 to reverse. No α ≥ 0 keeps the direction (joints 4–6 can only slow
    # by a·h = 0.08 rad/s in one period), so the closest twist is taken: joints 4–6 end
    # on their bounds and the others trade the twist's rotation rows against its
    # translation rows, where the weights decide.
    v_previous = np.full(6, 0.5)
    V_WE_desired = J @ np.array([0.52, 0.49, 0.51, -0.5, -0.5, -0.5])
    FixInputs(dik, context, V_WE_desired, Q_GENERIC)
    dik.SetInitialPositions(context, Q_GENERIC, velocity_command=v_previous)
    Step(dik, context)
    velocity, _, alpha, status = Outputs(dik, context)
    assert status == DifferentialIKStatus.kClosestWithinLimits
    step = robot.limits.acceleration * PERIOD
    box = (v_previous - step, v_previous + step)

    def Closest(weights):
        # min |W (J q̇ − V)|² + 1e-6 |q̇ − q̇_prev|² in the box, by scipy. (The rows are
        # weighted in E by the system; W is uniform within the rotation and within the
        # translation rows, so the norm is the same in W.)
        A = np.vstack([weights[:, None] * J, 1e-3 * np.eye(6)])
        b = np.concatenate([weights * V_WE_desired, 1e-3 * v_previous])
        return lsq_linear(A, b, bounds=box, tol=1e-12).x

    # 1 mm/s counts as 0.01 rad/s: translation rows weighted 10 (1 / 0.1 m).
    expected = Closest(np.array([1, 1, 1, 10, 10, 10.0]))
    # Both solvers meet their optimality tolerances (~1e-8) on a well-conditioned box QP.
    np.testing.assert_allclose(velocity, expected, atol=1e-6)
    # Not a corner of the box: some joint is inside it, so the weights shape the answer;
    # equal weights would give a different velocity.
    inside = np.minimum(velocity - box[0], box[1] - velocity)
    assert inside.max() > 1e-2
    assert np.abs(Closest(np.ones(6)) - expected).max() > 1e-2
    # α is the closest twist's projection on the desired one.
    projection = float(V_WE_desired @ (J @ velocity)) / float(V_WE_desired @ V_WE_desired)
    assert alpha == pytest.approx(projection, abs=1e-9)
    assert 0.0 < alpha < 1.0


def test_hold_follows_the_measurement_at_rest(robot):
    # hold="follow_measurement" (the default): while held, the commands are the
    # measurement (clipped into the limits) at zero speed, α = 0; after the hold the
    # first solve starts from there, not from the command before the hold.
    dik = MakeSystem(robot)
    context = dik.CreateDefaultContext()
    V_WE_desired = np.array([0.011, -0.023, 0.017, 0.013, -0.007, 0.019]) * 0.4
    q_command = Q_GENERIC + 0.01
    dik.SetInitialPositions(context, q_command, velocity_command=np.full(6, 0.3))
    hold = dik.get_hold_input_port()
    hold.FixValue(context, [1.0])
    # The station stopped the arm elsewhere, joint 3 past its upper limit by 1 mrad.
    q_stalled = Q_GENERIC - 0.02
    q_stalled[2] = robot.limits.position_upper[2] + 1e-3
    FixInputs(dik, context, V_WE_desired, q_stalled)
    Step(dik, context)
    velocity, position, alpha, status = Outputs(dik, context)
    assert status == DifferentialIKStatus.kHeldByStation
    expected = q_stalled.copy()
    expected[2] = robot.limits.position_upper[2]
    np.testing.assert_array_equal(position, expected)
    np.testing.assert_array_equal(velocity, np.zeros(6))
    assert alpha == 0.0
    # Held on: it follows the arm wherever the measurement goes.
    q_measured = Q_GENERIC + np.array([1.0, -2.0, 3.0, -4.0, 5.0, -6.0]) * 1e-3
    FixInputs(dik, context, V_WE_desired, q_measured)
    Step(dik, context)
    velocity, position, alpha, status = Outputs(dik, context)
    np.testing.assert_array_equal(position, q_measured)
    np.testing.assert_array_equal(velocity, np.zeros(6))
    # Released: from rest at the measurement, q̇ = J(q_measured)⁻¹ V (within a·h, as in
    # test_tracks_twist_away_from_limits) and q = q_measured + h q̇.
    hold.FixValue(context, [0.0])
    Step(dik, context)
    velocity, position, alpha, status = Outputs(dik, context)
    assert status == DifferentialIKStatus.kSolutionFound
    q_dot = np.linalg.solve(robot.J_WE_W(q_measured), V_WE_desired)
    np.testing.assert_allclose(velocity, q_dot, rtol=0, atol=1e-9)
    np.testing.assert_allclose(position, q_measured + PERIOD * q_dot, rtol=0, atol=1e-12)
    assert alpha == pytest.approx(1.0, abs=1e-12)


def test_hold_brakes_the_command_to_rest(robot):
    # hold="brake": while held, each joint's velocity command moves towards zero by
    # a·h per period (a·h = 0.06, 0.06, 0.06, 0.08, 0.08, 0.1 rad/s for the IRB 120 at
    # 4 ms) and the position command integrates it; the measurement is ignored.
    dik = MakeSystem(robot, hold="brake")
    context = dik.CreateDefaultContext()
    np.testing.assert_allclose(robot.limits.acceleration * PERIOD,
                               [0.06, 0.06, 0.06, 0.08, 0.08, 0.1], rtol=1e-12)
    v_previous = np.array([0.2, -0.03, 0.1, -0.3, 0.05, 0.25])
    dik.SetInitialPositions(context, Q_GENERIC, velocity_command=v_previous)
    dik.get_hold_input_port().FixValue(context, [1.0])
    FixInputs(dik, context, np.array([0.01, 0.0, 0.0, 0.0, 0.01, 0.0]), Q_GENERIC - 0.05)
    by_hand = [[0.14, 0.0, 0.04, -0.22, 0.0, 0.15],
               [0.08, 0.0, 0.0, -0.14, 0.0, 0.05],
               [0.02, 0.0, 0.0, -0.06, 0.0, 0.0],
               [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
               [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]
    q_expected = Q_GENERIC.copy()
    for expected_velocity in by_hand:
        Step(dik, context)
        velocity, position, alpha, status = Outputs(dik, context)
        q_expected = q_expected + PERIOD * np.array(expected_velocity)
        assert status == DifferentialIKStatus.kHeldByStation
        assert alpha == 0.0
        np.testing.assert_allclose(velocity, expected_velocity, rtol=0, atol=1e-15)
        np.testing.assert_allclose(position, q_expected, rtol=0, atol=1e-15)
    # At rest, 4 ms × (0.24, 0, 0.04, −0.42, 0, 0.2) rad/s·ticks from where it was.
    np.testing.assert_allclose(position - Q_GENERIC,
                               PERIOD * np.array([0.24, 0.0, 0.04, -0.42, 0.0, 0.2]),
                               rtol=0, atol=1e-15)
    # Released with nothing asked: it stays where it braked to (not the measurement).
    dik.get_hold_input_port().FixValue(context, [0.0])
    FixInputs(dik, context, np.zeros(6), Q_GENERIC - 0.05)
    Step(dik, context)
    velocity, position_after, _, status = Outputs(dik, context)
    assert status == DifferentialIKStatus.kSolutionFound
    np.testing.assert_allclose(velocity, np.zeros(6), atol=1e-12)
    np.testing.assert_allclose(position_after, position, rtol=0, atol=1e-14)


def test_hold_follow_command_brakes_from_the_station_command_not_its_own(robot):
    # hold="follow_command" (the EGM station's): while held, each update is one braking
    # step (a·h per period, as above) from the station's own command as it stands, the
    # command the station's supervisor makes next; not from the diff IK's own state.
    # Where the supervisor re-anchored its command (an arm that ran on through a
    # silence, 0.02 rad ahead on joint 1 at 0.2 rad/s), the diff IK goes there too, and
    # is released where the station's command came to rest.
    dik = MakeSystem(robot, hold="follow_command")
    context = dik.CreateDefaultContext()
    dik.SetInitialPositions(context, Q_GENERIC, velocity_command=np.full(6, 0.05))
    dik.get_hold_input_port().FixValue(context, [1.0])
    FixInputs(dik, context, np.zeros(6), Q_GENERIC - 0.05)
    q_station = Q_GENERIC + np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.0])
    v_station = np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.0])
    for expected_speed in (0.14, 0.08, 0.02, 0.0):
        dik.get_station_position_command_input_port().FixValue(context, q_station)
        dik.get_station_velocity_command_input_port().FixValue(context, v_station)
        Step(dik, context)
        velocity, position, alpha, status = Outputs(dik, context)
        assert status == DifferentialIKStatus.kHeldByStation and alpha == 0.0
        np.testing.assert_allclose(velocity, expected_speed * np.eye(6)[0], rtol=0,
                                   atol=1e-15)
        np.testing.assert_allclose(position, q_station + PERIOD * velocity, rtol=0,
                                   atol=1e-15)
        # The station makes the same step (its supervisor brakes by the same law).
        q_station, v_station = position.copy(), velocity.copy()
    # 0.02 rad + 4 ms × (0.14 + 0.08 + 0.02) rad/s from Q_GENERIC on joint 1.
    assert position[0] - Q_GENERIC[0] == pytest.approx(0.02 + PERIOD * 0.24, abs=1e-15)
    dik.get_hold_input_port().FixValue(context, [0.0])
    FixInputs(dik, context, np.zeros(6), Q_GENERIC - 0.05)
    Step(dik, context)
    _, position_after, _, status = Outputs(dik, context)
    assert status == DifferentialIKStatus.kSolutionFound
    np.testing.assert_allclose(position_after, q_station, rtol=0, atol=1e-14)


def test_hold_follow_command_needs_the_station_command(robot):
    dik = MakeSystem(robot, hold="follow_command")
    context = dik.CreateDefaultContext()
    dik.SetInitialPositions(context, Q_GENERIC)
    dik.get_hold_input_port().FixValue(context, [1.0])
    FixInputs(dik, context, np.zeros(6), Q_GENERIC)
    with pytest.raises(RuntimeError, match="station_position_command"):
        Step(dik, context)


def test_hold_brake_stops_at_a_position_limit(robot):
    # Braking from 0.1 rad/s 0.1 mrad inside joint 3's upper limit: the first step
    # (0.04 rad/s · 4 ms = 0.16 mrad) would cross it, and the position command is
    # clipped onto the limit; it then stays there.
    dik = MakeSystem(robot, hold="brake")
    context = dik.CreateDefaultContext()
    q = Q_GENERIC.copy()
    q[2] = robot.limits.position_upper[2] - 1e-4
    dik.SetInitialPositions(context, q, velocity_command=0.1 * np.eye(6)[2])
    dik.get_hold_input_port().FixValue(context, [1.0])
    FixInputs(dik, context, np.zeros(6), q)
    for expected_speed in (0.04, 0.0):
        Step(dik, context)
        velocity, position, _, _ = Outputs(dik, context)
        assert velocity[2] == pytest.approx(expected_speed, abs=1e-15)
        assert position[2] == robot.limits.position_upper[2]


def test_non_finite_input_commands_zero_and_holds(robot):
    dik = MakeSystem(robot)
    context = dik.CreateDefaultContext()
    FixInputs(dik, context, np.array([0.0, np.nan, 0.0, 0.01, 0.0, 0.0]), Q_GENERIC)
    dik.SetInitialPositions(context, Q_GENERIC)
    Step(dik, context)
    velocity, position, alpha, status = Outputs(dik, context)
    assert status == DifferentialIKStatus.kInvalidInput
    np.testing.assert_array_equal(velocity, np.zeros(6))
    np.testing.assert_array_equal(position, Q_GENERIC)
    assert alpha == 0.0


def test_free_rotation_about_approach_axis(robot):
    dik = MakeSystem(robot, end_effector_velocity_flag=FREE_ROLL)
    context = dik.CreateDefaultContext()
    V_WE_desired = np.array([0.011, -0.023, 0.017, 0.013, -0.007, 0.019]) * 0.4
    FixInputs(dik, context, V_WE_desired, Q_GENERIC)
    dik.SetInitialPositions(context, Q_GENERIC)
    Step(dik, context)
    velocity, _, alpha, status = Outputs(dik, context)
    assert status == DifferentialIKStatus.kSolutionFound
    R_EW = robot.R_WE(Q_GENERIC).T
    J = robot.J_WE_W(Q_GENERIC)
    V_WE_E = np.concatenate((R_EW @ (J @ velocity)[:3], R_EW @ (J @ velocity)[3:]))
    V_desired_E = np.concatenate((R_EW @ V_WE_desired[:3], R_EW @ V_WE_desired[3:]))
    enforced = np.array(FREE_ROLL)
    # Clarabel's interior point stops at ~1e-8 duality gap: 1e-7·|V| leaves margin.
    np.testing.assert_allclose(V_WE_E[enforced], alpha * V_desired_E[enforced],
                               rtol=0, atol=1e-7 * np.linalg.norm(V_desired_E))
    assert alpha == pytest.approx(1.0, abs=1e-7)
    # The free component is used to pull towards the nominal posture, so the roll rate
    # differs from the one asked for.
    assert abs(V_WE_E[2] - V_desired_E[2]) > 1e-4


def MakeParameters(robot, **kwargs):
    """The parameters MakeSystem's DifferentialIK is made with."""
    return DifferentialIKParameters(6, robot.limits, period=PERIOD,
                                    nominal_positions=HomePositions("irb120"), **kwargs)


def test_backends_agree_on_alpha(robot):
    J = robot.J_WE_W(Q_GENERIC)
    V_WE_desired = np.array([0.3, -0.2, 0.25, 0.1, 0.15, -0.12])
    alphas = {}
    for solver in ("drake", "mathematical_program"):
        parameters = MakeParameters(robot, solver=solver)
        # The solver object alone, on the problem DifferentialIK poses at rest at
        # Q_GENERIC. With all six components enforced J q̇ = αV reads the same in W as
        # in E (both sides rotated by R_EW), so J and V are taken in W.
        v_lower, v_upper = JointVelocityBounds(parameters, Q_GENERIC, PERIOD)
        solution = MakeDifferentialIKSolver(parameters).Solve(
            Q_GENERIC, np.zeros(6), V_WE_desired, J, v_lower, v_upper, PERIOD)
        assert solution.status == DifferentialIKStatus.kSolutionFound
        assert Cosine(J @ solution.velocity, V_WE_desired) == pytest.approx(1, abs=1e-9)
        alphas[solver] = solution.alpha
    # Clarabel's tolerance (~1e-8) bounds the difference.
    assert alphas["drake"] == pytest.approx(alphas["mathematical_program"], abs=1e-6)


def test_parameters_pick_the_solver_without_a_plant(robot):
    # The checks and the choice of back-end need no plant: the parameters alone.
    assert MakeDifferentialIKSolver(MakeParameters(robot)).name == "drake"
    free_roll = MakeParameters(robot, end_effector_velocity_flag=FREE_ROLL)
    assert free_roll.backend == "mathematical_program"
    assert MakeDifferentialIKSolver(free_roll).name == "mathematical_program"
    assert MakeSystem(robot).get_parameters().backend == MakeSystem(robot).solver()
    with pytest.raises(ValueError, match="solver 'osqp'"):
        MakeParameters(robot, solver="osqp")
    # Frozen, arrays included: a solver holds on to them.
    with pytest.raises(ValueError, match="read-only"):
        MakeParameters(robot).velocity_limit[0] = 1.0


def test_bad_configuration_raises(robot):
    limits = robot.limits
    swapped = dataclasses.replace(
        limits, position_lower=np.where(np.arange(6) == 2, 2.0, limits.position_lower))
    with pytest.raises(ValueError, match=r"position_lower\[2\]"):
        DifferentialIK(robot.plant, robot.frame_E, swapped)
    no_speed = dataclasses.replace(
        limits, velocity=np.where(np.arange(6) == 4, 0.0, limits.velocity))
    with pytest.raises(ValueError, match=r"velocity\[4\]"):
        DifferentialIK(robot.plant, robot.frame_E, no_speed)
    with pytest.raises(ValueError, match="period"):
        DifferentialIK(robot.plant, robot.frame_E, limits, period=0.0)
    with pytest.raises(ValueError, match="offset"):
        DifferentialIK(robot.plant, robot.frame_E, limits, period=0.004, offset=0.004)
    with pytest.raises(ValueError, match="end_effector_velocity_flag"):
        DifferentialIK(robot.plant, robot.frame_E, limits,
                       end_effector_velocity_flag=(True,) * 5)
    with pytest.raises(ValueError, match="solver"):
        DifferentialIK(robot.plant, robot.frame_E, limits, solver="osqp")
    dik = MakeSystem(robot)
    context = dik.CreateDefaultContext()
    outside = Q_GENERIC.copy()
    outside[3] = limits.position_upper[3] + 0.1
    with pytest.raises(ValueError, match="joint 3"):
        dik.SetInitialPositions(context, outside)
    with pytest.raises(ValueError, match=r"velocity_command\[1\]"):
        dik.SetInitialPositions(context, Q_GENERIC,
                                velocity_command=np.eye(6)[1] * 100.0)


def test_free_roll_without_nominal_posture_is_minimum_norm(robot):
    dik = DifferentialIK(robot.plant, robot.frame_E, robot.limits, period=PERIOD,
                         end_effector_velocity_flag=FREE_ROLL)
    context = dik.CreateDefaultContext()
    V_WE_desired = np.array([0.011, -0.023, 0.017, 0.013, -0.007, 0.019]) * 0.4
    FixInputs(dik, context, V_WE_desired, Q_GENERIC)
    dik.SetInitialPositions(context, Q_GENERIC)
    Step(dik, context)
    velocity, _, alpha, status = Outputs(dik, context)
    assert status == DifferentialIKStatus.kSolutionFound
    # No pull: the null-space component of q̇ is zero, so q̇ is the minimum-norm
    # solution J⁺V of the five enforced rows (expressed in E).
    R_EW = robot.R_WE(Q_GENERIC).T
    J = robot.J_WE_W(Q_GENERIC)
    J_E = np.vstack((R_EW @ J[:3], R_EW @ J[3:]))[np.array(FREE_ROLL)]
    V_E = np.concatenate((R_EW @ V_WE_desired[:3], R_EW @ V_WE_desired[3:]))[
        np.array(FREE_ROLL)]
    # Clarabel's ~1e-8 relative tolerance on a q̇ of ~0.05 rad/s.
    np.testing.assert_allclose(velocity, np.linalg.pinv(J_E) @ V_E, rtol=0, atol=1e-8)
    assert alpha == pytest.approx(1.0, abs=1e-7)


def test_a_hold_after_a_long_gap_brakes_over_the_whole_gap_as_the_supervisor(robot):
    # The EGM station's profile: the diff IK integrates every cycle of a gap up to the
    # abort. After 13 missed cycles (a 56 ms stall) the supervisor holds and brakes its
    # command over the 14 periods since its last one (BrakeStep with h = 14 T); the diff
    # IK must brake by the same step, or the two stop apart and the hold never resumes
    # (it did, when the diff IK capped the step at 11 periods: joint 6 at 1.2 rad/s
    # stopped ~5 mrad from the supervisor's command, beyond the 1 mrad to resume).
    from drake_pathfollow.control.braking import BrakeStep
    from drake_pathfollow.scenario import EgmStation, LoadScenario, ScenarioReplace
    from drake_pathfollow.station.profile import StationProfileOf

    profile = StationProfileOf(ScenarioReplace(LoadScenario(data="{}"),
                                               station=EgmStation()))
    dik = MakeSystem(robot, hold=profile.hold, max_step_periods=profile.max_step_periods)
    context = dik.CreateDefaultContext()
    v_previous = np.array([0.2, -0.03, 0.1, -0.3, 0.05, 1.2])
    dik.SetInitialPositions(context, Q_GENERIC, velocity_command=v_previous)
    FixInputs(dik, context, np.zeros(6), Q_GENERIC)
    dik.get_hold_input_port().FixValue(context, [0.0])
    Step(dik, context)  # an update at t = 0: the last before the gap
    _, q_before, _, _ = Outputs(dik, context)
    v_before = dik.get_velocity_command_output_port().Eval(context).copy()
    gap = 14
    context.SetTime(gap * PERIOD)
    dik.get_hold_input_port().FixValue(context, [1.0])
    # The station's command as the hold begins: the last one it was sent.
    dik.get_station_position_command_input_port().FixValue(context, q_before)
    dik.get_station_velocity_command_input_port().FixValue(context, v_before)
    Step(dik, context)
    velocity, position, _, status = Outputs(dik, context)
    q_expected, v_expected = BrakeStep(q_before, v_before, robot.limits.acceleration,
                                       gap * PERIOD)
    assert status == DifferentialIKStatus.kHeldByStation
    np.testing.assert_allclose(velocity, v_expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(position, q_expected, rtol=0, atol=1e-15)
