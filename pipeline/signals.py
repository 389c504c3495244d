"""Sensor records from CSV files (accelerometer, LVDT, strain) for ``vbi tfa``.

A record is a CSV file with one header row of column names and one row per sample, comma-separated
(read by :mod:`pipeline.csv_columns`, as :mod:`pipeline.sensors` reads the records of ``vbi compare``).
The samples are uniform: either a time column (s, strictly increasing, evenly spaced within
``EVEN_TOLERANCE`` of its mean interval) gives the rate, or the rate is given (Hz) and the first sample
is at t = 0 s. Every problem is an :class:`~pipeline.errors.InputError` whose one-line message names the
file, and the line and column where it applies.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .csv_columns import read_columns, read_header
from .errors import InputError

EVEN_TOLERANCE = 0.01
"""Largest allowed deviation of one time step from the mean step, as a fraction of the mean step (time
columns are often printed with a few decimals)."""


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
    names = read_header(p)
    wanted = {_index(p, names, column, "column"): False}
    if time_column is not None:
        wanted[_index(p, names, time_column, "time column")] = False
    cols = read_columns(p, names, wanted)
    x = cols[names.index(column)]
    if x.size < 8:
        raise InputError(f"{p.name}: only {x.size} samples in column {column!r}, need at least 8")
    if time_column is None:
        return Record(x, float(fs_hz), 0.0, column, None, str(p))
    t = cols[names.index(time_column)]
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
