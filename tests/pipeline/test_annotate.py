"""The annotated video: decodable H.264 with the clip's frame times, overlays drawn, people blurred in
every frame (bus.jpg made into a panning clip), and the region schedule covering a moving person."""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from pipeline.analysis import analyze
from pipeline.annotate import Overlay, draw_overlay, overlay_from_result, write_annotated
from pipeline.privacy import Redactor, RegionSchedule, detect_every
from pipeline.video import iter_frames, probe

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"
BUS = DATA / "bus.jpg"
PEOPLE = [(671, 380, 139, 498), (51, 396, 197, 507), (222, 406, 123, 452)]  # bus.jpg's, x y w h px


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
    out = write_annotated(clip, ov, tmp_path / "annotated.mp4", Redactor(), max_width_px=480)
    info, src = probe(out.path), probe(clip)
    assert info.codec == "h264" and (info.width, info.height) == (480, 270) == (out.width, out.height)
    assert info.frames == src.frames == out.frames
    t_out = np.array([f.t_s for f in iter_frames(out.path)])
    assert np.allclose(t_out, result.t_s, atol=2e-4)
    with av.open(str(out.path)) as c:
        assert c.streams.video[0].codec_context.pix_fmt == "yuv420p"
    assert not list(tmp_path.glob(".*partial"))


@pytest.mark.skipif(not BUS.is_file(), reason=f"real test data absent: {BUS} (see ../shared/data/README.md)")
def test_people_are_blurred_in_every_frame(tmp_path: Path) -> None:
    """bus.jpg moving 1 px a frame across a grey canvas for 1.5 s, detections every 10 frames: in each
    frame of the annotated video the people's regions have lost their detail (Laplacian variance ≤ 15 %
    of the source's), whichever frame it is. (HOG misses a person the frame's edge cuts: pipeline.privacy.)"""
    bus = cv2.imread(str(BUS))
    fps, n, W, H, X0, Y0 = 20, 30, 930, 1140, 40, 30
    clip = tmp_path / "bus.mp4"
    with av.open(str(clip), "w") as c:
        s = c.add_stream("libx264", rate=Fraction(fps))
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        s.options = {"crf": "18"}
        for k in range(n):
            img = np.full((H, W, 3), 128, np.uint8)
            img[Y0 : Y0 + bus.shape[0], X0 + k : X0 + k + bus.shape[1]] = bus
            for p in s.encode(av.VideoFrame.from_ndarray(img, format="bgr24")):
                c.mux(p)
        for p in s.encode(None):
            c.mux(p)
    t = np.arange(n) / fps
    ov = Overlay(t, [], [], np.zeros((n, 0, 2)), np.zeros((n, 0), bool))
    out = write_annotated(clip, ov, tmp_path / "a.mp4", Redactor(), privacy_every_s=0.5, max_width_px=2000)
    lap = lambda img: cv2.Laplacian(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), cv2.CV_64F)  # noqa: E731
    for src, dst in zip(iter_frames(clip, color=True), iter_frames(out.path, color=True), strict=True):
        k = src.index
        ls, ld = lap(src.bgr), lap(dst.bgr)
        for x, y, bw, bh in PEOPLE:
            x, y = x + X0 + k, y + Y0  # the person in this frame
            x0, x1 = x + bw // 4, x + 3 * bw // 4  # the person's core
            y0, y1 = y + bh // 8, y + bh // 2  # head and torso
            assert ld[y0:y1, x0:x1].var() <= 0.15 * ls[y0:y1, x0:x1].var(), (k, (x, y))
