"""The analysis result and its files (CONTRACT §3): ``result.json``, ``displacement.csv``, ``tracks_px.csv``,
``vehicle.csv``, ``spectrogram.npz``.

Series are per decoded frame; ``t_s`` is the presentation time minus that of the first frame (s).
Invalid samples are written as empty cells, never as a repeated last value. Displacements are world
mm (X along the span, Y downward), relative to the point's position in the spec's ``frame``.
"""

from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

RESULT_VERSION = 1


@dataclass
class PointTrack:
    """The raw image track of one point: ``x_px``, ``y_px`` (T,) and ``valid`` (T,) bool; ``resets`` ROI
    resets in all, ``reset`` (T,) bool the frames where they happened (None: not recorded)."""

    id: str
    kind: Literal["bridge", "reference"]
    label: str
    x_px: np.ndarray
    y_px: np.ndarray
    valid: np.ndarray
    resets: int = 0
    reset: np.ndarray | None = None


@dataclass
class Displacement:
    """A bridge point's displacement in world mm (T,) and its validity (T,) bool."""

    dx_mm: np.ndarray
    dy_mm: np.ndarray
    valid: np.ndarray


@dataclass
class WheelSeries:
    """One wheel's centre in world mm (T,) and whether it is located (T,) bool; ``box_px`` (T, 4) its box
    in the image (x, y, w, h px, NaN where not located; None: not recorded)."""

    x_mm: np.ndarray
    y_mm: np.ndarray
    located: np.ndarray
    box_px: np.ndarray | None = None


@dataclass
class VehicleSeries:
    """The vehicle per frame: ``x_mm`` (T,) world mm along the span (the mean X of its wheels; NaN where
    not located), ``speed_mm_s`` (T,) its smoothed derivative, ``located`` (T,) bool (every wheel
    located), and each wheel's centre by id (rear first in detect mode)."""

    x_mm: np.ndarray
    speed_mm_s: np.ndarray
    located: np.ndarray
    wheels: dict[str, WheelSeries]


@dataclass
class Spectrogram:
    """``spectrogram.npz`` (CONTRACT §3): ``t_s`` (T,) s, ``f_hz`` (F,) Hz, ``power`` (F×T, the chosen
    transform), ``ridge_hz`` (T,) Hz, and ``model_hz`` (modes×T, Hz; NaN where unknown) or None."""

    t_s: np.ndarray
    f_hz: np.ndarray
    power: np.ndarray
    ridge_hz: np.ndarray
    model_hz: np.ndarray | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        """The npz members (power as float32: it is a picture; the axes and curves as float64)."""
        out = {
            "t_s": np.asarray(self.t_s, np.float64),
            "f_hz": np.asarray(self.f_hz, np.float64),
            "power": np.asarray(self.power, np.float32),
            "ridge_hz": np.asarray(self.ridge_hz, np.float64),
        }
        if self.model_hz is not None:
            out["model_hz"] = np.atleast_2d(np.asarray(self.model_hz, np.float64))
        return out


def write_spectrogram_npz(spectrogram: Spectrogram, path: Path) -> None:
    """Write ``spectrogram.npz`` atomically (numeric arrays only: ``np.load`` needs no pickle)."""
    arrays = spectrogram.arrays()
    _replace_atomically(path, lambda fh: np.savez(fh, **arrays), binary=True)


@dataclass
class Result:
    """Everything ``analyze`` measured on one clip."""

    video: dict[str, Any]
    t_s: np.ndarray
    points: list[PointTrack]
    displacement: dict[str, Displacement]
    scale_mm_per_px: float
    vehicle: dict[str, Any] | None = None
    tfa: dict[str, Any] | None = None
    timings_s: dict[str, float] = field(default_factory=dict)
    version: int = RESULT_VERSION
    vehicle_series: VehicleSeries | None = None
    """The rows of ``vehicle.csv`` (None when ``vehicle.mode`` is off)."""
    spectrogram: Spectrogram | None = None
    """``spectrogram.npz`` (None when ``tfa`` is null)."""

    def valid_fraction(self, point: PointTrack) -> float:
        """Fraction of frames in which the point is valid: its displacement for a bridge point, its
        use in the reference fit for a reference point."""
        v = self.displacement[point.id].valid if point.kind == "bridge" else point.valid
        return float(np.mean(v)) if len(v) else 0.0

    def summary(self) -> dict[str, Any]:
        """The ``result.json`` document."""
        return {
            "version": self.version,
            "video": self.video,
            "points": [
                {
                    "id": p.id,
                    "kind": p.kind,
                    "label": p.label,
                    "valid_fraction": round(self.valid_fraction(p), 6),
                    "resets": int(p.resets),
                }
                for p in self.points
            ],
            "scale_mm_per_px": _finite_or_none(self.scale_mm_per_px),
            "vehicle": self.vehicle,
            "tfa": self.tfa,
            "timings_s": {k: round(float(v), 4) for k, v in self.timings_s.items()},
        }


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _column(values: np.ndarray, valid: np.ndarray | None, decimals: int) -> np.ndarray:
    """Formatted cells of one column; invalid or non-finite samples become empty cells."""
    values = np.asarray(values, dtype=np.float64)
    cells = np.char.mod(f"%.{decimals}f", values)
    ok = np.isfinite(values) if valid is None else (np.asarray(valid, bool) & np.isfinite(values))
    return np.where(ok, cells, "")


def _replace_atomically(path: Path, write, binary: bool = False) -> None:
    """Write through ``write(fh)`` into a temporary file beside ``path``, then rename it over ``path``:
    a reader (or a crash) never sees a half-written file, and an old file survives a failed write."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with tmp.open("wb") if binary else tmp.open("w", newline="") as fh:
            write(fh)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _write_table(path: Path, header: list[str], columns: list[np.ndarray]) -> None:
    rows = np.stack(columns, axis=1) if columns else np.empty((0, 0))

    def write(fh) -> None:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        w.writerows(rows.tolist())

    _replace_atomically(path, write)


def write_displacement_csv(result: Result, path: Path) -> None:
    """``t_s``, then ``<id>_dx_mm``, ``<id>_dy_mm``, ``<id>_valid`` per bridge point."""
    header, cols = ["t_s"], [_column(result.t_s, None, 6)]
    for p in result.points:
        if p.kind != "bridge":
            continue
        d = result.displacement[p.id]
        header += [f"{p.id}_dx_mm", f"{p.id}_dy_mm", f"{p.id}_valid"]
        cols += [_column(d.dx_mm, d.valid, 4), _column(d.dy_mm, d.valid, 4), d.valid.astype(int).astype(str)]
    _write_table(path, header, cols)


def write_tracks_csv(result: Result, path: Path) -> None:
    """``t_s``, then ``<id>_x_px``, ``<id>_y_px``, ``<id>_valid`` for every point."""
    header, cols = ["t_s"], [_column(result.t_s, None, 6)]
    for p in result.points:
        header += [f"{p.id}_x_px", f"{p.id}_y_px", f"{p.id}_valid"]
        cols += [_column(p.x_px, p.valid, 4), _column(p.y_px, p.valid, 4), p.valid.astype(int).astype(str)]
    _write_table(path, header, cols)


def write_vehicle_csv(result: Result, path: Path) -> None:
    """``t_s``, ``x_mm``, ``speed_mm_s``, ``located`` (1/0), then ``<wheel>_x_mm``, ``<wheel>_y_mm`` per
    wheel; empty cells where not located (a wheel's cells where that wheel is not located)."""
    v = result.vehicle_series
    if v is None:
        raise ValueError("the result has no vehicle series")
    header = ["t_s", "x_mm", "speed_mm_s", "located"]
    cols = [
        _column(result.t_s, None, 6),
        _column(v.x_mm, v.located, 3),
        _column(v.speed_mm_s, v.located, 3),
        v.located.astype(int).astype(str),
    ]
    for wid, w in v.wheels.items():
        header += [f"{wid}_x_mm", f"{wid}_y_mm"]
        cols += [_column(w.x_mm, w.located, 3), _column(w.y_mm, w.located, 3)]
    _write_table(path, header, cols)


def write_result(result: Result, out_dir: str | Path) -> list[Path]:
    """Write ``result.json``, ``displacement.csv``, ``tracks_px.csv`` and, with a vehicle, ``vehicle.csv``
    and, with a time-frequency analysis, ``spectrogram.npz`` into ``out_dir`` (created); a ``vehicle.csv``
    or ``spectrogram.npz`` left there by an earlier run without one is removed."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "result.json", out / "displacement.csv", out / "tracks_px.csv"]
    summary = json.dumps(result.summary(), indent=2) + "\n"
    _replace_atomically(paths[0], lambda fh: fh.write(summary))
    write_displacement_csv(result, paths[1])
    write_tracks_csv(result, paths[2])
    if result.vehicle_series is not None:
        paths.append(out / "vehicle.csv")
        write_vehicle_csv(result, paths[-1])
    else:
        (out / "vehicle.csv").unlink(missing_ok=True)
    if result.spectrogram is not None:
        paths.append(out / "spectrogram.npz")
        write_spectrogram_npz(result.spectrogram, paths[-1])
    else:
        (out / "spectrogram.npz").unlink(missing_ok=True)
    return paths


def write_tfa_result(summary: dict[str, Any], spectrogram: Spectrogram, out_dir: str | Path) -> list[Path]:
    """``vbi tfa``'s files: ``result.json`` (``summary``) and ``spectrogram.npz``, each written atomically
    into ``out_dir`` (created)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "result.json", out / "spectrogram.npz"]
    text = json.dumps(summary, indent=2, allow_nan=False) + "\n"
    _replace_atomically(paths[0], lambda fh: fh.write(text))
    write_spectrogram_npz(spectrogram, paths[1])
    return paths


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """A result or truth CSV as float columns; empty cells become NaN."""
    with Path(path).open(newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    data = np.array([[float(c) if c != "" else np.nan for c in r] for r in body], dtype=np.float64)
    data = data.reshape(len(body), len(header))
    return {h: data[:, i] for i, h in enumerate(header)}
