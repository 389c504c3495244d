"""Point tracking: the poor-feature-point (PFP) tracker of seed 000 §3.2 and the conventional KLT baseline.

Both track N image points one frame at a time (``step(gray)``) and report, per frame, the position of
each point (px, OpenCV convention), whether it is valid, and whether its ROI was reset.

PFP (ALGORITHMS §1, steps 1–4), per point and frame n:

1. the feature is the Harris–Stephens corner with the largest response in a ``window_px`` square ROI
   (sub-pixel by a parabola through the response's peak);
2. single-level Lucas–Kanade (``maxLevel=0``) with a ``window_px`` window from frame n−1 to n;
3. failure when the error score 1 − SSD/(Σ 255²) of the two windows is below ``min_error_score``, or the
   forward–backward error exceeds ``max_fb_error_px``, or LK reports no solution;
4. on failure the ROI is reset at the predicted position and the Harris corner there is the new feature.

The seed predicts with constant velocity (Eqs. 9–10: x_{n−1} + d_{n−2}), which cannot follow a hand-held
camera that jumps further than the window between two frames. ``predict="background"`` (the default)
first estimates the frame-to-frame motion of the whole set of points (each point's patch matched in a
±``search_px`` region, then a robust similarity fit, so a few bad matches do not matter) and starts LK and
any reset from there. ``refine="anchor"`` then refines each position against the point's template in
the first frame: frame-to-frame tracking accumulates its errors like a random walk, the anchored
estimate does not. ``bench/accuracy.py`` measures each choice.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np

_LK_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-3)
_TEMPLATE_HALF = 4  # 9×9 patches for the frame-to-frame motion estimate
_TILE_HALF = 12  # mosaic tiles of 25×25 px around each point


@dataclass(frozen=True)
class TrackingParams:
    """Tracker settings (the spec's ``tracking`` object). Units: px."""

    method: str = "pfp"
    window_px: int = 5
    min_error_score: float = 0.98
    max_fb_error_px: float = 1.0
    predict: str = "background"
    refine: str = "anchor"
    search_px: int = 16

    @classmethod
    def from_spec(cls, tracking: Any, frame_width: int) -> TrackingParams:
        """From the spec's tracking model; the motion search grows with the resolution (16 px at 1080p)."""
        d = tracking if isinstance(tracking, dict) else tracking.model_dump()
        search = max(16, round(16 * frame_width / 1920))
        keys = ("method", "window_px", "min_error_score", "max_fb_error_px", "predict", "refine")
        return cls(**{k: d[k] for k in keys if k in d}, search_px=search)


@dataclass
class StepResult:
    """One frame: ``xy`` (N, 2) px, ``valid`` (N,) bool, ``reset`` (N,) bool."""

    xy: np.ndarray
    valid: np.ndarray
    reset: np.ndarray


class Tracker(Protocol):
    resets: np.ndarray

    def step(self, gray: np.ndarray) -> StepResult: ...


def error_score(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Seed 000 Eq. 6 per window: 1 − SSD / (n_pixels · 255²). ``a``, ``b``: (..., h, w) intensities."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ssd = ((a - b) ** 2).sum(axis=(-2, -1))
    return 1.0 - ssd / (a.shape[-1] * a.shape[-2] * 255.0**2)


def _parabola_peak(c_m: float, c_0: float, c_p: float) -> float:
    """Sub-sample offset in (−0.5, 0.5) of the extremum of a parabola through three samples."""
    den = c_m - 2.0 * c_0 + c_p
    if den >= 0 or not np.isfinite(den):
        return 0.0
    return float(np.clip(0.5 * (c_m - c_p) / den, -0.5, 0.5))


def harris_peak(gray: np.ndarray, centre: np.ndarray, roi_px: int) -> tuple[np.ndarray, float]:
    """The strongest Harris–Stephens corner in a ``roi_px`` square ROI around ``centre`` (px).

    Returns the sub-pixel position and its response (0 on a flat patch, where the centre is kept).
    """
    half = roi_px // 2
    pad = half + 3
    cx, cy = round(centre[0]), round(centre[1])
    size = 2 * pad + 1
    crop = cv2.getRectSubPix(gray, (size, size), (float(cx), float(cy))).astype(np.float32)
    R = cv2.cornerHarris(crop, blockSize=3, ksize=3, k=0.04)
    roi = R[pad - half : pad + half + 1, pad - half : pad + half + 1]
    iy, ix = np.unravel_index(int(np.argmax(roi)), roi.shape)
    response = float(roi[iy, ix])
    if response <= 0:
        return np.array([float(cx), float(cy)]), 0.0
    py, px = iy + pad - half, ix + pad - half
    ox = _parabola_peak(R[py, px - 1], R[py, px], R[py, px + 1])
    oy = _parabola_peak(R[py - 1, px], R[py, px], R[py + 1, px])
    return np.array([cx + ix - half + ox, cy + iy - half + oy], dtype=np.float64), response


def _mosaic(gray: np.ndarray, centres: np.ndarray, half: int) -> tuple[np.ndarray, np.ndarray]:
    """Square tiles of side 2·half+1 around the rounded ``centres``, side by side in one image.

    Returns the mosaic and the offset (N, 2) to add to a point's frame coordinates to get its mosaic
    coordinates. Lucas–Kanade then runs once on the mosaic instead of on the whole frame.
    """
    side = 2 * half + 1
    origin = np.round(centres) - half
    mosaic = np.empty((side, side * len(centres)), dtype=gray.dtype)
    for i, (cx, cy) in enumerate(np.round(centres)):
        mosaic[:, i * side : (i + 1) * side] = cv2.getRectSubPix(gray, (side, side), (float(cx), float(cy)))
    offset = np.c_[np.arange(len(centres)) * side, np.zeros(len(centres))] - origin
    return mosaic, offset


def _windows(img: np.ndarray, pts: np.ndarray, size: int) -> np.ndarray:
    """Bilinear ``size``×``size`` windows of ``img`` centred at ``pts`` (N, 2) → (N, size, size) float."""
    return np.stack(
        [cv2.getRectSubPix(img, (size, size), (float(x), float(y)), patchType=cv2.CV_32F) for x, y in pts]
    )


def _lk(prev: np.ndarray, nxt: np.ndarray, p0: np.ndarray, guess: np.ndarray, win: int):
    """Single-level Lucas–Kanade with an initial guess; returns positions (N, 2) and success (N,)."""
    p1, status, _ = cv2.calcOpticalFlowPyrLK(
        prev,
        nxt,
        p0.astype(np.float32).reshape(-1, 1, 2),
        guess.astype(np.float32).reshape(-1, 1, 2).copy(),
        winSize=(win, win),
        maxLevel=0,
        criteria=_LK_CRITERIA,
        flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
    )
    return p1.reshape(-1, 2).astype(np.float64), status.ravel().astype(bool)


class PfpTracker:
    """The PFP tracker (module docstring). ``points_px``: (N, 2) user pixels in the first frame."""

    def __init__(self, gray0: np.ndarray, points_px: np.ndarray, params: TrackingParams):
        self.p = params
        self.win = params.window_px
        found = [harris_peak(gray0, c, self.win) for c in np.asarray(points_px, dtype=np.float64)]
        self.xy = np.array([f[0] for f in found])
        self.response0 = np.array([f[1] for f in found])
        self.prev_xy = self.xy.copy()  # x_{n-2}, for the seed's constant-velocity prediction
        self.prev = gray0
        self.resets = np.zeros(len(self.xy), dtype=np.int64)
        self.anchor_xy = self.xy.copy()
        self.anchor, self.anchor_off = _mosaic(gray0, self.anchor_xy, _TILE_HALF)
        self.anchor_win = _windows(self.anchor, self.anchor_xy + self.anchor_off, self.win)

    @property
    def initial(self) -> StepResult:
        """The first frame: the detected features, all valid."""
        n = len(self.xy)
        return StepResult(self.xy.copy(), np.ones(n, bool), np.zeros(n, bool))

    def _background_motion(self, gray: np.ndarray) -> np.ndarray:
        """Predicted positions in ``gray`` from the common frame-to-frame motion of all points."""
        s, t = self.p.search_px, _TEMPLATE_HALF
        tsize, rsize = 2 * t + 1, 2 * (s + t) + 1
        src, dst, score = [], [], []
        for x, y in np.round(self.xy):
            tpl = cv2.getRectSubPix(self.prev, (tsize, tsize), (float(x), float(y)))
            reg = cv2.getRectSubPix(gray, (rsize, rsize), (float(x), float(y)))
            c = cv2.matchTemplate(reg, tpl, cv2.TM_CCOEFF_NORMED)
            _, best, _, (ix, iy) = cv2.minMaxLoc(c)
            ox = _parabola_peak(c[iy, ix - 1], c[iy, ix], c[iy, ix + 1]) if 0 < ix < c.shape[1] - 1 else 0.0
            oy = _parabola_peak(c[iy - 1, ix], c[iy, ix], c[iy + 1, ix]) if 0 < iy < c.shape[0] - 1 else 0.0
            src.append((x, y))
            dst.append((x + ix - s + ox, y + iy - s + oy))
            score.append(best)
        src_a, dst_a = np.array(src), np.array(dst)
        good = np.array(score) > 0.5
        if good.sum() >= 3:
            M, _ = cv2.estimateAffinePartial2D(src_a[good], dst_a[good], method=cv2.LMEDS)
            if M is not None:
                return self.xy @ M[:, :2].T + M[:, 2]
        if good.any():
            return self.xy + np.median(dst_a[good] - src_a[good], axis=0)
        return self.xy.copy()

    def step(self, gray: np.ndarray) -> StepResult:
        """Track all points into the next frame ``gray`` (uint8, same size as the first)."""
        p, win = self.p, self.win
        if p.predict == "background":
            guess = self._background_motion(gray)
            reset_at = guess
        else:
            guess = self.xy.copy()
            reset_at = self.xy + (self.xy - self.prev_xy)
        prev_m, prev_off = _mosaic(self.prev, self.xy, _TILE_HALF)
        cur_m, cur_off = _mosaic(gray, guess, _TILE_HALF)
        x0 = self.xy + prev_off
        fwd, ok_f = _lk(prev_m, cur_m, x0, guess + cur_off, win)
        back, ok_b = _lk(cur_m, prev_m, fwd, x0, win)
        fb = np.hypot(*(back - x0).T)
        score = error_score(_windows(prev_m, x0, win), _windows(cur_m, fwd, win))
        failed = ~(ok_f & ok_b & (fb <= p.max_fb_error_px) & (score >= p.min_error_score))
        failed |= ~np.isfinite(fwd).all(axis=1)
        new = fwd - cur_off
        valid = ~failed
        for i in np.flatnonzero(failed):
            new[i], response = harris_peak(gray, reset_at[i], win)
            valid[i] = response >= 0.25 * self.response0[i] > 0
            self.resets[i] += 1
        if p.refine == "anchor":
            inside = (np.abs(new - np.round(guess)) <= _TILE_HALF - win).all(axis=1)
            ref, ok_r = _lk(self.anchor, cur_m, self.anchor_xy + self.anchor_off, new + cur_off, win)
            a_score = error_score(self.anchor_win, _windows(cur_m, ref, win))
            ok_r &= inside & (a_score >= p.min_error_score) & (np.hypot(*(ref - cur_off - new).T) <= 2.0)
            new = np.where(ok_r[:, None], ref - cur_off, new)
            valid &= ok_r
        self.prev_xy, self.xy, self.prev = self.xy, new, gray
        return StepResult(new.copy(), valid, failed)


class KltTracker:
    """The seed's baseline (Fig. 9): pyramidal KLT (3 levels), no failure checks, no ROI reset.

    A point is marked invalid only in frames where OpenCV's LK reports no solution; it keeps going from
    whatever position LK returned, as the conventional tracker does.
    """

    LEVELS = 3

    def __init__(self, gray0: np.ndarray, points_px: np.ndarray, params: TrackingParams):
        self.win = params.window_px
        self.xy = np.asarray(points_px, dtype=np.float64).copy()
        self.resets = np.zeros(len(self.xy), dtype=np.int64)
        self.prev = gray0

    @property
    def initial(self) -> StepResult:
        n = len(self.xy)
        return StepResult(self.xy.copy(), np.ones(n, bool), np.zeros(n, bool))

    def step(self, gray: np.ndarray) -> StepResult:
        p1, status, _ = cv2.calcOpticalFlowPyrLK(
            self.prev,
            gray,
            self.xy.astype(np.float32).reshape(-1, 1, 2),
            None,
            winSize=(self.win, self.win),
            maxLevel=self.LEVELS,
            criteria=_LK_CRITERIA,
        )
        self.prev = gray
        self.xy = p1.reshape(-1, 2).astype(np.float64)
        valid = status.ravel().astype(bool) & np.isfinite(self.xy).all(axis=1)
        return StepResult(self.xy.copy(), valid, np.zeros(len(self.xy), bool))


def make_tracker(gray0: np.ndarray, points_px: np.ndarray, params: TrackingParams) -> PfpTracker | KltTracker:
    """The tracker that ``params.method`` names (``"pfp"`` or ``"klt"``)."""
    cls = {"pfp": PfpTracker, "klt": KltTracker}[params.method]
    return cls(gray0, points_px, params)
