"""Video input: probe a clip's metadata and decode it frame by frame (PyAV).

Conventions
-----------
- Frames are numbered from 0, the first decoded frame, in presentation order.
- ``t_s`` is the frame's presentation time (pts × time_base) minus that of the first decoded frame, in
  seconds: exact for variable-frame-rate phone clips, never ``index / fps``.
- Frames are delivered upright: the stream's rotation metadata (display matrix) is applied, and
  ``width``/``height`` are those of the upright frames. ``rotation`` is the clockwise angle in degrees
  (0, 90, 180 or 270) by which the stored frames were turned to make them upright: 90 for a portrait
  phone clip (the convention of the old ``rotate`` tag, of Android and of MediaInfo). Mirroring in the
  display matrix is ignored.
- ``gray`` is the luma plane Y' as coded (no range expansion: 16..235 for limited-range video), taken
  straight from the decoder's plane for 8-bit YUV formats and scaled to 8 bits for 10/12-bit ones
  (HDR/HLG clips); other formats are converted by swscale.

Every problem with the file raises :class:`~pipeline.errors.VideoError` with one line naming the file.
"""

from __future__ import annotations

import itertools
import os
import statistics
from collections.abc import Generator
from dataclasses import asdict, dataclass
from fractions import Fraction
from typing import Any

import av
import numpy as np

from pipeline.errors import VideoError

__all__ = ["Frame", "VideoInfo", "iter_frames", "probe", "read_frame"]

# fmt: off
# Formats whose plane 0 is 8-bit luma, one byte per pixel.
_Y8_FORMATS = frozenset({
    "gray", "yuv420p", "yuvj420p", "yuv422p", "yuvj422p", "yuv444p", "yuvj444p", "yuv440p", "yuvj440p",
    "yuv411p", "yuvj411p", "yuv410p", "yuva420p", "yuva422p", "yuva444p", "nv12", "nv21", "nv16", "nv61",
    "nv24", "nv42",
})
# Little-endian high-bit-depth formats with luma in plane 0 as uint16: name -> right shift to 8 bits.
# p010/p012/p016 keep their samples in the high bits of each 16-bit word.
_Y16_FORMATS = {
    **{f"{base}{bits}le": bits - 8
       for base in ("gray", "yuv420p", "yuv422p", "yuv444p", "yuv440p", "yuva420p", "yuva422p", "yuva444p")
       for bits in (9, 10, 12, 14, 16)},
    "p010le": 8, "p012le": 8, "p016le": 8, "p210le": 8, "p216le": 8, "p410le": 8, "p416le": 8,
}
# fmt: on
# Container signatures of ISO base media (MP4/MOV): a file that has one but does not open lost its index.
_ISO_BOXES = (b"ftyp", b"wide", b"mdat", b"free", b"skip", b"moov")


@dataclass(frozen=True)
class VideoInfo:
    """A clip's metadata, as reported in ``result.json`` (CONTRACT §3) and by the API (§4).

    width, height: pixels of the upright frames (after rotation).
    fps: the median frame rate, frames per second (1 / the median interval between presentation times).
    frames: the number of frames :func:`iter_frames` yields.
    duration_s: seconds, ``t_s`` of the last frame plus one median frame interval.
    codec: FFmpeg's codec name (``"h264"``, ``"hevc"``, ...).
    rotation: clockwise degrees applied to make the stored frames upright: 0, 90, 180 or 270.
    """

    width: int
    height: int
    fps: float
    frames: int
    duration_s: float
    codec: str
    rotation: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready ``{width, height, fps, frames, duration_s, codec, rotation}``."""
        return asdict(self)


@dataclass
class Frame:
    """One decoded, upright frame.

    index: 0-based position in presentation order. t_s: seconds since the first frame's presentation.
    gray: (H, W) uint8 C-contiguous luma. bgr: (H, W, 3) uint8 BGR, or None unless asked for.
    """

    index: int
    t_s: float
    gray: np.ndarray
    bgr: np.ndarray | None = None


def probe(path: str | os.PathLike[str]) -> VideoInfo:
    """Read a clip's metadata by demuxing its packets; only the first frame is decoded.

    Raises VideoError for a missing, empty, unreadable, truncated or undecodable file, one without a
    video stream, or one with no frames.
    """
    name, size = _check_file(path)
    with _open(name) as container:
        stream = _video_stream(container, name)
        _check_index_in_file(stream, size, name)
        first = None
        n_packets = 0  # every packet with data, as in the container's sample count
        pts: list[int] = []  # presentation timestamps of the frames that will be shown
        try:
            for packet in container.demux(stream):
                if packet.size == 0:  # the flush packet at the end
                    continue
                n_packets += 1
                _check_packet_in_file(packet, size, name)
                if packet.is_discard:  # dropped by the decoder (edit lists)
                    continue
                ts = packet.pts if packet.pts is not None else packet.dts
                pts.append(ts if ts is not None else len(pts))
                if first is None:
                    first = next(iter(stream.decode(packet)), None)
            if first is None and pts:
                first = next(iter(stream.decode(None)), None)
        except av.FFmpegError as err:
            raise VideoError(
                f"{name}: corrupt or truncated clip: {_av_reason(err)} (after {n_packets} frames)"
            ) from err
        if not pts:
            raise VideoError(f"{name}: the video stream has no frames")
        if first is None:
            raise VideoError(f"{name}: the video stream does not decode (no frame out of {len(pts)} packets)")
        expected = stream.frames or 0
        if expected and n_packets < expected:
            raise VideoError(f"{name}: truncated clip: {n_packets} of its {expected} frames are in the file")
        pts.sort()
        tb = stream.time_base or Fraction(1, 1)
        span = float((pts[-1] - pts[0]) * tb)
        _check_duration(
            _declared_duration(container, stream), float(pts[0] * tb), float(pts[-1] * tb), len(pts), name
        )
        fps = _median_rate(pts, tb)
        if fps <= 0:
            rate = stream.average_rate or stream.guessed_rate or stream.base_rate
            fps = float(rate) if rate else 0.0
        rotation = _rotation_cw(first)
        w, h = (first.height, first.width) if rotation in (90, 270) else (first.width, first.height)
        return VideoInfo(
            width=w,
            height=h,
            fps=fps,
            frames=len(pts),
            duration_s=span + (1.0 / fps if fps > 0 else 0.0),
            codec=stream.codec_context.name,
            rotation=rotation,
        )


def iter_frames(
    path: str | os.PathLike[str], *, color: bool = False, threads: bool = True
) -> Generator[Frame, None, None]:
    """Decode a clip frame by frame, upright, in presentation order; never holds the whole clip.

    color: also give ``bgr`` (costs a colour conversion per frame). threads: let FFmpeg decode with
    frame and slice threads. The file is opened (and its errors raised) at the call; decoding errors
    are raised as VideoError while iterating, including a clip that ends before its last frame.
    """
    name, size = _check_file(path)
    container = _open(name)
    try:
        stream = _video_stream(container, name)
        _check_index_in_file(stream, size, name)
        if threads:
            stream.thread_type = "AUTO"
        else:
            stream.thread_count = 1
    except BaseException:
        container.close()
        raise
    return _frames(container, stream, name, size, color)


def read_frame(path: str | os.PathLike[str], index: int, *, color: bool = True) -> Frame:
    """Frame number ``index`` (0-based, upright), decoding from the start (exact with any frame rate)."""
    if index < 0:
        raise ValueError(f"frame index must be >= 0, got {index}")
    frames = iter_frames(path, color=color)
    count = 0
    try:
        for frame in frames:
            if frame.index == index:
                return frame
            count += 1
    finally:
        frames.close()
    raise VideoError(f"{os.fspath(path)}: no frame {index}: the clip has {count} frames")


def _frames(container: Any, stream: Any, name: str, size: int, color: bool) -> Generator[Frame, None, None]:
    tb = stream.time_base or Fraction(1, 1)
    expected = stream.frames or 0
    index = 0
    n_packets = 0
    n_shown = 0  # packets whose frame the decoder will output
    pts0: int | None = None
    pts_last = 0
    k = 0  # quarter turns counter-clockwise (np.rot90) that make a frame upright
    rate = stream.average_rate or stream.guessed_rate
    declared = _declared_duration(container, stream)  # read now: the container is closed at the end
    try:
        for packet in container.demux(stream):
            if packet.size:
                n_packets += 1
                _check_packet_in_file(packet, size, name)
                n_shown += not packet.is_discard
            for vf in stream.decode(packet):
                if index == 0:
                    k = (-_rotation_cw(vf) // 90) % 4
                ts = vf.pts if vf.pts is not None else vf.best_effort_timestamp
                if ts is not None:
                    if pts0 is None:
                        pts0 = ts
                    pts_last = ts
                    t_s = float((ts - pts0) * tb)
                else:
                    t_s = index / float(rate) if rate else 0.0
                gray = _upright(*_gray(vf), k=k)
                bgr = None
                if color:
                    bgr = _upright(vf.to_ndarray(format="bgr24"), vf.format.name == "bgr24", k)
                yield Frame(index=index, t_s=t_s, gray=gray, bgr=bgr)
                index += 1
    except av.FFmpegError as err:
        raise VideoError(f"{name}: corrupt or truncated clip: {_av_reason(err)} (at frame {index})") from err
    finally:
        container.close()
    if n_packets == 0:
        raise VideoError(f"{name}: the video stream has no frames")
    if expected and n_packets < expected:
        raise VideoError(f"{name}: truncated clip: {n_packets} of its {expected} frames are in the file")
    if index < n_shown:
        raise VideoError(f"{name}: corrupt clip: only {index} of its {n_shown} frames decode")
    if pts0 is not None:
        _check_duration(declared, float(pts0 * tb), float(pts_last * tb), index, name)


def _gray(vf: av.VideoFrame) -> tuple[np.ndarray, bool]:
    """(H, W) uint8 luma of a decoded frame, and whether it is a view of the decoder's buffer."""
    fmt = vf.format.name
    w, h = vf.width, vf.height
    plane = vf.planes[0]
    if fmt in _Y8_FORMATS and plane.line_size > 0:
        rows = np.frombuffer(plane, np.uint8)[: plane.line_size * h].reshape(h, plane.line_size)
        return rows[:, :w], True
    shift = _Y16_FORMATS.get(fmt)
    if shift is not None and plane.line_size > 0:
        stride = plane.line_size // 2
        rows = np.frombuffer(plane, "<u2")[: stride * h].reshape(h, stride)[:, :w]
        # round to nearest, and clip: 16-bit samples near 65535 would overflow after rounding
        y = (rows.astype(np.uint32) + (1 << (shift - 1))) >> shift
        return np.minimum(y, 255).astype(np.uint8), False
    return vf.to_ndarray(format="gray"), fmt == "gray"


def _upright(img: np.ndarray, borrowed: bool, k: int) -> np.ndarray:
    """Turn ``img`` by ``k`` quarter turns counter-clockwise; an owned C-contiguous array.

    A view of the decoder's buffer is always copied: the decoder keeps reference frames in it.
    """
    out = np.rot90(img, k) if k else img
    if borrowed or not out.flags.c_contiguous:
        return out.copy(order="C")
    return out


def _rotation_cw(vf: av.VideoFrame) -> int:
    """Clockwise display rotation of a decoded frame, snapped to 0/90/180/270.

    PyAV's ``frame.rotation`` (FFmpeg's av_display_rotation_get) is counter-clockwise, in [-180, 180].
    """
    try:
        ccw = float(vf.rotation or 0)
    except (TypeError, ValueError):
        return 0
    if ccw != ccw:  # NaN: a degenerate display matrix
        return 0
    return round(-ccw / 90.0) % 4 * 90


def _check_file(path: str | os.PathLike[str]) -> tuple[str, int]:
    name = os.fspath(path)
    try:
        st = os.stat(name)
    except FileNotFoundError:
        raise VideoError(f"{name}: no such file") from None
    except OSError as err:
        raise VideoError(f"{name}: cannot read the file ({err.strerror or err})") from None
    if os.path.isdir(name):
        raise VideoError(f"{name}: is a directory, not a video file")
    if st.st_size == 0:
        raise VideoError(f"{name}: empty file (0 bytes)")
    if not os.access(name, os.R_OK):
        raise VideoError(f"{name}: cannot read the file (permission denied)")
    return name, st.st_size


def _open(name: str) -> Any:
    try:
        return av.open(name, mode="r")
    except (av.FFmpegError, OSError, UnicodeDecodeError) as err:
        if _looks_like_iso_media(name):
            raise VideoError(
                f"{name}: truncated clip: the MP4/MOV index (moov atom) is missing or damaged, "
                f"was the file cut short?"
            ) from err
        raise VideoError(f"{name}: not a video file ({_av_reason(err)})") from err


def _video_stream(container: Any, name: str) -> Any:
    if not container.streams.video:
        kinds = sorted({s.type for s in container.streams})
        have = f" (it has only {', '.join(kinds)})" if kinds else ""
        raise VideoError(f"{name}: no video stream{have}")
    stream = container.streams.video[0]
    if stream.codec_context is None:
        codec = getattr(getattr(stream, "codec", None), "name", "unknown")
        raise VideoError(f"{name}: no decoder for the video codec {codec!r}")
    return stream


def _check_index_in_file(stream: Any, size: int, name: str) -> None:
    """The container's sample index (MP4/MOV) must not point past the end of the file.

    A +faststart MP4 cut short keeps its index at the front; its demuxer hands out the last packet
    short, without an error, so the index is the only witness.
    """
    end = max((e.pos + e.size for e in stream.index_entries if e.pos >= 0), default=0)
    if end > size:
        raise VideoError(
            f"{name}: truncated clip: the file ends at byte {size} but its frames run to "
            f"byte {end}; was it cut short?"
        )


def _check_packet_in_file(packet: Any, size: int, name: str) -> None:
    pos = packet.pos
    if pos is not None and pos >= 0 and pos + packet.size > size:
        raise VideoError(f"{name}: truncated clip: frame data runs past the end of the file ({size} bytes)")


def _median_rate(sorted_pts: list[int], tb: Fraction) -> float:
    """Frames per second from the median interval between presentation times (0.0 if undefined).

    The intervals within one timestamp tick of the median are averaged, so that a 30 fps clip with
    millisecond timestamps (33, 33, 34, ...) gives 30.0, not 1 / 0.033.
    """
    intervals = [b - a for a, b in itertools.pairwise(sorted_pts) if b > a]
    if not intervals:
        return 0.0
    med = statistics.median(intervals)
    near = [d for d in intervals if abs(d - med) <= 1]
    return float(1 / (Fraction(sum(near), len(near)) * tb))


def _declared_duration(container: Any, stream: Any) -> float | None:
    """Seconds of video the header declares: the video stream's duration, or the container's when the
    video is its only stream (an audio track may be longer)."""
    tb = stream.time_base
    if stream.duration and tb:
        return float(stream.duration * tb)
    if "DURATION" in stream.metadata:  # Matroska's per-track tag
        return _parse_hms(stream.metadata["DURATION"])
    if len(container.streams) == 1 and container.duration:
        return container.duration / av.time_base
    return None


def _check_duration(declared: float | None, first_s: float, last_s: float, count: int, name: str) -> None:
    """Flag a clip whose frames stop well before the duration its header declares.

    Containers without a frame count (Matroska, WebM) only reveal a cut this way. ``first_s``,
    ``last_s``: presentation times of the first and last frames. Headers count the duration from 0
    or from the first frame; the more lenient reading is taken.
    """
    if not declared or count < 2:
        return
    step = (last_s - first_s) / (count - 1)
    covered = max(last_s, last_s - first_s) + step
    if covered + step < 0.95 * declared - step:
        raise VideoError(
            f"{name}: truncated clip: its frames stop at {covered:.2f} s "
            f"of the {declared:.2f} s the file declares"
        )


def _parse_hms(text: str) -> float | None:
    try:
        h, m, s = text.strip().split(":")
        return int(h) * 3600 + int(m) * 60 + float(s)
    except ValueError:
        return None


def _looks_like_iso_media(name: str) -> bool:
    try:
        with open(name, "rb") as f:
            head = f.read(8)
    except OSError:
        return False
    return len(head) == 8 and head[4:8] in _ISO_BOXES


def _av_reason(err: BaseException) -> str:
    """One-line reason from an av/OS error, without the file name FFmpeg appends."""
    strerror = getattr(err, "strerror", None)
    text = str(strerror) if strerror else str(err)
    return " ".join(text.split()) or type(err).__name__
