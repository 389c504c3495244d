"""Contact-sensor records (LVDTs, accelerometers) from CSV files, for :mod:`pipeline.compare`.

The file: comma-separated, one header row of column names, one row per sample (UTF-8, a BOM is fine).

- **Time**: a time column (seconds; need not be uniform, must be strictly increasing), named by the caller
  or found by its name (``t``, ``time``, ``t_s``, ``time_s``, ``timestamp``, any case) or by a time unit in
  its header (``time[ms]``); or no time column and a sample rate ``fs_hz`` (the first row is at 0 s).
- **Units**: a column's unit is written in its header as ``name[unit]`` (``LVDT1[mm]``, ``A3[g]``) or given
  by the caller (which wins); the column is then called by its name without the unit (``LVDT1``).
  Displacement units: ``mm`` (the default for a displacement sensor), ``um``/``µm``, ``cm``, ``m``, ``in``;
  acceleration units: ``m/s^2`` (the default for an accelerometer; also ``m/s2``, ``m/s²``), ``mm/s^2``,
  ``g``, ``mg``; time units: ``s``, ``ms``, ``us``. A unit also tells the kind of sensor when none is given.
- **Cells**: numbers; an empty cell is a missing sample (NaN), anything else that is not a finite number is
  an error naming the file, line and column.

Values are returned in canonical units: displacement in mm, acceleration in m/s², time in s.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from .csv_columns import read_columns, read_header
from .errors import InputError

Kind = Literal["displacement", "acceleration"]
KINDS: tuple[str, ...] = ("displacement", "acceleration")

UNITS: dict[str, tuple[Kind, float]] = {
    "mm": ("displacement", 1.0),
    "um": ("displacement", 1e-3),
    "µm": ("displacement", 1e-3),
    "cm": ("displacement", 10.0),
    "m": ("displacement", 1000.0),
    "in": ("displacement", 25.4),
    "m/s^2": ("acceleration", 1.0),
    "m/s2": ("acceleration", 1.0),
    "m/s²": ("acceleration", 1.0),
    "mm/s^2": ("acceleration", 1e-3),
    "mm/s2": ("acceleration", 1e-3),
    "mm/s²": ("acceleration", 1e-3),
    "g": ("acceleration", 9.80665),
    "mg": ("acceleration", 9.80665e-3),
}
"""Unit → (kind, factor to the canonical unit: mm for displacement, m/s² for acceleration)."""
CANONICAL = {"displacement": "mm", "acceleration": "m/s^2"}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6}
TIME_NAMES = ("t", "time", "t_s", "time_s", "timestamp")

_HEADER = re.compile(r"^\s*(.*?)\s*(?:\[\s*([^\]]*?)\s*\])?\s*$")


@dataclass(frozen=True)
class SensorRecord:
    """Sensor channels on one time base: ``t_s`` (N,) s, strictly increasing; ``values`` name → (N,) in
    canonical units (mm or m/s², NaN where a cell was empty); ``units`` the unit each was read in;
    ``kinds`` displacement or acceleration; ``fs_hz`` the median sample rate."""

    path: str
    t_s: np.ndarray
    values: dict[str, np.ndarray]
    units: dict[str, str]
    kinds: dict[str, Kind]
    time_column: str | None
    fs_hz: float

    @property
    def span_s(self) -> tuple[float, float]:
        """(first, last) sample time, s."""
        return float(self.t_s[0]), float(self.t_s[-1])


def split_header(cell: str) -> tuple[str, str | None]:
    """``"LVDT1[mm]"`` → ``("LVDT1", "mm")``; ``"LVDT1"`` → ``("LVDT1", None)``."""
    m = _HEADER.match(cell)
    assert m is not None
    name, unit = m.group(1), m.group(2)
    return name, (unit if unit else None)


def unit_kind(unit: str, where: str) -> tuple[Kind, float]:
    """(kind, factor to canonical units) of a unit; InputError naming ``where`` if it is unknown."""
    key = unit.strip()
    if key not in UNITS:
        raise InputError(f"{where}: unknown unit {unit!r} (known: {', '.join(UNITS)})")
    return UNITS[key]


def load_sensors(
    path: str | Path,
    columns: Sequence[str],
    *,
    time_column: str | None = None,
    fs_hz: float | None = None,
    units: Mapping[str, str] | None = None,
    kinds: Mapping[str, str] | None = None,
) -> SensorRecord:
    """Read the sensor ``columns`` (names without their ``[unit]``) of a CSV record (module docstring).

    ``units``/``kinds`` override the header's unit and the kind per column. Raises InputError for a
    missing file, an unknown column (listing the header), a unit that contradicts the kind, a non-numeric
    cell, a time column that is not strictly increasing, both or neither of a time column and a rate
    (when no time column is found by name), and fewer than 8 rows.
    """
    p = Path(path)
    units = dict(units or {})
    kinds = dict(kinds or {})
    if time_column is not None and fs_hz is not None:
        raise InputError("give a time column or a sample rate, not both")
    if fs_hz is not None and not (math.isfinite(fs_hz) and fs_hz > 0):
        raise InputError(f"sample rate must be a positive number of Hz, got {fs_hz}")
    header = read_header(p)
    parsed = [split_header(h) for h in header]
    names = [n for n, _ in parsed]

    def index(name: str, what: str) -> int:
        if name in names:
            return names.index(name)
        if name in header:
            return header.index(name)
        shown = ", ".join(repr(n) for n in names[:12]) + (", ..." if len(names) > 12 else "")
        raise InputError(f"{p.name}: no {what} {name!r} (the header has {shown})")

    # the time base
    t_idx: int | None = None
    if time_column is not None:
        t_idx = index(time_column, "time column")
    elif fs_hz is None:
        for j, (n, u) in enumerate(parsed):
            if n.lower() in TIME_NAMES or (u is not None and u in TIME_UNITS):
                t_idx = j
                break
        if t_idx is None:
            raise InputError(
                f"{p.name}: no time column (none is named {', '.join(TIME_NAMES)} or has a unit [s]/[ms]); "
                "name one or give the sample rate"
            )
    t_unit = "s"
    if t_idx is not None:
        t_unit = parsed[t_idx][1] or "s"
        if t_unit not in TIME_UNITS:
            raise InputError(
                f"{p.name}: time column {header[t_idx]!r}: unknown time unit {t_unit!r} (s, ms, us)"
            )
    sensor_idx: dict[str, int] = {}
    for name in columns:
        j = index(name, "sensor column")
        if j == t_idx:
            raise InputError(f"{p.name}: {name!r} is the time column, not a sensor")
        sensor_idx[name] = j
    wanted = {j: True for j in sensor_idx.values()}
    if t_idx is not None:
        wanted[t_idx] = False
    read = read_columns(p, header, wanted)
    n_rows = len(next(iter(read.values())))
    if n_rows < 8:
        raise InputError(f"{p.name}: only {n_rows} rows of samples, need at least 8")
    if t_idx is not None:
        t = read[t_idx] * TIME_UNITS[t_unit]
        dt = np.diff(t)
        if np.any(dt <= 0):
            i = int(np.flatnonzero(dt <= 0)[0])
            raise InputError(
                f"{p.name}: time column {header[t_idx]!r} is not strictly increasing at sample {i + 2} "
                f"({t[i + 1]:g} s after {t[i]:g} s)"
            )
        fs = float(1.0 / np.median(dt))
    else:
        assert fs_hz is not None
        t = np.arange(n_rows) / float(fs_hz)
        fs = float(fs_hz)

    values: dict[str, np.ndarray] = {}
    out_units: dict[str, str] = {}
    out_kinds: dict[str, Kind] = {}
    for name, j in sensor_idx.items():
        key = names[j]
        unit = units.get(key, units.get(name, parsed[j][1]))
        kind = kinds.get(key, kinds.get(name))
        if kind is not None and kind not in KINDS:
            raise InputError(f"--kind {key}={kind}: the kind must be displacement or acceleration")
        if unit is None:
            kind = kind or "displacement"
            unit = CANONICAL[kind]
        u_kind, factor = unit_kind(unit, f"{p.name}: column {header[j]!r}")
        if kind is not None and kind != u_kind:
            raise InputError(f"{p.name}: column {header[j]!r} is in {unit}, a unit of {u_kind}, but its "
                             "kind is "
                             f"{kind}")
        col = read[j]
        if not np.isfinite(col).any():
            raise InputError(f"{p.name}: column {header[j]!r} has no samples")
        values[key] = col * factor
        out_units[key] = unit
        out_kinds[key] = u_kind
    return SensorRecord(str(p), t, values, out_units, out_kinds,
                        header[t_idx] if t_idx is not None else None, fs)
