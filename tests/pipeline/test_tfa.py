"""``pipeline.tfa``: ST/MST/RMST against the ``stockwell`` package, exactness of the reassignment, the seed's
test signal (Eq. 21), grids, padding, decimation, window choice, Rényi entropy, ridge."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import hilbert

from pipeline import tfa
from pipeline.errors import InputError
from pipeline.results import Spectrogram, write_spectrogram_npz


def eq21(fs: float = 1000.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seed 000 Eq. 21: u(t) = e^(−t)·sin(5π(100t + sin 2πt)), 1 s, and its instantaneous frequency (Hz)."""
    t = np.arange(int(fs)) / fs
    u = np.exp(-t) * np.sin(5 * np.pi * (100 * t + np.sin(2 * np.pi * t)))
    return t, u, 250 + 5 * np.pi * np.cos(2 * np.pi * t)


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


# --- the reference implementation ------------------------------------------------------------------


@pytest.mark.parametrize("n, lo, hi", [(4096, 21, 400), (20000, 40, 240)])
@pytest.mark.parametrize("k", [1.0, 2.5])
def test_equals_the_stockwell_package(n, lo, hi, k):
    """The package transforms the analytic signal (amplitude A, not A/2) on bins lo..hi, circularly, with
    σ = k/f: our MST with α = 1/k, β = 0, γ = 1 on its grid, fed the analytic signal, is the same."""
    st_pkg = pytest.importorskip("stockwell.st")
    x = np.random.default_rng(n).standard_normal(n)
    ref = st_pkg.st(x, lo, hi, gamma=k)
    grid = tfa.stockwell_grid(n, lo, hi, fs=100.0)
    ours = tfa.transform(
        hilbert(x),
        100.0,
        0.1,
        49.0,
        "mst",
        tfa.Window(1 / k, 0, 1),
        grid=grid,
        keep_coef=True,
        reassign_frequency=False,
    )
    assert ours.coef.shape == ref.shape
    assert np.abs(ours.coef - ref).max() <= 1e-9 * np.abs(ref).max()


def test_real_signal_amplitude_is_half_of_the_analytic():
    fs, n = 100.0, 2000
    t = np.arange(n) / fs
    x = 3.0 * np.cos(2 * np.pi * 10.0 * t)  # on a bin, periodic: no padding needed
    g = tfa.make_grid(n, fs, 8.0, 12.0, pad_sigmas=0)
    real = tfa.transform(x, fs, 8, 12, "st", grid=g, keep_coef=True)
    analytic = tfa.transform(hilbert(x), fs, 8, 12, "st", grid=g, keep_coef=True)
    row = int(np.argmin(np.abs(g.f_hz - 10.0)))
    np.testing.assert_allclose(np.abs(real.coef[row]), 1.5, rtol=1e-9)
    np.testing.assert_allclose(np.abs(analytic.coef[row]), 3.0, rtol=1e-9)


# --- exactness of the reassignment ----------------------------------------------------------------


def test_reassigned_time_of_an_impulse():
    fs, n, t0 = 1000.0, 2000, 0.7
    x = np.zeros(n)
    x[int(t0 * fs)] = 1.0
    w = tfa.Window(0.5, 2.0, 0.8)
    for window in (tfa.ST_WINDOW, w):
        g = tfa.make_grid(n, fs, 50, 300, window)
        P, th, _ = tfa.reassignment(x, fs, g, window)
        m = P > 1e-6 * P.max()
        assert m.sum() > 1000
        assert np.abs(th[m] - t0).max() < 1e-6


def test_reassigned_frequency_of_a_tone():
    fs, n, f0 = 1000.0, 2000, 123.4  # not on a bin, nor on a row
    t = np.arange(n) / fs
    x = np.cos(2 * np.pi * f0 * t + 0.3)
    for window in (tfa.ST_WINDOW, tfa.Window(0.2, 0.0, 1.0), tfa.Window(20.0, 0.0, 0.0)):
        g = tfa.make_grid(n, fs, 100, 150, window)
        P, _, fh = tfa.reassignment(x, fs, g, window)
        sig = window.sigma_s(f0)
        inner = (g.t_s > 8 * sig) & (g.t_s < n / fs - 8 * sig)  # away from the record's ends
        m = (P > 1e-3 * P.max()) & inner[None, :]
        assert m.sum() > 500
        assert np.abs(fh[m] - f0).max() < 1e-6


def test_linear_chirp_reassigns_onto_its_instantaneous_frequency():
    fs, n, c = 1000.0, 2000, 50.0
    t = np.arange(n) / fs
    x = np.cos(2 * np.pi * (100 * t + 0.5 * c * t**2))
    g = tfa.make_grid(n, fs, 80, 220)
    P, th, fh = tfa.reassignment(x, fs, g, tfa.ST_WINDOW)
    inner = (g.t_s > 0.2) & (g.t_s < 1.8)
    m = (P > 1e-3 * P.max()) & inner[None, :]
    assert np.abs(fh[m] - (100 + c * th[m])).max() < 1e-6
    # and the RMST puts its energy on that line
    r = tfa.rmst(x, fs, 80, 220, tfa.ST_WINDOW)
    k = np.flatnonzero(inner)
    peak_f = r.f_hz[np.argmax(r.power[:, k], axis=0)]
    assert np.abs(peak_f - (100 + c * r.t_s[k])).max() <= r.grid.df_hz


@pytest.mark.parametrize("n, fs, f_max", [(3000, 1000.0, 100.0), (40000, 100.0, 6.0)])  # bincount; add.at
def test_rmst_moves_each_cell_to_its_nearest_reassigned_cell(n, fs, f_max):
    """The RMST (tiled, clamped onto a border) against the definition: |S|² of each cell added at the cell
    nearest (t̂, f̂) of :func:`tfa.reassignment`, dropped outside the grid or below the 1e-6 floor."""
    x = np.random.default_rng(n).standard_normal(n)
    w = tfa.Window(0.5, 0.0, 1.0)
    r = tfa.rmst(x, fs, 1.0, f_max, w, max_cols=n, max_rows=120)
    g = r.grid
    assert (n > 10000) == (g.rows.size * g.n_cols > tfa.BINCOUNT_CELLS)
    P, th, fh = tfa.reassignment(x, fs, g, w)
    np.testing.assert_allclose(r.extra["mst_power"], P, rtol=1e-12)
    ci = np.rint(th / g.dt_s)
    ri = np.rint((fh - g.f_hz[0]) / g.df_hz)
    F, T = P.shape
    keep = (P > 1e-6 * P.max()) & (ci >= 0) & (ci < T) & (ri >= 0) & (ri < F)
    ref = np.bincount((ri[keep] * T + ci[keep]).astype(np.int64), P[keep], F * T).reshape(F, T)
    # the floor is taken against the largest |S|² of the blocks so far: cells below 1e-6 of the peak differ
    assert np.abs(r.power - ref).max() <= 1e-5 * P.max()
    assert r.power.sum() == pytest.approx(ref.sum(), rel=1e-6)


# --- the seed's test signal ------------------------------------------------------------------------


def test_seed_signal_concentration_and_ridges():
    """R₃(ST) > R₃(MST) > R₃(RMST); ridge RMSE on the 10–90 % interior: RMST on 1 Hz rows ≤ 0.5 Hz, ST with
    the reassigned frequency read on its ridge ≤ 0.05 Hz (ALGORITHMS §5: ≈ 15.8 and 9.5–9.8 bits,
    0.004 Hz)."""
    t, u, f_true = eq21()
    fs = 1000.0
    inner = (t >= 0.1) & (t <= 0.9)
    st = tfa.st(u, fs, 200, 300, df_hz=1.0)
    assert st.grid.df_hz == pytest.approx(1.0) and st.f_hz[0] == 200 and st.f_hz[-1] == 300
    auto = tfa.choose_window(u, fs, 200, 300)
    mst = tfa.mst(u, fs, 200, 300, auto.window, df_hz=1.0)
    rm = tfa.rmst(u, fs, 200, 300, auto.window, df_hz=1.0)
    r_st, r_mst, r_rmst = (tfa.concentration(x) for x in (st, mst, rm))
    assert r_st == pytest.approx(15.8, abs=0.2)
    assert r_st > r_mst > r_rmst
    assert 9.0 < r_rmst < 10.0
    ridge_rmst = tfa.ridge(rm.power, rm.f_hz)
    assert rmse(ridge_rmst.f_grid_hz[inner], f_true[inner]) <= 0.5
    trust = 1 / (2 * np.pi * st.window.sigma_s(st.f_hz))
    ridge_st = tfa.ridge(st.power, st.f_hz, f_hat_hz=st.f_hat_hz, trust_hz=trust)
    assert rmse(ridge_st.f_hz[inner], f_true[inner]) <= 0.05


# --- grids, padding, decimation ---------------------------------------------------------------------


def test_grid_rows_inside_the_band_and_bounded():
    g = tfa.make_grid(1_200_000, 2000.0, 0.5, 30.0)
    assert g.f_hz.min() >= 0.5 and g.f_hz.max() <= 30.0
    assert g.rows.size <= tfa.MAX_ROWS and g.n_cols <= tfa.MAX_COLS
    assert g.n_fft % g.step == 0 and g.n_fft >= g.n
    assert g.t_s[-1] < 600.0 and g.dt_s == pytest.approx(g.step / 2000.0)
    with pytest.raises(InputError, match="Nyquist"):
        tfa.make_grid(1000, 100.0, 1.0, 50.0)
    with pytest.raises(InputError, match="band"):
        tfa.make_grid(1000, 100.0, 5.0, 2.0)


def test_padding_stops_the_wrap_around():
    fs, n = 200.0, 1000
    x = np.zeros(n)
    x[n - 3] = 1.0  # an impulse at the very end
    circ = tfa.st(x, fs, 2.0, 20.0, pad_sigmas=0, reassign_frequency=False)
    padded = tfa.st(x, fs, 2.0, 20.0, reassign_frequency=False)
    assert circ.power[:, 0].max() > 0.1 * circ.power.max()  # wrapped onto the start
    assert padded.power[:, 0].max() < 1e-3 * padded.power.max()


def test_long_record_is_decimated_and_still_exact():
    """10 minutes at 2 kHz: a coarse grid, and its columns are exact samples of the full-rate transform."""
    fs = 2000.0
    n = int(600 * fs)
    t = np.arange(n) / fs
    x = np.sin(2 * np.pi * 5.0 * t) + 0.5 * np.sin(2 * np.pi * 17.0 * t)
    r = tfa.mst(x, fs, 0.5, 30.0, tfa.Window(0.5, 0.0, 1.0))
    assert r.power.shape == (r.grid.rows.size, r.grid.n_cols) and r.grid.step > 100
    rd = tfa.ridge(r.power, r.f_hz, f_hat_hz=r.f_hat_hz, trust_hz=1.0)
    inner = (r.t_s > 10) & (r.t_s < 590)
    assert np.abs(rd.f_hz[inner] - 5.0).max() < 1e-6
    # the decimated columns equal the full-rate transform (every sample) on a short piece
    m = 40000
    short = tfa.make_grid(m, fs, 4.0, 6.0, tfa.ST_WINDOW, max_cols=m)
    coarse = tfa.Grid(fs, m, short.n_fft, 8, short.rows)  # every 8th sample of the same padded record
    a = tfa.st(x[:m], fs, 4, 6, grid=short, keep_coef=True).coef
    b = tfa.st(x[:m], fs, 4, 6, grid=coarse, keep_coef=True).coef
    np.testing.assert_allclose(b, a[:, ::8], rtol=0, atol=1e-12 * np.abs(a).max())


def test_requested_row_spacing_is_exact_when_possible():
    g = tfa.make_grid(1000, 1000.0, 200.0, 300.0, df_hz=1.0)
    np.testing.assert_allclose(g.f_hz, np.arange(200.0, 301.0), atol=1e-9)


# --- window choice, entropy, ridge -----------------------------------------------------------------


def test_renyi_entropy_of_simple_distributions():
    assert tfa.renyi_entropy(np.ones((8, 16))) == pytest.approx(7.0)
    one = np.zeros((8, 16))
    one[3, 4] = 5.0
    assert tfa.renyi_entropy(one) == pytest.approx(0.0)
    assert tfa.renyi_entropy(np.ones(32), order=2) == pytest.approx(5.0)


def test_auto_window_is_within_bounds_and_prefers_the_st_shape():
    _t, u, _ = eq21()
    c = tfa.choose_window(u, 1000.0, 200, 300, ratio_bounds=(0.5, 3.0))
    assert 0.5 <= c.ratio <= 3.0 + 1e-9 and c.window.beta == 0.0
    assert c.window.sigma_s(c.f_c_hz) * c.f_c_hz == pytest.approx(c.ratio)
    assert c.window.gamma == 1.0  # flat directions resolve to the ST's scaling
    assert tfa.choose_window(u, 1000.0, 200, 300, ratio_bounds=(0.5, 3.0)) == c  # deterministic
    capped = tfa.choose_window(u, 1000.0, 200, 300, max_sigma_s=0.004)  # σ(f_c) ≤ 4 ms: ≈ 1 period
    assert capped.window.sigma_s(capped.f_c_hz) <= 0.004 * (1 + 1e-9)
    # for a stationary tone the entropy falls with the window's length: the upper bound wins
    x = np.cos(2 * np.pi * 40.0 * np.arange(4000) / 1000.0)
    assert tfa.choose_window(x, 1000.0, 20, 60, ratio_bounds=(0.5, 3.0)).ratio == pytest.approx(3.0, rel=0.05)


def test_ridge_is_not_quantised_to_the_grid_and_crosses_gaps():
    fs, n, f0 = 100.0, 3000, 7.37
    t = np.arange(n) / fs
    x = np.cos(2 * np.pi * f0 * t)
    x[1200:1500] = 0.0  # a silent stretch: zero columns in the RMST
    r = tfa.rmst(x, fs, 5.0, 10.0, tfa.Window(0.5, 0.0, 1.0), df_hz=0.25)
    rd = tfa.ridge(r.power, r.f_hz, f_hat_hz=r.f_hat_hz)
    ok = (r.t_s > 3) & (r.t_s < 10) | (r.t_s > 17) & (r.t_s < 27)
    assert np.all(np.abs(rd.f_grid_hz[ok] - f0) <= 0.25)  # the path is on the tone, and back after the gap
    assert np.abs(rd.f_hz[ok] - f0).max() < 1e-6  # and f̂ on it is exact, off the 0.25 Hz grid


def test_quasi_static_part_is_removed():
    fs, n = 30.0, 300
    t = np.arange(n) / fs
    slow = 6.0 * np.sin(np.pi * t / 10.0) + 0.3 * t  # a crossing's quasi-static hump and a drift
    fast = 0.2 * np.sin(2 * np.pi * 4.7 * t)
    y, how = tfa.remove_quasi_static(slow + fast, fs, 1.5)
    assert how["highpass_hz"] == 1.5 and how["detrend"] == "linear"
    inner = slice(30, -30)
    assert np.abs(y - fast)[inner].max() < 0.02


def test_bad_inputs():
    with pytest.raises(InputError, match="non-finite"):
        tfa.st(np.array([0.0, np.nan, 1.0, 2.0]), 10.0, 1.0, 4.0)
    with pytest.raises(InputError, match="method"):
        tfa.transform(np.zeros(100), 10.0, 1.0, 4.0, "wavelet")
    with pytest.raises(InputError, match="alpha"):
        tfa.Window(0.0, 0.0, 1.0)


def test_spectrogram_file_loads_without_pickle(tmp_path):
    t, u, _ = eq21()
    out = tfa.analyse_signal(u, 1000.0, 200, 300, "rmst", tfa.Window(0.5, 0.0, 1.0))
    sp = Spectrogram(out.tfr.t_s, out.tfr.f_hz, out.tfr.power, out.ridge.f_hz, np.full((2, t.size), np.nan))
    p = tmp_path / "spectrogram.npz"
    write_spectrogram_npz(sp, p)
    with np.load(p, allow_pickle=False) as z:
        assert set(z.files) == {"t_s", "f_hz", "power", "ridge_hz", "model_hz"}
        assert z["power"].shape == (z["f_hz"].size, z["t_s"].size) == (out.tfr.f_hz.size, t.size)
        assert z["model_hz"].shape == (2, t.size)
    assert out.summary["quasi_static_removed"]["detrend"] == "linear"
