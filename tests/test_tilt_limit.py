"""LimitTilt: the converging tangent's lean out of the surface capped (beyond the paper),
by hand and against finite differences of t along a motion."""

import math

import numpy as np
import pytest

from drake_pathfollow.control.converging_path import CalcConvergingTangent, LimitTilt
from drake_pathfollow.path import DesiredPath

SPEED = 0.002
BETA_S = -6.0
MAX_TILT = math.pi / 4


def _limited(p_DC, dP=(SPEED, 0.0, 0.0), ddP=(0.0, 0.0, 0.0), p_dot=(SPEED, 0.0, 0.0),
             normal=(0.0, 0.0, 1.0), normal_rate=(0.0, 0.0, 0.0)):
    tangent = CalcConvergingTangent(p_DC, dP, ddP, p_dot, BETA_S)
    return tangent, LimitTilt(tangent, p_DC, dP, ddP, p_dot, BETA_S, normal, normal_rate,
                              MAX_TILT)


def test_from_above_the_tool_descends_at_the_cap():
    # 5 mm above a path along +X_W at 2 mm/s: the paper's t = (2, 0, −30) mm/s leans 86°;
    # capped, its normal part is c tanh(|β_s| p_n / c) with c = v tan 45° = 2 mm/s and
    # tanh(15) = 1 − 1.9e-13: t = (2, 0, −2) mm/s, 45°.
    paper, limited = _limited([0.0, 0.0, 0.005])
    np.testing.assert_allclose(paper.t, [0.002, 0.0, -0.03], atol=1e-15)
    np.testing.assert_allclose(limited.t, [0.002, 0.0, -0.002], atol=1e-15)
    # Beside and above: the part within the surface is the paper's, β_s p_l.
    _, limited = _limited([0.0, 0.001, 0.005])
    np.testing.assert_allclose(limited.t, [0.002, -0.006, -0.002], atol=1e-15)
    # Below the surface (p_n < 0) it rises at the cap.
    _, limited = _limited([0.0, 0.0, -0.005])
    np.testing.assert_allclose(limited.t, [0.002, 0.0, 0.002], atol=1e-15)
    # Halfway: |β_s p_n| = c at p_n = 1/3 mm, where the normal part is c tanh(1).
    _, limited = _limited([0.0, 0.0, 0.002 / 6.0])
    assert limited.t[2] == pytest.approx(-0.002 * np.tanh(1.0), rel=1e-12)


def test_near_the_path_and_beside_it_the_paper_s_tangent():
    # |β_s p_n| = 6 · 10 µm = 0.06 mm/s ≪ c = 2 mm/s: c tanh(x/c) = x (1 − (x/c)²/3 + …),
    # 3e-4 relative below the paper's normal part.
    paper, limited = _limited([0.0, 0.002, 1e-5])
    x_over_c = 6.0 * 1e-5 / 0.002
    assert limited.t[2] == pytest.approx(paper.t[2] * (1 - x_over_c ** 2 / 3), rel=1e-6)
    np.testing.assert_array_equal(limited.t[:2], paper.t[:2])
    # Beside the path on the surface (p_n = 0): untouched.
    paper, limited = _limited([0.0, 0.01, 0.0])
    np.testing.assert_array_equal(limited.t, paper.t)
    np.testing.assert_array_equal(limited.t_dot, paper.t_dot)


@pytest.mark.parametrize("offset", [[0.001, 0.0005, 0.004], [0.0005, 0.0, 0.0015]],
                         ids=["near_saturation", "in_the_knee"])
def test_rate_matches_finite_differences(offset):
    # An arc of radius 40 mm in the XY plane whose normals lean outwards,
    # n = (0.3 cos φ, 0.3 sin φ, 1): ⊥ to the tangent, but the path curves towards −n's
    # radial part, so the tangent's turn (Ṫ·n ≠ 0) and the normal's turn both enter ṫ.
    angle = np.linspace(0.0, 1.5, 200)
    points = np.column_stack([0.04 * np.cos(angle), 0.04 * np.sin(angle), 0 * angle])
    normals = np.column_stack([0.3 * np.cos(angle), 0.3 * np.sin(angle), 1 + 0 * angle])
    path = DesiredPath.from_points(points, 0.01, normals=normals, tolerance=1e-9)
    p0 = path.position(3.0) + np.array(offset)
    p_dot = np.array([-0.004, 0.008, -0.003])

    def Tangent(p, hint=3.0):
        foot = path.project(p, sbar_hint=hint)
        sbar = foot.sbar
        h = 1e-6
        normal = path.normal(sbar)
        tangent = CalcConvergingTangent(foot.offset, path.velocity(sbar),
                                        path.acceleration(sbar), p_dot, BETA_S)
        normal_rate = ((path.normal(sbar + h) - path.normal(sbar - h)) / (2 * h)
                       * tangent.sbar_c_dot)
        return LimitTilt(tangent, foot.offset, path.velocity(sbar), path.acceleration(sbar),
                         p_dot, BETA_S, normal, normal_rate, MAX_TILT)

    limited = Tangent(p0)
    # |β_s p_n| ≈ 6 · 4 mm = 24 mm/s against c = v tan 45° = 10 mm/s (tanh' ≈ 0.03), or
    # 6 · 1.5 mm = 9 mm/s, in the knee of the saturation (tanh' ≈ 0.5).
    paper = CalcConvergingTangent(*(lambda f: (f.offset, path.velocity(f.sbar),
                                               path.acceleration(f.sbar)))(path.project(p0)),
                                  p_dot, BETA_S)
    assert np.linalg.norm(limited.t - paper.t) > 1e-3
    h = 1e-4  # s of motion: central differences err by h²|t'''|/6 ≈ 1e-8 · O(1e-1) m/s⁴
    numeric = (Tangent(p0 + h * p_dot).t - Tangent(p0 - h * p_dot).t) / (2 * h)
    # The normal's spline rate by differences of 1e-6 s of s̄ adds ~1e-9 relative.
    np.testing.assert_allclose(limited.t_dot, numeric, rtol=0, atol=1e-6 * np.linalg.norm(numeric))


def test_controller_refuses_a_bad_cap():
    from drake_pathfollow.controllers.converging_path_controller import ConvergingPathController
    with pytest.raises(ValueError, match="max_tilt must be in"):
        ConvergingPathController(beta_s=-2.0, k1=8.0, k2=8.0, k_roll=8.0, speed=0.01,
                                 max_acceleration=0.05, max_jerk=1.0, max_tilt=0.0)


def test_controller_turns_the_capped_tangent_with_the_normal():
    # A straight path along +X_W at v = 10 mm/s whose surface twists about it: the normal
    # n(s̄) = (0, −sin Ω(s̄ − 3), cos Ω(s̄ − 3)), Ω = 0.2 rad/s, is +Z_W at s̄ = 3 s (x = 30
    # mm). The tool 20 mm above that point, travelling along the path (+X_W), approach
    # axis −Z_W: p_DC = d n̂ with d = 20 mm, ṡ̄_c = 1, ṗ_DC = 0, P̄'' = 0.
    # Capped (c = v tan 45°, S = tanh(|β_s| d / c)): t = (v, 0, −c S). The normal turns at
    # ṅ = Ω (0, −1, 0), so n̂ does and ṗ_n = p_DC·ṅ = 0: ṫ = (|β_s| d − c S) ṅ. The sphere
    # law's feed-forward d̂ × d̂' = t × ṫ / |t|² then has the z component −v K / |t|²,
    # K = (|β_s| d − c S) Ω, and its feedback k a × d̂ the y component k c S / |t|; the
    # roll feed-forward is the normal's own turn about a = +X_W, Ω.
    from pydrake.math import RigidTransform, RotationMatrix

    from drake_pathfollow.controllers.converging_path_controller import (
        ConvergingPathController,
    )

    speed, beta_s, k, twist, d = 0.01, -2.0, 4.0, 0.2, 0.02
    x = np.linspace(0.0, 0.1, 101)
    phase = twist * (x / speed - 3.0)
    path = DesiredPath.from_points(
        np.column_stack([x, 0 * x, 0 * x]), speed,
        normals=np.column_stack([0 * x, -np.sin(phase), np.cos(phase)]))
    controller = ConvergingPathController(
        beta_s=beta_s, k1=k, k2=k, k_roll=5.0, speed=speed, max_acceleration=0.05,
        max_jerk=1.0, max_angular_speed=10.0, direction_law="sphere", max_tilt=MAX_TILT)
    context = controller.CreateDefaultContext()
    p_WE = np.array([0.03, 0.0, d])
    foot = path.project(p_WE)
    R_WE = RotationMatrix(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))
    controller.get_desired_path_input_port().FixValue(context, path)
    controller.get_X_WE_measured_input_port().FixValue(context, RigidTransform(R_WE, p_WE))
    controller.get_sbar_c_input_port().FixValue(context, [foot.sbar])
    controller.get_p_DC_W_input_port().FixValue(context, foot.offset)
    controller.SetStartTime(context, -100.0)  # long after the ramp-in
    assert foot.sbar == pytest.approx(3.0, abs=1e-12)

    c = speed * np.tan(MAX_TILT)
    S = np.tanh(abs(beta_s) * d / c)
    t_norm = np.hypot(speed, c * S)
    K = (abs(beta_s) * d - c * S) * twist
    expected = [twist, k * c * S / t_norm, -speed * K / t_norm ** 2, speed, 0.0, 0.0]
    V = controller.get_V_WE_desired_output_port().Eval(context)
    # The spline through the normals (1 mm apart, Ω Δs̄ = 0.02 rad) errs by ~1e-9 between
    # its knots, the controller's 0.01 s differences of it by δ²/6 = 7e-7 relative
    # (δ = 0.01 s · Ω): 1e-5 of ω leaves margin. Without the normal's rate ω_z would be 0.
    np.testing.assert_allclose(V, expected, rtol=0,
                               atol=1e-5 * np.linalg.norm(expected[:3]))
    assert abs(V[2]) > 0.25
