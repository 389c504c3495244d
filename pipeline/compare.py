"""Validation of a finished result against contact sensors (seed 000 §4: Table 2's LVDTs, Fig. 17's
accelerometer).

Inputs: a result directory (``result.json`` and ``displacement.csv`` of CONTRACT §3), a sensor record
(:mod:`pipeline.sensors`) and pairings bridge point → sensor column (``p4=LVDT1``; the vertical
displacement ``dy`` unless ``p4:x=LVDT1``). Conventions: vision time is ``t_s`` of the result (s from the
first frame); **sensor time = vision time + lag**; displacements in mm, Y downward (the vision's sign:
the sensor must read a deflection as positive); accelerations in m/s².

1. **Lag.** Each pair's two signals (displacement, or for an accelerometer the vision displacement
   differentiated twice after a low-pass, against the sensor low-passed the same way) are resampled onto
   one uniform grid (the sensor's rate, at most 1 kHz; linear interpolation over the valid samples), and
   the Pearson correlation is computed for every lag of the grid in ``lag_guess_s ± max_lag_s`` over the
   samples the two share (masked cross-correlations by FFT). Lags where they share less than
   ``min_overlap_s`` are not considered. The pairs' curves are averaged (displacement pairs only, when
   there are any), the peak is refined by a parabola through it and its two neighbours, then refined
   again at the clip's own frame times (the sensor spline-interpolated at each frame time + lag, on lags
   1/20 of a grid step apart, parabola through the best): vision samples are never interpolated there.
2. **Resampling.** The sensor is interpolated (cubic spline, ``scipy.interpolate.make_interp_spline``)
   at each valid vision frame time + lag inside its record (not across gaps of more than 2 sensor
   samples): the common grid is the clip's own frames.
3. **Displacement sensors**: the sensor is zeroed like the vision (``zero="first"``: sensor and vision
   agree at the first shared frame, normally the vision's reference frame, where its displacement is 0 by
   definition: as :mod:`pipeline.accuracy` re-references the truth; ``"mean"``: the mean difference
   removed; ``"none"``), then RMSE, the largest |error|, the error of the peak (the vision's largest
   deflection
   minus the sensor's, signed values of largest magnitude) and the correlation coefficient.
4. **Accelerometers**: on a uniform grid at the clip's median frame rate, the sensor's acceleration and
   the vision's displacement (as seed 000 Fig. 17: differentiating the vision twice amplifies its noise
   ω²-fold, which moved the ridge by 2 Hz on the synthetic test) are each transformed with
   :func:`pipeline.tfa.analyse_signal` (the same method, band and window: the window chosen on the
   sensor), and the two ridges compared column by column (median, RMS and largest difference, Hz) over
   the **compared columns** only, plus RMSE (m/s²) and correlation of the two accelerations in the band
   (all samples).

   *Compared columns* are those where the bridge vibrates in the sensor's record: the sensor's band
   power in the column, E_k = Σ_f P(f, k) over the band's rows of its spectrogram ((m/s²)² on the
   transform's scale; for the RMST the reassigned power, i.e. the energy moved to the time it belongs to,
   so that E_k follows the vibration's envelope rather than the window's σ(f) = 1/(α f), 0.6 s at 4.7 Hz
   on the test clips), is within ``ridge_range_db`` (default 20 dB: an acceleration amplitude at least a
   tenth of the strongest column's) of its largest column: E_k ≥ 10^(−range/10) · max_k E_k. A ridge
   elsewhere is the Viterbi path carried through the sensor's noise, which no vision ridge can be expected
   to follow. A threshold relative to the record's own strongest column is used rather than an absolute
   noise floor because one record does not separate the sensor's noise from a weak ambient vibration (no
   quiet stretch need exist, and the sensor's noise level is not given). On the hand-held test clip (no
   ambient vibration, 1 mg noise) the sensor's columns lie 28–42 dB below the largest while the bridge is
   at rest, rising to 22 dB in the last 0.1 s before the vehicle enters (its transient spread by the window),
   0–15 dB below during the entry and exit transients and 15–25 dB below in the quiet middle of the
   crossing: 20 dB (a tenth in amplitude) drops the columns at rest (compared from 0.87 s) and keeps 81 % of
   the crossing's; on the ambient-excited tripod test clip every column is kept (the weakest is 15.5 dB
   down). The summary says how many columns, what fraction and how many seconds were compared and their
   first and last times; the same statistics over all columns are kept under ``ridge_all_columns``. The
   vision's ridge is its own (the dominant line of its spectrogram in the band, never guided by the
   sensor's: a ridge searched near the sensor's could not stray further than the search's width): where
   something else (a hand-held camera's tremor residual) dominates the vision's spectrum, the two
   disagree, which is what the comparison is for.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .errors import InputError
from .sensors import SensorRecord, load_sensors

COMPARISON_VERSION = 1
MAX_GRID_HZ = 1000.0
"""The lag search's grid never runs faster than this, Hz."""


@dataclass(frozen=True)
class Pairing:
    """Bridge point ``point`` (its ``axis`` displacement, ``"y"`` vertical by default) ↔ sensor column."""

    point: str
    sensor: str
    axis: Literal["x", "y"] = "y"


def parse_pairing(text: str) -> Pairing:
    """``"p4=LVDT1"`` or ``"p4:x=LVDT1"`` → :class:`Pairing`."""
    m = re.fullmatch(r"\s*([^=:\s]+)\s*(?::\s*([xy]))?\s*=\s*(.+?)\s*", text)
    if not m:
        raise InputError(f"--map: expected POINT=SENSOR (or POINT:x=SENSOR), got {text!r}")
    return Pairing(m.group(1), m.group(3), (m.group(2) or "y"))  # type: ignore[arg-type]


def parse_assignments(items: Sequence[str], what: str) -> dict[str, str]:
    """``["LVDT1=mm", ...]`` → ``{"LVDT1": "mm"}`` (for ``--kind`` and ``--unit``)."""
    out: dict[str, str] = {}
    for text in items:
        name, sep, value = text.partition("=")
        if not sep or not name.strip() or not value.strip():
            raise InputError(f"--{what}: expected SENSOR=VALUE, got {text!r}")
        out[name.strip()] = value.strip()
    return out


# ----------------------------------------------------------------------------------------------
# The vision side


@dataclass(frozen=True)
class VisionSeries:
    """A result's displacements: ``t_s`` (T,), per bridge point ``dx_mm``/``dy_mm`` (T,) NaN where invalid;
    ``fps`` the clip's median frame rate."""

    t_s: np.ndarray
    dx_mm: dict[str, np.ndarray]
    dy_mm: dict[str, np.ndarray]
    fps: float
    reference_ids: tuple[str, ...]

    def series(self, point: str, axis: str) -> np.ndarray:
        return (self.dy_mm if axis == "y" else self.dx_mm)[point]


def load_vision(result_dir: str | os.PathLike[str]) -> VisionSeries:
    """Read ``result.json`` and ``displacement.csv`` of a finished result; InputError if they are absent
    or not what CONTRACT §3 describes."""
    from .results import read_csv

    d = Path(result_dir)
    if not d.is_dir():
        raise InputError(f"{d}: no such result folder")
    rj, dc = d / "result.json", d / "displacement.csv"
    for f in (rj, dc):
        if not f.is_file():
            raise InputError(f"{d}: no {f.name} (not a finished result folder of `vbi analyze`)")
    try:
        summary = json.loads(rj.read_text())
        table = read_csv(dc)
    except (ValueError, IndexError, OSError) as err:
        raise InputError(f"{d}: unreadable result files ({err})") from None
    points = summary.get("points") or []
    bridge = [p["id"] for p in points if p.get("kind") == "bridge"]
    refs = tuple(p["id"] for p in points if p.get("kind") == "reference")
    if "t_s" not in table or not bridge:
        raise InputError(f"{dc}: no t_s column or no bridge points")
    dx, dy = {}, {}
    for pid in bridge:
        try:
            ok = table[f"{pid}_valid"] == 1
            dx[pid] = np.where(ok, table[f"{pid}_dx_mm"], np.nan)
            dy[pid] = np.where(ok, table[f"{pid}_dy_mm"], np.nan)
        except KeyError as err:
            raise InputError(f"{dc}: no column {err.args[0]!r}") from None
    fps = float((summary.get("video") or {}).get("fps") or 0.0)
    t = table["t_s"]
    if not fps > 0:
        fps = float(1.0 / np.median(np.diff(t))) if t.size > 1 else 0.0
    return VisionSeries(t, dx, dy, fps, refs)


# ----------------------------------------------------------------------------------------------
# Signal helpers


def _interp_valid(t: np.ndarray, x: np.ndarray, grid: np.ndarray, max_gap_s: float) -> np.ndarray:
    """Linear interpolation of the finite samples of x(t) at ``grid``; NaN outside them and inside gaps
    longer than ``max_gap_s``."""
    ok = np.isfinite(x)
    tt, xx = t[ok], x[ok]
    out = np.full(grid.shape, np.nan)
    if tt.size < 2:
        return out
    inside = (grid >= tt[0]) & (grid <= tt[-1])
    out[inside] = np.interp(grid[inside], tt, xx)
    j = np.clip(np.searchsorted(tt, grid, side="right"), 1, tt.size - 1)
    gap = (tt[j] - tt[j - 1]) > max_gap_s
    out[gap & inside] = np.nan
    return out


def _lowpass(x: np.ndarray, fs: float, cutoff_hz: float) -> np.ndarray:
    """Zero-phase 4th-order Butterworth low-pass of a gap-free series (NaN-free)."""
    from scipy.signal import butter, sosfiltfilt

    if not 0 < cutoff_hz < 0.5 * fs or x.size < 16:
        return x
    sos = butter(4, cutoff_hz, "lowpass", fs=fs, output="sos")
    return sosfiltfilt(sos, x, padlen=min(x.size - 1, 3 * math.ceil(fs / cutoff_hz)))


def _fill(x: np.ndarray) -> np.ndarray:
    """NaNs replaced by linear interpolation (ends held) — for filtering only."""
    ok = np.isfinite(x)
    if ok.all() or not ok.any():
        return np.nan_to_num(x)
    i = np.arange(x.size)
    return np.interp(i, i[ok], x[ok])


def _second_derivative(x: np.ndarray, fs: float) -> np.ndarray:
    """d²x/dt² of a uniform series (central differences), x's unit per s²."""
    return np.gradient(np.gradient(x, 1.0 / fs), 1.0 / fs)


def masked_correlation(v: np.ndarray, s: np.ndarray, min_count: int) -> tuple[np.ndarray, np.ndarray]:
    """Pearson correlation r(m) of v[k] with s[k + m] over the samples finite in both, for every m in
    0..len(s) − len(v); and the number of shared samples n(m). r is NaN where n < ``min_count``."""
    from scipy.signal import correlate

    a = np.isfinite(v).astype(float)
    b = np.isfinite(s).astype(float)
    v0 = np.where(a > 0, v, 0.0)
    s0 = np.where(b > 0, s, 0.0)
    # centre for numerical stability
    v0 = np.where(a > 0, v0 - v0[a > 0].mean(), 0.0)
    s0 = np.where(b > 0, s0 - s0[b > 0].mean(), 0.0)

    def xc(p: np.ndarray, q: np.ndarray) -> np.ndarray:
        return correlate(q, p, mode="valid", method="fft")

    n = np.rint(xc(a, b))
    sv, ss = xc(v0, b), xc(a, s0)
    svs = xc(v0, s0)
    svv, sss = xc(v0 * v0, b), xc(a, s0 * s0)
    with np.errstate(invalid="ignore", divide="ignore"):
        num = n * svs - sv * ss
        den = np.sqrt(np.maximum(n * svv - sv**2, 0) * np.maximum(n * sss - ss**2, 0))
        r = num / den
    r[(n < min_count) | ~np.isfinite(r)] = np.nan
    return r, n


def _parabolic(y: np.ndarray, i: int) -> float:
    """Sub-sample offset (−0.5..0.5) of a peak at i from the parabola through y[i−1], y[i], y[i+1]."""
    if i <= 0 or i >= y.size - 1 or not np.isfinite(y[i - 1 : i + 2]).all():
        return 0.0
    d = y[i - 1] - 2 * y[i] + y[i + 1]
    return float(np.clip(0.5 * (y[i - 1] - y[i + 1]) / d, -0.5, 0.5)) if d < 0 else 0.0


# ----------------------------------------------------------------------------------------------
# Results


@dataclass
class LagEstimate:
    """The lag found: sensor time = vision time + ``lag_s``. ``peak_r`` the (mean) correlation at the
    peak, ``window_s`` the lags searched, ``grid_hz`` the grid's rate, ``per_pair_s`` each pair's own
    peak lag (s, None where it has none), ``fixed`` True when the caller gave the lag."""

    lag_s: float
    peak_r: float | None
    window_s: tuple[float, float]
    grid_hz: float
    per_pair_s: dict[str, float | None]
    used_pairs: list[str]
    fixed: bool = False


@dataclass
class DisplacementComparison:
    """One displacement sensor against its point: RMSE, largest |error|, peak error (mm), correlation."""

    point: str
    axis: str
    sensor: str
    unit: str
    samples: int
    rmse_mm: float
    max_abs_error_mm: float
    peak_vision_mm: float
    peak_sensor_mm: float
    peak_error_mm: float
    correlation: float
    sensor_offset_mm: float
    t_s: np.ndarray = field(repr=False)
    vision_mm: np.ndarray = field(repr=False)
    sensor_mm: np.ndarray = field(repr=False)

    def summary(self) -> dict[str, Any]:
        return {
            "point": self.point, "axis": self.axis, "sensor": self.sensor, "kind": "displacement",
            "unit": self.unit, "samples": self.samples, "rmse_mm": _r(self.rmse_mm),
            "max_abs_error_mm": _r(self.max_abs_error_mm), "peak_vision_mm": _r(self.peak_vision_mm),
            "peak_sensor_mm": _r(self.peak_sensor_mm), "peak_error_mm": _r(self.peak_error_mm),
            "peak_error_pct": _r(100 * self.peak_error_mm / self.peak_sensor_mm)
            if self.peak_sensor_mm else None,
            "correlation": _r(self.correlation), "sensor_offset_mm": _r(self.sensor_offset_mm),
        }


@dataclass
class AccelerationComparison:
    """One accelerometer against its point: both spectrograms (same grid, window and band) and ridges;
    ``ridge_compared`` (T,) the columns whose ridges are compared (module docstring), ``sensor_band_power``
    (T,) the sensor's band power E_k of each column (its spectrogram summed over the band, (m/s²)² on the
    transform's scale), ``column_dt_s`` the columns' spacing (s), ``ridge_range_db`` the rule's range
    (dB)."""

    point: str
    axis: str
    sensor: str
    unit: str
    fs_hz: float
    band_hz: tuple[float, float]
    method: str
    window: dict[str, float]
    t_s: np.ndarray = field(repr=False)
    f_hz: np.ndarray = field(repr=False)
    power_sensor: np.ndarray = field(repr=False)
    power_vision: np.ndarray = field(repr=False)
    ridge_sensor_hz: np.ndarray = field(repr=False)
    ridge_vision_hz: np.ndarray = field(repr=False)
    acc_t_s: np.ndarray = field(repr=False)
    acc_vision: np.ndarray = field(repr=False)
    acc_sensor: np.ndarray = field(repr=False)
    ridge_compared: np.ndarray = field(repr=False)
    sensor_band_power: np.ndarray = field(repr=False)
    column_dt_s: float = 0.0
    ridge_range_db: float = 20.0

    def summary(self) -> dict[str, Any]:
        d = self.ridge_vision_hz - self.ridge_sensor_hz
        fin = np.isfinite(d)
        ok = fin & self.ridge_compared
        e = self.acc_vision - self.acc_sensor
        cols = int(self.t_s.size)
        n_ok = int(ok.sum())
        ts = self.t_s[ok]
        return {
            "point": self.point, "axis": self.axis, "sensor": self.sensor, "kind": "acceleration",
            "unit": self.unit, "fs_hz": _r(self.fs_hz), "band_hz": [_r(b) for b in self.band_hz],
            "method": self.method, "window": self.window, "columns": cols,
            "ridge_compared_columns": n_ok,
            "ridge_compared_fraction": _r(n_ok / cols) if cols else None,
            "ridge_compared_s": _r(n_ok * self.column_dt_s),
            "ridge_compared_span_s": [_r(float(ts[0]), 6), _r(float(ts[-1]), 6)] if n_ok else None,
            "ridge_rule": f"columns whose sensor band power (its spectrogram summed over the band) is "
            f"within {self.ridge_range_db:g} dB of its largest column's",
            "ridge_range_db": _r(self.ridge_range_db),
            **_ridge_stats(self.ridge_sensor_hz, self.ridge_vision_hz, ok),
            "ridge_all_columns": {
                k.removeprefix("ridge_"): v
                for k, v in _ridge_stats(self.ridge_sensor_hz, self.ridge_vision_hz, fin).items()
            },
            "acc_rmse_m_s2": _r(float(np.sqrt(np.mean(e**2)))),
            "acc_correlation": _r(float(np.corrcoef(self.acc_vision, self.acc_sensor)[0, 1])),
            "spectrogram": f"spectrogram_{self.sensor}.npz",
            "vision_spectrogram": "of the point's displacement (as seed 000 Fig. 17; its ω² weighting does "
            "not "
            "move a ridge within a band around one mode)",
            "vision_acceleration": "the point's displacement low-passed (Butterworth 4, zero phase, at "
            "1.2 × the band's top, below 0.45 × the frame rate) and differentiated twice",
        }


def _ridge_stats(rs: np.ndarray, rv: np.ndarray, ok: np.ndarray) -> dict[str, float | None]:
    """Medians of the two ridges and the median, RMS and largest |difference| (vision − sensor) over the
    columns ``ok``, Hz; None where there are none."""
    if not ok.any():
        return dict.fromkeys(("ridge_sensor_median_hz", "ridge_vision_median_hz", "ridge_median_abs_diff_hz",
                              "ridge_rms_diff_hz", "ridge_max_abs_diff_hz"))
    d = rv[ok] - rs[ok]
    return {
        "ridge_sensor_median_hz": _r(float(np.median(rs[ok]))),
        "ridge_vision_median_hz": _r(float(np.median(rv[ok]))),
        "ridge_median_abs_diff_hz": _r(float(np.median(np.abs(d)))),
        "ridge_rms_diff_hz": _r(float(np.sqrt(np.mean(d**2)))),
        "ridge_max_abs_diff_hz": _r(float(np.max(np.abs(d)))),
    }


@dataclass
class Comparison:
    """Everything :func:`compare` found; ``summary()`` is ``comparison.json``."""

    result_dir: str
    sensors_file: str
    lag: LagEstimate
    pairs: list[DisplacementComparison | AccelerationComparison]
    sensor_span_s: tuple[float, float]
    sensor_fs_hz: float
    vision_span_s: tuple[float, float]
    zero: str
    warnings: list[str] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        lag = self.lag
        return {
            "version": COMPARISON_VERSION,
            "result_dir": self.result_dir,
            "sensors_file": self.sensors_file,
            "time_convention": "sensor time = vision time + lag_s",
            "lag_s": _r(lag.lag_s, 6),
            "lag": {
                "method": "given" if lag.fixed else "cross-correlation, parabolic peak refinement",
                "peak_r": _r(lag.peak_r), "window_s": [_r(w, 6) for w in lag.window_s],
                "grid_hz": _r(lag.grid_hz), "pairs_used": lag.used_pairs,
                "per_pair_s": {k: _r(v, 6) for k, v in lag.per_pair_s.items()},
            },
            "vision_span_s": [_r(x, 6) for x in self.vision_span_s],
            "sensor_span_s": [_r(x, 6) for x in self.sensor_span_s],
            "sensor_fs_hz": _r(self.sensor_fs_hz),
            "zero": self.zero,
            "pairs": [p.summary() for p in self.pairs],
            "warnings": list(self.warnings),
        }


def _r(x: float | None, nd: int = 5) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return round(float(x), nd)


# ----------------------------------------------------------------------------------------------
# The comparison


def _check_pairings(vision: VisionSeries, pairings: Sequence[Pairing], record_columns: Sequence[str]) -> None:
    if not pairings:
        raise InputError("--map: at least one POINT=SENSOR is needed")
    bridge = list(vision.dy_mm)
    seen = set()
    for p in pairings:
        if p.point not in vision.dy_mm:
            what = "is a reference point" if p.point in vision.reference_ids else "names no bridge point"
            listed = ", ".join(bridge[:8]) + (", ..." if len(bridge) > 8 else "")
            raise InputError(f"--map {p.point}={p.sensor}: '{p.point}' {what} of the result (have {listed})")
        if (p.point, p.axis, p.sensor) in seen:
            raise InputError(f"--map {p.point}={p.sensor}: given twice")
        seen.add((p.point, p.axis, p.sensor))


def compare(
    result_dir: str | os.PathLike[str],
    sensors_csv: str | os.PathLike[str],
    pairings: Sequence[Pairing],
    *,
    kinds: Mapping[str, str] | None = None,
    units: Mapping[str, str] | None = None,
    time_column: str | None = None,
    fs_hz: float | None = None,
    lag_s: float | None = None,
    lag_guess_s: float = 0.0,
    max_lag_s: float = 5.0,
    min_overlap_s: float | None = None,
    zero: Literal["first", "mean", "none"] = "first",
    f_min_hz: float = 0.5,
    f_max_hz: float | None = None,
    method: Literal["rmst", "mst", "st"] = "rmst",
    ridge_range_db: float = 20.0,
) -> Comparison:
    """Compare a result with a sensor record (module docstring). ``lag_s`` fixes the lag (no search).
    ``min_overlap_s``: default half the vision record, at most 10 s. ``f_min_hz``/``f_max_hz``: the
    accelerometers' band (default up to 0.4 × the frame rate). ``ridge_range_db``: the accelerometers'
    ridges are compared on the columns whose sensor band power is within this many dB of its largest
    column's (module docstring).

    Raises InputError for a missing or malformed result or record, a pairing naming an unknown point or
    sensor column, no overlap in time within the lag window, and a band above the clip's Nyquist.
    """
    if zero not in ("first", "mean", "none"):
        raise InputError(f"zero must be 'first', 'mean' or 'none', got {zero!r}")
    if not (math.isfinite(ridge_range_db) and ridge_range_db > 0):
        raise InputError(f"the ridges' range must be a positive number of dB, got {ridge_range_db}")
    if not (math.isfinite(max_lag_s) and max_lag_s >= 0):
        raise InputError(f"--max-lag must be ≥ 0 s, got {max_lag_s}")
    vision = load_vision(result_dir)
    sensors = list(dict.fromkeys(p.sensor for p in pairings))
    _check_pairings(vision, pairings, sensors)
    rec = load_sensors(sensors_csv, sensors, time_column=time_column, fs_hz=fs_hz, units=units, kinds=kinds)
    tv = vision.t_s
    fps = vision.fps
    valid_any = np.zeros(tv.size, bool)
    for p in pairings:
        valid_any |= np.isfinite(vision.series(p.point, p.axis))
    if valid_any.sum() < 8:
        raise InputError(f"{result_dir}: fewer than 8 valid samples at the mapped points")
    v_lo, v_hi = float(tv[valid_any][0]), float(tv[valid_any][-1])
    dur_v = v_hi - v_lo
    min_ov = min(0.5 * dur_v, 10.0) if min_overlap_s is None else float(min_overlap_s)
    s_lo, s_hi = rec.span_s
    warnings: list[str] = []

    top = 0.4 * fps if f_max_hz is None else float(f_max_hz)
    if any(rec.kinds[p.sensor] == "acceleration" for p in pairings):
        if not 0 < f_min_hz < top:
            raise InputError(f"the band must satisfy 0 < f_min < f_max, got {f_min_hz:g} and {top:g} Hz")
        if top >= 0.5 * fps:
            raise InputError(f"--f-max {top:g} Hz is not below the Nyquist frequency {0.5 * fps:g} Hz of the "
                             f"{fps:g} fps clip")
    lp_hz = min(1.2 * top, 0.45 * fps)

    # --- lag
    if lag_s is not None:
        window = (float(lag_s), float(lag_s))
    else:
        window = (lag_guess_s - max_lag_s, lag_guess_s + max_lag_s)
    # the largest overlap any lag in the window gives
    best_overlap = max(
        min(v_hi + L, s_hi) - max(v_lo + L, s_lo)
        for L in np.clip([window[0], window[1], s_lo - v_lo, s_hi - v_hi], window[0], window[1])
    )
    if best_overlap < min_ov:
        raise InputError(
            f"{Path(sensors_csv).name}: no overlap in time: the record spans {s_lo:g} to {s_hi:g} s, the "
            "clip "
            f"{v_lo:g} to {v_hi:g} s, and no lag in {window[0]:g} to {window[1]:g} s makes them share "
            f"{min_ov:g} s (sensor time = vision time + lag; give --lag-guess or --max-lag)"
        )
    if lag_s is not None:
        lag = LagEstimate(float(lag_s), None, window, 0.0, {}, [], fixed=True)
    else:
        lag = _find_lag(vision, rec, pairings, window, min_ov, lp_hz)
        if lag.peak_r is not None and lag.peak_r < 0.5:
            warnings.append(f"weak correlation at the lag found (r = {lag.peak_r:.2f}): check the pairing, "
                            "the sensor's sign and the lag window")

    # --- per pair
    out: list[DisplacementComparison | AccelerationComparison] = []
    max_gap = 2.5 / rec.fs_hz
    for p in pairings:
        if rec.kinds[p.sensor] == "displacement":
            out.append(_compare_displacement(vision, rec, p, lag.lag_s, zero, max_gap))
        else:
            out.append(
                _compare_acceleration(vision, rec, p, lag.lag_s, f_min_hz, top, lp_hz, method, max_gap,
                                      ridge_range_db)
            )
    for c in out:
        if isinstance(c, DisplacementComparison) and c.correlation < -0.5:
            warnings.append(f"{c.point} vs {c.sensor}: negative correlation ({c.correlation:.2f}): the "
                            "sensor "
                            "may read downward displacement as negative (vision: Y downward, positive)")
    return Comparison(str(result_dir), Path(sensors_csv).name, lag, out, rec.span_s, rec.fs_hz,
                      (v_lo, v_hi), zero, warnings)


def _lag_signals(vision: VisionSeries, rec: SensorRecord, p: Pairing, lp_hz: float, grid_hz: float):
    """The pair's vision and sensor signals to correlate, each as (t, x): displacement as is; for an
    accelerometer both low-passed at ``lp_hz`` and the vision one differentiated twice (m/s²)."""
    t = vision.t_s
    x = vision.series(p.point, p.axis)
    s = rec.values[p.sensor]
    if rec.kinds[p.sensor] == "displacement":
        return (t, x), (rec.t_s, s)
    ok = np.isfinite(x)
    tg = np.arange(t[ok][0], t[ok][-1], 1.0 / vision.fps)
    xg = _interp_valid(t, x, tg, 3.0 / vision.fps)
    acc = _second_derivative(_lowpass(_fill(xg), vision.fps, lp_hz), vision.fps) * 1e-3
    acc[~np.isfinite(xg)] = np.nan
    sf = _lowpass(_fill(s), rec.fs_hz, lp_hz)
    sf[~np.isfinite(s)] = np.nan
    return (tg, acc), (rec.t_s, sf)


def _find_lag(
    vision: VisionSeries, rec: SensorRecord, pairings: Sequence[Pairing], window: tuple[float, float],
    min_overlap_s: float, lp_hz: float,
) -> LagEstimate:
    grid_hz = float(min(rec.fs_hz, MAX_GRID_HZ))
    dt = 1.0 / grid_hz
    disp = [p for p in pairings if rec.kinds[p.sensor] == "displacement"]
    use = disp or list(pairings)
    curves: list[np.ndarray] = []
    per_pair: dict[str, float | None] = {}
    lags = None
    for p in pairings:
        (tv, xv), (ts, xs) = _lag_signals(vision, rec, p, lp_hz, grid_hz)
        okv = np.isfinite(xv)
        g_v = np.arange(tv[okv][0], tv[okv][-1] + 0.5 * dt, dt)
        v = _interp_valid(tv, xv, g_v, max(3.0 / vision.fps, 2 * dt))
        m_lo = math.floor(window[0] / dt)
        m_hi = math.ceil(window[1] / dt)
        g_s = g_v[0] + np.arange(m_lo, m_hi + g_v.size) * dt
        s = _interp_valid(ts, xs, g_s, 2.5 / rec.fs_hz)
        r, _ = masked_correlation(v, s, max(8, int(min_overlap_s / dt)))
        lags = np.arange(m_lo, m_hi + 1) * dt
        key = f"{p.point}:{p.axis}={p.sensor}"
        if np.isfinite(r).any():
            i = int(np.nanargmax(r))
            per_pair[key] = float((m_lo + i + _parabolic(r, i)) * dt)
        else:
            per_pair[key] = None
        if p in use:
            curves.append(r)
    assert lags is not None
    mean = np.nanmean(np.stack(curves), axis=0) if len(curves) > 1 else curves[0]
    inside = (lags >= window[0] - 1e-12) & (lags <= window[1] + 1e-12)
    mean = np.where(inside, mean, np.nan)
    if not np.isfinite(mean).any():
        raise InputError("no lag in the window gives enough shared samples to correlate the records")
    i = int(np.nanargmax(mean))
    coarse = float(lags[i] + _parabolic(mean, i) * dt)
    # Refine at the clip's own frame times: the sensor (spline) against the vision samples as they are, on
    # lags 1/20 of a grid step apart around the coarse peak (interpolating the vision between frames
    # would blur what the frames alias, e.g. a 19 Hz mode at 30 fps).
    fine = coarse + np.linspace(-2 * dt, 2 * dt, 81)
    fine = fine[(fine >= window[0] - 1e-12) & (fine <= window[1] + 1e-12)]
    r_fine = np.nanmean(np.stack([_frame_correlation(vision, rec, p, fine, lp_hz) for p in use]), axis=0)
    if np.isfinite(r_fine).any():
        j = int(np.nanargmax(r_fine))
        step = float(fine[1] - fine[0]) if fine.size > 1 else 0.0
        lag_s, peak = float(fine[j] + _parabolic(r_fine, j) * step), float(r_fine[j])
    else:
        lag_s, peak = coarse, float(mean[i])
    used = [f"{p.point}:{p.axis}={p.sensor}" for p in use]
    return LagEstimate(lag_s, peak, window, grid_hz, per_pair, used)


def _frame_correlation(vision: VisionSeries, rec: SensorRecord, p: Pairing, lags: np.ndarray,
                       lp_hz: float) -> np.ndarray:
    """Pearson r of the pair's vision samples (at their own times) with the sensor interpolated at those
    times + each lag (cubic spline); NaN where fewer than 8 samples are shared."""
    (tv, xv), (ts, xs) = _lag_signals(vision, rec, p, lp_hz, 0.0)
    ok = np.isfinite(xv)
    tv, xv = tv[ok], xv[ok]
    tmp = SensorRecord(rec.path, ts, {"x": xs}, {}, {}, None, rec.fs_hz)
    q = tv[None, :] + lags[:, None]
    s = _sensor_at(tmp, "x", q.ravel(), 2.5 / rec.fs_hz).reshape(q.shape)
    out = np.full(lags.size, np.nan)
    for k in range(lags.size):
        m = np.isfinite(s[k])
        if m.sum() >= 8 and xv[m].std() > 0 and s[k][m].std() > 0:
            out[k] = np.corrcoef(xv[m], s[k][m])[0, 1]
    return out


def _sensor_at(rec: SensorRecord, name: str, t_query: np.ndarray, max_gap_s: float) -> np.ndarray:
    """Cubic-spline interpolation of a sensor channel at ``t_query`` (sensor time); NaN outside its record
    or in gaps longer than ``max_gap_s``."""
    from scipy.interpolate import make_interp_spline

    t, x = rec.t_s, rec.values[name]
    ok = np.isfinite(x)
    out = np.full(t_query.shape, np.nan)
    tt, xx = t[ok], x[ok]
    if tt.size < 4:
        return out
    spl = make_interp_spline(tt, xx, k=3)
    inside = (t_query >= tt[0]) & (t_query <= tt[-1])
    j = np.clip(np.searchsorted(tt, t_query, side="right"), 1, tt.size - 1)
    inside &= (tt[j] - tt[j - 1]) <= max_gap_s
    out[inside] = spl(t_query[inside])
    return out


def _peak(x: np.ndarray) -> float:
    """The signed value of largest magnitude."""
    return float(x[int(np.argmax(np.abs(x)))])


def _compare_displacement(vision: VisionSeries, rec: SensorRecord, p: Pairing, lag_s: float, zero: str,
                          max_gap_s: float) -> DisplacementComparison:
    t = vision.t_s
    v = vision.series(p.point, p.axis)
    s = _sensor_at(rec, p.sensor, t + lag_s, max_gap_s)
    ok = np.isfinite(v) & np.isfinite(s)
    if ok.sum() < 8:
        raise InputError(f"{p.point} vs {p.sensor}: fewer than 8 shared samples after the alignment")
    tt, vv, ss = t[ok], v[ok], s[ok]
    if zero == "first":
        offset = float(ss[0] - vv[0])
    elif zero == "mean":
        offset = float(np.mean(ss - vv))
    else:
        offset = 0.0
    ss = ss - offset
    err = vv - ss
    pv, ps = _peak(vv), _peak(ss)
    r = float(np.corrcoef(vv, ss)[0, 1]) if vv.std() > 0 and ss.std() > 0 else float("nan")
    return DisplacementComparison(
        p.point, p.axis, p.sensor, rec.units[p.sensor], int(ok.sum()),
        float(np.sqrt(np.mean(err**2))), float(np.max(np.abs(err))), pv, ps, pv - ps, r, offset, tt, vv, ss,
    )


def _compare_acceleration(
    vision: VisionSeries, rec: SensorRecord, p: Pairing, lag_s: float, f_min: float, f_max: float,
    lp_hz: float, method: str, max_gap_s: float, ridge_range_db: float = 20.0,
) -> AccelerationComparison:
    from . import tfa

    fps = vision.fps
    t = vision.t_s
    x = vision.series(p.point, p.axis)
    ok = np.isfinite(x)
    s_lo, s_hi = rec.span_s
    lo = max(float(t[ok][0]), s_lo - lag_s)
    hi = min(float(t[ok][-1]), s_hi - lag_s)
    grid = np.arange(lo, hi, 1.0 / fps)
    if grid.size < 16:
        raise InputError(f"{p.point} vs {p.sensor}: fewer than 16 shared samples after the alignment")
    xg = _fill(_interp_valid(t, x, grid, 3.0 / fps))
    acc_v = _second_derivative(_lowpass(xg, fps, lp_hz), fps) * 1e-3  # mm/s² → m/s²
    sf = _lowpass(_fill(rec.values[p.sensor]), rec.fs_hz, lp_hz)
    acc_s = np.interp(grid + lag_s, rec.t_s, sf)
    try:
        st = tfa.analyse_signal(acc_s, fps, f_min, f_max, method, "auto")
        vt = tfa.analyse_signal(xg, fps, f_min, f_max, method, st.window,
                                df_hz=st.tfr.grid.df_hz, dt_s=st.tfr.grid.dt_s)
    except InputError as err:
        raise InputError(f"{p.point} vs {p.sensor}: {err}") from None
    rs, rv = st.ridge.f_hz, vt.ridge.f_hz
    n = min(rs.size, rv.size)
    # the sensor's band power per column, as its spectrogram shows it (the RMST's reassigned power)
    band_power = np.asarray(st.tfr.power[:, :n], dtype=float).sum(axis=0)
    top_power = float(band_power.max()) if n else 0.0
    compared = (band_power >= top_power * 10.0 ** (-ridge_range_db / 10.0)) if top_power > 0 else \
        np.zeros(n, bool)
    return AccelerationComparison(
        p.point, p.axis, p.sensor, rec.units[p.sensor], fps, (f_min, f_max), method, st.window.to_dict(),
        grid[0] + st.tfr.t_s[:n], st.tfr.f_hz, st.tfr.power[:, :n], vt.tfr.power[:, :n], rs[:n], rv[:n],
        grid, acc_v, acc_s, compared, band_power, float(st.tfr.grid.dt_s), float(ridge_range_db),
    )


# ----------------------------------------------------------------------------------------------
# Files


def _atomic(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_comparison(cmp: Comparison, out_dir: str | os.PathLike[str]) -> list[Path]:
    """Write ``comparison.json``, ``aligned.csv`` (one row per clip frame: ``t_s`` vision time,
    ``t_sensor_s``, then per displacement pair ``<point>_d<axis>_mm`` and ``<sensor>_mm`` (zeroed), empty
    where not shared) and per accelerometer ``spectrogram_<sensor>.npz`` (both spectrograms and ridges,
    ``ridge_compared`` the columns compared, ``sensor_band_power`` the sensor's E_k, and the two
    accelerations) into ``out_dir`` (created)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "comparison.json"]
    text = json.dumps(cmp.summary(), indent=2, allow_nan=False) + "\n"
    _atomic(paths[0], lambda p: p.write_text(text))
    disp = [c for c in cmp.pairs if isinstance(c, DisplacementComparison)]
    if disp:
        t_all = np.unique(np.concatenate([c.t_s for c in disp]))
        header = ["t_s", "t_sensor_s"]
        cols = [t_all, t_all + cmp.lag.lag_s]
        for c in disp:
            idx = np.searchsorted(t_all, c.t_s)
            v = np.full(t_all.size, np.nan)
            s = np.full(t_all.size, np.nan)
            v[idx], s[idx] = c.vision_mm, c.sensor_mm
            header += [f"{c.point}_d{c.axis}_mm", f"{c.sensor}_mm"]
            cols += [v, s]
        table = np.stack(cols, axis=1)

        def write_csv(p: Path) -> None:
            with p.open("w", newline="") as fh:
                fh.write(",".join(header) + "\n")
                for row in table:
                    fh.write(",".join("" if not np.isfinite(x) else f"{x:.6f}" for x in row) + "\n")

        paths.append(out / "aligned.csv")
        _atomic(paths[-1], write_csv)
    for c in cmp.pairs:
        if isinstance(c, AccelerationComparison):
            arrays = {
                "t_s": c.t_s, "f_hz": c.f_hz, "power_sensor": c.power_sensor.astype(np.float32),
                "power_vision": c.power_vision.astype(np.float32), "ridge_sensor_hz": c.ridge_sensor_hz,
                "ridge_vision_hz": c.ridge_vision_hz, "ridge_compared": c.ridge_compared,
                "sensor_band_power": c.sensor_band_power, "acc_t_s": c.acc_t_s,
                "acc_vision_m_s2": c.acc_vision, "acc_sensor_m_s2": c.acc_sensor,
            }
            paths.append(out / f"spectrogram_{c.sensor}.npz")

            def write_npz(p: Path, arrays=arrays) -> None:
                with p.open("wb") as fh:
                    np.savez(fh, **arrays)

            _atomic(paths[-1], write_npz)
    return paths
