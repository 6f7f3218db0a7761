"""How the tool travels along the path: the travel modes and heading policies of
``controller.travel`` and ``controller.heading`` (README, "Travel modes").

- ``tool_axis``: the paper's kinematic model taken literally (eq. 12): the tool translates
  along an axis fixed in its own frame (+Y_E), and the direction law turns the whole tool
  onto the converging-path tangent, so the wrist turns with every bend of the path.
- ``tool_plane``: the paper's §5 ("the direction of velocity vector can be any direction
  from the linear combination of X_e and Y_e axes"): the tool translates along the
  converging-path tangent itself, whatever its heading; orientation control keeps the
  approach axis on the surface normal (with the CAM lead and tilt angles) and steers the
  heading about it by a policy:

  - ``hold``: no turn about the approach axis but what keeping it on the turning normal
    needs (the heading is carried along the surface, not steered);
  - ``follow``: the travel axis follows the tangent's direction within the tool's plane
    through a rate- and acceleration-limited filter (for tools that need a direction);
  - ``reverse``: as ``follow``, onto the *line* of the path (its tangent's line averaged
    over ``reverse_window`` of path either side, so a U-turn between parallel passes does
    not turn it while a long bend does), +line or −line whichever is nearer the heading,
    switched with hysteresis: the paper's Fig. 5, where pass C→D runs along −Y_E
    "because the end-effector cannot rotate 180°".

The functions here are the geometry of those modes, on plain 3-vectors, shared by the
controller (each tick) and the planner (the tool's pose along the whole path).
"""

import bisect
import math
from dataclasses import dataclass

import numpy as np

from drake_pathfollow.control import vector3

TRAVEL_MODES = ("tool_plane", "tool_axis")
HEADING_POLICIES = ("hold", "follow", "reverse")


@dataclass(frozen=True)
class TravelSettings:
    """The travel mode and its heading policy (each field is ControllerConfig's of the
    same name, documented there), angles in rad, rates in rad/s and rad/s², the window
    in m. Lead and tilt follow the CAM convention against the path frame (x along the
    path, z the outward surface normal, y = z × x): the tool's axis (away from the
    surface) tipped by lead_angle about y towards the travel, by tilt_angle about x."""

    mode: str = "tool_plane"
    heading: str = "hold"
    lead_angle: float = 0.0
    tilt_angle: float = 0.0
    heading_gain: float = 2.0
    max_heading_rate: float = 0.5
    max_heading_acceleration: float = 2.0
    reverse_hysteresis: float = 0.35
    reverse_window: float = 0.03

    def __post_init__(self):
        if self.mode not in TRAVEL_MODES:
            raise ValueError(f"travel mode '{self.mode}' is not one of "
                             f"{', '.join(TRAVEL_MODES)}")
        if self.heading not in HEADING_POLICIES:
            raise ValueError(f"heading policy '{self.heading}' is not one of "
                             f"{', '.join(HEADING_POLICIES)}")
        for name in ("lead_angle", "tilt_angle"):
            value = getattr(self, name)
            if not (math.isfinite(value) and abs(value) < math.radians(60)):
                raise ValueError(f"{name} must be within ±60° (±1.047 rad), got {value}")
        if self.mode == "tool_axis" and self.lead_angle != 0.0:
            raise ValueError(
                "lead_angle needs travel tool_plane: with tool_axis the travel axis lies "
                "along the path, so the approach axis cannot lean along it")
        for name in ("heading_gain", "max_heading_rate", "max_heading_acceleration"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value}")
        if not (math.isfinite(self.reverse_window) and self.reverse_window > 0):
            raise ValueError(f"reverse_window must be > 0 m, got {self.reverse_window}")
        if not 0 <= self.reverse_hysteresis < math.pi / 2:
            raise ValueError(f"reverse_hysteresis must be in [0, π/2), got "
                             f"{self.reverse_hysteresis}")


def Cross(a, b) -> np.ndarray:
    """a × b of two 3-vectors (np.cross costs ten times as much on them)."""
    return np.array(vector3.Cross(vector3.Floats(a), vector3.Floats(b)))


# Each function below takes and returns numpy arrays (the planner's and the tests' way)
# and is a wrapper of its core on 3-tuples of floats, …OnFloats, which the controller
# calls once a tick (control.vector3 says why): one copy of the maths.

def DesiredApproachAxisInPlane(dP, normal, lead_angle: float, tilt_angle: float) -> np.ndarray:
    """b_d, the approach axis (into the surface) the tool_plane mode keeps: −u with
    u = cos τ (cos λ z + sin λ x) − sin τ y in the path frame x = P̄'/|P̄'|, z = the unit
    normal (perpendicular to P̄'), y = z × x (λ the lead, τ the tilt angle)."""
    return np.array(DesiredApproachAxisInPlaneOnFloats(
        vector3.Floats(dP), vector3.Floats(normal), lead_angle, tilt_angle))


def DesiredApproachAxisInPlaneOnFloats(dP, normal, lead_angle: float,
                                       tilt_angle: float) -> tuple:
    z = normal
    if lead_angle == 0.0 and tilt_angle == 0.0:
        return (-z[0], -z[1], -z[2])
    x = vector3.Unit(dP)
    y = vector3.Cross(z, x)
    cl, sl = math.cos(lead_angle), math.sin(lead_angle)
    ct, st = math.cos(tilt_angle), math.sin(tilt_angle)
    return tuple(-(ct * (cl * z[i] + sl * x[i]) - st * y[i]) for i in range(3))


def RotateAbout(axis, vector, angle: float) -> np.ndarray:
    """``vector`` turned by ``angle`` about the unit ``axis`` (Rodrigues)."""
    return np.array(RotateAboutOnFloats(vector3.Floats(axis), vector3.Floats(vector), angle))


def RotateAboutOnFloats(k, vector, angle: float) -> tuple:
    c, s = math.cos(angle), math.sin(angle)
    kxv = vector3.Cross(k, vector)
    kv = vector3.Dot(k, vector)
    return tuple(vector[i] * c + kxv[i] * s + k[i] * kv * (1.0 - c) for i in range(3))


def AlignmentRate(b, b_desired, gain: float) -> np.ndarray:
    """gain · angle · unit(b × b_d): the angular velocity turning the unit vector b onto
    b_d about the shortest axis (none about b itself); zero when they agree."""
    return np.array(AlignmentRateOnFloats(vector3.Floats(b), vector3.Floats(b_desired),
                                          gain))


def AlignmentRateOnFloats(b, b_desired, gain: float) -> tuple:
    c = vector3.Cross(b, b_desired)
    sine = vector3.Norm(c)
    if sine < 1e-15:
        return vector3.ZERO
    angle = math.atan2(sine, vector3.Dot(b, b_desired))
    return vector3.Scale(gain * angle / sine, c)


def SignedAngleAbout(axis, a, b) -> float:
    """Signed angle about ``axis`` from a to b (both taken perpendicular to it), rad
    (any 3-vectors: arrays or tuples)."""
    Dot = vector3.Dot
    return math.atan2(Dot(axis, vector3.Cross(a, b)), Dot(a, b) - Dot(axis, a) * Dot(axis, b))


def HeadingTarget(direction, b) -> np.ndarray | None:
    """The travel direction within the tool's plane: ``direction`` made perpendicular to
    the approach axis b (unit), or None where it is along b."""
    target = HeadingTargetOnFloats(vector3.Floats(direction), vector3.Floats(b))
    return None if target is None else np.array(target)


def HeadingTargetOnFloats(direction, b) -> tuple | None:
    g = vector3.AddScaled(direction, -vector3.Dot(direction, b), b)
    norm = vector3.Norm(g)
    if norm < 1e-9 * max(vector3.Norm(direction), 1e-300):
        return None
    return (g[0] / norm, g[1] / norm, g[2] / norm)


class DirectionTable:
    """A unit vector along the path, tabulated at increasing s̄ and interpolated
    (renormalised); clamped at the ends.

    Without ``rates`` the interpolation is linear. With ``rates`` (dv/ds̄ at each row,
    (n, 3)) it is the cubic Hermite spline of each component: the vector's rate is then
    continuous across the rows. The held wrist's heading needs that: its feed-forward
    is the table's rate, and a linear table makes it a staircase that steps at every row
    (rows 0.25 mm apart on vertical_stretch's corner: at 15 mm/s a step every 4 ticks,
    joints 4 and 6 kicked to their acceleration limits and the diff IK scaling the
    twist to α 0.45)."""

    def __init__(self, sbar, vectors, rates=None):
        sbar = np.asarray(sbar, dtype=float)
        vectors = np.asarray(vectors, dtype=float)
        if (sbar.ndim != 1 or len(sbar) < 2 or vectors.shape != (len(sbar), 3)
                or not np.all(np.diff(sbar) > 0)):
            raise ValueError("DirectionTable: needs 2 or more increasing s̄ and one "
                             "3-vector per s̄")
        if rates is not None:
            rates = np.asarray(rates, dtype=float)
            if rates.shape != vectors.shape or not np.all(np.isfinite(rates)):
                raise ValueError(f"DirectionTable: rates must be finite and of the "
                                 f"vectors' shape {vectors.shape}, got {rates.shape}")
        self._uniform = bool(np.allclose(np.diff(sbar), sbar[1] - sbar[0]))
        self._step = float(sbar[1] - sbar[0])
        # Kept as floats only: the tick's route reads them (OnFloats).
        self._sbar_list = sbar.tolist()
        self._vector_list = [tuple(v) for v in vectors.tolist()]
        # Hermite: each row's rate times the interval after it and before the next, so
        # that a tick needs no multiplication by h.
        self._hermite = None
        if rates is not None:
            h = np.diff(sbar)[:, None]
            self._hermite = list(zip((rates[:-1] * h).tolist(), (rates[1:] * h).tolist()))

    def __call__(self, sbar: float) -> np.ndarray:
        return np.array(self.OnFloats(float(sbar)))

    def OnFloats(self, sbar: float) -> tuple:
        """The unit vector at ``sbar`` as a 3-tuple of floats."""
        grid = self._sbar_list
        last = len(grid) - 1
        if self._uniform:
            u = min(max((sbar - grid[0]) / self._step, 0.0), float(last))
            k = min(int(u), last - 1)
            f = u - k
        else:
            k = min(max(bisect.bisect_left(grid, sbar) - 1, 0), last - 1)
            f = min(max((sbar - grid[k]) / (grid[k + 1] - grid[k]), 0.0), 1.0)
        a, b = self._vector_list[k], self._vector_list[k + 1]
        if self._hermite is None:
            g = 1.0 - f
            v = (a[0] * g + b[0] * f, a[1] * g + b[1] * f, a[2] * g + b[2] * f)
        else:
            da, db = self._hermite[k]
            f2 = f * f
            f3 = f2 * f
            h00 = 2.0 * f3 - 3.0 * f2 + 1.0
            h10 = f3 - 2.0 * f2 + f
            h01 = 1.0 - h00
            h11 = f3 - f2
            v = (h00 * a[0] + h10 * da[0] + h01 * b[0] + h11 * db[0],
                 h00 * a[1] + h10 * da[1] + h01 * b[1] + h11 * db[1],
                 h00 * a[2] + h10 * da[2] + h01 * b[2] + h11 * db[2])
        n = vector3.Norm(v)
        return (v[0] / n, v[1] / n, v[2] / n)


# PathLine: the anisotropy (λ1 − λ2)/(λ1 + λ2) of the windowed line tensor from which a
# direction dominates it and the line follows it; below, no direction is the path's (a
# 90° zigzag's legs: 0.1–0.2; a circle or spiral of radius under ~30 mm with the default
# window; a rectangle's corner), and the line turns evenly across the stretch onto the
# next dominant direction, or is held to the path's end.
LINE_DOMINANT_ANISOTROPY = 0.55
# PathLine: a turn of the line from one side of the signed line to the other within this
# of 90° is a tie (a rectangle's corner: the sides' lines are perpendicular, so +line and
# −line are equally near), rad.
LINE_TIE_ANGLE = math.radians(20.0)


def _Slerp(a, b, fraction: float) -> np.ndarray:
    """The unit vector ``fraction`` of the way from unit a to unit b on their arc."""
    angle = math.atan2(float(np.linalg.norm(np.cross(a, b))), float(a @ b))
    if angle < 1e-12:
        return b
    return (math.sin((1.0 - fraction) * angle) * a + math.sin(fraction * angle) * b) / (
        math.sin(angle))


class PathLine(DirectionTable):
    """The line of the path at s̄, L(s̄), tabulated every ``spacing`` m and interpolated,
    signed, and carried along the path from its start. e1 is the dominant axis of the
    tangent's line tensor t tᵀ averaged about s̄ with a triangle of half-width
    √2·``window`` (the second moment of a box of ``window`` either side; normalised by
    its part on the path at the ends):

    - where a direction dominates the tensor (anisotropy (λ1 − λ2)/(λ1 + λ2) at least
      LINE_DOMINANT_ANISOTROPY) L follows e1, keeping its sign continuous. Between
      parallel passes joined by a U-turn of radius R < 2·window/π the passes outweigh the
      turn, so L stays along the passes through it; along a bend longer than the window
      L follows the tangent.
    - where none does (a 90° zigzag's legs: 0.11; a circle of radius under ~33 mm with
      the 30 mm window, a spiral in it; a rectangle's corner) the line is not the
      path's: L turns evenly across the stretch from where it was onto the signed e1
      where a direction dominates again, or is held to the end. Within a window of the
      ends (clipped, so less path, more anisotropic) a row counts as no more anisotropic
      than the nearest unclipped one. At the start, if nothing dominates, e1 is taken of
      the tensor plus the mean tangent's c cᵀ (a zigzag's overall direction); L(0) is
      signed along the first tangent.
    - across such a stretch between two perpendicular lines (within LINE_TIE_ANGLE: a
      rectangle's corner) +e1 and −e1 are equally near, a tie, and L turns back towards
      the line it last turned away from (the first time, with the tangent): a 90° corner
      cannot be taken with less than a quarter turn either way, but the heading then
      alternates between the two sides' lines instead of winding by a quarter turn a
      corner.
    - L turns at most π/(2·window) rad per metre (the tangent's rate on the tightest bend
      it follows, R = 2·window/π)."""

    def __init__(self, path, window: float, spacing: float = 0.5e-3):
        count = max(8, int(math.ceil(path.length / spacing)) + 1)
        sbar = np.linspace(0.0, path.duration, count)
        t = path.velocity(sbar)
        t /= np.linalg.norm(t, axis=1)[:, None]
        tensor = np.einsum("ki,kj->kij", t, t).reshape(count, 9)
        step = path.length / (count - 1)
        # A triangle of half-width √2·window has the box of half-width window's second
        # moment: the same share of a U-turn in the average.
        half = max(1, round(math.sqrt(2.0) * window / step))
        # Weighted by a triangle (1 − |u|/(√2·window)), normalised by its part on the path
        # (clipped at the ends): a box window's edges let a periodic path's tensor
        # swing with the window's phase (a 90° zigzag of 18 mm legs in a 60 mm box:
        # anisotropy 0.1–0.24, the line ±30°), the triangle's leave a fifth of that.
        kernel = 1.0 - np.abs(np.arange(-half, half + 1)) / (half + 1)

        def Windowed(column):
            return np.convolve(column, kernel)[half:half + count]

        norm = Windowed(np.ones(count))
        mean = (np.column_stack([Windowed(tensor[:, j]) for j in range(9)])
                / norm[:, None]).reshape(count, 3, 3)
        chord_weighted = np.column_stack([Windowed(t[:, j]) for j in range(3)]) / norm[:, None]
        values, vectors = np.linalg.eigh(mean)
        e1 = vectors[:, :, 2]
        anisotropy = (values[:, 2] - values[:, 1]) / np.maximum(
            values[:, 2] + values[:, 1], 1e-300)
        # Within a window of the ends the window is clipped, and less path looks more
        # anisotropic (the first 42 mm of a 20 mm circle have a direction, the circle
        # has none): those rows count as anisotropic only as far as the nearest
        # unclipped window is.
        first = min(half, (count - 1) // 2)
        last = max(count - 1 - half, first)
        anisotropy[:first] = np.minimum(anisotropy[:first], anisotropy[first])
        anisotropy[last + 1:] = np.minimum(anisotropy[last + 1:], anisotropy[last])
        dominant = anisotropy >= LINE_DOMINANT_ANISOTROPY
        line = np.empty((count, 3))
        if dominant[0]:
            line[0] = e1[0]
        else:
            # The tensor plus the chord's (the mean tangent's) c cᵀ: a 90° zigzag's
            # overall direction.
            chord = chord_weighted[0]
            line[0] = np.linalg.eigh(mean[0] + np.outer(chord, chord))[1][:, 2]
        if line[0] @ t[0] < 0:
            line[0] = -line[0]
        max_turn = math.pi / (2.0 * window) * step
        tie = math.sin(LINE_TIE_ANGLE)
        # The next row at which a direction dominates, from each row on.
        following = np.full(count + 1, -1)
        for k in range(count - 1, -1, -1):
            following[k] = k if dominant[k] else following[k + 1]
        # The line L turned away from at the last tie; the signed e1 of the row before;
        # across a stretch with no dominant direction: where it began, the line there,
        # where it ends and the signed e1 there.
        left, axis = None, line[0]
        gap_start, gap_line, gap_end, gap_axis = 0, line[0], -1, None
        for k in range(1, count):
            previous = line[k - 1]
            if dominant[k]:
                axis = e1[k] if e1[k] @ axis >= 0 else -e1[k]
                goal = axis
            else:
                if dominant[k - 1] or k == 1:
                    # A stretch with no dominant direction begins: the line turns
                    # evenly across it onto the e1 where one dominates again, the
                    # sign decided once.
                    gap_start, gap_line, gap_end = k - 1, previous.copy(), following[k]
                    gap_axis = None
                    if gap_end >= 0:
                        gap_axis = e1[gap_end]
                        if abs(float(gap_axis @ previous)) < tie:
                            # A tie (a rectangle's corner): back towards the line last
                            # turned away from, else with the path's tangent there.
                            reference = left if left is not None else t[gap_end]
                            left = previous.copy()
                        else:
                            reference = previous
                        if gap_axis @ reference < 0:
                            gap_axis = -gap_axis
                        axis = gap_axis
                if gap_axis is None:
                    goal = gap_line  # to the path's end: held
                else:
                    goal = _Slerp(gap_line, gap_axis,
                                  (k - gap_start) / (gap_end - gap_start))
            angle = math.atan2(vector3.Norm(vector3.Cross(previous, goal)),
                               float(previous @ goal))
            turn = min(angle, max_turn)
            if turn > 0.0 and angle > 1e-12:
                rotation_axis = Cross(previous, goal)
                rotation_axis /= np.linalg.norm(rotation_axis)
                current = RotateAbout(rotation_axis, previous, turn)
            else:
                current = previous
            line[k] = current / np.linalg.norm(current)
        super().__init__(sbar, line)
        # At the table's rows: the tensor's anisotropy and dominant axis (diagnostics).
        self.anisotropy, self.axis = anisotropy, e1


def BaseAzimuthRate(p_W, v_W) -> float:
    """φ̇: how fast the point p_W moving at v_W goes round the Z_W axis (the robot's
    base joint), (p × v)_z / (p_x² + p_y²), rad/s; 0 on the axis."""
    r2 = p_W[0] * p_W[0] + p_W[1] * p_W[1]
    if r2 < 1e-12:
        return 0.0
    return (p_W[0] * v_W[1] - p_W[1] * v_W[0]) / r2


def ReverseSign(a, target, sign: float, hysteresis: float) -> float:
    """The sign (+1 or −1) of the tangent the reverse policy steers the travel axis a
    onto: ``sign`` kept unless the heading is more than 90° + ``hysteresis`` from
    sign·target."""
    if sign * vector3.Dot(a, target) < -math.sin(hysteresis):
        return -sign
    return sign


def HeadingRate(error: float, feedforward: float, previous: float,
                settings: TravelSettings, period: float) -> float:
    """The turn rate about the approach axis of the follow and reverse policies:
    feedforward + gain·error, at most max_heading_rate, and changed from the previous
    tick's by at most max_heading_acceleration·period."""
    rate = feedforward + settings.heading_gain * error
    limit = settings.max_heading_rate
    rate = min(max(rate, -limit), limit)
    step = settings.max_heading_acceleration * period
    return min(max(rate, previous - step), previous + step)
