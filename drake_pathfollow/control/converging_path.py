"""The converging path of Wen & Pagilla §3.2 and its time derivatives (DESIGN.md §4).

The converging path through the tool position p is Q(s̄) = P̄(s̄) + p_DC exp(β_s (s̄ − s̄_c)),
with D = P̄(s̄_c) the foot point of p and p_DC = p − p_D. Its tangent at the tool,
t = P̄'(s̄_c) + β_s p_DC, is the direction the tool should travel. Everything here takes the
path's derivatives at s̄_c as arguments, so it is testable by hand.
"""

import math
from dataclasses import dataclass

import numpy as np

from drake_pathfollow.control.vector3 import (
    Add, AddScaled, Dot, Floats, Norm, Scale)


@dataclass(frozen=True)
class ConvergingTangent:
    """The tangent t of the converging path at the tool and its time derivative."""

    # t = P̄'(s̄_c) + β_s p_DC, in W (m/s: s̄ is a time).
    t: np.ndarray
    # dt/dt along the motion ṗ of the tool, in W (m/s²).
    t_dot: np.ndarray
    # ds̄_c/dt: how fast the foot point moves along the path parameter (1 at speed v).
    sbar_c_dot: float


def FootPointRate(p_DC, dP, ddP, p_dot):
    """ds̄_c/dt for a tool moving at ṗ.

    Differentiating the foot-point condition (p − P̄(s̄_c))·P̄'(s̄_c) = 0 in time gives
    ṡ̄_c = ṗ·P̄' / (|P̄'|² − p_DC·P̄''). The denominator vanishes when the tool sits at the
    centre of curvature of the path (the projection is not unique there); callers get
    ±inf-free output by clamping the denominator to a small fraction of |P̄'|².
    """
    return FootPointRateOnFloats(Floats(p_DC), Floats(dP), Floats(ddP), Floats(p_dot))


def FootPointRateOnFloats(p_DC, dP, ddP, p_dot) -> float:
    """FootPointRate on 3-tuples of floats (the control tick's route)."""
    speed2 = Dot(dP, dP)
    denominator = speed2 - Dot(p_DC, ddP)
    floor = 1e-6 * speed2
    if abs(denominator) < floor:
        denominator = floor if denominator >= 0 else -floor
    return Dot(p_dot, dP) / denominator


def CalcConvergingTangent(p_DC, dP, ddP, p_dot, beta_s,
                          speed_scale: float = 1.0) -> ConvergingTangent:
    """The converging-path tangent at the tool and its rate for a tool moving at ṗ.

    Args:
        p_DC: tool position minus its foot point on the path (3,), m.
        dP, ddP: P̄'(s̄_c), P̄''(s̄_c) (3,), in m/s and m/s².
        p_dot: the tool's velocity (3,), m/s.
        beta_s: the converging rate β_s < 0, 1/s.
        speed_scale: k = v_plan / v in (0, 1], the speed the plan runs the path at there
            over the path's own speed v = |P̄'| (beyond the paper, whose speed is v
            everywhere): t = k P̄' + β_s p_DC, the converging path of the path as it is
            run. With the paper's t = P̄' + β_s p_DC a tool moving at k v leans towards
            the path by k times less, and converges k times slower (asked 0.15 m/s on a
            path the arm runs at 16 mm/s: a time constant of 4.6 s for β_s = −6).
    """
    t, t_dot, sbar_c_dot = ConvergingTangentOnFloats(
        Floats(p_DC), Floats(dP), Floats(ddP), Floats(p_dot), float(beta_s),
        float(speed_scale))
    return ConvergingTangent(t=np.array(t), t_dot=np.array(t_dot), sbar_c_dot=sbar_c_dot)


def ConvergingTangentOnFloats(p_DC, dP, ddP, p_dot, beta_s, speed_scale: float = 1.0):
    """CalcConvergingTangent on 3-tuples of floats: (t, ṫ, ṡ̄_c)."""
    sbar_c_dot = FootPointRateOnFloats(p_DC, dP, ddP, p_dot)
    t = AddScaled(Scale(speed_scale, dP), beta_s, p_DC)
    return t, TangentRateOnFloats(p_dot, dP, ddP, beta_s, sbar_c_dot, speed_scale), sbar_c_dot


def TangentRateOnFloats(p_dot, dP, ddP, beta_s, sbar_c_dot: float,
                        speed_scale: float = 1.0):
    """ṫ = k P̄'' ṡ̄_c + β_s (ṗ − P̄' ṡ̄_c) at the foot-point rate ṡ̄_c (ṗ_DC = ṗ − P̄' ṡ̄_c:
    the foot point slides along the path), on 3-tuples of floats; callers holding the
    foot point at a path end give the held rate. The scale's own rate (the plan's speed
    changing along the path) is left out: smooth, and slow against the direction law."""
    return Add(Scale(speed_scale * sbar_c_dot, ddP),
               Scale(beta_s, AddScaled(p_dot, -sbar_c_dot, dP)))


def LimitTilt(tangent: ConvergingTangent, p_DC, dP, ddP, p_dot, beta_s, normal,
              normal_rate, max_tilt: float, speed_scale: float = 1.0) -> ConvergingTangent:
    """The converging tangent with its lean out of the surface capped at ``max_tilt``.

    Beyond the paper. Far above (or below) the surface, t = P̄' + β_s p_DC points almost
    along the surface normal (|β_s| d_n ≫ v), and the paper's kinematic model, whose
    travel axis is fixed in the tool, can only follow it by pitching the whole tool
    towards the surface (by 86° from 5 mm above a 2 mm/s path at β_s = −6, into the
    wrist's limit). Here the normal part p_n n̂ of p_DC (n̂ the surface normal made
    perpendicular to P̄') enters t through a smooth saturation at c = v·tan(max_tilt):

        t = P̄' + β_s (p_DC − p_n n̂) − c tanh(|β_s| p_n / c) n̂,

    so the tool descends onto the path at up to max_tilt and bends onto it as the
    paper's does once |β_s p_n| ≪ c (the relative change is (|β_s p_n|/c)²/3: 0.5 %
    at 0.5 mm from the blade). Smooth, so that ṫ (the direction law's feed-forward)
    does not jump where the cap lets go. The part within the surface (the paper's
    experiments: a start beside the path) is untouched.

    Args:
        tangent: CalcConvergingTangent's result for the same p_DC, dP, ddP, p_dot, beta_s.
        normal: the surface normal at the foot point (3,), any length.
        normal_rate: its rate d(normal)/dt as the foot point moves (3,).
        max_tilt: the largest lean of t out of the surface, rad, in (0, π/2).
        speed_scale: CalcConvergingTangent's k: the cap is c = k v tan(max_tilt).
    """
    limited = LimitTiltOnFloats(
        Floats(tangent.t), Floats(tangent.t_dot), float(tangent.sbar_c_dot), Floats(p_DC),
        Floats(dP), Floats(ddP), Floats(p_dot), float(beta_s), Floats(normal),
        Floats(normal_rate), float(max_tilt), float(speed_scale))
    if limited is None:
        return tangent
    t, t_dot = limited
    return ConvergingTangent(t=np.array(t), t_dot=np.array(t_dot),
                             sbar_c_dot=tangent.sbar_c_dot)


def LimitTiltOnFloats(t, t_dot, sbar_c_dot, p_DC, dP, ddP, p_dot, beta_s, normal,
                      normal_rate, max_tilt, speed_scale: float = 1.0):
    """LimitTilt on 3-tuples of floats: the capped (t, ṫ), or None where nothing is
    capped (the normal along the path, or the tool on the surface)."""
    speed = Norm(dP)
    unit_tangent = (dP[0] / speed, dP[1] / speed, dP[2] / speed)
    T_n = Dot(unit_tangent, normal)
    in_plane = AddScaled(normal, -T_n, unit_tangent)
    norm = Norm(in_plane)
    limit = speed_scale * speed * math.tan(max_tilt)
    if norm < 1e-9 * max(Norm(normal), 1e-300):
        return None  # the normal along the path: no "out of the surface" to cap
    n_hat = (in_plane[0] / norm, in_plane[1] / norm, in_plane[2] / norm)
    p_n = Dot(p_DC, n_hat)
    if p_n == 0.0:
        return None
    # n̂ = m/|m| with m = n − T (T·n): ṁ = ṅ − Ṫ (T·n) − T (Ṫ·n + T·ṅ), where
    # Ṫ = (P̄'' − T (T·P̄'')) ṡ̄_c / |P̄'| turns with the path (the blade's camber).
    T_dot = Scale(sbar_c_dot / speed, AddScaled(ddP, -Dot(unit_tangent, ddP), unit_tangent))
    m_dot = AddScaled(AddScaled(normal_rate, -T_n, T_dot),
                      -(Dot(T_dot, normal) + Dot(unit_tangent, normal_rate)), unit_tangent)
    n_hat_dot = Scale(1.0 / norm, AddScaled(m_dot, -Dot(n_hat, m_dot), n_hat))
    gain = abs(beta_s)
    saturated = math.tanh(gain * p_n / limit)
    t = AddScaled(AddScaled(t, -beta_s * p_n, n_hat), -limit * saturated, n_hat)
    p_DC_dot = AddScaled(p_dot, -sbar_c_dot, dP)
    p_n_dot = Dot(p_DC_dot, n_hat) + Dot(p_DC, n_hat_dot)
    t_dot = AddScaled(
        AddScaled(AddScaled(t_dot, -beta_s, AddScaled(Scale(p_n_dot, n_hat), p_n, n_hat_dot)),
                  -limit * saturated, n_hat_dot),
        -gain * (1.0 - saturated * saturated) * p_n_dot, n_hat)
    return t, t_dot
