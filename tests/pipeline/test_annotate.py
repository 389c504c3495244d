"""The annotated video: decodable H.264 with the clip's frame times, overlays drawn, people blurred in
every frame (bus.jpg made into a panning clip), and the region schedule covering a moving person."""

from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pytest

from pipeline.analysis import analyze
from pipeline.annotate import Overlay, draw_overlay, overlay_from_result, write_annotated
from pipeline.privacy import Redactor, RegionSchedule, detect_every
from pipeline.video import iter_frames, probe
from tests.conftest import people_blurred


def test_schedule_covers_a_person_walking_between_detections() -> None:
    a, b = (100, 100, 40, 100), (150, 100, 40, 100)  # moved 50 px (more than its width) in 10 frames
    sched = RegionSchedule({0: [a], 10: [b], 20: []}, (480, 640))
    for k in range(0, 11):
        covered = sched.at(k)
        x = 100 + 5 * k  # where it is at frame k, moving linearly
        assert any(bx <= x and x + 40 <= bx + bw and by <= 100 <= 200 - bh + by for bx, by, bw, bh in covered)
    assert sched.at(0) == [a] and sched.at(25) == []


def test_detect_every_takes_the_stride_and_the_last_frame() -> None:
    class Count(Redactor):
        def regions(self, bgr):  # the frame's index is in its first pixel
            return [(int(bgr[0, 0, 0]), 0, 1, 1)]

    frames = [(k, np.full((8, 8, 3), k, np.uint8)) for k in range(11)]
    got = detect_every(frames, Count(faces=False), 4)
    assert sorted(got) == [0, 4, 8, 10] and got[10] == [(10, 0, 1, 1)]
    with pytest.raises(ValueError):
        detect_every(frames, Count(faces=False), 0)


def _has(region: np.ndarray, bgr: tuple[int, int, int]) -> bool:
    """Whether some pixel of ``region`` is within 30 levels of ``bgr`` in every channel (anti-aliasing)."""
    return bool((np.abs(region.astype(int) - bgr) <= 30).all(axis=-1).any())


def test_draw_overlay_marks_points_boxes_and_resets() -> None:
    img = np.zeros((360, 640, 3), np.uint8)
    ov = Overlay(
        t_s=np.array([0.0, 0.1]),
        ids=["p1", "s1"],
        kinds=["bridge", "reference"],
        xy=np.array([[[100.0, 200.0], [500.0, 300.0]]] * 2),
        valid=np.array([[True, False]] * 2),
        reset=np.array([[False, False], [True, False]]),
        wheel_boxes={"rear": np.array([[300.0, 250.0, 40.0, 40.0], [np.nan] * 4])},
        vehicle_x_mm=np.array([1234.0, np.nan]),
        vehicle_speed_mm_s=np.array([900.0, np.nan]),
    )
    draw_overlay(img, ov, 0)
    assert _has(img[195:206, 95:106], (60, 220, 60))  # green bridge point
    assert _has(img[295:306, 495:506], (40, 40, 230))  # red: invalid
    assert _has(img[248:252, 298:342], (0, 140, 255))  # orange wheel box
    again = np.zeros_like(img)
    draw_overlay(again, ov, 1)
    assert _has(again[185:216, 85:116], (0, 230, 255))  # yellow reset ring
    assert not _has(again[248:252, 298:342], (0, 140, 255))  # no box where not located


def test_annotated_video_of_an_analysis(clip_factory, tmp_path: Path) -> None:
    d = clip_factory("static")
    clip = d / "clip.mp4"
    result = analyze(clip, json.loads((d / "spec.json").read_text()))
    ov = overlay_from_result(result)
    assert ov.reset is not None and ov.reset.shape == ov.valid.shape
    assert all(int(p.reset.sum()) == p.resets for p in result.points)
    out = write_annotated(clip, ov, tmp_path / "annotated.mp4", Redactor(), max_width_px=480)
    info, src = probe(out.path), probe(clip)
    assert info.codec == "h264" and (info.width, info.height) == (480, 270) == (out.width, out.height)
    assert info.frames == src.frames == out.frames
    t_out = np.array([f.t_s for f in iter_frames(out.path)])
    assert np.allclose(t_out, result.t_s, atol=2e-4)
    with av.open(str(out.path)) as c:
        assert c.streams.video[0].codec_context.pix_fmt == "yuv420p"
    assert not list(tmp_path.glob(".*partial"))


def test_people_are_blurred_in_every_frame(bus_clip, tmp_path: Path) -> None:
    """bus.jpg moving 1 px a frame across a grey canvas for 1.5 s, detections every 10 frames: in each
    frame of the annotated video the people's heads and torsos have lost their detail (Laplacian variance
    ≤ 15 % of the source's), whichever frame it is. (HOG misses a person the frame's edge cuts: see
    pipeline.privacy; here nobody is cut.)"""
    n = bus_clip.frames
    ov = Overlay(np.arange(n) / bus_clip.fps, [], [], np.zeros((n, 0, 2)), np.zeros((n, 0), bool))
    out = write_annotated(
        bus_clip.path, ov, tmp_path / "a.mp4", Redactor(), privacy_every_s=0.5, max_width_px=2000
    )
    assert out.privacy_frames == 4  # frames 0, 10, 20 and the last
    pairs = zip(iter_frames(bus_clip.path, color=True), iter_frames(out.path, color=True), strict=True)
    for src, dst in pairs:
        for x, y, ratio in people_blurred(src.bgr, dst.bgr, bus_clip.people(src.index)):
            assert ratio <= 0.15, (src.index, (x, y), ratio)
