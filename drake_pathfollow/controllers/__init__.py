"""The path controllers: every law that drives the tool along a desired path, each a
:class:`PathController` (``path_controller``) that takes the same place in the diagram
(``controller.scheme`` in a scenario, built by ``make_path_controller``):

- ``converging_path``: :class:`ConvergingPathController`, the paper's law;

and the schemes it is compared with, the baselines (what they share in
``baseline_controller``, their orientation tracking in ``tool_orientation``):

- ``time_tracking``: :class:`TimeTrackingController`, reference p_d(t) = P̄(σ(t)) on the
  clock, feed-forward plus proportional feedback;
- ``closest_point``: :class:`ClosestPointController`, the foot point's tangent plus a
  correction along the normal (Micaelli–Samson style);
- ``vector_field``: :class:`GuidingVectorFieldController`, a singularity-free guiding
  vector field without projection (Yao et al.).
"""

from drake_pathfollow.controllers.closest_point import ClosestPointController
from drake_pathfollow.controllers.converging_path_controller import (
    ConvergingPathController,
)
from drake_pathfollow.controllers.path_controller import PathController
from drake_pathfollow.controllers.time_tracking import TimeTrackingController
from drake_pathfollow.controllers.vector_field import (
    GuidingVectorField,
    GuidingVectorFieldController,
)

__all__ = ["ClosestPointController", "ConvergingPathController", "GuidingVectorField",
           "GuidingVectorFieldController", "PathController", "TimeTrackingController"]
