"""Numeric columns of a CSV record (one header row, one row per sample), for :mod:`pipeline.sensors` and
:mod:`pipeline.signals`.

UTF-8 (a BOM is fine), comma-separated, cells may be quoted; rows whose cells are all blank are skipped.
Every problem is an :class:`~pipeline.errors.InputError` naming the file, and for a bad cell its line and
column. Columns are read by index, so a file's other columns (text, notes) never matter.
"""

from __future__ import annotations

import csv
import math
from array import array
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError


def _open(p: Path):
    try:
        return p.open(newline="", encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"{p.name}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{p.name}: is a folder, not a CSV file") from None
    except OSError as err:
        raise InputError(f"{p.name}: cannot read it ({err.strerror})") from None


def _unreadable(p: Path, err: Exception) -> InputError:
    if isinstance(err, UnicodeDecodeError | csv.Error):
        return InputError(f"{p.name}: not a readable CSV text file ({err})")
    return InputError(f"{p.name}: cannot read it ({getattr(err, 'strerror', None) or err})")


def read_header(p: Path) -> list[str]:
    """The header row's cells, stripped."""
    fh = _open(p)
    try:
        with fh:
            first = next(csv.reader(fh), None)
    except (UnicodeDecodeError, csv.Error, OSError) as err:
        raise _unreadable(p, err) from None
    if not first or not any(c.strip() for c in first):
        raise InputError(f"{p.name}: empty file (expected a header row of column names)")
    return [c.strip() for c in first]


def read_columns(p: Path, header: list[str], wanted: Mapping[int, bool]) -> dict[int, np.ndarray]:
    """The columns ``wanted`` (index → whether an empty cell is allowed, read as NaN) as float64 arrays, one
    value per sample row (rows whose cells are all blank are skipped).

    The common case (every cell a finite number) is parsed by ``np.loadtxt``'s C reader, whose memory is
    the output's; anything else (empty cells, a bad cell, ragged rows) is read again row by row with the
    csv module into typed buffers (8 bytes a value, never a list of rows), which also names the first bad
    cell's line and column."""
    cols = sorted(wanted)
    fh = _open(p)
    try:
        with fh:
            next(csv.reader(fh))
            data = np.loadtxt(fh, delimiter=",", usecols=cols, dtype=np.float64, ndmin=2, quotechar='"',
                              comments=None)
        if np.isfinite(data).all() and data.shape[1] == len(cols):
            return {j: data[:, k] for k, j in enumerate(cols)}
    except (ValueError, IndexError):
        pass  # empty or bad cells, ragged rows: the careful reader below
    except (UnicodeDecodeError, csv.Error, OSError) as err:
        raise _unreadable(p, err) from None
    return _read_columns_by_row(p, header, wanted)


def _where(p: Path, reader: Any, header: list[str], j: int) -> str:
    return f"{p.name}: line {reader.line_num}, column {header[j]!r}"


def _read_columns_by_row(p: Path, header: list[str], wanted: Mapping[int, bool]) -> dict[int, np.ndarray]:
    bufs = {j: array("d") for j in wanted}
    nan = math.nan
    fh = _open(p)
    try:
        with fh:
            reader = csv.reader(fh)
            next(reader)
            for row in reader:
                if not any(c.strip() for c in row):
                    continue
                for j, allow_empty in wanted.items():
                    cell = row[j].strip() if j < len(row) else ""
                    if cell == "":
                        if not allow_empty:
                            raise InputError(f"{_where(p, reader, header, j)}: an empty cell")
                        bufs[j].append(nan)
                        continue
                    try:
                        v = float(cell)
                    except ValueError:
                        msg = f"{_where(p, reader, header, j)}: {cell!r} is not a number"
                        raise InputError(msg) from None
                    if not math.isfinite(v):
                        raise InputError(f"{_where(p, reader, header, j)}: non-finite value {cell!r}")
                    bufs[j].append(v)
    except (UnicodeDecodeError, csv.Error, OSError) as err:
        raise _unreadable(p, err) from None
    return {j: np.frombuffer(b, np.float64) if len(b) else np.empty(0) for j, b in bufs.items()}
