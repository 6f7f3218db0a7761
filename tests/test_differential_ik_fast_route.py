"""The differential IK's closed-form route (issue #13) against the general route.

The common tick (all six twist components, Drake's back-end) is answered by
WellConditionedStep on J and V in W, with the velocity box from StepLimitsInFloats and no
SVD. These tests hold it to what the general route (the SVD's decision, then Drake's LP or
its closed form, in E) answers: the same conditioning decision in every case, the same
bounds to the bit, the same velocity to round-off, and the same system outputs, with no
Python left in the output ports.
"""

import sys

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable

# The new names (StepLimitsInFloats, WellConditionedStep) are read off their modules
# where they are used, so that each test fails on its own on code without them.
import drake_pathfollow.control.differential_ik_bounds as bounds
import drake_pathfollow.control.differential_ik_solvers as solvers
from drake_pathfollow.control.differential_ik_bounds import (
    JointVelocityBounds,
    StepLimits,
)
from drake_pathfollow.control.differential_ik_parameters import DifferentialIKParameters
from drake_pathfollow.control.differential_ik_solvers import (
    CLOSED_FORM_MIN_INVERSE_CONDITION,
    ClosestTwistSolver,
    DifferentialIKSolverWithFallback,
    DrakeDifferentialIKSolver,
    MaximumScalingStep,
)
from drake_pathfollow.models import (
    GetRobotLimits,
    HomePositions,
    MakeRobotPlant,
    TcpFrame,
)
from drake_pathfollow.systems.differential_ik import (
    DifferentialIK,
    DifferentialIKStatus,
)

PERIOD = 0.004
EPS = np.finfo(float).eps
# ‖J‖_F ≤ √6 σ_max and ‖J⁻¹‖_F ≤ √6 / σ_min, so ‖J‖_F‖J⁻¹‖_F ≤ 6 cond(J): the cheap test
# (‖J‖_F‖J⁻¹‖_F < 1 / (2 × 1e-10)) certainly accepts a J with cond(J) below 1/(12e-10),
# i.e. σ_min/σ_max above 1.2e-9; 1 % over that leaves the round-off of the test.
SURELY_ACCEPTED_INVERSE_CONDITION = 12 * CLOSED_FORM_MIN_INVERSE_CONDITION * 1.01
# As tests/test_loop_timing.py: the closed form against Drake's LP, cond(J) ≤ 1e3, agree
# to cond·ε·|q̇|·n ≈ 1e3 · 2.2e-16 · 10 rad/s · 6 ≈ 1.3e-11 rad/s; ten times that. α is
# |q̇|/|J⁻¹V| for the same vertex: the same relative round-off, cond·ε·n ≈ 1.3e-12, × 10.
MAX_CONDITION = 1e3
VELOCITY_TOLERANCE = 1.3e-10
ALPHA_TOLERANCE = 1.3e-11
# Tool turn rate above which the system solves again at the step's midpoint, rad/s
# (differential_ik._MIDPOINT_TURN_RATE).
MIDPOINT_TURN_RATE = 0.05


def BackwardStableTolerance(condition, w):
    """Two backward-stable solves of one system agree to ~cond·ε·n·|w|; ten times that."""
    return 10 * condition * EPS * 6 * max(float(np.abs(w).max()), 1e-3)


@pytest.fixture(scope="module")
def robot():
    plant = MakeRobotPlant("irb120", "sanding_tool")
    limits = GetRobotLimits(plant, plant.GetJointByName("joint_1").model_instance())
    return plant, TcpFrame(plant), limits, plant.CreateDefaultContext()


def Parameters(limits, **kwargs):
    return DifferentialIKParameters(num_joints=6, limits=limits, period=PERIOD,
                                    nominal_positions=HomePositions("irb120"), **kwargs)


def JacobianAndRotation(robot, q):
    """J_WE_W and R_WE at q, from the test's own context."""
    plant, frame_E, _, context = robot
    plant.SetPositions(context, q)
    world = plant.world_frame()
    J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame_E,
                                          np.zeros(3), world, world)
    return J, frame_E.CalcRotationMatrixInWorld(context).matrix()


def InE(R_WE, J_W, V_W):
    """J and V with their rows expressed in E, as the general route builds them."""
    R_EW = R_WE.T
    return (np.vstack((R_EW @ J_W[:3], R_EW @ J_W[3:])),
            np.concatenate((R_EW @ V_W[:3], R_EW @ V_W[3:])))


def SvdAccepts(J):
    """DrakeDifferentialIKSolver's decision, as it makes it."""
    singular_values = np.linalg.svd(J, compute_uv=False)
    return singular_values[-1] > CLOSED_FORM_MIN_INVERSE_CONDITION * singular_values[0]


def RandomCase(rng, limits, J, turn_rate=None):
    """q̇ up to twice the limits (or scaled to turn the tool at ``turn_rate``), a
    previous command up to 1.1 a·h from it, V = J q̇ (now and then no twist): some steps
    at full speed, some scaled, some with no α."""
    v_target = rng.uniform(-1, 1, 6) * limits.velocity * rng.choice([0.3, 2.0])
    if turn_rate is not None:
        v_target *= turn_rate / np.linalg.norm(J[:3] @ v_target)
    V = J @ v_target if rng.random() > 0.1 else np.zeros(6)
    v_previous = np.clip(
        v_target + rng.uniform(-1.1, 1.1, 6) * limits.acceleration * PERIOD,
        -limits.velocity, limits.velocity)
    return V, v_previous


def test_step_limits_in_floats_are_the_numpy_bounds_to_the_bit(robot):
    _, _, limits, _ = robot
    rng = np.random.default_rng(7)
    lower, upper = limits.position_lower, limits.position_upper
    a, v_max = limits.acceleration, limits.velocity
    for brake in (True, False):
        parameters = Parameters(limits, brake_before_position_limits=brake)
        floats = bounds.StepLimitsInFloats(parameters)
        for case in range(600):
            h = PERIOD * rng.choice([1, 1, 2, 3])
            q = lower + (upper - lower) * rng.uniform(0.0, 1.0, 6)
            # Distances from a limit around where the braking bound meets the velocity
            # limit, (v + a·h/2)²/(2a) (where StepLimitsInFloats stops computing it),
            # on both sides by 1e-15..1e-3 relative, at the limit, and 0.
            near = (v_max + 0.5 * a * h) ** 2 / (2 * a)
            offset = near * (1 + rng.choice([-1, 1], 6) * 10.0 ** rng.uniform(-15, -3, 6))
            pick = rng.random(6)
            q = np.where(pick < 0.2, upper - offset, q)
            q = np.where((pick >= 0.2) & (pick < 0.4), lower + offset, q)
            q = np.where((pick >= 0.4) & (pick < 0.45), upper, q)
            q = np.where((pick >= 0.45) & (pick < 0.5), lower, q)
            q = np.clip(q, lower, upper)
            v = rng.uniform(-1, 1, 6) * v_max
            expected = StepLimits(parameters, q, v, *JointVelocityBounds(parameters, q, h),
                                  h)
            got = floats(q.tolist(), v.tolist(), h)
            for side, want, have in zip(("lower", "upper"), expected, got):
                assert np.array_equal(np.array(have), want), (
                    f"case {case} ({side}, brake={brake}, h={h}): {have} != {want}")


def test_the_cheap_conditioning_test_decides_as_the_svd_at_the_threshold():
    """Matrices of prescribed conditioning around 1e-10 (the SVD's threshold) and 2e-10
    (the cheap test's): wherever the cheap test takes a J, the SVD takes it too, and its
    step is the closed form the SVD route computes; well above, the cheap test takes it."""
    rng = np.random.default_rng(11)
    n = 6
    lower, upper = [-10.0] * n, [10.0] * n
    step = solvers.WellConditionedStep(n)
    inverse_conditions = np.concatenate((
        np.logspace(-12, -6, 120),
        1e-10 * (1 + np.array([-1e-3, -1e-9, 0.0, 1e-9, 1e-3])),
        2e-10 * (1 + np.array([-1e-3, -1e-9, 0.0, 1e-9, 1e-3])),
        SURELY_ACCEPTED_INVERSE_CONDITION * np.array([1.0, 1.5, 3.0])))
    taken = refused = 0
    for inverse_condition in inverse_conditions:
        for _ in range(4):
            U, _ = np.linalg.qr(rng.normal(size=(n, n)))
            W, _ = np.linalg.qr(rng.normal(size=(n, n)))
            sigma = np.sort(np.logspace(0, np.log10(inverse_condition), n)
                            * rng.uniform(0.5, 2.0))[::-1]
            # Column-major, as Drake returns J.
            J = np.asfortranarray(U @ np.diag(sigma) @ W.T)
            w = rng.uniform(-1, 1, n)
            V = J @ w
            answer = step(J, V, lower, upper)
            if answer is None:
                refused += 1
                assert inverse_condition < SURELY_ACCEPTED_INVERSE_CONDITION, (
                    f"σ_min/σ_max = {inverse_condition:.3g}: refused")
                continue
            taken += 1
            assert SvdAccepts(J), (
                f"σ_min/σ_max = {inverse_condition:.3g}: taken, the SVD refuses it")
            velocity, alpha = answer
            reference = MaximumScalingStep(J, V, np.array(lower), np.array(upper))
            assert reference is not None
            np.testing.assert_allclose(
                velocity, reference[0], rtol=0,
                atol=BackwardStableTolerance(1 / inverse_condition, reference[0]))
            assert alpha == reference[1] == 1.0
    assert taken >= 100 and refused >= 100, (taken, refused)
    # Singular (an exactly zero pivot) and not finite: for the general route.
    singular = np.asfortranarray(np.diag([1.0, 1.0, 1.0, 1.0, 1.0, 0.0]))
    assert step(singular, np.ones(n), lower, upper) is None
    assert step(np.asfortranarray(np.full((n, n), np.nan)), np.ones(n), lower,
                upper) is None
    # Perfectly conditioned, but J⁻¹V overflows (1e300 / 1e-10): refused, not NaN.
    assert step(np.asfortranarray(1e-10 * np.eye(n)), np.full(n, 1e300), lower,
                upper) is None


def test_the_cheap_test_on_the_robot_decides_as_the_svd(robot):
    """Poses at and near the wrist singularity (q5 → 0) and random ones: the cheap test
    on J in W never takes a J the SVD on J in E refuses, and takes every J well inside;
    what it takes is the general route's step (the closed form on J and V in E)."""
    _, _, limits, _ = robot
    parameters = Parameters(limits)
    floats = bounds.StepLimitsInFloats(parameters)
    step = solvers.WellConditionedStep(6)
    general = DrakeDifferentialIKSolver(parameters)
    rng = np.random.default_rng(5)
    lower, upper = limits.position_lower, limits.position_upper
    counts = {"taken": 0, "refused": 0}
    for case in range(500):
        q = lower + (upper - lower) * rng.uniform(0.02, 0.98, 6)
        if case % 2:
            q[4] = rng.choice([0.0, 1e-14, 1e-12, 1e-10, 1e-8, 1e-6, 1e-3]) * rng.choice(
                [-1, 1])
        J_W, R_WE = JacobianAndRotation(robot, q)
        V_W, v_previous = RandomCase(rng, limits, J_W)
        J_E, V_E = InE(R_WE, J_W, V_W)
        box = floats(q.tolist(), v_previous.tolist(), PERIOD)
        answer = step(J_W, V_W, *box)
        singular_values = np.linalg.svd(J_E, compute_uv=False)
        inverse_condition = singular_values[-1] / singular_values[0]
        if answer is None:
            counts["refused"] += 1
            # Refused: inconclusive (near the singularity), or no α fits.
            if inverse_condition >= SURELY_ACCEPTED_INVERSE_CONDITION:
                assert MaximumScalingStep(J_E, V_E, *map(np.array, box)) is None, (
                    f"case {case}: well conditioned with a step, refused")
            continue
        counts["taken"] += 1
        assert SvdAccepts(J_E), f"case {case}: taken, the SVD on J_E refuses it"
        v_lower, v_upper = JointVelocityBounds(parameters, q, PERIOD)
        reference = general.Solve(q, v_previous, V_E, J_E, v_lower, v_upper, PERIOD)
        assert reference is not None, f"case {case}: taken, the general route has none"
        np.testing.assert_allclose(
            answer[0], reference.velocity, rtol=0,
            atol=BackwardStableTolerance(1 / inverse_condition, reference.velocity))
        assert answer[1] == pytest.approx(
            reference.alpha, abs=BackwardStableTolerance(1 / inverse_condition, 1.0))
    assert min(counts.values()) >= 50, counts


def ReferenceTick(robot, parameters, reference, q_command, v_previous, V_W, q_measured):
    """Today's tick written out: the general route (Drake's LP, the closest-twist
    fallback, braking) in E, at the command, the measurement or, when the tool turns,
    again at the step's midpoint. Returns the solution and whether every solve made
    was found."""
    h = PERIOD
    v_lower, v_upper = JointVelocityBounds(parameters, q_command, h)

    def Solve(q_jacobian):
        J_W, R_WE = JacobianAndRotation(robot, q_jacobian)
        J_E, V_E = InE(R_WE, J_W, V_W)
        return reference.Solve(q_command, v_previous, V_E, J_E, v_lower, v_upper, h)

    q_jacobian = q_measured if parameters.jacobian_at == "measured" else q_command
    solution = Solve(q_jacobian)
    found = solution.status == DifferentialIKStatus.kSolutionFound
    if (parameters.jacobian_at == "midpoint" and found
            and float(V_W[:3] @ V_W[:3]) > MIDPOINT_TURN_RATE ** 2):
        midpoint = Solve(q_command + 0.5 * h * solution.velocity)
        found = midpoint.status == DifferentialIKStatus.kSolutionFound
        if found:
            solution = midpoint
    return solution, found


@pytest.mark.parametrize("jacobian_at", ["command", "midpoint", "measured"])
def test_the_tick_is_drakes_qp_without_an_svd(robot, jacobian_at, monkeypatch):
    """The system's tick against the general route with Drake's own LP, on random
    well-conditioned poses: the same outputs, and where every solve is found well
    inside the conditioning threshold, neither an SVD nor Drake's LP is computed."""
    plant, frame_E, limits, _ = robot
    dik = DifferentialIK(plant, frame_E, limits, period=PERIOD,
                         nominal_positions=HomePositions("irb120"),
                         jacobian_at=jacobian_at)
    parameters = dik.get_parameters()
    reference = DifferentialIKSolverWithFallback(
        DrakeDifferentialIKSolver(parameters, closed_form=False),
        ClosestTwistSolver(parameters), parameters.maximum_scaling_to_report_stuck,
        parameters.acceleration_limit)
    calls = {"svd": 0, "lp": 0}
    counting = {"on": False}
    svd, lp = np.linalg.svd, solvers.DoDifferentialInverseKinematics

    def CountedSvd(*args, **kwargs):
        calls["svd"] += counting["on"]
        return svd(*args, **kwargs)

    def CountedLp(*args, **kwargs):
        calls["lp"] += counting["on"]
        return lp(*args, **kwargs)

    monkeypatch.setattr(np.linalg, "svd", CountedSvd)
    monkeypatch.setattr(solvers, "DoDifferentialInverseKinematics", CountedLp)
    context = dik.CreateDefaultContext()
    rng = np.random.default_rng(13)
    lower, upper = limits.position_lower, limits.position_upper
    outcomes = {"closed form": 0, "other": 0}
    for case in range(150):
        q_command = lower + (upper - lower) * rng.uniform(0.02, 0.98, 6)
        J_W, _ = JacobianAndRotation(robot, q_command)
        singular_values = svd(J_W, compute_uv=False)
        if singular_values[0] > MAX_CONDITION * singular_values[-1]:
            continue
        # Half the cases turn the tool faster than the midpoint threshold, half slower.
        V_W, v_previous = RandomCase(rng, limits, J_W, turn_rate=(
            3.0 if case % 2 else 0.5) * MIDPOINT_TURN_RATE)
        q_measured = np.clip(q_command + rng.uniform(-2e-3, 2e-3, 6), lower, upper)
        expected, all_found = ReferenceTick(robot, parameters, reference, q_command,
                                            v_previous, V_W, q_measured)
        dik.get_V_WE_desired_input_port().FixValue(context, V_W)
        dik.get_position_measured_input_port().FixValue(context, q_measured)
        dik.SetInitialPositions(context, q_command, velocity_command=v_previous)
        calls.update(svd=0, lp=0)
        counting["on"] = True
        context.get_mutable_discrete_state().SetFrom(
            dik.EvalUniquePeriodicDiscreteUpdate(context))
        counting["on"] = False
        velocity = dik.get_velocity_command_output_port().Eval(context)
        position = dik.get_position_command_output_port().Eval(context)
        alpha = dik.get_alpha_output_port().Eval(context)[0]
        status = int(dik.get_status_output_port().Eval(context)[0])
        assert status == expected.status, f"case {case}: {status} != {expected.status}"
        np.testing.assert_allclose(velocity, expected.velocity, rtol=0,
                                   atol=VELOCITY_TOLERANCE, err_msg=f"case {case}")
        assert alpha == pytest.approx(expected.alpha, abs=ALPHA_TOLERANCE), f"case {case}"
        np.testing.assert_allclose(
            position, np.clip(q_command + PERIOD * expected.velocity, lower, upper),
            rtol=0, atol=PERIOD * VELOCITY_TOLERANCE)
        if all_found:
            outcomes["closed form"] += 1
            assert calls == {"svd": 0, "lp": 0}, (
                f"case {case}: the tick computed {calls} on a well-conditioned J")
        else:
            outcomes["other"] += 1
    assert outcomes["closed form"] >= 40 and outcomes["other"] >= 5, outcomes


def test_outputs_are_the_state_without_python(robot):
    """velocity_command, position_command, alpha and status are state output ports:
    evaluating them runs no Python."""
    plant, frame_E, limits, _ = robot
    dik = DifferentialIK(plant, frame_E, limits, period=PERIOD,
                         nominal_positions=HomePositions("irb120"))
    context = dik.CreateDefaultContext()
    q = HomePositions("irb120")
    dik.SetInitialPositions(context, q, velocity_command=0.1 * limits.velocity)
    python_calls = []

    def Profile(frame, event, arg):
        if event == "call":
            python_calls.append(frame.f_code.co_name)

    ports = [dik.get_velocity_command_output_port(), dik.get_position_command_output_port(),
             dik.get_alpha_output_port(), dik.get_status_output_port()]
    sys.setprofile(Profile)
    try:
        values = [port.Eval(context) for port in ports]
    finally:
        sys.setprofile(None)
    assert [name for name in python_calls if name.startswith("_Calc")] == [], python_calls
    np.testing.assert_array_equal(values[0], 0.1 * limits.velocity)
    np.testing.assert_array_equal(values[1], q)
    assert (values[2][0], values[3][0]) == (1.0, float(DifferentialIKStatus.kSolutionFound))
