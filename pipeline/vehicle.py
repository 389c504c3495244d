"""Where the vehicle is: wheel boxes per frame → world mm → vehicle position and speed (seed 000 §3.3).

Two ways to get the wheel boxes (CONTRACT §2 ``vehicle``), both run frame by frame inside the single
decode loop (:class:`DetectPass`, :class:`TrackPass`; each frame's work is one detection and/or one
follower step per wheel):

- ``"detect"``: a YOLO wheel detector (ONNX, :mod:`pipeline.detection`) every ``every_k_frames``-th
  frame; in between, and wherever a wheel's detection is missing, the fused KCF+DSST follower
  (:mod:`pipeline.following`) carries the last box on. Detections are matched to the wheels by their
  distance to each wheel's previous box (Hungarian, ``scipy.optimize.linear_sum_assignment``); two wheels
  are started from the best-scoring pair of detections of similar size side by side. The wheels are
  named ``rear`` and ``front`` by the direction of travel along X.
- ``"track"``: the user's boxes in frame ``vehicle.frame``, followed by the follower; the wheels keep
  their given ids. Frames before ``vehicle.frame`` are unlocated.

Box → world (ALGORITHMS §2): the four corners of a box go through the lens undistortion and the frame's
reference fit (:class:`pipeline.egomotion.FrameMaps`) to a quadrilateral in the bridge plane. A wheel's
box is the bounding box of the tyre's image, so each side of the box is tangent to the tyre's outline;
a homography keeps tangency, so the quadrilateral's four sides are tangent to the tyre's circle in the
world and the wheel centre is the quadrilateral's **incentre** (the point equidistant from its four
side lines; least squares when the box is not exactly tangential). Note that the intersection of the
quadrilateral's diagonals is exactly the transformed box centre (a homography keeps lines and their
intersections), which is biased under an oblique view: the image of a circle's centre is not the centre
of its image's bounding box.

Vehicle position ``x_mm`` = the mean X of its wheels (the midpoint of two), in frames where every wheel
is located; speed = the first derivative of a local quadratic fitted over :data:`SPEED_WINDOW_S`
(0.5 s) of samples, on the actual frame times (Savitzky–Golay for a constant frame rate, also right
for variable-rate phone clips), within runs of located frames only.

Pixels: x right, y down, (0, 0) the centre of the top-left pixel (the spec's convention); boxes are
``[x, y, w, h]``, top-left corner, width and height, px. World: mm, X along the span, Y downward.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from scipy.optimize import linear_sum_assignment

from .detection import MODELS_DIR, YoloDetector, resolve_model_path
from .egomotion import FrameMaps
from .errors import InputError, SpecError
from .results import VehicleSeries, WheelSeries
from .spec import Spec, VehicleDetect, VehicleTrack
from .video import Frame

"""The bundled wheel detector (``vehicle.model = "default"``)."""
DETECT_WHEEL_IDS = ("rear", "front")
"""Names of the two wheels in ``detect`` mode, rear first (by the direction of travel)."""
SPEED_WINDOW_S = 0.5
"""Length of the local polynomial fit that gives the speed, s."""
SPEED_POLYORDER = 2
START_CONFIDENCE = 0.7
"""Detect mode: a pair of detections starts the vehicle's wheels only when both score at least this (or
``vehicle.min_confidence`` if higher); weaker ones may only continue wheels already held."""
WHEELBASE_TOLERANCE = 0.15
"""A frame whose wheels' spread along X departs from the clip's median by more than this fraction is
not located (the wheels of one vehicle keep their distance)."""
EDGE_MARGIN_PX = 1.0
"""A box closer than this to the frame's border is clipped by it: its wheel counts as not located."""


# ------------------------------------------------------------------------------------------------
# Geometry


def box_corners(box_px: np.ndarray) -> np.ndarray:
    """Corners (..., 4, 2) px of boxes (..., 4) ``[x, y, w, h]``: top-left, top-right, bottom-right,
    bottom-left."""
    b = np.asarray(box_px, dtype=np.float64)
    x0, y0 = b[..., 0], b[..., 1]
    x1, y1 = x0 + b[..., 2], y0 + b[..., 3]
    return np.stack([np.stack([x0, y0], -1), np.stack([x1, y0], -1), np.stack([x1, y1], -1),
                     np.stack([x0, y1], -1)], axis=-2)  # fmt: skip


def box_centre(box_px: np.ndarray) -> np.ndarray:
    """Centres (..., 2) px of boxes (..., 4) ``[x, y, w, h]``."""
    b = np.asarray(box_px, dtype=np.float64)
    return b[..., :2] + 0.5 * b[..., 2:4]


def diagonal_centre(quad: np.ndarray) -> np.ndarray:
    """Intersection of the diagonals (0–2 and 1–3) of quadrilaterals (..., 4, 2) → (..., 2)."""
    q = np.asarray(quad, dtype=np.float64)
    p0, p1, p2, p3 = (q[..., i, :] for i in range(4))
    d1, d2, r = p2 - p0, p3 - p1, p1 - p0
    den = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
    s = (r[..., 0] * d2[..., 1] - r[..., 1] * d2[..., 0]) / den
    return p0 + s[..., None] * d1


def quad_incentre(quad: np.ndarray) -> np.ndarray:
    """The point equidistant from the four side lines of convex quadrilaterals (..., 4, 2) → (..., 2).

    For a tangential quadrilateral (a circle's bounding box seen through a homography) it is the
    circle's centre exactly; otherwise the least-squares solution of ``n_i · p + c_i = r`` (signed
    distance to each side equal to a common r). NaN where a corner is NaN or the quad is degenerate.
    """
    q = np.asarray(quad, dtype=np.float64)
    shape = q.shape[:-2]
    q = q.reshape(-1, 4, 2)
    out = np.full((len(q), 2), np.nan)
    nxt = np.roll(q, -1, axis=1)
    d = nxt - q
    length = np.hypot(d[..., 0], d[..., 1])
    area2 = np.sum(q[..., 0] * nxt[..., 1] - nxt[..., 0] * q[..., 1], axis=1)  # twice the signed area
    ok = np.isfinite(q).all(axis=(1, 2)) & (length > 0).all(axis=1) & (np.abs(area2) > 0)
    if ok.any():
        q, d, length, sgn = q[ok], d[ok], length[ok], np.sign(area2[ok])
        n = np.stack([-d[..., 1], d[..., 0]], -1) / length[..., None] * sgn[:, None, None]  # inward
        A = np.concatenate([n, -np.ones((*n.shape[:2], 1))], axis=-1)  # (n, 4, 3): n·p − r = −c
        b = np.sum(n * q, axis=-1)  # n·p − r = n·q_i  (c_i = −n·q_i)
        At = np.swapaxes(A, 1, 2)
        sol = np.linalg.solve(At @ A, (At @ b[..., None]))[..., 0]
        out[ok] = sol[:, :2]
    return out.reshape(*shape, 2)


def wheel_centres_world(box_px: np.ndarray, maps: FrameMaps, method: str = "incentre") -> np.ndarray:
    """World wheel centres (T, W, 2) mm from boxes (T, W, 4) px (NaN: not located) through each frame's
    map. ``method``: ``"incentre"`` (of the box's quadrilateral in the world; the product's choice) or
    ``"box_centre"`` (the box centre mapped alone, for comparison)."""
    box_px = np.asarray(box_px, dtype=np.float64)
    if method == "incentre":
        return quad_incentre(maps.to_world(box_corners(box_px)))
    if method == "box_centre":
        return maps.to_world(box_centre(box_px))
    raise ValueError(f"unknown method {method!r}")


# ------------------------------------------------------------------------------------------------
# Speed


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` of each run of True in a 1-D bool array."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def smoothed_speed(
    t_s: np.ndarray,
    x_mm: np.ndarray,
    valid: np.ndarray,
    window_s: float = SPEED_WINDOW_S,
    polyorder: int = SPEED_POLYORDER,
) -> np.ndarray:
    """Smoothed derivative of ``x_mm`` (T,) over time ``t_s`` (T,) s → mm/s (T,), NaN outside ``valid``.

    Within each run of valid samples, each sample's speed is the slope at its own time of a polynomial
    of degree ``polyorder`` fitted (least squares, on the actual times) to the ``window_s`` of samples
    around it (an odd count from the median frame interval; shifted inside the run at its ends, as
    Savitzky–Golay's ``mode="interp"``; shortened in runs shorter than it). Runs under 3 samples get NaN.
    """
    t = np.asarray(t_s, dtype=np.float64)
    x = np.asarray(x_mm, dtype=np.float64)
    out = np.full(len(t), np.nan)
    ok = np.asarray(valid, bool) & np.isfinite(x)
    if len(t) < 3:
        return out
    dt = float(np.median(np.diff(t)))
    n_win = max(3, round(window_s / dt) | 1) if dt > 0 else 3
    for start, stop in runs(ok):
        n = stop - start
        if n < 3:
            continue
        w = min(n_win, n if n % 2 else n - 1)
        p = min(polyorder, w - 2)
        tt, xx = t[start:stop], x[start:stop]
        lo = np.clip(np.arange(n) - w // 2, 0, n - w)
        idx = lo[:, None] + np.arange(w)[None, :]  # (n, w)
        scale = max(float(tt[-1] - tt[0]), 1e-9) / max(n - 1, 1) * w  # conditioning
        u = (tt[idx] - tt[:, None]) / scale
        V = u[..., None] ** np.arange(p + 1)  # (n, w, p + 1)
        Vt = np.swapaxes(V, 1, 2)
        coef = np.linalg.solve(Vt @ V, Vt @ xx[idx][..., None])[..., 0]
        out[start:stop] = coef[:, 1] / scale
    return out


# ------------------------------------------------------------------------------------------------
# Wheel association


def match_boxes(prev: np.ndarray, dets: np.ndarray, gate: np.ndarray) -> list[tuple[int, int]]:
    """Pairs ``(i, j)``: wheel i's previous box ``prev[i]`` (n, 4) ↔ detection ``dets[j]`` (m, 4), by the
    Hungarian assignment of centre distances (px); a pair farther apart than ``gate[i]`` px, or whose
    heights differ by more than 1.6×, is not a match."""
    if len(prev) == 0 or len(dets) == 0:
        return []
    d = np.linalg.norm(box_centre(prev)[:, None] - box_centre(dets)[None], axis=-1)
    ratio = dets[None, :, 3] / prev[:, None, 3]
    bad = (d > gate[:, None]) | (ratio > 1.6) | (ratio < 1 / 1.6)
    cost = np.where(bad, 1e9, d)
    rows, cols = linear_sum_assignment(cost)
    return [(int(i), int(j)) for i, j in zip(rows, cols, strict=True) if not bad[i, j]]


def plausible_pair(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether boxes a and b (``[x, y, w, h]``) can be two wheels of one vehicle: similar height, side by
    side (centres level within half a height, 1 to 15 box widths apart)."""
    h = 0.5 * (a[3] + b[3])
    w = 0.5 * (a[2] + b[2])
    ca, cb = box_centre(a), box_centre(b)
    return bool(
        1 / 1.5 <= a[3] / b[3] <= 1.5 and abs(ca[1] - cb[1]) <= 0.5 * h and w <= abs(ca[0] - cb[0]) <= 15 * w
    )


def best_pair(boxes: np.ndarray, scores: np.ndarray) -> tuple[int, int] | None:
    """Indices (left, right in the image) of the best-scoring plausible pair of wheel boxes, or None."""
    best, best_score = None, -np.inf
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            if scores[i] + scores[j] > best_score and plausible_pair(boxes[i], boxes[j]):
                best, best_score = (i, j), scores[i] + scores[j]
    if best is None:
        return None
    i, j = best
    return (i, j) if boxes[i, 0] <= boxes[j, 0] else (j, i)


def inside_frame(box_px: np.ndarray, width: int, height: int, margin: float = EDGE_MARGIN_PX) -> np.ndarray:
    """Boxes (..., 4) wholly inside the frame (pixel-centre coordinates, ``margin`` px from its border)."""
    b = np.asarray(box_px, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return (
            (b[..., 0] >= margin - 0.5)
            & (b[..., 1] >= margin - 0.5)
            & (b[..., 0] + b[..., 2] <= width - 0.5 - margin)
            & (b[..., 1] + b[..., 3] <= height - 0.5 - margin)
        )


# ------------------------------------------------------------------------------------------------
# The per-frame passes


@dataclass
class WheelBoxes:
    """Wheel boxes over the clip: ``box_px`` (T, W, 4) px, NaN where not located; ``source`` (T, W):
    0 not located, 1 detected (or given), 2 followed; ``ids``: the wheels' names (None in detect mode,
    where they are named after the world mapping)."""

    box_px: np.ndarray
    source: np.ndarray
    ids: list[str] | None


class VehiclePass(Protocol):
    """What the decode loop needs: ``on_frame`` for every decoded frame, in order, then ``boxes``."""

    needs_color: bool

    def on_frame(self, frame: Frame) -> None: ...

    def boxes(self, n_frames: int) -> WheelBoxes: ...


class _Recorder:
    """Per-frame wheel boxes, appended in order (frames not seen are unlocated)."""

    def __init__(self, n_wheels: int):
        self.n = n_wheels
        self._box: dict[int, np.ndarray] = {}
        self._src: dict[int, np.ndarray] = {}

    def record(self, k: int, box: np.ndarray, src: np.ndarray) -> None:
        self._box[k], self._src[k] = box.copy(), src.copy()

    def result(self, n_frames: int, ids: list[str] | None) -> WheelBoxes:
        box = np.full((n_frames, self.n, 4), np.nan)
        src = np.zeros((n_frames, self.n), np.int8)
        for k, b in self._box.items():
            if k < n_frames:
                box[k], src[k] = b, self._src[k]
        return WheelBoxes(box, src, ids)


def _follower_class() -> Any:
    try:
        from .following import FusedTracker
    except ImportError as exc:  # the follower ships with the package; this is a broken install
        raise RuntimeError(f"pipeline.following is not available: {exc}") from exc
    return FusedTracker


class TrackPass:
    """``vehicle.mode = "track"``: the user's boxes in frame ``start_frame``, followed from there on; a
    wheel whose box is lost (PSR test) is unlocated until the follower finds it again, one whose box
    reaches the frame's border is gone (the wheel is leaving the frame)."""

    needs_color = False

    def __init__(self, ids: list[str], boxes_px: np.ndarray, start_frame: int):
        self.ids = list(ids)
        self.init_boxes = np.asarray(boxes_px, dtype=np.float64).reshape(-1, 4)
        self.start = int(start_frame)
        self._cls = _follower_class()
        self._followers: list[Any] = []
        self._gone = np.zeros(len(self.ids), bool)  # wheels whose box reached the frame's border
        self._rec = _Recorder(len(self.ids))

    def on_frame(self, frame: Frame) -> None:
        """Start the followers in frame ``start_frame``, then step them in every later frame."""
        k = frame.index
        if k < self.start:
            return
        h, w = frame.gray.shape
        if k == self.start:
            self._followers = [self._cls(frame.gray, b.copy()) for b in self.init_boxes]
            box, src = self.init_boxes.copy(), np.ones(len(self.ids), np.int8)
        else:
            box = np.full((len(self.ids), 4), np.nan)
            src = np.zeros(len(self.ids), np.int8)
            for i, f in enumerate(self._followers):
                if self._gone[i]:
                    continue
                step = f.update(frame.gray)
                if not step.lost:
                    box[i], src[i] = np.asarray(step.box_px, dtype=np.float64), 2
            # a box that reaches the border is leaving the frame: its follower has nothing left to follow
            self._gone |= (src > 0) & ~inside_frame(box, w, h)
            box[self._gone], src[self._gone] = np.nan, 0
        self._rec.record(k, box, src)

    def boxes(self, n_frames: int) -> WheelBoxes:
        return self._rec.result(n_frames, self.ids)


class DetectPass:
    """``vehicle.mode = "detect"``: detections every ``every_k``-th frame (counted from ``start_frame``),
    the follower in between and in place of a missing detection; two wheels, kept apart.

    In a detection frame, the best-scoring plausible pair of confident detections (both scores at least
    ``start_confidence``) is the vehicle's two wheels; without one, the detections (any score the
    detector kept) continue the wheels already held, matched to their predicted boxes (last box moved
    on at its image velocity) by the Hungarian assignment; what is still unmatched is followed. A confident
    start and a looser continuation (as in ByteTrack) keep weak false detections from starting a vehicle.
    Slot 0 is always the left wheel in the image. A wheel not confirmed by a detection for ``max_age``
    frames, or whose predicted box has left the frame, is released.
    """

    needs_color = True

    def __init__(
        self,
        detector: YoloDetector,
        every_k: int = 1,
        start_frame: int = 0,
        max_age: int | None = None,
        start_confidence: float | None = None,
    ):
        self.detector = detector
        self.every_k = max(1, int(every_k))
        self.start = int(start_frame)
        self.max_age = int(max_age) if max_age is not None else 2 * self.every_k + 10
        self.start_confidence = (
            float(start_confidence)
            if start_confidence is not None
            else max(detector.min_confidence, START_CONFIDENCE)
        )
        self._cls = _follower_class()
        self._box = np.full((2, 4), np.nan)  # each slot's latest box (px)
        self._seen = np.full(2, -(10**9))  # frame of each slot's latest box
        self._confirmed = np.full(2, -(10**9))  # frame of each slot's latest detection
        self._follower: list[Any] = [None, None]
        self._fresh = np.zeros(2, bool)  # the slot's follower holds its latest box
        self._vel = np.zeros((2, 2))  # each slot's image velocity, px per frame
        self._vel_ok = np.zeros(2, bool)
        self._prev_gray: np.ndarray | None = None
        self._k = -1  # the frame being processed
        self._rec = _Recorder(2)
        self.n_detections = 0

    def _detect(self, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        img = frame.bgr if frame.bgr is not None else frame.gray
        dets = self.detector.detect(img)
        if not dets:
            return np.zeros((0, 4)), np.zeros(0)
        # detection boxes use the pixel-area convention: shift to pixel centres
        boxes = np.array([d.box_xywh for d in dets], dtype=np.float64) - [0.5, 0.5, 0.0, 0.0]
        scores = np.array([d.score for d in dets])
        h, w = frame.gray.shape
        keep = inside_frame(boxes, w, h)
        return boxes[keep], scores[keep]

    def _follow(self, i: int, gray: np.ndarray) -> np.ndarray | None:
        """Step slot i's follower into this frame (started on the previous frame's box if it is stale)."""
        if not self._fresh[i]:
            if self._prev_gray is None or self._seen[i] != self._k - 1:
                return None
            if self._follower[i] is None:
                self._follower[i] = self._cls(self._prev_gray, self._box[i].copy())
            else:
                self._follower[i].reinit(self._prev_gray, self._box[i].copy())
            self._fresh[i] = True
        step = self._follower[i].update(gray)
        box = np.asarray(step.box_px, dtype=np.float64)
        if step.lost or not inside_frame(box, gray.shape[1], gray.shape[0]):  # lost, or leaving the frame
            self._fresh[i] = False
            return None
        return box

    def _swap_slots(self) -> None:
        self._follower.reverse()
        for name in ("_box", "_seen", "_confirmed", "_fresh", "_vel", "_vel_ok"):
            setattr(self, name, getattr(self, name)[::-1].copy())

    def on_frame(self, frame: Frame) -> None:
        """Detect (on detection frames), pair or match, follow what is unmatched, record the boxes."""
        k = self._k = frame.index
        if k < self.start:
            return
        gray = frame.gray
        h, w = gray.shape
        age = k - self._seen
        predicted = self._box.copy()  # each slot's box moved on at its last velocity
        predicted[:, :2] += self._vel * age[:, None]
        # a slot is released when unconfirmed for too long, or when its wheel must have left the frame
        active = (k - self._confirmed <= self.max_age) & ((age <= 1) | inside_frame(predicted, w, h))
        active &= np.isfinite(self._box).all(axis=1)
        self._box[~active] = np.nan
        self._fresh[~active] = False
        self._vel_ok[~active] = False
        box = np.full((2, 4), np.nan)
        src = np.zeros(2, np.int8)
        if (k - self.start) % self.every_k == 0:
            dets, scores = self._detect(frame)
            self.n_detections += 1
            strong = np.flatnonzero(scores >= self.start_confidence)
            pair = best_pair(dets[strong], scores[strong])
            if pair is not None:  # the vehicle's two wheels, left first
                box[0], box[1], src[:] = dets[strong[pair[0]]], dets[strong[pair[1]]], 1
                keep = np.array(
                    [active[i] and np.hypot(*(box_centre(box[i]) - box_centre(predicted[i])))
                     <= predicted[i, 3] * min(0.5 + 0.5 * (age[i] - 1), 3.0) for i in range(2)]
                )  # fmt: skip
                active &= keep  # a slot the pair does not continue starts afresh (no velocity)
                self._vel_ok &= keep
            else:
                slots = np.flatnonzero(active)
                if len(slots):
                    gate = predicted[slots, 3] * np.minimum(0.5 + 0.5 * (age[slots] - 1), 3.0)
                    for a, j in match_boxes(predicted[slots], dets, gate):
                        box[slots[a]], src[slots[a]] = dets[j], 1
        for i in range(2):
            if not src[i] and active[i]:
                b = self._follow(i, gray)
                if b is not None:
                    box[i], src[i] = b, 2
        if src.all() and not plausible_pair(box[0], box[1]):  # both on one wheel: keep the better one
            drop = int(np.lexsort((age, src))[-1])  # a followed box before a detected one, else the older
            box[drop], src[drop] = np.nan, 0
            self._fresh[drop] = False
        if src.all() and box[0, 0] > box[1, 0]:  # keep slot 0 on the left
            box, src, active = box[::-1].copy(), src[::-1].copy(), active[::-1].copy()
            self._swap_slots()
        for i in range(2):
            if not src[i]:
                continue
            if active[i] and np.isfinite(self._box[i]).all():
                v = (box_centre(box[i]) - box_centre(self._box[i])) / max(k - self._seen[i], 1)
                self._vel[i] = 0.5 * (v + self._vel[i]) if self._vel_ok[i] else v
                self._vel_ok[i] = True
            else:
                self._vel[i], self._vel_ok[i] = 0.0, False
                if src[i] == 1:
                    self._fresh[i] = False
            self._box[i], self._seen[i] = box[i], k
            if src[i] == 1:
                self._confirmed[i] = k
                self._fresh[i] = False
        self._prev_gray = gray.copy()
        out = ~inside_frame(box, w, h)
        box[out], src[out] = np.nan, 0
        self._rec.record(k, box, src)

    def boxes(self, n_frames: int) -> WheelBoxes:
        return self._rec.result(n_frames, None)


def resolve_model(model: str) -> Path:
    """The ONNX file that ``vehicle.model`` names: ``"default"`` (the bundled wheel model), a path, or the
    id of a model shipped in ``pipeline/models`` (``<id>.onnx``). SpecError when none exists."""
    try:
        p = resolve_model_path(model)
    except InputError as exc:
        raise SpecError([("vehicle.model", str(exc))]) from None
    if p.is_file():
        return p
    shipped = MODELS_DIR / f"{model}.onnx"
    if "/" not in model and shipped.is_file():
        return shipped
    raise SpecError([("vehicle.model", f"no model file or bundled model {model!r}")])


def make_detector(v: VehicleDetect, frame_hw: tuple[int, int]) -> YoloDetector:
    """The spec's detector, checked before any frame: the model loads, its output layout is known (one
    inference on a blank frame), and it has every class of ``vehicle.classes``; SpecError otherwise."""
    path = resolve_model(v.model)
    try:
        det = YoloDetector(path, min_confidence=v.min_confidence)
        det.detect(np.zeros((*frame_hw, 3), np.uint8))
    except InputError as exc:
        raise SpecError([("vehicle.model", str(exc))]) from None
    names = set(det.class_names.values())
    missing = [(i, c) for i, c in enumerate(v.classes) if c not in names]
    if missing:
        have = ", ".join(sorted(names)[:8]) + (", …" if len(names) > 8 else "")
        raise SpecError(
            [(f"vehicle.classes[{i}]", f"the model has no class {c!r} (classes: {have})") for i, c in missing]
        )
    if set(v.classes) != names:
        det = YoloDetector(path, classes=list(v.classes), min_confidence=v.min_confidence)
    return det


def make_pass(spec: Spec, frame_hw: tuple[int, int]) -> VehiclePass | None:
    """The per-frame vehicle pass of the spec (None when ``vehicle.mode`` is ``"off"``); everything that
    can be wrong with the vehicle part of the spec raises here, before any frame is decoded."""
    v = spec.vehicle
    if isinstance(v, VehicleTrack):
        boxes = np.array([wh.box_px for wh in v.wheels], dtype=np.float64)
        return TrackPass([wh.id for wh in v.wheels], boxes, v.frame)
    if isinstance(v, VehicleDetect):
        return DetectPass(make_detector(v, frame_hw), v.every_k_frames, spec.frame)
    return None


# ------------------------------------------------------------------------------------------------
# Boxes → vehicle


def localise(
    t_s: np.ndarray,
    wheels: WheelBoxes,
    maps: FrameMaps,
    window_s: float = SPEED_WINDOW_S,
    method: str = "incentre",
) -> VehicleSeries:
    """Wheel boxes → wheel centres in world mm → vehicle position and speed (T,).

    Unnamed wheels (detect mode, two of them) are named ``rear``/``front`` by the direction of travel
    along X (the sign of the position's least-squares slope); in frames where both are located they are
    ordered by X. A frame is located when every wheel is located in it, the frame has a reference fit,
    and the wheels' spread along X is within :data:`WHEELBASE_TOLERANCE` of its median over the clip.
    """
    c = wheel_centres_world(wheels.box_px, maps, method)  # (T, W, 2)
    boxes = np.array(wheels.box_px, dtype=np.float64)  # (T, W, 4), kept in the wheels' order below
    wl = np.isfinite(c).all(axis=-1)
    ids = wheels.ids
    if ids is None:
        both = wl.all(axis=1)
        swap = both & (c[:, 0, 0] > c[:, 1, 0])
        c[swap], wl[swap], boxes[swap] = c[swap][:, ::-1], wl[swap][:, ::-1], boxes[swap][:, ::-1]
        if (~both).any() and both.any():  # slot order in the image vs X order, for one-wheel frames
            slot_swapped = np.mean(swap[both]) > 0.5
            if slot_swapped:
                one = ~both
                c[one], wl[one], boxes[one] = c[one][:, ::-1], wl[one][:, ::-1], boxes[one][:, ::-1]
        located = wl.all(axis=1)
        mid = c[..., 0].mean(axis=1)
        forward = True
        if located.sum() >= 2:
            forward = bool(np.polyfit(np.asarray(t_s)[located], mid[located], 1)[0] >= 0)
        ids = list(DETECT_WHEEL_IDS) if forward else list(DETECT_WHEEL_IDS[::-1])
    located = wl.all(axis=1)
    if c.shape[1] >= 2 and located.sum() >= 3:  # a rigid vehicle: its wheels keep their spread along X
        spread = np.ptp(c[..., 0], axis=1)
        m = float(np.median(spread[located]))
        bad = located & (np.abs(spread - m) > WHEELBASE_TOLERANCE * m)
        wl[bad] = False
        located &= ~bad
    x = np.where(located, c[..., 0].mean(axis=1), np.nan)
    speed = smoothed_speed(t_s, x, located, window_s)
    cx, cy = np.where(wl, c[..., 0], np.nan), np.where(wl, c[..., 1], np.nan)
    boxes[~wl] = np.nan
    per_wheel = {
        wid: WheelSeries(cx[:, i], cy[:, i], wl[:, i], boxes[:, i]) for i, wid in enumerate(ids)
    }
    if wheels.ids is None:  # rear first
        per_wheel = {wid: per_wheel[wid] for wid in DETECT_WHEEL_IDS}
    return VehicleSeries(x_mm=x, speed_mm_s=speed, located=located, wheels=per_wheel)


def summary(mode: str, series: VehicleSeries) -> dict[str, Any]:
    """The ``vehicle`` object of ``result.json``: mode, frames_located, mean_speed_mm_s (mm/s, the mean
    of the smoothed speed over located frames; null when no speed could be measured)."""
    sp = series.speed_mm_s[series.located & np.isfinite(series.speed_mm_s)]
    return {
        "mode": mode,
        "frames_located": int(series.located.sum()),
        "mean_speed_mm_s": round(float(sp.mean()), 3) if sp.size else None,
    }
