"""``analyze(clip, spec)``: one clip through the whole pipeline, frames streamed once.

Stages: probe and check the spec against the clip; decode frame by frame and track every point (bridge
and reference); then, per frame, undistort the tracks, fit the reference points' image → world map and
map the bridge points through it (ego-motion removed), giving displacements in world mm relative to the
spec's ``frame``. Frames before ``frame`` are not tracked (their samples are invalid).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from . import egomotion
from .camera import Camera, undistort_or_identity
from .errors import Cancelled, InputError, SpecError, VideoError
from .results import Displacement, PointTrack, Result
from .spec import Spec, check_against_video, parse_spec
from .tracking import TrackingParams, make_tracker
from .video import iter_frames, probe

ProgressFn = Callable[[str, float], None]
CancelFn = Callable[[], bool]

_CANCEL_EVERY = 10  # frames between two should_cancel() calls
_PROGRESS_STEP = 0.01  # on_progress is called when the fraction advanced by this much


def _not_yet(spec: Spec) -> None:
    """Reject the parts of the spec this version cannot run yet, before any work starts."""
    if spec.vehicle.mode != "off":
        raise SpecError(
            [("vehicle.mode", f"'{spec.vehicle.mode}' is not available in this version; use 'off'")]
        )
    if spec.tfa is not None:
        raise SpecError([("tfa", "time-frequency analysis is not available in this version; use null")])


def track_clip(
    clip: str | Path,
    spec: Spec,
    frames_hint: int,
    on_progress: ProgressFn | None = None,
    should_cancel: CancelFn | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, float]]:
    """Decode the clip once and track all points (bridge first, then reference).

    Returns ``t_s`` (T,), ``xy`` (T, N, 2) px, ``valid`` (T, N), ``resets`` (N,) and the decode/track
    times (s).
    """
    pixels = np.array([p.pixel for p in spec.bridge_points] + [p.pixel for p in spec.reference_points])
    n = len(pixels)
    t_list: list[float] = []
    xy_list: list[np.ndarray] = []
    valid_list: list[np.ndarray] = []
    tracker = None
    t_decode = t_track = 0.0
    last_progress = -1.0
    frames = iter_frames(clip)
    tic = time.perf_counter()
    for frame in frames:
        toc = time.perf_counter()
        t_decode += toc - tic
        k = frame.index
        if should_cancel is not None and k % _CANCEL_EVERY == 0 and should_cancel():
            raise Cancelled(f"cancelled at frame {k}")
        if k < spec.frame:
            xy, valid = np.full((n, 2), np.nan), np.zeros(n, bool)
        elif tracker is None:
            params = TrackingParams.from_spec(spec.tracking, frame.gray.shape[1])
            tracker = make_tracker(frame.gray, pixels, params)
            step = tracker.initial
            xy, valid = step.xy, step.valid
        else:
            step = tracker.step(frame.gray)
            xy, valid = step.xy, step.valid
        t_list.append(frame.t_s)
        xy_list.append(xy)
        valid_list.append(valid)
        tic = time.perf_counter()
        t_track += tic - toc
        if on_progress is not None and frames_hint > 0:
            frac = min(1.0, (k + 1) / frames_hint)
            if frac - last_progress >= _PROGRESS_STEP:
                on_progress("track", frac)
                last_progress = frac
    t_decode += time.perf_counter() - tic
    if not t_list:
        raise VideoError(f"{Path(clip).name}: no frame could be decoded")
    if tracker is None:
        raise SpecError([("frame", f"frame {spec.frame} is beyond the clip's {len(t_list)} frames")])
    resets = tracker.resets.copy()
    return (
        np.array(t_list),
        np.array(xy_list),
        np.array(valid_list),
        resets,
        {"decode": t_decode, "track": t_track},
    )


def world_displacement(
    spec: Spec, xy: np.ndarray, valid: np.ndarray
) -> tuple[dict[str, Displacement], np.ndarray, float]:
    """Ego-motion removal: per frame, the reference fit and the bridge points in world mm.

    ``xy`` (T, N, 2) raw px and ``valid`` (T, N), bridge points first. Returns the displacements, the
    reference points' use in each frame's fit (T, n_ref) and the mean scale (mm/px) at the bridge
    points in frame ``frame``.
    """
    nb = len(spec.bridge_points)
    camera = Camera.from_spec(spec.camera)
    und = undistort_or_identity(camera, xy)
    world_ref = np.array([p.world_mm for p in spec.reference_points], dtype=np.float64)
    T = len(xy)
    bridge_w = np.full((T, nb, 2), np.nan)
    used = np.zeros((T, len(world_ref)), bool)
    fitted = np.zeros(T, bool)
    anchor_M = None
    for k in range(spec.frame, T):
        ff = egomotion.fit_frame(und[k, nb:], world_ref, valid[k, nb:])
        used[k] = ff.used
        if ff.M is None:
            continue
        fitted[k] = True
        bridge_w[k] = egomotion.apply(ff.M, und[k, :nb])
        if k == spec.frame:
            anchor_M = ff.M
    if anchor_M is None:
        raise InputError(
            f"reference_points: the image → world fit failed in frame {spec.frame} "
            "(check the reference points' pixels and world_mm)"
        )
    scale = float(np.mean(egomotion.local_scale(anchor_M, und[spec.frame, :nb])))
    rel = bridge_w - bridge_w[spec.frame]
    out = {}
    for i, p in enumerate(spec.bridge_points):
        ok = valid[:, i] & fitted & np.isfinite(rel[:, i]).all(axis=1)
        out[p.id] = Displacement(rel[:, i, 0], rel[:, i, 1], ok)
    return out, used, scale


def analyze(
    clip: str | Path,
    spec: Spec | dict[str, Any],
    on_progress: ProgressFn | None = None,
    should_cancel: CancelFn | None = None,
) -> Result:
    """Run the pipeline on one clip.

    ``spec``: a :class:`~pipeline.spec.Spec` or its JSON dict (CONTRACT §2). ``on_progress(stage,
    fraction)`` is called as the work advances (fraction 0..1); ``should_cancel()`` is polled and, when
    it returns True, :class:`~pipeline.errors.Cancelled` is raised. Bad input raises
    :class:`~pipeline.errors.InputError` before any work starts.
    """
    t0 = time.perf_counter()
    if not isinstance(spec, Spec):
        spec = parse_spec(spec)
    info = probe(clip)
    check_against_video(spec, info)
    _not_yet(spec)
    t_s, xy, valid, resets, timings = track_clip(clip, spec, info.frames, on_progress, should_cancel)
    disp, used, scale = world_displacement(spec, xy, valid)
    nb = len(spec.bridge_points)
    points = [
        PointTrack(p.id, "bridge", p.label, xy[:, i, 0], xy[:, i, 1], valid[:, i], int(resets[i]))
        for i, p in enumerate(spec.bridge_points)
    ] + [
        PointTrack(
            p.id,
            "reference",
            getattr(p, "label", "") or "",
            xy[:, nb + j, 0],
            xy[:, nb + j, 1],
            valid[:, nb + j] & used[:, j],
            int(resets[nb + j]),
        )
        for j, p in enumerate(spec.reference_points)
    ]
    if on_progress is not None:
        on_progress("done", 1.0)
    timings.update(detect=0.0, tfa=0.0, total=time.perf_counter() - t0)
    return Result(
        video=info.to_dict(),
        t_s=t_s,
        points=points,
        displacement=disp,
        scale_mm_per_px=scale,
        timings_s=timings,
    )
