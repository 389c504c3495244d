"""The fused KCF + DSST follower against exact synthetic truth (seed 001, ALGORITHMS §3).

Frames are built with exact geometry: a textured target composited over a textured, static background
by ``warpAffine`` (so the truth is the warp itself), or a whole frame zoomed about a point; and a wheel
of ``pipeline.synth`` (its ``<wheel>_box_*_px`` truth).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline import synth
from pipeline.following import FollowParams, FollowStep, FusedTracker, hog_features
from pipeline.video import iter_frames

H, W = 240, 400
SIDE = 40  # target side, px


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], sigma: float) -> np.ndarray:
    n = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), sigma)
    return n / n.std()


class Scene:
    """A textured square target (``SIDE`` px, scale ``s``) centred at (cx, cy) px over a static background."""

    def __init__(self, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.rng = rng
        self.bg = np.clip(128 + 25 * _smooth_noise(rng, (H, W), 3.0), 0, 255).astype(np.float32)
        tex = 128 + 60 * _smooth_noise(rng, (3 * SIDE, 3 * SIDE), 1.5)
        self.tex = np.clip(tex, 0, 255).astype(np.float32)
        mask = np.zeros_like(self.tex)
        m0 = SIDE
        mask[m0 : m0 + SIDE, m0 : m0 + SIDE] = 1.0
        self.mask = cv2.GaussianBlur(mask, (0, 0), 0.7)

    def frame(self, cx: float, cy: float, s: float = 1.0, visible: bool = True) -> np.ndarray:
        img = self.bg.copy()
        if visible:
            c = 0.5 * (self.tex.shape[1] - 1)  # the texture's centre ↦ (cx, cy), scaled by s
            m = np.array([[s, 0.0, cx - s * c], [0.0, s, cy - s * c]])
            t = cv2.warpAffine(self.tex, m, (W, H), flags=cv2.INTER_CUBIC)
            a = cv2.warpAffine(self.mask, m, (W, H), flags=cv2.INTER_LINEAR)
            img = img * (1 - a) + t * a
        img += self.rng.normal(0.0, 1.0, img.shape).astype(np.float32)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def _box(cx: float, cy: float, s: float = 1.0) -> list[float]:
    side = SIDE * s
    return [cx - 0.5 * (side - 1), cy - 0.5 * (side - 1), side, side]


def _centre(box: np.ndarray) -> np.ndarray:
    return np.asarray(box[:2]) + 0.5 * (np.asarray(box[2:]) - 1)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / (a[2] * a[3] + b[2] * b[3] - inter)


def test_known_translations_sub_pixel_and_pixel():
    """Random sub-pixel and pixel steps (up to 4 px a frame) across a static textured background."""
    scene = Scene(1)
    rng = np.random.default_rng(2)
    cx, cy = 80.3, 110.6
    trk = FusedTracker(scene.frame(cx, cy), _box(cx, cy))
    errs = []
    for _ in range(60):
        cx += rng.uniform(-3.0, 4.0)
        cy += rng.uniform(-2.0, 2.0)
        step = trk.update(scene.frame(cx, cy))
        assert isinstance(step, FollowStep) and not step.lost
        errs.append(np.hypot(*(_centre(step.box_px) - (cx, cy))))
    assert max(errs) < 0.5, max(errs)
    assert np.mean(errs) < 0.25


def test_pure_sub_pixel_shifts():
    """Steps of a fraction of a pixel, where a correlation filter's peak interpolation is weakest."""
    scene = Scene(3)
    cx, cy = 200.0, 120.0
    trk = FusedTracker(scene.frame(cx, cy), _box(cx, cy))
    for dx, dy in [(0.25, 0.0), (0.5, -0.25), (0.3, 0.3), (-0.4, 0.1), (0.1, -0.45)] * 4:
        cx, cy = cx + dx, cy + dy
        step = trk.update(scene.frame(cx, cy))
        assert np.hypot(*(_centre(step.box_px) - (cx, cy))) < 0.5


def test_known_scale_change_is_recovered():
    """The target grows by 1.35× over 50 frames while it drifts: scale within 2 %, centre within 0.5 px."""
    scene = Scene(4)
    cx, cy, s = 150.2, 120.4, 1.0
    trk = FusedTracker(scene.frame(cx, cy, s), _box(cx, cy, s))
    for k in range(50):
        s *= 1.35 ** (1 / 50)
        cx += 0.7
        cy += 0.3 * np.sin(k / 6)
        step = trk.update(scene.frame(cx, cy, s))
        assert not step.lost
    assert abs(step.box_px[2] / (SIDE * s) - 1) < 0.02
    assert abs(step.box_px[3] / (SIDE * s) - 1) < 0.02
    assert np.hypot(*(_centre(step.box_px) - (cx, cy))) < 0.5


def test_zoom_of_a_whole_wheel_frame_is_recovered(clip_factory):
    """A synth wheel in a frame zoomed 1.6× about a point off the wheel (exact isotropic scale change)."""
    d = clip_factory("static")
    truth = synth.load_truth(d / "truth.csv")
    k0 = 40
    frame = next(f.gray for f in iter_frames(d / "clip.mp4") if f.index == k0)
    box0 = np.array([truth[f"rear_box_{n}_px"][k0] for n in "xywh"])
    p0 = _centre(box0) + np.array([60.0, -40.0])
    trk = None
    for i, s in enumerate(1.6 ** np.linspace(0.0, 1.0, 60)):
        m = np.array([[s, 0.0, p0[0] * (1 - s)], [0.0, s, p0[1] * (1 - s)]])
        img = cv2.warpAffine(frame, m, (frame.shape[1], frame.shape[0]), flags=cv2.INTER_LINEAR)
        c = s * (_centre(box0) - p0) + p0
        if i == 0:
            trk = FusedTracker(img, box0)
            continue
        step = trk.update(img)
        assert not step.lost
    assert abs(step.box_px[2] / (box0[2] * s) - 1) < 0.02
    assert np.hypot(*(_centre(step.box_px) - c)) < 0.5


def test_disappearance_is_lost_without_drift_and_recovers():
    scene = Scene(5)
    cx, cy = 180.0, 100.0
    trk = FusedTracker(scene.frame(cx, cy), _box(cx, cy))
    for _ in range(10):
        cx += 1.3
        good = trk.update(scene.frame(cx, cy))
    assert not good.lost
    for _ in range(15):  # the target is gone: only the background where it was
        step = trk.update(scene.frame(cx, cy, visible=False))
        assert step.lost
        assert step.psr < trk.params.psr_lost
        np.testing.assert_array_equal(step.box_px, good.box_px)  # the last good box, no drift
    back = trk.update(scene.frame(cx + 0.8, cy - 0.6))  # it comes back near where it was lost
    assert not back.lost  # the model did not learn the background while lost
    assert np.hypot(*(_centre(back.box_px) - (cx + 0.8, cy - 0.6))) < 0.5


def test_occluder_over_the_target_is_lost():
    scene = Scene(6)
    cx, cy = 150.0, 120.0
    trk = FusedTracker(scene.frame(cx, cy), _box(cx, cy))
    for _ in range(5):
        trk.update(scene.frame(cx, cy))
    img = scene.frame(cx, cy)
    img[int(cy) - 30 : int(cy) + 30, int(cx) - 30 : int(cx) + 30] = 90  # a flat board in front of it
    step = trk.update(img)
    assert step.lost


def _wheel_run(d, wheel: str) -> tuple[np.ndarray, np.ndarray, int]:
    """Follow ``wheel`` from the first frame in which it is whole inside the image; returns the centre
    errors (px), the IoUs and the number of lost frames."""
    truth = synth.load_truth(d / "truth.csv")
    box = np.stack([truth[f"{wheel}_box_{n}_px"] for n in "xywh"], axis=1)
    trk = None
    errs, ious, lost = [], [], 0
    for f in iter_frames(d / "clip.mp4"):
        b = box[f.index]
        h, w = f.gray.shape
        inside = b[0] >= 0 and b[1] >= 0 and b[0] + b[2] <= w - 1 and b[1] + b[3] <= h - 1
        if trk is None:
            if inside:
                trk = FusedTracker(f.gray, b)
            continue
        if not inside:
            break
        step = trk.update(f.gray)
        lost += step.lost
        errs.append(np.hypot(*(_centre(step.box_px) - _centre(b))))
        ious.append(_iou(step.box_px, b))
    return np.array(errs), np.array(ious), lost


@pytest.mark.parametrize("scenario", ["static", "handheld"])
def test_synth_wheels_are_followed_over_the_crossing(clip_factory, scenario):
    d = clip_factory(scenario)
    for wheel in synth.WHEEL_IDS:
        errs, ious, lost = _wheel_run(d, wheel)
        assert len(errs) >= 40, len(errs)
        assert lost == 0
        assert errs.max() < 1.5, (wheel, errs.max())
        assert errs.mean() < 0.6, (wheel, errs.mean())
        assert ious.min() > 0.7, (wheel, ious.min())


def test_bgr_and_gray_frames_give_the_same_track():
    scene = Scene(7)
    g0, g1 = scene.frame(100.0, 100.0), scene.frame(102.5, 99.0)
    a = FusedTracker(g0, _box(100.0, 100.0)).update(g1)
    b = FusedTracker(cv2.cvtColor(g0, cv2.COLOR_GRAY2BGR), _box(100.0, 100.0)).update(
        cv2.cvtColor(g1, cv2.COLOR_GRAY2BGR)
    )
    np.testing.assert_allclose(a.box_px, b.box_px, atol=1e-6)
    assert a.box_px.shape == (4,) and a.box_px.dtype == np.float64
    assert isinstance(a.psr, float)


def test_reinit_restarts_on_a_new_box():
    scene = Scene(8)
    trk = FusedTracker(scene.frame(100.0, 100.0), _box(100.0, 100.0))
    trk.update(scene.frame(101.0, 100.0))
    trk.reinit(scene.frame(250.0, 150.0), _box(250.0, 150.0))
    step = trk.update(scene.frame(252.0, 151.0))
    assert not step.lost
    assert np.hypot(*(_centre(step.box_px) - (252.0, 151.0))) < 0.5


def test_bad_input_is_refused():
    img = np.zeros((50, 60), np.uint8)
    with pytest.raises(ValueError, match="box_px"):
        FusedTracker(img, [10, 10, 0, 5])
    with pytest.raises(ValueError, match="box_px"):
        FusedTracker(img, [np.nan, 10, 5, 5])
    with pytest.raises(ValueError, match="frame"):
        FusedTracker(np.zeros((50, 60, 4), np.uint8), [10, 10, 5, 5])
    with pytest.raises(ValueError, match="n_scales"):
        FollowParams(n_scales=32)
    with pytest.raises(ValueError, match="learning_rate"):
        FollowParams(learning_rate=1.5)


def test_hog_features_batch_matches_single_and_shape():
    rng = np.random.default_rng(0)
    batch = (rng.random((3, 32, 24)) * 255).astype(np.float32)
    f = hog_features(batch, 4, 9)
    assert f.shape == (3, 9 + 5, 8, 6) and f.dtype == np.float32
    np.testing.assert_allclose(f[1], hog_features(batch[1], 4, 9), atol=1e-6)
    # a gradient-free patch has no orientation energy
    flat = hog_features(np.full((16, 16), 77.0, np.float32), 4, 9)
    assert np.abs(flat[:13]).max() < 1e-3
