"""The solver back-ends of the differential IK, behind one interface (DESIGN.md §5).

Each back-end answers one question for one step: given the Jacobian J of the enforced
twist components (rows in E, see ``DifferentialIK``), the twist V asked for, the position
command, the previous velocity command and the joint velocity bounds, which joint
velocity q̇ to command. Three exist:

- :class:`DrakeDifferentialIKSolver`: Drake's ``DoDifferentialInverseKinematics`` (the
  QP max α s.t. J q̇ = α V, 0 ≤ α ≤ 1, limits; α reconstructed from J q̇), whose LP for
  a square, well-conditioned J is solved in closed form (:func:`MaximumScalingStep`);
- :class:`MathematicalProgramDifferentialIKSolver`: the same QP built here and solved by
  Clarabel, α a decision variable;
- :class:`ClosestTwistSolver`: the fallback when no velocity keeps V's direction, the
  velocity within the limits whose twist is closest to V.

:func:`MakeDifferentialIKSolver` builds what a ``DifferentialIK`` uses: the back-end
named by its parameters inside :class:`DifferentialIKSolverWithFallback`, which reports
a small α as stuck, tries the closest twist and otherwise brakes. The maths is here,
apart from the Drake system, so that tests and benchmarks can call it directly.

:class:`WellConditionedStep` is the control tick's short cut through the common case: a
square J that passes the conditioning test by a margin, decided without its SVD, and
the closed-form optimum (what ``DrakeDifferentialIKSolver`` returns there).
"""

# ruff: noqa: PLR1730 — the control tick's float code compares instead of
# calling max() and min(): the same values, a third of the cost.

import math
from typing import Protocol

import numpy as np
from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsParameters,
    DifferentialInverseKinematicsStatus,
    DoDifferentialInverseKinematics,
)
from pydrake.solvers import ClarabelSolver, MathematicalProgram
from scipy.linalg.lapack import dgesv

from drake_pathfollow.control.differential_ik_bounds import (
    BrakingVelocity,
    StepBounds,
    StepLimits,
)
from drake_pathfollow.control.differential_ik_solution import (
    DifferentialIKSolution,
    DifferentialIKStatus,
)


class DifferentialIKSolver(Protocol):
    """One back-end. ``Solve`` takes the position command ``q_command``, the previous
    velocity command ``v_previous``, the twist ``V`` and Jacobian ``J`` of the enforced
    components, the velocity bounds (:func:`JointVelocityBounds`) and the step (s), and
    returns the solution, or None when it finds no velocity within the limits."""

    name: str

    def Solve(self, q_command, v_previous, V, J, v_lower, v_upper,
              time_step) -> DifferentialIKSolution | None: ...


def ReconstructAlpha(V, JV):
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
    residual = JV - alpha * V
    # sqrt(r·r): np.linalg.norm's own sum, without its dispatch.
    if math.sqrt(float(residual @ residual)) > 1e-6 * math.sqrt(V_norm_squared):
        return None
    return min(max(alpha, 0.0), 1.0)


def ProjectedAlpha(V, JV):
    """The projection of the twist J q̇ on V over |V|², clipped to [0, 1] (1 if V = 0)."""
    norm2 = float(V @ V)
    return 1.0 if norm2 == 0 else min(max(float(V @ JV) / norm2, 0.0), 1.0)


# J is solved in closed form (MaximumScalingStep) only when σ_min(J) > this × σ_max(J):
# far above the rank threshold of Drake's FullPivLU (~1e-15 relative), so that Drake
# too would see a full-rank J there and solve the same LP; nearer a singularity the
# choice between its LP and its null-space QP is left to Drake.
CLOSED_FORM_MIN_INVERSE_CONDITION = 1e-10


# How far a joint velocity bound may be crossed, rad/s, where round-off leaves a step
# no solution that exact arithmetic has (the braking bound at its invariant meets the
# acceleration bound exactly, and their computed values cross by ~1e-14): 100 × the
# round-off of bounds made of speeds of ~10 rad/s, and far inside the feasibility
# tolerance (1e-7) of the CLP solve Drake made of the same problem.
BOUND_ROUND_OFF = 1e-12


def _LargestScaling(w, lower, upper, tolerance):
    # The largest α in [0, 1] with lower − tolerance ≤ α w ≤ upper + tolerance, or None.
    # (Comparisons rather than max()/min(): the same values, ties included, at a third
    # of the cost; it runs twice per control tick.)
    alpha_min, alpha_max = 0.0, 1.0
    for w_i, lower_i, upper_i in zip(w, lower, upper):
        if tolerance:
            lower_i, upper_i = lower_i - tolerance, upper_i + tolerance
        if w_i > 0.0:
            bound = lower_i / w_i
            if bound > alpha_min:
                alpha_min = bound
            bound = upper_i / w_i
            if bound < alpha_max:
                alpha_max = bound
        elif w_i < 0.0:
            bound = upper_i / w_i
            if bound > alpha_min:
                alpha_min = bound
            bound = lower_i / w_i
            if bound < alpha_max:
                alpha_max = bound
        elif not lower_i <= 0.0 <= upper_i:
            return None
    return alpha_max if alpha_min <= alpha_max else None


def MaximumScalingStep(J, V, lower, upper):
    """The optimum of the LP max α s.t. J q̇ = α V, 0 ≤ α ≤ 1, lower ≤ q̇ ≤ upper, for an
    invertible J: q̇ = α* w with w = J⁻¹ V and α* the largest α in [0, 1] that keeps
    every joint within its bounds. Returns (q̇, α*), or None when no α in [0, 1] does,
    even with the bounds widened by BOUND_ROUND_OFF (tried only when the exact ones
    leave none; ``lower`` may then exceed ``upper`` by round-off).

    It is the problem Drake's DoDifferentialInverseKinematics gives CLP when J is square
    and of full rank (no null space, so no centering cost); here it costs a linear solve
    and a pass over the joints instead of building and solving a program."""
    w = np.linalg.solve(J, V)
    w_list, lower, upper = w.tolist(), lower.tolist(), upper.tolist()
    alpha = _LargestScaling(w_list, lower, upper, 0.0)
    if alpha is None:
        alpha = _LargestScaling(w_list, lower, upper, BOUND_ROUND_OFF)
    return None if alpha is None else (alpha * w, alpha)


# WellConditionedStep takes J as well conditioned when ‖J‖_F²·‖J⁻¹‖_F² is below this: with
# σ_max ≤ ‖J‖_F and 1/σ_min ≤ ‖J⁻¹‖_F (up to the inverse's round-off, below), that
# leaves σ_min/σ_max > 2 × CLOSED_FORM_MIN_INVERSE_CONDITION, twice the SVD's threshold.
_FROBENIUS_CONDITION_SQUARED = (0.5 / CLOSED_FORM_MIN_INVERSE_CONDITION) ** 2


class WellConditionedStep:
    """``MaximumScalingStep`` for a J that certainly passes DrakeDifferentialIKSolver's
    conditioning test (σ_min > CLOSED_FORM_MIN_INVERSE_CONDITION · σ_max), with that
    test decided without the SVD.

    One LAPACK solve gives w = J⁻¹V and J⁻¹ together (the right-hand sides [V | I]), and
    ‖J‖_F · ‖J⁻¹‖_F ≥ σ_max / σ_min bounds the condition number from above. When the
    bound is below half the SVD's threshold (‖J‖_F‖X‖_F < 1/2e-10, X the computed
    J⁻¹), the SVD accepts J too. Round-off cannot undo that: each column of X solves
    (J + ΔJᵢ) xᵢ = eᵢ with ‖ΔJᵢ‖ ≤ √6·γ₁₈·(1 + 2(n² − n)ρ)·√6‖J‖ ≈ 2.3e-11‖J‖ in the
    worst case (Higham, LU with partial pivoting, growth ρ ≤ 2ⁿ⁻¹; n = 6 here, and
    n = 7 still leaves ‖R‖ < 0.45 inside the margin), so
    J X = I − R with ‖R‖ ≤ 2.3e-11·‖J‖‖X‖_F < 0.12, 1/σ_min ≤ ‖X‖_F/(1 − ‖R‖) and
    σ_min/σ_max > 1.77e-10; the SVD's own error in σ_min, ~6ε·σ_max, leaves it above
    1e-10. Anywhere else (near a singularity, an exactly singular J, NaN) the test is
    inconclusive and the caller takes the general route, which decides with the SVD
    as before: the decision is the SVD's in every case.

    Calling it returns (q̇, α) as MaximumScalingStep would, or None when the cheap test
    is inconclusive or no α in [0, 1] fits (the general route then answers, including
    its fallbacks). ``lower`` and ``upper`` are lists (:class:`StepLimitsInFloats`).
    """

    def __init__(self, num_joints: int):
        # [V | I]: column 0 is overwritten with V at each call (LAPACK works on a copy).
        self._rhs = np.hstack((np.zeros((num_joints, 1)), np.eye(num_joints)))

    def __call__(self, J, V, lower, upper):
        self._rhs[:, 0] = V
        return self.WithTheSameTwist(J, lower, upper)

    def WithTheSameTwist(self, J, lower, upper):
        """The step for another J and box with the V of the last call (a midpoint)."""
        _, _, solution, info = dgesv(J, self._rhs)
        if info != 0:
            # An exactly zero pivot (info > 0): singular, for the SVD route to report.
            return None
        # ‖·‖_F² as dot products of flat views in memory order (no copy); LAPACK's
        # solution is column-major, so its first n entries are w's.
        J_flat, inverse_flat = J.ravel(order="K"), solution.ravel(order="K")[len(J):]
        # `not <` also sends NaN (an overflowed inverse) to the general route.
        if not (np.dot(J_flat, J_flat) * np.dot(inverse_flat, inverse_flat)
                < _FROBENIUS_CONDITION_SQUARED):
            return None
        w = solution[:, 0]
        w_list = w.tolist()
        if not math.isfinite(sum(w_list)):
            # A finite V so large that J⁻¹V overflows: the general route refuses it.
            return None
        alpha = _LargestScaling(w_list, lower, upper, 0.0)
        if alpha is None:
            alpha = _LargestScaling(w_list, lower, upper, BOUND_ROUND_OFF)
        if alpha is None:
            return None
        # At full speed (most ticks) w itself: 1.0 * w is w to the bit.
        return (w if alpha == 1.0 else alpha * w), alpha


class DrakeDifferentialIKSolver:
    """``DoDifferentialInverseKinematics`` (CLP's LP when J is square, else OSQP).

    With ``closed_form`` (the default), a square J away from singularities
    (CLOSED_FORM_MIN_INVERSE_CONDITION) is not sent to Drake: its LP has the closed-form
    optimum :func:`MaximumScalingStep`, the same answer to round-off at a fifth of the
    cost (tests/test_loop_timing.py compares them)."""

    name = "drake"

    def __init__(self, parameters, closed_form: bool = True):
        self._parameters = parameters
        self._closed_form = closed_form
        n = parameters.num_joints
        self._time_step = parameters.period
        self._drake_parameters = p = DifferentialInverseKinematicsParameters(n, n)
        p.set_time_step(parameters.period)
        p.set_nominal_joint_position(parameters.nominal)
        p.set_joint_centering_gain(parameters.centering_gain * np.eye(n))
        p.set_joint_position_limits((parameters.position_lower, parameters.position_upper))
        p.set_joint_velocity_limits(
            (-parameters.velocity_limit, parameters.velocity_limit))
        p.set_joint_acceleration_limits(
            (-parameters.acceleration_limit, parameters.acceleration_limit))
        p.set_maximum_scaling_to_report_stuck(parameters.maximum_scaling_to_report_stuck)

    @property
    def closed_form(self) -> bool:
        """Whether a square, well-conditioned J is solved in closed form."""
        return self._closed_form

    def Solve(self, q_command, v_previous, V, J, v_lower, v_upper, time_step):
        if self._closed_form and J.shape[0] == J.shape[1]:
            singular_values = np.linalg.svd(J, compute_uv=False)
            smallest, largest = singular_values[-1], singular_values[0]
            if smallest > CLOSED_FORM_MIN_INVERSE_CONDITION * largest:
                step = MaximumScalingStep(J, V, *StepLimits(
                    self._parameters, q_command, v_previous, v_lower, v_upper, time_step))
                if step is None:
                    return None
                return DifferentialIKSolution(step[0], step[1],
                                              DifferentialIKStatus.kSolutionFound)
        # Drake takes the step from its parameters; set only on a change (skipped
        # cycles), the common case is one period every tick.
        if time_step != self._time_step:
            self._time_step = time_step
            self._drake_parameters.set_time_step(time_step)
        # The braking bound moves with the position command: new limits every step.
        self._drake_parameters.set_joint_velocity_limits((v_lower, v_upper))
        result = DoDifferentialInverseKinematics(
            q_command, v_previous, V, J, self._drake_parameters)
        if result.status == DifferentialInverseKinematicsStatus.kNoSolutionFound:
            return None
        velocity = np.asarray(result.joint_velocities, dtype=float)
        alpha = ReconstructAlpha(V, J @ velocity)
        if alpha is None:
            return None
        return DifferentialIKSolution(velocity, alpha, DifferentialIKStatus.kSolutionFound)


class MathematicalProgramDifferentialIKSolver:
    """Drake's QP built as a MathematicalProgram and solved by Clarabel, with α a
    decision variable: accurate where Drake's OSQP branch leaves the direction."""

    name = "mathematical_program"

    def __init__(self, parameters):
        self._parameters = parameters
        n = parameters.num_joints
        self._K = parameters.centering_gain * np.eye(n)
        self._clarabel = ClarabelSolver()

    def Solve(self, q_command, v_previous, V, J, v_lower, v_upper, time_step):
        parameters = self._parameters
        n = parameters.num_joints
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
            prog.Add2NormSquaredCost(P, P @ self._K @ (parameters.nominal - q_command), v)
        prog.AddLinearEqualityConstraint(
            np.hstack((J, -V.reshape(-1, 1))), np.zeros(J.shape[0]),
            np.concatenate((v, alpha)))
        prog.AddBoundingBoxConstraint(0.0, 1.0, alpha)
        bounds = StepBounds(parameters, q_command, v_previous, v_lower, v_upper, time_step)
        if bounds is None:
            return None
        lower, upper = bounds
        prog.AddBoundingBoxConstraint(lower, upper, v)
        result = self._clarabel.Solve(prog)
        if not result.is_success():
            return None
        alpha_value = min(max(float(result.GetSolution(alpha)[0]), 0.0), 1.0)
        return DifferentialIKSolution(result.GetSolution(v), alpha_value,
                                      DifferentialIKStatus.kSolutionFound)


class ClosestTwistSolver:
    """The velocity within every limit whose twist is closest to V (status
    kClosestWithinLimits, α its projection on V).

    min |W (J q̇ − V)|² + ε |q̇ − q̇_prev|², W weighting the translation rows by
    1 / (0.1 m) so that 1 mm/s counts as much as 0.01 rad/s; ε = 1e-6 only makes the
    answer unique where J is rank deficient."""

    name = "closest"

    def __init__(self, parameters):
        self._parameters = parameters
        self._clarabel = ClarabelSolver()

    def Solve(self, q_command, v_previous, V, J, v_lower, v_upper, time_step):
        parameters = self._parameters
        n = parameters.num_joints
        bounds = StepBounds(parameters, q_command, v_previous, v_lower, v_upper, time_step)
        if bounds is None:
            return None
        lower, upper = bounds
        weights = np.ones(len(V))
        components = np.flatnonzero(parameters.flags)
        weights[components >= 3] = 10.0
        prog = MathematicalProgram()
        v = prog.NewContinuousVariables(n, "v")
        prog.Add2NormSquaredCost(weights[:, None] * J, weights * V, v)
        prog.Add2NormSquaredCost(1e-3 * np.eye(n), 1e-3 * v_previous, v)
        prog.AddBoundingBoxConstraint(lower, upper, v)
        result = self._clarabel.Solve(prog)
        if not result.is_success():
            return None
        velocity = np.clip(result.GetSolution(v), lower, upper)
        return DifferentialIKSolution(velocity, ProjectedAlpha(V, J @ velocity),
                                      DifferentialIKStatus.kClosestWithinLimits)


class DifferentialIKSolverWithFallback:
    """A back-end with the policy around it; ``Solve`` never returns None (nor NaN).

    A velocity that is not finite counts as no solution; α below
    ``maximum_scaling_to_report_stuck`` is kStuck. With no solution the fallback (if
    any) is tried; when it fails too, or the status is kStuck, the command brakes
    (:func:`BrakingVelocity`) and α is 0."""

    def __init__(self, backend, fallback, maximum_scaling_to_report_stuck,
                 acceleration_limit):
        self.backend = backend
        self.fallback = fallback
        self.name = backend.name
        self._stuck_threshold = maximum_scaling_to_report_stuck
        self._acceleration_limit = acceleration_limit

    def Solve(self, q_command, v_previous, V, J, v_lower, v_upper, time_step):
        solution = self.backend.Solve(q_command, v_previous, V, J, v_lower, v_upper,
                                      time_step)
        status = DifferentialIKStatus.kNoSolutionFound
        if solution is not None and np.isfinite(solution.velocity).all():
            status = (DifferentialIKStatus.kStuck
                      if solution.alpha < self._stuck_threshold else solution.status)
        if status == DifferentialIKStatus.kNoSolutionFound and self.fallback is not None:
            closest = self.fallback.Solve(q_command, v_previous, V, J, v_lower, v_upper,
                                          time_step)
            if closest is not None:
                return closest
        if status != DifferentialIKStatus.kSolutionFound:
            return DifferentialIKSolution(
                BrakingVelocity(v_previous, self._acceleration_limit, time_step), 0.0,
                status)
        return DifferentialIKSolution(np.asarray(solution.velocity, dtype=float),
                                      solution.alpha, status)


# The back-ends by the name DifferentialIKParameters.backend holds.
BACKENDS = {
    DrakeDifferentialIKSolver.name: DrakeDifferentialIKSolver,
    MathematicalProgramDifferentialIKSolver.name: MathematicalProgramDifferentialIKSolver,
}


def MakeDifferentialIKSolver(parameters) -> DifferentialIKSolverWithFallback:
    """The solver a DifferentialIK with these DifferentialIKParameters uses: the back-end
    ``parameters.backend`` ("auto" resolved), with the closest twist as its fallback
    when ``parameters.fallback == "closest"``."""
    fallback = ClosestTwistSolver(parameters) if parameters.fallback == "closest" else None
    return DifferentialIKSolverWithFallback(
        BACKENDS[parameters.backend](parameters), fallback,
        parameters.maximum_scaling_to_report_stuck, parameters.acceleration_limit)
