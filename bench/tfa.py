"""Time–frequency analysis: accuracy and speed tables (``python bench/tfa.py [--quick]``).

1. equality with the ``stockwell`` package (analytic signal, its grid) and time / peak memory of ST, MST
   and RMST against ``stockwell.st`` on the same grid (N = 4096, 20000) and on a 10-minute 2 kHz record;
2. exactness of the reassignment (impulse, tone, chirp);
3. the seed's Eq. 21 signal: Rényi R₃ and ridge RMSE beside ALGORITHMS §5's numbers;
4. the closed-form VBI frequencies against ``scipy.linalg.eigh`` (2-DOF, two axles, 5 modes);
5. end to end on synthetic clips (``static``, ``handheld``; 640×360, 30 fps, 6 s, seed 1, as the tests),
   and the same over seeds 1..N (``--seeds N``, default 5; ``--only-seeds`` runs just that).

Peak memory is the peak of Python/numpy allocations (``tracemalloc``) during the call, so the C package's
own FFTW buffers are not in it (its output array is).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
from scipy.signal import hilbert

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline import tfa
from pipeline import vbi_model as vm


def measure(fn, repeat: int = 3) -> tuple[float, float, object]:
    """Best wall time (s) of ``repeat`` calls, peak traced memory (MB) of one, and its result."""
    best = float("inf")
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
        del out
    tracemalloc.start()
    out = fn()
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    return best, peak, out


def peak_mb(fn) -> float:
    """Peak traced memory (MB) of one call of ``fn``."""
    return measure(fn, 0)[1]


def side_by_side(fns: dict[str, object], repeat: int) -> tuple[dict[str, float], dict[str, float]]:
    """Median wall time (s) of each callable over ``repeat`` rounds, each round calling all of them one
    after the other, and the median over rounds of each one's time divided by the first one's: on a
    shared, loaded machine the ratio of calls made side by side is steadier than either time."""
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    first = np.array(next(iter(times.values())))
    med = {k: float(np.median(v)) for k, v in times.items()}
    ratio = {k: float(np.median(np.array(v) / first)) for k, v in times.items()}
    return med, ratio


def table(title: str, header: list[str], rows: list[list]) -> None:
    print(f"\n### {title}\n")
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---" if i == 0 else "---:" for i in range(len(header))) + "|")
    for r in rows:
        print("| " + " | ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in r) + " |")


def bench_package(quick: bool) -> None:
    from stockwell import st as pkg

    rows, eq = [], []
    fs, f_lo, f_hi = 1000.0, 0.5, 30.0
    for n in (4096, 20000):
        x = np.random.default_rng(n).standard_normal(n)
        lo, hi = int(np.ceil(f_lo * n / fs)), int(f_hi * n / fs)
        grid = tfa.stockwell_grid(n, lo, hi, fs)
        for k in (1.0, 2.5):
            ref = pkg.st(x, lo, hi, gamma=k)
            ours = tfa.transform(
                hilbert(x),
                fs,
                f_lo,
                f_hi,
                "mst",
                tfa.Window(1 / k, 0, 1),
                grid=grid,
                keep_coef=True,
                reassign_frequency=False,
            ).coef
            eq.append([n, k, f"{lo}..{hi}", float(np.abs(ours - ref).max() / np.abs(ref).max())])
            del ref, ours
        w = tfa.Window(0.5, 0.0, 1.0)
        fns = {
            "pkg": lambda x=x, lo=lo, hi=hi: pkg.st(x, lo, hi),
            "st": lambda x=x, g=grid: tfa.transform(
                x, fs, f_lo, f_hi, "st", grid=g, reassign_frequency=False
            ),
            "mst": lambda x=x, g=grid, w=w: tfa.transform(
                x, fs, f_lo, f_hi, "mst", w, grid=g, reassign_frequency=False
            ),
            "rmst": lambda x=x, g=grid, w=w: tfa.transform(x, fs, f_lo, f_hi, "rmst", w, grid=g),
        }
        rep = 1 if quick else (9 if n < 10000 else 5)
        med, ratio = side_by_side(fns, rep)
        mem = {k: peak_mb(fn) for k, fn in fns.items()}
        rows.append(
            [
                n,
                f"{hi - lo + 1}×{n}",
                rep,
                med["pkg"],
                med["st"],
                med["mst"],
                med["rmst"],
                ratio["mst"],
                ratio["rmst"],
                mem["pkg"],
                mem["st"],
                mem["mst"],
                mem["rmst"],
            ]
        )
    table(
        "Equality with `stockwell.st` (analytic signal, its grid; max |ours − pkg| / max |pkg|)",
        ["N", "package gamma", "bins", "max rel diff"],
        eq,
    )
    # 10 minutes at 2 kHz, 0.5–30 Hz: the default grid; the package cannot hold its grid
    fs2, n2 = 2000.0, 1_200_000
    t = np.arange(n2) / fs2
    x2 = (
        np.sin(2 * np.pi * np.cumsum(5 + 0.5 * np.sin(2 * np.pi * t / 120)) / fs2)
        + 0.3 * np.sin(2 * np.pi * 17 * t)
        + 0.2 * np.random.default_rng(2).standard_normal(n2)
    )
    g2 = tfa.make_grid(n2, fs2, f_lo, f_hi, tfa.ST_WINDOW)
    few = 8
    lo2 = int(np.ceil(f_lo * n2 / fs2))
    tp8, _mp8, _ = measure(lambda: pkg.st(x2, lo2, lo2 + few - 1), 1)
    full_rows = int(f_hi * n2 / fs2) - lo2 + 1
    w = tfa.Window(0.5, 0.0, 1.0)
    ts, ms, _ = measure(
        lambda: tfa.transform(x2, fs2, f_lo, f_hi, "st", grid=g2, reassign_frequency=False), 1
    )
    tm, mm, _ = measure(
        lambda: tfa.transform(x2, fs2, f_lo, f_hi, "mst", w, grid=g2, reassign_frequency=False), 1
    )
    tr, mr, _ = measure(lambda: tfa.transform(x2, fs2, f_lo, f_hi, "rmst", w, grid=g2), 1)
    ta, ma, a = measure(lambda: tfa.analyse_signal(x2, fs2, f_lo, f_hi, "rmst", "auto"), 1)
    rows.append(
        [
            n2,
            f"{g2.rows.size}×{g2.n_cols} (pkg: {full_rows}×{n2})",
            1,
            tp8 * full_rows / few,
            ts,
            tm,
            tr,
            float("nan"),
            float("nan"),
            full_rows * n2 * 16 / 2**20,
            ms,
            mm,
            mr,
        ]
    )
    table(
        "Time (s, median of the rounds) and peak memory (MB) against `stockwell.st` on the same grid "
        "(fs 1 kHz, 0.5–30 Hz; each round runs the four side by side, the ratios are medians over the rounds "
        "of the per-round ratios; last row 10 min at 2 kHz, one call each: the package's time is "
        "extrapolated from 8 rows and its memory is its output's size — it cannot run that grid)",
        [
            "N",
            "grid",
            "rounds",
            "pkg s",
            "ST s",
            "MST s",
            "RMST s",
            "MST/pkg",
            "RMST/pkg",
            "pkg MB",
            "ST MB",
            "MST MB",
            "RMST MB",
        ],
        rows,
    )
    table(
        "10 min at 2 kHz, 0.5–30 Hz, whole `analyse_signal` (quasi-static removal, auto window, RMST, ridge)",
        ["samples", "grid", "time s", "peak MB", "auto evaluations", "window"],
        [
            [
                n2,
                f"{a.tfr.grid.rows.size}×{a.tfr.grid.n_cols}",
                ta,
                ma,
                a.auto.evaluations,
                json.dumps({k: round(v, 4) for k, v in a.window.to_dict().items()}),
            ]
        ],
    )


def bench_exactness() -> None:
    fs, n = 1000.0, 2000
    t = np.arange(n) / fs
    x = np.zeros(n)
    x[700] = 1.0
    g = tfa.make_grid(n, fs, 50, 300)
    P, th, _ = tfa.reassignment(x, fs, g, tfa.ST_WINDOW)
    e_imp = float(np.abs(th[P > 1e-6 * P.max()] - 0.7).max())
    f0 = 123.4
    g = tfa.make_grid(n, fs, 100, 150)
    P, _, fh = tfa.reassignment(np.cos(2 * np.pi * f0 * t), fs, g, tfa.ST_WINDOW)
    inner = (g.t_s > 0.3) & (g.t_s < 1.7)
    e_tone = float(np.abs(fh[(P > 1e-3 * P.max()) & inner[None, :]] - f0).max())
    g = tfa.make_grid(n, fs, 80, 220)
    P, th, fh = tfa.reassignment(np.cos(2 * np.pi * (100 * t + 25 * t**2)), fs, g, tfa.ST_WINDOW)
    m = (P > 1e-3 * P.max()) & inner[None, :]
    e_chirp = float(np.abs(fh[m] - (100 + 50 * th[m])).max())
    table(
        "Exactness of the reassignment (ST window)",
        ["signal", "quantity", "max error"],
        [
            ["impulse at 0.7 s", "t̂ − t₀ (s)", e_imp],
            ["tone 123.4 Hz", "f̂ − f₀ (Hz)", e_tone],
            ["chirp 100 + 50t Hz", "f̂ − IF(t̂) (Hz)", e_chirp],
        ],
    )


def bench_eq21() -> None:
    fs = 1000.0
    t = np.arange(1000) / fs
    u = np.exp(-t) * np.sin(5 * np.pi * (100 * t + np.sin(2 * np.pi * t)))
    f_true = 250 + 5 * np.pi * np.cos(2 * np.pi * t)
    inner = (t >= 0.1) & (t <= 0.9)
    auto = tfa.choose_window(u, fs, 200, 300)
    rows = []
    for name, method, w, doc in (
        ("ST", "st", tfa.ST_WINDOW, "≈ 15.8 bits; f̂ on ridge ≈ 0.004 Hz"),
        ("MST (auto)", "mst", auto.window, ""),
        ("RMST (auto)", "rmst", auto.window, "≈ 9.5–9.8 bits"),
    ):
        r = tfa.transform(u, fs, 200, 300, method, w, df_hz=1.0)
        trust = 1 / (2 * np.pi * r.window.sigma_s(r.f_hz))
        rd = tfa.ridge(r.power, r.f_hz, f_hat_hz=r.f_hat_hz, trust_hz=trust)
        e_grid = float(np.sqrt(np.mean((rd.f_grid_hz - f_true)[inner] ** 2)))
        e_hat = float(np.sqrt(np.mean((rd.f_hz - f_true)[inner] ** 2)))
        rows.append([name, tfa.concentration(r), e_grid, e_hat, doc])
    table(
        f"Seed Eq. 21 (fs 1 kHz, 1 s, rows 200–300 Hz every 1 Hz, 10–90 % interior; auto window "
        f"α={auto.window.alpha:.4g}, β={auto.window.beta:g}, γ={auto.window.gamma:g}, "
        f"σ(f_c)·f_c={auto.ratio:.3g})",
        ["transform", "R₃ bits", "ridge RMSE Hz (grid)", "ridge RMSE Hz (f̂ on ridge)", "ALGORITHMS §5"],
        rows,
    )


def bench_closed_form() -> None:
    fb = [4.7, 19.1, 42.3, 75.2, 117.5]
    e2 = 0.0
    for p in np.linspace(0, 1, 51):
        for fv in (3.0, 7.5):
            b, v = vm.coupled_frequencies_hz(4.7, fv, 0.27, p**2)
            ev = vm.frozen_eigenfrequencies_hz([4.7], fv, 0.27, np.array([[p]]))
            e2 = max(e2, float(np.abs(np.sort([b, v]) - ev).max() / ev.max()))
    e_ax = 0.0
    e5 = {1: 0.0, 2: 0.0}
    for xm in np.linspace(0, 3000, 61):
        x = np.array([xm - 200, xm + 200])
        b, v = vm.expected_frequencies_hz(x[None, :], 3000.0, [4.7], 3.0, 0.27)
        ev = vm.frozen_eigenfrequencies_hz([4.7], 3.0, 0.27, vm.mode_shapes_at(x, 3000.0, 1))
        e_ax = max(e_ax, float(np.abs(np.sort([v[0, 0], 3.0, b[0, 0]]) - ev).max() / ev.max()))
        b5, _ = vm.expected_frequencies_hz(x[None, :], 3000.0, fb, 3.0, 0.27)
        ev5 = vm.frozen_eigenfrequencies_hz(fb, 3.0, 0.27, vm.mode_shapes_at(x, 3000.0, 5))
        for n in (1, 2):
            near = ev5[np.argmin(np.abs(ev5 - b5[n - 1, 0]))]
            e5[n] = max(e5[n], abs(near - b5[n - 1, 0]) / near)
    table(
        "Closed form (ALGORITHMS §6) against `scipy.linalg.eigh` (max relative difference)",
        ["model", "max rel diff"],
        [
            ["2-DOF, 1 mode, φ ∈ [0, 1], f_v 3 and 7.5 Hz, μ 0.27", e2],
            ["two axles 400 mm apart (μ/2 each), 1 mode", e_ax],
            ["5 modes, two axles: mode 1 bridge branch", e5[1]],
            ["5 modes, two axles: mode 2", e5[2]],
        ],
    )


def e2e_errors(scenario: str, seed: int) -> tuple[float, float, float, float]:
    """One synthetic clip (640×360, 30 fps, 6 s) through ``analyze`` with ``tfa`` on p4 (RMST, auto,
    3–7 Hz): the median and 90th percentile of |ridge − model_hz| / model_hz while the vehicle's midpoint is
    on the span, the median of the same on the exact truth (no video), and the tfa time (s)."""
    from pipeline import synth
    from pipeline.analysis import analyze

    with tempfile.TemporaryDirectory(prefix=f"tfa-{scenario}-{seed}-") as tmp:
        d = Path(tmp)
        synth.render(
            synth.scenario_config(scenario, width=640, height=360, fps=30.0, duration_s=6.0, seed=seed), d
        )
        spec = json.loads((d / "spec.json").read_text())
        spec["tfa"] = {"signal": "p4", "method": "rmst", "f_min_hz": 3.0, "f_max_hz": 7.0}
        res = analyze(d / "clip.mp4", spec)
        truth = synth.load_truth(d / "truth.csv")
    sp = res.spectrogram
    x = spec["vbi_model"]["speed_mm_s"] * (sp.t_s - spec["vbi_model"]["entry_s"])
    on = (x >= 0) & (x <= spec["vbi_model"]["span_mm"])
    rel = np.abs(sp.ridge_hz - sp.model_hz[0])[on] / sp.model_hz[0][on]
    out = tfa.analyse_signal(np.interp(sp.t_s, truth["t_s"], truth["p4_dy_mm"]), res.tfa["fs_hz"], 3.0, 7.0)
    rel_truth = np.abs(out.ridge.f_hz - sp.model_hz[0])[on] / sp.model_hz[0][on]
    return (
        float(np.median(rel)),
        float(np.percentile(rel, 90)),
        float(np.median(rel_truth)),
        float(res.timings_s["tfa"]),
    )


TARGETS = {"static": 0.03, "handheld": 0.05}
"""Median relative error of the mode-1 ridge during the crossing (issue 4)."""


def bench_e2e() -> None:
    rows = []
    for scenario, bound in TARGETS.items():
        med, p90, med_truth, t_tfa = e2e_errors(scenario, 1)
        rows.append([scenario, med, p90, med_truth, bound, t_tfa])
    table(
        "End to end: ridge of mode 1 (RMST, auto, 3–7 Hz, p4 at midspan) against the closed form during the "
        "crossing (640×360, 30 fps, 6 s, seed 1)",
        ["scenario", "median rel err", "90th pct", "median on the exact truth", "target", "tfa s"],
        rows,
    )


def bench_seed_sweep(seeds: int) -> None:
    """The end-to-end error of :func:`bench_e2e` for seeds 1..``seeds`` of both scenarios."""
    rows = []
    for scenario, bound in TARGETS.items():
        errs = [e2e_errors(scenario, seed) for seed in range(1, seeds + 1)]
        med = [e[0] for e in errs]
        truth = [e[2] for e in errs]
        rows.append(
            [
                scenario,
                " ".join(f"{v:.3f}" for v in med),
                float(np.median(med)),
                float(max(med)),
                " ".join(f"{v:.3f}" for v in truth),
                float(np.median(truth)),
                bound,
            ]
        )
    table(
        f"Seed sweep: median rel err of the mode-1 ridge during the crossing, seeds 1–{seeds} (as the end to "
        "end table; 'exact truth': the same analysis of the simulated p4 displacement, no video)",
        [
            "scenario",
            "clip, per seed",
            "median over seeds",
            "worst seed",
            "exact truth, per seed",
            "median over seeds",
            "target",
        ],
        rows,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one repetition of each timing")
    ap.add_argument(
        "--skip-e2e", action="store_true", help="skip the synthetic clips (rendering takes a while)"
    )
    ap.add_argument(
        "--seeds", type=int, default=5, help="seed sweep of the clips over seeds 1..N (0: skip; default 5)"
    )
    ap.add_argument("--only-seeds", action="store_true", help="run only the seed sweep")
    args = ap.parse_args()
    if args.only_seeds:
        bench_seed_sweep(args.seeds)
        return
    bench_exactness()
    bench_eq21()
    bench_closed_form()
    if not args.skip_e2e:
        bench_e2e()
        if args.seeds > 0:
            bench_seed_sweep(args.seeds)
    bench_package(args.quick)


if __name__ == "__main__":
    main()
