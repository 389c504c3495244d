"""Undistortion against exact synthetic truth: distort ideal points with OpenCV's models, undo them."""

import numpy as np
import pytest

from pipeline.camera import Camera, undistort_or_identity

GRID = np.stack(np.meshgrid(np.linspace(0, 1919, 13), np.linspace(0, 1079, 9)), axis=-1).reshape(-1, 2)


@pytest.mark.parametrize(
    "cam",
    [
        {
            "model": "pinhole",
            "fx": 1500,
            "fy": 1490,
            "cx": 960,
            "cy": 540,
            "dist": [-0.25, 0.08, 1e-3, -5e-4, -0.01],
        },
        {
            "model": "pinhole",
            "fx": 1500,
            "fy": 1500,
            "cx": 950,
            "cy": 545,
            "skew": 0.0,
            "dist": [0.1, 0, 0, 0],
        },
        {"model": "fisheye", "fx": 800, "fy": 800, "cx": 960, "cy": 540, "dist": [0.05, -0.01, 0.002, 0.0]},
    ],
)
def test_undistort_inverts_distort(cam):
    c = Camera.from_spec(cam)
    distorted = c.distort_px(GRID)
    assert np.abs(distorted - GRID).max() > 5, "the test lens must distort noticeably"
    back = c.undistort_px(distorted)
    assert np.abs(back - GRID).max() < 1e-6


def test_no_camera_is_identity_and_nan_passes_through():
    pts = np.array([[1.0, 2.0], [np.nan, 3.0]])
    assert np.array_equal(undistort_or_identity(None, pts), pts, equal_nan=True)
    c = Camera.from_spec(
        {"model": "pinhole", "fx": 1000, "fy": 1000, "cx": 500, "cy": 400, "dist": [-0.2, 0, 0, 0, 0]}
    )
    out = c.undistort_px(np.array([[[10.0, 20.0], [np.nan, np.nan]]]))
    assert out.shape == (1, 2, 2) and np.isnan(out[0, 1]).all() and np.isfinite(out[0, 0]).all()


def test_from_spec_builds_opencv_K():
    c = Camera.from_spec({"model": "pinhole", "fx": 1000, "fy": 990, "cx": 500, "cy": 400, "skew": 2})
    assert np.array_equal(c.K, [[1000, 2, 500], [0, 990, 400], [0, 0, 1]])
    assert np.array_equal(c.dist, np.zeros(5))
    assert Camera.from_spec(None) is None
