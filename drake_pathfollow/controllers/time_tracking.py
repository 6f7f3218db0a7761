"""Time-parameterised trajectory tracking: the reference runs along the path on its own
clock, and the tool chases it."""

import numpy as np

from drake_pathfollow.controllers.baseline_controller import BaselineController
from drake_pathfollow.controllers.path_controller import ControllerCommand

# Once the reference has stopped at the end, the run is finished when the tool is this
# close to it, m (a tenth of a millimetre: well inside the 0.5 mm the path is tracked to).
FINISH_TOLERANCE = 1e-4


class TimeTrackingController(BaselineController):
    """Tracks the trajectory p_d(t) = P̄(σ(t)) whose parameter runs on the clock:
    σ̇ = v(t)/v with v(t) the speed profile (ramp from rest, v, stop at the end), so that
    p_d moves along the path at the profiled speed whatever the tool does.

    .. pydrake_system::

        name: TimeTrackingController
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

    Translation: feed-forward plus proportional feedback,
    v_WE = ṗ_d(σ + latency·σ̇) + gain·(p_d − p_WE); orientation: R_WE_d(σ). The projector's
    inputs are not used. The `cross_track` error it logs is the tracking error |p_d − p|,
    which includes the lag along the path. Once the reference has stopped at the end, the
    feedback alone brings the tool to it; the run finishes when it is within
    FINISH_TOLERANCE.

    What to expect (and what the paper argues): the tool converges onto a point that
    moves, not onto the path; a tool held back (a stall) falls behind its reference and
    then races to catch up, above the process speed.
    """

    def CalcCommand(self, context, elapsed: float, reference: float) -> ControllerCommand:
        path = self.get_desired_path_input_port().Eval(context)
        p_WE = self.get_X_WE_measured_input_port().Eval(context).translation()
        sbar = min(max(reference, 0.0), path.duration)
        speed = self.ProfiledSpeed(path, elapsed, sbar)
        sbar_dot = speed / path.speed
        error = path.PointFrame(sbar)[0] - p_WE
        reference_done = sbar >= path.duration - 1e-9 and speed == 0.0
        v_WE = (speed * self.UnitTangentAhead(path, sbar, sbar_dot)
                + self.gain * error)
        distance = float(np.linalg.norm(error))
        return self.Command(context, v_WE=v_WE, sbar=sbar, sbar_dot=sbar_dot, speed=speed,
                            tracking_error=distance,
                            finished=reference_done and distance < FINISH_TOLERANCE,
                            reference_rate=sbar_dot)
