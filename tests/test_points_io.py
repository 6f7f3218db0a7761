"""LoadPoints / SavePoints: round trips, CSV details, errors with file and line."""

import numpy as np
import pytest

from drake_pathfollow.path import LoadPoints, SavePoints


@pytest.fixture
def points():
    rng = np.random.default_rng(0)
    return rng.normal(size=(7, 3)) * 0.1, rng.normal(size=(7, 3))


@pytest.mark.parametrize("suffix", [".csv", ".npy"])
@pytest.mark.parametrize("with_normals", [False, True])
def test_round_trip_is_exact(tmp_path, points, suffix, with_normals):
    xyz, normals = points
    filename = tmp_path / f"path{suffix}"
    SavePoints(filename, xyz, normals if with_normals else None)
    loaded, loaded_normals = LoadPoints(filename)
    # 17 significant digits reproduce every double exactly.
    np.testing.assert_array_equal(loaded, xyz)
    if with_normals:
        np.testing.assert_array_equal(loaded_normals, normals)
    else:
        assert loaded_normals is None


def test_csv_without_header_with_comments_and_blank_lines(tmp_path):
    filename = tmp_path / "scan.csv"
    filename.write_text("# scanner output, metres\n"
                        "\n"
                        "0.0, 0.1, 0.2\n"
                        "1.5,2.5,3.5  # a comment after the values\n"
                        "  # an indented comment\n"
                        "1e-3,-2E-3,0\n")
    loaded, normals = LoadPoints(filename)
    np.testing.assert_array_equal(loaded, [[0.0, 0.1, 0.2], [1.5, 2.5, 3.5],
                                           [1e-3, -2e-3, 0.0]])
    assert normals is None


def test_csv_with_header_and_normals(tmp_path):
    filename = tmp_path / "scan.csv"
    filename.write_text("X, Y, Z, nx, ny, nz\n1,2,3,0,0,1\n4,5,6,0,1,0\n")
    loaded, normals = LoadPoints(filename)
    np.testing.assert_array_equal(loaded, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(normals, [[0, 0, 1], [0, 1, 0]])


@pytest.mark.parametrize("text", [
    '"0.35",-0.015,0.12\n0.36,"-0.016","0.13"\n',
    '"x","y","z"\n"0.35","-0.015","0.12"\n0.36,-0.016,0.13\n'])
def test_csv_fields_in_double_quotes_are_their_content(tmp_path, text):
    # New-user audit: a spreadsheet's quoted numbers on the first line were refused as
    # a bad header ("header must be 'x,y,z' ... got '"0.350000",-0.015,0.12'").
    filename = tmp_path / "quoted.csv"
    filename.write_text(text)
    loaded, _ = LoadPoints(filename)
    np.testing.assert_array_equal(loaded, [[0.35, -0.015, 0.12], [0.36, -0.016, 0.13]])


def test_csv_wrong_column_count_names_line(tmp_path):
    filename = tmp_path / "bad.csv"
    filename.write_text("x,y,z\n# comment\n1,2,3\n4,5\n")
    with pytest.raises(ValueError, match=r"bad\.csv line 4: expected 3 columns "
                                         r"\(x,y,z\), got 2"):
        LoadPoints(filename)


def test_csv_first_line_of_wrong_width_names_line(tmp_path):
    filename = tmp_path / "bad.csv"
    filename.write_text("\n1,2,3,4\n")
    with pytest.raises(ValueError, match=r"bad\.csv line 2: expected 3 columns .* got 4"):
        LoadPoints(filename)


def test_csv_non_number_names_line_and_column(tmp_path):
    filename = tmp_path / "bad.csv"
    filename.write_text("1,2,3,0,0,1\n1,2,3,0,zero,1\n")
    with pytest.raises(ValueError, match=r"bad\.csv line 2, column 5 \(ny\): 'zero' is "
                                         r"not a number"):
        LoadPoints(filename)


def test_csv_non_finite_names_line(tmp_path):
    filename = tmp_path / "bad.csv"
    filename.write_text("1,2,3\n4,nan,6\n")
    with pytest.raises(ValueError, match=r"bad\.csv line 2, column 2 \(y\): 'nan' is "
                                         r"not finite"):
        LoadPoints(filename)


def test_csv_bad_header_names_line(tmp_path):
    filename = tmp_path / "bad.csv"
    filename.write_text("# header follows\nx,y,height\n1,2,3\n")
    with pytest.raises(ValueError, match=r"bad\.csv line 2: header must be 'x,y,z'"):
        LoadPoints(filename)


def test_csv_without_data(tmp_path):
    filename = tmp_path / "empty.csv"
    filename.write_text("x,y,z\n# nothing\n")
    with pytest.raises(ValueError, match=r"empty\.csv: no points"):
        LoadPoints(filename)


def test_npy_wrong_shape(tmp_path):
    filename = tmp_path / "bad.npy"
    np.save(filename, np.zeros((5, 4)))
    with pytest.raises(ValueError, match=r"bad\.npy: array must have shape \(N, 3\) or "
                                         r"\(N, 6\), got shape \(5, 4\)"):
        LoadPoints(filename)


def test_unknown_format(tmp_path):
    with pytest.raises(ValueError, match=r"unknown points format '\.txt'"):
        LoadPoints(tmp_path / "points.txt")
    with pytest.raises(ValueError, match=r"unknown points format '\.txt'"):
        SavePoints(tmp_path / "points.txt", np.zeros((4, 3)))


def test_save_checks_shapes(tmp_path):
    with pytest.raises(ValueError, match=r"points must have shape \(N, 3\)"):
        SavePoints(tmp_path / "p.csv", np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"normals must have shape \(4, 3\)"):
        SavePoints(tmp_path / "p.csv", np.zeros((4, 3)), np.zeros((3, 3)))
