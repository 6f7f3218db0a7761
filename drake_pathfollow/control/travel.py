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
    linearly (renormalised); clamped at the ends."""

    def __init__(self, sbar, vectors):
        sbar = np.asarray(sbar, dtype=float)
        vectors = np.asarray(vectors, dtype=float)
        if (sbar.ndim != 1 or len(sbar) < 2 or vectors.shape != (len(sbar), 3)
                or not np.all(np.diff(sbar) > 0)):
            raise ValueError("DirectionTable: needs 2 or more increasing s̄ and one "
                             "3-vector per s̄")
        self._uniform = bool(np.allclose(np.diff(sbar), sbar[1] - sbar[0]))
        self._step = float(sbar[1] - sbar[0])
        # Kept as floats only: the tick's route reads them (OnFloats).
        self._sbar_list = sbar.tolist()
        self._vector_list = [tuple(v) for v in vectors.tolist()]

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
        g = 1.0 - f
        v = (a[0] * g + b[0] * f, a[1] * g + b[1] * f, a[2] * g + b[2] * f)
        n = vector3.Norm(v)
        return (v[0] / n, v[1] / n, v[2] / n)


class PathLine(DirectionTable):
    """The line of the path at s̄, L(s̄): the dominant direction of the tangent's line
    tensor t tᵀ averaged over ``window`` of arc length either side (clipped at the ends),
    tabulated every ``spacing`` m and interpolated; its sign is kept continuous along the
    path. Between parallel passes joined by a U-turn of radius R < 2·window/π the passes
    outweigh the turn, so L stays along the passes through it; along a bend longer than
    the window L follows the tangent."""

    def __init__(self, path, window: float, spacing: float = 0.5e-3):
        count = max(8, int(math.ceil(path.length / spacing)) + 1)
        sbar = np.linspace(0.0, path.duration, count)
        t = path.velocity(sbar)
        t /= np.linalg.norm(t, axis=1)[:, None]
        tensor = np.einsum("ki,kj->kij", t, t).reshape(count, 9)
        cumulative = np.vstack([np.zeros(9), np.cumsum(tensor, axis=0)])
        half = max(1, int(round(window / (path.length / (count - 1)))))
        low = np.clip(np.arange(count) - half, 0, count)
        high = np.clip(np.arange(count) + half + 1, 0, count)
        mean = ((cumulative[high] - cumulative[low]) / (high - low)[:, None]).reshape(
            count, 3, 3)
        _, vectors = np.linalg.eigh(mean)
        line = vectors[:, :, 2]
        # The eigenvector's sign is arbitrary: along the tangent at the start, then
        # continuous.
        if line[0] @ t[0] < 0:
            line[0] = -line[0]
        for k in range(1, count):
            if line[k] @ line[k - 1] < 0:
                line[k] = -line[k]
        super().__init__(sbar, line)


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
