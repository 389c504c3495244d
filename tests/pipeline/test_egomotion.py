"""The per-frame reference fit: exact for each model, outliers dropped only when they can be seen."""

import cv2
import numpy as np
import pytest

from pipeline import egomotion

WORLD = np.array([[-100.0, 150], [-100, 500], [3100, 150], [3100, 500], [1500, 700], [600, 650]])


def _homography():
    return np.array([[0.45, 0.03, 300.0], [-0.02, 0.43, 420.0], [1.2e-5, -3e-5, 1.0]])


def test_similarity_from_two_points_is_exact():
    a, theta, t = 0.47, 0.03, np.array([310.0, 455.0])
    R = a * np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    img = WORLD[[0, 2]] @ R.T + t
    M = egomotion.fit(img, WORLD[[0, 2]])
    probe = np.array([[1500.0, 0.0], [750, 200]])
    assert np.allclose(egomotion.apply(M, probe @ R.T + t), probe, atol=1e-9)
    assert np.allclose(egomotion.local_scale(M, probe @ R.T + t), 1 / a)


def test_affine_and_homography_are_exact():
    A = np.array([[0.45, 0.05, 300.0], [-0.02, 0.41, 420.0], [0, 0, 1]])
    for n, Mtrue in ((3, A), (4, _homography()), (6, _homography())):
        img = egomotion.apply(Mtrue, WORLD[:n])
        M = egomotion.fit(img, WORLD[:n])
        probe = np.array([[1500.0, 0.0], [375, 10]])
        assert np.allclose(egomotion.apply(M, egomotion.apply(Mtrue, probe)), probe, atol=1e-3), n
    assert egomotion.model_for(2) == "similarity" and egomotion.model_for(5) == "homography"
    with pytest.raises(ValueError, match="at least 2"):
        egomotion.model_for(1)


def test_disagreeing_reference_point_is_dropped():
    H = _homography()
    img = egomotion.apply(H, WORLD)
    img[4] += [6.0, -4.0]  # a mistracked reference point
    ff = egomotion.fit_frame(img, WORLD, np.ones(6, bool))
    assert ff.used.tolist() == [True, True, True, True, False, True]
    assert np.allclose(ff.M / ff.M[2, 2], np.linalg.inv(H) / np.linalg.inv(H)[2, 2], atol=1e-8)


def test_minimal_sets_are_kept_and_too_few_give_no_fit():
    img = egomotion.apply(_homography(), WORLD[:4])
    ff = egomotion.fit_frame(img, WORLD[:4], np.ones(4, bool))
    assert ff.used.all() and ff.M is not None
    ff = egomotion.fit_frame(img, WORLD[:4], np.array([True, False, False, False]))
    assert ff.M is None and not ff.used.any()
    ff = egomotion.fit_frame(img, WORLD[:4], np.array([True, False, True, False]))
    assert ff.M is not None and ff.used.sum() == 2


def test_apply_matches_cv2_perspective_transform():
    H = _homography()
    pts = np.random.default_rng(0).uniform(0, 3000, (20, 2))
    ref = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), H).reshape(-1, 2)
    assert np.allclose(egomotion.apply(H, pts), ref)
