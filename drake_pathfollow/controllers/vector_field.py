"""A singularity-free guiding vector field (Yao, Hu, Kapitanyuk et al., "Singularity-free
guiding vector field for robot navigation", IEEE T-RO 2021): no projection, the path
parameter is one more coordinate of the field."""

import numpy as np

from drake_pathfollow.controllers.baseline_controller import BaselineController
from drake_pathfollow.controllers.path_controller import (
    ControllerCommand, ReturnToEndVelocity, ToolAtPathEnd)

# Below this |χ_p| the position part of the field is too short to give a direction; the
# tool then slows in proportion while the parameter catches up (the field itself never
# vanishes: χ_w = 1 + |f'|² > 0 wherever χ_p = 0).
MIN_POSITION_FIELD = 0.1


def GuidingVectorField(phi, unit_tangent, kappa: float):
    """The field on (p, w) for the path p = f(w), w its arc length (m).

    With φ = p − f(w) and the unit tangent f'(w), the wedge of the gradients of
    φ_i = p_i − f_i(w) minus Σ κ φ_i ∇φ_i is

        χ_p = f'(w) − κ φ,   χ_w = 1 + κ φ · f'(w),

    (orientation chosen so that w increases along the path). On the path χ = (f', 1):
    the tool moves along the tangent while w keeps pace; off it the tool is pulled onto
    f(w) at rate κ per metre travelled and w waits for a tool that lags (φ·f' < 0) or
    runs on for one ahead. χ never vanishes: χ_p = 0 means κφ = f', and then
    χ_w = 1 + |f'|² = 2.

    Returns:
        (χ_p (3,), χ_w).
    """
    phi = np.asarray(phi, dtype=float)
    unit_tangent = np.asarray(unit_tangent, dtype=float)
    return unit_tangent - kappa * phi, 1.0 + kappa * float(phi @ unit_tangent)


class GuidingVectorFieldController(BaselineController):
    """Follows the path along the guiding vector field, at the profiled speed.

    .. pydrake_system::

        name: GuidingVectorFieldController
        input_ports:
        - desired_path
        - X_WE_measured
        - sbar_c
        - p_DC_W
        output_ports:
        - V_WE_desired
        - errors
        - speed_command
        - finished

    The field's parameter w (kept as state, in s̄ units: f(w) = P̄(w), w_m = v w its arc
    length) starts at the path start. The tool moves along χ_p at the profiled speed
    v(t), and the parameter with it: v_WE = v(t) χ_p/|χ_p|, ẇ_m = v(t) χ_w/|χ_p|, with
    κ = gain / v so that near the path the distance decays at the same rate gain (1/s) as
    the other controllers'. The tangent term is taken ``latency`` ahead. Orientation:
    R_WE_d(w). The projector's inputs are not used (the recorder still logs the foot
    point for the metrics); the `cross_track` error it logs is |φ| = |p − P̄(w)|.
    Once w is at the end and the speed has come to rest, the tool goes straight to the
    end point at rate gain (at most v); the run is finished with the tool within
    END_POSITION_TOLERANCE of it.
    """

    def CalcCommand(self, context, elapsed: float, reference: float) -> ControllerCommand:
        path = self.get_desired_path_input_port().Eval(context)
        p_WE = self.get_X_WE_measured_input_port().Eval(context).translation()
        w = min(max(reference, 0.0), path.duration)
        speed = self.ProfiledSpeed(path, elapsed, w)
        phi = p_WE - path.PointFrame(w)[0]
        kappa = self.gain / path.speed
        chi_p, chi_w = GuidingVectorField(
            phi, self.UnitTangentAhead(path, w, speed / path.speed), kappa)
        scale = speed / max(float(np.linalg.norm(chi_p)), MIN_POSITION_FIELD)
        w_dot = scale * chi_w / path.speed
        if w >= path.duration:
            w_dot = min(w_dot, 0.0)
        remaining = max(path.duration - w, 0.0) * path.speed
        v_WE = scale * chi_p
        finished = False
        # Once returning it stays so (closest_point says why).
        if (remaining <= 1e-9 and speed == 0.0) or self.Returning(context):
            # The parameter has stopped at the end, and with it the field's speed: the
            # tool goes straight to the end point (at most at v), and only there is the
            # run finished.
            finished = ToolAtPathEnd(path, p_WE)
            v_WE = ReturnToEndVelocity(path, p_WE, self.gain)
        return self.Command(context, v_WE=v_WE, sbar=w, sbar_dot=w_dot,
                            speed=speed, tracking_error=float(np.linalg.norm(phi)),
                            finished=finished, reference_rate=w_dot)
