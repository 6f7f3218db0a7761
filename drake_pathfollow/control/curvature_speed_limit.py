"""A speed limit along the path from how fast the tool must turn there.

The paper travels at constant v. In a tight turn at finishing speeds that asks more of
the wrist than it has: the tool frame (travel axis along the tangent, approach axis
against the normal) turns at v·w_s, with w_s its rotation per metre of path, and its
angular acceleration includes v²·dw_s/ds, which at a curvature change (a straight
entering a 15 mm U-turn) is far beyond the joints' acceleration limits at 100 mm/s. This
table caps the speed so both stay within a margin of the limits, then makes the cap
reachable with the tangential acceleration limit (a backward pass for braking into a
turn, a forward pass for speeding up out of it). At the paper's 2–8 mm/s it never binds
on the shipped paths.
"""

import numpy as np

from drake_pathfollow.path import DesiredPath


class CurvatureSpeedLimit:
    """v_max(s̄) for a path, tabulated on a grid of arc length.

    Args:
        path: the desired path.
        max_angular_speed: tool angular speed allowed, rad/s.
        max_angular_acceleration: tool angular acceleration allowed, rad/s².
        max_acceleration: tangential acceleration to brake and speed up with, m/s².
        margin: fraction of the angular limits to plan for (the rest is for feedback).
        spacing: grid spacing along the path, m.
        caps: further speed limits to respect, each (s̄ samples, v_max there) (e.g. the
            joints' JointSpeedBound), interpolated onto the grid before the speed is
            made reachable.
        frames: the tool's rotation matrices R_WE at an array of s̄, (K, 3, 3), as the
            travel mode orients it (default: the travel axis along the tangent, the
            approach axis against the normal: tool_axis).
    """

    def __init__(self, path: DesiredPath, *, max_angular_speed: float,
                 max_angular_acceleration: float, max_acceleration: float,
                 margin: float = 0.8, spacing: float = 0.5e-3, caps=(), frames=None):
        for name, value in (("max_angular_speed", max_angular_speed),
                            ("max_angular_acceleration", max_angular_acceleration),
                            ("max_acceleration", max_acceleration), ("spacing", spacing)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"CurvatureSpeedLimit: {name} must be > 0, got {value}")
        if not 0 < margin <= 1:
            raise ValueError(f"CurvatureSpeedLimit: margin must be in (0, 1], got {margin}")
        count = max(8, int(np.ceil(path.length / spacing)) + 1)
        self._sbar = np.linspace(0.0, path.duration, count)
        ds = path.length / (count - 1)
        frames = (_ToolFrames(path, self._sbar) if frames is None
                  else np.asarray(frames(self._sbar), dtype=float))
        # Rotation between neighbouring frames, per metre: w_s (rad/m) at midpoints.
        relative = np.einsum("kji,kjl->kil", frames[:-1], frames[1:])
        cosine = np.clip((np.trace(relative, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
        w_mid = np.arccos(cosine) / ds
        w = np.interp(np.arange(count), np.arange(count - 1) + 0.5, w_mid)
        dw_ds = np.abs(np.gradient(w, ds))
        v = np.full(count, path.speed)
        with np.errstate(divide="ignore"):
            v = np.minimum(v, margin * max_angular_speed / w)
            v = np.minimum(v, np.sqrt(margin * max_angular_acceleration / dw_ds))
        # The turns' own bound, kept to tell afterwards which bound holds the speed.
        self._v_turns_raw = v.copy()
        self._v_turns = None
        self._ds, self._max_acceleration = ds, max_acceleration
        for sbar_cap, v_cap in caps:
            v = np.minimum(v, np.interp(self._sbar, sbar_cap, v_cap))
        self._v = _Reachable(v, ds, max_acceleration)
        self._w = w

    @property
    def minimum(self) -> float:
        """The lowest speed the limit asks for anywhere on the path, m/s."""
        return float(self._v.min())

    @property
    def maximum(self) -> float:
        """The highest speed the limit allows anywhere on the path, m/s (inf where
        nothing limits it)."""
        return float(self._v.max())

    def rotation_per_metre(self, sbar) -> np.ndarray:
        """w_s: how fast the tool frame turns per metre of path at s̄, rad/m."""
        return np.interp(sbar, self._sbar, self._w)

    def __call__(self, sbar) -> float:
        return float(np.interp(sbar, self._sbar, self._v))

    def turn_limit(self, sbar) -> float:
        """The limit at s̄ from the tool's turns alone, without the caps (m/s): where it
        equals the limit, the turns hold the speed, elsewhere a cap does."""
        if self._v_turns is None:
            self._v_turns = _Reachable(self._v_turns_raw, self._ds, self._max_acceleration)
        return float(np.interp(sbar, self._sbar, self._v_turns))


def _Reachable(v, ds, max_acceleration) -> np.ndarray:
    """``v`` lowered to a speed reachable with the tangential acceleration: braking into
    and speeding up out of every low point, on a grid ds apart."""
    v = np.array(v, dtype=float)
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2.0 * max_acceleration * ds))
    for i in range(1, len(v)):
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2.0 * max_acceleration * ds))
    return v


def _ToolFrames(path: DesiredPath, sbar: np.ndarray) -> np.ndarray:
    """Columns (tangent, −normal ⟂ tangent, their cross product) at each s̄, (K, 3, 3)."""
    tangent = path.velocity(sbar)
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]
    approach = -path.normal(sbar)
    approach -= tangent * np.sum(approach * tangent, axis=1)[:, None]
    approach /= np.linalg.norm(approach, axis=1)[:, None]
    return np.stack([tangent, approach, np.cross(tangent, approach)], axis=2)
