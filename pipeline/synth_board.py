"""Synthetic checkerboard clips with known intrinsics and distortion, for testing camera calibration.

A planar checkerboard (``board`` = inner corners ``(cols, rows)``, as OpenCV counts them, so
``(cols + 1) × (rows + 1)`` squares of ``square_mm``, on white paper one square wide around it) moves
and tilts through the view of a fixed camera whose lens is the ``camera`` object of CONTRACT §2
(pinhole or fisheye). Each output pixel is rendered by the inverse mapping: its centre is undistorted
with the true lens (:class:`pipeline.camera.Camera`) into a ray, the ray is intersected with the board plane,
and the checker there is box-filtered over the pixel's footprint analytically (each edge's coverage from
its signed distance to the pixel centre in px, through the local Jacobian of the mapping), then a mild
Gaussian blur (optics) and sensor noise. Point supersampling is not used: with n×n samples it quantises an
edge's position to 1/n px (3×3 samples put the corners 0.17 px RMS off, measured), the analytic filter is
exact for straight edges and symmetric about each corner, so the corners are unbiased. Rays are computed
once per clip; per frame only the board's homography changes. Frames are encoded like
:func:`pipeline.synth.render` (H.264, yuv420p, integer
presentation times in a 1/90000 s time base).

Conventions: pixels x right, y down, (0, 0) the centre of the top-left pixel (OpenCV). Board
coordinates are mm in the board's plane, corner (i, j) of the inner grid at (i·square_mm, j·square_mm),
i along ``cols``; camera coordinates are mm, z along the optical axis.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any, NamedTuple

import av
import cv2
import numpy as np

from .camera import Camera
from .errors import InputError
from .synth import TIME_BASE

_BLACK = 28.0
_WHITE = 226.0
_BACKGROUND = 120.0
_GRID_PX = 4
_GRID_MARGIN = 10  # grid cells beyond the frame: the spline prefilter's edge effect decays 0.27× per cell


def default_camera(width: int, height: int, model: str = "pinhole") -> dict[str, Any]:
    """A phone-like lens for a ``width``×``height`` frame as the spec's ``camera`` object: pinhole with the
    ``lens`` scenario's distortion (k1 −0.2, ...) at fx ≈ 0.8·width, or a moderate fisheye at fx ≈ 0.7·width.
    The principal point is a little off centre (as in real phones)."""
    cx, cy = 0.5 * (width - 1) + 0.012 * width, 0.5 * (height - 1) - 0.009 * height
    if model == "fisheye":
        f = 0.7 * width
        return {"model": "fisheye", "fx": f, "fy": f * 1.002, "cx": cx, "cy": cy,
                "dist": [0.06, -0.04, 0.02, -0.005]}
    if model != "pinhole":
        raise InputError(f"camera model must be 'pinhole' or 'fisheye', got {model!r}")
    f = 0.8 * width
    return {"model": "pinhole", "fx": f, "fy": f * 1.002, "cx": cx, "cy": cy, "skew": 0.0,
            "dist": [-0.2, 0.05, 5e-4, -3e-4, 0.0]}


@dataclass(frozen=True)
class BoardConfig:
    """One synthetic checkerboard clip; deterministic for ``seed``.

    width, height: frame size, px (even). fps: frame rate, Hz. duration_s: clip length, s.
    board: inner corners (cols, rows). square_mm: side of one square, mm.
    camera: the true lens (the spec's ``camera`` object); None: :func:`default_camera` (pinhole).
    board_fraction: the board's paper width as a fraction of the frame width at its mean distance.
    sweep: how far towards the frame's edges and corners the board goes, 0 (centre) to 1 (its image
        ``edge_margin`` inside the frame).
    quiet_zone_squares: white paper beyond the outer squares kept in view, squares (the rest of the paper
        may leave the frame: the outer inner corners then come within ~1.3 squares of the frame's edge).
    edge_margin: the board's image stays this fraction of the frame inside its edges.
    tilt_deg: peak tilt of the board about its two in-plane axes, degrees; roll_deg: peak in-plane roll.
    blur_px: Gaussian blur σ, px.
    noise_sigma: sensor noise σ, DN (8-bit). crf, preset: libx264 quality and speed.
    """

    width: int = 640
    height: int = 480
    fps: float = 30.0
    duration_s: float = 3.0
    seed: int = 0
    board: tuple[int, int] = (9, 6)
    square_mm: float = 25.0
    camera: dict[str, Any] | None = None
    board_fraction: float = 0.38
    sweep: float = 1.0
    quiet_zone_squares: float = 0.25
    edge_margin: float = 0.004
    tilt_deg: float = 38.0
    roll_deg: float = 20.0
    blur_px: float = 1.0
    noise_sigma: float = 1.5
    crf: int = 12
    preset: str = "superfast"

    def __post_init__(self) -> None:
        if self.width < 64 or self.height < 64 or self.width % 2 or self.height % 2:
            raise InputError(f"width and height must be even and ≥ 64 px, got {self.width}×{self.height}")
        if not self.duration_s * self.fps >= 2:
            raise InputError(f"duration_s must hold at least 2 frames, got {self.duration_s} s")
        if min(self.board) < 2:
            raise InputError(f"board must have at least 2×2 inner corners, got {self.board}")

    def true_camera(self) -> dict[str, Any]:
        """The lens the clip is rendered with (the spec's ``camera`` object)."""
        return dict(self.camera) if self.camera is not None else default_camera(self.width, self.height)


def board_corners_mm(board: tuple[int, int], square_mm: float) -> np.ndarray:
    """The inner corners in board mm, OpenCV's order (i along cols fastest); shape (cols·rows, 3), z = 0."""
    cols, rows = board
    g = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float64) * square_mm
    return np.c_[g, np.zeros(len(g))]


def _rot(rx: float, ry: float, rz: float) -> np.ndarray:
    """R = Rz·Ry·Rx (rad)."""
    return cv2.Rodrigues(np.array([0.0, 0.0, rz]))[0] @ cv2.Rodrigues(np.array([0.0, ry, 0.0]))[0] @ (
        cv2.Rodrigues(np.array([rx, 0.0, 0.0]))[0]
    )


# The board's tour: (direction of its centre from the frame centre, tilt about x and y as fractions of
# tilt_deg, roll as a fraction of roll_deg, distance factor). The distortion is largest, and least
# constrained, at the frame's corners, so each corner is visited three times (facing the camera, tilted
# two ways, near and far) and each edge once; the centre opens and closes the tour tilted both ways. In
# between, poses are interpolated smoothly.
def _build_tour() -> tuple[tuple[tuple[float, float], tuple[float, float], float, float], ...]:
    tour = [((0.0, 0.0), (0.0, 0.0), 0.0, 1.0)]
    for i, (dx, dy) in enumerate(((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0))):
        tour += [((dx, dy), (0.3 * dy, -0.3 * dx), 0.0, 1.0),
                 ((dx, dy), (-0.8 * dy, 0.5 * dx), 0.5, 1.2),
                 ((dx, dy), (0.6, -0.8 * dx * dy), -0.5, 0.85),
                 ((0.0, dy) if i % 2 else (dx, 0.0), (-1.0, 0.0) if i % 2 else (0.0, 1.0), 0.3, 0.95)]
    tour += [((0.0, 0.0), (-0.7, -0.7), 1.0, 1.15), ((0.0, 0.0), (0.7, -0.7), -1.0, 0.8)]
    return tuple(tour)


_TOUR = _build_tour()


def _tour_pose(cam: Camera, cfg: BoardConfig, direction: tuple[float, float], tilt: tuple[float, float],
               roll: float, dist: float, z_mean: float) -> np.ndarray:
    """One keyframe as (rx, ry, rz rad, centre x, y, z mm): the board's centre pushed along ``direction``
    as far as its image (``quiet_zone_squares`` of paper around the squares) stays ``edge_margin`` inside
    the frame (bisection on the distorted outline); towards a corner it then slides along the edge it
    touched, into the corner."""
    cols, rows = cfg.board
    s = cfg.square_mm
    rx, ry = math.radians(cfg.tilt_deg) * tilt[0], math.radians(cfg.tilt_deg) * tilt[1]
    rz = math.radians(cfg.roll_deg) * roll
    R = _rot(rx, ry, rz)
    z = z_mean * dist
    e = cfg.quiet_zone_squares * s  # white paper kept in view beyond the outer squares
    paper = np.array([[-s - e, -s - e, 0], [cols * s + e, -s - e, 0], [cols * s + e, rows * s + e, 0],
                      [-s - e, rows * s + e, 0]], np.float64)
    edge = np.linspace(0, 1, 9)[:, None]
    outline = np.concatenate([paper[i] + edge * (paper[(i + 1) % 4] - paper[i]) for i in range(4)])
    centre = np.array([0.5 * (cols - 1) * s, 0.5 * (rows - 1) * s, 0.0])
    margin = cfg.edge_margin * np.array([cfg.width, cfg.height])

    # direction in units of the half frame: (±1, ±1) aims at the frame's corners
    ax, ay = direction[0] * 0.5 * cfg.width / cam.K[0, 0], direction[1] * 0.5 * cfg.height / cam.K[1, 1]

    def inside(bx: float, by: float) -> bool:
        c = np.array([bx * ax * z, by * ay * z, z])
        cam_pts = (outline - centre) @ R.T + c
        if np.any(cam_pts[:, 2] <= 0):
            return False
        ideal = cam_pts[:, :2] / cam_pts[:, 2:3] @ cam.K[:2, :2].T + cam.K[:2, 2]
        img = cam.distort_px(ideal)
        far = np.array([cfg.width - 1, cfg.height - 1]) - margin
        return bool(np.all(img >= margin) and np.all(img <= far))

    def push(ok, lo: float = 0.0, hi: float = 2.0) -> float:
        """The largest factor in [lo, hi) for which ``ok`` holds (bisection; ``ok(lo)`` holds)."""
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ok(mid) else (lo, mid)
        return lo

    bx = by = 0.0
    if direction != (0.0, 0.0) and inside(0.0, 0.0):
        bx = by = push(lambda a: inside(a, a))
        if ax and ay:  # into the corner: slide along the edge the board touched first
            bx = push(lambda a: inside(a, by), bx, 4.0)
            by = push(lambda a: inside(bx, a), by, 4.0)
    bx, by = cfg.sweep * bx, cfg.sweep * by
    return np.array([rx, ry, rz, bx * ax * z, by * ay * z, z])


def board_poses(cfg: BoardConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frame times (s, (T,)) and the board's pose per frame: R (T, 3, 3), t (T, 3) mm, such that a board
    point P (mm, z = 0) is at R·P + t in camera coordinates.

    The board tours the frame (:data:`_TOUR`: corners, edges, centre, tilted up to ``tilt_deg`` about
    both in-plane axes and rolled up to ``roll_deg``), each keyframe pushed out until the board's image
    is ``sweep`` of the way to ``edge_margin`` from the frame's edge; between keyframes the angles and the
    centre are interpolated with a smooth (cosine) ease. ``seed`` rotates where in the tour the clip starts.
    """
    cam = Camera.from_spec(cfg.true_camera())
    cols, _ = cfg.board
    paper_w = (cols + 3) * cfg.square_mm
    z_mean = cam.K[0, 0] * paper_w / (cfg.board_fraction * cfg.width)
    keys = np.stack([_tour_pose(cam, cfg, d, tl, r, f, z_mean) for d, tl, r, f in _TOUR])
    keys = np.roll(keys, -(cfg.seed % len(keys)), axis=0)
    n = max(2, math.floor(cfg.duration_s * cfg.fps - 1e-9) + 1)
    t = np.arange(n) / cfg.fps
    pos = t / max(t[-1], 1e-9) * (len(keys) - 1)
    i0 = np.minimum(np.floor(pos).astype(int), len(keys) - 2)
    w = pos - i0
    w = (0.5 - 0.5 * np.cos(np.pi * w))[:, None]
    p = keys[i0] * (1 - w) + keys[i0 + 1] * w
    R = np.stack([_rot(a, b, c) for a, b, c in p[:, :3]])
    centre = np.array([0.5 * (cols - 1) * cfg.square_mm, 0.5 * (cfg.board[1] - 1) * cfg.square_mm, 0.0])
    tt = p[:, 3:] - np.einsum("kij,j->ki", R, centre)
    return t, R, tt


class _Rays:
    """Normalised undistorted coordinates (x/z, y/z) of every pixel centre (height, width), once per clip.

    The lens is inverted exactly (``Camera.undistort_px``) on a grid every ``_GRID_PX`` px and
    interpolated in between by cubic splines (the map is smooth: the interpolation error is far below
    1e-4 px); samples whose ray does not re-project onto their pixel are marked invalid (NaN).
    """

    def __init__(self, cfg: BoardConfig, cam: Camera):
        from scipy.ndimage import map_coordinates

        g = _GRID_PX
        m = _GRID_MARGIN * g
        gx = np.arange(-m, cfg.width + m + 1, g, dtype=np.float64) - 0.5
        gy = np.arange(-m, cfg.height + m + 1, g, dtype=np.float64) - 0.5
        u, v = np.meshgrid(gx, gy)
        pix = np.stack([u, v], -1)
        ideal = cam.undistort_px(pix)
        back = cam.distort_px(ideal)
        ok = np.isfinite(ideal).all(axis=-1) & (np.linalg.norm(back - pix, axis=-1) < 1e-4)
        self.grid_back_error_px = float(np.nanmax(np.linalg.norm(back - pix, axis=-1)))
        Kinv = np.linalg.inv(cam.K)
        n = np.concatenate([ideal, np.ones((*ideal.shape[:2], 1))], axis=-1) @ Kinv.T
        coords = np.stack(np.meshgrid((np.arange(cfg.height) - gy[0]) / g, (np.arange(cfg.width) - gx[0]) / g,
                                      indexing="ij")).reshape(2, -1)
        bad = (map_coordinates((~ok).astype(np.float64), coords, order=1) > 0).reshape(cfg.height, cfg.width)
        self.x = map_coordinates(np.nan_to_num(n[..., 0]), coords, order=3, mode="nearest")
        self.y = map_coordinates(np.nan_to_num(n[..., 1]), coords, order=3, mode="nearest")
        self.x = self.x.reshape(cfg.height, cfg.width)
        self.y = self.y.reshape(cfg.height, cfg.width)
        self.x[bad] = np.nan
        self.y[bad] = np.nan


def _square_wave(q: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(−1)^floor(q) box-filtered over a width ``w`` (in units of q) centred on q: ramps linearly through 0
    across each integer over ±w/2 (exact for a straight edge filtered along its normal)."""
    f = q - np.floor(q)
    delta = np.minimum(f, 1.0 - f)
    sign = 1.0 - 2.0 * (np.floor(q) % 2)
    return sign * np.minimum(1.0, 2.0 * delta / np.maximum(w, 1e-9))


def _window(q: np.ndarray, w: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Box-filtered indicator of lo ≤ q ≤ hi (same filter as :func:`_square_wave`)."""
    half = 0.5 * np.maximum(w, 1e-9)
    return np.clip((q - lo) / (2 * half) + 0.5, 0, 1) * np.clip((hi - q) / (2 * half) + 0.5, 0, 1)


def _board_image(cfg: BoardConfig, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Grey levels (float64) of the board seen at board coordinates X, Y (mm) per pixel (height, width):
    each coordinate is filtered over the pixel's footprint, |∇X|·1 px (np.gradient over the pixel grid)."""
    cols, rows = cfg.board
    s = cfg.square_mm
    qx, qy = X / s, Y / s
    wx = np.hypot(*np.gradient(qx))
    wy = np.hypot(*np.gradient(qy))
    checker = _square_wave(qx, wx) * _square_wave(qy, wy)  # +1 where black: square (0, 0) at q ∈ [−1, 0)
    on_board = _window(qx, wx, -1.0, cols) * _window(qy, wy, -1.0, rows)
    on_paper = _window(qx, wx, -2.0, cols + 1.0) * _window(qy, wy, -2.0, rows + 1.0)
    black = on_board * 0.5 * (1.0 + checker)
    paper = _WHITE - (_WHITE - _BLACK) * black
    return _BACKGROUND + on_paper * (paper - _BACKGROUND)


def render_board_frame(cfg: BoardConfig, rays: _Rays, R: np.ndarray, t: np.ndarray,
                       rng: np.random.Generator) -> np.ndarray:
    """One frame, gray uint8 (height, width): the board seen with pose (R, t) (board mm → camera mm)."""
    Hi = np.linalg.inv(np.c_[R[:, 0], R[:, 1], t])  # camera ray → board (X, Y, 1)
    x, y = rays.x, rays.y
    den = Hi[2, 0] * x + Hi[2, 1] * y + Hi[2, 2]
    front = den > 1e-9
    inv = 1.0 / np.where(front, den, 1.0)
    X = (Hi[0, 0] * x + Hi[0, 1] * y + Hi[0, 2]) * inv
    Y = (Hi[1, 0] * x + Hi[1, 1] * y + Hi[1, 2]) * inv
    far = ~front | ~np.isfinite(X) | ~np.isfinite(Y)
    X[far] = -1e6
    Y[far] = -1e6
    img = _board_image(cfg, X, Y).astype(np.float32)
    img[np.isnan(x)] = 0.0
    if cfg.blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), cfg.blur_px)
    if cfg.noise_sigma > 0:
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(cfg.noise_sigma)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


class BoardOutput(NamedTuple):
    """Paths that :func:`render_board` wrote: the clip, the true lens (``camera.json``, the spec's
    ``camera`` object) and the board's true poses (``poses.json``: t_s, rvec, tvec_mm per frame)."""

    clip: Path
    camera: Path
    poses: Path


def render_board(cfg: BoardConfig, out_dir: str | Path) -> BoardOutput:
    """Render the clip of ``cfg`` into ``out_dir``: ``clip.mp4``, ``camera.json``, ``poses.json``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cam_spec = cfg.true_camera()
    cam = Camera.from_spec(cam_spec)
    rays = _Rays(cfg, cam)
    t_s, R, t = board_poses(cfg)
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 3]))
    paths = BoardOutput(out / "clip.mp4", out / "camera.json", out / "poses.json")
    paths.camera.write_text(json.dumps(cam_spec, indent=2) + "\n")
    poses = [
        {"t_s": float(tk), "rvec": cv2.Rodrigues(Rk)[0].ravel().tolist(), "tvec_mm": tv.tolist()}
        for tk, Rk, tv in zip(t_s, R, t, strict=True)
    ]
    paths.poses.write_text(json.dumps({"board": list(cfg.board), "square_mm": cfg.square_mm,
                                       "poses": poses}) + "\n")
    tick = 1.0 / float(TIME_BASE)
    container = av.open(str(paths.clip), mode="w")
    try:
        stream = container.add_stream("libx264", rate=Fraction(cfg.fps).limit_denominator(1001))
        stream.width, stream.height, stream.pix_fmt = cfg.width, cfg.height, "yuv420p"
        stream.time_base = TIME_BASE
        stream.codec_context.time_base = TIME_BASE
        stream.options = {"crf": str(cfg.crf), "preset": cfg.preset, "x264-params": "mbtree=0:aq-mode=0"}
        chroma = np.full((cfg.height // 2, cfg.width), 128, np.uint8)
        for k in range(len(t_s)):
            gray = render_board_frame(cfg, rays, R[k], t[k], rng)
            frame = av.VideoFrame.from_ndarray(np.vstack([gray, chroma]), format="yuv420p")
            frame.pts = round(t_s[k] * tick)
            frame.time_base = TIME_BASE
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    finally:
        container.close()
    return paths
