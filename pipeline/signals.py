"""Sensor records from CSV files (accelerometer, LVDT, strain) for ``vbi tfa``.

A record is a CSV file with one header row of column names and one row per sample, comma-separated.
The samples are uniform: either a time column (s, strictly increasing, evenly spaced within
``EVEN_TOLERANCE`` of its mean interval) gives the rate, or the rate is given (Hz) and the first sample
is at t = 0 s. Every problem is an :class:`~pipeline.errors.InputError` whose one-line message names the
file, and the line and column where it applies.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError

EVEN_TOLERANCE = 0.01
"""Largest allowed deviation of one time step from the mean step, as a fraction of the mean step (time
columns are often printed with a few decimals)."""

_LOADTXT_ERR = re.compile(r"could not convert string '(.*)' to float64 at row (\d+), column (\d+)")


@dataclass(frozen=True)
class Record:
    """A uniformly sampled record: ``x`` (N,) samples, ``fs_hz`` rate, ``t0_s`` time of the first sample."""

    x: np.ndarray
    fs_hz: float
    t0_s: float
    column: str
    time_column: str | None
    path: str

    @property
    def duration_s(self) -> float:
        return self.x.size / self.fs_hz


def _header(path: Path) -> list[str]:
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            first = next(csv.reader(fh), None)
    except FileNotFoundError:
        raise InputError(f"{path.name}: no such file") from None
    except (UnicodeDecodeError, csv.Error) as err:
        raise InputError(f"{path.name}: not a readable CSV text file ({err})") from None
    except OSError as err:
        raise InputError(f"{path.name}: cannot read it ({err.strerror})") from None
    if not first:
        raise InputError(f"{path.name}: empty file (expected a header row of column names)")
    return [c.strip() for c in first]


def _index(path: Path, names: list[str], name: str, what: str) -> int:
    if name not in names:
        shown = ", ".join(repr(n) for n in names[:12]) + (", ..." if len(names) > 12 else "")
        raise InputError(f"{path.name}: no {what} {name!r} (the header has {shown})")
    return names.index(name)


def load_record(
    path: str | Path, column: str, *, time_column: str | None = None, fs_hz: float | None = None
) -> Record:
    """Read one column of a CSV record, with its rate from ``time_column`` (s) or ``fs_hz`` (exactly one).

    Raises InputError for a missing file or column, an empty, non-numeric or non-finite cell (naming its
    line and column), fewer than 8 samples, and a time column that is not strictly increasing and evenly
    spaced.
    """
    p = Path(path)
    if (time_column is None) == (fs_hz is None):
        raise InputError("give exactly one of a time column or a sample rate")
    if fs_hz is not None and not (np.isfinite(fs_hz) and fs_hz > 0):
        raise InputError(f"sample rate must be a positive number of Hz, got {fs_hz}")
    names = _header(p)
    cols = [_index(p, names, column, "column")]
    if time_column is not None:
        cols.append(_index(p, names, time_column, "time column"))
    try:
        data = np.loadtxt(
            p, delimiter=",", skiprows=1, usecols=cols, ndmin=2, quotechar='"', encoding="utf-8-sig"
        )
    except ValueError as err:
        m = _LOADTXT_ERR.search(str(err))
        if m:
            cell, row, col = m.group(1), int(m.group(2)), int(m.group(3))
            name = names[col - 1] if 0 < col <= len(names) else f"#{col}"
            what = "an empty cell" if cell.strip() == "" else f"{cell!r} is not a number"
            raise InputError(f"{p.name}: line {row + 2}, column {name!r}: {what}") from None
        raise InputError(f"{p.name}: {str(err).splitlines()[0]}") from None
    x = data[:, 0]
    bad = ~np.isfinite(data)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        name = column if c == 0 else time_column
        raise InputError(f"{p.name}: line {r + 2}, column {name!r}: non-finite value {data[r, c]}")
    if x.size < 8:
        raise InputError(f"{p.name}: only {x.size} samples in column {column!r}, need at least 8")
    if time_column is None:
        return Record(x, float(fs_hz), 0.0, column, None, str(p))
    t = data[:, 1]
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0])
        raise InputError(
            f"{p.name}: time column {time_column!r} is not strictly increasing at line {i + 3} "
            f"({t[i + 1]:g} s after {t[i]:g} s)"
        )
    mean = (t[-1] - t[0]) / (t.size - 1)
    dev = np.abs(dt - mean)
    if dev.max() > EVEN_TOLERANCE * mean:
        i = int(np.argmax(dev))
        raise InputError(
            f"{p.name}: time column {time_column!r} is uneven: step {dt[i]:.6g} s at line {i + 3} against "
            f"a mean of {mean:.6g} s (resample the record to a uniform rate first)"
        )
    return Record(x, float(1.0 / mean), float(t[0]), column, time_column, str(p))
