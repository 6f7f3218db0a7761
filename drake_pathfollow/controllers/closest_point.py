"""Closest-point path following that converges along the normal (Micaelli–Samson style):
the tangential speed of the path at the foot point, plus a correction towards it."""

import numpy as np

from drake_pathfollow.controllers.baseline_controller import BaselineController
from drake_pathfollow.controllers.path_controller import (
    ClampedFootPointRate, ControllerCommand, ReturnToEndVelocity, ToolAtPathEnd)


class ClosestPointController(BaselineController):
    """Follows the path from the projector's foot point s̄_c: the tool travels along the
    path's tangent at the profiled speed and a proportional correction pulls it onto the
    foot point, perpendicular to the path (p_DC ⊥ P̄'):
    v_WE = v(t)·T(s̄_c + latency·ṡ̄) − gain·p_DC, with T the unit tangent. Orientation:
    R_WE_d(s̄_c).

    .. pydrake_system::

        name: ClosestPointController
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

    This is the path-following law of Micaelli & Samson (1993) for a tool that can move
    in any direction: the distance decays as exp(−gain·t) and progress along the path
    does not depend on time. Unlike the converging path, the correction is added to the
    speed along the path instead of turning it: off the path the tool moves faster than
    v (|v_WE|² = v² + gain²|p_DC|²) and arrives with a normal speed gain·|p_DC|, and the
    correction does not ramp from rest.

    Once the foot point is at the end and the speed has come to rest, the correction
    alone (at most v) brings a tool beside or past the end to the end point; the run is
    finished with the tool within END_POSITION_TOLERANCE of it.
    """

    def CalcCommand(self, context, elapsed: float, reference: float) -> ControllerCommand:
        path = self.get_desired_path_input_port().Eval(context)
        sbar_c = float(self.get_sbar_c_input_port().Eval(context)[0])
        p_DC = np.asarray(self.get_p_DC_W_input_port().Eval(context), dtype=float)
        speed = self.ProfiledSpeed(path, elapsed, sbar_c)
        # The foot point advances at about v(t)/v, but not while the projection is held
        # at an end (the tool before the start or past the end).
        sbar_dot = ClampedFootPointRate(path, sbar_c, p_DC, speed / path.speed)
        v_WE = speed * self.UnitTangentAhead(path, sbar_c, sbar_dot) - self.gain * p_DC
        remaining = max(path.duration - sbar_c, 0.0) * path.speed
        finished = False
        # Once returning (the reference stopped at the end), it stays so: a tool carried
        # past the end by the lag is brought back, not sent along the path again.
        if (remaining <= 1e-9 and speed == 0.0) or self.Returning(context):
            # Stopped at the end: the correction alone takes the tool to the end point
            # (at most at v), and only there is the run finished.
            p_WE = self.get_X_WE_measured_input_port().Eval(context).translation()
            finished = ToolAtPathEnd(path, p_WE)
            v_WE = ReturnToEndVelocity(path, p_WE, self.gain)
        return self.Command(context, v_WE=v_WE, sbar=sbar_c, sbar_dot=sbar_dot,
                            speed=speed, tracking_error=float(np.linalg.norm(p_DC)),
                            finished=finished)
