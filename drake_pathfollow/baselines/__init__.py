"""The schemes the converging path is compared with, each a PathController that replaces
the ConvergingPathController in the same diagram (``controller.scheme`` in a scenario):

- ``time_tracking``: :class:`TimeTrackingController`, reference p_d(t) = P̄(σ(t)) on the
  clock, feed-forward plus proportional feedback;
- ``closest_point``: :class:`ClosestPointController`, the foot point's tangent plus a
  correction along the normal (Micaelli–Samson style);
- ``vector_field``: :class:`GuidingVectorFieldController`, a singularity-free guiding
  vector field without projection (Yao et al.).
"""

from drake_pathfollow.baselines.closest_point import ClosestPointController
from drake_pathfollow.baselines.time_tracking import TimeTrackingController
from drake_pathfollow.baselines.vector_field import (GuidingVectorField,
                                                     GuidingVectorFieldController)

__all__ = ["ClosestPointController", "GuidingVectorField", "GuidingVectorFieldController",
           "TimeTrackingController"]
