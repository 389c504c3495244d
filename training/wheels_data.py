"""Training and evaluation images for the wheel detector, rendered with :mod:`pipeline.synth`.

Each sample is one frame of a random synthetic scene (:class:`VariedScene`: a :class:`pipeline.synth.Scene`
whose vehicle is drawn with a random :class:`VehicleLook`, on a random bridge, camera pose, lens, frame
size, background and deck tint), scaled as the detector's letterbox would scale it (×``zoom``), cropped,
then photometrically jittered (brightness, contrast, colour, gamma, blur, noise, JPEG). The wheel boxes are
synth's exact truth (``Scene.wheel_box``: the tyre outline's bounding box in the delivered image) taken
through the same scale and crop.

Box convention (the detector's): x1, y1, x2, y2 in image px with (0, 0) the top-left **corner** of the
top-left pixel; synth's truth uses pixel centres, so a truth box moves by +0.5 px before scaling.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, replace

import cv2
import numpy as np

from pipeline import synth
from pipeline.detection import PAD_VALUE

INPUT_HW = (384, 640)
"""Network input (height, width) px of the exported model: a 16:9 frame letterboxed fills its width."""
MIN_VISIBLE = 0.45
"""A wheel counts as an object in an image when at least this fraction of its box area is inside it."""


@dataclass(frozen=True)
class VehicleLook:
    """How the vehicle is drawn (world mm, BGR colours). The defaults are synth's own vehicle."""

    body_bgr: tuple[int, int, int] | None = None  # None: the scene's own (synth's palette)
    front_mm: float = 330.0  # body extent ahead of / behind the vehicle's midpoint
    rear_mm: float = 330.0
    bottom_mm: float = 40.0  # body bottom above the road line (Y up), mm
    top_mm: float = 215.0
    nose_mm: float = 80.0  # chamfer of the body's front top corner
    cab: bool = True
    cab_top_mm: float = 305.0
    window_bgr: tuple[int, int, int] = (90, 70, 50)
    stripe_bgr: tuple[int, int, int] | None = (235, 235, 235)
    tyre_bgr: tuple[int, int, int] = (28, 28, 30)
    rim_mm: float = 44.0
    rim_bgr: tuple[int, int, int] = (175, 178, 180)
    style: str = "spokes"  # "spokes", "disc", "holes", "rings"
    n_spokes: int = 5
    spoke_bgr: tuple[int, int, int] = (70, 72, 76)
    hub_mm: float = 11.0
    hub_bgr: tuple[int, int, int] = (215, 215, 215)
    arch_mm: float = 0.0  # a wheel arch (body colour) covering this much of the tyre's top, mm


def _colour(rng: np.random.Generator, lo: int = 0, hi: int = 255) -> tuple[int, int, int]:
    return tuple(int(v) for v in rng.integers(lo, hi + 1, 3))  # type: ignore[return-value]


def random_look(rng: np.random.Generator, wheelbase_mm: float) -> VehicleLook:
    """A random vehicle: body shape and colours, tyre, rim and hub sizes, rim style."""
    r = synth.WHEEL_RADIUS_MM
    grey = int(rng.integers(10, 80))
    tyre = tuple(int(np.clip(grey + rng.integers(-8, 9), 0, 255)) for _ in range(3))
    if rng.random() < 0.1:
        tyre = _colour(rng, 0, 140)  # coloured toy tyres
    rim_mm = float(rng.uniform(0.45, 0.85) * r)
    bottom = float(rng.uniform(15.0, 110.0))
    top = bottom + float(rng.uniform(80.0, 320.0))
    half = 0.5 * wheelbase_mm
    return VehicleLook(
        body_bgr=_colour(rng),
        front_mm=half + float(rng.uniform(40.0, 260.0)),
        rear_mm=half + float(rng.uniform(40.0, 260.0)),
        bottom_mm=bottom,
        top_mm=top,
        nose_mm=float(rng.uniform(0.0, 0.5) * (top - bottom)),
        cab=bool(rng.random() < 0.6),
        cab_top_mm=top + float(rng.uniform(40.0, 160.0)),
        window_bgr=_colour(rng, 20, 200),
        stripe_bgr=_colour(rng) if rng.random() < 0.5 else None,
        tyre_bgr=tyre,  # type: ignore[arg-type]
        rim_mm=rim_mm,
        rim_bgr=_colour(rng, 60, 255),
        style=str(rng.choice(["spokes", "disc", "holes", "rings"], p=[0.45, 0.2, 0.2, 0.15])),
        n_spokes=int(rng.integers(3, 9)),
        spoke_bgr=_colour(rng, 0, 200),
        hub_mm=float(rng.uniform(0.12, 0.4) * rim_mm),
        hub_bgr=_colour(rng, 80, 255),
        arch_mm=float(rng.uniform(5.0, 35.0)) if rng.random() < 0.25 else 0.0,
    )


class VariedScene(synth.Scene):
    """A synth scene whose vehicle is drawn with ``look`` (set it before :meth:`render_frame`).

    The wheels keep synth's radius and positions, so ``wheel_box`` stays the exact truth; with the default
    :class:`VehicleLook` and ``bg``/``deck`` untouched the frames are synth's own, bit for bit.
    """

    look: VehicleLook = VehicleLook()

    def _draw_vehicle(self, img: np.ndarray, Hc: np.ndarray, k: int) -> None:
        lk = self.look
        xs, zs = self.axle_x[k], self.axle_z[k]
        xr, xf, zr, zf = xs[0], xs[-1], zs[0], zs[-1]
        span = max(xf - xr, 1e-6)

        def bounce(x: np.ndarray) -> np.ndarray:
            return zr + (zf - zr) * (x - xr) / span if xs.size > 1 else np.full_like(x, zr)

        xv = self.veh_x[k]
        x0, x1, b, t, ct = xv - lk.rear_mm, xv + lk.front_mm, -lk.bottom_mm, -lk.top_mm, -lk.cab_top_mm
        body = np.array([[x0, b], [x1, b], [x1, t + 0.125 * lk.nose_mm], [x1 - lk.nose_mm, t], [x0, t]])
        u = (x1 - x0) / 660.0  # synth's body is 660 mm long: its cab and window, scaled
        ch = (lk.cab_top_mm - lk.top_mm) / 90.0
        cab = np.array([[x0 + 120 * u, t], [x0 + 470 * u, t], [x0 + 420 * u, ct], [x0 + 140 * u, ct]])
        win = np.array(
            [
                [x0 + 150 * u, t - 10 * ch],
                [x0 + 445 * u, t - 10 * ch],
                [x0 + 408 * u, ct + 13 * ch],
                [x0 + 165 * u, ct + 13 * ch],
            ]
        )
        mid = 0.5 * (b + t)
        stripe = np.array([[x0, mid + 7.5], [x1, mid + 7.5], [x1, mid - 7.5], [x0, mid - 7.5]])
        parts = []
        for p in (body, cab, win, stripe):
            q = p.copy()
            q[:, 1] += bounce(q[:, 0])
            parts.append(synth._apply_h(Hc, q))
        body_bgr = self.body_bgr if lk.body_bgr is None else lk.body_bgr
        synth._draw_poly(img, parts[:2] if lk.cab else parts[:1], body_bgr)
        if lk.cab:
            synth._draw_poly(img, [parts[2]], lk.window_bgr)
        if lk.stripe_bgr is not None:
            synth._draw_poly(img, [parts[3]], lk.stripe_bgr)
        R = synth.WHEEL_RADIUS_MM
        ang = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        unit = np.c_[np.cos(ang), np.sin(ang)]
        tyres, rims, hubs, spokes, holes, rings, arches = [], [], [], [], [], [], []
        for j in range(2):
            cx, cy = self.wheel_centre[k, j]
            roll = cx / R
            ctr = np.array([cx, cy])
            tyres.append(synth._apply_h(Hc, ctr + R * unit))
            rims.append(synth._apply_h(Hc, ctr + lk.rim_mm * unit))
            hubs.append(synth._apply_h(Hc, ctr + lk.hub_mm * unit))
            rs = lk.rim_mm
            if lk.style == "spokes":
                for s in range(lk.n_spokes):
                    th = roll + 2 * np.pi * s / lk.n_spokes
                    d, n = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
                    a, c = 8.0 * rs / 44.0, 43.0 * rs / 44.0
                    w0, w1 = 4.0 * rs / 44.0, 5.0 * rs / 44.0
                    quad = np.array(
                        [
                            ctr + a * d + w0 * n,
                            ctr + c * d + w1 * n,
                            ctr + c * d - w1 * n,
                            ctr + a * d - w0 * n,
                        ]
                    )
                    spokes.append(synth._apply_h(Hc, quad))
            elif lk.style == "holes":
                for s in range(lk.n_spokes):
                    th = roll + 2 * np.pi * s / lk.n_spokes
                    c = ctr + 0.62 * rs * np.array([np.cos(th), np.sin(th)])
                    holes.append(synth._apply_h(Hc, c + 0.2 * rs * unit))
            elif lk.style == "rings":
                rings.append(synth._apply_h(Hc, ctr + 0.7 * rs * unit))
            if lk.arch_mm > 0:
                top = cy - R
                arch = np.array(
                    [
                        [cx - 1.2 * R, top - 10],
                        [cx + 1.2 * R, top - 10],
                        [cx + R, top + lk.arch_mm],
                        [cx - R, top + lk.arch_mm],
                    ]
                )
                arches.append(synth._apply_h(Hc, arch))
        synth._draw_poly(img, tyres, lk.tyre_bgr)
        synth._draw_poly(img, rims, lk.rim_bgr)
        if spokes:
            synth._draw_poly(img, spokes, lk.spoke_bgr)
        if holes:
            synth._draw_poly(img, holes, lk.spoke_bgr)
        if rings:
            synth._draw_poly(img, rings, lk.spoke_bgr)
            synth._draw_poly(
                img,
                [
                    synth._apply_h(Hc, np.array(self.wheel_centre[k, j]) + 0.55 * lk.rim_mm * unit)
                    for j in range(2)
                ],
                lk.rim_bgr,
            )
        synth._draw_poly(img, hubs, lk.hub_bgr)
        if arches:
            synth._draw_poly(img, arches, body_bgr)


# -- random scenes ---------------------------------------------------------------------------------------

FRAME_SIZES = ((1920, 1080), (1280, 720), (960, 540), (1440, 1080), (1080, 1080))
FRAME_SIZE_P = (0.45, 0.25, 0.15, 0.1, 0.05)


def random_config(rng: np.random.Generator, seed: int) -> synth.SynthConfig:
    """A random synth configuration: frame size, bridge span, vehicle, camera pose, lens, noise.

    The bridge has no ambient vibration and one mode (the deflection does not matter here and the
    simulation is then ~5× faster); 12 frames over a crossing from off-frame left to off-frame right.
    """
    w, h = FRAME_SIZES[int(rng.choice(len(FRAME_SIZES), p=FRAME_SIZE_P))]
    span = float(rng.uniform(1800.0, 7000.0))
    duration = 4.0
    speed = (span + 2600.0) / duration
    dist = (0.0,) * 5
    if rng.random() < 0.3:
        dist = (float(rng.uniform(-0.22, 0.05)), float(rng.uniform(0.0, 0.05)), 0.0, 0.0, 0.0)
    return synth.scenario_config(
        "static",
        width=w,
        height=h,
        fps=3.0,
        duration_s=duration,
        seed=seed,
        bridge={"span_mm": span, "ambient_rms_mm": 0.0, "n_modes": 1, "freqs_hz": (4.7,)},
        vehicle={
            "wheelbase_mm": float(rng.uniform(250.0, 700.0)),
            "speed_mm_s": speed,
            "entry_s": 1300.0 / speed,
        },
        distortion=dist,
        distance_mm=float(rng.uniform(1500.0, 12000.0)),
        yaw_deg=float(rng.uniform(-30.0, 30.0)),
        pitch_deg=float(rng.uniform(-15.0, 10.0)),
        roll_deg=float(rng.uniform(-5.0, 5.0)),
        noise_sigma=float(rng.uniform(0.0, 5.0)),
        marker_diameter_px=float(rng.uniform(2.0, 5.0)),
        deck_depth_px=float(rng.uniform(10.0, 40.0)),
    )


def random_background(rng: np.random.Generator, shape: tuple[int, int, int]) -> np.ndarray:
    """A random far-plane texture (BGR uint8): coloured low-pass noise, then boxes, lines and blobs."""
    h, w = shape[:2]
    small = (max(h // 8, 4), max(w // 8, 4))
    base = np.empty((*small, 3), np.float32)
    for c in range(3):
        base[..., c] = synth._smooth_noise(rng, small, float(rng.uniform(2, 30)))
    base = base * rng.uniform(15, 60) + rng.uniform(40, 220, 3).astype(np.float32)
    img = cv2.resize(np.clip(base, 0, 255).astype(np.uint8), (w, h), interpolation=cv2.INTER_LINEAR)
    n = int(rng.integers(20, 200))
    for _ in range(n):
        kind = rng.random()
        col = _colour(rng)
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        sz = int(rng.uniform(0.005, 0.12) * w)
        if kind < 0.45:
            cv2.rectangle(img, (x, y), (x + sz, y + int(sz * rng.uniform(0.2, 3))), col, -1)
        elif kind < 0.75:
            x2, y2 = int(rng.integers(0, w)), int(rng.integers(0, h))
            cv2.line(img, (x, y), (x2, y2), col, int(rng.integers(1, 6)), cv2.LINE_AA)
        else:  # blobs, some round: the detector must learn a disc alone is not a wheel
            ax = (max(sz // 2, 1), max(int(sz * rng.uniform(0.3, 1.0)) // 2, 1))
            cv2.ellipse(img, (x, y), ax, float(rng.uniform(0, 180)), 0, 360, col, -1, cv2.LINE_AA)
    return img


def random_scene(rng: np.random.Generator, seed: int) -> VariedScene:
    """A :class:`VariedScene` of :func:`random_config`, 40 % with a random background, 50 % deck tint."""
    config = random_config(rng, seed)
    scene = VariedScene(config)
    cw, ch = scene.canvas_wh
    if cw * ch > 2.5 * scene.W * scene.H:  # a lens whose ideal image folds over: render without it
        scene = VariedScene(replace(config, distortion=(0.0,) * 5))
    if rng.random() < 0.4:
        scene.bg_tex = random_background(rng, scene.bg_tex.shape)
    if rng.random() < 0.5:
        tint = rng.uniform(0.5, 1.3, 3)
        scene.deck_tex = np.clip(scene.deck_tex * tint, 0, 255).astype(np.uint8)
    return scene


# -- samples ---------------------------------------------------------------------------------------------


def frame_boxes(scene: synth.Scene, k: int) -> np.ndarray:
    """Truth wheel boxes of frame k, (2, 4) x1, y1, x2, y2, frame px (pixel-corner convention, unclipped)."""
    b = scene.wheel_box[k]
    x1, y1 = b[:, 0] + 0.5, b[:, 1] + 0.5
    return np.stack([x1, y1, x1 + b[:, 2], y1 + b[:, 3]], axis=1)


def clip_boxes(boxes: np.ndarray, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (n, 4) xyxy clipped to a w × h image, and the visible fraction of each box's area."""
    c = boxes.copy()
    c[:, [0, 2]] = np.clip(c[:, [0, 2]], 0, w)
    c[:, [1, 3]] = np.clip(c[:, [1, 3]], 0, h)
    area = np.prod(boxes[:, 2:] - boxes[:, :2], axis=1)
    vis = np.prod(np.clip(c[:, 2:] - c[:, :2], 0, None), axis=1) / np.maximum(area, 1e-9)
    return c, vis


def photometric(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random brightness, contrast, per-channel gain, gamma, blur, noise, JPEG (uint8 in, uint8 out)."""
    f = img.astype(np.float32)
    gain = rng.uniform(0.85, 1.15, 3).astype(np.float32) * np.float32(rng.uniform(0.6, 1.4))
    mean = f.mean()
    f = (f - mean) * gain + mean + np.float32(rng.uniform(-40, 40))
    if rng.random() < 0.3:
        f = 255.0 * (np.clip(f, 0, 255) / 255.0) ** np.float32(rng.uniform(0.6, 1.6))
    if rng.random() < 0.35:
        f = cv2.GaussianBlur(f, (0, 0), float(rng.uniform(0.4, 1.3)))
    if rng.random() < 0.5:
        f += rng.standard_normal(f.shape, dtype=np.float32) * np.float32(rng.uniform(1, 7))
    out = np.clip(f + 0.5, 0, 255).astype(np.uint8)
    if rng.random() < 0.08:
        out = cv2.cvtColor(cv2.cvtColor(out, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)
    if rng.random() < 0.3:
        _, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(35, 95))])
        out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return out


def visible_frames(scene: synth.Scene) -> np.ndarray:
    """Indices of the frames in which at least one wheel is at least :data:`MIN_VISIBLE` inside."""
    ks = []
    for k in range(len(scene.times_s)):
        _, vis = clip_boxes(frame_boxes(scene, k), scene.W, scene.H)
        if vis.max() >= MIN_VISIBLE:
            ks.append(k)
    return np.asarray(ks, dtype=int)


def crop_sample(
    frame: np.ndarray,
    boxes: np.ndarray,
    rng: np.random.Generator,
    size: int = 256,
    zoom_range: tuple[float, float] = (0.7, 2.4),
    input_hw: tuple[int, int] = INPUT_HW,
    centre: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Scale ``frame`` like the letterbox into ``input_hw`` (× a log-uniform zoom), crop ``size`` × ``size``
    around a random visible wheel (15 %: anywhere; or around ``centre``, frame px, when given), pad with
    grey 114 off the frame.

    Returns the crop (BGR uint8) and its wheel boxes (n, 4) xyxy, crop px, clipped; wheels less than
    :data:`MIN_VISIBLE` inside the crop are dropped.
    """
    h0, w0 = frame.shape[:2]
    r = min(input_hw[0] / h0, input_hw[1] / w0) * math.exp(rng.uniform(*np.log(zoom_range)))
    w1, h1 = max(1, round(w0 * r)), max(1, round(h0 * r))
    img = cv2.resize(frame, (w1, h1), interpolation=cv2.INTER_LINEAR)
    b = boxes * np.array([w1 / w0, h1 / h0, w1 / w0, h1 / h0])
    _, vis = clip_boxes(b, w1, h1)
    cand = np.flatnonzero(vis >= MIN_VISIBLE)
    if centre is not None:
        jitter = rng.uniform(-0.3, 0.3, 2) * size
        x0, y0 = (np.rint(np.asarray(centre) * [w1 / w0, h1 / h0] + jitter - size / 2)).astype(int)
    elif cand.size and rng.random() > 0.15:
        c = b[rng.choice(cand)]
        bw, bh = c[2] - c[0], c[3] - c[1]
        hx, hy = max(0.5 * size - bw, 0.0), max(0.5 * size - bh, 0.0)  # the wheel stays in the crop
        cx = c[0] + 0.5 * bw + rng.uniform(-hx, hx)
        cy = c[1] + 0.5 * bh + rng.uniform(-hy, hy)
        x0, y0 = round(cx - size / 2), round(cy - size / 2)
    else:
        x0 = int(rng.integers(min(0, w1 - size), max(w1 - size, 0) + 1))
        y0 = int(rng.integers(min(0, h1 - size), max(h1 - size, 0) + 1))
    out = np.full((size, size, 3), PAD_VALUE, np.uint8)
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x0 + size, w1), min(y0 + size, h1)
    if sx1 > sx0 and sy1 > sy0:
        out[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = img[sy0:sy1, sx0:sx1]
    b = b - np.array([x0, y0, x0, y0])
    # a box is kept for how much of it lies on the frame and in the crop
    lo = np.maximum(np.array([max(-x0, 0), max(-y0, 0)]), 0)
    hi = np.minimum(np.array([w1 - x0, h1 - y0]), size)
    c = b.copy()
    c[:, [0, 2]] = np.clip(c[:, [0, 2]], lo[0], hi[0])
    c[:, [1, 3]] = np.clip(c[:, [1, 3]], lo[1], hi[1])
    area = np.prod(b[:, 2:] - b[:, :2], axis=1)
    v = np.prod(np.clip(c[:, 2:] - c[:, :2], 0, None), axis=1) / np.maximum(area, 1e-9)
    keep = (v >= MIN_VISIBLE) & ((c[:, 2] - c[:, 0]) >= 2) & ((c[:, 3] - c[:, 1]) >= 2)
    return out, c[keep]


def road_points(scene: synth.Scene, k: int, n: int = 64) -> np.ndarray:
    """``n`` points (n, 2), frame px, just above the road line from 500 mm before the span to 500 mm past
    it in frame k: where wheels stand, and where the background's trees meet the deck."""
    world = np.c_[np.linspace(-500.0, scene.L + 500.0, n), np.full(n, -2.0 * synth.WHEEL_RADIUS_MM)]
    return scene.distort_px(synth._apply_h(scene.H_plane[k], world))


def generate(
    n: int,
    seed: int,
    size: int = 256,
    frames_per_scene: int = 24,
    zoom_range: tuple[float, float] = (0.7, 2.4),
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """``n`` training samples (crop BGR uint8 ``size`` × ``size``, boxes (m, 4) xyxy crop px), deterministic
    for ``seed``. A new random scene every ``frames_per_scene`` samples; a new vehicle look every sample."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
    done = 0
    scene_no = 0
    while done < n:
        scene = random_scene(rng, seed * 100000 + scene_no)
        scene_no += 1
        ks = visible_frames(scene)
        if ks.size == 0:
            continue
        wheelbase = scene.config.vehicle.wheelbase_mm
        for _ in range(min(frames_per_scene, n - done)):
            k = int(rng.choice(ks)) if rng.random() > 0.05 else int(rng.integers(len(scene.times_s)))
            centre = None
            if rng.random() < 0.15:  # hard negatives: the road line and what stands behind it (trees)
                k = int(rng.integers(len(scene.times_s)))
                centre = road_points(scene, k)[int(rng.integers(64))]
            scene.look = random_look(rng, wheelbase) if rng.random() > 0.05 else replace(VehicleLook())
            frame = scene.render_frame(k)
            img, boxes = crop_sample(frame, frame_boxes(scene, k), rng, size, zoom_range, centre=centre)
            yield photometric(img, rng), boxes
            done += 1


def eval_frames(n: int, seed: int) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``n`` held-out full frames: (frame BGR uint8, boxes (m, 4) xyxy frame px clipped, visible fraction)
    from random scenes and looks of ``seed`` (use one the training did not), 6 frames per scene."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 13]))
    done = 0
    scene_no = 0
    while done < n:
        scene = random_scene(rng, seed * 100000 + scene_no)
        scene_no += 1
        ks = visible_frames(scene)
        if ks.size == 0:
            continue
        wheelbase = scene.config.vehicle.wheelbase_mm
        for k in rng.choice(ks, size=min(6, ks.size, n - done), replace=False):
            scene.look = random_look(rng, wheelbase)
            frame = photometric(scene.render_frame(int(k)), rng)
            boxes, vis = clip_boxes(frame_boxes(scene, int(k)), scene.W, scene.H)
            yield frame, boxes, vis
            done += 1
