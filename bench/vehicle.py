"""Vehicle benchmarks (issue 5). Section ``follower``: the fused KCF + DSST follower against OpenCV's.

On synthetic wheel sequences (``pipeline.synth``, exact tyre boxes): ``static`` (tripod), ``handheld`` and
``approach`` (hand-held, and the camera walks 1 m toward the bridge over the clip, from 3 m: the image
scale grows ~1.5×; CameraMotion.dolly_mm, a follower-only sequence since the abutments leave the frame).
Each wheel is initialised on its true box in the first frame in which it is whole inside the image and
followed until it starts to leave; every tracker sees the same decoded frames:

- ``fused``: :class:`pipeline.following.FusedTracker` (gray frames, defaults);
- ``cv-kcf``: OpenCV contrib's ``TrackerKCF`` (BGR frames; its default gray + colour-names features,
  no scale);
- ``cv-csrt``: OpenCV contrib's ``TrackerCSRT`` (BGR; HOG + colour names, spatial reliability, scale).

Per tracker and sequence, pooled over the two wheels: centre error (mean, p95, px) and IoU (mean) against
the truth box (a lost frame counts with the tracker's last good box), frames lost (the PSR test for
``fused``, ``ok = False`` for OpenCV's), and frames per second of the update calls alone (decoding not
included; single process, whatever else the machine runs).

    python bench/vehicle.py [--sections follower position] [--width 1920 --height 1080 --fps 60 --duration 6]
                            [--sequences static handheld approach] [--trackers fused cv-kcf cv-csrt]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from pipeline import synth
from pipeline.following import FusedTracker
from pipeline.video import iter_frames

SEQUENCES: dict[str, tuple[str, dict[str, Any]]] = {
    "static": ("static", {}),
    "handheld": ("handheld", {}),
    "approach": ("handheld", {"motion": {"dolly_mm": 1000.0}}),
}
"""Sequence name → (synth scenario, overrides)."""


class Follower(Protocol):
    def update(self, bgr: np.ndarray, gray: np.ndarray) -> tuple[np.ndarray, bool]: ...


class _Fused:
    def __init__(self, bgr: np.ndarray, gray: np.ndarray, box: np.ndarray):
        self.t = FusedTracker(gray, box)

    def update(self, bgr: np.ndarray, gray: np.ndarray) -> tuple[np.ndarray, bool]:
        step = self.t.update(gray)
        return step.box_px, step.lost


def _opencv_factory(name: str) -> Callable[[], Any]:
    """``cv2.Tracker<name>_create`` (OpenCV ≥ 4.5 contrib), else the ``cv2.legacy`` one."""
    attr = f"Tracker{name}_create"
    make = getattr(cv2, attr, None) or getattr(getattr(cv2, "legacy", None), attr, None)
    if make is None:
        raise SystemExit(f"OpenCV {cv2.__version__} has no Tracker{name} (opencv-contrib-python-headless)")
    return make


class _OpenCV:
    """An OpenCV tracker; its boxes are integer Rects (x, y, w, h), top-left pixel as CONTRACT §2."""

    def __init__(self, name: str, bgr: np.ndarray, gray: np.ndarray, box: np.ndarray):
        self.t = _opencv_factory(name)()
        self.t.init(bgr, tuple(round(float(v)) for v in box))  # this API takes integer Rects
        self.last = np.asarray(box, dtype=float)

    def update(self, bgr: np.ndarray, gray: np.ndarray) -> tuple[np.ndarray, bool]:
        ok, rect = self.t.update(bgr)
        if ok:
            self.last = np.asarray(rect, dtype=float)
        return self.last.copy(), not ok


TRACKERS: dict[str, Callable[[np.ndarray, np.ndarray, np.ndarray], Follower]] = {
    "fused": _Fused,
    "cv-kcf": lambda bgr, gray, box: _OpenCV("KCF", bgr, gray, box),
    "cv-csrt": lambda bgr, gray, box: _OpenCV("CSRT", bgr, gray, box),
}


def centre_px(box: np.ndarray) -> np.ndarray:
    """Centre of (..., 4) boxes x, y, w, h (top-left corner, pixel-centre convention), px."""
    box = np.asarray(box, dtype=float)
    return box[..., :2] + 0.5 * (box[..., 2:] - 1)


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection over union of (..., 4) boxes x, y, w, h."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    lo = np.maximum(a[..., :2], b[..., :2])
    hi = np.minimum(a[..., :2] + a[..., 2:], b[..., :2] + b[..., 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=-1)
    return inter / (a[..., 2] * a[..., 3] + b[..., 2] * b[..., 3] - inter)


@dataclass
class _Run:
    """One tracker on one wheel: its boxes, the truth's, lost flags and time spent in update (s)."""

    boxes: list[np.ndarray] = field(default_factory=list)
    truth: list[np.ndarray] = field(default_factory=list)
    lost: list[bool] = field(default_factory=list)
    seconds: float = 0.0


def follow_clip(clip_dir: Path, trackers: list[str]) -> dict[str, list[_Run]]:
    """Decode ``clip_dir/clip.mp4`` once and follow every wheel with every tracker (see the module doc)."""
    truth = synth.load_truth(clip_dir / "truth.csv")
    boxes = {w: np.stack([truth[f"{w}_box_{n}_px"] for n in "xywh"], axis=1) for w in synth.WHEEL_IDS}
    state: dict[tuple[str, str], Follower] = {}
    runs = {(t, w): _Run() for t in trackers for w in synth.WHEEL_IDS}
    done: set[str] = set()
    for f in iter_frames(clip_dir / "clip.mp4", color=True):
        h, w = f.gray.shape
        for wheel, b_all in boxes.items():
            b = b_all[f.index]
            inside = b[0] >= 0 and b[1] >= 0 and b[0] + b[2] <= w - 1 and b[1] + b[3] <= h - 1
            if wheel in done:
                continue
            started = (trackers[0], wheel) in state
            if not started:
                if inside:
                    for t in trackers:
                        state[t, wheel] = TRACKERS[t](f.bgr, f.gray, b)
                continue
            if not inside:
                done.add(wheel)
                continue
            for t in trackers:
                t0 = time.perf_counter()
                box, lost = state[t, wheel].update(f.bgr, f.gray)
                run = runs[t, wheel]
                run.seconds += time.perf_counter() - t0
                run.boxes.append(np.asarray(box, dtype=float))
                run.truth.append(b)
                run.lost.append(bool(lost))
    return {t: [runs[t, w] for w in synth.WHEEL_IDS] for t in trackers}


def follower_row(runs: list[_Run]) -> dict[str, float]:
    """Pooled metrics of one tracker's runs: centre error mean/p95 (px), IoU mean, frames lost, fps."""
    est = np.concatenate([np.array(r.boxes).reshape(-1, 4) for r in runs])
    ref = np.concatenate([np.array(r.truth).reshape(-1, 4) for r in runs])
    err = np.linalg.norm(centre_px(est) - centre_px(ref), axis=1)
    n = len(err)
    return {
        "frames": n,
        "err_mean": float(err.mean()),
        "err_p95": float(np.percentile(err, 95)),
        "iou_mean": float(iou(est, ref).mean()),
        "lost": int(sum(sum(r.lost) for r in runs)),
        "fps": n / max(sum(r.seconds for r in runs), 1e-9),
    }


def follower_section(a: argparse.Namespace) -> None:
    """Render the sequences and print the follower table."""
    print(
        f"## follower — {a.width}×{a.height}, {a.fps:g} fps, {a.duration:g} s, seed {a.seed}, "
        f"OpenCV {cv2.__version__}, {time.strftime('%Y-%m-%d')}"
    )
    print("| sequence | tracker | frames | centre err mean px | p95 px | IoU mean | frames lost | fps |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for name in a.sequences:
        scenario, over = SEQUENCES[name]
        cfg = synth.scenario_config(
            scenario, width=a.width, height=a.height, fps=a.fps, duration_s=a.duration, seed=a.seed, **over
        )
        d = Path(a.out) / f"{name}_{a.width}x{a.height}_{a.fps:g}fps_{a.duration:g}s_seed{a.seed}"
        if a.render or not (d / "truth.csv").exists():
            synth.render(cfg, d)
        for t, runs in follow_clip(d, a.trackers).items():
            r = follower_row(runs)
            print(
                f"| {name} | {t} | {r['frames']} | {r['err_mean']:.2f} | {r['err_p95']:.2f} | "
                f"{r['iou_mean']:.3f} | {r['lost']} | {r['fps']:.0f} |",
                flush=True,
            )


def position_section(a: argparse.Namespace) -> None:
    """Vehicle position and speed against the truth, both modes (``bench/vehicle_position.py``'s table)."""
    from vehicle_position import position_table  # bench/ is on sys.path when this file is run

    position_table(
        a.width, a.height, a.fps, a.duration, a.seed, out=str(Path(a.out).parent / "vehicle_position")
    )


SECTIONS: dict[str, Callable[[argparse.Namespace], None]] = {
    "follower": follower_section,
    "position": position_section,
}
"""Section name → function(args); later sections (detection time, mAP, analyse/decode ratio) add here."""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sections", nargs="*", default=list(SECTIONS), choices=list(SECTIONS))
    ap.add_argument("--width", type=int, default=1920)
    ap.add_argument("--height", type=int, default=1080)
    ap.add_argument("--fps", type=float, default=60.0)
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sequences", nargs="*", default=list(SEQUENCES), choices=list(SEQUENCES))
    ap.add_argument("--trackers", nargs="*", default=list(TRACKERS), choices=list(TRACKERS))
    ap.add_argument("--render", action="store_true", help="render again a clip already under --out")
    ap.add_argument("--out", default="bench/out/vehicle")
    a = ap.parse_args()
    for s in a.sections:
        SECTIONS[s](a)


if __name__ == "__main__":
    main()
