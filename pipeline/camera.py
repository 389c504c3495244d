"""Lens models: intrinsics and undistortion of pixel coordinates (OpenCV's pinhole and fisheye models).

Pixels follow OpenCV's convention: x right, y down, (0, 0) the centre of the top-left pixel.
``K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]`` (seed 000 Eq. 11 prints it transposed).
Undistorted coordinates are returned as pixels of the ideal, distortion-free camera with the same K.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np

# Tight criteria: the default 5 iterations of cv2.undistortPoints leave ~0.1 px errors at strong distortion.
_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


@dataclass(frozen=True)
class Camera:
    """Intrinsics of one lens: ``model`` is ``"pinhole"`` (dist k1, k2, p1, p2[, k3, ...]) or
    ``"fisheye"`` (dist k1..k4, OpenCV's equidistant model r = f·θ·(1 + k1θ² + ...))."""

    model: Literal["pinhole", "fisheye"]
    K: np.ndarray
    dist: np.ndarray

    @classmethod
    def from_spec(cls, cam: Any) -> Camera | None:
        """Build from the spec's ``camera`` object (a pydantic model or a dict); ``None`` stays ``None``."""
        if cam is None:
            return None
        d = cam if isinstance(cam, dict) else cam.model_dump()
        K = np.array(
            [[d["fx"], d.get("skew", 0.0) or 0.0, d["cx"]], [0.0, d["fy"], d["cy"]], [0.0, 0.0, 1.0]],
            dtype=np.float64,
        )
        dist = np.asarray(d.get("dist") or [], dtype=np.float64)
        if d["model"] == "pinhole" and dist.size == 0:
            dist = np.zeros(5)
        return cls(model=d["model"], K=K, dist=dist)

    def undistort_px(self, pts: np.ndarray) -> np.ndarray:
        """Distorted image pixels (..., 2) → pixels of the ideal pinhole camera K (same shape).

        NaN inputs give NaN outputs."""
        pts = np.asarray(pts, dtype=np.float64)
        shape = pts.shape
        flat = pts.reshape(-1, 1, 2)
        out = np.full_like(flat, np.nan)
        ok = np.isfinite(flat).all(axis=2).ravel()
        if ok.any():
            src = np.ascontiguousarray(flat[ok])
            if self.model == "fisheye":
                und = cv2.fisheye.undistortPoints(src, self.K, self.dist[:4], P=self.K, criteria=_CRITERIA)
            else:
                und = cv2.undistortPoints(src, self.K, self.dist, None, None, self.K, _CRITERIA)
            out[ok] = und
        return out.reshape(shape)

    def distort_px(self, pts: np.ndarray) -> np.ndarray:
        """Ideal pinhole pixels (..., 2) → distorted image pixels (the inverse of :meth:`undistort_px`)."""
        pts = np.asarray(pts, dtype=np.float64)
        shape = pts.shape
        flat = pts.reshape(-1, 2)
        Kinv = np.linalg.inv(self.K)
        hom = np.c_[flat, np.ones(len(flat))] @ Kinv.T
        rays = np.ascontiguousarray(hom.reshape(-1, 1, 3))
        zero = np.zeros(3)
        if self.model == "fisheye":
            img, _ = cv2.fisheye.projectPoints(rays, zero, zero, self.K, self.dist[:4])
        else:
            img, _ = cv2.projectPoints(rays, zero, zero, self.K, self.dist)
        return img.reshape(shape)


def undistort_or_identity(camera: Camera | None, pts: np.ndarray) -> np.ndarray:
    """``camera.undistort_px(pts)``, or ``pts`` unchanged when there is no lens model."""
    return np.asarray(pts, dtype=np.float64) if camera is None else camera.undistort_px(pts)
