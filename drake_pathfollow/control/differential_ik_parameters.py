"""The configuration of the differential IK, checked once (DESIGN.md §5).

:class:`DifferentialIKParameters` is everything the ``DifferentialIK`` system takes
besides its plant and TCP frame: the update period, the joint limits, the null-space pull,
which twist components are enforced, the solver back-end and what to do when it fails or
the station holds the arm. As Drake's ``DifferentialInverseKinematicsParameters`` does, one
object carries the limits and gains to the solvers; unlike it, every value is checked when
the object is made, so that a bad configuration fails where it is written, with a message
naming the argument (the systems framework would only fail at the first update). The
meaning of each field is documented with the arguments of ``DifferentialIK``.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from drake_pathfollow.control.joint_vectors import CheckJointVector

SOLVER_NAMES = ("auto", "drake", "mathematical_program")
FALLBACKS = ("closest", "brake")
HOLD_MODES = ("follow_measurement", "brake", "follow_command")
JACOBIAN_AT = ("command", "midpoint", "measured")


def _ReadOnly(array):
    # The parameters are frozen; so are the arrays they hold (a solver keeps references
    # to them, and a caller editing its RobotLimits afterwards must not move them).
    array = np.array(array)
    array.flags.writeable = False
    return array


@dataclass(frozen=True, eq=False)
class DifferentialIKParameters:
    """The checked configuration of one differential IK (see ``DifferentialIK``'s Args).

    Raises ValueError, naming the argument, for any value out of its range. The checks
    run in the order the arguments are documented, so that the first one wrong is the
    one reported. Besides the arguments it holds their checked forms (the fields after
    ``max_step_periods``), which the system and the solvers read.
    """

    # Joints of the plant (the size of every joint vector below).
    num_joints: int
    # RobotLimits: position_lower, position_upper, velocity, acceleration.
    limits: object
    period: float = 0.004
    nominal_positions: np.ndarray | None = None
    offset: float = 0.0
    end_effector_velocity_flag: tuple = (True,) * 6
    joint_centering_gain: float = 1.0
    # "auto", "drake" or "mathematical_program"; see ``backend`` for the one in use.
    solver: str = "auto"
    maximum_scaling_to_report_stuck: float = 0.01
    brake_before_position_limits: bool = True
    jacobian_at: str = "command"
    fallback: str = "closest"
    hold: str = "follow_measurement"
    max_step_periods: int = 1

    # Checked forms, set by __post_init__.
    position_lower: np.ndarray = field(init=False, repr=False)
    position_upper: np.ndarray = field(init=False, repr=False)
    velocity_limit: np.ndarray = field(init=False, repr=False)
    acceleration_limit: np.ndarray = field(init=False, repr=False)
    # end_effector_velocity_flag as 6 bools.
    flags: np.ndarray = field(init=False, repr=False)
    # The posture the null space is pulled towards and the gain of the pull, K (1/s);
    # without nominal_positions zeros and 0: no pull, minimal null-space motion.
    nominal: np.ndarray = field(init=False, repr=False)
    centering_gain: float = field(init=False, repr=False)
    # The solver back-end in use: "drake" or "mathematical_program" ("auto" resolved).
    backend: str = field(init=False, repr=False)

    def __post_init__(self):
        n = self.num_joints
        period, offset = self.period, self.offset
        if not (period > 0 and math.isfinite(period)):
            raise ValueError(f"period must be > 0 s, got {period}")
        if not (0 <= offset < period):
            raise ValueError(f"offset must be in [0, period), got {offset}")
        if self.fallback not in FALLBACKS:
            raise ValueError(f"fallback '{self.fallback}' is not one of closest, brake")
        if self.hold not in HOLD_MODES:
            raise ValueError(
                f"hold '{self.hold}' is not one of {', '.join(HOLD_MODES)}")
        max_step_periods = self.max_step_periods
        if not (isinstance(max_step_periods, int) and max_step_periods >= 1):
            raise ValueError(f"max_step_periods must be an integer >= 1, got "
                             f"{max_step_periods}")
        if self.jacobian_at not in JACOBIAN_AT:
            raise ValueError(
                f"jacobian_at '{self.jacobian_at}' is not one of command, midpoint, "
                "measured")
        if self.solver not in SOLVER_NAMES:
            raise ValueError(
                f"solver '{self.solver}' is not one of auto, drake, mathematical_program")
        flags = np.asarray(self.end_effector_velocity_flag, dtype=bool).reshape(-1)
        if flags.size != 6:
            raise ValueError(
                f"end_effector_velocity_flag must have 6 entries, got {flags.size}")
        if not flags.any():
            raise ValueError("end_effector_velocity_flag enforces no twist component")
        gain = self.joint_centering_gain
        if not (gain >= 0 and math.isfinite(gain)):
            raise ValueError(f"joint_centering_gain must be >= 0, got {gain}")
        stuck = self.maximum_scaling_to_report_stuck
        if not (0 <= stuck < 1):
            raise ValueError(
                f"maximum_scaling_to_report_stuck must be in [0, 1), got {stuck}")

        limits = self.limits
        lower = CheckJointVector("limits.position_lower", limits.position_lower, n)
        upper = CheckJointVector("limits.position_upper", limits.position_upper, n)
        velocity = CheckJointVector("limits.velocity", limits.velocity, n)
        acceleration = CheckJointVector("limits.acceleration", limits.acceleration, n)
        for i in range(n):
            if not lower[i] < upper[i]:
                raise ValueError(
                    f"limits.position_lower[{i}] ({lower[i]}) must be below "
                    f"limits.position_upper[{i}] ({upper[i]})")
            if not velocity[i] > 0:
                raise ValueError(f"limits.velocity[{i}] must be > 0")
            if not acceleration[i] > 0:
                raise ValueError(f"limits.acceleration[{i}] must be > 0")
        if self.nominal_positions is None:
            nominal, gain = np.zeros(n), 0.0
        else:
            nominal = CheckJointVector("nominal_positions", self.nominal_positions, n)

        # Frozen: the checked forms are written past __setattr__ (the dataclass idiom).
        def Set(name, value):
            object.__setattr__(self, name, value)

        Set("period", float(period))
        Set("offset", float(offset))
        Set("maximum_scaling_to_report_stuck", float(stuck))
        Set("brake_before_position_limits", bool(self.brake_before_position_limits))
        Set("position_lower", _ReadOnly(lower))
        Set("position_upper", _ReadOnly(upper))
        Set("velocity_limit", _ReadOnly(velocity))
        Set("acceleration_limit", _ReadOnly(acceleration))
        Set("flags", _ReadOnly(flags))
        Set("nominal", _ReadOnly(nominal))
        Set("centering_gain", float(gain))
        # Why "auto" picks these: see DifferentialIK's Args (solver) and
        # benchmarks/results/diff_ik.md.
        backend = self.solver
        if backend == "auto":
            backend = "drake" if flags.all() else "mathematical_program"
        Set("backend", backend)
