"""Displacement accuracy of the trackers on every synthetic scenario (issue 2).

For each scenario: render a clip (default 1920×1080, 60 fps, 6 s), analyse it with ``pfp`` (the
product's tracker), the seed's own variant (constant-velocity prediction, no anchored refinement) and
the ``klt`` baseline (conventional: OpenCV's 21×21 window, 3 levels) and the same KLT with the PFP's
5×5 window, all in this one run, and print displacement RMSE (mm and px), the worst point's
max error, the valid fraction and resets against the synthetic truth.

    python bench/accuracy.py [--width 1920 --height 1080 --fps 60 --duration 6] [--scenarios ...]
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path

from pipeline import synth
from pipeline.accuracy import displacement_accuracy, overall
from pipeline.analysis import analyze

VARIANTS = {
    "pfp": {"method": "pfp"},
    "pfp-seed": {"method": "pfp", "predict": "velocity", "refine": "none"},
    "pfp-noanchor": {"method": "pfp", "refine": "none"},
    "klt": {"method": "klt"},
    "klt-5": {"method": "klt", "window_px": 5},
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--width", type=int, default=1920)
    ap.add_argument("--height", type=int, default=1080)
    ap.add_argument("--fps", type=float, default=60.0)
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenarios", nargs="*", default=["static", "handheld", "handheld_hard", "lens", "vfr"])
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS))
    ap.add_argument("--out", default="bench/out/accuracy")
    a = ap.parse_args()
    print(
        f"# bench/accuracy.py — {a.width}×{a.height}, {a.fps:g} fps, {a.duration:g} s, seed {a.seed}, "
        f"{time.strftime('%Y-%m-%d')}"
    )
    print("| scenario | tracker | RMSE mm | RMSE px | worst max px | min valid | resets | mm/px |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for name in a.scenarios:
        cfg = synth.scenario_config(
            name, width=a.width, height=a.height, fps=a.fps, duration_s=a.duration, seed=a.seed
        )
        d = Path(a.out) / name
        synth.render(cfg, d)
        base = json.loads((d / "spec.json").read_text())
        truth = synth.load_truth(d / "truth.csv")
        for v in a.variants:
            spec = copy.deepcopy(base)
            spec["tracking"] = VARIANTS[v]
            res = analyze(d / "clip.mp4", spec)
            acc = displacement_accuracy(res, truth)
            o = overall(acc)
            worst = max(x.max_mm for x in acc) / res.scale_mm_per_px
            print(
                f"| {name} | {v} | {o['rmse_mm']:.3f} | {o['rmse_px']:.3f} | {worst:.2f} | "
                f"{o['min_valid_fraction']:.3f} | {o['resets']} | {res.scale_mm_per_px:.3f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
