"""Camera ego-motion removal: the per-frame fit from reference points' image positions to world mm.

Fixed reference points (supports, piers) have known world coordinates (mm, X along the span, Y down).
In each frame the transform image px → world mm is fitted to the valid ones: 2 points give a
similarity, 3 an affine map, 4 or more a plane homography (ALGORITHMS §1 step 5). Bridge points are
then mapped through it, which removes the camera's motion. With more points than the model needs,
a point that disagrees with the others (leave-one-out residual above a tolerance) is dropped.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

if TYPE_CHECKING:
    from .camera import Camera

MIN_POINTS = 2
_MINIMAL = {"similarity": 2, "affine": 3, "homography": 4}


def model_for(n: int) -> str:
    """The transform that ``n`` reference points determine: similarity, affine or homography."""
    if n < MIN_POINTS:
        raise ValueError(f"at least {MIN_POINTS} reference points are needed (got {n})")
    return "similarity" if n == 2 else "affine" if n == 3 else "homography"


def _similarity(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares similarity (rotation, uniform scale, translation) src → dst (Umeyama), 3×3."""
    zs = src[:, 0] + 1j * src[:, 1]
    zd = dst[:, 0] + 1j * dst[:, 1]
    ms, md = zs.mean(), zd.mean()
    a = np.vdot(zs - ms, zd - md) / np.vdot(zs - ms, zs - ms)
    b = md - a * ms
    return np.array([[a.real, -a.imag, b.real], [a.imag, a.real, b.imag], [0.0, 0.0, 1.0]])


def _affine(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    A = np.c_[src, np.ones(len(src))]
    M, *_ = np.linalg.lstsq(A, dst, rcond=None)
    return np.r_[M.T, [[0.0, 0.0, 1.0]]]


def fit(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The 3×3 transform src (N, 2) → dst (N, 2) of the model that N points determine (least squares)."""
    kind = model_for(len(src))
    if kind == "similarity":
        return _similarity(src, dst)
    if kind == "affine":
        return _affine(src, dst)
    H, _ = cv2.findHomography(src.astype(np.float64), dst.astype(np.float64), 0)
    if H is None:
        raise np.linalg.LinAlgError("degenerate homography")
    return H


def apply(M: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Map points (..., 2) through a 3×3 projective transform."""
    pts = np.asarray(pts, dtype=np.float64)
    h = pts @ M[:, :2].T + M[:, 2]
    return h[..., :2] / h[..., 2:3]


def local_scale(M: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Local scale of the map at each point (N,): √|det J| (world units per image pixel)."""
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    eps = 0.5
    dx = apply(M, pts + np.array([eps, 0.0])) - apply(M, pts - np.array([eps, 0.0]))
    dy = apply(M, pts + np.array([0.0, eps])) - apply(M, pts - np.array([0.0, eps]))
    det = (dx[:, 0] * dy[:, 1] - dx[:, 1] * dy[:, 0]) / (2 * eps) ** 2
    return np.sqrt(np.abs(det))


def _worst_point(img: np.ndarray, world: np.ndarray, idx: np.ndarray) -> tuple[int, float]:
    """The point most likely to be wrong, and its residual (px) against the fit of the others.

    Leave each point out in turn; the suspect is the one whose removal leaves the most self-consistent
    rest (smallest residual of the others' own fit), ties broken by its own residual. When the rest
    is only just determined (5 points, homography) every rest fits itself exactly and the largest own
    residual decides, which can blame the wrong point; more reference points make this reliable.
    """
    best, best_key = -1, (np.inf, 0.0)
    for k in idx:
        rest = idx[idx != k]
        try:
            Minv = fit(world[rest], img[rest])
        except np.linalg.LinAlgError:
            continue
        own = float(np.hypot(*(apply(Minv, world[k]) - img[k])))
        inner = float(np.sqrt(np.mean(np.sum((apply(Minv, world[rest]) - img[rest]) ** 2, axis=1))))
        key = (round(inner, 6), -own)
        if key < best_key:
            best, best_key = int(k), key
    return best, -best_key[1]


@dataclass
class FrameFit:
    """One frame's image → world map (``None`` when too few reference points are valid) and the
    reference points it used (bool per reference point)."""

    M: np.ndarray | None
    used: np.ndarray


def fit_frame(img: np.ndarray, world: np.ndarray, valid: np.ndarray, tol_px: float = 1.5) -> FrameFit:
    """Fit one frame, dropping reference points that disagree with the others.

    ``img`` (N, 2) undistorted px, ``world`` (N, 2) mm, ``valid`` (N,) from the tracker. A point is
    checked only when the others alone determine the same model (so with 5 or more points; fewer leave
    nothing to compare against): leave it out, map its world position back into the image with the
    others' fit and compare in px; the worst point beyond ``tol_px`` is dropped and the check repeats.
    """
    used = valid & np.isfinite(img).all(axis=1)
    while used.sum() >= MIN_POINTS:
        idx = np.flatnonzero(used)
        n = len(idx)
        if n - 1 >= _MINIMAL[model_for(n)]:
            k, err = _worst_point(img, world, idx)
            if k >= 0 and err > tol_px:
                used[k] = False
                continue
        try:
            return FrameFit(fit(img[idx], world[idx]), used)
        except np.linalg.LinAlgError:
            break
    return FrameFit(None, used & False)


def apply_per_frame(M: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Map points (T, ..., 2) through one 3×3 projective transform per frame, ``M`` (T, 3, 3)."""
    pts = np.asarray(pts, dtype=np.float64)
    T = pts.shape[0]
    flat = pts.reshape(T, -1, 2)
    h = np.einsum("tnj,tij->tni", flat, M[:, :, :2]) + M[:, None, :, 2]
    return (h[..., :2] / h[..., 2:3]).reshape(pts.shape)


@dataclass
class FrameMaps:
    """Every frame's map from raw image px to world mm: the lens (``camera``, None for no correction)
    then the frame's reference fit ``M`` (T, 3, 3; NaN where the fit failed, ``fitted`` False)."""

    camera: Camera | None
    M: np.ndarray
    fitted: np.ndarray

    def to_world(self, px: np.ndarray) -> np.ndarray:
        """Raw image px (T, ..., 2) → world mm (same shape); NaN where the frame has no fit or px is NaN."""
        if self.camera is None:
            und = np.asarray(px, dtype=np.float64)
        else:
            und = self.camera.undistort_px(px)
        return apply_per_frame(self.M, und)
