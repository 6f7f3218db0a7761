"""The tool speed along the path: a ramp from rest to v, constant v, and a stop exactly at
the path end, within acceleration and jerk limits (DESIGN.md §4, "what a real cell needs").
"""

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class SpeedProfile:
    """Speed command as a function of time since start and of distance left on the path.

    Ramp-in: v·S(t/T) with the smoothstep S(x) = 3x² − 2x³, whose peak acceleration
    1.5 v/T and jerk 6 v/T² set T = max(1.5 v / a_max, √(6 v / j_max)).
    Stop: the ramp-in played backwards in distance. With τ the time left, the stop is
    v·S(τ/T), which has covered r = v T (x³ − x⁴/2), x = τ/T, so the speed allowed at a
    distance r from the end solves that quartic for x. The same bounds on acceleration and
    jerk hold, and the tool arrives at the end at rest in finite time (v ∝ r^(2/3) there).
    """

    speed: float
    max_acceleration: float
    max_jerk: float
    # Derived once (the profile is called every control tick), plain floats.
    ramp_time: float = field(init=False, repr=False, compare=False)
    stopping_distance: float = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        for name in ("speed", "max_acceleration", "max_jerk"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"SpeedProfile: {name} must be > 0, got {value}")
        ramp_time = max(1.5 * float(self.speed) / float(self.max_acceleration),
                        math.sqrt(6.0 * float(self.speed) / float(self.max_jerk)))
        object.__setattr__(self, "ramp_time", ramp_time)
        # Distance from full speed to rest, m (v T / 2).
        object.__setattr__(self, "stopping_distance", 0.5 * float(self.speed) * ramp_time)

    def ramp_in(self, t: float) -> float:
        x = min(max(t / self.ramp_time, 0.0), 1.0)
        return self.speed * x * x * (3.0 - 2.0 * x)

    def stopping_speed(self, remaining: float) -> float:
        if remaining >= self.stopping_distance:
            return self.speed
        if remaining <= 0.0:
            return 0.0
        rho = remaining / (self.speed * self.ramp_time)
        # Newton on x³ − x⁴/2 = ρ from the small-x solution x ≈ ρ^(1/3); the function is
        # increasing and convex enough on (0, 1] that this converges in a few steps.
        x = min(rho ** (1.0 / 3.0), 1.0)
        for _ in range(30):
            f = x ** 3 - 0.5 * x ** 4 - rho
            df = x * x * (3.0 - 2.0 * x)
            step = f / df
            x = min(max(x - step, 0.5 * x), 1.0)
            if abs(step) < 1e-15:
                break
        return self.speed * x * x * (3.0 - 2.0 * x)

    def __call__(self, t: float, remaining: float) -> float:
        return min(self.speed, self.ramp_in(t), self.stopping_speed(remaining))
