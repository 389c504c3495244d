"""Time–frequency analysis: the Stockwell transform (ST), the modified S-transform (MST), its reassigned
form (RMST), the choice of the MST's window, Rényi concentration and a ridge extractor (ALGORITHMS §5).

Units: time in s, frequency in Hz, sample rate ``fs`` in Hz. A transform row at frequency f is

    S(τ, f) = ∫ x(t) w_f(τ − t) e^{−i2πft} dt,   w_f(t) = e^{−t²/(2σ(f)²)} / (√(2π) σ(f)),

computed in its FFT form ``S[n, :] = IFFT_m(X[n + m] · G_n[m])``, ``G_n = exp(−2π² σ(f_n)² ν_m²)``, with
σ(f) = 1/(α (|f| + β)^γ) (:class:`Window`; (1, 0, 1) is the ST). For A·cos(2πf₀t) on a row the magnitude is
A/2 (two-sided spectrum); the analytic signal gives A, which is the ``stockwell`` package's convention.

How the cost stays bounded (see :func:`make_grid`):

- **rows only in [f_min, f_max]**, on a uniform grid of FFT bins of the padded record (not one per bin for
  a long record);
- **padding**: the record is zero-padded by ``pad_sigmas``·σ(f_min) so the circular FFT form does not wrap
  the end onto the start;
- **decimation in the FFT domain**: each row reads only the bins where its Gaussian exceeds e^{−40}
  (|ν| ≤ 9/(2πσ)), so nothing above f_max + 9/(2πσ(f_max)) is ever touched, and the row's spectrum is
  folded onto a time grid of ``step`` input samples before one short inverse FFT. That is exactly the
  transform of the record ideally low-passed and decimated to fs/step (no FIR ripple or delay): the
  columns are exact samples of the full-rate transform;
- **chunks**: rows are processed in blocks of bounded memory; only the F×T outputs are kept;
- **reassignment at little extra cost**: one more inverse FFT per row (SN, the spectrum weighted by ν,
  gives both t̂ and f̂ for a Gaussian window), S̄ straight from a forward FFT of the conjugated row
  spectrum, no complex division (SN·S̄/|S|²), the per-cell arithmetic in cache-sized tiles with reused
  buffers, and one ``np.bincount`` for the whole RMST (:func:`transform`).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import scipy.fft as sfft

from .errors import InputError

Method = Literal["st", "mst", "rmst"]

GAUSS_CUT = 9.0
"""Each row's Gaussian is cut where it falls below exp(−GAUSS_CUT²/2) ≈ 2.6e-18 of its peak."""
PAD_SIGMAS = 4.0
"""Default zero padding, in units of the widest window σ(f_min) (leakage e^{−8} ≈ 3e-4 at the ends)."""
MAX_ROWS = 400
MAX_COLS = 4096
CHUNK_BYTES = 4 << 20
"""Rough memory budget of one block of rows (complex work arrays), bytes: small enough that a block's
transform is still in the CPU's cache when its per-cell arithmetic runs."""
REASSIGN_FLOOR = 1e-6
"""RMST skips |S|² below this fraction of the largest |S|² so far (rows are done from f_min up, in
blocks)."""
_TINY = float(np.finfo(np.float64).tiny)
BINCOUNT_CELLS = 4 << 20
"""RMST grids up to this many cells scatter with one ``np.bincount`` (an index per cell, 8 bytes each);
larger ones with ``np.add.at`` block by block (slower per cell, no F×T index array)."""
TILE_CELLS = 8192
"""Cells per tile of the reassignment arithmetic (its float64 temporaries stay in the CPU's cache)."""


# ----------------------------------------------------------------------------------------------
# The window


@dataclass(frozen=True)
class Window:
    """The MST window: σ(f) = 1/(α (|f| + β)^γ), s, for f in Hz. (1, 0, 1) is the Stockwell transform,
    γ = 0 a Gaussian STFT of σ = 1/α."""

    alpha: float = 1.0
    beta: float = 0.0
    gamma: float = 1.0

    def __post_init__(self) -> None:
        if not (self.alpha > 0 and self.beta >= 0 and self.gamma >= 0):
            raise InputError(f"tfa.params: need alpha > 0, beta ≥ 0, gamma ≥ 0, got {self}")

    def sigma_s(self, f_hz: np.ndarray | float) -> np.ndarray:
        """σ(f), s."""
        return 1.0 / (self.alpha * (np.abs(np.asarray(f_hz, dtype=float)) + self.beta) ** self.gamma)

    def to_dict(self) -> dict[str, float]:
        return {"alpha": float(self.alpha), "beta": float(self.beta), "gamma": float(self.gamma)}


ST_WINDOW = Window(1.0, 0.0, 1.0)


# ----------------------------------------------------------------------------------------------
# The grid


def _is_smooth(n: int) -> bool:
    """True when n has no prime factor above 5 (fast FFT length)."""
    for p in (2, 3, 5):
        while n % p == 0 and n > 1:
            n //= p
    return n == 1


def _smooth_at_least(n: int) -> int:
    """The smallest 5-smooth integer ≥ n (n ≥ 1)."""
    while not _is_smooth(n):
        n += 1
    return n


def _smooth_at_most(n: int) -> int:
    """The largest 5-smooth integer ≤ n (n ≥ 1)."""
    while not _is_smooth(n):
        n -= 1
    return n


@dataclass(frozen=True)
class Grid:
    """Where a transform is evaluated.

    ``rows``: FFT bin of each row in the padded record of ``n_fft`` samples (frequency rows·fs/n_fft);
    columns at input samples ``0, step, 2·step, …`` below ``n`` (time k·step/fs, s, from the first
    sample). ``n_fft`` is a multiple of ``step``.
    """

    fs_hz: float
    n: int
    n_fft: int
    step: int
    rows: np.ndarray

    @property
    def f_hz(self) -> np.ndarray:
        """Row frequencies, Hz, shape (F,)."""
        return self.rows * (self.fs_hz / self.n_fft)

    @property
    def n_cols(self) -> int:
        return -(-self.n // self.step)

    @property
    def t_s(self) -> np.ndarray:
        """Column times, s, shape (T,)."""
        return np.arange(self.n_cols) * (self.step / self.fs_hz)

    @property
    def dt_s(self) -> float:
        return self.step / self.fs_hz

    @property
    def df_hz(self) -> float:
        """Row spacing, Hz (the bin spacing when there is one row)."""
        d = np.diff(self.rows)
        return float(d[0] if d.size else 1) * self.fs_hz / self.n_fft

    @property
    def m_cols(self) -> int:
        """Columns of the whole padded record (the inverse FFT length)."""
        return self.n_fft // self.step


def _check_band(fs: float, f_min: float, f_max: float) -> None:
    if not fs > 0:
        raise InputError(f"sample rate must be positive, got {fs} Hz")
    if not 0 < f_min < f_max:
        raise InputError(f"band must satisfy 0 < f_min < f_max, got [{f_min:g}, {f_max:g}] Hz")
    if f_max >= fs / 2:
        raise InputError(f"f_max {f_max:g} Hz is not below the Nyquist frequency {fs / 2:g} Hz")


def make_grid(
    n: int,
    fs: float,
    f_min: float,
    f_max: float,
    window: Window = ST_WINDOW,
    *,
    df_hz: float | None = None,
    dt_s: float | None = None,
    max_rows: int = MAX_ROWS,
    max_cols: int = MAX_COLS,
    pad_sigmas: float = PAD_SIGMAS,
) -> Grid:
    """Choose the frequency rows and time columns of a transform of ``n`` samples at ``fs`` Hz.

    Rows: every ``df_hz`` (default: the bin spacing, coarsened so there are at most ``max_rows``) from
    f_min to f_max, on bins of the padded record; when ``df_hz`` is given the padded length is chosen so
    that it is an exact multiple of the bin spacing where one exists within 2× the needed length.
    Columns: every ``dt_s`` (default: every sample, coarsened to at most ``max_cols`` columns), rounded to
    a 5-smooth number of samples. Padding: ``pad_sigmas``·σ(f_min) of zeros after the record; with
    ``pad_sigmas=0`` there is none and the transform is circular (``n_fft = n`` when step divides n).
    """
    _check_band(fs, f_min, f_max)
    if n < 2:
        raise InputError(f"a record needs at least 2 samples, got {n}")
    if dt_s is None:
        step = _smooth_at_least(max(1, math.ceil(n / max_cols)))
    else:
        step = _smooth_at_most(min(max(1, round(dt_s * fs)), n))
    sig_max = float(np.max(window.sigma_s(np.array([f_min, f_max]))))
    pad = math.ceil(pad_sigmas * sig_max * fs)
    need = n + pad
    m0 = -(-need // step)
    m_cols = None
    if pad_sigmas == 0:
        m_cols = m0
    elif df_hz is not None:
        for m in range(m0, 2 * m0 + 1):
            k = df_hz * m * step / fs
            if _is_smooth(m) and abs(k - round(k)) < 1e-9 * max(1.0, k) and round(k) >= 1:
                m_cols = m
                break
    if m_cols is None:
        m_cols = sfft.next_fast_len(m0)
        while not _is_smooth(m_cols):
            m_cols = sfft.next_fast_len(m_cols + 1)
    n_fft = m_cols * step
    dbin = fs / n_fft
    if df_hz is None:
        stride = max(1, math.ceil((f_max - f_min) / dbin / max(max_rows - 1, 1)))
    else:
        stride = max(1, round(df_hz / dbin))
    lo = math.ceil(f_min / dbin - 1e-9)
    hi = math.floor(f_max / dbin + 1e-9)
    rows = np.arange(lo, hi + 1, stride, dtype=np.int64)
    if rows.size == 0:
        rows = np.array([max(1, round(0.5 * (f_min + f_max) / dbin))], dtype=np.int64)
    return Grid(float(fs), int(n), int(n_fft), int(step), rows)


def stockwell_grid(n: int, lo: int, hi: int, fs: float = 1.0) -> Grid:
    """The ``stockwell`` package's grid: bins ``lo..hi`` of the unpadded record, every sample (circular)."""
    return Grid(float(fs), int(n), int(n), 1, np.arange(lo, hi + 1, dtype=np.int64))


# ----------------------------------------------------------------------------------------------
# The transform, row block by row block


class _Spectrum:
    """The FFT of the zero-padded record, readable at any signed bin (real input keeps only the rfft)."""

    def __init__(self, x: np.ndarray, n_fft: int):
        self.n_fft = n_fft
        self.real = not np.iscomplexobj(x)
        if self.real:
            self.X = sfft.rfft(np.asarray(x, dtype=np.float64), n_fft)
        else:
            self.X = sfft.fft(np.asarray(x, dtype=np.complex128), n_fft)

    def at(self, bins: np.ndarray) -> np.ndarray:
        """X at any signed bins (int array), complex, new array."""
        N = self.n_fft
        k = bins % N
        if not self.real:
            return self.X[k]
        neg = k > N // 2  # bin k > N/2 is conj(X[N − k])
        v = self.X[np.where(neg, N - k, k)]
        np.conjugate(v, out=v, where=neg)
        return v

    def take(self, a: int, b: int) -> np.ndarray:
        """X at the consecutive signed bins a, a+1, …, b − 1 (any sign, b − a ≤ n_fft), complex, new array."""
        N = self.n_fft
        if not self.real:
            a0 = a % N
            idx = np.arange(a0, a0 + (b - a))
            idx[idx >= N] -= N
            return self.X[idx] if a0 + (b - a) > N else self.X[a0 : a0 + (b - a)].copy()
        out = np.empty(b - a, np.complex128)
        h = N // 2
        pos = a
        while pos < b:  # walk the periods of the two-sided spectrum in pieces of one kind
            k = pos % N
            if k <= h:
                n = min(b - pos, h + 1 - k)
                out[pos - a : pos - a + n] = self.X[k : k + n]
            else:  # bin k > N/2 is conj(X[N − k]), descending
                n = min(b - pos, N - k)
                out[pos - a : pos - a + n] = np.conj(
                    self.X[N - k : N - k - n : -1] if N - k - n >= 0 else self.X[N - k :: -1][:n]
                )
            pos += n
        return out


@dataclass
class _Block:
    """Transform values of one block of rows at every column: ``SC``, the complex conjugate of S (what the
    reassignment needs: S_T/S = S_T·S̄/|S|²), and (if asked) ``SN``, the transform with the row's spectrum
    weighted by its signed offset frequency ν (Hz·units). The transform with window t·w is
    S_T = i·2πσ²·SN, so S_T/S = i·2πσ²·SN/S and the reassignment reads f̂ = f + Re(SN/S),
    t̂ = τ − 2πσ²·Im(SN/S). The arrays are views of work buffers reused by the next block: copy to keep."""

    rows: slice
    SC: np.ndarray
    SN: np.ndarray | None


def _blocks(
    x: np.ndarray | _Spectrum, grid: Grid, window: Window, with_time: bool, workers: int | None
) -> Iterator[_Block]:
    """S̄ (and SN, see :class:`_Block`) on ``grid``, one block of rows at a time; ``x`` is the record or
    its :class:`_Spectrum` (of length ``grid.n_fft``). S̄ is the forward FFT of the conjugated row
    spectrum, scaled by 1/M (exactly the conjugate of the inverse FFT, at no extra cost).

    Rows whose Gaussian support fits in one period of the output (no folding: every row of the
    ``stockwell`` grid, the low rows of a decimated one) are filled all at once by fancy indexing; the
    others row by row, folding their spectrum onto the decimated time grid."""
    spec = x if isinstance(x, _Spectrum) else _Spectrum(x, grid.n_fft)
    M, T, N = grid.m_cols, grid.n_cols, grid.n_fft
    fs = grid.fs_hz
    sig = window.sigma_s(grid.f_hz)
    # half-support in bins: |ν| ≤ GAUSS_CUT·s_ν, s_ν = 1/(2πσ)
    half = np.ceil(GAUSS_CUT / (2 * np.pi * sig) * N / fs).astype(np.int64)
    full = 2 * half + 1 >= N
    k_lo = np.where(full, N // 2, half)  # offsets −k_lo … k_hi around each row's bin
    k_hi = np.where(full, N - N // 2 - 1, half)
    unfolded = k_lo + k_hi + 1 <= M
    a_gauss = 2 * np.pi**2 * (sig * fs / N) ** 2  # G[m] = exp(−a·m²), m in bins
    scale = 1.0 / grid.step  # folding onto every step-th sample: the inverse FFT of length M, not N
    per_row = 16 * (M * (3 if with_time else 2)) + 48 * np.minimum(2 * half + 1, N)
    F = grid.rows.size
    blocks: list[tuple[int, int]] = []
    start = 0
    while start < F:
        stop, budget = start, 0
        while stop < F and (stop == start or budget + per_row[stop] <= CHUNK_BYTES):
            budget += per_row[stop]
            stop += 1
        blocks.append((start, stop))
        start = stop
    nb_max = max(b - a for a, b in blocks)
    Ybuf = np.empty((nb_max, M), np.complex128)
    YNbuf = np.empty((nb_max, M), np.complex128) if with_time else None
    for start, stop in blocks:
        nb = stop - start
        Y = Ybuf[:nb]
        Y.fill(0)
        YN = None
        if YNbuf is not None:
            YN = YNbuf[:nb]
            YN.fill(0)
        vec = np.flatnonzero(unfolded[start:stop])
        if vec.size:
            r = start + vec
            cnt = k_lo[r] + k_hi[r] + 1
            first = np.cumsum(cnt) - cnt
            m = np.arange(int(cnt.sum()), dtype=np.int64) - np.repeat(first + k_lo[r], cnt)
            v = spec.at(np.repeat(grid.rows[r], cnt) + m)
            mf = m.astype(np.float64)
            g = np.exp(-np.repeat(a_gauss[r], cnt) * mf * mf)
            if scale != 1.0:
                g *= scale
            v *= g
            dst = np.repeat(vec * M, cnt) + m
            dst[m < 0] += M
            if YN is not None:
                mf *= fs / N
                YN.reshape(-1)[dst] = v * mf
            Y.reshape(-1)[dst] = np.conjugate(v, out=v)
        for i in np.flatnonzero(~unfolded[start:stop]):
            r = start + int(i)
            k, m_hi = int(k_lo[r]), int(k_hi[r])
            m_pos = np.arange(0, max(k, m_hi) + 1, dtype=np.float64)
            g_pos = np.exp(-a_gauss[r] * m_pos * m_pos)
            g = np.concatenate([g_pos[k:0:-1], g_pos[: m_hi + 1]])  # offsets −k … m_hi, even in m
            if scale != 1.0:
                g *= scale
            v = spec.take(int(grid.rows[r]) - k, int(grid.rows[r]) + m_hi + 1)
            v *= g
            if YN is not None:
                _fold_into(YN[i], v * (np.arange(-k, m_hi + 1, dtype=np.float64) * (fs / N)), -k, M)
            _fold_into(Y[i], np.conjugate(v, out=v), -k, M)
        SC = sfft.fft(Y, axis=1, norm="forward", overwrite_x=True, workers=workers)[:, :T]
        SN = None
        if YN is not None:
            SN = sfft.ifft(YN, axis=1, overwrite_x=True, workers=workers)[:, :T]
        yield _Block(slice(start, stop), SC, SN)


def _fold_into(out: np.ndarray, v: np.ndarray, m0: int, M: int) -> None:
    """Add the values ``v`` at signed bin offsets m0, m0+1, … into ``out`` (length M) modulo M."""
    pos, i, L = m0 % M, 0, v.size
    while i < L:
        n = min(M - pos, L - i)
        out[pos : pos + n] += v[i : i + n]
        i += n
        pos = 0


# ----------------------------------------------------------------------------------------------
# Public transforms


@dataclass
class TFR:
    """A time–frequency representation on ``grid``.

    ``power`` (F×T): |S|² for ST/MST, the reassigned |S|² for RMST (the same total energy, moved, less
    what is reassigned outside the grid or lies below :data:`REASSIGN_FLOOR`; a view, not C-contiguous).
    ``f_hat_hz`` (F×T): the reassigned frequency of each cell of the (M)ST (NaN where |S| is 0), Hz;
    ``coef`` (F×T complex): S itself, when asked for.
    """

    grid: Grid
    method: Method
    window: Window
    power: np.ndarray
    f_hat_hz: np.ndarray | None = None
    coef: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    @property
    def t_s(self) -> np.ndarray:
        return self.grid.t_s

    @property
    def f_hz(self) -> np.ndarray:
        return self.grid.f_hz


def _prepare(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x)
    if x.ndim != 1:
        raise InputError(f"the signal must be one-dimensional, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise InputError("the signal has non-finite samples (NaN or inf); fill or drop them first")
    return x


def transform(
    x: np.ndarray,
    fs: float,
    f_min: float,
    f_max: float,
    method: Method = "rmst",
    window: Window = ST_WINDOW,
    *,
    grid: Grid | None = None,
    keep_coef: bool = False,
    reassign_frequency: bool = True,
    workers: int | None = None,
    **grid_kw,
) -> TFR:
    """The ST, MST or RMST of ``x`` (real or complex samples at ``fs`` Hz) in [f_min, f_max] Hz.

    ``method="st"`` ignores ``window`` (σ = 1/f). ``grid`` (default :func:`make_grid` with ``grid_kw``)
    sets the rows and columns. ``reassign_frequency`` also computes ``f_hat_hz`` (one more inverse FFT
    per row, always done for RMST). ``keep_coef`` keeps the complex S (F×T).
    """
    x = _prepare(x)
    if method not in ("st", "mst", "rmst"):
        raise InputError(f"tfa.method must be 'st', 'mst' or 'rmst', got {method!r}")
    win = ST_WINDOW if method == "st" else window
    if grid is None:
        grid = make_grid(x.size, fs, f_min, f_max, win, **grid_kw)
    F, T = grid.rows.size, grid.n_cols
    with_time = method == "rmst" or reassign_frequency
    power = np.empty((F, T))
    f_hat = np.empty((F, T)) if with_time else None
    coef = np.empty((F, T), np.complex128) if keep_coef else None
    sig = win.sigma_s(grid.f_hz)
    # RMST: |S|² accumulated at each cell's reassigned (t̂, f̂) cell of the grid with a one-cell border all
    # round, (F+2)×(T+2): whatever is reassigned outside the grid (or is below the floor) lands on the
    # border, which is dropped
    rmst = method == "rmst"
    # scatter by one np.bincount of every cell's index at the end (fastest) unless that index array would
    # be large; then by np.add.at, block by block, into the accumulator
    scatter_at = rmst and F * T > BINCOUNT_CELLS
    acc = np.zeros((F + 2) * (T + 2)) if scatter_at else None
    dest_all = np.empty((F, T), np.intp) if rmst and not scatter_at else None
    peak = 0.0
    ctx = _TileCtx(grid, sig)
    for b in _blocks(x, grid, win, with_time, workers):
        if coef is not None:
            np.conjugate(b.SC, out=coef[b.rows])
        nb = b.rows.stop - b.rows.start
        bdest = None
        if dest_all is not None:
            bdest = dest_all[b.rows]
        elif acc is not None:  # the block's destination indices, in a buffer reused by every block
            if ctx.dest is None or ctx.dest.shape[0] < nb:
                ctx.dest = np.empty((nb, T), np.intp)
            bdest = ctx.dest[:nb]
        for rows, cols, tb in ctx.tiles(b.rows, with_time):
            r = slice(rows.start - b.rows.start, rows.stop - b.rows.start)
            s = b.SC[r, cols]
            p = power[rows, cols]
            np.multiply(s.real, s.real, out=p)
            np.multiply(s.imag, s.imag, out=tb[0])
            p += tb[0]
            if b.SN is None:
                continue
            hh, ww = tb.shape[1], tb.shape[2]
            _reassign_tile(
                ctx, rows, s, b.SN[r, cols], p, f_hat[rows, cols], None if bdest is None else bdest[r, cols],
                ctx.col_off[None, cols], tb, ctx.qbuf[: hh * ww].reshape(hh, ww),
            )
        if bdest is not None:
            pb = power[b.rows]
            peak = max(peak, float(pb.max()))
            # below the floor (and |S|² so small that 1/|S|² overflows: the index is undefined): onto the
            # border
            np.copyto(bdest, 0, where=pb <= max(REASSIGN_FLOOR * peak, _TINY))
            if acc is not None:
                np.add.at(acc, bdest.reshape(-1), pb.reshape(-1))  # C-contiguous, 1-D: numpy's fast path
    out = TFR(grid, method, win, power, f_hat, coef)
    if dest_all is not None:
        acc = np.bincount(dest_all.reshape(-1), weights=power.reshape(-1), minlength=(F + 2) * (T + 2))
        del dest_all
    if acc is not None:
        out.extra["mst_power"] = power
        out.power = acc.reshape(F + 2, T + 2)[1:-1, 1:-1]  # a view: the border is dropped
    return out


class _TileCtx:
    """Per-transform constants of the per-cell arithmetic and its tiling: row frequencies f (Hz),
    −2πσ²/Δt per row (s), 1/Δf (s), row and column indices + 1.5 (the border, and ½ so that ``floor``
    rounds to the nearest), the grid's shape (F, T), and tiles of at most :data:`TILE_CELLS` cells with
    their work buffers (float, complex, index and mask; reused, and small enough to stay in the CPU's
    cache)."""

    def __init__(self, grid: Grid, sig: np.ndarray):
        self.f_rows = grid.f_hz
        self.F, self.T = grid.rows.size, grid.n_cols
        self.t_scale = -2 * np.pi * sig**2 / grid.dt_s
        self.inv_df = 1.0 / grid.df_hz
        self.row_off = np.arange(self.F) + 1.5
        self.col_off = np.arange(self.T) + 1.5
        self.w = min(self.T, TILE_CELLS)  # a tile is whole rows, or part of one row: C-contiguous
        self.h = max(1, TILE_CELLS // self.w)
        self.bufs = np.empty((3, min(self.h, self.F), self.w))
        self.qbuf = np.empty(min(self.h, self.F) * self.w, np.complex128)
        self.dest: np.ndarray | None = None

    def tiles(self, rows: slice, with_time: bool) -> Iterator[tuple[slice, slice, np.ndarray]]:
        """(row slice, column slice, work buffers of that shape) covering the rows ``rows``."""
        for a in range(rows.start, rows.stop, self.h):
            hh = min(self.h, rows.stop - a)
            for c0 in range(0, self.T, self.w):
                c1 = min(c0 + self.w, self.T)
                yield slice(a, a + hh), slice(c0, c1), self.bufs[: 3 if with_time else 1, :hh, : c1 - c0]


def _reassign_tile(
    c: _TileCtx,
    rows: slice,
    SC: np.ndarray,
    SN: np.ndarray,
    P: np.ndarray,
    f_hat: np.ndarray,
    dest: np.ndarray | None,
    col_off: np.ndarray,
    bufs: np.ndarray,
    qbuf: np.ndarray,
) -> None:
    """The reassignment of one tile, in place: ``f_hat`` (Hz; NaN where S = 0) from
    f̂ = f + Re(SN·S̄)/|S|² and, when ``dest`` is given, the flat index of the nearest cell of (t̂, f̂),
    t̂ = τ − 2πσ²·Im(SN·S̄)/|S|², in the bordered (F+2)×(T+2) grid, clamped onto the border where it is
    outside (undefined where S = 0: the caller drops those cells) (:class:`_Block`). ``SC`` is S̄, ``P``
    |S|², ``col_off`` the tile's columns + 1.5, ``bufs`` three float and ``qbuf`` one complex work array
    of the tile's shape. SN/S is written as SN·S̄/|S|²: no complex division."""
    inv, u, v = bufs[0], bufs[1], bufs[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        np.divide(1.0, P, out=inv)  # inf where S = 0: the products below are then NaN
        q = np.multiply(SN, SC, out=qbuf)
        np.multiply(q.real, inv, out=f_hat)  # f̂ − f, Hz
        if dest is not None:
            np.multiply(f_hat, c.inv_df, out=v)
            v += c.row_off[rows, None]
            np.maximum(v, 0.0, out=v)
            np.minimum(v, c.F + 1.5, out=v)
            np.floor(v, out=v)  # 1 + row of f̂ (0 or F + 1: outside)
            v *= c.T + 2
        f_hat += c.f_rows[rows, None]
        if dest is None:
            return
        np.multiply(q.imag, inv, out=u)
        u *= c.t_scale[rows, None]  # (t̂ − τ)/Δt
        u += col_off
        np.maximum(u, 0.0, out=u)
        np.minimum(u, c.T + 1.5, out=u)  # 1.5 + column of t̂ (below 1 or from T + 1: outside)
        u += v
        np.copyto(dest, u, casting="unsafe")  # truncation: the floor of a non-negative number


def st(x: np.ndarray, fs: float, f_min: float, f_max: float, **kw) -> TFR:
    """The Stockwell transform (σ = 1/f); see :func:`transform`."""
    return transform(x, fs, f_min, f_max, "st", **kw)


def mst(x: np.ndarray, fs: float, f_min: float, f_max: float, window: Window, **kw) -> TFR:
    """The modified S-transform with ``window``; see :func:`transform`."""
    return transform(x, fs, f_min, f_max, "mst", window, **kw)


def rmst(x: np.ndarray, fs: float, f_min: float, f_max: float, window: Window, **kw) -> TFR:
    """The reassigned MST: |S|² moved to its reassigned (t̂, f̂), nearest cell; see :func:`transform`."""
    return transform(x, fs, f_min, f_max, "rmst", window, **kw)


def reassignment(
    x: np.ndarray, fs: float, grid: Grid, window: Window, workers: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The reassignment operators on ``grid``: |S|², t̂ (s) and f̂ (Hz), each F×T (NaN where S = 0).

    t̂ = τ + Re(S_T/S), f̂ = f + Im(S_T/S)/(2πσ(f)²), S_T the transform with window t·w (ALGORITHMS §5).
    """
    x = _prepare(x)
    F, T = grid.rows.size, grid.n_cols
    P, th, fh = np.empty((F, T)), np.full((F, T), np.nan), np.full((F, T), np.nan)
    sig = window.sigma_s(grid.f_hz)
    for b in _blocks(x, grid, window, True, workers):
        p = b.SC.real**2 + b.SC.imag**2
        ok = p > 0
        ratio = np.divide(b.SN * b.SC, p, out=np.zeros_like(b.SC), where=ok)  # SN/S = (S_T/S)/(i·2πσ²)
        P[b.rows] = p
        c = (2 * np.pi * sig[b.rows, None] ** 2)
        th[b.rows] = np.where(ok, grid.t_s[None, :] - c * ratio.imag, np.nan)
        fh[b.rows] = np.where(ok, grid.f_hz[b.rows, None] + ratio.real, np.nan)
    return P, th, fh


# ----------------------------------------------------------------------------------------------
# Concentration and the choice of the window


def renyi_entropy(power: np.ndarray, order: float = 3.0) -> float:
    """Rényi entropy of a time–frequency distribution, bits: R_a = log₂ Σ (P/ΣP)^a / (1 − a).

    Lower is more concentrated. ``order=3`` is R₃ = −½·log₂ Σ (P/ΣP)³. Negative cells are taken as 0.
    """
    if order == 1:
        raise InputError("renyi_entropy: order 1 is the Shannon limit; use an order ≠ 1")
    P = np.clip(np.asarray(power, dtype=float), 0.0, None)
    total = P.sum()
    if not total > 0:
        return float("nan")
    p = P / total
    return float(np.log2(np.sum(p**order)) / (1.0 - order))


def concentration(tfr: TFR, order: float = 3.0) -> float:
    """:func:`renyi_entropy` of the TFR's power, bits."""
    return renyi_entropy(tfr.power, order)


def window_for(ratio: float, gamma: float, f_c: float, beta: float = 0.0) -> Window:
    """The window with σ(f_c) = ratio/f_c (``ratio`` periods of f_c per σ) and exponent γ, β fixed."""
    return Window(alpha=(f_c + beta) ** (-gamma) * f_c / ratio, beta=beta, gamma=gamma)


def band_centroid_hz(x: np.ndarray, fs: float, f_min: float, f_max: float) -> float:
    """The power-weighted mean frequency of ``x`` inside [f_min, f_max], Hz (the band centre if empty)."""
    X = np.abs(sfft.rfft(np.asarray(x, dtype=float) if not np.iscomplexobj(x) else np.abs(x))) ** 2
    f = sfft.rfftfreq(len(x), 1.0 / fs)
    band = (f >= f_min) & (f <= f_max)
    w = X[band]
    return float(np.sum(w * f[band]) / np.sum(w)) if band.any() and w.sum() > 0 else 0.5 * (f_min + f_max)


@dataclass(frozen=True)
class AutoChoice:
    """What :func:`choose_window` found: the window, the entropy (bits) of its MST on the search grid,
    the centroid f_c (Hz) and σ(f_c)·f_c (``ratio``, periods per σ)."""

    window: Window
    entropy_bits: float
    f_c_hz: float
    ratio: float
    evaluations: int


def choose_window(
    x: np.ndarray,
    fs: float,
    f_min: float,
    f_max: float,
    *,
    ratio_bounds: tuple[float, float] = (0.25, 4.0),
    gammas: Sequence[float] = (0.0, 0.5, 1.0, 1.5),
    beta: float = 0.0,
    tol_bits: float = 0.02,
    order: float = 3.0,
    max_rows: int = 96,
    max_cols: int = 1024,
    max_sigma_s: float | None = None,
) -> AutoChoice:
    """``params: "auto"``: the MST window of least Rényi entropy within bounds.

    The problem as stated (minimise R over α, β, γ) is ill-posed: over a band that excludes f = −β, β
    only trades off with α and γ, and α and γ themselves trade off wherever the energy sits in a narrow
    band, so many triples give the same σ where the signal is and the same entropy. The answer here:
    β is fixed (default 0); α is replaced by ``ratio`` = σ(f_c)·f_c at the band's power centroid f_c,
    the quantity the entropy actually depends on, searched on a log grid within ``ratio_bounds`` and
    refined (golden section) for each γ in ``gammas``; among the γ whose best entropy is within
    ``tol_bits`` of the lowest, the one nearest 1 (the ST's scaling) wins, so flat directions resolve to
    the ST's shape. σ(f_c) is also capped at 1/8 of the record and at ``max_sigma_s`` (s) when given (say,
    a fraction of the time over which the frequency is expected to move): concentration is not accuracy,
    and a window as long as the record would bias a moving ridge. Entropies are compared on one coarse grid
    (``max_rows`` × ``max_cols``).
    """
    x = _prepare(x)
    _check_band(fs, f_min, f_max)
    f_c = band_centroid_hz(x, fs, f_min, f_max)
    duration = x.size / fs
    lo, hi = ratio_bounds
    sigma_cap = duration / 8.0 if max_sigma_s is None else min(duration / 8.0, float(max_sigma_s))
    hi = max(lo * 1.01, min(hi, sigma_cap * f_c))
    grid = make_grid(
        x.size, fs, f_min, f_max, window_for(hi, max(gammas), f_c, beta), max_rows=max_rows, max_cols=max_cols
    )
    evals = 0

    def entropy(log_r: float, g: float) -> float:
        nonlocal evals
        evals += 1
        w = window_for(math.exp(log_r), g, f_c, beta)
        power = np.concatenate([b.SC.real**2 + b.SC.imag**2 for b in _blocks(spectrum, grid, w, False, None)])
        return renyi_entropy(power, order)

    spectrum = _Spectrum(x, grid.n_fft)  # one FFT for every evaluation
    best: list[tuple[float, float, float]] = []  # (entropy, gamma, log_r)
    log_grid = np.linspace(math.log(lo), math.log(hi), 7)
    for g in gammas:
        vals = [entropy(v, g) for v in log_grid]
        k = int(np.argmin(vals))
        a, b = log_grid[max(k - 1, 0)], log_grid[min(k + 1, len(log_grid) - 1)]
        lr, e = _golden(lambda v, g=g: entropy(v, g), a, b, iters=8)
        if vals[k] < e:
            lr, e = log_grid[k], vals[k]
        best.append((e, g, lr))
    e_min = min(b[0] for b in best)
    near = [b for b in best if b[0] <= e_min + tol_bits]
    e, g, lr = min(near, key=lambda b: (abs(b[1] - 1.0), b[0]))
    return AutoChoice(window_for(math.exp(lr), g, f_c, beta), e, f_c, math.exp(lr), evals)


def _golden(fun, a: float, b: float, iters: int) -> tuple[float, float]:
    """Golden-section minimisation of ``fun`` on [a, b]; returns (argmin, min)."""
    invphi = (math.sqrt(5) - 1) / 2
    c, d = b - invphi * (b - a), a + invphi * (b - a)
    fc, fd = fun(c), fun(d)
    for _ in range(iters):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - invphi * (b - a)
            fc = fun(c)
        else:
            a, c, fc = c, d, fd
            d = a + invphi * (b - a)
            fd = fun(d)
    return (c, fc) if fc < fd else (d, fd)


# ----------------------------------------------------------------------------------------------
# Ridge


@dataclass(frozen=True)
class Ridge:
    """A ridge: the row of each column (T,), the grid frequency there and the refined frequency (Hz;
    the reassigned f̂ read on the path where it is trustworthy, else the grid frequency)."""

    rows: np.ndarray
    f_grid_hz: np.ndarray
    f_hz: np.ndarray


def ridge(
    power: np.ndarray,
    f_hz: np.ndarray,
    *,
    f_hat_hz: np.ndarray | None = None,
    penalty: float = 0.1,
    max_jump: int | None = None,
    eps: float = 1e-8,
    trust_hz: float | np.ndarray | None = None,
) -> Ridge:
    """The penalised path through ``power`` (F×T): Viterbi with a backpointer minimising
    Σ_k −log(P[i_k, k]/max P + ε) + ``penalty``·(i_k − i_{k−1})², jumps ≤ ``max_jump`` rows per column
    (default max(2, F/20)). All-zero columns cost the same everywhere (the ε floor), so the penalty
    carries the path across them.

    With ``f_hat_hz`` (F×T, the reassigned frequency of each cell), the refined frequency is f̂ on the
    path wherever it is finite and within ``trust_hz`` (default 2 rows) of the path's row: sub-bin
    accuracy instead of the grid's Δf/√12.
    """
    P = np.asarray(power, dtype=float)
    F, T = P.shape
    f_hz = np.asarray(f_hz, dtype=float)
    if T == 0:
        empty = np.zeros(0)
        return Ridge(np.zeros(0, np.int64), empty, empty)
    top = P.max()
    cost = -np.log(P / top + eps) if top > 0 else np.zeros_like(P)
    J = max(2, F // 20) if max_jump is None else max(0, int(max_jump))
    J = min(J, F - 1)
    offsets = np.arange(-J, J + 1)
    pen = penalty * offsets.astype(float) ** 2
    cand_idx = np.clip(np.arange(F)[:, None] + offsets[None, :], 0, F - 1)
    pen_full = pen[None, :] + np.where(
        (np.arange(F)[:, None] + offsets[None, :] < 0) | (np.arange(F)[:, None] + offsets[None, :] >= F),
        np.inf,
        0.0,
    )
    back = np.empty((T, F), np.int32)
    acc = cost[:, 0].copy()
    ar = np.arange(F)
    for k in range(1, T):
        cand = acc[cand_idx] + pen_full
        j = np.argmin(cand, axis=1)
        back[k] = cand_idx[ar, j]
        acc = cand[ar, j] + cost[:, k]
    path = np.empty(T, np.int64)
    path[-1] = int(np.argmin(acc))
    for k in range(T - 1, 0, -1):
        path[k - 1] = back[k, path[k]]
    f_grid = f_hz[path]
    f_ref = f_grid.copy()
    if f_hat_hz is not None:
        fh = np.asarray(f_hat_hz)[path, np.arange(T)]
        df = float(np.median(np.diff(f_hz))) if F > 1 else 1.0
        trust = 2.0 * df if trust_hz is None else np.asarray(trust_hz, dtype=float)
        if np.ndim(trust) == 1:
            trust = trust[path]
        good = np.isfinite(fh) & (np.abs(fh - f_grid) <= trust)
        f_ref[good] = fh[good]
    return Ridge(path, f_grid, f_ref)


# ----------------------------------------------------------------------------------------------
# One signal, end to end: quasi-static removal, window, transform, ridge


@dataclass
class SignalTfa:
    """What :func:`analyse_signal` produced: the TFR (times from the signal's first sample, s), its
    ridge, the window used, the auto choice (or None) and a JSON-ready summary of how it was made."""

    tfr: TFR
    ridge: Ridge
    window: Window
    auto: AutoChoice | None
    summary: dict


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def remove_quasi_static(x: np.ndarray, fs: float, cutoff_hz: float) -> tuple[np.ndarray, dict]:
    """Remove the slow (quasi-static) part of a record before the transform.

    A least-squares straight line is subtracted, then a zero-phase 4th-order Butterworth high-pass at
    ``cutoff_hz`` (``sosfiltfilt``, odd extension at the ends) removes what remains below it; the
    high-pass is skipped when the record is shorter than 3 periods of the cutoff (the line alone is
    removed). Returns the dynamic part and a description for the result file (RMS removed, in the
    signal's units).
    """
    from scipy.signal import butter, sosfiltfilt

    t = np.arange(x.size) / fs
    coef = np.polyfit(t, x, 1)
    y = x - np.polyval(coef, t)
    how: dict = {"detrend": "linear", "highpass_hz": None}
    if cutoff_hz > 0 and x.size / fs >= 3.0 / cutoff_hz and cutoff_hz < 0.5 * fs:
        sos = butter(4, cutoff_hz, "highpass", fs=fs, output="sos")
        padlen = min(x.size - 1, 3 * math.ceil(fs / cutoff_hz))
        y = sosfiltfilt(sos, y, padlen=padlen)
        how.update(highpass_hz=float(cutoff_hz), filter="butterworth order 4, zero-phase (sosfiltfilt)")
    how["removed_rms"] = float(np.sqrt(np.mean((x - y) ** 2)))
    return y, how


def analyse_signal(
    x: np.ndarray,
    fs: float,
    f_min: float,
    f_max: float,
    method: Method = "rmst",
    params: Window | Literal["auto"] = "auto",
    *,
    quasi_static_cutoff_hz: float | None = None,
    max_rows: int = MAX_ROWS,
    max_cols: int = MAX_COLS,
    df_hz: float | None = None,
    dt_s: float | None = None,
    max_sigma_s: float | None = None,
) -> SignalTfa:
    """Quasi-static part removed (high-pass at ``quasi_static_cutoff_hz``, default f_min/2), window
    (``"auto"``: :func:`choose_window`, σ capped at ``max_sigma_s`` s when given), transform and ridge
    (f̂ read on the path, trusted within one frequency-σ 1/(2πσ(f)) of the row) of one uniformly sampled
    record (``fs`` Hz)."""
    x = _prepare(np.asarray(x, dtype=float))
    _check_band(fs, f_min, f_max)
    cutoff = 0.5 * f_min if quasi_static_cutoff_hz is None else quasi_static_cutoff_hz
    y, how = remove_quasi_static(x, fs, cutoff)
    auto = None
    if method == "st":
        window = ST_WINDOW
    elif params == "auto":
        auto = choose_window(y, fs, f_min, f_max, max_sigma_s=max_sigma_s)
        window = auto.window
    else:
        window = params
    tfr = transform(
        y, fs, f_min, f_max, method, window, max_rows=max_rows, max_cols=max_cols, df_hz=df_hz, dt_s=dt_s
    )
    trust = 1.0 / (2 * np.pi * window.sigma_s(tfr.f_hz))
    rd = ridge(tfr.power, tfr.f_hz, f_hat_hz=tfr.f_hat_hz, trust_hz=trust)
    g = tfr.grid
    summary = {
        "method": method,
        "params": "auto" if params == "auto" and method != "st" else window.to_dict(),
        "window": window.to_dict(),
        "f_min_hz": float(f_min),
        "f_max_hz": float(f_max),
        "fs_hz": float(fs),
        "quasi_static_removed": how,
        "grid": {
            "rows": int(g.rows.size),
            "cols": int(g.n_cols),
            "df_hz": g.df_hz,
            "dt_s": g.dt_s,
            "decimated_fs_hz": g.fs_hz / g.step,
            "n_fft": int(g.n_fft),
            "pad_s": (g.n_fft - g.n) / g.fs_hz,
        },
        "renyi3_bits": _finite_or_none(renyi_entropy(tfr.power, 3.0)),
        "ridge_median_hz": _finite_or_none(float(np.median(rd.f_hz))) if rd.f_hz.size else None,
    }
    if auto is not None:
        summary["auto"] = {
            "centroid_hz": auto.f_c_hz,
            "periods_per_sigma": auto.ratio,
            "renyi3_bits_search_grid": auto.entropy_bits,
            "evaluations": auto.evaluations,
            "max_sigma_s": None if max_sigma_s is None else float(max_sigma_s),
        }
    return SignalTfa(tfr, rd, window, auto, summary)
