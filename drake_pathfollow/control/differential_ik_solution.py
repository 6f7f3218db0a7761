"""What one differential IK solve returns: a joint velocity, its speed scaling α and a
status code (DESIGN.md §5).

The codes are those the ``DifferentialIK`` system puts on its ``status`` port and the run
logs record; they live here, with the solvers that produce them, so that the maths
needs no Drake system.
"""

import enum
from dataclasses import dataclass

import numpy as np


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
