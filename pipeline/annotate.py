"""The annotated video: the clip with its tracked points, resets, wheel boxes and vehicle position drawn on
it, people and faces blurred, as an H.264 MP4 a browser plays (``annotated.mp4``, issue 6).

Two passes over the clip: the first finds the regions to blur on every ``privacy_every_s`` of video
(:func:`pipeline.privacy.detect_every`; face cascades cost ~1 s a 1080p frame, too much for every frame),
the second blurs each frame with the regions of its two neighbouring detection frames
(:class:`pipeline.privacy.RegionSchedule`), draws the overlay on top, scales the frame to at most
``max_width_px`` wide and encodes it. Frame times are the clip's own (variable frame rate kept).

Drawing conventions: bridge points green, reference points blue, a point not valid in a frame red with a
cross; a reset ring (yellow) for ``_RESET_HOLD`` frames after a point's ROI was reset; wheel boxes orange
with their ids; the vehicle's position along the span and its speed written at the top left with the time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np

from .errors import Cancelled
from .privacy import Redactor, RegionSchedule, detect_every
from .results import Result
from .video import iter_frames, probe

_TIME_BASE = Fraction(1, 90_000)
_RESET_HOLD = 8  # frames a reset ring stays drawn
_GREEN, _BLUE, _RED, _YELLOW, _ORANGE, _WHITE = (
    (60, 220, 60),
    (255, 160, 40),
    (40, 40, 230),
    (0, 230, 255),
    (0, 140, 255),
    (255, 255, 255),
)


@dataclass
class Overlay:
    """What is drawn on each of the clip's T frames.

    ``xy`` (T, N, 2) raw image px and ``valid`` (T, N) of every point (``ids``, ``kinds`` "bridge" or
    "reference"); ``reset`` (T, N) True in the frames where a point's ROI was reset (None: unknown);
    ``wheel_boxes`` id → (T, 4) x, y, w, h px (NaN where not located); ``vehicle_x_mm`` and
    ``vehicle_speed_mm_s`` (T,) (NaN where not located) or None; ``t_s`` (T,) s.
    """

    t_s: np.ndarray
    ids: list[str]
    kinds: list[str]
    xy: np.ndarray
    valid: np.ndarray
    reset: np.ndarray | None = None
    wheel_boxes: dict[str, np.ndarray] | None = None
    vehicle_x_mm: np.ndarray | None = None
    vehicle_speed_mm_s: np.ndarray | None = None


def overlay_from_result(result: Result) -> Overlay:
    """The overlay of an analysis result (its points, resets, wheel boxes and vehicle series)."""
    pts = result.points
    xy = np.stack([np.stack([p.x_px, p.y_px], axis=-1) for p in pts], axis=1)
    valid = np.stack([p.valid for p in pts], axis=1)
    resets = [p.reset for p in pts]
    reset = None if any(r is None for r in resets) else np.stack(resets, axis=1)
    ov = Overlay(result.t_s, [p.id for p in pts], [p.kind for p in pts], xy, valid, reset)
    v = result.vehicle_series
    if v is not None:
        ov.vehicle_x_mm = np.where(v.located, v.x_mm, np.nan)
        ov.vehicle_speed_mm_s = np.where(v.located, v.speed_mm_s, np.nan)
        boxes = {wid: w.box_px for wid, w in v.wheels.items() if w.box_px is not None}
        ov.wheel_boxes = boxes or None
    return ov


def draw_overlay(img: np.ndarray, ov: Overlay, k: int) -> None:
    """Draw frame ``k``'s overlay on ``img`` (BGR, the clip's own size) in place."""
    h = img.shape[0]
    r = max(4, round(h / 180))
    thick = max(1, round(h / 540))
    for i, pid in enumerate(ov.ids):
        x, y = ov.xy[k, i]
        if not (np.isfinite(x) and np.isfinite(y)):
            continue
        c = (round(float(x)), round(float(y)))
        if not ov.valid[k, i]:
            color = _RED
            cv2.line(img, (c[0] - r, c[1] - r), (c[0] + r, c[1] + r), color, thick, cv2.LINE_AA)
            cv2.line(img, (c[0] - r, c[1] + r), (c[0] + r, c[1] - r), color, thick, cv2.LINE_AA)
        else:
            color = _GREEN if ov.kinds[i] == "bridge" else _BLUE
        cv2.circle(img, c, r, color, thick, cv2.LINE_AA)
        if ov.reset is not None and ov.reset[max(0, k - _RESET_HOLD + 1) : k + 1, i].any():
            cv2.circle(img, c, 2 * r, _YELLOW, thick + 1, cv2.LINE_AA)
        cv2.putText(img, pid, (c[0] + r + 2, c[1] - r), cv2.FONT_HERSHEY_SIMPLEX, h / 1800, color, thick)
    for wid, boxes in (ov.wheel_boxes or {}).items():
        bx = boxes[k]
        if not np.isfinite(bx).all():
            continue
        x0, y0 = round(float(bx[0])), round(float(bx[1]))
        x1, y1 = round(float(bx[0] + bx[2])), round(float(bx[1] + bx[3]))
        cv2.rectangle(img, (x0, y0), (x1, y1), _ORANGE, thick + 1, cv2.LINE_AA)
        cv2.putText(img, wid, (x0, y0 - 4), cv2.FONT_HERSHEY_SIMPLEX, h / 1600, _ORANGE, thick)
    text = f"t = {ov.t_s[k]:7.3f} s"
    if ov.vehicle_x_mm is not None:
        xv = ov.vehicle_x_mm[k]
        sv = ov.vehicle_speed_mm_s[k] if ov.vehicle_speed_mm_s is not None else np.nan
        located = np.isfinite(xv)
        text += f"   vehicle x = {xv:8.0f} mm   v = {sv:6.0f} mm/s" if located else "   vehicle: not located"
    scale = h / 1200
    (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    cv2.rectangle(img, (0, 0), (tw + 16, th + 16), (0, 0, 0), -1)
    cv2.putText(img, text, (8, th + 8), cv2.FONT_HERSHEY_SIMPLEX, scale, _WHITE, thick, cv2.LINE_AA)


@dataclass(frozen=True)
class AnnotatedVideo:
    """What :func:`write_annotated` wrote: the file, its size (px), frames, and the detection frames."""

    path: Path
    width: int
    height: int
    frames: int
    privacy_frames: int


def write_annotated(
    clip: str | Path,
    overlay: Overlay,
    out_path: str | Path,
    redactor: Redactor,
    *,
    privacy_every_s: float = 0.2,
    max_width_px: int = 1280,
    crf: int = 23,
    on_progress: Callable[[float], None] | None = None,
    should_cancel: Callable[[], bool] | None = None,
) -> AnnotatedVideo:
    """Write the annotated, redacted H.264 MP4 of ``clip`` to ``out_path`` (atomically: a partial file
    never has the final name). ``on_progress`` gets the fraction done (0..1, both passes)."""
    info = probe(clip)
    n = len(overlay.t_s)
    stride = max(1, round(info.fps * privacy_every_s))

    def check_cancel(k: int) -> None:
        if should_cancel is not None and k % 10 == 0 and should_cancel():
            raise Cancelled(f"cancelled at frame {k} of the annotated video")

    def frames_for_privacy():
        for f in iter_frames(clip, color=True):
            check_cancel(f.index)
            if on_progress is not None and f.index % 10 == 0:
                on_progress(0.5 * min(1.0, f.index / max(n, 1)))
            yield f.index, f.bgr

    detections = detect_every(frames_for_privacy(), redactor, stride)
    schedule = RegionSchedule(detections, (info.height, info.width))
    s = min(1.0, max_width_px / info.width)
    out_w, out_h = 2 * math.floor(info.width * s / 2), 2 * math.floor(info.height * s / 2)
    out = Path(out_path)
    tmp = out.with_name(f".{out.name}.partial")
    written = 0
    container = av.open(str(tmp), mode="w", format="mp4", options={"movflags": "+faststart"})
    try:
        stream = container.add_stream("libx264", rate=Fraction(info.fps).limit_denominator(1001))
        stream.width, stream.height, stream.pix_fmt = out_w, out_h, "yuv420p"
        stream.time_base = _TIME_BASE
        stream.codec_context.time_base = _TIME_BASE
        stream.options = {"crf": str(crf), "preset": "veryfast", "profile": "high"}
        last_pts = -1
        for f in iter_frames(clip, color=True):
            k = f.index
            if k >= n:
                break
            check_cancel(k)
            img = redactor.redact(f.bgr, schedule.at(k))
            draw_overlay(img, overlay, k)
            if (out_w, out_h) != (info.width, info.height):
                img = cv2.resize(img, (out_w, out_h), interpolation=cv2.INTER_AREA)
            frame = av.VideoFrame.from_ndarray(cv2.cvtColor(img, cv2.COLOR_BGR2YUV_I420), format="yuv420p")
            pts = max(last_pts + 1, round(float(overlay.t_s[k]) / _TIME_BASE))
            frame.pts, frame.time_base, last_pts = pts, _TIME_BASE, pts
            for packet in stream.encode(frame):
                container.mux(packet)
            written += 1
            if on_progress is not None and k % 10 == 0:
                on_progress(0.5 + 0.5 * min(1.0, (k + 1) / max(n, 1)))
        for packet in stream.encode(None):
            container.mux(packet)
    except BaseException:
        container.close()
        tmp.unlink(missing_ok=True)
        raise
    container.close()
    tmp.replace(out)
    if on_progress is not None:
        on_progress(1.0)
    return AnnotatedVideo(out, out_w, out_h, written, len(detections))
