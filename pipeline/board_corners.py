"""Sub-pixel checkerboard corners by fitting a blurred X-junction model on the pixel grid.

``cv2.cornerSubPix`` samples its window by bilinear interpolation around the current estimate, which is
not symmetric about a sub-pixel position: on ideal renders of a blurred checkerboard it leaves each
corner ~0.03 px RMS off (measured in ``bench/calibration.py``, fronto-parallel boards without distortion
included), and that bias, not the image noise, then limits a calibration's distortion at the frame's
corners. Here each corner's neighbourhood is fitted, on the pixels themselves (no interpolation), with

    I(p) = a + b · erf(n₁·(p − c) / (√2 σ)) · erf(n₂·(p − c) / (√2 σ)),

where c (px) is the corner, n₁, n₂ the unit normals of the two edges through it (angles φ₁, φ₂), σ (px)
the blur (optics, pixel area and defocus together) and a, b (DN) the grey levels. The model is exact for
two orthogonal edges under a Gaussian blur and point-symmetric about c for any angle. The pixels are
weighted by a Gaussian window (σ_w = 0.3 of the local square, cut at 0.5 of it, so the neighbouring
corners stay out) centred on the starting estimate. Gauss–Newton with Levenberg damping runs for all
corners of a view at once (numpy, batched 7×7 solves).

Pixels follow OpenCV's convention: (0, 0) is the centre of the top-left pixel.
"""

from __future__ import annotations

import numpy as np
from scipy.special import erf

MAX_MOVE_PX = 0.75
"""A fit that moves its corner farther than this from the start (px) is discarded."""
_SQRT2 = np.sqrt(2.0)
_GAUSS = 2.0 / np.sqrt(np.pi)


def _local_spacing(grid: np.ndarray) -> np.ndarray:
    """Per corner of a (rows, cols, 2) grid: the shortest distance to a 4-neighbour, px; (rows, cols)."""
    rows, cols = grid.shape[:2]
    d = np.full((rows, cols), np.inf)
    if cols > 1:
        h = np.linalg.norm(np.diff(grid, axis=1), axis=2)
        d[:, 1:] = np.minimum(d[:, 1:], h)
        d[:, :-1] = np.minimum(d[:, :-1], h)
    if rows > 1:
        v = np.linalg.norm(np.diff(grid, axis=0), axis=2)
        d[1:] = np.minimum(d[1:], v)
        d[:-1] = np.minimum(d[:-1], v)
    return d


def _edge_angles(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angles (rad) of the normals of the edges along the rows and along the columns at each corner."""
    gx = np.gradient(grid, axis=1)  # along a row of corners: the direction of that edge
    gy = np.gradient(grid, axis=0)
    a_row = np.arctan2(gx[..., 1], gx[..., 0]) + np.pi / 2
    a_col = np.arctan2(gy[..., 1], gy[..., 0]) + np.pi / 2
    return a_row, a_col


def refine_board_corners(
    gray: np.ndarray, corners: np.ndarray, board: tuple[int, int], *, iterations: int = 12
) -> np.ndarray:
    """Refine a board's inner corners (cols·rows, 2) px, OpenCV's order, found to a few tenths of a px
    (``cornerSubPix``'s output), by the X-junction fit of the module docstring; returns the refined corners
    (same shape, float64). A corner whose fit fails (not finite, or moving more than :data:`MAX_MOVE_PX`:
    it locked onto something else) keeps its starting position."""
    cols, rows = board
    img = np.asarray(gray, np.float64)
    h, w = img.shape
    c0 = np.asarray(corners, np.float64).reshape(rows, cols, 2)
    spacing = _local_spacing(c0).ravel()
    a1, a2 = (x.ravel() for x in _edge_angles(c0))
    c0 = c0.reshape(-1, 2)
    n = len(c0)

    r = int(np.clip(np.ceil(0.5 * np.median(spacing)), 3, 15))
    off = np.arange(-r, r + 1)
    oy, ox = np.meshgrid(off, off, indexing="ij")
    base = np.rint(c0).astype(int)
    px = base[:, 0, None] + ox.ravel()[None]  # (n, P) integer pixel positions
    py = base[:, 1, None] + oy.ravel()[None]
    inside = (px >= 0) & (px < w) & (py >= 0) & (py < h)
    vals = img[np.clip(py, 0, h - 1), np.clip(px, 0, w - 1)]
    d0 = np.hypot(px - c0[:, 0, None], py - c0[:, 1, None])
    sw = 0.3 * spacing[:, None]
    wts = np.exp(-0.5 * (d0 / sw) ** 2) * (d0 <= 0.5 * spacing[:, None]) * inside

    # a, b from the darkest and brightest pixels; the sign of b is fixed by the checker's phase
    lo = np.percentile(np.where(wts > 0.05, vals, np.nan), 5, axis=1)
    hi = np.percentile(np.where(wts > 0.05, vals, np.nan), 95, axis=1)
    lo, hi = np.nan_to_num(lo, nan=0.0), np.nan_to_num(hi, nan=255.0)
    theta = np.stack([c0[:, 0], c0[:, 1], a1, a2, np.full(n, 1.0), 0.5 * (lo + hi), 0.5 * (hi - lo)], 1)
    # choose b's sign so the model starts on the right phase
    m_pos = _model(theta, px, py)[0]
    theta_neg = theta.copy()
    theta_neg[:, 6] *= -1
    m_neg = _model(theta_neg, px, py)[0]
    neg = (wts * (vals - m_neg) ** 2).sum(1) < (wts * (vals - m_pos) ** 2).sum(1)
    theta[neg, 6] *= -1

    lam = np.full(n, 1e-3)
    cost = (wts * (vals - _model(theta, px, py)[0]) ** 2).sum(1)
    for _ in range(iterations):
        m, J = _model(theta, px, py)
        res = vals - m
        JtW = J.transpose(0, 2, 1) * wts[:, None, :]
        A = JtW @ J
        g = (JtW @ res[..., None])[..., 0]
        diag = np.einsum("nii->ni", A)
        A_damped = A + (lam[:, None] * np.maximum(diag, 1e-9))[:, :, None] * np.eye(7)[None]
        try:
            step = np.linalg.solve(A_damped, g[..., None])[..., 0]
        except np.linalg.LinAlgError:
            break
        trial = theta + step
        trial[:, 4] = np.clip(trial[:, 4], 0.3, 0.5 * r)
        new_cost = (wts * (vals - _model(trial, px, py)[0]) ** 2).sum(1)
        better = np.isfinite(new_cost) & (new_cost < cost)
        theta[better] = trial[better]
        cost[better] = new_cost[better]
        lam = np.where(better, lam * 0.3, lam * 10.0)
    moved = np.hypot(theta[:, 0] - c0[:, 0], theta[:, 1] - c0[:, 1])
    ok = np.isfinite(theta[:, :2]).all(1) & (moved <= MAX_MOVE_PX)
    out = c0.copy()
    out[ok] = theta[ok, :2]
    return out


def _model(theta: np.ndarray, px: np.ndarray, py: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Model values (n, P) and Jacobian (n, P, 7) for parameters (cx, cy, φ₁, φ₂, σ, a, b)."""
    cx, cy, p1, p2, s, a, b = (theta[:, k, None] for k in range(7))
    dx, dy = px - cx, py - cy
    c1, s1, c2, s2 = np.cos(p1), np.sin(p1), np.cos(p2), np.sin(p2)
    u = (c1 * dx + s1 * dy) / (_SQRT2 * s)
    v = (c2 * dx + s2 * dy) / (_SQRT2 * s)
    eu, ev = erf(u), erf(v)
    gu, gv = _GAUSS * np.exp(-u * u), _GAUSS * np.exp(-v * v)
    m = a + b * eu * ev
    k = b / (_SQRT2 * s)
    J = np.empty((*m.shape, 7))
    J[..., 0] = -k * (gu * c1 * ev + eu * gv * c2)
    J[..., 1] = -k * (gu * s1 * ev + eu * gv * s2)
    J[..., 2] = k * gu * (-s1 * dx + c1 * dy) * ev
    J[..., 3] = k * eu * gv * (-s2 * dx + c2 * dy)
    J[..., 4] = -b / s * (gu * u * ev + eu * gv * v)
    J[..., 5] = 1.0
    J[..., 6] = eu * ev
    return m, J
