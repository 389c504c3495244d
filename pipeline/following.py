"""Following a target with the fused correlation filter of seed 001 (ALGORITHMS §3).

Translation comes from KCF (Henriques et al. 2015): a kernelised correlation filter with a Gaussian
kernel, trained in the Fourier domain on the circulant shifts of one padded patch, on HOG-like cell
features under a cosine window. Scale comes from DSST's 1-D scale filter (Danelljan et al. 2014): a
MOSSE filter over a pyramid of ``n_scales`` patches around the new position, sizes ``scale_step**n``
times the current target size. Both models are updated linearly with their own learning rates. A
peak-to-sidelobe ratio (PSR) of the translation response below ``psr_lost`` declares the target lost:
the box stays at the last good one and neither model learns, so the tracker does not drift onto the
background; it keeps searching around the last good box and resumes when the PSR recovers.

Two departures from the papers, both measured on exact synthetic truth (tests/pipeline/test_following.py):
a translation detection recovers only part of a sub-cell or window-attenuated shift, and KCF's model
follows whatever it was trained on, so each frame re-detects up to ``iterations`` times at the new
estimate (secant steps), which leaves ~0.1–0.3 px instead of a lag of about half the per-frame motion; and
the padding is 1.0 rather than 1.5, so that less static background (whose correlation pulls toward the
old position) sits in the window.

Per frame, all work is on the padded patch only, resampled to a fixed template (``template_px``), and on
the small scale samples: the cost does not depend on the frame size.

Conventions: boxes are ``(x, y, w, h)`` float px, top-left corner, width and height (CONTRACT §2);
(0, 0) is the centre of the top-left pixel, so the box centre is ``(x + (w − 1)/2, y + (h − 1)/2)``
— the pixel-centre convention, under which a box of integer pixels ``[x, x + w)`` has its centre at
the middle of those pixels.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["FollowParams", "FollowStep", "FusedTracker", "hog_features"]


@dataclass(frozen=True)
class FollowParams:
    """Parameters of :class:`FusedTracker` (defaults: KCF's HOG setting and DSST's scale filter).

    Parameters
    ----------
    padding : the search/training window is the target box times ``1 + padding`` (KCF: 1.5; 1.0 here: less
        static background in the model, whose pull makes KCF lag a target moving across it).
    lambda_ : ridge regularisation of the translation filter (KCF: 1e-4).
    sigma : bandwidth of the Gaussian kernel, on features normalised by their count (KCF: 0.5).
    output_sigma_factor : std of the translation label, as a fraction of the target's size (KCF: 0.1).
    learning_rate : linear update rate of the translation model per good frame (KCF: 0.02).
    cell_px : HOG cell side, template px (KCF: 4).
    n_bins : HOG orientation bins (unsigned, 0..π).
    template_px : the padded window is resampled so that its area is ``template_px²`` template px.
    n_scales : size of DSST's scale pyramid (odd; DSST: 33).
    scale_step : ratio between neighbouring scales (DSST: 1.02).
    scale_sigma_factor : std of the scale label is ``scale_sigma_factor·sqrt(n_scales)`` scales (DSST: 1/4).
    scale_lambda : regularisation of the scale filter (DSST: 1e-2).
    scale_learning_rate : linear update rate of the scale model per good frame (DSST: 0.025).
    scale_model_px : scale samples are resampled so that their area is ``scale_model_px²`` px (DSST: 512 px²).
    min_scale, max_scale : bounds of the target's size relative to the initial box.
    psr_lost : a PSR of the translation response below this declares the target lost (on this
        project's renders a followed wheel scores ≳ 14 and the empty background where it was ≲ 10).
    psr_exclude : half-side of the square around the peak left out of the sidelobe, cells.
    iterations : translation detections per frame: each one re-samples the patch at the new estimate, which
        removes the cosine window's and the sub-cell interpolation's pull toward the old position; stops
        early once a step is below ``converge_px``.
    converge_px : see ``iterations``, frame px.
    scale_iterations : scale detections per frame (the same refinement for the scale; stops below 0.05 step).
    """

    padding: float = 1.0
    lambda_: float = 1e-4
    sigma: float = 0.5
    output_sigma_factor: float = 0.1
    learning_rate: float = 0.02
    cell_px: int = 4
    n_bins: int = 9
    template_px: int = 64
    n_scales: int = 33
    scale_step: float = 1.02
    scale_sigma_factor: float = 0.25
    scale_lambda: float = 1e-2
    scale_learning_rate: float = 0.025
    scale_model_px: int = 24
    min_scale: float = 0.2
    max_scale: float = 5.0
    psr_lost: float = 12.0
    psr_exclude: int = 2
    iterations: int = 4
    converge_px: float = 0.05
    scale_iterations: int = 1

    def __post_init__(self) -> None:
        if not self.padding >= 0:
            raise ValueError(f"padding must be ≥ 0, got {self.padding}")
        if not (self.lambda_ > 0 and self.sigma > 0 and self.scale_lambda > 0):
            raise ValueError("lambda_, sigma and scale_lambda must be positive")
        for name in ("learning_rate", "scale_learning_rate"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.cell_px < 1 or self.n_bins < 2:
            raise ValueError("cell_px must be ≥ 1 and n_bins ≥ 2")
        if self.template_px < 4 * self.cell_px or self.scale_model_px < 2 * self.cell_px:
            raise ValueError("template_px must be ≥ 4 cells and scale_model_px ≥ 2 cells")
        if self.iterations < 1 or self.scale_iterations < 1:
            raise ValueError("iterations and scale_iterations must be ≥ 1")
        if self.n_scales < 1 or self.n_scales % 2 == 0:
            raise ValueError(f"n_scales must be odd and ≥ 1, got {self.n_scales}")
        if not self.scale_step > 1:
            raise ValueError(f"scale_step must be > 1, got {self.scale_step}")
        if not 0 < self.min_scale <= 1 <= self.max_scale:
            raise ValueError("need 0 < min_scale ≤ 1 ≤ max_scale")


@dataclass(frozen=True)
class FollowStep:
    """One frame's result of :meth:`FusedTracker.update`.

    box_px : (4,) x, y, w, h float px, top-left corner convention (CONTRACT §2).
    psr : peak-to-sidelobe ratio of the translation response.
    lost : True when the PSR test failed (``box_px`` is then the last good box).
    """

    box_px: np.ndarray
    psr: float
    lost: bool


# --- features -------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=16)
def _tent_weights(cell: int) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear spatial binning: cell c is centred on px (c + ½)·cell − ½ and takes each pixel with weight
    max(0, 1 − |distance|/cell), so features move smoothly with sub-cell shifts. Pixel c·cell − cell//2 + t
    has weight ``lo[t]`` (t < cell) or ``hi[t − cell]``."""
    t = np.arange(2 * cell) - cell // 2 - 0.5 * (cell - 1)
    w = np.clip(1.0 - np.abs(t) / cell, 0.0, None).astype(np.float32)
    return w[:cell], w[cell:]


def _tent_bin(x: np.ndarray, cell: int, axis: int) -> np.ndarray:
    """Bilinear binning of ``x`` (size along ``axis`` a multiple of ``cell``) into cells along ``axis``
    (−1 or −2): 2·cell strided multiply-adds (no BLAS: its threads thrash on a busy machine)."""
    lo, hi = _tent_weights(cell)
    n = x.shape[axis] // cell
    left = cell // 2
    shape = list(x.shape)
    shape[axis] = (n + 1) * cell
    xp = np.zeros(shape, np.float32)
    if axis == -1:
        xp[..., left : left + n * cell] = x
        out = lo[0] * xp[..., 0 : n * cell : cell]
        for t in range(1, 2 * cell):
            out += (lo[t] if t < cell else hi[t - cell]) * xp[..., t : t + n * cell : cell]
        return out
    xp[..., left : left + n * cell, :] = x
    out = lo[0] * xp[..., 0 : n * cell : cell, :]
    for t in range(1, 2 * cell):
        out += (lo[t] if t < cell else hi[t - cell]) * xp[..., t : t + n * cell : cell, :]
    return out


@functools.lru_cache(maxsize=64)
def _scatter_base(lead: int, n_bins: int, n_px: int) -> np.ndarray:
    """Flat index of bin 0 of each pixel in a (lead, n_bins, n_px) array; shape (lead·n_px,)."""
    base = (np.arange(lead)[:, None] * (n_bins * n_px) + np.arange(n_px)[None, :]).ravel().astype(np.int32)
    base.flags.writeable = False
    return base


def hog_features(img: np.ndarray, cell_px: int, n_bins: int = 9) -> np.ndarray:
    """fHOG-like cell features of one image (h, w) or a batch (..., h, w), float, any range.

    Unsigned gradient orientations in ``n_bins`` bins (linear interpolation between bins), bilinear
    spatial binning into cells of ``cell_px`` px, each cell normalised by the four 2×2-cell blocks that
    contain it and truncated at 0.2 (Felzenszwalb's scheme, summed over the four normalisations), plus
    the four block energies and the cell's mean intensity. Returns (..., n_bins + 5, h // cell_px,
    w // cell_px) float32, channels first.
    """
    a = np.asarray(img, dtype=np.float32)
    h, w = a.shape[-2:]
    gx = np.empty_like(a)
    gy = np.empty_like(a)
    gx[..., :, 1:-1] = a[..., :, 2:] - a[..., :, :-2]
    gx[..., :, 0] = 2 * (a[..., :, 1] - a[..., :, 0])
    gx[..., :, -1] = 2 * (a[..., :, -1] - a[..., :, -2])
    gy[..., 1:-1, :] = a[..., 2:, :] - a[..., :-2, :]
    gy[..., 0, :] = 2 * (a[..., 1, :] - a[..., 0, :])
    gy[..., -1, :] = 2 * (a[..., -1, :] - a[..., -2, :])
    mag, ang = cv2.cartToPolar(gx.reshape(-1, w), gy.reshape(-1, w))  # ang in [0, 2π)
    pos = ang.reshape(a.shape) * np.float32(n_bins / np.pi)
    pos -= (pos >= n_bins) * np.float32(n_bins)  # unsigned orientation: [0, n_bins)
    b0 = pos.astype(np.int32)
    np.minimum(b0, n_bins - 1, out=b0)
    w1 = pos - b0
    mag = mag.reshape(a.shape)
    b1 = b0 + 1
    b1 *= b1 < n_bins
    base = _scatter_base(a.size // (h * w), n_bins, h * w)  # (..., B, h, w) flat, two bins per pixel
    flat = np.zeros(base.size * n_bins, np.float32)
    m1 = mag * w1
    flat[base + b0.ravel() * np.int32(h * w)] = (mag - m1).ravel()
    flat[base + b1.ravel() * np.int32(h * w)] = m1.ravel()
    chan = flat.reshape(*a.shape[:-2], n_bins, h, w)
    hist = _tent_bin(_tent_bin(chan, cell_px, -1), cell_px, -2)  # (..., B, cy, cx)
    gray = _tent_bin(_tent_bin(a[..., None, :, :], cell_px, -1), cell_px, -2)
    gray = gray / np.float32(cell_px * cell_px * 255.0) - np.float32(0.5)
    energy = (hist * hist).sum(axis=-3)  # (..., cy, cx)
    e = np.concatenate([energy[..., :1, :], energy, energy[..., -1:, :]], axis=-2)  # edge padding
    e = np.concatenate([e[..., :1], e, e[..., -1:]], axis=-1)
    blocks = e[..., :-1, :-1] + e[..., 1:, :-1] + e[..., :-1, 1:] + e[..., 1:, 1:]  # (..., cy+1, cx+1)
    inv = 1.0 / np.sqrt(blocks + 1e-6)
    norms = np.stack([inv[..., :-1, :-1], inv[..., 1:, :-1], inv[..., :-1, 1:], inv[..., 1:, 1:]], -3)
    normed = np.minimum(hist[..., None, :, :, :] * norms[..., :, None, :, :], 0.2)  # (..., 4, B, cy, cx)
    orient = 0.5 * normed.sum(axis=-4)
    texture = 0.2357 * normed.sum(axis=-3)  # (..., 4, cy, cx)
    return np.concatenate([orient, texture, gray], axis=-3).astype(np.float32, copy=False)


def _hann(n: int) -> np.ndarray:
    """Symmetric cosine window of n samples, strictly positive (n ≥ 1)."""
    return (0.5 - 0.5 * np.cos(2 * np.pi * (np.arange(n) + 1) / (n + 1))).astype(np.float32)


def _to_gray(frame: np.ndarray) -> np.ndarray:
    f = np.asarray(frame)
    if f.ndim == 2:
        return f
    if f.ndim == 3 and f.shape[2] == 3:
        return cv2.cvtColor(f, cv2.COLOR_BGR2GRAY)
    if f.ndim == 3 and f.shape[2] == 1:
        return f[..., 0]
    raise ValueError(f"frame must be gray (H, W) or BGR (H, W, 3), got shape {f.shape}")


def _samples(
    gray: np.ndarray, centre: np.ndarray, sizes_px: np.ndarray, out_wh: tuple[int, int]
) -> np.ndarray:
    """Patches of exact (sub-pixel) sizes ``sizes_px`` (n, 2: w, h frame px), all centred on ``centre``
    (x, y px), each resampled to ``out_wh``; replicated border outside the frame. Returns (n, h, w) float32.

    One integer-aligned crop holds them all; when they shrink by 2× or more it is first box-averaged by an
    integer factor (no aliasing), then each patch is one bilinear ``warpAffine`` with the exact scale.
    """
    sizes = np.atleast_2d(np.asarray(sizes_px, dtype=np.float64))
    ow, oh = out_wh
    f = sizes / np.array([ow, oh])  # frame px per output px, (n, 2)
    k = max(int(f.min()), 1)
    half = 0.5 * sizes.max(axis=0) + 2 * k
    x0, y0 = (np.floor(centre - half)).astype(int)
    cw, ch = (np.ceil(2 * half).astype(int) + 1 + k) // k * k
    crop = cv2.getRectSubPix(gray, (int(cw), int(ch)), (x0 + 0.5 * (cw - 1), y0 + 0.5 * (ch - 1)),
                             patchType=cv2.CV_32F)
    if k > 1:
        crop = cv2.resize(crop, (int(cw) // k, int(ch) // k), interpolation=cv2.INTER_AREA)
    out = np.empty((len(sizes), oh, ow), np.float32)
    for i, (fx, fy) in enumerate(f):
        # output px u ↔ frame x = cx + (u − (ow − 1)/2)·fx ↔ reduced-crop px (x − x0 + ½)/k − ½
        tx = (centre[0] - 0.5 * (ow - 1) * fx - x0 + 0.5) / k - 0.5
        ty = (centre[1] - 0.5 * (oh - 1) * fy - y0 + 0.5) / k - 0.5
        m = np.array([[fx / k, 0.0, tx], [0.0, fy / k, ty]])
        cv2.warpAffine(crop, m, (ow, oh), dst=out[i], flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                       borderMode=cv2.BORDER_REPLICATE)
    return out


# --- the tracker ----------------------------------------------------------------------------------------
class FusedTracker:
    """KCF translation + DSST scale, with a PSR loss test (see the module's docstring).

    ``frame``: gray uint8 (H, W) or BGR (H, W, 3). ``box_px``: (x, y, w, h) float px, top-left corner.
    """

    def __init__(self, frame: np.ndarray, box_px: Sequence[float], params: FollowParams | None = None):
        self.params = params or FollowParams()
        self.reinit(frame, box_px)

    # public ---------------------------------------------------------------------------------------------
    def reinit(self, frame: np.ndarray, box_px: Sequence[float]) -> None:
        """Restart on a new box (e.g. from a detection): both models are trained afresh on ``frame``."""
        p = self.params
        x, y, w, h = (float(v) for v in box_px)
        if not (np.isfinite([x, y, w, h]).all() and w >= 1 and h >= 1):
            raise ValueError(f"box_px must be finite with w, h ≥ 1 px, got {list(box_px)}")
        gray = _to_gray(frame)
        self.centre = np.array([x + 0.5 * (w - 1), y + 0.5 * (h - 1)])
        self.base_size = np.array([w, h])
        self.scale = 1.0
        self.last_box = np.array([x, y, w, h], dtype=np.float64)

        # translation: fixed template of the padded window, label, window
        win = self.base_size * (1.0 + p.padding)
        k = p.template_px / math.sqrt(win[0] * win[1])  # template px per frame px at scale 1
        cells = np.maximum(np.round(win * k / p.cell_px).astype(int), 4)
        self.cells = (int(cells[1]), int(cells[0]))  # (rows, cols)
        self.tmpl_wh = (int(cells[0]) * p.cell_px, int(cells[1]) * p.cell_px)
        self.base_window = win
        target_cells = self.base_size * k / p.cell_px
        s = math.sqrt(target_cells[0] * target_cells[1]) * p.output_sigma_factor
        ry = np.fft.fftfreq(self.cells[0], 1.0 / self.cells[0])  # signed offsets 0, 1, …, −1
        rx = np.fft.fftfreq(self.cells[1], 1.0 / self.cells[1])
        label = np.exp(-0.5 * (ry[:, None] ** 2 + rx[None, :] ** 2) / s**2)  # peak at (0, 0)
        self.yf = np.fft.fft2(label)
        self.cos_window = _hann(self.cells[0])[:, None] * _hann(self.cells[1])[None, :]

        # scale: factors, label, window, sample size
        n = np.arange(p.n_scales) - (p.n_scales - 1) // 2
        self.scale_factors = p.scale_step ** n.astype(np.float64)
        ss = p.scale_sigma_factor * math.sqrt(p.n_scales)
        self.ysf = np.fft.fft(np.exp(-0.5 * n**2 / ss**2))
        self.scale_window = _hann(p.n_scales)
        ks = p.scale_model_px / math.sqrt(w * h)
        sc = np.maximum(np.round(self.base_size * ks / p.cell_px).astype(int), 2)
        self.scale_wh = (int(sc[0]) * p.cell_px, int(sc[1]) * p.cell_px)

        xf = self._translation_features(gray)[0]
        self.model_xf = xf
        self.model_alphaf = self._train(xf)
        num, den = self._scale_terms(gray)
        self.scale_num, self.scale_den = num, den

    def update(self, frame: np.ndarray) -> FollowStep:
        """Follow the target into ``frame``; learn from it only when the PSR test passes."""
        p = self.params
        gray = _to_gray(frame)
        psr = float("nan")
        xf = None
        prev_meas = prev_pos = None
        for it in range(p.iterations):
            zf, sx, sy = self._translation_features(gray)
            respf = self.model_alphaf * self._kernel_correlation(zf, self.model_xf)
            if it == 0:  # the loss test, on the response around the last good position
                resp = np.real(np.fft.ifft2(respf))
                iy, ix = np.unravel_index(int(np.argmax(resp)), resp.shape)
                psr = self._psr(resp, iy, ix)
                if not psr >= p.psr_lost:
                    return FollowStep(self.last_box.copy(), psr, True)
            else:
                iy, ix = _grid_peak(respf)
            dy, dx = _refine_peak(respf, iy, ix)
            meas = np.array([dx * p.cell_px * sx, dy * p.cell_px * sy])
            step = meas
            if prev_meas is not None:
                # each detection recovers a fraction g of the remaining offset (g < 1: the window's and the
                # sub-cell interpolation's pull): estimate g per axis from the last two (secant step)
                dp = self.centre - prev_pos
                with np.errstate(divide="ignore", invalid="ignore"):
                    g = (prev_meas - meas) / dp
                ok = (np.abs(dp) > 1e-3) & (g > 0.2) & (g < 1.5)
                step = np.where(ok, meas / np.where(ok, g, 1.0), meas)
            prev_meas, prev_pos = meas, self.centre.copy()
            self.centre = self.centre + step
            if float(np.hypot(*meas)) < p.converge_px:
                xf = zf  # sampled within converge_px of the final centre: train on it
                break

        if p.n_scales > 1:  # DSST at the new position
            zs = None
            for _ in range(p.scale_iterations):
                zs = self._scale_samples(gray)
                sf = (self.scale_num * zs).sum(axis=0) / (self.scale_den + p.scale_lambda)
                sresp = np.real(np.fft.ifft(sf))
                j = int(np.argmax(sresp))
                off = 0.0
                if 0 < j < p.n_scales - 1:
                    off = _parabola_offset(sresp[j - 1], sresp[j], sresp[j + 1])
                n0 = j - (p.n_scales - 1) // 2 + off
                self.scale = float(np.clip(self.scale * p.scale_step**n0, p.min_scale, p.max_scale))
                if abs(n0) >= 0.05:
                    zs = None  # the scale moved: the training samples must be taken again
                else:
                    break
            num, den = self._scale_terms(gray if zs is None else None, zs)
            slr = p.scale_learning_rate
            self.scale_num = (1 - slr) * self.scale_num + slr * num
            self.scale_den = (1 - slr) * self.scale_den + slr * den

        if xf is None or (p.n_scales > 1 and zs is None):
            xf = self._translation_features(gray)[0]
        lr = p.learning_rate
        self.model_xf = (1 - lr) * self.model_xf + lr * xf
        self.model_alphaf = (1 - lr) * self.model_alphaf + lr * self._train(xf)
        size = self.base_size * self.scale
        self.last_box = np.array(
            [self.centre[0] - 0.5 * (size[0] - 1), self.centre[1] - 0.5 * (size[1] - 1), size[0], size[1]]
        )
        return FollowStep(self.last_box.copy(), psr, False)

    # translation filter ---------------------------------------------------------------------------------
    def _translation_features(self, gray: np.ndarray) -> tuple[np.ndarray, float, float]:
        """FFT (C, rows, cols) of the windowed features of the padded patch at the current centre and
        scale, and the frame px per template px in x and y."""
        p = self.params
        size = self.base_window * self.scale
        patch = _samples(gray, self.centre, size, self.tmpl_wh)[0]
        sx, sy = size[0] / self.tmpl_wh[0], size[1] / self.tmpl_wh[1]
        feat = hog_features(patch, p.cell_px, p.n_bins)[:, : self.cells[0], : self.cells[1]]
        return np.fft.fft2(feat * self.cos_window), sx, sy

    def _kernel_correlation(self, xf: np.ndarray, yf: np.ndarray) -> np.ndarray:
        """FFT of the Gaussian kernel correlation k^{xy} over all cyclic shifts (KCF Eq. 31)."""
        n = xf.shape[1] * xf.shape[2]
        numel = n * xf.shape[0]
        xx = float(np.vdot(xf, xf).real) / n  # Parseval: Σ x² over all channels
        yy = float(np.vdot(yf, yf).real) / n
        xy = np.real(np.fft.ifft2((xf * np.conj(yf)).sum(axis=0)))
        d = np.maximum(xx + yy - 2.0 * xy, 0.0) / numel
        return np.fft.fft2(np.exp(-d / self.params.sigma**2))

    def _train(self, xf: np.ndarray) -> np.ndarray:
        """Dual coefficients α̂ = ŷ / (k̂^{xx} + λ) (KCF Eq. 17)."""
        return self.yf / (self._kernel_correlation(xf, xf) + self.params.lambda_)

    def _psr(self, resp: np.ndarray, iy: int, ix: int) -> float:
        """(peak − mean of sidelobe) / std of sidelobe; the sidelobe leaves out ±psr_exclude cells
        (cyclically) around the peak."""
        r = self.params.psr_exclude
        rows, cols = resp.shape
        mask = np.ones(resp.shape, dtype=bool)
        mask[np.ix_(np.arange(iy - r, iy + r + 1) % rows, np.arange(ix - r, ix + r + 1) % cols)] = False
        side = resp[mask]
        if side.size < 2:
            return float("inf")
        std = float(side.std())
        return (float(resp[iy, ix]) - float(side.mean())) / max(std, 1e-12)

    # scale filter ---------------------------------------------------------------------------------------
    def _scale_samples(self, gray: np.ndarray) -> np.ndarray:
        """FFT along the scales of the windowed scale-sample features, (n_scales, D) → (D, n_scales)."""
        p = self.params
        size = self.base_size * self.scale
        patches = _samples(gray, self.centre, self.scale_factors[:, None] * size[None, :], self.scale_wh)
        feat = hog_features(patches, p.cell_px, p.n_bins).reshape(p.n_scales, -1)
        return np.fft.fft(feat.T * self.scale_window[None, :], axis=1)

    def _scale_terms(
        self, gray: np.ndarray | None, xs: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """DSST's numerator ĝ·conj(F̂) per feature (D, n_scales) and denominator Σ|F̂|² (n_scales,), from
        the samples ``xs`` (FFT along the scales) or, when None, from new samples of ``gray``."""
        if self.params.n_scales == 1:
            return np.zeros((1, 1), complex), np.zeros(1)
        if xs is None:
            xs = self._scale_samples(gray)
        return self.ysf[None, :] * np.conj(xs), (xs * np.conj(xs)).real.sum(axis=0)


def _parabola_offset(a: float, b: float, c: float) -> float:
    """Sub-sample offset (−½..½) of the vertex of the parabola through (−1, a), (0, b), (1, c)."""
    den = a - 2 * b + c
    if den >= 0:
        return 0.0
    return float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))


def _grid_peak(respf: np.ndarray) -> tuple[int, int]:
    """Row and column of the largest sample of the response whose DFT is ``respf``."""
    resp = np.real(np.fft.ifft2(respf))
    iy, ix = np.unravel_index(int(np.argmax(resp)), resp.shape)
    return int(iy), int(ix)


def _refine_peak(respf: np.ndarray, iy: int, ix: int, iterations: int = 5) -> tuple[float, float]:
    """Sub-cell peak of the response, signed shift (dy, dx) in cells.

    The response is the band-limited trigonometric polynomial of its DFT ``respf``; a few Newton steps
    from the grid maximum (``iy``, ``ix``) find its continuous maximum (as in ECO). Falls back to the
    grid maximum refined by 1-D parabolas when the Hessian is not negative definite.
    """
    rows, cols = respf.shape
    ky = 2j * np.pi * np.fft.fftfreq(rows)  # d/dy of exp(i2π k y / rows)
    kx = 2j * np.pi * np.fft.fftfreq(cols)
    y0 = iy - rows if iy > rows // 2 else iy
    x0 = ix - cols if ix > cols // 2 else ix
    y, x = float(y0), float(x0)
    for _ in range(iterations):
        ey = np.exp(ky * y) / rows
        ex = np.exp(kx * x) / cols
        g_y = ey @ respf  # (cols,)
        g_yy = (ky * ey) @ respf
        gyy2 = (ky * ky * ey) @ respf
        dx1 = np.real(g_y @ (kx * ex))
        dy1 = np.real(g_yy @ ex)
        dxx = np.real(g_y @ (kx * kx * ex))
        dyy = np.real(gyy2 @ ex)
        dxy = np.real(g_yy @ (kx * ex))
        det = dxx * dyy - dxy * dxy
        if not (dxx < 0 and det > 0):
            break
        step_x = (dyy * dx1 - dxy * dy1) / det
        step_y = (dxx * dy1 - dxy * dx1) / det
        x, y = x - step_x, y - step_y
        if abs(step_x) < 1e-4 and abs(step_y) < 1e-4:
            break
    if abs(x - x0) <= 1.0 and abs(y - y0) <= 1.0:
        return y, x
    resp = np.real(np.fft.ifft2(respf))
    oy = _parabola_offset(resp[(iy - 1) % rows, ix], resp[iy, ix], resp[(iy + 1) % rows, ix])
    ox = _parabola_offset(resp[iy, (ix - 1) % cols], resp[iy, ix], resp[iy, (ix + 1) % cols])
    return y0 + oy, x0 + ox
