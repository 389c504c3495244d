"""Evaluate the wheel detector (an ONNX file) through :class:`pipeline.detection.YoloDetector`.

    python -m training.eval_wheels --model pipeline/models/wheels.onnx

Prints three things:

* **mAP@0.5** on held-out renders: ``--frames`` full frames of random scenes, looks and frame sizes that
  the training never saw (:func:`training.wheels_data.eval_frames` with ``--seed``, not the training's),
  detected on the whole frame. VOC all-point AP, detections at confidence ≥ 0.001; a wheel less than
  45 % inside the frame is "ignore" (a detection on it is neither right nor wrong);
* on the ``static`` and ``handheld`` synth clips at 1080p60 (rendered, H.264-encoded and decoded as the
  pipeline sees them), at the contract's ``min_confidence`` 0.4: the fraction of frames with both wheels
  found (IoU ≥ 0.5 with the truth box), over the frames where both wheels are wholly in the frame and
  over those where both are at least 45 % in; the centre error (px) of the found wheels; false
  detections per frame;
* the speed: ms per 1080p frame through ``YoloDetector.detect`` (letterbox, onnxruntime, decoding, NMS),
  with 1 thread and with the default (physical cores), median of ``--repeat`` runs.

Needs no PyTorch.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import av
import numpy as np

from pipeline import synth
from pipeline.detection import YoloDetector, default_wheel_model_path
from training.wheels_data import MIN_VISIBLE, clip_boxes, eval_frames

EVAL_SEED = 999
"""Seed of the held-out renders (the training uses seeds 1…)."""


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of boxes a (n, 4) against b (m, 4), xyxy: (n, m)."""
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=-1)
    area_a = np.prod(a[:, 2:] - a[:, :2], axis=1)
    area_b = np.prod(b[:, 2:] - b[:, :2], axis=1)
    return inter / np.maximum(area_a[:, None] + area_b[None] - inter, 1e-9)


def average_precision(
    scores: list[np.ndarray], dets: list[np.ndarray], gts: list[np.ndarray], ignore: list[np.ndarray], thr=0.5
) -> float:
    """VOC all-point AP over images: per image detections (k, 4) with scores (k,), truth (m, 4), and a
    mask (m,) of truth boxes to ignore. Greedy matching, best score first, IoU ≥ ``thr``."""
    all_s, all_tp = [], []
    n_pos = 0
    for s, d, g, ig in zip(scores, dets, gts, ignore, strict=True):
        n_pos += int((~ig).sum())
        order = np.argsort(-s)
        s, d = s[order], d[order]
        taken = np.zeros(len(g), bool)
        iou = iou_matrix(d, g) if len(d) and len(g) else np.zeros((len(d), len(g)))
        tp = np.zeros(len(d))
        keep = np.ones(len(d), bool)
        for i in range(len(d)):
            if iou.shape[1] == 0:
                continue
            cand = np.where(taken, -1.0, iou[i])
            j = int(np.argmax(cand))
            if cand[j] >= thr:
                taken[j] = True
                if ig[j]:
                    keep[i] = False  # on an ignored wheel: not counted
                else:
                    tp[i] = 1.0
        all_s.append(s[keep])
        all_tp.append(tp[keep])
    if n_pos == 0:
        return float("nan")
    s = np.concatenate(all_s)
    tp = np.concatenate(all_tp)[np.argsort(-s, kind="stable")]
    ctp, cfp = np.cumsum(tp), np.cumsum(1 - tp)
    recall = ctp / n_pos
    precision = ctp / np.maximum(ctp + cfp, 1e-9)
    r = np.r_[0.0, recall, 1.0]
    p = np.r_[1.0, precision, 0.0]
    p = np.maximum.accumulate(p[::-1])[::-1]
    return float(np.sum((r[1:] - r[:-1]) * p[1:]))


def held_out_map(model: Path, n_frames: int, seed: int) -> tuple[float, float, int]:
    """(mAP@0.5, recall at confidence 0.4, number of truth wheels) on ``n_frames`` held-out renders."""
    det = YoloDetector(model, min_confidence=0.001, iou=0.5)
    scores, dets, gts, ignore = [], [], [], []
    for frame, boxes, vis in eval_frames(n_frames, seed):
        found = det.detect(frame)
        scores.append(np.array([d.score for d in found]))
        dets.append(np.array([d.box_xyxy for d in found]).reshape(-1, 4))
        gts.append(boxes)
        ignore.append(vis < MIN_VISIBLE)
    ap = average_precision(scores, dets, gts, ignore)
    # recall at the contract's default threshold
    hit = n = 0
    for s, d, g, ig in zip(scores, dets, gts, ignore, strict=True):
        d = d[s >= 0.4]
        g = g[~ig]
        n += len(g)
        if len(d) and len(g):
            hit += int((iou_matrix(g, d).max(axis=1) >= 0.5).sum())
    return ap, hit / max(n, 1), n


def clip_rates(model: Path, scenario: str, work: Path, stride: int = 1) -> dict[str, float]:
    """Both-wheels detection rates, centre error and false detections on a 1080p60 synth clip."""
    out = synth.render(synth.scenario_config(scenario), work / scenario)
    truth = synth.load_truth(out.truth)
    det = YoloDetector(model)
    both_full = both_any = n_full = n_any = 0
    errs, fps_ = [], []
    with av.open(str(out.clip)) as container:
        for k, frame in enumerate(container.decode(video=0)):
            if k % stride:
                continue
            img = frame.to_ndarray(format="bgr24")
            h, w = img.shape[:2]
            raw = np.array(
                [[truth[f"{wid}_box_{c}_px"][k] for c in ("x", "y", "w", "h")] for wid in synth.WHEEL_IDS]
            )
            gt = np.c_[raw[:, :2] + 0.5, raw[:, :2] + 0.5 + raw[:, 2:]]  # pixel-corner convention
            clipped, vis = clip_boxes(gt, w, h)
            found = det.detect(img)
            d = np.array([x.box_xyxy for x in found]).reshape(-1, 4)
            iou = iou_matrix(clipped, d) if len(d) else np.zeros((2, 0))
            hit = iou.max(axis=1) >= 0.5 if len(d) else np.zeros(2, bool)
            matched = np.zeros(len(d), bool)
            for j in range(2):
                if hit[j]:
                    i = int(np.argmax(iou[j]))
                    matched[i] = True
                    if vis[j] >= 0.999:
                        c_det = 0.5 * (d[i, :2] + d[i, 2:])
                        c_gt = 0.5 * (gt[j, :2] + gt[j, 2:])
                        errs.append(float(np.hypot(*(c_det - c_gt))))
            on_any = iou.max(axis=0) >= 0.1 if len(d) else np.zeros(0, bool)
            fps_.append(int((~on_any).sum()))
            if (vis >= 0.999).all():
                n_full += 1
                both_full += int(hit.all())
            if (vis >= MIN_VISIBLE).all():
                n_any += 1
                both_any += int(hit.all())
    e = np.asarray(errs) if errs else np.array([np.nan])
    return {
        "frames_full": n_full,
        "both_full": both_full / max(n_full, 1),
        "frames_any": n_any,
        "both_any": both_any / max(n_any, 1),
        "centre_err_mean_px": float(np.mean(e)),
        "centre_err_p95_px": float(np.percentile(e, 95)),
        "false_per_frame": float(np.mean(fps_)),
    }


def speed_ms(model: Path, threads: int | None, repeat: int) -> float:
    """Median ms per 1080p frame of ``YoloDetector.detect`` (after 3 warm-up runs)."""
    scene = synth.Scene(synth.scenario_config("static", fps=10.0, duration_s=2.0))
    frame = scene.render_frame(10)
    det = YoloDetector(model, threads=threads)
    for _ in range(3):
        det.detect(frame)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        det.detect(frame)
        times.append(time.perf_counter() - t0)
    return 1000.0 * float(np.median(times))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=None, help="ONNX file (default: the shipped model)")
    ap.add_argument("--frames", type=int, default=300, help="held-out renders for the mAP")
    ap.add_argument("--seed", type=int, default=EVAL_SEED)
    ap.add_argument("--clips", default="static,handheld", help="synth scenarios to check ('' for none)")
    ap.add_argument("--stride", type=int, default=1, help="every n-th frame of the clips")
    ap.add_argument("--repeat", type=int, default=30, help="timed runs for the speed")
    args = ap.parse_args(argv)
    model = args.model or default_wheel_model_path()
    det = YoloDetector(model)
    h, w = det.input_size
    print(f"model {model} ({model.stat().st_size / 1e6:.1f} MB): input {h}×{w} px")
    if args.frames:
        t0 = time.time()
        ap_, rec, n = held_out_map(model, args.frames, args.seed)
        print(
            f"held-out renders: {args.frames} frames, {n} wheels: mAP@0.5 = {ap_:.3f}, "
            f"recall at 0.4 = {rec:.3f} ({time.time() - t0:.0f} s)"
        )
    with tempfile.TemporaryDirectory() as tmp:
        for name in [c for c in args.clips.split(",") if c]:
            r = clip_rates(model, name, Path(tmp), args.stride)
            print(
                f"{name} 1920×1080: both wheels found in {r['both_full']:.3f} of {r['frames_full']} frames "
                f"with both wholly in view ({r['both_any']:.3f} of {r['frames_any']} with both ≥ 45 % in); "
                f"centre error mean {r['centre_err_mean_px']:.2f} px, p95 {r['centre_err_p95_px']:.2f} px; "
                f"false detections {r['false_per_frame']:.3f} per frame"
            )
    if args.repeat:
        for th in (1, None):
            ms = speed_ms(model, th, args.repeat)
            n_threads = det.session.get_session_options().intra_op_num_threads
            label = "1 thread" if th == 1 else f"{n_threads} threads"
            print(f"speed: {ms:.1f} ms per 1080p frame ({label}, median of {args.repeat})")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
