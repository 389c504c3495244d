"""Camera calibration from a checkerboard clip or a folder of images (seed 000 Step 5's intrinsics).

The result is the job spec's ``camera`` object (CONTRACT §2), validated by :mod:`pipeline.spec`, so a
``camera.json`` written by :func:`write_camera` drops straight into a spec. The steps:

1. **Candidates.** The clip is decoded once; it is cut into at most ``max_candidates`` equal runs of
   frames and the sharpest frame of each run (variance of the Laplacian) is kept. A folder of images
   is taken in name order, thinned the same way.
2. **Detection.** ``cv2.findChessboardCornersSB`` finds the board's inner corners (``board`` = (cols, rows),
   as OpenCV counts them), ``cv2.cornerSubPix`` refines them and a blurred X-junction model fitted on the
   pixels refines them again (:mod:`pipeline.board_corners`: 0.01 px RMS against cornerSubPix's 0.04 px
   on the synthetic renders, whose remaining bias limited the distortion at the frame's corners); the
   candidates are examined in an order spread over the clip, so a wrong ``board`` size or a clip with no
   board is diagnosed after a dozen frames. A view whose edges are more than 1.5× as wide as the median
   view's (``cv2.estimateChessboardSharpness``: motion blur, defocus) is dropped.
3. **Selection.** Up to ``max_views`` views that spread over the frame and over the board's poses
   (the default keeps up to 200: the frame's corners, where the distortion is extrapolated beyond the
   nearest board corner, need many views; ``bench/calibration.py``):
   greedy farthest-point selection in (board centre x, y as fractions of the frame, apparent size,
   tilt about the two axes from the ratio of opposite edge lengths).
4. **Calibration.** ``cv2.calibrateCamera`` (k1, k2, p1, p2, k3; no skew) or ``cv2.fisheye.calibrate``
   (k1..k4); a view whose reprojection RMS is over 3× the median (and over 0.5 px) is dropped once and
   the calibration repeated; then single corners more than :data:`CORNER_OUTLIER_FACTOR` × the median
   corner's error off (and over :data:`MIN_CORNER_OUTLIER_PX`) are left out and it is repeated again.

Reported: the RMS reprojection error (px) over all corners of the views used, the views used (frame,
time, sharpness, their own RMS), and warnings when the corners do not cover the frame (distortion is
extrapolated there) or the error is high. Pixels follow OpenCV's convention: (0, 0) is the centre of the
top-left pixel; ``square_mm`` only scales the board's poses (it does not change the intrinsics).
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from pydantic import TypeAdapter, ValidationError

from .board_corners import refine_board_corners
from .errors import CancelFn, Cancelled, InputError, ProgressFn
from .spec import Camera as CameraSpec

MIN_VIEWS = 5
"""Fewer usable views than this is an error."""
MAX_RMS_PX = 0.5
"""A reprojection RMS above this (px) gives a warning."""
MIN_CORNER_OUTLIER_PX = 0.25
CORNER_OUTLIER_FACTOR = 8.0
"""A corner whose reprojection error is above both this (px) and this many times the median corner's
is left out and the calibration repeated."""
MIN_COVERAGE = 0.75
"""Fraction of the frame's cells (an 8×6 grid) that the corners must touch, else a warning."""
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
_CANDIDATE_BYTES = 256 << 20
"""Memory budget for the candidate frames kept from one pass over a clip, bytes."""
_PROBE_FRAMES = 12
"""Examined candidates without any detection after which the input is diagnosed (wrong size, no board)."""
_SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE
_CAMERA = TypeAdapter(CameraSpec)
_READ, _DETECT = 0.45, 0.45
"""Shares of the progress fraction: reading the candidates, detecting the board (the solve: the rest)."""



class _Progress:
    """``on_progress(stage, fraction of the whole calibration)`` and ``should_cancel()`` (raising
    Cancelled), both optional; called per frame, per candidate and per solve."""

    def __init__(self, on_progress: ProgressFn | None, should_cancel: CancelFn | None) -> None:
        self.on_progress, self.should_cancel = on_progress, should_cancel

    def __call__(self, stage: str, fraction: float) -> None:
        if self.should_cancel is not None and self.should_cancel():
            raise Cancelled(f"calibration cancelled while it was at {stage}")
        if self.on_progress is not None:
            self.on_progress(stage, min(1.0, max(0.0, fraction)))


@dataclass(frozen=True)
class View:
    """One detected board: ``index`` (frame number or image position), ``name`` (``frame 12`` or a file
    name), ``t_s`` (s, None for images), ``laplacian_var`` (frame sharpness), ``edge_px`` (mean edge width of
    the board, px: lower is sharper), ``corners`` (cols·rows, 2) px in OpenCV's order."""

    index: int
    name: str
    t_s: float | None
    laplacian_var: float
    edge_px: float
    corners: np.ndarray


@dataclass
class Calibration:
    """The outcome of :func:`calibrate`. ``camera`` is the spec's ``camera`` object (a JSON-ready dict);
    ``rms_px`` the RMS reprojection error over the corners used (all but the outliers left out); ``views``
    those views with ``view_rms_px`` their own RMS (same order); ``coverage`` the fraction of the frame's
    8×6 cells that hold a corner; ``warnings`` one line each."""

    camera: dict[str, Any]
    model: Literal["pinhole", "fisheye"]
    image_size: tuple[int, int]
    board: tuple[int, int]
    square_mm: float
    rms_px: float
    views: list[View]
    view_rms_px: list[float]
    coverage: float
    corner_coverage: list[bool]
    frames_read: int
    candidates: int
    detected: int
    rejected: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def report(self) -> dict[str, Any]:
        """A JSON-ready summary (what ``vbi calibrate --report`` writes)."""
        return {
            "camera": self.camera,
            "model": self.model,
            "image_size": list(self.image_size),
            "board": list(self.board),
            "square_mm": self.square_mm,
            "rms_px": round(self.rms_px, 5),
            "frames_read": self.frames_read,
            "candidates": self.candidates,
            "detected": self.detected,
            "rejected": dict(self.rejected),
            "coverage": round(self.coverage, 4),
            "frame_corners_covered": list(self.corner_coverage),
            "views": [
                {"index": v.index, "name": v.name, "t_s": v.t_s, "laplacian_var": round(v.laplacian_var, 2),
                 "edge_px": round(v.edge_px, 3), "rms_px": round(r, 5)}
                for v, r in zip(self.views, self.view_rms_px, strict=True)
            ],
            "warnings": list(self.warnings),
        }


# ----------------------------------------------------------------------------------------------
# Arguments


def parse_board(text: str) -> tuple[int, int]:
    """``"9x6"`` (or ``9×6``, ``9,6``) → (9, 6): inner corners (cols, rows), each ≥ 2."""
    m = re.fullmatch(r"\s*(\d+)\s*[x×X,]\s*(\d+)\s*", str(text))
    if not m:
        raise InputError(f"--board: expected COLSxROWS inner corners such as 9x6, got {text!r}")
    cols, rows = int(m.group(1)), int(m.group(2))
    if cols < 2 or rows < 2:
        raise InputError(f"--board: at least 2×2 inner corners are needed, got {cols}×{rows}")
    return cols, rows


def board_points_mm(board: tuple[int, int], square_mm: float) -> np.ndarray:
    """Board corners in mm (z = 0) in OpenCV's order (cols fastest); shape (cols·rows, 3) float64."""
    cols, rows = board
    g = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float64) * square_mm
    return np.c_[g, np.zeros(len(g))]


# ----------------------------------------------------------------------------------------------
# Frames


def laplacian_variance(gray: np.ndarray) -> float:
    """Sharpness of a gray image: the variance of its Laplacian (3×3 aperture), DN²."""
    return float(cv2.Laplacian(gray, cv2.CV_32F).var())


@dataclass
class _Candidate:
    index: int
    name: str
    t_s: float | None
    laplacian_var: float
    gray: np.ndarray | None = None
    path: Path | None = None

    def image(self) -> np.ndarray:
        if self.gray is not None:
            return self.gray
        img = cv2.imread(str(self.path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise InputError(f"{self.name}: not a readable image")
        return img


def _image_files(folder: Path) -> list[Path]:
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise InputError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)}) in the folder")
    return files


def _candidates_from_images(
    folder: Path, max_candidates: int, report: _Progress
) -> tuple[list[_Candidate], tuple[int, int], int]:
    files = _image_files(folder)
    cands: list[_Candidate] = []
    size: tuple[int, int] | None = None
    bins = np.array_split(np.arange(len(files)), min(max_candidates, len(files)))
    for b in bins:
        best: _Candidate | None = None
        for i in b:
            report("read", _READ * int(i) / len(files))
            p = files[int(i)]
            img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise InputError(f"{p.name}: not a readable image")
            wh = (img.shape[1], img.shape[0])
            if size is None:
                size = wh
            elif wh != size:
                raise InputError(
                    f"{p.name}: {wh[0]}×{wh[1]} px, but {files[0].name} is {size[0]}×{size[1]}: "
                    "every image must come from the same camera at the same size"
                )
            c = _Candidate(int(i), p.name, None, laplacian_variance(img), path=p)
            if best is None or c.laplacian_var > best.laplacian_var:
                best = c
        if best is not None:
            cands.append(best)
    assert size is not None
    return cands, size, len(files)


def _candidates_from_clip(
    path: Path, max_candidates: int, report: _Progress
) -> tuple[list[_Candidate], tuple[int, int], int]:
    from .video import iter_frames, probe

    info = probe(path)
    frame_bytes = max(info.width * info.height, 1)
    n_cand = max(1, min(max_candidates, _CANDIDATE_BYTES // frame_bytes, info.frames))
    run = info.frames / n_cand
    best: dict[int, _Candidate] = {}
    count = 0
    for fr in iter_frames(path):
        report("read", _READ * fr.index / max(info.frames, 1))
        count += 1
        b = min(int(fr.index / run), n_cand - 1)
        s = laplacian_variance(fr.gray)
        cur = best.get(b)
        if cur is None or s > cur.laplacian_var:
            best[b] = _Candidate(fr.index, f"frame {fr.index}", round(float(fr.t_s), 6), s,
                                 gray=fr.gray.copy())
    return [best[b] for b in sorted(best)], (info.width, info.height), count


def _spread_order(n: int) -> list[int]:
    """0..n−1 in an order that spreads over the range early (bit-reversed / van der Corput)."""
    if n <= 1:
        return list(range(n))
    keys = []
    for i in range(n):
        x, denom, k = 0.0, 1.0, i
        while k:
            denom *= 2
            x += (k & 1) / denom
            k >>= 1
        keys.append(x)
    return [int(i) for i in np.argsort(keys, kind="stable")]


# ----------------------------------------------------------------------------------------------
# Detection and selection


def detect_board(
    gray: np.ndarray, board: tuple[int, int], *, refine: Literal["xjunction", "subpix"] = "xjunction"
) -> np.ndarray | None:
    """The board's inner corners (cols·rows, 2) px float64, or None when the board is not found.

    ``findChessboardCornersSB`` finds the board; ``cornerSubPix`` then refines each corner in a window of
    about 0.3 of the local square size (SB's own corners are ~0.2 px RMS off on ideal renders, these
    ~0.04 px with a 1 px optical blur), and unless ``refine="subpix"``
    :func:`pipeline.board_corners.refine_board_corners` fits each X-junction (~0.01 px).
    """
    ok, corners = cv2.findChessboardCornersSB(gray, board, flags=_SB_FLAGS)
    if not ok or corners is None:
        return None
    cols, rows = board
    g = corners.reshape(rows, cols, 2).astype(np.float64)
    spacing = min(float(np.linalg.norm(np.diff(g, axis=1), axis=2).min()),
                  float(np.linalg.norm(np.diff(g, axis=0), axis=2).min()))
    half = int(np.clip(0.3 * spacing, 2, 10))
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-6)
    refined = cv2.cornerSubPix(gray, corners.astype(np.float32).copy(), (half, half), (-1, -1), crit)
    out = refined.reshape(-1, 2).astype(np.float64)
    return refine_board_corners(gray, out, board) if refine == "xjunction" else out


def _other_board(images: list[np.ndarray]) -> tuple[int, int] | None:
    """The size (cols, rows) of a checkerboard seen in one of ``images``, whatever its size, or None."""
    flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_LARGER
    for img in images:
        ok, _, meta = cv2.findChessboardCornersSBWithMeta(img, (3, 3), flags)
        if ok and meta is not None:
            rows, cols = meta.shape[:2]  # meta: one cell per inner corner
            return int(cols), int(rows)
    return None


def _pose_features(corners: np.ndarray, board: tuple[int, int], size: tuple[int, int]) -> np.ndarray:
    """(x, y, size, tilt_x, tilt_y): centre as fractions of the frame, sqrt(board area / frame area), and
    the log ratios of opposite edge lengths (≈ tilt about the board's y and x axes)."""
    cols, rows = board
    g = corners.reshape(rows, cols, 2)
    w, h = size
    quad = np.array([g[0, 0], g[0, -1], g[-1, -1], g[-1, 0]])
    area = 0.5 * abs(np.cross(quad[2] - quad[0], quad[3] - quad[1]))
    top, right = np.linalg.norm(quad[1] - quad[0]), np.linalg.norm(quad[2] - quad[1])
    bottom, left = np.linalg.norm(quad[2] - quad[3]), np.linalg.norm(quad[3] - quad[0])
    c = corners.mean(axis=0)
    return np.array([c[0] / w, c[1] / h, math.sqrt(area / (w * h)), math.log(right / left),
                     math.log(bottom / top)])


_FEATURE_WEIGHTS = np.array([1.0, 1.0, 2.0, 1.0, 1.0])


def select_views(
    views: list[View], board: tuple[int, int], size: tuple[int, int], max_views: int
) -> list[View]:
    """Up to ``max_views`` views spread over positions and poses: greedy farthest-point selection in the
    weighted pose features, starting from the sharpest view (smallest ``edge_px``)."""
    if len(views) <= max_views:
        return list(views)
    f = np.stack([_pose_features(v.corners, board, size) for v in views]) * _FEATURE_WEIGHTS
    first = int(np.argmin([v.edge_px for v in views]))
    chosen = [first]
    d = np.linalg.norm(f - f[first], axis=1)
    while len(chosen) < max_views:
        nxt = int(np.argmax(d))
        chosen.append(nxt)
        d = np.minimum(d, np.linalg.norm(f - f[nxt], axis=1))
    return [views[i] for i in sorted(chosen)]


def coverage(
    views: list[View], size: tuple[int, int], cells: tuple[int, int] = (8, 6)
) -> tuple[float, list[bool]]:
    """Fraction of the frame's ``cells`` grid holding at least one corner, and whether each of the frame's
    four corner cells does (top-left, top-right, bottom-right, bottom-left)."""
    w, h = size
    nx, ny = cells
    hit = np.zeros((ny, nx), bool)
    for v in views:
        ix = np.clip((v.corners[:, 0] + 0.5) / w * nx, 0, nx - 1).astype(int)
        iy = np.clip((v.corners[:, 1] + 0.5) / h * ny, 0, ny - 1).astype(int)
        hit[iy, ix] = True
    corners = [bool(hit[0, 0]), bool(hit[0, -1]), bool(hit[-1, -1]), bool(hit[-1, 0])]
    return float(hit.mean()), corners


# ----------------------------------------------------------------------------------------------
# Calibration


def _calibrate_once(
    model: str, obj: np.ndarray, views: list[View], size: tuple[int, int],
    masks: list[np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], float]:
    """(K, dist, per-view residuals px of every corner (NaN where masked out), RMS px over the corners
    used) for one set of views; ``masks`` (one boolean array per view) leaves corners out."""
    if masks is None:
        masks = [np.ones(len(obj), bool) for _ in views]
    img = [v.corners[m].astype(np.float64) for v, m in zip(views, masks, strict=True)]
    objs = [obj[m] for m in masks]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    try:
        if model == "fisheye":
            flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
            _, K, D, rvecs, tvecs = cv2.fisheye.calibrate(
                [o.reshape(-1, 1, 3) for o in objs], [p.reshape(-1, 1, 2) for p in img], size,
                np.eye(3), np.zeros(4), flags=flags, criteria=crit,
            )
        else:
            _, K, D, rvecs, tvecs = cv2.calibrateCamera(
                [o.astype(np.float32) for o in objs], [p.astype(np.float32) for p in img], size,
                None, None, flags=0, criteria=crit,
            )
    except cv2.error as err:
        reason = str(err).strip().splitlines()[-1] if str(err).strip() else "OpenCV error"
        raise InputError(f"the calibration failed on these views ({reason}); film the board at more "
                         "distinct angles") from None
    residuals = []
    sq, count = 0.0, 0
    for v, m, r, t in zip(views, masks, rvecs, tvecs, strict=True):
        if model == "fisheye":
            proj, _ = cv2.fisheye.projectPoints(obj.reshape(-1, 1, 3), r, t, K, D)
        else:
            proj, _ = cv2.projectPoints(obj, r, t, K, D)
        e = np.linalg.norm(proj.reshape(-1, 2) - v.corners, axis=1)
        sq += float(np.sum(e[m] ** 2))
        count += int(m.sum())
        residuals.append(np.where(m, e, np.nan))
    return K, np.asarray(D, np.float64).ravel(), residuals, math.sqrt(sq / count)


def _view_rms(residuals: list[np.ndarray]) -> list[float]:
    return [float(np.sqrt(np.nanmean(e**2))) for e in residuals]


def _camera_object(model: str, K: np.ndarray, D: np.ndarray) -> dict[str, Any]:
    """The spec's ``camera`` object, validated by :mod:`pipeline.spec` (raises InputError if it is not)."""
    d: dict[str, Any] = {"model": model, "fx": float(K[0, 0]), "fy": float(K[1, 1]),
                         "cx": float(K[0, 2]), "cy": float(K[1, 2])}
    if model == "pinhole":
        d["skew"] = 0.0
        d["dist"] = [float(x) for x in D[:5]]
    else:
        d["dist"] = [float(x) for x in D[:4]]
    try:
        return _CAMERA.validate_python(d).model_dump(mode="json")
    except ValidationError as err:
        raise InputError(f"the calibration gave an invalid camera ({err.errors()[0]['msg']})") from None


def calibrate(
    source: str | os.PathLike[str],
    board: tuple[int, int],
    square_mm: float,
    *,
    model: Literal["pinhole", "fisheye"] = "pinhole",
    max_views: int = 200,
    max_candidates: int = 200,
    refine: Literal["xjunction", "subpix"] = "xjunction",
    on_progress: ProgressFn | None = None,
    should_cancel: CancelFn | None = None,
) -> Calibration:
    """Calibrate a camera from a checkerboard clip or a folder of images (see the module docstring).

    ``board``: inner corners (cols, rows); ``square_mm``: the side of one square, mm. ``refine``: the corner
    refinement (``"subpix"``: ``cv2.cornerSubPix`` alone, the baseline of ``bench/calibration.py``).
    ``on_progress(stage, fraction)`` (stages ``read``, ``detect``, ``solve``; the fraction of the whole
    calibration, 0..1) is called per frame, candidate and solve; ``should_cancel()`` is polled as often and,
    when it returns True, Cancelled is raised (OpenCV's solve itself cannot be interrupted). Raises
    InputError
    for a missing or unreadable source, no board found, a board of another size, fewer than
    :data:`MIN_VIEWS` usable views, or a calibration that fails.
    """
    src = Path(source)
    if model not in ("pinhole", "fisheye"):
        raise InputError(f"model must be 'pinhole' or 'fisheye', got {model!r}")
    if not (isinstance(square_mm, int | float) and math.isfinite(square_mm) and square_mm > 0):
        raise InputError(f"--square-mm must be a positive number of mm, got {square_mm}")
    if not src.exists():
        raise InputError(f"{src}: no such file or folder")
    if refine not in ("xjunction", "subpix"):
        raise InputError(f"refine must be 'xjunction' or 'subpix', got {refine!r}")
    if max_views < MIN_VIEWS:
        raise InputError(f"max_views must be at least {MIN_VIEWS}, got {max_views}")
    report = _Progress(on_progress, should_cancel)
    if src.is_dir():
        cands, size, n_read = _candidates_from_images(src, max_candidates, report)
    else:
        cands, size, n_read = _candidates_from_clip(src, max_candidates, report)
    name = src.name
    cols, rows = board

    views: list[View] = []
    examined = 0
    for i in _spread_order(len(cands)):
        report("detect", _READ + _DETECT * examined / len(cands))
        c = cands[i]
        img = c.image()
        corners = detect_board(img, board, refine=refine)
        examined += 1
        if corners is not None:
            sharp = cv2.estimateChessboardSharpness(img, board, corners.astype(np.float32).reshape(-1, 1, 2))
            views.append(View(c.index, c.name, c.t_s, c.laplacian_var, float(sharp[0][0]), corners))
        elif not views and examined == min(_PROBE_FRAMES, len(cands)):
            _diagnose(name, board, [cands[j] for j in _spread_order(len(cands))[:3]], examined, len(cands))
    if not views:
        _diagnose(name, board, [], examined, len(cands))
    views.sort(key=lambda v: v.index)
    detected = len(views)
    rejected: dict[str, int] = {}
    med_edge = float(np.median([v.edge_px for v in views]))
    sharp_views = [v for v in views if v.edge_px <= 1.5 * med_edge]
    if len(sharp_views) < len(views):
        rejected["blurred"] = len(views) - len(sharp_views)
    if len(sharp_views) < MIN_VIEWS:
        raise InputError(
            f"{name}: only {len(sharp_views)} usable views of the {cols}×{rows} board (need at least "
            f"{MIN_VIEWS}; found it in {detected} of {len(cands)} frames examined): film the board in more "
            "places and poses"
        )
    used = select_views(sharp_views, board, size, max_views)
    obj = board_points_mm(board, float(square_mm))
    report("solve", _READ + _DETECT)
    K, D, res, rms = _calibrate_once(model, obj, used, size)
    errs = _view_rms(res)
    med = float(np.median(errs))
    keep = [v for v, e in zip(used, errs, strict=True) if not (e > 3 * med and e > MAX_RMS_PX)]
    if len(keep) < len(used) and len(keep) >= MIN_VIEWS:
        rejected["outliers"] = len(used) - len(keep)
        used = keep
        report("solve", _READ + _DETECT + 0.03)
        K, D, res, rms = _calibrate_once(model, obj, used, size)
    # single corners that the detector put on the wrong spot (a few px off at a strongly compressed
    # fisheye edge, measured) are left out one by one: far beyond the corners' own scatter
    limit = max(MIN_CORNER_OUTLIER_PX, CORNER_OUTLIER_FACTOR * float(np.nanmedian(np.concatenate(res))))
    masks = [~(e > limit) for e in res]
    dropped = sum(int((~m).sum()) for m in masks)
    if dropped and all(m.sum() >= 4 for m in masks):
        rejected["corners"] = dropped
        report("solve", _READ + _DETECT + 0.06)
        K, D, res, rms = _calibrate_once(model, obj, used, size, masks)
    errs = _view_rms(res)
    camera = _camera_object(model, K, D)
    cov, corner_cov = coverage(used, size)
    warnings = []
    if cov < MIN_COVERAGE or not all(corner_cov):
        missing = [n for n, ok in zip(("top-left", "top-right", "bottom-right", "bottom-left"), corner_cov,
                                      strict=True) if not ok]
        where = f"; no corner near the frame's {', '.join(missing)} corner(s)" if missing else ""
        warnings.append(
            f"the views cover {cov:.0%} of the frame{where}: the distortion is extrapolated there; "
            "film the board near the edges and corners too"
        )
    if rms > MAX_RMS_PX:
        warnings.append(f"high reprojection error: RMS {rms:.2f} px (> {MAX_RMS_PX} px); check the board is "
                        "flat and the frames sharp")
    if len(used) < 10:
        warnings.append(f"only {len(used)} views used; 15 or more give steadier intrinsics")
    report("done", 1.0)
    return Calibration(
        camera=camera, model=model, image_size=size, board=board, square_mm=float(square_mm), rms_px=rms,
        views=used, view_rms_px=errs, coverage=cov, corner_coverage=corner_cov, frames_read=n_read,
        candidates=len(cands), detected=detected, rejected=rejected, warnings=warnings,
    )


def _diagnose(name: str, board: tuple[int, int], probe: list[_Candidate], examined: int, total: int) -> None:
    """Raise the InputError for a clip where the board was not found: another size, or none at all."""
    cols, rows = board
    other = _other_board([c.image() for c in probe])
    if other is not None and min(other) >= 4 and set(other) != {cols, rows}:  # 3×3: building windows
        raise InputError(
            f"{name}: no {cols}×{rows} checkerboard found, but a board with {other[0]}×{other[1]} inner "
            f"corners is visible: check --board (inner corners, COLSxROWS)"
        )
    raise InputError(
        f"{name}: no {cols}×{rows} checkerboard found in {examined} of its {total} candidate frames "
        "(--board counts inner corners: a board of 10×7 squares is 9x6)"
    )


def write_camera(calibration: Calibration, path: str | os.PathLike[str]) -> Path:
    """Write ``camera.json`` (exactly the spec's ``camera`` object) atomically; returns its path."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(calibration.camera, indent=2) + "\n")
        os.replace(tmp, p)
    finally:
        tmp.unlink(missing_ok=True)
    return p


def undistortion_error_px(
    calibrated: dict[str, Any], truth: dict[str, Any], size: tuple[int, int], step_px: int = 8
) -> np.ndarray:
    """Distance (px) between a grid of points over the whole frame (every ``step_px``, edges included)
    undistorted with the ``calibrated`` camera and with the ``truth`` (each to its own ideal pixels, as
    ``Camera.undistort_px`` does for the pipeline); shape (points,)."""
    from .camera import Camera

    w, h = size
    xs = np.unique(np.r_[np.arange(0, w, step_px), w - 1]).astype(np.float64)
    ys = np.unique(np.r_[np.arange(0, h, step_px), h - 1]).astype(np.float64)
    pts = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    a = Camera.from_spec(calibrated).undistort_px(pts)
    b = Camera.from_spec(truth).undistort_px(pts)
    return np.linalg.norm(a - b, axis=1)
