"""The path speed's limit from the joints' velocity and acceleration limits, by Drake's
Toppra (time-optimal path parameterization by reachability analysis) on the joint path
q(s), s the arc length in metres.

Toppra's ṡ(s) is the fastest the tool may travel at every s with each joint within
``margin`` of its limits, the tangential acceleration included (q̈ = q'' ṡ² + q' s̈),
where JointSpeedBound assumes s̈ = 0. The run's own speed profile does the ramp from rest
and the stop, so the limit is solved with the ends free: each end at the largest speed
Toppra can start from / end at (its speed bound there, lowered only if Toppra finds it
not controllable), never Toppra's rest-to-rest ramps. The controller commands
min(profile, limit(s)), so the limit is then made one the tool can follow: its
tangential acceleration in time at most max_acceleration and its jerk at most max_jerk
(SmoothSpeedLimit), never above Toppra's profile.
"""

import bisect
import copy
import logging
import math
import re
from dataclasses import dataclass

import numpy as np
from pydrake.multibody.optimization import Toppra
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.trajectories import PiecewisePolynomial
from scipy.ndimage import minimum_filter1d, uniform_filter1d
from scipy.signal import find_peaks

# Largest spacing of Toppra's grid along the path, m. At the IK samples' 1 mm the blade
# raster's U-turns (joint 6's q'' flips sign from one sample to the next) trap Toppra's
# greedy forward pass: at the top of a knot's controllable set the only admissible path
# acceleration lands the next knot at ṡ = 0. Half a millimetre resolves them.
GRID_SPACING = 0.5e-3
# Toppra's path parameter is s in millimetres (ToppraProfile says why).
_TOPPRA_SCALE = 1e3
# A knot below this fraction of both neighbours is such a trap: the grid is refined.
_TRAP_RATIO = 0.5
# A trap below this fraction of the asked speed is one at rest (lifted, see __init__).
_REST_FRACTION = 1e-3
# How many times the grid is refined (spacing halved) before giving up.
_MAX_REFINEMENTS = 3
# Stretches below this fraction of the asked speed are reported as drops.
DROP_FRACTION = 0.99
# Two dips of the limit within one stretch below the asked speed are reported apart when
# it rises between them by this fraction of the asked speed above both.
DIP_RISE = 0.1
# A constraint used to this fraction of its limit binds (Toppra's LP tolerances and the
# limit's lift to the fastest constant speed leave it a little under 1).
BINDING_RATIO = 0.98


class _DrakeLog(logging.Handler):
    """Collects what Toppra logs while it solves (an uncontrollable start says there how
    fast it may be), instead of printing it."""

    def __init__(self):
        super().__init__()
        self.messages = []

    def emit(self, record):
        self.messages.append(record.getMessage())


@dataclass(frozen=True)
class SpeedDrop:
    """One stretch of path where the limit is below the asked speed."""

    s_start: float  # m
    s_end: float  # m
    s_at_minimum: float  # m
    v_minimum: float  # m/s
    cause: str  # what binds at the minimum, e.g. "joint_6 acceleration"
    asked: float  # the asked speed, m/s

    def Describe(self) -> str:
        # The asked speed as given (14.6, not "15"; 50, not "50.0").
        asked = f"{self.asked * 1e3:.1f}".rstrip("0").rstrip(".")
        return (f"speed {self.v_minimum * 1e3:.1f} mm/s (asked {asked}) from "
                f"{self.s_start * 1e3:.1f} to {self.s_end * 1e3:.1f} mm of path, lowest at "
                f"{self.s_at_minimum * 1e3:.1f} mm: {self.cause}")


class ToppraSpeedLimit:
    """v_max(s) along a joint path from Drake's Toppra, followable by the tool.

    Args:
        plant: a finalized plant whose positions are the joints of ``q`` (q̇ = v).
        frame_E: the tool frame whose translational speed is capped at ``speed``.
        s: arc length of the samples, m, (n,) strictly increasing.
        q: joint angles at the samples, rad, (n, nq).
        dq_ds: q'(s) at the samples, rad/m, (n, nq) (e.g. JointPathDerivatives: exact
            from the Jacobian, where differences of IK samples are not); the joint path
            is then a cubic Hermite spline, else a cubic with continuous q''.
        velocity_limit, acceleration_limit: |q̇_j| and |q̈_j| allowed, (nq,), rad/s, rad/s².
        speed: the asked tool speed, m/s (the limit never exceeds it).
        max_acceleration, max_jerk: the tool's tangential acceleration (m/s²) and jerk
            (m/s³) the limit itself may ask for.
        margin: fraction of the joint limits to plan for (the rest is for feedback).
        max_angular_speed: cap on the tool's angular speed, rad/s (inf: none), with the
            joints' margin: |ω| = |ω'(s)| ṡ ≤ margin·max_angular_speed at every knot.
        free_spin_axis_E: a unit axis of the tool (in E) whose spin the cap does not
            count: it caps |ω − (ω·b_W) b_W|, b_W that axis in W (None: all of ω). The
            tool_plane travel's approach axis: its heading law limits that turn itself,
            and the joints' limits bound it here as everywhere.
        joint_names: names for ``cause``, default joint_1..joint_nq.
        speed_caps: further limits on ṡ, each (s samples (m, increasing), v_max there
            (m/s, inf: none), cause), interpolated onto the grid and applied to Toppra's
            profile as the angular cap is (e.g. the follow heading's turn,
            path_orientation.HeadingSpeedCap); a drop they bind names their cause.

    Raises:
        ValueError: an argument has the wrong shape, is not finite or is out of range.
        RuntimeError: Toppra finds no parameterization even from rest, or fails (at a
            speed of a few nm/s, naming it).
    """

    def __init__(self, plant, frame_E, s, q, dq_ds=None, *, velocity_limit,
                 acceleration_limit, speed, max_acceleration, max_jerk, margin=0.8,
                 max_angular_speed=math.inf, joint_names=None, free_spin_axis_E=None,
                 speed_caps=()):
        nq = plant.num_positions()
        caps = []
        for index, cap in enumerate(speed_caps):
            try:
                s_cap, v_cap, cause = cap
            except (TypeError, ValueError):
                raise ValueError(f"ToppraSpeedLimit: speed_caps[{index}] must be (s, v_max, "
                                 f"cause)") from None
            s_cap = _Array(f"speed_caps[{index}] s", s_cap, 1)
            v_cap = np.asarray(v_cap, dtype=float)
            if (v_cap.shape != s_cap.shape or len(s_cap) < 2 or np.any(np.isnan(v_cap))
                    or np.any(v_cap <= 0) or np.any(np.diff(s_cap) <= 0)):
                raise ValueError(f"ToppraSpeedLimit: speed_caps[{index}] needs 2 or more "
                                 f"increasing s and one v_max > 0 (or inf) for each")
            caps.append((s_cap, v_cap, str(cause)))
        if free_spin_axis_E is not None:
            free_spin_axis_E = _Array("free_spin_axis_E", free_spin_axis_E, 1)
            norm = float(np.linalg.norm(free_spin_axis_E)) if len(free_spin_axis_E) == 3 \
                else 0.0
            if not abs(norm - 1.0) < 1e-6:
                raise ValueError(f"ToppraSpeedLimit: free_spin_axis_E must be a unit "
                                 f"3-vector, got {free_spin_axis_E.tolist()}")
        s = _Array("s", s, 1)
        q = _Array("q", q, 2)
        if len(s) < 3:
            raise ValueError(f"ToppraSpeedLimit: s needs 3 or more samples, got {len(s)}")
        if np.any(np.diff(s) <= 0):
            index = int(np.flatnonzero(np.diff(s) <= 0)[0]) + 1
            raise ValueError(f"ToppraSpeedLimit: s must be strictly increasing, s[{index}] = "
                             f"{s[index]} after {s[index - 1]}")
        if q.shape != (len(s), nq):
            raise ValueError(f"ToppraSpeedLimit: q must be ({len(s)}, {nq}) (one row of the "
                             f"plant's {nq} positions per s), got {q.shape}")
        if dq_ds is not None:
            dq_ds = _Array("dq_ds", dq_ds, 2)
            if dq_ds.shape != q.shape:
                raise ValueError(f"ToppraSpeedLimit: dq_ds must have q's shape {q.shape}, "
                                 f"got {dq_ds.shape}")
        velocity_limit = _Array("velocity_limit", velocity_limit, 1)
        acceleration_limit = _Array("acceleration_limit", acceleration_limit, 1)
        for name, value in (("velocity_limit", velocity_limit),
                            ("acceleration_limit", acceleration_limit)):
            if value.shape != (nq,):
                raise ValueError(f"ToppraSpeedLimit: {name} must have {nq} entries, got "
                                 f"{value.shape}")
            if np.any(value <= 0):
                index = int(np.flatnonzero(value <= 0)[0])
                raise ValueError(f"ToppraSpeedLimit: {name}[{index}] must be > 0, got "
                                 f"{value[index]}")
        for name, value in (("speed", speed), ("max_acceleration", max_acceleration),
                            ("max_jerk", max_jerk)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"ToppraSpeedLimit: {name} must be finite and > 0, got "
                                 f"{value}")
        if not (np.isfinite(margin) and 0 < margin <= 1):
            raise ValueError(f"ToppraSpeedLimit: margin must be in (0, 1], got {margin}")
        if not (max_angular_speed > 0):  # inf allowed: no cap
            raise ValueError(f"ToppraSpeedLimit: max_angular_speed must be > 0, got "
                             f"{max_angular_speed}")
        if joint_names is None:
            joint_names = [f"joint_{j + 1}" for j in range(nq)]
        joint_names = list(joint_names)
        if len(joint_names) != nq:
            raise ValueError(f"ToppraSpeedLimit: joint_names must name {nq} joints, got "
                             f"{len(joint_names)}")

        self._speed = float(speed)
        self._joint_names = joint_names
        if dq_ds is not None:
            path = PiecewisePolynomial.CubicHermite(s, q.T, dq_ds.T)
        else:
            path = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(s, q.T, False)
        velocity = margin * velocity_limit
        acceleration = margin * acceleration_limit
        # The tool's angular speed is capped by its norm (as the controller caps it),
        # at each knot: ṡ ≤ margin·max_angular_speed / |ω'(s)|, applied to Toppra's
        # profile before it is made followable. (A box on ω in Toppra itself, the only
        # frame limit it takes, held a pitch about one axis to 1/√3 of the cap.)
        angular = margin * max_angular_speed
        box = math.inf

        grid = _Grid(s, GRID_SPACING)
        kept = None  # the last solution with traps, used if no finer grid is free of them
        for refinement in range(_MAX_REFINEMENTS + 1):
            knots = _Knots(plant, frame_E, path, grid, free_spin_axis_E)
            static = _StaticBound(knots, velocity, acceleration, speed, box)
            # The ends free: as fast as every constraint allows there at s̈ = 0.
            solved = ToppraProfile(path, plant, frame_E, grid, velocity=velocity,
                                   acceleration=acceleration, speed=speed, angular_box=box,
                                   start=min(static[0], static[1]),
                                   end=min(static[-1], static[-2]))
            if solved is not None:
                kept = (grid, knots, solved)
                if not _Traps(solved[0]).size:
                    break
            grid = _Grid(grid, 0.5 * np.diff(grid).max())
        if kept is None:
            raise RuntimeError(
                f"ToppraSpeedLimit: Toppra finds no parameterization of the joint path "
                f"down to a {np.diff(grid).max() * 1e3:.3g} mm grid, even from rest")
        # Traps left on every grid are kept: the limit is then low there (drops).
        grid, knots, solved = kept
        v_raw, _ = solved
        self._grid, self._knots = grid, knots
        with np.errstate(divide="ignore", over="ignore"):
            by_turn = angular / np.linalg.norm(knots.w_capped, axis=1)
            # At constant speed (s̈ = 0) every joint within margin and the tool's
            # angular speed under the cap (its norm, not Toppra's box).
            by_joints = np.minimum(velocity / np.abs(knots.dq), np.sqrt(
                acceleration / np.abs(knots.d2q))).min(axis=1)
        # The caps on the grid; a cap's inf (no limit) kept out of the interpolation.
        self._caps = [(cause, np.interp(grid, s_cap, np.minimum(v_cap, 1e6 * speed)))
                      for s_cap, v_cap, cause in caps]
        by_caps = np.full(len(grid), np.inf)
        for _, on_grid in self._caps:
            by_caps = np.minimum(by_caps, on_grid)
        # A trap where a cap binds below the speed the knot allows at s̈ = 0 is
        # Toppra's, braking at the asked speed into q'' the run meets at the cap only:
        # the follow heading starting its turn at max_heading_acceleration into a 3 mm
        # bend at the 1.2 mm/s its rate allows has joint 6's q'' jump to 1e6 rad/m²
        # (2 rad/s² there), and a knot trapped at 0 would have stopped the run.
        # A trap at rest is never the arm's limit where the knot allows a speed at
        # s̈ = 0: the run would stop there (heading_gain 60 on the QA's s-curve: a knot at
        # 0 mm/s, a planned duration of 8460 s). Both are lifted to that speed, the
        # neighbours' and the caps', and the acceleration check after the smoothing
        # (below) lowers them again where the ramps into them need it.
        traps = _Traps(v_raw)
        if traps.size:
            static = _StaticBound(knots, velocity, acceleration, speed, box)
            lifted = np.minimum(np.minimum(by_caps[traps], static[traps]),
                                np.minimum(v_raw[traps - 1], v_raw[traps + 1]))
            lift = ((by_caps[traps] <= static[traps]) & bool(self._caps)) | (
                v_raw[traps] < _REST_FRACTION * speed)
            v_raw = v_raw.copy()
            v_raw[traps[lift]] = np.maximum(v_raw[traps[lift]], lifted[lift])
        # Each joint's q'' on both sides of a knot (_Knots) within its margin at s̈ = 0.
        with np.errstate(divide="ignore", over="ignore"):
            by_sides = np.sqrt(acceleration / np.abs(knots.d2q)).min(axis=1)
        self._v_raw = np.minimum(np.minimum(np.minimum(np.minimum(v_raw, by_turn), by_caps),
                                            by_sides), speed)
        self._u_raw = np.diff(self._v_raw ** 2) / (2.0 * np.diff(grid))
        self._v = np.minimum(SmoothSpeedLimit(grid, self._v_raw, max_acceleration,
                                              max_jerk), speed)
        # The smoothing's own tangential acceleration (up to max_acceleration) meets the
        # joints' q' (q̈ = q'' ṡ² + q' s̈), which Toppra's profile did not have there: on
        # the led blade joint 4 turns at 100 rad/m at the U-turn's exit, and the ramp
        # back up to speed added 4.4 rad/s² (0.22 of its limit) to the 0.67 of q''ṡ².
        # Where a joint is then over its margin the limit is lowered there, and held
        # flat for the smoothing's width in time either side (its ramp then lies where
        # the joints' q' is smaller: lowering the knot alone steepens the ramp onto it),
        # and smoothed again.
        width = 2.0 * max_acceleration / max_jerk
        grid_list = grid.tolist()
        self._lowered = {}
        for _ in range(_SMOOTHING_PASSES):
            use = _AccelerationUse(knots, grid, self._v, acceleration)
            over = np.flatnonzero(use > 1.0 + _USE_TOLERANCE)
            if not over.size:
                break
            self._v_raw = self._v_raw.copy()
            for k in over:
                # Named as what binds there (Cause): the joint over its margin.
                joint = int(np.argmax(_AccelerationUse(knots, grid, self._v, acceleration,
                                                       per_joint=True)[k]))
                self._lowered[int(k)] = f"{self._joint_names[joint]} acceleration"
                lowered = self._v[k] * math.sqrt(1.0 / use[k]) * 0.98
                reach = max(width * self._v[k], 2.0 * float(np.diff(grid).max()))
                low = bisect.bisect_left(grid_list, grid[k] - reach)
                high = bisect.bisect_right(grid_list, grid[k] + reach)
                self._v_raw[low:high] = np.minimum(self._v_raw[low:high], lowered)
                for i in range(low, high):
                    self._lowered.setdefault(i, self._lowered[int(k)])
            self._v = np.minimum(SmoothSpeedLimit(grid, self._v_raw, max_acceleration,
                                                  max_jerk), speed)
        self._u_raw = np.diff(self._v_raw ** 2) / (2.0 * np.diff(grid))
        # Toppra's profile at the asked speed can dip below the constant-speed bound:
        # braking from the asked speed into a bend where q'' flips sign from knot to knot
        # (a U-turn's wrist; an interval's two knots share one s̈). The dip stands (lifted
        # to the bound, the 4 mm raster's tool_axis U-turns at 100 mm/s ran with 80
        # failed IK ticks and 0.38 mm off the path), but a run asked at the bound itself
        # has no braking to do and no dip: planned at the bound, the new-user QA's paths
        # ran without a drop. So the fastest constant speed is the bound, and a drop below
        # it says it is braking (Describe).
        self._fastest_constant_speed = float(np.minimum(np.minimum(by_joints, by_turn),
                                                        by_caps).min())
        # The same with the tool's speed cap (|p'| ṡ ≤ speed): the least a run asked at
        # ``speed`` needs no braking for.
        self._constant_bound = min(float(by_turn.min()), float(by_caps.min()), float(
            _StaticBound(knots, velocity, acceleration, speed, box).min()))
        self._grid_list, self._v_list = grid.tolist(), self._v.tolist()
        self._velocity, self._acceleration, self._angular = velocity, acceleration, angular
        self._drops = None

    def __call__(self, s) -> float:
        grid, v = self._grid_list, self._v_list
        if s <= grid[0]:
            return v[0]
        if s >= grid[-1]:
            return v[-1]
        i = bisect.bisect_right(grid, s) - 1
        fraction = (s - grid[i]) / (grid[i + 1] - grid[i])
        return v[i] + fraction * (v[i + 1] - v[i])

    @property
    def minimum(self) -> float:
        """The lowest limit along the path, m/s."""
        return float(self._v.min())

    @property
    def maximum(self) -> float:
        """The highest limit along the path, m/s: the most a run commands anywhere."""
        return float(self._v.max())

    @property
    def fastest_constant_speed(self) -> float:
        """The largest constant speed at which every joint stays within margin of its
        velocity and acceleration limits along the whole path (q̇ = q' v, q̈ = q'' v²),
        and the tool's angular speed under max_angular_speed, m/s. (The limit at a
        higher asked speed can dip below it where it brakes into a bend: a run asked at
        this speed has no such dip.)"""
        return self._fastest_constant_speed

    @property
    def drops(self) -> list[SpeedDrop]:
        """The stretches where the limit is below DROP_FRACTION of the asked speed."""
        if self._drops is None:
            self._drops = self._FindDrops()
        return self._drops

    def table(self) -> tuple[np.ndarray, np.ndarray]:
        """(s grid, v_max there): the limit the controller follows, m and m/s."""
        return self._grid.copy(), self._v.copy()

    def raw_table(self) -> tuple[np.ndarray, np.ndarray]:
        """(s grid, Toppra's ṡ there, capped at the asked speed): before smoothing."""
        return self._grid.copy(), self._v_raw.copy()

    def Cause(self, first: int, last: int | None = None, lowest: int | None = None) -> str:
        """What binds Toppra's profile over grid points ``first``..``last`` (default
        ``first`` alone): the joint and its velocity or acceleration, "tool speed" or
        "tool angular speed". A drop is made where a constraint binds at some knot of
        the stretch, not always at its lowest point (an interval's s̈ reaches both its
        knots, and the smoothing spreads the drop): of the knots where a constraint is
        within BINDING_RATIO of its limit, the one nearest ``lowest`` (default the
        middle) names the cause; if none is, the stretch's most nearly binding one,
        saying how near it is."""
        last = first if last is None else last
        lowest = (first + last) // 2 if lowest is None else lowest
        found = [(self._Ratios(i), i) for i in range(first, last + 1)]
        binding = [(abs(i - lowest), name) for (ratio, name), i in found
                   if ratio >= BINDING_RATIO]
        if binding:
            return min(binding)[1]
        (ratio, name), _ = max(found)
        return f"{name} (within {100 * ratio:.0f} % of its limit)"

    def _Ratios(self, index: int) -> tuple[float, str]:
        """The largest of every constraint's use (value / limit) at grid point
        ``index`` on the limit before smoothing, with its name."""
        k = self._knots
        v, x = self._v_raw[index], self._v_raw[index] ** 2
        u = [self._u_raw[i] for i in (index - 1, index) if 0 <= i < len(self._u_raw)]
        candidates = [(abs(k.dq[index, j]) * v / self._velocity[j],
                       f"{name} velocity") for j, name in enumerate(self._joint_names)]
        candidates += [(max(abs(k.d2q[index, j] * x + k.dq[index, j] * ui) for ui in u)
                        / self._acceleration[j], f"{name} acceleration")
                       for j, name in enumerate(self._joint_names)]
        candidates.append((np.linalg.norm(k.p[index]) * v / self._speed, "tool speed"))
        if np.isfinite(self._angular):
            candidates.append((np.linalg.norm(k.w_capped[index]) * v / self._angular,
                               "tool angular speed"))
        candidates += [(v / on_grid[index], cause) for cause, on_grid in self._caps]
        if index in self._lowered:
            # Lowered after the smoothing, where its ramp took this joint over its margin.
            candidates.append((1.0, self._lowered[index]))
        return max(candidates)

    def _FindDrops(self) -> list[SpeedDrop]:
        threshold = DROP_FRACTION * self._speed
        below = self._v < threshold
        drops = []
        index = 0
        n = len(below)
        while index < n:
            if not below[index]:
                index += 1
                continue
            first = index
            while index < n and below[index]:
                index += 1
            last = index - 1
            # One drop per dip: asked far above the arm, the six U-turns of a raster
            # are one stretch below the asked speed, and where, how low and why were
            # said for one of them only.
            parts = self._Dips(first, last)
            for k, (start, end, lowest) in enumerate(parts):
                v_minimum = float(self._v[lowest])
                cause = self.Cause(start, end, lowest)
                if v_minimum < DROP_FRACTION * self._constant_bound:
                    cause += (", braking into it from the asked speed (below the fastest "
                              "constant speed)")
                drops.append(SpeedDrop(
                    s_start=(self._Crossing(first - 1, first, threshold) if first > 0
                             else float(self._grid[0])) if k == 0
                    else float(self._grid[start]),
                    s_end=(self._Crossing(last, last + 1, threshold) if last + 1 < n
                           else float(self._grid[-1])) if k == len(parts) - 1
                    else float(self._grid[end]),
                    s_at_minimum=float(self._grid[lowest]), v_minimum=v_minimum,
                    cause=cause, asked=self._speed))
        return drops

    def _Dips(self, first: int, last: int) -> list[tuple[int, int, int]]:
        """The stretch of grid points first..last below the asked speed split into its
        dips: (first, last, lowest) of each, split at the highest point between two
        minima that the limit rises DIP_RISE of the asked speed above on both sides."""
        v = self._v[first:last + 1]
        rise = DIP_RISE * self._speed
        # Minima with that prominence (the stretch's ends count as the asked speed).
        padded = np.concatenate([[self._speed], v, [self._speed]])
        minima, _ = find_peaks(-padded, prominence=rise)
        kept = []
        for m in (int(m) - 1 for m in minima):
            # Two minima of one flat floor (find_peaks takes a plateau's edges) are one.
            if kept and v[kept[-1]:m + 1].max() < max(v[kept[-1]], v[m]) + rise:
                if v[m] < v[kept[-1]]:
                    kept[-1] = m
                continue
            kept.append(m)
        minima = kept
        if len(minima) < 2:
            return [(first, last, first + int(np.argmin(v)))]
        cuts = [a + int(np.argmax(v[a:b + 1])) for a, b in zip(minima, minima[1:])]
        starts = [0] + [c + 1 for c in cuts]
        ends = cuts + [len(v) - 1]
        return [(first + a, first + b, first + a + int(np.argmin(v[a:b + 1])))
                for a, b in zip(starts, ends)]

    def _Crossing(self, i, j, level) -> float:
        """Where the limit crosses ``level`` between grid points i and j."""
        vi, vj = self._v[i], self._v[j]
        fraction = (level - vi) / (vj - vi) if vj != vi else 0.5
        return float(self._grid[i] + fraction * (self._grid[j] - self._grid[i]))


# How often the smoothed limit is lowered where its own acceleration takes a joint over
# its margin, and how far over (of the margin) is let pass (LP and grid tolerances).
_SMOOTHING_PASSES = 6
_USE_TOLERANCE = 0.01


def _AccelerationUse(knots, grid, v, acceleration, per_joint=False) -> np.ndarray:
    """The largest |q''ṡ² + q's̈| / acceleration over the joints at each knot of the
    profile ``v`` on ``grid`` (s̈ of each adjacent interval, the worse taken); with
    ``per_joint`` each joint's, (N+1, nq)."""
    u = np.diff(v ** 2) / (2.0 * np.diff(grid))
    u_before = np.concatenate([[0.0], u])
    u_after = np.concatenate([u, [0.0]])
    x = (v ** 2)[:, None]
    worst = np.maximum(np.abs(knots.d2q * x + knots.dq * u_before[:, None]),
                       np.abs(knots.d2q * x + knots.dq * u_after[:, None]))
    use = worst / acceleration
    return use if per_joint else use.max(axis=1)


def SmoothSpeedLimit(s, v, max_acceleration, max_jerk, *, iterations: int = 4) -> np.ndarray:
    """``v`` (m/s on the grid ``s``, m) lowered to a speed the tool can follow: its
    tangential acceleration in time (dv/dt = v dv/ds) within ``max_acceleration`` and its
    jerk within ``max_jerk``, never above ``v``.

    First braking into and speeding up out of every low point (|Δ(v²)| ≤ 2 a Δs), which
    makes v(t) a-Lipschitz. Then, in time along the result, an erosion (running minimum)
    and a running mean, both T = 2a/j wide: the erosion keeps the mean under v (each
    window of the mean lies in the erosion's window of its centre) and a-Lipschitz, the
    mean's second derivative (v'(t + T/2) − v'(t − T/2))/T is at most 2a/T = j. The
    minimum of a V-shaped drop is kept; elsewhere at most 3aT/4 = 1.5 a²/j is removed
    (a/j for the erosion's half window, a quarter window for the mean). The time along
    the result depends on it, so the two passes are repeated on its own time axis.
    """
    s = np.asarray(s, dtype=float)
    v1 = _Reachable(np.asarray(v, dtype=float), np.diff(s), max_acceleration)
    window = 2.0 * max_acceleration / max_jerk
    current = v1
    for _ in range(iterations):
        t = _TimeAlong(s, current)
        if not np.isfinite(t[-1]) or t[-1] <= 0:
            break
        step = min(window / 40.0, t[-1] / 8.0)
        count = int(min(np.ceil(t[-1] / step), 4_000_000)) + 1
        tau = np.linspace(0.0, t[-1], count)
        samples = np.interp(tau, t, v1)
        width = max(1, int(round(window / (tau[1] - tau[0]))))
        width += 1 - width % 2  # odd: centred windows
        smoothed = uniform_filter1d(minimum_filter1d(samples, width, mode="nearest"),
                                    width, mode="nearest")
        updated = np.minimum(np.interp(t, tau, smoothed), v1)
        done = np.max(np.abs(updated - current)) <= 1e-9 * max(float(v1.max()), 1e-12)
        current = updated
        if done:
            break
    return current


def _Reachable(v, ds, max_acceleration) -> np.ndarray:
    """``v`` lowered to a speed reachable with the tangential acceleration on a grid of
    steps ``ds`` (braking into and speeding up out of every low point)."""
    v = np.array(v, dtype=float)
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2.0 * max_acceleration * ds[i]))
    for i in range(1, len(v)):
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2.0 * max_acceleration * ds[i - 1]))
    return v


def _TimeAlong(s, v) -> np.ndarray:
    """Time at each grid point travelling at v (linear in time between them)."""
    with np.errstate(divide="ignore", over="ignore"):
        dt = 2.0 * np.diff(s) / (v[:-1] + v[1:])
    return np.concatenate([[0.0], np.cumsum(dt)])


@dataclass
class _KnotData:
    dq: np.ndarray  # q'(s), (N+1, nq)
    d2q: np.ndarray  # q''(s)
    w: np.ndarray  # ω_WE per metre, in W, (N+1, 3)
    p: np.ndarray  # v_WE per metre, in W
    w_capped: np.ndarray  # the part of w the angular cap counts (w less the free spin)


def _Knots(plant, frame_E, path, grid, free_spin_axis_E=None) -> _KnotData:
    dq = np.array([path.EvalDerivative(x, 1)[:, 0] for x in grid])
    # The joint path is a cubic Hermite spline (C¹): q'' steps at its samples, and
    # Toppra, evaluating one side there, bounds only that side's q̈. The knots keep the
    # larger side per joint, which the limit is then held under (at s̈ = 0): on the led
    # blade's U-turn joint 4's q'' was −12400 rad/m² on one side of a sample and −30500
    # on the other, and the plan used 0.87-0.9 of its acceleration where it budgets 0.8.
    d2q = np.array([path.EvalDerivative(x, 2)[:, 0] for x in grid])
    side = 1e-9 * max(1.0, float(np.max(np.abs(grid))))
    before = np.array([path.EvalDerivative(max(x - side, grid[0]), 2)[:, 0] for x in grid])
    d2q = np.where(np.abs(before) > np.abs(d2q), before, d2q)
    context = plant.CreateDefaultContext()
    world = plant.world_frame()
    w, p = np.empty((len(grid), 3)), np.empty((len(grid), 3))
    w_capped = w if free_spin_axis_E is None else np.empty((len(grid), 3))
    for i, x in enumerate(grid):
        plant.SetPositions(context, path.value(x)[:, 0])
        J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame_E,
                                              np.zeros(3), world, world)
        V = J @ dq[i]
        w[i], p[i] = V[:3], V[3:]
        if free_spin_axis_E is not None:
            b_W = frame_E.CalcRotationMatrixInWorld(context).matrix() @ free_spin_axis_E
            w_capped[i] = w[i] - (w[i] @ b_W) * b_W
    return _KnotData(dq=dq, d2q=d2q, w=w, p=p, w_capped=w_capped)


def _StaticBound(knots, velocity, acceleration, speed, box) -> np.ndarray:
    """ṡ at each knot with s̈ = 0 allowed by every constraint Toppra is given: a speed
    it can start or end at there."""
    with np.errstate(divide="ignore", over="ignore"):
        bound = np.minimum(velocity / np.abs(knots.dq), np.sqrt(
            acceleration / np.abs(knots.d2q))).min(axis=1)
        bound = np.minimum(bound, speed / np.linalg.norm(knots.p, axis=1))
        bound = np.minimum(bound, box / np.abs(knots.w).max(axis=1))
    return np.minimum(bound, speed)


def ToppraProfile(path, plant, frame_E, grid, *, velocity, acceleration, speed,
                  angular_box=math.inf, start, end):
    """Drake's Toppra on the joint path ``path`` (a Trajectory q(s)) at the knots
    ``grid``: |q̇| ≤ velocity, |q̈| ≤ acceleration, |v_WE| ≤ speed and |ω_WE,i| ≤
    angular_box per axis of W. Starts at ṡ = ``start`` and ends at ``end``; a start
    Toppra finds not controllable is lowered to the most it allows, an end from which
    its backward pass fails is halved (down to rest). Returns (ṡ at the knots, s̈ on
    each interval), or None if it fails even from rest; raises RuntimeError naming
    ``speed`` where Drake's solver itself fails (a failed assertion, a few nm/s)."""
    box = angular_box
    start, end = float(start), float(end)
    # Solved with s in millimetres: in metres x = ṡ² is ~1e-5 at a few mm/s while a
    # lead U-turn's wrist has q'' up to 5e6 rad/m², and Toppra's LPs fail within their
    # tolerances even from rest ("failed to find the maximum path acceleration"); in mm
    # x ~ 10 and q'' ~ 5 rad/mm². Joint and frame rates (q' ṡ) do not change with it.
    scaled = copy.copy(path)
    scaled.ScaleTime(_TOPPRA_SCALE)
    toppra = Toppra(scaled, plant, np.asarray(grid, dtype=float) * _TOPPRA_SCALE)
    toppra.AddJointVelocityLimit(-velocity, velocity)
    toppra.AddJointAccelerationLimit(-acceleration, acceleration)
    toppra.AddFrameTranslationalSpeedLimit(frame_E, speed)
    if np.isfinite(box):
        bound = np.concatenate([np.full(3, box), np.full(3, np.inf)])
        toppra.AddFrameVelocityLimit(frame_E, -bound, bound)
    drake_log = logging.getLogger("drake")
    handler = _DrakeLog()
    drake_log.addHandler(handler)
    propagate, drake_log.propagate = drake_log.propagate, False
    try:
        solution = None
        for _ in range(40):
            handler.messages.clear()
            try:
                solution = toppra.SolvePathParameterization(start * _TOPPRA_SCALE,
                                                            end * _TOPPRA_SCALE)
            except SystemExit as error:
                # pydrake raises a failed DRAKE_DEMAND as SystemExit. At tool speeds
                # of a few nm/s (ṡ² ~ 1e-12 mm²/s², within the tolerances of its LP
                # solves; 1e-9 m/s on a line in joint space, and in metres 3e-6 m/s
                # already) the times of its solution fail PiecewiseTrajectory's check
                # on them: the caller falls back as for any Toppra failure.
                raise RuntimeError(
                    f"ToppraSpeedLimit: Drake's Toppra fails at the speed {speed:g} m/s "
                    f"({str(error).strip()})") from None
            if solution is not None or (start == 0.0 and end == 0.0):
                break
            # "Initial velocity not controllable. x not in (lo, hi)": start at √hi.
            found = [re.search(r"not controllable\. \S+ not in \(\S+, ([^)]+)\)", m)
                     for m in handler.messages]
            found = [f for f in found if f]
            if found and start > 0:
                start = (math.sqrt(max(float(found[0].group(1)), 0.0)) * (1.0 - 1e-9)
                         / _TOPPRA_SCALE)
            elif end > 0:
                # The backward pass fails from the end speed: a slower end.
                end = 0.5 * end if end > 1e-3 * speed else 0.0
            else:
                start = 0.0
    finally:
        drake_log.removeHandler(handler)
        drake_log.propagate = propagate
    if solution is None:
        return None
    times = solution.get_segment_times()
    sdot = solution.derivative(1)
    v = np.array([sdot.value(t)[0, 0] for t in times]) / _TOPPRA_SCALE
    v = np.maximum(v, 0.0)
    u = np.diff(v ** 2) / (2.0 * np.diff(grid))
    return v, u


def _Traps(v) -> np.ndarray:
    """Interior knots far below both neighbours (Toppra's greedy forward pass forced to
    ṡ ≈ 0 by a corner of the discretized problem)."""
    inner = v[1:-1]
    return np.flatnonzero(inner < _TRAP_RATIO * np.minimum(v[:-2], v[2:])) + 1


def _Grid(s, spacing) -> np.ndarray:
    """The points ``s`` with each interval split evenly into pieces at most ``spacing``."""
    pieces = np.maximum(1, np.ceil(np.diff(s) / spacing * (1 + 1e-12)).astype(int))
    parts = [np.linspace(s[i], s[i + 1], pieces[i] + 1)[:-1] for i in range(len(s) - 1)]
    return np.concatenate(parts + [s[-1:]])


def _Array(name, value, ndim) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"ToppraSpeedLimit: {name} must be numbers") from None
    if array.ndim != ndim:
        raise ValueError(f"ToppraSpeedLimit: {name} must be {ndim}-D, got shape "
                         f"{array.shape}")
    if not np.all(np.isfinite(array)):
        index = tuple(int(i) for i in np.argwhere(~np.isfinite(array))[0])
        raise ValueError(f"ToppraSpeedLimit: {name}{list(index)} is not finite")
    return array
