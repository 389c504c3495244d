"""``analyze(clip, spec)``: one clip through the whole pipeline, frames streamed once.

Stages: probe and check the spec against the clip; decode frame by frame and track every point (bridge
and reference); then, per frame, undistort the tracks, fit the reference points' image → world map and
map the bridge points through it (ego-motion removed), giving displacements in world mm relative to the
spec's ``frame``. Frames before ``frame`` are not tracked (their samples are invalid). With ``tfa``, the
chosen point's displacement then goes through :func:`time_frequency` (``spectrogram.npz``, ``model_hz``).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from . import egomotion, tfa, vbi_model, vehicle
from .camera import Camera, undistort_or_identity
from .errors import CancelFn, Cancelled, InputError, ProgressFn, SpecError, VideoError
from .results import Displacement, PointTrack, Result, Spectrogram
from .spec import Spec, check_against_video, parse_spec
from .tracking import TrackingParams, make_tracker
from .vehicle import VehiclePass
from .video import iter_frames, probe

_CANCEL_EVERY = 10  # frames between two should_cancel() calls
_PROGRESS_STEP = 0.01  # on_progress is called when the fraction advanced by this much


def _not_yet(spec: Spec) -> None:
    """Reject the parts of the spec this version cannot run yet, before any work starts (none now)."""


def track_clip(
    clip: str | Path,
    spec: Spec,
    frames_hint: int,
    on_progress: ProgressFn | None = None,
    should_cancel: CancelFn | None = None,
    vehicle_pass: VehiclePass | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, float]]:
    """Decode the clip once and track all points (bridge first, then reference); every decoded frame
    also goes to ``vehicle_pass.on_frame`` when one is given (with BGR when it ``needs_color``).

    Returns ``t_s`` (T,), ``xy`` (T, N, 2) px, ``valid`` (T, N), ``reset`` (T, N) (the point's ROI was
    reset in that frame) and the decode/track times (s), and the vehicle pass's time as ``detect`` (s).
    """
    pixels = np.array([p.pixel for p in spec.bridge_points] + [p.pixel for p in spec.reference_points])
    n = len(pixels)
    t_list: list[float] = []
    xy_list: list[np.ndarray] = []
    valid_list: list[np.ndarray] = []
    reset_list: list[np.ndarray] = []
    tracker = None
    t_decode = t_track = t_detect = 0.0
    last_progress = -1.0
    frames = iter_frames(clip, color=vehicle_pass is not None and vehicle_pass.needs_color)
    tic = time.perf_counter()
    for frame in frames:
        toc = time.perf_counter()
        t_decode += toc - tic
        k = frame.index
        if should_cancel is not None and k % _CANCEL_EVERY == 0 and should_cancel():
            raise Cancelled(f"cancelled at frame {k}")
        if k < spec.frame:
            xy, valid, reset = np.full((n, 2), np.nan), np.zeros(n, bool), np.zeros(n, bool)
        elif tracker is None:
            params = TrackingParams.from_spec(spec.tracking, frame.gray.shape[1])
            tracker = make_tracker(frame.gray, pixels, params)
            step = tracker.initial
            xy, valid, reset = step.xy, step.valid, step.reset
        else:
            step = tracker.step(frame.gray)
            xy, valid, reset = step.xy, step.valid, step.reset
        t_list.append(frame.t_s)
        xy_list.append(xy)
        valid_list.append(valid)
        reset_list.append(reset)
        tic = time.perf_counter()
        t_track += tic - toc
        if vehicle_pass is not None:
            vehicle_pass.on_frame(frame)
            toc, tic = tic, time.perf_counter()
            t_detect += tic - toc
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
    return (
        np.array(t_list),
        np.array(xy_list),
        np.array(valid_list),
        np.array(reset_list, dtype=bool),
        {"decode": t_decode, "track": t_track, "detect": t_detect},
    )


def reference_maps(spec: Spec, xy: np.ndarray, valid: np.ndarray) -> tuple[egomotion.FrameMaps, np.ndarray]:
    """Per frame from ``frame`` on, the reference fit: every frame's image px → world mm map (lens, then
    the fit; frames before ``frame`` or whose fit failed have none) and the reference points' use in each
    frame's fit (T, n_ref). ``xy`` (T, N, 2) raw px and ``valid`` (T, N), bridge points first."""
    nb = len(spec.bridge_points)
    camera = Camera.from_spec(spec.camera)
    und_ref = undistort_or_identity(camera, xy[:, nb:])
    world_ref = np.array([p.world_mm for p in spec.reference_points], dtype=np.float64)
    T = len(xy)
    M = np.full((T, 3, 3), np.nan)
    used = np.zeros((T, len(world_ref)), bool)
    for k in range(spec.frame, T):
        ff = egomotion.fit_frame(und_ref[k], world_ref, valid[k, nb:])
        used[k] = ff.used
        if ff.M is not None:
            M[k] = ff.M
    return egomotion.FrameMaps(camera, M, np.isfinite(M).all(axis=(1, 2))), used


def world_displacement(
    spec: Spec,
    xy: np.ndarray,
    valid: np.ndarray,
    maps: tuple[egomotion.FrameMaps, np.ndarray] | None = None,
) -> tuple[dict[str, Displacement], np.ndarray, float]:
    """Ego-motion removal: per frame, the reference fit and the bridge points in world mm.

    ``xy`` (T, N, 2) raw px and ``valid`` (T, N), bridge points first; ``maps``: what
    :func:`reference_maps` returns for them (computed here when None). Returns the displacements, the
    reference points' use in each frame's fit (T, n_ref) and the mean scale (mm/px) at the bridge
    points in frame ``frame``.
    """
    frame_maps, used = reference_maps(spec, xy, valid) if maps is None else maps
    nb = len(spec.bridge_points)
    und = undistort_or_identity(frame_maps.camera, xy[:, :nb])
    fitted = frame_maps.fitted
    if not fitted[spec.frame]:
        raise InputError(
            f"reference_points: the image → world fit failed in frame {spec.frame} "
            "(check the reference points' pixels and world_mm)"
        )
    bridge_w = np.full((len(xy), nb, 2), np.nan)
    bridge_w[fitted] = egomotion.apply_per_frame(frame_maps.M[fitted], und[fitted])
    scale = float(np.mean(egomotion.local_scale(frame_maps.M[spec.frame], und[spec.frame])))
    rel = bridge_w - bridge_w[spec.frame]
    out = {}
    for i, p in enumerate(spec.bridge_points):
        ok = valid[:, i] & fitted & np.isfinite(rel[:, i]).all(axis=1)
        out[p.id] = Displacement(rel[:, i, 0], rel[:, i, 1], ok)
    return out, used, scale


def uniform_series(
    t_s: np.ndarray, values: np.ndarray, valid: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Resample a per-frame series onto a uniform grid at the median frame rate (CONTRACT §2).

    The grid runs from the first to the last valid sample; values between valid samples (invalid
    frames, gaps) are linearly interpolated. Returns the grid times (s), the values, the rate (Hz) and
    the fraction of grid samples that fell in gaps between valid frames.
    """
    ok = np.asarray(valid, bool) & np.isfinite(values)
    if ok.sum() < 8:
        raise InputError(f"tfa.signal: only {int(ok.sum())} valid samples, too few for a transform")
    dt = float(np.median(np.diff(t_s)))
    fs = 1.0 / dt
    tv, yv = t_s[ok], values[ok]
    t_u = tv[0] + np.arange(int(np.floor((tv[-1] - tv[0]) / dt + 1e-9)) + 1) * dt
    y_u = np.interp(t_u, tv, yv)
    # a grid sample is "in a gap" when the nearest valid frame is more than a frame interval away
    j = np.clip(np.searchsorted(tv, t_u), 1, tv.size - 1)
    near = np.minimum(np.abs(t_u - tv[j - 1]), np.abs(tv[j] - t_u))
    return t_u, y_u, fs, float(np.mean(near > 0.75 * dt))


def time_frequency(
    spec: Spec, t_s: np.ndarray, disp: dict[str, Displacement], vehicle_x_mm: np.ndarray | None = None
) -> tuple[dict[str, Any], Spectrogram]:
    """The ``tfa`` part of the result and ``spectrogram.npz`` for ``spec.tfa``'s signal (world mm).

    The displacement is resampled to the median frame rate (:func:`uniform_series`), its quasi-static
    part removed (:func:`pipeline.tfa.remove_quasi_static`: line, then a zero-phase high-pass at
    f_min/2), transformed and its ridge found in [f_min, f_max]. ``model_hz`` (with ``vbi_model``) is
    evaluated at the spectrogram's times from ``vehicle_x_mm`` (T,) per frame (NaN where unlocated),
    falling back to the constant-speed crossing of ``vbi_model``.
    """
    cfg = spec.tfa
    d = disp[cfg.signal]
    values = d.dy_mm if cfg.axis == "y" else d.dx_mm
    t_u, y_u, fs, gap = uniform_series(t_s, values, d.valid)
    if cfg.f_max_hz >= fs / 2:
        raise SpecError([("tfa.f_max_hz", f"{cfg.f_max_hz:g} Hz is not below the Nyquist frequency "
                          f"{fs / 2:g} Hz of the median frame rate")])
    params = cfg.params if cfg.params == "auto" else tfa.Window(cfg.params.alpha, cfg.params.beta,
                                                               cfg.params.gamma)
    out = tfa.analyse_signal(y_u, fs, cfg.f_min_hz, cfg.f_max_hz, cfg.method, params)
    t_spec = t_u[0] + out.tfr.t_s
    model = None
    if spec.vbi_model is not None:
        x_at = None
        if vehicle_x_mm is not None and np.isfinite(vehicle_x_mm).any():
            x_at = _nearest_located(t_s, vehicle_x_mm, t_spec)
        model = vbi_model.model_bridge_hz(spec.vbi_model, t_spec, x_at)
    summary = {
        "signal": cfg.signal,
        "axis": cfg.axis,
        **out.summary,
        "resampled": {"fs_hz": fs, "t0_s": float(t_u[0]), "samples": int(t_u.size), "gap_fraction": gap},
        "units": "mm",
        "model": None if model is None else (
            "measured vehicle positions where located, else the constant-speed crossing"
            if vehicle_x_mm is not None and np.isfinite(vehicle_x_mm).any()
            else "constant-speed crossing (speed_mm_s, entry_s)"
        ),
    }
    return summary, Spectrogram(t_spec, out.tfr.f_hz, out.tfr.power, out.ridge.f_hz, model)


def _nearest_located(t_s: np.ndarray, x_mm: np.ndarray, t_at: np.ndarray) -> np.ndarray:
    """Vehicle positions (mm) at times ``t_at``: linear between located frames no more than 1.5 frame
    intervals apart, NaN elsewhere."""
    ok = np.isfinite(x_mm)
    tv, xv = t_s[ok], x_mm[ok]
    out = np.interp(t_at, tv, xv)
    j = np.clip(np.searchsorted(tv, t_at), 1, max(tv.size - 1, 1))
    dt = float(np.median(np.diff(t_s))) if t_s.size > 1 else 1.0
    span = tv[np.minimum(j, tv.size - 1)] - tv[j - 1]
    inside = (t_at >= tv[0]) & (t_at <= tv[-1]) & (span <= 1.5 * dt + 1e-9)
    return np.where(inside, out, np.nan)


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
    vehicle_pass = vehicle.make_pass(spec, (info.height, info.width))
    t_s, xy, valid, reset, timings = track_clip(
        clip, spec, info.frames, on_progress, should_cancel, vehicle_pass
    )
    maps = reference_maps(spec, xy, valid)
    disp, used, scale = world_displacement(spec, xy, valid, maps)
    vehicle_series = vehicle_summary = None
    if vehicle_pass is not None:
        tic = time.perf_counter()
        vehicle_series = vehicle.localise(t_s, vehicle_pass.boxes(len(t_s)), maps[0])
        vehicle_summary = vehicle.summary(spec.vehicle.mode, vehicle_series)
        timings["detect"] += time.perf_counter() - tic
    # The measured vehicle position along the span per sample (T,) world mm, NaN where not located: what
    # the expected-frequency overlay (vbi_model → model_hz) evaluates the modes at where it is finite.
    vehicle_x_mm = np.full(len(t_s), np.nan) if vehicle_series is None else vehicle_series.x_mm
    nb = len(spec.bridge_points)
    resets = reset.sum(axis=0)
    points = [
        PointTrack(
            p.id, "bridge", p.label, xy[:, i, 0], xy[:, i, 1], valid[:, i], int(resets[i]), reset[:, i]
        )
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
            reset[:, nb + j],
        )
        for j, p in enumerate(spec.reference_points)
    ]
    tfa_summary = spectrogram = None
    tic = time.perf_counter()
    if spec.tfa is not None:
        if should_cancel is not None and should_cancel():
            raise Cancelled("cancelled before the time-frequency analysis")
        tfa_summary, spectrogram = time_frequency(spec, t_s, disp, vehicle_x_mm)
    if on_progress is not None:
        on_progress("done", 1.0)
    timings.update(tfa=time.perf_counter() - tic, total=time.perf_counter() - t0)
    return Result(
        video=info.to_dict(),
        t_s=t_s,
        points=points,
        displacement=disp,
        scale_mm_per_px=scale,
        vehicle=vehicle_summary,
        tfa=tfa_summary,
        timings_s=timings,
        vehicle_series=vehicle_series,
        spectrogram=spectrogram,
    )
