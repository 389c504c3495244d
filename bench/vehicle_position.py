"""Vehicle position and speed against the synthetic truth (issue 5, point 4).

For each scenario: render a clip (default 1920×1080, 60 fps, 6 s: the vehicle's midpoint crosses the
3 m span from t = 1 s to 4 s at 1 m/s), then, on the same decoded frames and reference fits, get the wheel
boxes in each way and print the vehicle position error while the vehicle is on the bridge (RMSE and max,
mm and % of the span), the mean speed's error against the truth, the frames located (on the bridge and in
all), and the RMSE the naive wheel centre (the box centre mapped alone) would give from the same boxes:

- ``truth-box``: synth's exact tyre boxes (the floor of the world mapping: lens, ego-motion, incentre);
- ``track``: boxes given once (from the truth, in the first frame with both wheels in view), followed by
  :class:`pipeline.following.FusedTracker` (``vehicle.mode = "track"``);
- ``detect``: the default wheel model every frame; ``detect-k5``: every 5th frame, followed in between.

    python bench/vehicle_position.py [--width 1920 --height 1080 --fps 60 --duration 6]
                                     [--scenarios static handheld] [--modes truth-box track detect detect-k5]
    python bench/vehicle.py --sections position      (the same table, as a section of the vehicle bench)
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pipeline import synth
from pipeline import vehicle as V
from pipeline.analysis import reference_maps, track_clip
from pipeline.detection import DEFAULT_WHEEL_MODEL
from pipeline.spec import parse_spec
from pipeline.video import probe

MODES = ("truth-box", "track", "detect", "detect-k5")


def truth_boxes(truth: dict[str, np.ndarray]) -> np.ndarray:
    """The wheels' exact image boxes (T, 2, 4) px, rear first."""
    return np.stack(
        [np.stack([truth[f"{w}_box_{c}_px"] for c in "xywh"], -1) for w in synth.WHEEL_IDS], axis=1
    )


def vehicle_spec(mode: str, truth: dict[str, np.ndarray], width: int, height: int) -> dict:
    """The spec's ``vehicle`` object for a bench mode."""
    if mode == "track":
        box = truth_boxes(truth)
        k0 = int(np.flatnonzero(V.inside_frame(box, width, height, 2.0).all(axis=1))[0])
        wheels = [
            {"id": w, "box_px": [round(float(v), 1) for v in box[k0, j]]}
            for j, w in enumerate(synth.WHEEL_IDS)
        ]
        return {"mode": "track", "frame": k0, "wheels": wheels}
    return {"mode": "detect", "every_k_frames": 5 if mode == "detect-k5" else 1}


def render_once(cfg: synth.SynthConfig, d: Path) -> None:
    """Render ``cfg`` into ``d`` unless the same configuration is already there."""
    stamp = d / "config.txt"
    if stamp.is_file() and stamp.read_text() == repr(cfg) and (d / "clip.mp4").is_file():
        return
    synth.render(cfg, d)
    stamp.write_text(repr(cfg))


def position_table(
    width: int = 1920,
    height: int = 1080,
    fps: float = 60.0,
    duration: float = 6.0,
    seed: int = 0,
    scenarios: Sequence[str] = ("static", "handheld"),
    modes: Sequence[str] = MODES,
    out: str = "bench/out/vehicle_position",
) -> None:
    """Render (or reuse) the clips and print the position table."""
    modes = list(modes)
    if any(m.startswith("detect") for m in modes) and not DEFAULT_WHEEL_MODEL.is_file():
        print(f"# no default wheel model at {DEFAULT_WHEEL_MODEL}: detect rows left out")
        modes = [m for m in modes if not m.startswith("detect")]
    print(
        f"# vehicle position — {width}×{height}, {fps:g} fps, {duration:g} s, "
        f"seed {seed}, speed window {V.SPEED_WINDOW_S:g} s, {time.strftime('%Y-%m-%d')}"
    )
    print(
        "| scenario | mode | RMSE mm | RMSE % span | max mm | speed err % | located on bridge | located all "
        "| naive-centre RMSE mm | vehicle s |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name in scenarios:
        cfg = synth.scenario_config(name, width=width, height=height, fps=fps, duration_s=duration, seed=seed)
        d = Path(out) / name
        render_once(cfg, d)
        raw = json.loads((d / "spec.json").read_text())
        truth = synth.load_truth(d / "truth.csv")
        span = float(raw["vbi_model"]["span_mm"])
        on = (truth["x_mm"] >= 0) & (truth["x_mm"] <= span)
        info = probe(d / "clip.mp4")
        for mode in modes:
            spec = parse_spec({**raw, "vehicle": vehicle_spec(mode, truth, width, height)})
            vpass = None if mode == "truth-box" else V.make_pass(spec, (info.height, info.width))
            t_s, xy, valid, _, timings = track_clip(d / "clip.mp4", spec, info.frames, vehicle_pass=vpass)
            maps, _ = reference_maps(spec, xy, valid)
            if vpass is None:
                box = truth_boxes(truth)
                box[~V.inside_frame(box, width, height)] = np.nan
                wheels = V.WheelBoxes(box, np.isfinite(box[..., 0]).astype(np.int8), None)
            else:
                wheels = vpass.boxes(len(t_s))
            s = V.localise(t_s, wheels, maps)
            naive = V.localise(t_s, wheels, maps, method="box_centre")
            m = on & s.located
            err = s.x_mm[m] - truth["x_mm"][m]
            rmse = float(np.sqrt(np.mean(err**2))) if m.any() else float("nan")
            mn = on & naive.located
            rmse_naive = (
                float(np.sqrt(np.mean((naive.x_mm[mn] - truth["x_mm"][mn]) ** 2))) if mn.any() else np.nan
            )
            mean_speed = V.summary(spec.vehicle.mode, s)["mean_speed_mm_s"]
            true_speed = float(truth["speed_mm_s"][s.located].mean()) if s.located.any() else np.nan
            speed_err = 100 * (mean_speed / true_speed - 1) if mean_speed is not None else float("nan")
            print(
                f"| {name} | {mode} | {rmse:.2f} | {100 * rmse / span:.3f} | "
                f"{np.abs(err).max() if m.any() else np.nan:.2f} | {speed_err:+.2f} | {m.sum()}/{on.sum()} | "
                f"{s.located.sum()}/{len(t_s)} | {rmse_naive:.2f} | {timings.get('detect', 0.0):.1f} |",
                flush=True,
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--width", type=int, default=1920)
    ap.add_argument("--height", type=int, default=1080)
    ap.add_argument("--fps", type=float, default=60.0)
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenarios", nargs="*", default=["static", "handheld"])
    ap.add_argument("--modes", nargs="*", default=list(MODES), choices=MODES)
    ap.add_argument("--out", default="bench/out/vehicle_position")
    a = ap.parse_args()
    position_table(a.width, a.height, a.fps, a.duration, a.seed, a.scenarios, a.modes, a.out)


if __name__ == "__main__":
    main()
