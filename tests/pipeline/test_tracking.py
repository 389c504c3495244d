"""The PFP tracker and the KLT baseline against exact synthetic motion of tiny dots."""

import cv2
import numpy as np
import pytest

from pipeline.tracking import KltTracker, PfpTracker, TrackingParams, error_score, harris_peak

H, W = 360, 640


def _scene(seed: int = 0):
    rng = np.random.default_rng(seed)
    bg = cv2.GaussianBlur(rng.normal(0, 1, (2 * H, 2 * W)).astype(np.float32), (0, 0), 3)
    bg = (bg - bg.min()) / (bg.max() - bg.min()) * 120 + 70
    return rng, bg


def _render(rng, bg, shift, pts, sigma=0.8):
    """Background texture shifted by ``shift`` px plus dark Gaussian dots (≈ 3 px across) at ``pts``."""
    M = np.float32([[1, 0, shift[0] - W / 2], [0, 1, shift[1] - H / 2]])
    img = cv2.warpAffine(bg, M, (W, H), flags=cv2.INTER_CUBIC)
    for x, y in pts:
        x0, y0 = int(x), int(y)
        yy, xx = np.mgrid[y0 - 6 : y0 + 7, x0 - 6 : x0 + 7]
        g = np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma**2))
        img[y0 - 6 : y0 + 7, x0 - 6 : x0 + 7] = img[y0 - 6 : y0 + 7, x0 - 6 : x0 + 7] * (1 - g) + 15 * g
    return np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)


def _run(cls, params, jump=(9.0, -7.0), frames=120, seed=0):
    rng, bg = _scene(seed)
    pts0 = np.array([[60.0 + 75 * i, 150 + (i % 3) * 30] for i in range(8)])
    shifts = np.cumsum(rng.normal(0, 1.0, (frames, 2)), axis=0)
    shifts[frames // 2 :] += jump
    defl = 1.5 * np.sin(np.arange(frames) / 6.0)
    truth = [pts0 + shifts[k] + np.c_[np.zeros(8), np.full(8, defl[k])] for k in range(frames)]
    tr = cls(_render(rng, bg, shifts[0], truth[0]), truth[0] + [0.4, -0.3], params)
    x0 = tr.initial.xy
    err, val = [], []
    for k in range(1, frames):
        r = tr.step(_render(rng, bg, shifts[k], truth[k]))
        err.append(np.hypot(*((r.xy - x0) - (truth[k] - truth[0])).T))
        val.append(r.valid)
    err, val = np.array(err), np.array(val)
    rmse = float(np.sqrt(np.mean(err[val] ** 2))) if val.any() else np.inf
    return rmse, float(val.mean()), int(tr.resets.sum())


def test_error_score_is_seed_eq6():
    a = np.full((5, 5), 100.0)
    assert error_score(a, a) == 1.0
    b = a.copy()
    b[2, 2] += 255
    assert error_score(a, b) == pytest.approx(1 - 1 / 25)


def test_harris_finds_the_dot_centre():
    rng, bg = _scene()
    img = _render(rng, np.full_like(bg, 200.0), (0, 0), [(100.3, 80.6)])
    xy, response = harris_peak(img, np.array([101.0, 80.0]), 5)
    assert response > 0
    assert np.hypot(*(xy - [100.3, 80.6])) < 0.35


def test_pfp_tracks_dots_through_a_jump_without_drift():
    rmse, valid, _ = _run(PfpTracker, TrackingParams())
    assert rmse < 0.1
    assert valid > 0.98


def test_seed_velocity_prediction_loses_points_on_a_jump():
    """The seed's constant-velocity reset cannot follow a 11 px jump: the remedy is what makes it work."""
    rmse_v, valid_v, resets_v = _run(PfpTracker, TrackingParams(predict="velocity"))
    assert resets_v > 0
    assert valid_v < 0.9 or rmse_v > 1.0


def test_anchor_refinement_and_plain_frame_to_frame_both_track():
    rmse, valid, _ = _run(PfpTracker, TrackingParams(refine="none"), jump=(3.0, 2.0))
    assert rmse < 0.3 and valid > 0.98


def test_klt_baseline_runs_and_reports_its_own_positions():
    rmse, valid, resets = _run(KltTracker, TrackingParams(method="klt"), jump=(2.0, 1.0), frames=40)
    assert resets == 0
    assert np.isfinite(rmse) and 0 < valid <= 1
