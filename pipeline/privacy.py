"""Bystander privacy: people and faces blurred in every image the pipeline lets out (seed 001, ALGORITHMS §4).

:class:`Redactor` finds regions to hide and blurs them beyond recognition:

* people: OpenCV's HOG people detector (Dalal–Triggs, the default SVM), multi-scale on a copy downscaled
  to ``work_height_px``, with a negative ``hit_threshold`` (recall before precision: a false blur costs
  little, a missed person is a privacy failure); or, given a COCO YOLO ONNX model, its ``person`` boxes
  (:class:`pipeline.detection.YoloDetector`), which find far more of them, smaller ones and people cut by
  the frame's edge included, with far fewer false ones (HOG takes tall vertical structures such as piers
  for people). Padding the frame for HOG (replicated or mirrored) to catch people cut by the edge was
  tried: it makes piers at the frame's edge into people;
* faces, in both cases: OpenCV's Haar cascades, frontal and profile (the profile cascade only knows one
  side, so it also runs on the mirrored image), on a grey copy downscaled to ``face_height_px`` and
  locally equalised (CLAHE: a global histogram equalisation lost the faces of ``bus.jpg`` once it was
  pasted into a larger scene).

Every box is grown by ``pad_frac`` of its width and height on each side and clamped to the frame; boxes
that overlap by at least half of the smaller one (duplicates, a face inside its person) are merged into
their bounding box. Each region is then pixelated (blocks of about 1/8 of its short side, at least 4 px),
blurred at that coarse resolution and scaled back up bilinearly, smallest region first, so where regions
overlap the coarser blur wins; the output depends on the block means alone, so the content cannot be
recovered. Pixels outside every region are left exactly as they were. Boxes are (x, y, w, h): top-left
corner, width, height in frame px (integers, pixel-area convention: columns x … x + w − 1).

Cost per 1080p frame on 2 CPU cores (best of 10): HOG ≈ 0.1 s, YOLOv8n ≈ 0.1 s, the three face cascade
passes ≈ 1.3 s (``face_scale_factor=1.2`` or a smaller ``face_height_px`` trade faces for time), blurring
≈ 0.02 s. For video, detect on every few frames and reuse the (padded) regions in between.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np

from .detection import YoloDetector, as_bgr
from .errors import InputError

Box = tuple[int, int, int, int]
"""(x, y, w, h) in frame px: top-left corner, width, height."""

_HOG_WIN = (64, 128)


def merge_boxes(boxes: list[Box], min_overlap: float = 0.5) -> list[Box]:
    """Merge boxes that overlap by ≥ ``min_overlap`` of the smaller one's area into their bounding box.

    Repeated until no such pair is left; boxes that only touch or overlap a little stay apart (merging
    every overlap snowballs into the whole frame in a crowd). Sorted by area, smallest first.
    """
    rects: list[Box] = [(int(b[0]), int(b[1]), int(b[2]), int(b[3])) for b in boxes if b[2] > 0 and b[3] > 0]
    changed = True
    while changed:
        changed = False
        for i in range(len(rects)):
            ax, ay, aw, ah = rects[i]
            for j in range(i + 1, len(rects)):
                bx, by, bw, bh = rects[j]
                iw = min(ax + aw, bx + bw) - max(ax, bx)
                ih = min(ay + ah, by + bh) - max(ay, by)
                if iw > 0 and ih > 0 and iw * ih >= min_overlap * min(aw * ah, bw * bh):
                    x0, y0 = min(ax, bx), min(ay, by)
                    x1, y1 = max(ax + aw, bx + bw), max(ay + ah, by + bh)
                    rects[i] = (x0, y0, x1 - x0, y1 - y0)
                    del rects[j]
                    changed = True
                    break
            if changed:
                break
    return sorted(rects, key=lambda b: (b[2] * b[3], b[1], b[0]))


def pad_and_clamp(box: tuple[float, float, float, float], frac: float, frame_hw: tuple[int, int]) -> Box:
    """``box`` (x, y, w, h, px) grown by ``frac`` of w and h on each side, rounded outwards, in the frame."""
    x, y, w, h = box
    fh, fw = frame_hw
    x0 = max(0, math.floor(x - frac * w))
    y0 = max(0, math.floor(y - frac * h))
    x1 = min(fw, math.ceil(x + w + frac * w))
    y1 = min(fh, math.ceil(y + h + frac * h))
    return (x0, y0, max(0, x1 - x0), max(0, y1 - y0))


def blur_region(img: np.ndarray, box: Box) -> None:
    """Pixelate and blur ``img[box]`` in place beyond recognition (blocks ≈ 1/8 of the short side, ≥ 4 px).

    Block means (area average), a Gaussian of σ = 0.5 block over them, bilinear back to full size: the
    output depends on the block means alone.
    """
    x, y, w, h = box
    if w <= 0 or h <= 0:
        return
    roi = img[y : y + h, x : x + w]
    block = max(4, round(min(w, h) / 8))
    small = cv2.resize(roi, (max(1, -(-w // block)), max(1, -(-h // block))), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigmaX=0.5, borderType=cv2.BORDER_REPLICATE)
    roi[:] = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


class Redactor:
    """Finds people and faces in BGR frames and blurs them.

    Parameters
    ----------
    yolo_model
        A COCO YOLO ONNX model (class ``person``) to find people instead of HOG; None = HOG.
    min_confidence
        The YOLO model's person score threshold (unused with HOG).
    pad_frac
        Growth of every box on each side, as a fraction of its width / height.
    work_height_px
        Height of the downscaled copy HOG runs on, px (never upscaled). People shorter than about
        96 · frame height / ``work_height_px`` px are not found by HOG (≈ 216 px at 1080p with 480).
    hit_threshold
        HOG's SVM margin (0 = OpenCV's default; negative = more detections).
    hog_scale
        HOG's pyramid step (> 1).
    face_height_px
        Height of the downscaled grey copy the face cascades run on, px (never upscaled); faces from
        20 px there (40 px in a 1080p frame with 540).
    faces
        Run the face cascades.
    merge_overlap
        Merge two boxes when they overlap by at least this fraction of the smaller one's area.
    head_frac
        HOG boxes are first grown upwards by this fraction of their height: HOG often fits a window to the
        body below a head (the part that identifies someone), e.g. for a person cut by the frame's edge.
    face_scale_factor
        The cascades' pyramid step (> 1); 1.2 is about 1.6× faster than 1.1 and finds fewer faces.
    """

    def __init__(
        self,
        yolo_model: str | Path | None = None,
        *,
        min_confidence: float = 0.25,
        pad_frac: float = 0.12,
        work_height_px: int = 480,
        hit_threshold: float = -0.3,
        hog_scale: float = 1.05,
        face_height_px: int = 540,
        faces: bool = True,
        merge_overlap: float = 0.5,
        head_frac: float = 0.15,
        face_scale_factor: float = 1.1,
    ):
        if not 0.0 <= pad_frac <= 1.0:
            raise InputError(f"pad_frac must be in [0, 1], got {pad_frac}")
        if work_height_px < _HOG_WIN[1] or face_height_px < 40:
            raise InputError(f"work_height_px must be ≥ {_HOG_WIN[1]} and face_height_px ≥ 40 px")
        if hog_scale <= 1.0 or face_scale_factor <= 1.0:
            raise InputError(
                f"hog_scale and face_scale_factor must be > 1, got {hog_scale}, {face_scale_factor}"
            )
        self.pad_frac = float(pad_frac)
        self.merge_overlap = float(merge_overlap)
        self.head_frac = float(head_frac)
        self.work_height_px = int(work_height_px)
        self.hit_threshold = float(hit_threshold)
        self.hog_scale = float(hog_scale)
        self.face_height_px = int(face_height_px)
        self.face_scale_factor = float(face_scale_factor)
        self.yolo: YoloDetector | None = None
        self.hog: cv2.HOGDescriptor | None = None
        if yolo_model is not None:
            self.yolo = YoloDetector(yolo_model, classes=["person"], min_confidence=min_confidence, iou=0.5)
        else:
            self.hog = cv2.HOGDescriptor()
            self.hog.setSVMDetector(cv2.HOGDescriptor_getDefaultPeopleDetector())
        self._clahe = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8))
        self.cascades: list[tuple[cv2.CascadeClassifier, bool]] = []
        """(cascade, run on the mirrored image too)."""
        if faces:
            for name, mirror in (
                ("haarcascade_frontalface_alt2.xml", False),
                ("haarcascade_profileface.xml", True),
            ):
                path = Path(cv2.data.haarcascades) / name
                cc = cv2.CascadeClassifier(str(path))
                if cc.empty():
                    raise InputError(f"{path}: cannot load OpenCV's face cascade")
                self.cascades.append((cc, mirror))

    # -- detection ---------------------------------------------------------------------------------------

    def people(self, bgr: np.ndarray) -> list[tuple[float, float, float, float]]:
        """Person boxes (x, y, w, h, frame px, unpadded, may overlap)."""
        bgr = as_bgr(bgr)
        if self.yolo is not None:
            return [d.box_xywh for d in self.yolo.detect(bgr)]
        assert self.hog is not None
        h, w = bgr.shape[:2]
        s = min(1.0, self.work_height_px / h)
        small = (
            bgr if s == 1.0 else cv2.resize(bgr, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)
        )
        sx, sy = small.shape[1] / w, small.shape[0] / h
        if small.shape[1] < _HOG_WIN[0] or small.shape[0] < _HOG_WIN[1]:
            return []  # smaller than one window (and OpenCV's HOG crashes on it)
        rects, _ = self.hog.detectMultiScale(
            small,
            hitThreshold=self.hit_threshold,
            winStride=(8, 8),
            padding=(8, 8),
            scale=self.hog_scale,
            groupThreshold=1,
        )
        rects = np.asarray(rects, dtype=np.float64).reshape(-1, 4)
        up = self.head_frac * rects[:, 3]  # HOG often locks onto the body below the head: grow upwards
        return [
            (x / sx, (y - u) / sy, rw / sx, (rh + u) / sy)
            for (x, y, rw, rh), u in zip(rects, up, strict=True)
        ]

    def faces(self, bgr: np.ndarray) -> list[tuple[float, float, float, float]]:
        """Face boxes (x, y, w, h, frame px, unpadded) from the frontal and profile cascades."""
        if not self.cascades:
            return []
        bgr = as_bgr(bgr)
        h, w = bgr.shape[:2]
        s = min(1.0, self.face_height_px / h)
        grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
        if s < 1.0:
            grey = cv2.resize(grey, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)
        grey = self._clahe.apply(grey)
        gw = grey.shape[1]
        sx, sy = gw / w, grey.shape[0] / h
        out = []
        for cc, mirror in self.cascades:
            for flip in (False, True) if mirror else (False,):
                g = cv2.flip(grey, 1) if flip else grey
                found = cc.detectMultiScale(
                    g, scaleFactor=self.face_scale_factor, minNeighbors=3, minSize=(20, 20)
                )
                for x, y, fw, fh in np.asarray(found, dtype=np.float64).reshape(-1, 4):
                    x = gw - x - fw if flip else x
                    out.append((x / sx, y / sy, fw / sx, fh / sy))
        return out

    def regions(self, bgr: np.ndarray) -> list[Box]:
        """The regions :meth:`redact` blurs: people and faces, padded, clamped, merged; (x, y, w, h) px."""
        bgr = as_bgr(bgr)
        hw = bgr.shape[:2]
        boxes = [pad_and_clamp(b, self.pad_frac, hw) for b in self.people(bgr) + self.faces(bgr)]
        return merge_boxes(boxes, self.merge_overlap)

    def redact(self, bgr: np.ndarray, regions: list[Box] | None = None) -> np.ndarray:
        """A copy of ``bgr`` with ``regions`` (default: :meth:`regions`) blurred; the input is not changed.

        ``regions`` given here are clamped to the frame. A grey input gives a BGR copy.
        """
        bgr = as_bgr(bgr)
        out = bgr.copy()
        hw = bgr.shape[:2]
        boxes = self.regions(bgr) if regions is None else [pad_and_clamp(b, 0.0, hw) for b in regions]
        for box in sorted(boxes, key=lambda b: b[2] * b[3]):
            blur_region(out, box)
        return out

    __call__ = redact


class RegionSchedule:
    """Regions to blur in every frame of a clip, from detections on every ``stride``-th frame.

    Frame ``k`` between two detection frames ``a ≤ k ≤ b`` gets the regions of both, and, for each pair
    of one region of ``a`` and one of ``b`` that overlap once grown by ``reach_frac`` of their size, their
    bounding box: a person walking between two detections stays covered along the way (the error is on
    the side of blurring more). Frames after the last detection frame get its regions.
    """

    def __init__(self, detections: dict[int, list[Box]], frame_hw: tuple[int, int], reach_frac: float = 1.0):
        if not detections:
            raise ValueError("RegionSchedule needs at least one detection frame")
        self.frames = np.array(sorted(detections))
        self.detections = detections
        self.frame_hw = frame_hw
        self.reach_frac = float(reach_frac)
        self._cache: dict[tuple[int, int], list[Box]] = {}

    def _between(self, a: int, b: int) -> list[Box]:
        key = (a, b)
        if key not in self._cache:
            ra, rb = self.detections[a], self.detections[b]
            boxes = list(ra) + list(rb)
            for p in ra:
                for q in rb:
                    gp = pad_and_clamp(p, self.reach_frac / 2, self.frame_hw)
                    gq = pad_and_clamp(q, self.reach_frac / 2, self.frame_hw)
                    if _overlap(gp, gq):
                        x0, y0 = min(p[0], q[0]), min(p[1], q[1])
                        x1, y1 = max(p[0] + p[2], q[0] + q[2]), max(p[1] + p[3], q[1] + q[3])
                        boxes.append((x0, y0, x1 - x0, y1 - y0))
            self._cache[key] = merge_boxes(boxes)
        return self._cache[key]

    def at(self, k: int) -> list[Box]:
        """The regions of frame ``k`` (frame px, (x, y, w, h))."""
        i = int(np.searchsorted(self.frames, k, side="right")) - 1
        if i < 0:
            return list(self.detections[int(self.frames[0])])
        a = int(self.frames[i])
        if a == k or i + 1 >= len(self.frames):
            return list(self.detections[a])
        return self._between(a, int(self.frames[i + 1]))


def _overlap(a: Box, b: Box) -> bool:
    return a[0] < b[0] + b[2] and b[0] < a[0] + a[2] and a[1] < b[1] + b[3] and b[1] < a[1] + a[3]


def detect_every(
    frames: Iterable[tuple[int, np.ndarray]], redactor: Redactor, stride: int
) -> dict[int, list[Box]]:
    """Regions of every ``stride``-th frame of ``(index, bgr)`` pairs, and of the last one."""
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    out: dict[int, list[Box]] = {}
    last: tuple[int, np.ndarray] | None = None
    for k, bgr in frames:
        if k % stride == 0:
            out[k] = redactor.regions(bgr)
            last = None
        else:
            last = (k, bgr)
    if last is not None:
        out[last[0]] = redactor.regions(last[1])
    return out
