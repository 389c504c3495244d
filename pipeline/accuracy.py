"""Accuracy of a result against synthetic ground truth (``truth.csv`` of ``pipeline.synth``).

Used by ``vbi demo``, the tests and ``bench/accuracy.py``. The displacement error of a bridge point
is the Euclidean distance between measured and true world displacement (mm) in its valid frames;
in px it is divided by the result's ``scale_mm_per_px``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .results import Result


@dataclass(frozen=True)
class PointAccuracy:
    """One bridge point: RMSE and max error (mm and px) over valid frames, valid fraction, resets."""

    id: str
    rmse_mm: float
    rmse_px: float
    max_mm: float
    valid_fraction: float
    resets: int


def _truth_at(truth: dict[str, np.ndarray], column: str, t_s: np.ndarray) -> np.ndarray:
    tt = truth["t_s"]
    if len(tt) == len(t_s) and np.allclose(tt, t_s, atol=1e-4):
        return truth[column]
    return np.interp(t_s, tt, truth[column])


def displacement_accuracy(result: Result, truth: dict[str, np.ndarray]) -> list[PointAccuracy]:
    """Per bridge point accuracy of ``result`` against ``truth`` (columns ``<id>_dx_mm``, ``<id>_dy_mm``).

    The truth is re-referenced to the result's reference frame (the first frame with a valid sample).
    """
    out = []
    for p in result.points:
        if p.kind != "bridge":
            continue
        d = result.displacement[p.id]
        tx = _truth_at(truth, f"{p.id}_dx_mm", result.t_s)
        ty = _truth_at(truth, f"{p.id}_dy_mm", result.t_s)
        ok = d.valid
        if ok.any():
            k0 = int(np.flatnonzero(ok)[0])
            err = np.hypot(d.dx_mm - (tx - tx[k0]), d.dy_mm - (ty - ty[k0]))[ok]
            rmse, mx = float(np.sqrt(np.mean(err**2))), float(err.max())
        else:
            rmse = mx = float("nan")
        out.append(PointAccuracy(p.id, rmse, rmse / result.scale_mm_per_px, mx, float(ok.mean()), p.resets))
    return out


def overall(acc: list[PointAccuracy]) -> dict[str, float]:
    """Pooled figures over all bridge points: RMSE (mm, px), worst valid fraction, total resets."""
    rm = np.array([a.rmse_mm for a in acc])
    rp = np.array([a.rmse_px for a in acc])
    return {
        "rmse_mm": float(np.sqrt(np.nanmean(rm**2))),
        "rmse_px": float(np.sqrt(np.nanmean(rp**2))),
        "min_valid_fraction": float(min(a.valid_fraction for a in acc)),
        "resets": int(sum(a.resets for a in acc)),
    }
