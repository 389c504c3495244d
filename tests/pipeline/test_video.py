"""pipeline.video: probe metadata, exact timestamps, fast and correct gray, rotation, bad files."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from pipeline.errors import VideoError
from pipeline.video import Frame, VideoInfo, iter_frames, probe, read_frame

# ----------------------------------------------------------------------------------------------
# A tiny clip writer (PyAV, frame by frame, explicit pts)


def write_clip(
    path: Path,
    images: Iterable[np.ndarray],
    *,
    pts: Sequence[int] | None = None,
    time_base: Fraction = Fraction(1, 30),
    codec: str = "libx264",
    pix_fmt: str = "yuv420p",
    rotation_ccw: float | None = None,
    faststart: bool = False,
    codec_options: dict[str, str] | None = None,
    hlg: bool = False,
) -> Path:
    """Encode BGR uint8 images; frame i gets ``pts[i]`` (in ``time_base``), default i.

    ``rotation_ccw``: display-matrix rotation in PyAV's convention (counter-clockwise degrees, as read
    back by ``VideoFrame.rotation``). ``hlg``: tag the stream BT.2020 / ARIB STD-B67 (HLG).
    """
    images = list(images)
    h, w = images[0].shape[:2]
    container = av.open(str(path), "w", options={"movflags": "faststart"} if faststart else {})
    stream = container.add_stream(codec, rate=Fraction(1, 1) / time_base, options=codec_options or {})
    stream.width, stream.height, stream.pix_fmt = w, h, pix_fmt
    stream.time_base = time_base
    stream.codec_context.time_base = time_base
    if hlg:
        stream.codec_context.color_primaries = 9  # BT.2020
        stream.codec_context.color_trc = 18  # ARIB STD-B67 (HLG)
        stream.codec_context.colorspace = 9  # BT.2020 non-constant luminance
    if rotation_ccw is not None:
        stream.set_display_rotation(rotation_ccw)
    for i, img in enumerate(images):
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="bgr24")
        frame.pts = pts[i] if pts is not None else i
        frame.time_base = time_base
        for packet in stream.encode(frame):
            container.mux(packet)
    for packet in stream.encode():
        container.mux(packet)
    container.close()
    return path


def textured(n: int, w: int = 160, h: int = 120, seed: int = 0) -> list[np.ndarray]:
    """Smooth random texture drifting one pixel per frame (compresses well, decodes stably)."""
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.integers(0, 256, (h + n, w + n, 3), dtype=np.uint8), (0, 0), 2.0)
    base = cv2.normalize(base, None, 20, 235, cv2.NORM_MINMAX)
    return [np.ascontiguousarray(base[i : i + h, i : i + w]) for i in range(n)]


def decoded_y_planes(path: Path) -> list[np.ndarray]:
    """Reference luma, independently of pipeline.video: PyAV's own yuv420p array, Y rows."""
    with av.open(str(path)) as c:
        return [f.to_ndarray()[: f.height] for f in c.decode(video=0)]


def one_line_naming(err: pytest.ExceptionInfo[VideoError], path: Path) -> str:
    msg = str(err.value)
    assert str(path) in msg
    assert "\n" not in msg and "Traceback" not in msg
    return msg


# ----------------------------------------------------------------------------------------------
# Metadata


@pytest.mark.parametrize(
    ("name", "codec", "expected_codec"),
    [("clip.mp4", "libx264", "h264"), ("clip.mkv", "mpeg4", "mpeg4"), ("clip.mov", "mpeg4", "mpeg4")],
)
def test_probe_metadata(tmp_path: Path, name: str, codec: str, expected_codec: str) -> None:
    path = write_clip(tmp_path / name, textured(45), codec=codec)
    info = probe(path)
    assert isinstance(info, VideoInfo)
    assert (info.width, info.height) == (160, 120)
    assert info.frames == 45
    # Matroska stores milliseconds: 33/34 ms steps still give 30 fps, not 1/0.033
    assert info.fps == pytest.approx(30.0, rel=2e-3)
    assert info.duration_s == pytest.approx(1.5, rel=2e-3)
    assert info.codec == expected_codec
    assert info.rotation == 0
    assert info.to_dict() == {
        "width": 160,
        "height": 120,
        "fps": info.fps,
        "frames": 45,
        "duration_s": info.duration_s,
        "codec": expected_codec,
        "rotation": 0,
    }


def test_probe_mp4_is_exact(tmp_path: Path) -> None:
    info = probe(write_clip(tmp_path / "c.mp4", textured(30)))
    assert info.fps == 30.0
    assert info.duration_s == pytest.approx(1.0, abs=1e-12)


def test_frames_match_probe_and_timestamps_are_exact(tmp_path: Path) -> None:
    path = write_clip(tmp_path / "c.mp4", textured(45))
    frames = list(iter_frames(path))
    assert len(frames) == probe(path).frames == 45
    assert [f.index for f in frames] == list(range(45))
    assert [f.t_s for f in frames] == pytest.approx([i / 30 for i in range(45)], abs=1e-9)
    for f in frames:
        assert isinstance(f, Frame)
        assert f.gray.shape == (120, 160) and f.gray.dtype == np.uint8 and f.gray.flags.c_contiguous
        assert f.bgr is None


@pytest.mark.parametrize("suffix", [".mp4", ".mkv"])
@pytest.mark.parametrize("offset", [0, 500])
def test_variable_frame_rate_timestamps(tmp_path: Path, suffix: str, offset: int) -> None:
    ms = [0, 33, 70, 100, 150, 160, 200, 260, 300, 333, 400, 466]
    path = write_clip(
        tmp_path / f"vfr{suffix}",
        textured(len(ms)),
        pts=[offset + t for t in ms],
        time_base=Fraction(1, 1000),
    )
    frames = list(iter_frames(path))
    assert [f.t_s for f in frames] == pytest.approx([t / 1000 for t in ms], abs=1e-9)
    info = probe(path)
    assert info.frames == len(ms)
    assert info.fps == pytest.approx(25.0)  # the median interval is 40 ms
    assert info.duration_s == pytest.approx(0.466 + 0.040)


def test_color_frames_and_no_threads_agree(tmp_path: Path) -> None:
    path = write_clip(tmp_path / "c.mp4", textured(12))
    a = list(iter_frames(path, color=True))
    b = list(iter_frames(path, threads=False))
    for fa, fb in zip(a, b, strict=True):
        assert fa.bgr is not None and fa.bgr.shape == (120, 160, 3) and fa.bgr.flags.c_contiguous
        np.testing.assert_array_equal(fa.gray, fb.gray)
        assert fa.t_s == fb.t_s


def test_iter_frames_is_lazy_and_closes(tmp_path: Path) -> None:
    path = write_clip(tmp_path / "c.mp4", textured(20))
    it = iter_frames(path)
    first = next(it)
    assert first.index == 0 and first.t_s == 0.0
    it.close()


def test_read_frame(tmp_path: Path) -> None:
    path = write_clip(tmp_path / "c.mp4", textured(10))
    frames = list(iter_frames(path, color=True))
    f7 = read_frame(path, 7)
    assert f7.index == 7 and f7.t_s == pytest.approx(7 / 30)
    np.testing.assert_array_equal(f7.bgr, frames[7].bgr)
    with pytest.raises(VideoError, match="no frame 10"):
        read_frame(path, 10)


# ----------------------------------------------------------------------------------------------
# Gray


def test_gray_is_the_y_plane(tmp_path: Path) -> None:
    # 100 px wide: the decoder pads each row (line_size > width), so the crop matters
    path = write_clip(tmp_path / "c.mp4", textured(6, w=100, h=60))
    ys = decoded_y_planes(path)
    frames = list(iter_frames(path, color=True))
    assert len(frames) == len(ys)
    for f, y in zip(frames, ys, strict=True):
        np.testing.assert_array_equal(f.gray, y)
        # and it is luma: cv2's BT.601 gray of the decoded BGR, in the video's limited range 16..235
        assert f.bgr is not None
        luma = 16 + cv2.cvtColor(f.bgr, cv2.COLOR_BGR2GRAY).astype(np.float64) * 219 / 255
        assert np.abs(f.gray - luma).mean() < 1.5


@pytest.mark.skipif("libx265" not in av.codecs_available, reason="no libx265 encoder")
def test_gray_of_10_bit_hlg(tmp_path: Path) -> None:
    images = textured(4, w=96, h=64)
    path = write_clip(
        tmp_path / "hlg.mp4",
        images,
        codec="libx265",
        pix_fmt="yuv420p10le",
        hlg=True,
        codec_options={"x265-params": "log-level=error"},
    )
    with av.open(str(path)) as c:
        decoded = list(c.decode(video=0))
    assert decoded[0].format.name == "yuv420p10le" and decoded[0].color_trc == 18
    frames = list(iter_frames(path))
    assert len(frames) == 4
    for f, vf, img in zip(frames, decoded, images, strict=True):
        plane = vf.planes[0]
        y10 = np.frombuffer(plane, "<u2").reshape(vf.height, plane.line_size // 2)[:, : vf.width]
        np.testing.assert_array_equal(f.gray, np.minimum((y10.astype(np.int32) + 2) >> 2, 255))
        # the 8-bit luma of what was encoded (limited range), not the low byte of 10-bit samples
        luma = 16 + cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float64) * 219 / 255
        assert np.abs(f.gray - luma).mean() < 3


# ----------------------------------------------------------------------------------------------
# Rotation


def marker_clip(tmp_path: Path, rotation_ccw: float | None) -> Path:
    """64×32 stored frames, black with a white 8×8 block in the stored top-left corner."""
    img = np.zeros((32, 64, 3), np.uint8)
    img[:8, :8] = 255
    return write_clip(tmp_path / f"rot{rotation_ccw}.mp4", [img] * 4, rotation_ccw=rotation_ccw)


def bright_corner(gray: np.ndarray) -> str:
    h, w = gray.shape
    corners = {
        "top-left": gray[:4, :4],
        "top-right": gray[:4, w - 4 :],
        "bottom-left": gray[h - 4 :, :4],
        "bottom-right": gray[h - 4 :, w - 4 :],
    }
    assert sorted(float(c.mean()) for c in corners.values())[-2] < 60  # one bright corner only
    return max(corners, key=lambda k: float(corners[k].mean()))


@pytest.mark.parametrize(
    ("rotation_ccw", "rotation_cw", "shape", "corner"),
    [
        (None, 0, (32, 64), "top-left"),
        (-90, 90, (64, 32), "top-right"),  # a portrait phone clip: 'rotate' 90 shown turned clockwise
        (90, 270, (64, 32), "bottom-left"),
        (180, 180, (32, 64), "bottom-right"),
    ],
)
def test_rotation_is_applied(
    tmp_path: Path, rotation_ccw: float | None, rotation_cw: int, shape: tuple[int, int], corner: str
) -> None:
    path = marker_clip(tmp_path, rotation_ccw)
    info = probe(path)
    assert info.rotation == rotation_cw
    assert (info.height, info.width) == shape
    stored = decoded_y_planes(path)
    frames = list(iter_frames(path, color=True))
    assert len(frames) == info.frames == 4
    for f, y in zip(frames, stored, strict=True):
        assert f.gray.shape == shape and f.gray.flags.c_contiguous
        assert f.bgr is not None and f.bgr.shape == (*shape, 3) and f.bgr.flags.c_contiguous
        assert bright_corner(f.gray) == corner
        assert bright_corner(cv2.cvtColor(f.bgr, cv2.COLOR_BGR2GRAY)) == corner
        np.testing.assert_array_equal(f.gray, np.rot90(y, -rotation_cw // 90))


# ----------------------------------------------------------------------------------------------
# Bad files: one line naming the file, for probe and iter_frames alike


def _both_raise(path: Path, match: str) -> None:
    with pytest.raises(VideoError, match=match) as err:
        probe(path)
    one_line_naming(err, path)
    with pytest.raises(VideoError, match=match) as err:
        list(iter_frames(path))
    one_line_naming(err, path)


def test_missing_file(tmp_path: Path) -> None:
    _both_raise(tmp_path / "nope.mp4", "no such file")


def test_empty_file(tmp_path: Path) -> None:
    path = tmp_path / "empty.mp4"
    path.write_bytes(b"")
    _both_raise(path, r"empty file \(0 bytes\)")


def test_directory(tmp_path: Path) -> None:
    _both_raise(tmp_path, "directory")


def test_text_file_named_mp4(tmp_path: Path) -> None:
    path = tmp_path / "notes.mp4"
    path.write_text("these are my inspection notes, not a video\n" * 20)
    _both_raise(path, "not a video file")


def test_audio_only(tmp_path: Path) -> None:
    path = tmp_path / "sound.m4a"
    with av.open(str(path), "w") as c:
        s = c.add_stream("aac", rate=44100)
        s.layout = "mono"
        frame = av.AudioFrame.from_ndarray(np.zeros((1, 1024), np.float32), format="fltp", layout="mono")
        frame.sample_rate = 44100
        for i in range(20):
            frame.pts = i * 1024
            for p in s.encode(frame):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    _both_raise(path, "no video stream")


def test_zero_frames(tmp_path: Path) -> None:
    # Matroska keeps a video track that never got a frame (MP4 drops it) when an audio track exists
    path = tmp_path / "zero.mkv"
    with av.open(str(path), "w") as c:
        v = c.add_stream("libx264", rate=30)
        v.width, v.height, v.pix_fmt = 64, 48, "yuv420p"
        a = c.add_stream("aac", rate=44100)
        a.layout = "mono"
        frame = av.AudioFrame.from_ndarray(np.zeros((1, 1024), np.float32), format="fltp", layout="mono")
        frame.sample_rate = 44100
        for i in range(10):
            frame.pts = i * 1024
            for p in a.encode(frame):
                c.mux(p)
        for p in a.encode():
            c.mux(p)
    _both_raise(path, "no frames")


def _cut(src: Path, dst: Path, keep: float | None = None, drop_bytes: int = 0) -> Path:
    data = src.read_bytes()
    end = int(len(data) * keep) if keep is not None else len(data) - drop_bytes
    dst.write_bytes(data[:end])
    return dst


def test_truncated_mp4_without_moov(tmp_path: Path) -> None:
    full = write_clip(tmp_path / "full.mp4", textured(60))  # moov at the end: cut, it is gone
    _both_raise(_cut(full, tmp_path / "cut.mp4", keep=0.6), "truncated clip.*moov")


@pytest.mark.parametrize(("keep", "drop_bytes"), [(0.6, 0), (None, 300)])
def test_truncated_faststart_mp4(tmp_path: Path, keep: float | None, drop_bytes: int) -> None:
    full = write_clip(tmp_path / "full.mp4", textured(60), faststart=True)
    assert probe(full).frames == 60
    _both_raise(_cut(full, tmp_path / "cut.mp4", keep, drop_bytes), "truncated clip")


def test_truncated_matroska(tmp_path: Path) -> None:
    full = write_clip(tmp_path / "full.mkv", textured(60))
    _both_raise(_cut(full, tmp_path / "cut.mkv", keep=0.6), "truncated clip")


def test_pathlike_and_str_paths(tmp_path: Path) -> None:
    path = write_clip(tmp_path / "c.mp4", textured(5))
    assert probe(str(path)) == probe(path)
