"""YoloDetector: a real YOLOv8n export on bus.jpg, the project's own wheel model (YOLOv5 layout) on synth
renders, and tiny hand-built ONNX models with known outputs.

The tiny models are written directly in ONNX's protobuf wire format (no ``onnx`` package needed): one
image input, one constant raw output (plus 0 × the input's mean, so the input is really consumed).
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.detection import (
    DEFAULT_WHEEL_MODEL,
    Detection,
    YoloDetector,
    default_wheel_model_path,
    letterbox,
    parse_names,
    physical_cores,
    resolve_model_path,
)
from pipeline.errors import InputError

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"
YOLO = DATA / "yolov8n_int8.onnx"
BUS = DATA / "bus.jpg"
needs_data = pytest.mark.skipif(
    not (YOLO.is_file() and BUS.is_file()),
    reason=f"real test data absent ({DATA}: yolov8n_int8.onnx, bus.jpg; see ../shared/data/README.md)",
)

# shared/data/README.md: class, score, cx, cy, w, h in bus.jpg px (right/bottom padding, score > 0.4)
BUS_TABLE = [
    ("person", 0.90, 740, 629, 139, 498),
    ("person", 0.89, 149, 649, 197, 507),
    ("person", 0.86, 283, 632, 123, 452),
    ("bus", 0.85, 412, 489, 779, 524),
]


# -- a minimal ONNX writer (protobuf wire format) --------------------------------------------------------


def _varint(n: int) -> bytes:
    n &= (1 << 64) - 1
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _int(field: int, v: int) -> bytes:
    return _varint(field << 3) + _varint(v)


def _bytes(field: int, v: bytes | str) -> bytes:
    v = v.encode() if isinstance(v, str) else v
    return _varint(field << 3 | 2) + _varint(len(v)) + v


def _tensor(name: str, a: np.ndarray) -> bytes:
    a = np.ascontiguousarray(a, dtype="<f4")
    return b"".join(_int(1, d) for d in a.shape) + _int(2, 1) + _bytes(8, name) + _bytes(9, a.tobytes())


def _value_info(name: str, dims: list[int | str]) -> bytes:
    shape = b"".join(_bytes(1, _int(1, d) if isinstance(d, int) else _bytes(2, d)) for d in dims)
    return _bytes(1, name) + _bytes(2, _bytes(1, _int(1, 1) + _bytes(2, shape)))


def _node(op: str, inputs: list[str], outputs: list[str], attrs: bytes = b"") -> bytes:
    return (
        b"".join(_bytes(1, i) for i in inputs)
        + b"".join(_bytes(2, o) for o in outputs)
        + _bytes(4, op)
        + attrs
    )


def write_const_model(
    path: Path,
    output: np.ndarray,
    *,
    input_hw: tuple[int | str, int | str] = (64, 64),
    metadata: dict[str, str] | None = None,
    dynamic_output: bool = False,
) -> Path:
    """An ONNX model ``images [1, 3, H, W] → output0`` whose output is the constant ``output`` (float32)."""
    keepdims0 = _bytes(5, _bytes(1, "keepdims") + _int(3, 0) + _int(20, 2))  # INT attribute
    nodes = (
        _bytes(1, _node("ReduceMean", ["images"], ["m"], keepdims0))
        + _bytes(1, _node("Mul", ["m", "zero"], ["z"]))
        + _bytes(1, _node("Add", ["raw", "z"], ["output0"]))
    )
    out_dims: list[int | str] = ["d0", "d1", "d2"] if dynamic_output else list(output.shape)
    graph = (
        nodes
        + _bytes(2, "const_yolo")
        + _bytes(5, _tensor("raw", output))
        + _bytes(5, _tensor("zero", np.zeros((), np.float32)))
        + _bytes(11, _value_info("images", [1, 3, *input_hw]))
        + _bytes(12, _value_info("output0", out_dims))
    )
    model = _int(1, 7) + _bytes(2, "vbi-test") + _bytes(7, graph) + _bytes(8, _bytes(1, "") + _int(2, 13))
    for k, v in (metadata or {}).items():
        model += _bytes(14, _bytes(1, k) + _bytes(2, v))
    path.write_bytes(model)
    return path


# -- the tiny models' content ----------------------------------------------------------------------------

# Frame 200 × 100 px into a 64 × 64 input: scale 0.32, content 64 × 32 px, centred → 16 px pad top/bottom.
FRAME_HW = (100, 200)
NAMES = {0: "person", 1: "car"}


def _rows() -> tuple[np.ndarray, list[tuple[int, float, tuple[float, float, float, float]]]]:
    """YOLOv5 rows (cx, cy, w, h, obj, person, car) in input px, and the detections they must give.

    Expected: (class id, score, frame box xywh) with centred padding, min_confidence 0.4, IoU 0.5.
    """
    rows = [
        (32, 32, 16, 8, 0.9, 0.8, 0.1),  # person 0.72: frame (75, 37.5, 50, 25)
        (33, 32, 16, 8, 0.9, 0.7, 0.1),  # person 0.63, IoU 0.88 with the first → suppressed
        (32, 32, 16, 8, 0.9, 0.1, 0.6),  # car 0.54 at the same place: another class, kept
        (48, 40, 8, 8, 0.5, 0.7, 0.0),  # person 0.35 = 0.5 × 0.7 < 0.4 → dropped (class score alone 0.7)
        (12, 24, 8, 8, 0.95, 0.45, 0.0),  # person 0.4275: frame (25, 12.5, 25, 25)
        (2, 20, 8, 8, 0.9, 0.0, 0.9),  # car 0.81, crosses the left edge: clipped to x = 0
        (32, 5, 20, 4, 0.9, 0.9, 0.0),  # person 0.81 wholly in the top padding → nothing after clipping
        (60, 46, 10, 8, 0.9, 0.0, 0.5),  # car 0.45 crossing the right and bottom edges: clipped
    ]
    expected = [
        (1, 0.81, (0.0, (16 - 16) / 0.32, (6 - 0) / 0.32, 8 / 0.32)),
        (0, 0.72, (75.0, 37.5, 50.0, 25.0)),
        (1, 0.54, (75.0, 37.5, 50.0, 25.0)),
        (1, 0.45, (55 / 0.32, (42 - 16) / 0.32, 200 - 55 / 0.32, 100 - (42 - 16) / 0.32)),
        (0, 0.4275, (25.0, 12.5, 25.0, 25.0)),
    ]
    a = np.zeros((40, 7), np.float32)  # the rest: empty anchors, so N ≫ 5 + C
    a[: len(rows)] = rows
    return a, expected


def _check(dets: list[Detection], expected, names=NAMES) -> None:
    assert len(dets) == len(expected), dets
    for d, (cid, score, box) in zip(dets, expected, strict=True):
        assert d.class_id == cid and d.class_name == names[cid]
        assert d.score == pytest.approx(score, abs=1e-5)
        assert d.box_xywh == pytest.approx(box, abs=1e-3)
        assert d.centre == pytest.approx((box[0] + box[2] / 2, box[1] + box[3] / 2), abs=1e-3)


FRAME = np.full((*FRAME_HW, 3), 50, np.uint8)
META = {"names": repr(NAMES), "stride": "32"}


def test_yolov5_layout_objectness_letterbox_nms(tmp_path):
    rows, expected = _rows()
    det = YoloDetector(write_const_model(tmp_path / "v5.onnx", rows[None], metadata=META))
    assert det.layout == "v5" and det.class_names == NAMES and det.input_size == (64, 64)
    _check(det.detect(FRAME), expected)


def test_yolov8_layout(tmp_path):
    rows, _ = _rows()
    v8 = np.concatenate([rows[:, :4], rows[:, 5:] * rows[:, 4:5]], axis=1).T[None]  # [1, 4 + C, N]
    det = YoloDetector(write_const_model(tmp_path / "v8.onnx", v8, metadata=META))
    assert det.layout == "v8"
    _, expected = _rows()
    _check(det.detect(FRAME), expected)


def test_class_filter_and_default_names(tmp_path):
    rows, expected = _rows()
    path = write_const_model(tmp_path / "v5.onnx", rows[None])  # no metadata
    det = YoloDetector(path, classes=["class_1"])
    assert det.class_names == {0: "class_0", 1: "class_1"}
    _check(det.detect(FRAME), [e for e in expected if e[0] == 1], {0: "class_0", 1: "class_1"})
    # only the person column counts: the "car" box's person score 0.09 is below 0.4
    named = write_const_model(tmp_path / "named.onnx", rows[None], metadata=META)
    _check(YoloDetector(named, classes=["person"]).detect(FRAME), [e for e in expected if e[0] == 0])
    with pytest.raises(InputError, match="no class 'truck'"):
        YoloDetector(named, classes=["truck"])


def test_dynamic_shapes_and_imgsz_metadata(tmp_path):
    rows, expected = _rows()
    meta = {**META, "imgsz": "[64, 64]"}
    path = write_const_model(
        tmp_path / "dyn.onnx", rows[None], input_hw=("h", "w"), metadata=meta, dynamic_output=True
    )
    det = YoloDetector(path)
    assert det.input_size == (64, 64)
    _check(det.detect(FRAME), expected)
    assert det.layout == "v5"
    no_imgsz = write_const_model(tmp_path / "dyn2.onnx", rows[None], input_hw=("h", "w"), dynamic_output=True)
    assert YoloDetector(no_imgsz).input_size == (640, 640)


def test_bottom_right_padding_maps_back_too(tmp_path):
    rows, _ = _rows()
    det = YoloDetector(write_const_model(tmp_path / "v5.onnx", rows[None], metadata=META), pad="bottom_right")
    d = det.detect(FRAME)
    person = next(x for x in d if x.class_name == "person" and abs(x.score - 0.72) < 1e-4)
    assert person.box_xywh == pytest.approx((75.0, 87.5, 50.0, 12.5), abs=1e-3)  # y 28..32 → 87.5..100 (clip)


@pytest.mark.parametrize("pad", ["centre", "bottom_right"])
@pytest.mark.parametrize("frame_hw", [(100, 200), (1080, 810), (37, 53), (640, 640)])
def test_letterbox_inverts_exactly(pad, frame_hw):
    """A bright rectangle's box, found in the letterboxed image and mapped back, lands on the original."""
    h, w = frame_hw
    x0, y0, x1, y1 = w // 4, h // 3, w // 4 + w // 2, h // 3 + h // 2
    img = np.zeros((h, w, 3), np.uint8)
    img[y0:y1, x0:x1] = 255
    out, lb = letterbox(img, (64, 96), pad)
    assert out.shape == (64, 96, 3)
    content = np.zeros(out.shape[:2], bool)
    ch, cw = round(h * lb.sy), round(w * lb.sx)
    content[lb.top : lb.top + ch, lb.left : lb.left + cw] = True
    assert min(ch / h, cw / w) == pytest.approx(min(64 / h, 96 / w), rel=0.05)
    assert (out[~content] == 114).all()
    if pad == "centre":
        assert abs(lb.top - (64 - ch - lb.top)) <= 1 and abs(lb.left - (96 - cw - lb.left)) <= 1
    else:
        assert lb.top == 0 and lb.left == 0
    ys, xs = np.nonzero(out[..., 0] >= 128)
    bx0, bx1 = (xs.min() - lb.left) / lb.sx, (xs.max() + 1 - lb.left) / lb.sx
    by0, by1 = (ys.min() - lb.top) / lb.sy, (ys.max() + 1 - lb.top) / lb.sy
    tol_x, tol_y = 1 / lb.sx, 1 / lb.sy  # one input pixel
    assert abs(bx0 - x0) <= tol_x and abs(bx1 - x1) <= tol_x
    assert abs(by0 - y0) <= tol_y and abs(by1 - y1) <= tol_y


def test_unreadable_outputs_and_bad_files(tmp_path):
    square = write_const_model(tmp_path / "square.onnx", np.zeros((1, 12, 12), np.float32))
    with pytest.raises(InputError, match=r"square\.onnx: cannot read output"):
        YoloDetector(square)
    seg = write_const_model(tmp_path / "seg.onnx", np.zeros((1, 4 + 2 + 32, 50), np.float32), metadata=META)
    with pytest.raises(InputError, match=r"seg\.onnx: cannot read output .* 2 classes"):
        YoloDetector(seg)
    four_d = write_const_model(tmp_path / "4d.onnx", np.zeros((1, 1, 6, 40), np.float32))
    with pytest.raises(InputError, match="cannot read output"):
        YoloDetector(four_d)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"this is not a model")
    with pytest.raises(InputError, match=r"junk\.onnx: not a loadable ONNX model") as e:
        YoloDetector(junk)
    assert "\n" not in str(e.value)
    with pytest.raises(InputError, match=r"missing\.onnx: model file not found"):
        YoloDetector(tmp_path / "missing.onnx")
    rows, _ = _rows()
    ok = write_const_model(tmp_path / "ok.onnx", rows[None], metadata=META)
    for bad in (dict(min_confidence=0.0), dict(iou=1.5), dict(threads=0), dict(pad="left")):
        with pytest.raises(InputError):
            YoloDetector(ok, **bad)
    det = YoloDetector(ok)
    with pytest.raises(InputError, match="uint8"):
        det.detect(FRAME.astype(np.float32))
    with pytest.raises(InputError, match="shape"):
        det.detect(np.zeros((10, 10, 2), np.uint8))
    assert len(det.detect(FRAME[..., 0])) == 5  # grey is accepted


def test_session_options(tmp_path):
    import onnxruntime as ort

    rows, _ = _rows()
    path = write_const_model(tmp_path / "v5.onnx", rows[None], metadata=META)
    opts = YoloDetector(path).session.get_session_options()
    assert 1 <= physical_cores() <= (os.cpu_count() or 1)
    assert opts.intra_op_num_threads == physical_cores() and opts.inter_op_num_threads == 1
    assert opts.execution_mode == ort.ExecutionMode.ORT_SEQUENTIAL
    assert opts.graph_optimization_level == ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    assert YoloDetector(path, threads=1).session.get_session_options().intra_op_num_threads == 1


def test_parse_names():
    assert parse_names("{0: 'person', 1: 'bicycle'}") == {0: "person", 1: "bicycle"}
    assert parse_names("['a', 'b']") == {0: "a", 1: "b"}
    assert parse_names("__import__('os').system('true')") is None
    assert parse_names("") is None and parse_names("42") is None


# -- the real model --------------------------------------------------------------------------------------


def _match(dets: list[Detection], table, tol_px: float) -> None:
    left = list(dets)
    for name, _score, cx, cy, w, h in table:
        near = [d for d in left if d.class_name == name and np.hypot(d.centre[0] - cx, d.centre[1] - cy) < 50]
        assert near, f"no {name} near ({cx}, {cy}) in {dets}"
        d = near[0]
        left.remove(d)
        got = (*d.centre, d.box_xywh[2], d.box_xywh[3])
        assert np.allclose(got, (cx, cy, w, h), atol=tol_px), (name, got, (cx, cy, w, h))


@needs_data
def test_yolov8n_on_bus_matches_the_measured_table():
    det = YoloDetector(YOLO, min_confidence=0.4, iou=0.5, pad="bottom_right")
    assert det.layout == "v8" and det.class_names[0] == "person" and det.class_names[5] == "bus"
    assert len(det.class_names) == 80 and det.input_size == (640, 640)
    dets = det.detect(cv2.imread(str(BUS)))
    people = [d for d in dets if d.class_name == "person"]
    assert len(people) == 3 and all(d.score >= 0.8 for d in people)
    assert [d.class_name for d in dets].count("bus") == 1
    _match(dets, BUS_TABLE, tol_px=5)
    for d in dets:
        assert abs(d.score - next(t[1] for t in BUS_TABLE if t[0] == d.class_name)) < 0.06


@needs_data
def test_yolov8n_on_bus_centred_padding():
    """Ultralytics' own (centred) padding: the same objects, the people within 5 px of the table."""
    det = YoloDetector(YOLO, classes=["person", "bus"])
    dets = det.detect(cv2.imread(str(BUS)))
    assert sorted(d.class_name for d in dets) == ["bus", "person", "person", "person"]
    assert all(d.score >= 0.8 for d in dets)
    _match(dets, [t for t in BUS_TABLE if t[0] == "person"], tol_px=5)
    _match(dets, [t for t in BUS_TABLE if t[0] == "bus"], tol_px=20)  # the bus touches the padding
    persons = YoloDetector(YOLO, classes=["person"]).detect(cv2.imread(str(BUS)))
    assert [d.class_name for d in persons] == ["person"] * 3


# -- the project's own wheel model (YOLOv5 layout) ---------------------------------------------------------


def _truth_boxes_xyxy(scene, k: int) -> np.ndarray:
    """synth's wheel boxes of frame k as x1, y1, x2, y2 in the detector's pixel-corner convention."""
    b = scene.wheel_box[k]
    return np.c_[b[:, :2] + 0.5, b[:, :2] + 0.5 + b[:, 2:]]


def _iou(a, b) -> float:
    lo, hi = np.maximum(a[:2], b[:2]), np.minimum(a[2:], b[2:])
    inter = float(np.prod(np.clip(hi - lo, 0, None)))
    return inter / (float(np.prod(a[2:] - a[:2])) + float(np.prod(b[2:] - b[:2])) - inter)


def test_default_resolves_to_the_shipped_wheel_model():
    path = default_wheel_model_path()
    assert path == DEFAULT_WHEEL_MODEL and path.is_file() and path.parent.name == "models"
    assert (path.parent / "wheels.md").is_file()  # its model card
    assert resolve_model_path("default") == path
    assert resolve_model_path("other.onnx") == Path("other.onnx")
    det = YoloDetector("default")
    assert det.model_path == path
    assert det.class_names == {0: "wheel"} and det.input_size == (384, 640)
    assert 0.5e6 < path.stat().st_size < 10e6


@pytest.mark.parametrize(("seed", "size"), [(7, (1920, 1080)), (8, (1280, 720))])
def test_shipped_model_finds_the_wheels_of_a_fresh_synth_frame(seed, size):
    """The YOLOv5 layout on the project's own model: both wheels of a render it was not trained on."""
    from pipeline import synth

    cfg = synth.scenario_config(
        "handheld", seed=seed, width=size[0], height=size[1], fps=10.0, bridge={"ambient_rms_mm": 0.0}
    )
    scene = synth.Scene(cfg)
    vis = (scene.wheel_box[..., 0] > 0) & (scene.wheel_box[..., 0] + scene.wheel_box[..., 2] < scene.W - 1)
    k = int(np.flatnonzero(vis.all(axis=1))[len(np.flatnonzero(vis.all(axis=1))) // 2])
    det = YoloDetector("default", classes=["wheel"])
    dets = det.detect(scene.render_frame(k))
    assert det.layout == "v5"
    assert all(d.class_name == "wheel" for d in dets)
    boxes = [np.array(d.box_xyxy) for d in dets]
    for truth in _truth_boxes_xyxy(scene, k):
        assert boxes, "no detection"
        best = max(_iou(truth, b) for b in boxes)
        assert best >= 0.5, (truth, dets)
    assert len(dets) <= 3


def test_input_size_for_dynamic_models(tmp_path):
    rows, expected = _rows()
    dyn = write_const_model(tmp_path / "dyn.onnx", rows[None], input_hw=("h", "w"), metadata=META)
    assert YoloDetector(dyn, input_size=(64, 64)).input_size == (64, 64)
    assert YoloDetector(dyn, input_size=(32, 96)).input_size == (32, 96)
    _check(YoloDetector(dyn, input_size=(64, 64)).detect(FRAME), expected)
    static = write_const_model(tmp_path / "static.onnx", rows[None], metadata=META)
    assert YoloDetector(static, input_size=(64, 64)).input_size == (64, 64)
    with pytest.raises(InputError, match="fixed at"):
        YoloDetector(static, input_size=(32, 64))
    with pytest.raises(InputError, match="input_size"):
        YoloDetector(dyn, input_size=(0, 64))


# -- the training data generator (no torch needed) -------------------------------------------------------


def test_training_renders_keep_synth_default_and_exact_wheel_boxes():
    from dataclasses import replace

    from pipeline import synth
    from training.wheels_data import VariedScene, VehicleLook, crop_sample, frame_boxes

    cfg = synth.scenario_config(
        "static",
        width=640,
        height=360,
        fps=10.0,
        duration_s=3.0,
        noise_sigma=0.0,
        bridge={"ambient_rms_mm": 0.0},
    )
    plain, varied = synth.Scene(cfg), VariedScene(cfg)
    for k in (8, 15):
        assert np.array_equal(plain.render_frame(k), varied.render_frame(k))  # the default look is synth's
    green = (0, 255, 0)
    varied.look = replace(VehicleLook(), tyre_bgr=green, rim_bgr=green, spoke_bgr=green, hub_bgr=green)
    k = 15
    frame = varied.render_frame(k)
    truth = frame_boxes(varied, k)
    rng = np.random.default_rng(3)
    n_checked = 0
    for _ in range(6):
        img, boxes = crop_sample(frame, truth, rng, size=128, zoom_range=(1.0, 1.0))  # 640×360: scale 1
        assert img.shape == (128, 128, 3) and boxes.shape[1] == 4
        assert (boxes >= 0).all() and (boxes <= 128).all()
        cover = np.clip(img[..., 1].astype(float) - img[..., [0, 2]].max(axis=-1), 0, None) / 255.0
        mask = cover >= 0.5  # pixels at least half covered by the (green) wheel
        for x1, y1, x2, y2 in boxes:
            if x1 <= 0.5 or y1 <= 0.5 or x2 >= 127.5 or y2 >= 127.5:
                continue  # cut by the crop
            m = mask[int(y1) - 2 : int(y2) + 3, int(x1) - 2 : int(x2) + 3]
            ys, xs = np.nonzero(m)
            got = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]) + [int(x1) - 2, int(y1) - 2] * 2
            assert np.allclose(got, [x1, y1, x2, y2], atol=1.25), (got, (x1, y1, x2, y2))  # AA fringe
            win = np.zeros_like(mask)
            win[int(y1) - 2 : int(y2) + 3, int(x1) - 2 : int(x2) + 3] = True
            g = cover * win
            yy, xx = np.mgrid[: g.shape[0], : g.shape[1]] + 0.5  # pixel centres, corner convention
            centroid = np.array([(g * xx).sum(), (g * yy).sum()]) / g.sum()
            assert np.allclose(centroid, [(x1 + x2) / 2, (y1 + y2) / 2], atol=0.5), centroid
            n_checked += 1
    assert n_checked >= 2


def test_training_export_is_the_yolov5_layout_the_detector_reads(tmp_path):
    """WheelNet → ONNX (training.train_wheels.export_onnx): the raw output equals PyTorch's decoding and
    the detector reads it as YOLOv5 with the names metadata. Needs the ``train`` extra."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    from training.train_wheels import export_onnx
    from training.wheels_model import ExportWrapper, WheelNet

    torch.manual_seed(0)
    net = WheelNet(width=8).eval()
    path = tmp_path / "tiny.onnx"
    export_onnx(net, path, input_hw=(64, 96))
    det = YoloDetector(path, min_confidence=0.01)
    assert det.class_names == {0: "wheel"} and det.input_size == (64, 96)
    x = np.random.default_rng(0).random((1, 3, 64, 96), dtype=np.float32)
    raw = det.session.run(None, {det.input_name: x})[0]
    with torch.no_grad():
        ref = ExportWrapper(net)(torch.from_numpy(x)).numpy()
    n = 2 * (64 // 8) * (96 // 8) + 2 * (64 // 16) * (96 // 16)
    assert raw.shape == ref.shape == (1, n, 6)
    np.testing.assert_allclose(raw, ref, rtol=1e-4, atol=1e-3)
    det.detect(np.zeros((48, 80, 3), np.uint8))
    assert det.layout == "v5"
