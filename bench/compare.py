"""Accelerometer ridges against the vision's (issue 7, seed 000 Fig. 17) on synthetic truth.

Two clips (640×360, 30 fps, 5 s, seed 1), each analysed by ``pipeline.analysis.analyze``: ``static`` (a
tripod) with the bridge's ambient vibration on, and ``handheld`` with the ambient vibration off (the
bridge at rest until the vehicle enters). For each, an accelerometer at p4 made from the same simulation
(the derivative of the simulated modal velocities: what the clip shows), at 256 Hz, 0.2471 s behind the
clip, with 2 mg of noise, is compared by ``pipeline.compare.compare`` in the 2–8 Hz band, and the ridge
statistics printed over the compared columns (the default rule: the sensor's band power within 20 dB of
its strongest column), over all columns, within 6 dB, and with the true lag given (as with synchronised
clocks): the lag found from the accelerations alone, and its correlation peak, are printed too.

    python bench/compare.py [--out bench/out/compare]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from pipeline import synth
from pipeline.analysis import analyze
from pipeline.compare import Pairing, compare
from pipeline.results import write_result

FS_HZ = 256.0
LAG_S = -0.2471
NOISE_G = 2e-3
POINT = 3  # p4


def accelerometer_csv(cfg: synth.SynthConfig, path: Path) -> Path:
    """The accelerometer at p4 on its own clock (sensor time = vision time + LAG_S), m/s²."""
    scene = synth.Scene(cfg, textures=False)
    cr = scene.crossing
    fine = np.arange(0.0, cr.t_end_s, 1e-3)
    v = cr.modal_velocity_mm_s(fine) @ cr.bridge.mode_shapes(np.array([scene.marker_x[POINT]]))[0]
    ts = np.arange(LAG_S + 0.02, LAG_S + cr.t_end_s - 0.02, 1.0 / FS_HZ)
    acc = np.interp(ts - LAG_S, fine, np.gradient(v, 1e-3)) * 1e-3
    acc += np.random.default_rng(7).normal(0.0, NOISE_G * 9.80665, ts.size)
    with path.open("w") as fh:
        fh.write("time[s],ACC[m/s^2]\n")
        fh.writelines(f"{t:.6f},{a:.6f}\n" for t, a in zip(ts, acc, strict=True))
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="bench/out/compare")
    a = ap.parse_args()
    out = Path(a.out)
    clips = {
        "static, ambient on": synth.scenario_config("static", width=640, height=360, fps=30.0, duration_s=5.0,
                                                    seed=1),
        "handheld, ambient off": synth.scenario_config(
            "handheld", width=640, height=360, fps=30.0, duration_s=5.0, seed=1,
            bridge={"ambient_rms_mm": 0.0},
        ),
    }
    print(f"# bench/compare.py — accelerometer at p4 ({FS_HZ:g} Hz, lag {LAG_S} s, {NOISE_G * 1e3:g} mg), "
          f"band 2–8 Hz, {time.strftime('%Y-%m-%d')}\n")
    print("| clip | columns compared | compared s | span s | sensor median Hz | vision median Hz "
          "| median abs Δ Hz | RMS Δ Hz | max abs Δ Hz | lag error ms | lag peak r |")
    print("|---|---|---:|---|---:|---:|---:|---:|---:|---:|---:|")
    warnings: list[str] = []
    for name, cfg in clips.items():
        d = out / cfg.scenario
        synth.render(cfg, d / "clip")
        result = analyze(d / "clip" / "clip.mp4", json.loads((d / "clip" / "spec.json").read_text()))
        write_result(result, d / "result")
        csv = accelerometer_csv(cfg, d / "accelerometer.csv")
        runs = (("20 dB (default)", 20.0, None), ("6 dB", 6.0, None), ("20 dB, lag given", 20.0, LAG_S))
        for label, db, lag_given in runs:
            cmp = compare(d / "result", csv, [Pairing("p4", "ACC")], f_min_hz=2.0, f_max_hz=8.0,
                          ridge_range_db=db, lag_s=lag_given)
            s = cmp.summary()["pairs"][0]
            span = s["ridge_compared_span_s"]
            lag = "given" if lag_given is not None else f"{1e3 * (cmp.lag.lag_s - LAG_S):+.1f}"
            r = "" if cmp.lag.peak_r is None else f"{cmp.lag.peak_r:.2f}"
            row(f"{name}, {label}", f"{s['ridge_compared_columns']}/{s['columns']}",
                f"{s['ridge_compared_s']:.2f}", f"{span[0]:.2f}–{span[1]:.2f}",
                *(f"{s['ridge_' + k]:.3f}" for k in STATS), lag, r)
            if db == 20.0 and lag_given is None:
                al = s["ridge_all_columns"]
                row(f"{name}, all columns", f"{s['columns']}/{s['columns']}", "", "",
                    *(f"{al[k]:.3f}" for k in STATS), "", "")
            for w in cmp.summary()["warnings"]:
                warnings.append(f"{name}, {label}: {w}")
    for w in warnings:
        print(f"\nwarning: {w}")


STATS = ("sensor_median_hz", "vision_median_hz", "median_abs_diff_hz", "rms_diff_hz", "max_abs_diff_hz")


def row(*cells: str) -> None:
    print("| " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
