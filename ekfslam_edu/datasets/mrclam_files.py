"""Reading the MR.CLAM dataset's files (``.dat`` or ``.dat.gz``): strict numbers, plausible values, named rows.

Rows are whitespace-separated numbers, ``#`` lines are comments. A cell must be a number in plain decimal
notation (``1_0``, ``nan``, ``0x10`` are not), an integer column must hold an integer that fits 64 bits,
and every value must lie in its column's plausible range (:data:`BOUNDS`, the bad-value policy of
``data/README.md``): a row outside it is corrupt, not a measurement, and the file is refused up front with
one ``ValueError`` naming the file, the data row (counted from 1) and the line of the file. A file whose
rows are all plainly valid is read a whole column at a time (the same values: Python's ``float`` of the same
cells); any other goes cell by cell (:func:`read_cells`), which names the first bad cell.
"""

from __future__ import annotations

import functools
import gzip
import math
import re
import zlib
from pathlib import Path

import numpy as np

from ekfslam_edu.util.validate import INT_TEXT, REAL_TEXT, parse_int, parse_real

#: The plausible range of every column (the bad-value policy, ``data/README.md``): a value outside it is
#: not a measurement but a corrupt row, and the file is refused up front, naming the row.
MIN_RANGE = 0.01                  # [m] no camera sees a barcode closer
BOUNDS = {
    "t": (0.0, 1e10, "s (Unix time)"), "v": (-10.0, 10.0, "m/s"), "omega": (-20.0, 20.0, "rad/s"),
    "x": (-1e3, 1e3, "m"), "y": (-1e3, 1e3, "m"), "theta": (-2 * math.pi, 2 * math.pi, "rad"),
    "r": (None, 100.0, "m"), "phi": (-2 * math.pi, 2 * math.pi, "rad"),
    "x_std": (0.0, 10.0, "m"), "y_std": (0.0, 10.0, "m"),
    "subject": (0, 2 ** 31 - 1, ""), "barcode": (0, 2 ** 31 - 1, ""),
}

# ------------------------------------------------------------------ reading the .dat / .dat.gz files
def find_dat(folder: Path, stem: str) -> Path:
    """``stem.dat`` or ``stem.dat.gz`` in ``folder`` (the plain file wins if both exist)."""
    for name in (f"{stem}.dat", f"{stem}.dat.gz"):
        if (folder / name).is_file():
            return folder / name
    raise ValueError(f"{folder / (stem + '.dat')}: file is missing (also looked for {stem}.dat.gz)")


def read_text(path) -> str:
    """The text of ``path`` (``.gz``: decompressed), ASCII; ``ValueError`` naming it if it cannot be read."""
    path = Path(path)
    try:
        if path.name.endswith(".gz"):
            with gzip.open(path, "rt", encoding="ascii") as f:
                return f.read()
        return path.read_text(encoding="ascii")
    except FileNotFoundError:
        raise ValueError(f"{path}: file is missing") from None
    except (OSError, EOFError, zlib.error, UnicodeDecodeError) as e:     # BadGzipFile is an OSError
        raise ValueError(f"{path}: cannot be read ({type(e).__name__}: {e}); truncated or not a "
                         f"{'gzip' if path.name.endswith('.gz') else 'text'} file?") from None


def read_dat(path, columns, integer=(), bounds=None) -> dict:
    """Read one MR.CLAM table with exactly ``columns`` per row; return ``{column: array}``.

    ``#`` lines and blank lines are skipped. Every data row must have ``len(columns)`` finite numbers
    in plain decimal notation (``1_0`` is not one), integers in the ``integer`` columns, each within its
    plausible range (``bounds``, default :data:`BOUNDS`: the bad-value policy of ``data/README.md``);
    otherwise ``ValueError`` naming the file, the data row (from 1) and the line of the file.
    """
    return read_table(read_text(path), Path(path), columns, integer, bounds)


def read_table(text: str, path, columns, integer=(), bounds=None) -> dict:
    """:func:`read_dat` on the file's ``text``: a whole column at a time when every row is plainly valid
    (:func:`_read_plain`), else cell by cell (:func:`read_cells`), which names the first bad cell."""
    bounds = BOUNDS if bounds is None else bounds
    fast = _read_plain(text, tuple(columns), frozenset(integer), bounds)
    return fast if fast is not None else read_cells(text, path, columns, integer, bounds)


def read_cells(text: str, path, columns, integer=(), bounds=None) -> dict:
    """:func:`read_dat`'s table from the file's ``text``, cell by cell: the reference, and the reading that
    names the first bad cell (file, data row from 1, line of the file)."""
    bounds = BOUNDS if bounds is None else bounds
    ncol = len(columns)
    rows, row_no = [], 0
    for line_no, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        row_no += 1
        cells = s.split()
        where = f"{path}: row {row_no} (line {line_no})"
        if len(cells) != ncol:
            raise ValueError(f"{where} has {len(cells)} cells, expected {ncol} ({', '.join(columns)})")
        vals = []
        for c, cell in zip(columns, cells, strict=True):
            lo, hi, unit = bounds.get(c, (None, None, ""))
            parse = parse_int if c in integer else parse_real
            vals.append(parse(cell, f"{where}, column {c!r}", lo, hi, unit))
        rows.append((line_no, vals))
    if not rows:
        raise ValueError(f"{path}: no data rows")
    out = {c: np.array([r[1][j] for r in rows], dtype=np.int64 if c in integer else float)
           for j, c in enumerate(columns)}
    out["_line"] = np.array([r[0] for r in rows], dtype=np.int64)
    return out


@functools.lru_cache(maxsize=16)
def _row_pattern(columns: tuple, integer: frozenset):
    cells = [(INT_TEXT if c in integer else REAL_TEXT).pattern for c in columns]
    return re.compile("[ \t]+".join(f"(?:{c})" for c in cells), re.ASCII)


def _read_plain(text: str, columns: tuple, integer: frozenset, bounds: dict):
    """:func:`read_dat`'s table read a whole column at a time, or ``None`` if any row is not plainly valid.

    A row is plainly valid when it is the right number of cells in the strict notation (the same patterns
    as :func:`~ekfslam_edu.util.validate.parse_real` / ``parse_int``) separated by spaces or tabs, every
    value finite, short integers (at most 18 digits, so within int64) and every value inside its bounds.
    The values are Python's ``float``/``int`` of the same cells, so the table is the one the cell by cell
    reading makes; anything else goes that way, which names the first bad cell.
    """
    stripped = [line.strip() for line in text.splitlines()]
    lines = [n for n, s in enumerate(stripped, start=1) if s and s[0] != "#"]
    rows = [stripped[n - 1] for n in lines]
    pattern = _row_pattern(columns, integer)
    if not rows or not all(map(pattern.fullmatch, rows)):
        return None
    joined = " ".join(rows)
    cells = joined.split()
    ncol = len(columns)
    if len(cells) != ncol * len(rows):
        return None
    # the real columns parsed in C: the same correctly rounded doubles as Python's float of each cell
    reals = np.fromstring(joined, sep=" ").reshape(len(rows), ncol) if len(integer) < ncol else None
    out = {}
    for j, c in enumerate(columns):
        if c in integer:
            col = cells[j::ncol]
            if max(map(len, col)) > 18:
                return None
            a = np.array(list(map(int, col)), dtype=np.int64)
        else:
            a = np.ascontiguousarray(reals[:, j])
            if not np.all(np.isfinite(a)):
                return None
        lo, hi, _ = bounds.get(c, (None, None, ""))
        if lo is not None and np.any(a < lo) or hi is not None and np.any(a > hi):
            return None
        out[c] = a
    out["_line"] = np.array(lines, dtype=np.int64)
    return out


def check_time(path, d, strict: bool) -> None:
    """Time must not run backwards (``strict``: must increase); error names the first bad row."""
    t = d["t"]
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0 if strict else dt < 0)
    if bad.size:
        n = int(bad[0]) + 1                            # 0-based index of the row whose time is wrong
        rule = "increase over" if strict else "be at least"
        raise ValueError(f"{path}: row {n + 1} (line {d['_line'][n]}): time {t[n]:.3f} does not "
                         f"{rule} the previous row's {t[n - 1]:.3f}")
