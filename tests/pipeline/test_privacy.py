"""Redactor: the people of bus.jpg are found and blurred beyond recognition; nothing else changes."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.privacy import Redactor, blur_region, merge_boxes, pad_and_clamp
from pipeline.synth import Scene, scenario_config
from tests.pipeline.test_detection import write_const_model

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"
YOLO = DATA / "yolov8n_int8.onnx"
BUS = DATA / "bus.jpg"
needs_data = pytest.mark.skipif(
    not (YOLO.is_file() and BUS.is_file()),
    reason=f"real test data absent ({DATA}: yolov8n_int8.onnx, bus.jpg; see ../shared/data/README.md)",
)


def _xywh(cx: float, cy: float, w: float, h: float) -> tuple[int, int, int, int]:
    return (round(cx - w / 2), round(cy - h / 2), round(w), round(h))


# The three people of shared/data/README.md's table, plus the person cut by the left edge (a patterned coat,
# 0 ≤ x < 61 px; the same model finds it at score 0.34–0.47 depending on the padding, below the table's 0.4).
PEOPLE = [
    _xywh(740, 629, 139, 498),
    _xywh(149, 649, 197, 507),
    _xywh(283, 632, 123, 452),
    (0, 553, 61, 317),
]


@pytest.fixture(scope="module")
def bus() -> np.ndarray:
    return cv2.imread(str(BUS))


@pytest.fixture(scope="module", params=["default", "yolo"])
def redactor(request) -> Redactor:
    return Redactor() if request.param == "default" else Redactor(YOLO)


def _mask(regions, shape) -> np.ndarray:
    m = np.zeros(shape[:2], bool)
    for x, y, w, h in regions:
        m[y : y + h, x : x + w] = True
    return m


def _lap_var(img: np.ndarray, box) -> float:
    x, y, w, h = box
    lap = cv2.Laplacian(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), cv2.CV_64F)
    return float(lap[y : y + h, x : x + w].var())


@needs_data
def test_every_person_is_covered(bus, redactor):
    regions = redactor.regions(bus)
    m = _mask(regions, bus.shape)
    for x, y, w, h in PEOPLE:
        assert m[y : y + h, x : x + w].mean() >= 0.8, ((x, y, w, h), regions)
    for x, y, w, h in regions:
        assert 0 <= x and 0 <= y and w > 0 and h > 0 and x + w <= bus.shape[1] and y + h <= bus.shape[0]


@needs_data
def test_redact_blurs_people_and_leaves_the_rest(bus, redactor):
    before = bus.copy()
    regions = redactor.regions(bus)
    out = redactor.redact(bus)
    assert np.array_equal(bus, before), "the input was changed"
    assert out.shape == bus.shape and out.dtype == np.uint8
    for box in PEOPLE:
        assert _lap_var(out, box) <= 0.1 * _lap_var(bus, box), box
    outside = ~_mask(regions, bus.shape)
    assert outside.any() and np.array_equal(out[outside], bus[outside])
    assert np.array_equal(redactor.redact(bus, regions), out)


@needs_data
def test_yolo_redactor_blurs_less_of_the_background(bus):
    area = _mask(Redactor(YOLO).regions(bus), bus.shape).mean()
    assert area < 0.5  # the three people, the edge one and their faces: about 36 % of this photo


@pytest.mark.parametrize("kind", ["default", "yolo"])
def test_a_scene_without_people_stays_nearly_unchanged(kind):
    if kind == "yolo" and not YOLO.is_file():
        pytest.skip(f"{YOLO} absent (see ../shared/data/README.md)")
    frame = Scene(scenario_config("static", width=640, height=360, duration_s=0.2)).render_frame(0)
    r = Redactor() if kind == "default" else Redactor(YOLO)
    out = r.redact(frame)
    assert (out != frame).any(axis=2).mean() < 0.03


def test_blur_is_many_to_one():
    """Two different textures with the same block means come out identical: nothing to invert."""
    rng = np.random.default_rng(0)
    a = rng.integers(40, 215, (120, 160, 3), dtype=np.uint8)
    box = (20, 20, 80, 80)  # short side 80 → blocks of 10 px
    checker = np.where((np.add.outer(np.arange(80), np.arange(80)) % 2) == 0, 30, -30)[..., None]
    b = a.copy()
    b[20:100, 20:100] = (a[20:100, 20:100].astype(int) + checker).astype(np.uint8)
    assert (a[20:100, 20:100] != b[20:100, 20:100]).all()
    ra, rb = a.copy(), b.copy()
    blur_region(ra, box)
    blur_region(rb, box)
    assert np.abs(ra.astype(int) - rb.astype(int)).max() <= 1
    inner = (22, 22, 76, 76)  # the Laplacian at the edge sees the untouched outside
    assert _lap_var(ra, inner) < 0.01 * _lap_var(a, inner)
    assert np.array_equal(ra[:20], a[:20]) and np.array_equal(ra[:, 100:], a[:, 100:])


def test_merge_and_pad():
    # a face inside a person → one box; a neighbour overlapping a little → kept apart
    person, face, neighbour = (100, 100, 50, 150), (110, 105, 20, 20), (140, 100, 50, 150)
    merged = merge_boxes([person, face, neighbour])
    assert sorted(merged) == sorted([person, neighbour])
    assert merge_boxes([(0, 0, 10, 10), (5, 0, 10, 10), (10, 0, 10, 10)]) == [(0, 0, 20, 10)]
    assert merge_boxes([(0, 0, 10, 10), (10, 0, 10, 10)]) == [(0, 0, 10, 10), (10, 0, 10, 10)]
    assert merge_boxes([(0, 0, 0, 10)]) == []
    assert pad_and_clamp((10.5, 20, 100, 50), 0.1, (100, 200)) == (0, 15, 121, 60)
    assert pad_and_clamp((150, 80, 100, 50), 0.12, (100, 200)) == (138, 74, 62, 26)


def test_redact_grey_and_bad_input():
    r = Redactor(faces=False)
    assert Redactor().regions(np.zeros((50, 60, 3), np.uint8)) == []  # smaller than a HOG window
    grey = np.full((200, 300), 90, np.uint8)
    assert r.redact(grey).shape == (200, 300, 3)
    with pytest.raises(InputError):
        r.redact(np.zeros((10, 10, 3), np.float32))
    img = np.random.default_rng(1).integers(0, 255, (50, 60, 3), dtype=np.uint8)
    out = r.redact(img, [(-10, -10, 40, 30)])  # clamped to the frame
    assert not np.array_equal(out[:20, :30], img[:20, :30]) and np.array_equal(out[20:], img[20:])


def test_bad_options_and_models(tmp_path):
    with pytest.raises(InputError, match=r"nope\.onnx: model file not found"):
        Redactor(tmp_path / "nope.onnx")
    wheels = write_const_model(
        tmp_path / "wheels.onnx", np.zeros((1, 40, 6), np.float32), metadata={"names": "{0: 'wheel'}"}
    )
    with pytest.raises(InputError, match="no class 'person'"):
        Redactor(wheels)
    for bad in (dict(pad_frac=-0.1), dict(work_height_px=64), dict(hog_scale=1.0)):
        with pytest.raises(InputError):
            Redactor(**bad)
