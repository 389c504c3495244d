"""Camera calibration on synthetic checkerboard clips with known lenses (issue 7).

For each lens (the ``lens`` scenario's pinhole lens at the clip size, and a moderate fisheye) and each
seed (where the board's tour starts, and the noise): render a checkerboard clip
(``pipeline.synth_board``), calibrate it (``pipeline.calibration``) with the product's corner
refinement (``xjunction``) and with ``cv2.cornerSubPix`` alone (``subpix``, the baseline) side by side,
and print the errors of fx, fy, cx, cy (% of the truth), the undistortion error over the frame (a grid
every 8 px, edges included, each model to its own ideal pixels: max and RMS px), the reprojection RMS
and the views used.
Then the ``lens`` scenario is analysed with the true camera, the calibrated pinhole one and none, and
its displacement RMSE against the synthetic truth printed (``pipeline.accuracy``).

    python bench/calibration.py [--width 640 --height 360 --fps 30 --duration 2] [--board-duration 6]
                                [--seeds 0,1,2]
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path

import numpy as np

from pipeline import synth
from pipeline.accuracy import displacement_accuracy, overall
from pipeline.analysis import analyze
from pipeline.calibration import calibrate, undistortion_error_px
from pipeline.synth_board import BoardConfig, default_camera, render_board


def lens_camera(width: int, height: int) -> dict:
    """The true camera of the ``lens`` scenario at this size (its K and distortion)."""
    cfg = synth.scenario_config("lens", width=width, height=height)
    return synth.Scene(cfg, textures=False).camera_spec()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=360)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--duration", type=float, default=2.0, help="lens-scenario clip, s")
    ap.add_argument("--board-duration", type=float, default=6.0, help="checkerboard clips, s")
    ap.add_argument("--seeds", default="0,1,2", help="checkerboard clips' seeds, comma-separated")
    ap.add_argument("--seed", type=int, default=1, help="the lens scenario's seed")
    ap.add_argument("--out", default="bench/out/calibration")
    a = ap.parse_args()
    out = Path(a.out)
    seeds = [int(x) for x in a.seeds.split(",")]
    print(f"# bench/calibration.py — {a.width}×{a.height}, boards {a.board_duration:g} s at {a.fps:g} fps "
          f"(seeds {a.seeds}), lens clip {a.duration:g} s, seed {a.seed}, {time.strftime('%Y-%m-%d')}")
    lenses = {"pinhole (lens scenario)": lens_camera(a.width, a.height),
              "fisheye": default_camera(a.width, a.height, "fisheye")}
    print("| lens | seed | corners | fx % | fy % | cx % | cy % | undist max px | undist RMS px "
          "| reproj RMS px | views | s |")
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    calibrated = {}
    worst: dict[tuple[str, str], float] = {}
    for name, cam in lenses.items():
        for seed in seeds:
            d = out / f"{cam['model']}_{seed}"
            cfg = BoardConfig(width=a.width, height=a.height, fps=a.fps, duration_s=a.board_duration,
                              camera=cam, seed=seed)
            render_board(cfg, d)
            for refine in ("xjunction", "subpix"):
                t0 = time.perf_counter()
                cal = calibrate(d / "clip.mp4", cfg.board, cfg.square_mm, model=cam["model"], refine=refine)
                dt = time.perf_counter() - t0
                if refine == "xjunction" and seed == seeds[0]:
                    calibrated[cam["model"]] = cal.camera
                err = {k: 100 * (cal.camera[k] - cam[k]) / cam[k] for k in ("fx", "fy", "cx", "cy")}
                e = undistortion_error_px(cal.camera, cam, cal.image_size)
                worst[(name, refine)] = max(worst.get((name, refine), 0.0), float(e.max()))
                print(f"| {name} | {seed} | {refine} | {err['fx']:+.3f} | {err['fy']:+.3f} | "
                      f"{err['cx']:+.3f} | {err['cy']:+.3f} | {e.max():.3f} | {np.sqrt(np.mean(e**2)):.3f} | "
                      f"{cal.rms_px:.3f} | {len(cal.views)} | {dt:.1f} |", flush=True)
                for w in cal.warnings:
                    print(f"  warning: {w}")
    print()
    for (name, refine), v in worst.items():
        print(f"worst undistortion max over the seeds, {name}, {refine}: {v:.3f} px (target ≤ 0.1)")

    d = out / "lens"
    synth.render(synth.scenario_config("lens", width=a.width, height=a.height, fps=a.fps,
                                       duration_s=a.duration, seed=a.seed), d)
    base = json.loads((d / "spec.json").read_text())
    truth = synth.load_truth(d / "truth.csv")
    print("\n| lens scenario analysed with | RMSE mm | RMSE px | min valid |")
    print("|---|---:|---:|---:|")
    rows = {"true camera": base["camera"], "calibrated camera": calibrated["pinhole"], "no camera": None}
    res_rmse = {}
    for label, cam in rows.items():
        spec = copy.deepcopy(base)
        spec["camera"] = cam
        o = overall(displacement_accuracy(analyze(d / "clip.mp4", spec), truth))
        res_rmse[label] = o["rmse_mm"]
        print(f"| {label} | {o['rmse_mm']:.4f} | {o['rmse_px']:.4f} | {o['min_valid_fraction']:.3f} |",
              flush=True)
    ratio = res_rmse["calibrated camera"] / res_rmse["true camera"]
    print(f"\ncalibrated / true RMSE = {ratio:.4f} (target ≤ 1.10)")


if __name__ == "__main__":
    main()
