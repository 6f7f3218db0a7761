"""Reading and writing control points (and optional surface normals).

Formats, chosen by the file name's ending:

- ``.csv``: one point per line, comma separated, metres: ``x,y,z`` or
  ``x,y,z,nx,ny,nz``. An optional header line naming exactly these columns may come
  first, in any case, each name optionally with a unit of metres in brackets or
  parentheses (``X [m]``, ``x (m)``; a normal's ``[-]`` or ``[1]`` too); any other unit
  (``x [mm]``) is refused: the file must be in metres. ``#`` starts a comment (whole
  line or after the values); blank lines are skipped. Every line must have the same
  number of columns; one trailing comma on a line (an empty last column, as some
  exporters write) is allowed. A line separated by semicolons, tabs or spaces (with
  decimal commas or points) is refused saying the values must be comma-separated.
  A UTF-8 byte order mark (Excel's "CSV UTF-8") is skipped.
- ``.npy``: an array of shape (N, 3) or (N, 6) (points, then normals) of integers,
  float32 or float64; other dtypes are refused by name (complex would lose its imaginary
  part, float16 rounds a coordinate between 0.25 and 0.5 m to 0.24 mm).

Coordinates are metres: a file whose points reach beyond ``MAXIMUM_COORDINATE`` (10 m)
from the origin in any coordinate is refused with a hint that it looks like millimetres.

Only a regular file (after symlinks) of at most ``MAX_POINTS_FILE_BYTES`` is read: a
directory, a FIFO (which would block the run) or a device such as /dev/zero (which never
ends) is refused by name before anything is read.

Errors raise ValueError naming the file and, for CSV, the line number (1-based) and
what is wrong. LoadPointsAndLines also returns each CSV row's line, so that the checks
made later (validation) can name lines too (scenario_path.MakeDesiredPath).
"""

import io
import os
import re
import stat
from pathlib import Path

import numpy as np

_POINT_COLUMNS = ("x", "y", "z")
_NORMAL_COLUMNS = ("nx", "ny", "nz")
_FORMATS = (".csv", ".npy")
# Largest points file read, bytes: about 500 000 points with normals as SavePoints writes
# them (17 significant digits), far beyond a scanned stroke, and read in seconds.
MAX_POINTS_FILE_BYTES = 64_000_000
# Most control points a points file may hold, whatever its format: a path through a
# million took 180 s and 4.6 GB to build (a new user's hands), and an .npy of xyz alone
# fits 2.7 million in MAX_POINTS_FILE_BYTES.
MAX_POINTS = 500_000
# Largest |coordinate| of a point, m. The robots here reach about 1 m from their base and
# a cell is a few metres across; a scan exported in millimetres (the usual CAD and scanner
# unit) has its coordinates in the hundreds, which this catches before a
# "start pose out of reach" at a tool position of [400, -50, 250] m does.
MAXIMUM_COORDINATE = 10.0
# .npy dtypes read exactly (integers up to 2**53 are exact doubles too).
_NPY_FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


def CheckRegularFile(filename, *, what: str, max_bytes: int) -> os.stat_result:
    """Raises ValueError naming ``filename`` unless, after resolving symlinks, it is a
    regular file of at most ``max_bytes`` bytes; ``what`` names it in the message
    ("points file"). Returns its os.stat."""
    path = Path(filename)
    shown = str(path)
    if path.is_symlink():
        shown += f" (a link to {os.path.realpath(path)})"
    try:
        info = os.stat(path)  # follows symlinks: the target is what would be read
    except FileNotFoundError:
        raise ValueError(f"{shown}: no such {what}") from None
    except OSError as error:
        raise ValueError(f"{shown}: cannot read the {what} ({error.strerror})") from None
    if not stat.S_ISREG(info.st_mode):
        raise ValueError(f"{shown}: the {what} must be a regular file, this is "
                         f"{_FileKind(info.st_mode)}")
    if info.st_size > max_bytes:
        raise ValueError(f"{shown}: the {what} has {info.st_size} bytes, more than the "
                         f"{max_bytes} bytes ({max_bytes / 1e6:g} MB) a {what} may have")
    return info


def ReadRegularFile(filename, *, what: str, max_bytes: int) -> bytes:
    """The bytes of ``filename``, checked as in :func:`CheckRegularFile`; never more than
    ``max_bytes`` are read, even from a file that grows or is swapped after the check."""
    CheckRegularFile(filename, what=what, max_bytes=max_bytes)
    try:
        # O_NONBLOCK: a FIFO swapped in after the check must not block the open.
        descriptor = os.open(filename, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as error:
        raise ValueError(f"{filename}: cannot read the {what} ({error.strerror})") from None
    with os.fdopen(descriptor, "rb") as stream:
        mode = os.fstat(stream.fileno()).st_mode
        if not stat.S_ISREG(mode):
            raise ValueError(f"{filename}: the {what} must be a regular file, this is "
                             f"{_FileKind(mode)}")
        data = stream.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise ValueError(f"{filename}: the {what} has more than the {max_bytes} bytes "
                         f"({max_bytes / 1e6:g} MB) a {what} may have")
    return data


def _FileKind(mode: int) -> str:
    for test, kind in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return kind
    return "not a regular file"


def CheckPointsFile(filename) -> None:
    """Raises ValueError naming ``filename`` when LoadPoints would refuse it before
    reading: an unknown format, no such file, not a regular file, or too large."""
    path = Path(filename)
    suffix = path.suffix.lower()
    if suffix not in _FORMATS:
        raise ValueError(f"{path}: unknown points format '{suffix}' (use .csv or .npy)")
    CheckRegularFile(path, what="points file", max_bytes=MAX_POINTS_FILE_BYTES)


def LoadPoints(filename):
    """Reads control points (N, 3) and normals (N, 3) or None from .csv or .npy."""
    points, normals, _ = LoadPointsAndLines(filename)
    return points, normals


def LoadPointsAndLines(filename):
    """As LoadPoints, and where each row came from.

    Returns:
        (points, normals or None, lines): lines is an int array (N,) of each point's
        1-based line in a CSV file (header, comment and blank lines counted, as an
        editor numbers them), or None for .npy (its rows are numpy's, from 0).

    Raises:
        ValueError: naming the file (and the CSV line) for anything it cannot read, and
            for coordinates beyond MAXIMUM_COORDINATE (millimetres, not metres).
    """
    path = Path(filename)
    CheckPointsFile(path)
    data = ReadRegularFile(path, what="points file", max_bytes=MAX_POINTS_FILE_BYTES)
    if path.suffix.lower() == ".csv":
        try:
            # utf-8-sig: Excel's "CSV UTF-8" starts with a byte order mark; it is no
            # part of the header.
            text = data.decode("utf-8-sig")
        except UnicodeDecodeError as error:
            raise ValueError(f"{path}: not UTF-8 text (byte {error.start}): a points "
                             "CSV holds numbers, commas and # comments") from None
        table, lines = _ReadCsv(path, text)
    else:
        table, lines = _ReadNpy(path, data), None
    if len(table) > MAX_POINTS:
        raise ValueError(
            f"{path}: {len(table):,} points, more than the {MAX_POINTS:,} a path is built "
            "through (a million took minutes and GBs of memory): decimate the scan, to "
            "a point every 0.5-2 mm along it")
    _CheckMetres(path, table[:, :3], lines)
    if table.shape[1] == 6:
        return table[:, :3].copy(), table[:, 3:].copy(), lines
    return table, None, lines


def _CheckMetres(path, points, lines):
    """Refuses points beyond MAXIMUM_COORDINATE, naming the largest and its row."""
    # NaN and inf (in an .npy, named later by validation) are no size to compare.
    magnitude = np.where(np.isfinite(points), np.abs(points), 0.0)
    largest = float(magnitude.max())
    if not largest > MAXIMUM_COORDINATE:
        return
    row = int(np.argmax(magnitude) // points.shape[1])
    where = f"line {lines[row]}" if lines is not None else f"row {row} (0-based)"
    raise ValueError(
        f"{path}: points are in metres; these look like millimetres (largest "
        f"|coordinate| {largest:g} at {where}, more than {MAXIMUM_COORDINATE:g} m): "
        f"divide by 1000")


def SavePoints(filename, points, normals=None):
    """Writes points (N, 3) and optional normals (N, 3) to .csv (with header) or .npy.

    CSV values are written with 17 significant digits, so LoadPoints returns the same
    doubles.
    """
    path = Path(filename)
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{path}: points must have shape (N, 3), got shape {points.shape}")
    columns = list(_POINT_COLUMNS)
    table = points
    if normals is not None:
        normals = np.asarray(normals, dtype=float)
        if normals.shape != points.shape:
            raise ValueError(f"{path}: normals must have shape {points.shape}, got shape "
                             f"{normals.shape}")
        table = np.hstack([points, normals])
        columns += _NORMAL_COLUMNS
    suffix = path.suffix.lower()
    if suffix == ".csv":
        np.savetxt(path, table, delimiter=",", fmt="%.17g", header=",".join(columns),
                   comments="")
    elif suffix == ".npy":
        np.save(path, table)
    else:
        raise ValueError(f"{path}: unknown points format '{suffix}' (use .csv or .npy)")


# The first bytes of every .npy file (numpy's format, version 1 to 3).
_NPY_MAGIC = b"\x93NUMPY"


def _ReadNpy(path, data: bytes):
    if not data.startswith(_NPY_MAGIC):
        # numpy would take it for pickled data and advise allow_pickle, which is no
        # advice for a text file named .npy (and unsafe for any file).
        what = "a text file" if _LooksLikeText(data) else "some other file"
        raise ValueError(
            f"{path}: not a .npy array file (it does not start with numpy's \\x93NUMPY; "
            f"this looks like {what}): write it with numpy.save, or give a CSV file a "
            ".csv name")
    try:
        table = np.load(io.BytesIO(data), allow_pickle=False)
    except (OSError, ValueError) as error:
        raise ValueError(f"{path}: cannot read as .npy ({error})") from None
    if table.ndim != 2 or table.shape[1] not in (3, 6):
        raise ValueError(f"{path}: array must have shape (N, 3) or (N, 6), got shape "
                         f"{table.shape}")
    dtype = table.dtype
    if not (np.issubdtype(dtype, np.integer) or dtype in _NPY_FLOAT_DTYPES):
        # Complex would drop its imaginary part (numpy only warns), float16 rounds
        # to 0.24 mm between 0.25 and 0.5 m, longdouble to double silently.
        raise ValueError(f"{path}: array must hold integers, float32 or float64, got "
                         f"dtype {dtype} ({_DtypeProblem(dtype)})")
    return table.astype(float)


def _LooksLikeText(data: bytes) -> bool:
    try:
        data[:4096].decode("utf-8")
    except UnicodeDecodeError as error:
        # A multi-byte character cut at the end of the sample is still text.
        return error.start >= 4090
    return True


def _DtypeProblem(dtype) -> str:
    if np.issubdtype(dtype, np.complexfloating):
        return "complex: the imaginary part would be dropped"
    if dtype == np.float16:
        return "float16 holds 11 significant bits: 0.24 mm steps from 0.25 to 0.5 m"
    if np.issubdtype(dtype, np.floating):
        return "save it as float64"
    return "not numbers"


def _ReadCsv(path, content: str):
    """(table (N, 3 or 6), the 1-based line of each row)."""
    rows = []
    lines = []
    width = None
    names = None
    seen_data_or_header = False
    # newline=None: \r\n and \r end lines too, as reading the file in text mode does.
    for line_number, line in enumerate(io.StringIO(content, newline=None), start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        # A field in double quotes is its content (RFC 4180; spreadsheets quote numbers:
        # a quoted first line was refused as a bad header, new-user audit).
        fields = [_Unquoted(field.strip()) for field in text.split(",")]
        if len(fields) > 1 and not fields[-1]:
            # One trailing comma (some exporters end every line with one): an empty
            # last column, not a value.
            fields.pop()
        if not seen_data_or_header:
            seen_data_or_header = True
            if not all(_IsNumber(field) for field in fields):
                _CheckSeparator(path, line_number, text)
                names = _HeaderColumns(path, line_number, fields)
                width = len(names)
                continue
        if width is None:
            if len(fields) not in (3, 6):
                _CheckSeparator(path, line_number, text)
                raise ValueError(
                    f"{path} line {line_number}: expected 3 columns (x,y,z) or 6 "
                    f"(x,y,z,nx,ny,nz), got {len(fields)}")
            width = len(fields)
            names = (_POINT_COLUMNS + _NORMAL_COLUMNS)[:width]
        if len(fields) != width:
            _CheckSeparator(path, line_number, text)
            raise ValueError(
                f"{path} line {line_number}: expected {width} columns "
                f"({','.join(names)}), got {len(fields)}")
        if width == 6 and names == _POINT_COLUMNS + _NORMAL_COLUMNS:
            _CheckDecimalCommas(path, line_number, text, fields)
        values = []
        for column, field in enumerate(fields):
            try:
                value = float(field)
            except ValueError:
                _CheckSeparator(path, line_number, text)
                raise ValueError(
                    f"{path} line {line_number}, column {column + 1} "
                    f"({names[column]}): '{_Clipped(field)}' is not a number") from None
            if not np.isfinite(value):
                raise ValueError(
                    f"{path} line {line_number}, column {column + 1} "
                    f"({names[column]}): '{field}' is not finite")
            values.append(value)
        rows.append(values)
        lines.append(line_number)
    if not rows:
        raise ValueError(f"{path}: no points (the file holds no data lines)")
    return np.array(rows), np.array(lines)


def _Unquoted(field: str) -> str:
    """``field`` without one pair of enclosing double quotes ('"0.35"' is 0.35)."""
    if len(field) >= 2 and field[0] == '"' and field[-1] == '"':
        return field[1:-1].strip()
    return field


# A header name and an optional unit in brackets or parentheses: "X [m]", "x (m)".
_HEADER_NAME = re.compile(r"([a-z]+)\s*(?:\[\s*([^\]]*?)\s*\]|\(\s*([^)]*?)\s*\))?",
                          re.IGNORECASE)
# Units that say metres; a normal's components have none ("-", "1").
_METRE_UNITS = ("m", "metre", "metres", "meter", "meters")
_NO_UNITS = ("", "-", "1")
# Separators a spreadsheet writes instead of commas (European Excel: semicolons with
# decimal commas), tried in this order on a line the commas do not split.
_OTHER_SEPARATORS = (("semicolons", ";"), ("tabs", "\t"), ("spaces", None))


def _HeaderColumns(path, line_number, fields):
    names = []
    for column, field in enumerate(fields):
        match = _HEADER_NAME.fullmatch(field)
        if match is None:
            names.append(field.lower())
            continue
        name = match.group(1).lower()
        unit = match.group(2) if match.group(2) is not None else match.group(3)
        names.append(name)
        if unit is None or name not in _POINT_COLUMNS + _NORMAL_COLUMNS:
            continue
        unit = unit.lower()
        if unit in _METRE_UNITS or (name in _NORMAL_COLUMNS and unit in _NO_UNITS):
            continue
        hint = " (divide the values by 1000)" if unit == "mm" else ""
        raise ValueError(
            f"{path} line {line_number}, column {column + 1}: the header says "
            f"'{_Clipped(field)}', the file must be in metres{hint}: write the "
            f"column as '{name}' or '{name} [m]'")
    names = tuple(names)
    if names not in (_POINT_COLUMNS, _POINT_COLUMNS + _NORMAL_COLUMNS):
        raise ValueError(
            f"{path} line {line_number}: header must be 'x,y,z' or 'x,y,z,nx,ny,nz' "
            f"(units, if any, in metres: 'x [m]'), got '{_Clipped(','.join(fields))}' "
            "(or a value there is not a number)")
    return names


def _CheckSeparator(path, line_number, text):
    """Raises ValueError saying the values must be comma-separated when ``text`` (a
    line the commas do not split into a header or 3 or 6 numbers) is one split by
    semicolons, tabs or spaces instead, with decimal points or commas."""
    for what, separator in _OTHER_SEPARATORS:
        if separator is not None and separator not in text:
            continue
        fields = [field.strip() for field in text.split(separator)]
        if fields and not fields[-1]:
            fields.pop()
        if len(fields) not in (3, 6):
            continue
        header = all(_HEADER_NAME.fullmatch(field) for field in fields)
        decimal_commas = any("," in field for field in fields)
        if not header and not all(
                field.count(",") <= 1 and _IsNumber(field.replace(",", "."))
                for field in fields):
            continue
        decimal = ", with decimal commas" if decimal_commas and not header else ""
        shown = _Clipped(text).replace("\t", "\\t")
        raise ValueError(
            f"{path} line {line_number}: values must be comma-separated (found "
            f"{what}{decimal}), got '{shown}': save the file as CSV with ',' between "
            "values" + (" and '.' as the decimal point" if decimal else ""))


# A field of digits with a leading zero ("075"): no number a program writes with a
# decimal point, but the fraction of one written with a decimal comma ("-0,075").
_LEADING_ZERO = re.compile(r"0\d+")


def _CheckDecimalCommas(path, line_number, text, fields):
    """Raises ValueError when a line read as six numbers (x,y,z,nx,ny,nz, no header) is
    three numbers written with decimal commas: a fraction field with a leading zero
    ("0,400,-0,075,0,120" is 0.4, -0.075, 0.12). Read as six, it was refused as a path
    "in millimetres" or "of zero length", or could have run on a wrong one (a new
    user's European spreadsheet)."""
    if not any(_LEADING_ZERO.fullmatch(field) for field in fields[1::2]):
        return
    numbers = ", ".join(f"{whole}.{fraction}" for whole, fraction
                        in zip(fields[0::2], fields[1::2]))
    raise ValueError(
        f"{path} line {line_number}: '{_Clipped(text)}' looks like three numbers written "
        f"with decimal commas ({_Clipped(numbers)}): save the file as CSV with ',' "
        "between values and '.' as the decimal point")


def _Clipped(text: str, size: int = 60) -> str:
    # A message stays one readable line, whatever a line of the file holds.
    return text if len(text) <= size else text[:size] + "..."


def _IsNumber(field):
    try:
        float(field)
    except ValueError:
        return False
    return True
