"""Projector: the foot point of the measured tool position on the desired path."""

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem, ValueProducer

from drake_pathfollow.path.projection import (
    DEFAULT_REACQUIRE_DISTANCE, Projection, WindowHalfWidth)
from drake_pathfollow.systems.activity import IsActive

# What an idle projector says (``active`` low): no foot point.
_IDLE = Projection(sbar=math.nan, point=np.full(3, math.nan), segment=-1,
                   distance=math.nan, offset=np.full(3, math.nan))


class Projector(LeafSystem):
    """Projects the measured TCP position p_WE onto the desired path (DESIGN.md §3).

    .. pydrake_system::

        name: Projector
        input_ports:
        - desired_path
        - X_WE_measured
        - active (optional)
        output_ports:
        - sbar_c
        - p_WD
        - p_DC_W
        - segment
        - distance

    s̄_c is kept as discrete state, updated every ``period``, and used as the hint of the
    next projection so that the search window follows the tool: a raster whose passes lie
    millimetres apart never makes the foot point jump to the neighbouring pass. The
    window's half-width is in arc length: WindowHalfWidth(v, period, d) with d the last
    projection's distance |p_DC| (3·v·period + 2·d, between 1 mm and 4 mm; the
    projection module says why), or the ``window`` given (m), so it holds what the foot
    point can do in one tick at any path speed and no more. The very
    first projection (no hint yet) is global; on a closed path (``path.closed``) it looks
    near the start first, so a tool at the start of a loop is not put at its end, the
    same place (projection module docstring, step 5). The outputs are computed from the
    current input (with the stored hint), not from the state, so the projection adds no
    delay.
    The hint update runs at ``offset`` within the period; the builder puts it after the
    control chain's update and before the next measurement, so that the projection is
    computed once per measurement (a hint that changed before the chain ran would make
    it compute twice).

    ``active`` (optional; unconnected: always active) idles the projector while it is
    ≤ 0.5, as the chain does while a real arm is first brought to the start pose (the
    joint move's references are sent then, and the chain is started afresh at the path,
    StartAtPathStart): nothing is searched, the outputs are NaN (segment −1) and the
    hint stays as it is. A far-away arm moving at the move's speed made every other
    tick's projection a global search, which put the PC's tick over its 4 ms cycle.
    """

    def __init__(self, period: float = 0.004, window: float | None = None,
                 offset: float = 0.0):
        """
        Args:
            period: update period of the hint, s.
            window: None (the rule above), or a fixed half-width of the search window
                around the hint, m of path (arc length, not s̄).
            offset: time of the hint update within the period, s.
        """
        super().__init__()
        if not period > 0:
            raise ValueError(f"Projector: period must be > 0, got {period}")
        if window is not None and not (np.isfinite(window) and window > 0):
            raise ValueError(f"Projector: window must be a finite half-width > 0 m of path "
                             f"(arc length, not s̄), got {window!r}")
        self._period = float(period)
        self._window = None if window is None else float(window)
        self._path_port = self.DeclareAbstractInputPort(
            "desired_path", AbstractValue.Make(object()))
        self._X_WE_port = self.DeclareAbstractInputPort(
            "X_WE_measured", AbstractValue.Make(RigidTransform()))
        self._active_port = self.DeclareVectorInputPort("active", 1)
        # [s̄ of the last projection, 1 once there is one], and [its distance |p_DC|, 1
        # if the re-acquire may run: not after StartAtPathStart] (a group of its own: the
        # hint's layout is the one callers read).
        self._hint_index = self.DeclareDiscreteState(2)
        self._distance_index = self.DeclareDiscreteState(np.array([0.0, 1.0]))
        self._projection_cache = self.DeclareCacheEntry(
            "projection",
            ValueProducer(allocate=AbstractValue.Make(object()).Clone,
                          calc=self._CalcProjection),
            {self.all_input_ports_ticket(), self.discrete_state_ticket(self._hint_index),
             self.discrete_state_ticket(self._distance_index)},
        )
        prerequisites = {self._projection_cache.ticket()}
        self._sbar_port = self.DeclareVectorOutputPort(
            "sbar_c", 1, lambda c, o: o.SetAtIndex(0, self._Projection(c).sbar),
            prerequisites_of_calc=prerequisites)
        self._p_WD_port = self.DeclareVectorOutputPort(
            "p_WD", 3, lambda c, o: o.SetFromVector(self._Projection(c).point),
            prerequisites_of_calc=prerequisites)
        self._p_DC_port = self.DeclareVectorOutputPort(
            "p_DC_W", 3, lambda c, o: o.SetFromVector(self._Projection(c).offset),
            prerequisites_of_calc=prerequisites)
        self._segment_port = self.DeclareVectorOutputPort(
            "segment", 1, lambda c, o: o.SetAtIndex(0, self._Projection(c).segment),
            prerequisites_of_calc=prerequisites)
        self._distance_port = self.DeclareVectorOutputPort(
            "distance", 1, lambda c, o: o.SetAtIndex(0, self._Projection(c).distance),
            prerequisites_of_calc=prerequisites)
        self.DeclarePeriodicDiscreteUpdateEvent(period, offset, self._UpdateHint)

    def get_desired_path_input_port(self):
        return self._path_port

    def get_X_WE_measured_input_port(self):
        return self._X_WE_port

    def get_active_input_port(self):
        return self._active_port

    def get_sbar_c_output_port(self):
        return self._sbar_port

    def get_p_WD_output_port(self):
        return self._p_WD_port

    def get_p_DC_W_output_port(self):
        return self._p_DC_port

    def get_segment_output_port(self):
        return self._segment_port

    def get_distance_output_port(self):
        return self._distance_port

    def StartAtPathStart(self, context, distance: float) -> None:
        """Makes the projections start at the path's start (s̄ = 0), as for a tool
        ``distance`` (m) from it, and follow the tool continuously from there: a run
        follows an open path from its start and all along it. A global first projection
        would put a tool that starts beside the start, towards the next pass of a
        raster, on that pass and skip the ones before it; and the re-acquire (a global
        search when the windowed foot point is farther than DEFAULT_REACQUIRE_DISTANCE)
        does the same to a tool pushed that far: a start 10.4 mm beside a 2 mm raster
        took the pass under the tool and skipped 86 % of the path, and a 15 mm push on
        the blade sent the foot point 100 mm along and back. So a run never re-acquires:
        its foot point moves at most its window a tick, and the converging path brings
        the tool back to where it left the path."""
        context.SetDiscreteState(self._hint_index, np.array([0.0, 1.0]))
        context.SetDiscreteState(self._distance_index, np.array([float(distance), 0.0]))

    def Window(self, context) -> float | None:
        """Half-width (m) of the window the projection from this context's hint searches;
        None before the first projection (that one is global, or on a closed path the
        default window around the start)."""
        _, has_hint = context.get_discrete_state(self._hint_index).value()
        if has_hint <= 0.5:
            return None
        if self._window is not None:
            return self._window
        distance = context.get_discrete_state(self._distance_index).GetAtIndex(0)
        return WindowHalfWidth(self._path_port.Eval(context).speed, self._period,
                               float(distance))

    def _Projection(self, context):
        return self._projection_cache.Eval(context)

    def _CalcProjection(self, context, abstract_value):
        # Each input and state group read once (Window's rule inlined): Drake's port and
        # state accessors cost about a microsecond each, the projection itself ~7. The
        # pose by reference (EvalAbstract): Eval would copy it first.
        if not IsActive(self._active_port, context):
            abstract_value.set_value(_IDLE)
            return
        path = self._path_port.Eval(context)
        p_WE = self._X_WE_port.EvalAbstract(context).get_value().translation()
        state = context.get_discrete_state()
        sbar_hint, has_hint = state.get_value(self._hint_index).tolist()
        distance, reacquire = state.get_value(self._distance_index).tolist()
        if has_hint <= 0.5:
            hint = window = None
        else:
            hint, window = sbar_hint, self._window
            if window is None:
                window = WindowHalfWidth(path.speed, self._period, distance)
        abstract_value.set_value(path.project(
            p_WE, sbar_hint=hint, window=window,
            reacquire_distance=DEFAULT_REACQUIRE_DISTANCE if reacquire > 0.5 else math.inf))

    def _UpdateHint(self, context, discrete_state):
        if not IsActive(self._active_port, context):
            return
        projection = self._projection_cache.Eval(context)
        hint = discrete_state.get_mutable_value(self._hint_index)
        hint[0] = projection.sbar
        hint[1] = 1.0
        discrete_state.get_mutable_value(self._distance_index)[0] = projection.distance
