"""Points files as users write them (a new user's QA): Excel's byte order mark, errors
that name the file and its line (or an .npy's row), normals nearly along the path,
complex and float16 arrays, millimetres, a long scan written with 9 digits, and a speed
too low for Toppra."""

import math
import re

import numpy as np
import pytest

from drake_pathfollow.models import ArmLimits, HomePositions, MakeRobotPlant, TcpFrame
from drake_pathfollow.path import (
    DesiredPath, LoadPoints, desired_path, points_io, validation)
from drake_pathfollow.planning.scenario_path import MakeDesiredPath
from drake_pathfollow.planning.toppra_speed import ToppraSpeedLimit
from drake_pathfollow.scenario import LoadScenario

SPEED = 0.01


def Arc(count=10):
    """An arc of radius 50 mm in the horizontal plane at the IRB 120's reach."""
    angle = np.linspace(0.0, 1.0, count)
    return np.column_stack([0.4 + 0.05 * np.cos(angle), 0.05 * np.sin(angle),
                            np.full(count, 0.25)])


def WriteCsv(filename, rows, *, header="x,y,z", before=(), bom=False):
    """A CSV as a user writes it: ``before`` (comment or blank lines) first, then the
    header and one line per row. Returns the 1-based line of each row."""
    lines = list(before) + ([header] if header else [])
    first = len(lines) + 1
    lines += [",".join(repr(float(v)) for v in row) for row in rows]
    text = "\n".join(lines) + "\n"
    filename.write_bytes((b"\xef\xbb\xbf" if bom else b"") + text.encode())
    return np.arange(first, first + len(rows))


def Build(filename):
    """The scenario's desired path from ``filename``, as a run builds it."""
    scenario = LoadScenario(data=f"""
workpiece: none
path: {{source: file, file: {filename}, speed: {SPEED}}}
""")
    return MakeDesiredPath(scenario)


# --- 1. Excel's byte order mark --------------------------------------------------------
@pytest.mark.parametrize("header", ["x,y,z", None], ids=["header", "no header"])
def test_a_utf8_byte_order_mark_is_no_part_of_the_header(tmp_path, header):
    points = Arc()
    WriteCsv(tmp_path / "excel.csv", points, header=header, bom=True)
    loaded, normals = LoadPoints(tmp_path / "excel.csv")
    # repr() writes each double's shortest exact form: read back bit for bit.
    np.testing.assert_array_equal(loaded, points)
    assert normals is None


# --- 2. the file and its line ----------------------------------------------------------
def test_too_few_points_names_the_file(tmp_path):
    WriteCsv(tmp_path / "three.csv", Arc(3))
    with pytest.raises(ValueError, match=(
            rf"^{re.escape(str(tmp_path / 'three.csv'))}: points: need at least 4 "
            r"points, got 3; for a straight edge, give 4 or more points along it$")):
        Build(tmp_path / "three.csv")


def test_a_zero_normal_is_named_by_its_line_in_the_file(tmp_path):
    # Two comment lines, a blank line and the header before the data: row 4 is line 9.
    normals = np.tile([0.0, 0.0, 1.0], (10, 1))
    normals[4] = 0.0
    lines = WriteCsv(tmp_path / "scan.csv", np.hstack([Arc(), normals]),
                     header="x,y,z,nx,ny,nz", before=["# scanner 3", "# 2024-05-01", ""])
    assert lines[4] == 9
    with pytest.raises(ValueError, match=(
            rf"^{re.escape(str(tmp_path / 'scan.csv'))}: normals: zero length at line 9 "
            r"\(")):
        Build(tmp_path / "scan.csv")


def test_a_non_finite_npy_value_is_named_by_its_row_from_0(tmp_path):
    points = Arc()
    points[5, 0] = np.nan
    np.save(tmp_path / "scan.npy", points)
    with pytest.raises(ValueError, match=(
            rf"^{re.escape(str(tmp_path / 'scan.npy'))}: points: non-finite value nan at "
            r"row 5 \(0-based\), coordinate x")):
        Build(tmp_path / "scan.npy")


def test_dropped_duplicates_and_a_reversal_name_their_lines(tmp_path):
    # Rows 5 and 6 repeat row 4: lines 8, 9 after a comment and the header.
    points = np.insert(Arc(), [5, 5], Arc()[[4, 4]], axis=0)
    lines = WriteCsv(tmp_path / "dup.csv", points, before=["# two repeats"])
    assert list(lines[[5, 6]]) == [8, 9]
    with pytest.warns(UserWarning, match=(
            rf"^{re.escape(str(tmp_path / 'dup.csv'))}: points: dropped 2 exact "
            r"consecutive duplicate point\(s\) at lines 8, 9 \(")):
        Build(tmp_path / "dup.csv")
    # Back along the arc from row 6 on: the path reverses at row 6, line 8 (header first).
    arc = Arc()
    hairpin = np.vstack([arc[:7], arc[5::-1] + [0.0, 0.0, 1e-4]])
    WriteCsv(tmp_path / "hairpin.csv", hairpin)
    with pytest.raises(ValueError, match=(
            rf"^{re.escape(str(tmp_path / 'hairpin.csv'))}: points: the path reverses at "
            r"line 8 \(turn of")):
        Build(tmp_path / "hairpin.csv")


def test_the_work_budget_names_the_lines_around_the_corner(tmp_path, monkeypatch):
    # tests/test_path_edge_cases.py's budget test (the work goes next to the corner at
    # control point 3, between points 2 and 3 or 3 and 4) through a file: the header is
    # line 1, so those are lines 4, 5 or 5, 6.
    monkeypatch.setattr(desired_path, "_MAXIMUM_QUADRATURE_INTERVALS", 100)
    corner = np.array([[k * 5e-3, 0.0, 0.0] for k in (-3, -2, -1, 0)]
                      + [[0.0, k * 5e-3, 0.0] for k in (1, 2, 3)]) + [0.4, 0.0, 0.25]
    WriteCsv(tmp_path / "corner.csv", corner)
    with pytest.raises(ValueError, match=(
            rf"^{re.escape(str(tmp_path / 'corner.csv'))}: points: the arc length "
            r"between lines (4 and 5|5 and 6) needs more than 100 quadrature intervals")):
        Build(tmp_path / "corner.csv")


# --- 3. normals nearly along the path --------------------------------------------------
def Line(count=8):
    """Along +X: the spline's tangent is exactly +X everywhere."""
    return np.column_stack([0.35 + np.linspace(0.0, 0.1, count), np.zeros(count),
                            np.full(count, 0.25)])


def test_a_normal_within_30_degrees_of_the_tangent_is_refused():
    # One normal tilted in the XZ plane by θ from +X (the tangent), the others +Z. At
    # 30° the approach axis (the normal's part across the path, sin 30° of it) turns
    # twice as fast as the normal's own error; the old bound was sin θ < 1e-6.
    def Normals(degrees):
        normals = np.tile([0.0, 0.0, 1.0], (8, 1))
        angle = math.radians(degrees)
        normals[3] = [math.cos(angle), 0.0, math.sin(angle)]
        return normals

    for degrees in (29.0, 151.0):  # 29° from the tangent, either way along it
        with pytest.raises(ValueError, match=(
                r"^normals: parallel to the path tangent at index 3: 29\.0° from it")):
            DesiredPath.from_points(Line(), SPEED, normals=Normals(degrees))
    path = DesiredPath.from_points(Line(), SPEED, normals=Normals(31.0))
    # Its part across the path is +Z: the normal there is +Z to rounding.
    np.testing.assert_allclose(path.normal(path.control_sbar[3]), [0.0, 0.0, 1.0],
                               atol=1e-12)
    assert validation.NORMAL_MINIMUM_ANGLE_DEGREES == 30.0


def test_a_normal_along_the_tangent_of_a_curved_path_is_refused_by_its_line(tmp_path):
    # The QA file: normals +Z on a path climbing in Z (the arc tilted up), and the
    # normal at row 4 along the chord there: the spline's tangent differs from the
    # chord by O(h²), far more than the old 1e-6 bound, so it was taken (roll error
    # 180° in the run).
    points = Arc()
    points[:, 2] += np.linspace(0.0, 0.02, 10)
    normals = np.tile([0.0, 0.0, 1.0], (10, 1))
    normals[4] = points[5] - points[4]
    WriteCsv(tmp_path / "along.csv", np.hstack([points, normals]),
             header="x,y,z,nx,ny,nz")
    with pytest.raises(ValueError, match=(
            rf"^{re.escape(str(tmp_path / 'along.csv'))}: normals: parallel to the path "
            r"tangent at line 6: ")):
        Build(tmp_path / "along.csv")


# --- 4. dtypes of .npy -----------------------------------------------------------------
def test_npy_holds_integers_float32_or_float64_and_other_dtypes_are_refused(tmp_path):
    # Small integers are exact in every dtype read, and in a double.
    table = np.arange(12).reshape(4, 3) % 5
    for dtype in (np.int32, np.uint8, np.float32, np.float64):
        np.save(tmp_path / "scan.npy", table.astype(dtype))
        points, normals = LoadPoints(tmp_path / "scan.npy")
        np.testing.assert_array_equal(points, table.astype(float))
    # complex would drop its imaginary part (numpy only warns), float16 rounds to
    # 0.24 mm between 0.25 and 0.5 m, longdouble (80-bit on x86-64) to double.
    refused = [np.complex128, np.float16]
    if np.dtype(np.longdouble) != np.float64:
        refused.append(np.longdouble)
    for dtype in refused:
        np.save(tmp_path / "scan.npy", table.astype(dtype))
        with pytest.raises(ValueError, match=(
                rf"scan\.npy: array must hold integers, float32 or float64, got dtype "
                rf"{np.dtype(dtype)} \(")):
            LoadPoints(tmp_path / "scan.npy")


# --- 5. millimetres --------------------------------------------------------------------
def test_millimetres_are_refused_with_a_hint(tmp_path):
    lines = WriteCsv(tmp_path / "mm.csv", Arc() * 1000.0)
    # The largest |coordinate|: x of row 0, 450 mm.
    with pytest.raises(ValueError, match=(
            rf"^{re.escape(str(tmp_path / 'mm.csv'))}: points are in metres; these look "
            rf"like millimetres \(largest \|coordinate\| 450 at line {lines[0]}, more "
            r"than 10 m\): divide by 1000$")):
        LoadPoints(tmp_path / "mm.csv")
    # Within the bound, metres pass: a point 9.9 m out (a long cell) is the user's.
    far = Arc()
    far[:, 0] += points_io.MAXIMUM_COORDINATE - 0.5
    WriteCsv(tmp_path / "far.csv", far)
    np.testing.assert_array_equal(LoadPoints(tmp_path / "far.csv")[0], far)


# --- 6. long scans: the work budget grows with the points ------------------------------
def NineDigitHelix(count):
    """The first ``count`` of 10**6 points of the QA's helix (radius 20 mm, 20 rad, 0.4
    µm apart), written with 9 significant digits as its CSV was: the rounding (up to
    5e-10 m) makes the spline through them wiggle, so P̄ needs 3.6 segments per
    control segment and the build 13 quadrature intervals per segment (2000 points)."""
    t = np.linspace(0.0, 1.0, 10**6)[:count]
    helix = np.column_stack([0.4 + 0.02 * np.cos(20 * t), 0.02 * np.sin(20 * t),
                             0.25 + 0.02 * t])
    return np.array([[float(f"{v:.9g}") for v in row] for row in helix])


def test_the_quadrature_budget_is_per_segment_and_a_near_cusp_is_still_refused(
        monkeypatch):
    # The budget scaled down 2**10 times (a path of 2**6 segments gets the whole 2**11,
    # longer ones 32 per segment), so 2000 points stand for 10**6: in all 13 per
    # segment (26e3) against 32 per segment (64e3); a flat budget refused them.
    monkeypatch.setattr(desired_path, "_MAXIMUM_QUADRATURE_INTERVALS", 1 << 11)
    # raising=False: without the attribute the flat budget refuses the points below.
    monkeypatch.setattr(desired_path, "_QUADRATURE_BUDGET_SEGMENTS", 1 << 6,
                        raising=False)
    path = DesiredPath.from_points(NineDigitHelix(2000), SPEED)
    assert path.speed_error_max <= path.tolerance
    # A 90° corner among as many points is still refused, naming it: P̄'s uniform knots
    # must resolve the corner along the whole path, so the work in all (or, for a
    # sharper one, on a segment next to it) runs out.
    straight = np.arange(1, 1000)[:, None] * 5e-3
    corner = np.vstack([[0.4, 0.0, 0.25] - straight[::-1] * [1, 0, 0],
                        [[0.4, 0.0, 0.25]], [0.4, 0.0, 0.25] + straight * [0, 1, 0]])
    with pytest.raises(ValueError, match=(
            r"^points: the arc length between control points (998 and 999|999 and 1000) "
            r"needs more than \d+ quadrature intervals in all")):
        DesiredPath.from_points(corner, SPEED)


def test_the_segment_limit_is_per_control_segment(monkeypatch):
    # As above: the limit on P̄'s segments scaled down (2**12 of them), 2000 points of
    # the 9-digit helix need 3.6 per control segment (7.2e3), under 8 per segment (16e3).
    monkeypatch.setattr(desired_path, "_MAXIMUM_SEGMENTS", 1 << 12)
    path = DesiredPath.from_points(NineDigitHelix(2000), SPEED)
    assert 1 << 12 < path.num_segments <= 8 * 1999
    assert path.speed_error_max <= path.tolerance


# --- 7. a speed too low for Toppra -----------------------------------------------------
def test_a_speed_too_low_for_toppra_is_a_runtime_error_naming_it():
    # A line in joint space (tests/test_toppra_speed.py). Solved with s in millimetres
    # (ToppraProfile), Toppra holds down to 1e-8 m/s (in metres it failed at 1e-6, below
    # the scenario's 1e-4 m/s floor either way); at 1e-9 m/s Drake's Toppra still ends in
    # a failed assertion (SystemExit), which the caller (plan_run) falls back from to
    # the caps on a RuntimeError, with a warning.
    plant = MakeRobotPlant("irb120")
    limits = ArmLimits(plant)
    d = np.array([0.2, 1.0, 0.3, 0.3, 0.3, 0.3])
    s = np.linspace(0.0, 0.01, 11)
    q = HomePositions("irb120") + np.outer(s, d)

    def Limit(speed):
        return ToppraSpeedLimit(plant, TcpFrame(plant), s, q, np.tile(d, (len(s), 1)),
                                velocity_limit=limits.velocity,
                                acceleration_limit=limits.acceleration, speed=speed,
                                max_acceleration=1.0, max_jerk=10.0)

    assert Limit(1e-6).minimum == pytest.approx(1e-6, rel=1e-6)
    with pytest.raises(RuntimeError, match=(
            r"^ToppraSpeedLimit: Drake's Toppra fails at the speed 1e-09 m/s \(")):
        Limit(1e-9)


def test_a_generator_argument_out_of_range_is_named_as_one_of_generator_args():
    from drake_pathfollow.planning.scenario_path import MakeDesiredPath
    from drake_pathfollow.scenario import LoadScenario

    scenario = LoadScenario(data="path: {source: helix, generator_args: {radius: -0.04}}")
    with pytest.raises(ValueError, match=r"^<scenario text>: path\.generator_args of "
                                         r"generator 'helix': .*radius"):
        MakeDesiredPath(scenario)
