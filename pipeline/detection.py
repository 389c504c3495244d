"""Object detection with any YOLO exported to ONNX (YOLOv5, YOLOv8, YOLO11), on the CPU with onnxruntime.

The two common raw output layouts are read (ALGORITHMS §2), recognised from the output's shape:

* YOLOv5 ``[1, N, 5 + C]``: cx, cy, w, h, objectness, C class scores; a box's class score is
  objectness × class score;
* YOLOv8 / YOLO11 ``[1, 4 + C, N]``: cx, cy, w, h, C class scores, no objectness.

Box coordinates in the output are in the network input's pixels. Exports with NMS built in
(``end2end``, ``nms=True``) are not read.

Preprocessing is Ultralytics' letterbox: the frame is resized (bilinear) so its long side fills the input,
keeping its aspect ratio, and padded with grey 114 to the input size, **centred** by default (Ultralytics'
``LetterBox(center=True)``, what its own predictor does) or at the right/bottom (``pad="bottom_right"``);
then BGR → RGB, /255, NCHW float32. Boxes go back to the frame with the exact scale and offset used (per
axis, after rounding), so where the padding goes changes nothing but the network's own response: on
``bus.jpg`` the people move by ≤ 5 px between the two, the bus (which touches the padding) by up to
16 px. Coordinates follow the pixel-area convention: a box from x to x + w covers pixel columns
x … x + w − 1, (0, 0) is the top-left corner of the top-left pixel; boxes are clipped to the frame.
"""

from __future__ import annotations

import ast
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import InputError

PAD_VALUE = 114
"""Grey level of the letterbox padding (Ultralytics)."""
DEFAULT_INPUT_SIZE = 640
"""Input side, px, when the model's input is dynamic and its metadata has no ``imgsz``."""
MODELS_DIR = Path(__file__).resolve().parent / "models"
"""Models shipped with the package."""
DEFAULT_WHEEL_MODEL = MODELS_DIR / "wheels.onnx"
"""The default wheel detector (``vehicle.model: "default"``, CONTRACT §2); model card ``wheels.md``."""


def default_wheel_model_path() -> Path:
    """The shipped wheel model: one class ``wheel``, YOLOv5 layout, trained on synth renders only
    (``pipeline/models/wheels.md``). InputError if the package was installed without it."""
    if not DEFAULT_WHEEL_MODEL.is_file():
        raise InputError(f"the default wheel model is not installed ({DEFAULT_WHEEL_MODEL})")
    return DEFAULT_WHEEL_MODEL


def resolve_model_path(model: str | Path) -> Path:
    """``"default"`` → :func:`default_wheel_model_path`; anything else is a path to an ``.onnx`` file."""
    if isinstance(model, str) and model == "default":
        return default_wheel_model_path()
    return Path(model).expanduser()


@dataclass(frozen=True, slots=True)
class Detection:
    """One detected object.

    ``box_xywh``: top-left x, top-left y, width, height in frame px (pixel-area convention, clipped to the
    frame); ``score`` in [0, 1] (objectness × class score for YOLOv5 models).
    """

    class_id: int
    class_name: str
    score: float
    box_xywh: tuple[float, float, float, float]

    @property
    def centre(self) -> tuple[float, float]:
        """Box centre (x, y), frame px."""
        x, y, w, h = self.box_xywh
        return (x + w / 2, y + h / 2)

    @property
    def box_xyxy(self) -> tuple[float, float, float, float]:
        """Box as (x1, y1, x2, y2), frame px."""
        x, y, w, h = self.box_xywh
        return (x, y, x + w, y + h)


@dataclass(frozen=True, slots=True)
class Letterbox:
    """How a frame was put into the network input: ``input = frame · (sx, sy) + (left, top)``, px."""

    sx: float
    sy: float
    left: int
    top: int


def physical_cores() -> int:
    """Physical CPU cores this process may use (≥ 1).

    The CPUs of its affinity mask with hyper-threads counted once, capped by a cgroup v2 CPU quota.
    """
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)
    cores: set[str | int] = set()
    for c in cpus:
        topo = Path(f"/sys/devices/system/cpu/cpu{c}/topology")
        try:
            cores.add(
                (topo / "physical_package_id").read_text().strip() + ":" + (topo / "core_id").read_text()
            )
        except OSError:
            cores = set(cpus)
            break
    n = len(cores)
    try:
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()[:2]
        if quota != "max":
            n = min(n, math.ceil(int(quota) / int(period)))
    except (OSError, ValueError):
        pass
    return max(1, n)


PAD_MODES = ("centre", "bottom_right")


def letterbox(bgr: np.ndarray, size: tuple[int, int], pad: str = "centre") -> tuple[np.ndarray, Letterbox]:
    """Ultralytics letterbox of ``bgr`` into ``size`` = (height, width) px, padded with 114.

    ``pad``: ``"centre"`` (Ultralytics' predictor) or ``"bottom_right"``. Returns the padded image (same
    channel order as the input) and the transform to map boxes back.
    """
    h0, w0 = bgr.shape[:2]
    hi, wi = size
    r = min(hi / h0, wi / w0)
    w1, h1 = max(1, round(w0 * r)), max(1, round(h0 * r))
    img = bgr if (w1, h1) == (w0, h0) else cv2.resize(bgr, (w1, h1), interpolation=cv2.INTER_LINEAR)
    if pad == "centre":
        top, left = round((hi - h1) / 2 - 0.1), round((wi - w1) / 2 - 0.1)
    else:
        top = left = 0
    bottom, right = hi - h1 - top, wi - w1 - left
    if top or bottom or left or right:
        img = cv2.copyMakeBorder(img, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(PAD_VALUE,) * 3)
    return img, Letterbox(w1 / w0, h1 / h0, left, top)


def parse_names(text: str | None) -> dict[int, str] | None:
    """Class names from Ultralytics' ``names`` metadata (a dict or list literal); None if unreadable."""
    if not text:
        return None
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError, MemoryError, RecursionError):
        return None
    if isinstance(value, list | tuple):
        value = dict(enumerate(value))
    if not isinstance(value, dict):
        return None
    try:
        return {int(k): str(v) for k, v in value.items()}
    except (TypeError, ValueError):
        return None


def as_bgr(image: np.ndarray) -> np.ndarray:
    """``image`` as H×W×3 BGR uint8 (grey and BGRA are converted); InputError for anything else."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        raise InputError(
            f"image must be a uint8 numpy array, got {getattr(image, 'dtype', type(image).__name__)}"
        )
    if image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1):
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    if image.ndim != 3 or image.shape[2] != 3:
        raise InputError(f"image must be H×W×3 BGR (or grey, or BGRA), got shape {image.shape}")
    if image.shape[0] < 1 or image.shape[1] < 1:
        raise InputError(f"image is empty: shape {image.shape}")
    return image


class YoloDetector:
    """A YOLO ONNX model with its pre- and post-processing.

    Parameters
    ----------
    model_path
        The ``.onnx`` file: one image input ``[1, 3, H, W]`` (static or dynamic), raw output first; or
        ``"default"``, the shipped wheel model (:func:`default_wheel_model_path`).
    classes
        Keep only these classes (names as in the model, or ids); None keeps all. The score of a box is
        then its best score among these classes.
    min_confidence
        Keep boxes whose class score exceeds this, in (0, 1].
    iou
        NMS IoU threshold, per class, in (0, 1].
    threads
        onnxruntime intra-op threads; None = the physical cores available.
    max_detections
        At most this many boxes per image, best first.
    pad
        Letterbox padding: ``"centre"`` (Ultralytics' predictor) or ``"bottom_right"``.
    input_size
        Network input (height, width), px, for a model whose input is dynamic (e.g. a smaller one for a crop
        of the deck); None: the model's static size, else its ``imgsz`` metadata, else 640 × 640.
    """

    def __init__(
        self,
        model_path: str | Path,
        *,
        classes: Sequence[str | int] | None = None,
        min_confidence: float = 0.4,
        iou: float = 0.5,
        threads: int | None = None,
        max_detections: int = 300,
        pad: str = "centre",
        input_size: tuple[int, int] | None = None,
    ):
        import onnxruntime as ort

        self.model_path = resolve_model_path(model_path)
        if not 0.0 < min_confidence <= 1.0:
            raise InputError(f"min_confidence must be in (0, 1], got {min_confidence}")
        if not 0.0 < iou <= 1.0:
            raise InputError(f"iou must be in (0, 1], got {iou}")
        if pad not in PAD_MODES:
            raise InputError(f"pad must be one of {', '.join(PAD_MODES)}, got {pad!r}")
        self.pad = pad
        if threads is not None and threads < 1:
            raise InputError(f"threads must be ≥ 1, got {threads}")
        if not self.model_path.is_file():
            raise InputError(f"{self.model_path}: model file not found")
        self.min_confidence = float(min_confidence)
        self.iou = float(iou)
        self.max_detections = int(max_detections)

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads or physical_cores()
        opts.inter_op_num_threads = 1
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(
                str(self.model_path), opts, providers=["CPUExecutionProvider"]
            )
        except Exception as e:  # onnxruntime raises its own types (InvalidProtobuf, Fail, …)
            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise InputError(f"{self.model_path}: not a loadable ONNX model ({msg[:200]})") from None

        inputs = self.session.get_inputs()
        if len(inputs) != 1 or len(inputs[0].shape) != 4:
            shapes = [i.shape for i in inputs]
            raise InputError(f"{self.model_path}: expected one image input [1, 3, H, W], got {shapes}")
        inp = inputs[0]
        self.input_name = inp.name
        self._input_dtype = np.float16 if inp.type == "tensor(float16)" else np.float32
        if inp.type not in ("tensor(float)", "tensor(float16)"):
            raise InputError(f"{self.model_path}: input {inp.name!r} is {inp.type}, expected float")
        if isinstance(inp.shape[1], int) and inp.shape[1] != 3:
            raise InputError(f"{self.model_path}: input {inp.name!r} has {inp.shape[1]} channels, expected 3")
        meta = self.session.get_modelmeta().custom_metadata_map
        self.input_size = self._input_size(inp.shape[2:], meta.get("imgsz"))
        """Network input (height, width), px."""
        if input_size is not None:
            hw = tuple(int(v) for v in input_size)
            fixed = [d for d in inp.shape[2:] if isinstance(d, int) and d > 0]
            if len(hw) != 2 or min(hw) < 1:
                raise InputError(f"input_size must be (height, width) > 0, got {input_size}")
            if fixed and hw != self.input_size:
                raise InputError(
                    f"{self.model_path}: input is fixed at {list(self.input_size)}, cannot use {list(hw)}"
                )
            self.input_size = (hw[0], hw[1])
        self.output_name = self.session.get_outputs()[0].name

        names = parse_names(meta.get("names"))
        self._names_from_model = names is not None
        self.class_names: dict[int, str] = names or {}
        """Class id → name (from the model's ``names`` metadata, else ``class_<id>``)."""
        self._classes_arg = None if classes is None else list(classes)
        self._keep: np.ndarray | None = None  # class ids kept, resolved once C is known
        self.layout: str | None = None
        """``"v5"`` or ``"v8"`` once known (from a static output shape, else from the first output)."""
        out_shape = self.session.get_outputs()[0].shape
        if all(isinstance(d, int) for d in out_shape):
            self._resolve_layout(tuple(out_shape))
        elif self._names_from_model:
            self._resolve_classes(len(self.class_names))

    @staticmethod
    def _input_size(dims: Sequence[object], imgsz: str | None) -> tuple[int, int]:
        default: tuple[int, int] = (DEFAULT_INPUT_SIZE, DEFAULT_INPUT_SIZE)
        if imgsz:
            try:
                v = ast.literal_eval(imgsz)
                v = [v, v] if isinstance(v, int) else list(v)
                if len(v) == 2 and all(isinstance(x, int) and x > 0 for x in v):
                    default = (v[0], v[1])
            except (ValueError, SyntaxError, TypeError):
                pass
        h = dims[0] if isinstance(dims[0], int) and dims[0] > 0 else default[0]
        w = dims[1] if isinstance(dims[1], int) and dims[1] > 0 else default[1]
        return (int(h), int(w))

    # -- output layout -----------------------------------------------------------------------------------

    def _resolve_layout(self, shape: tuple[int, ...]) -> None:
        """Decide the layout from the raw output's shape; the class count from the metadata when known."""
        if len(shape) == 2:
            shape = (1, *shape)
        if len(shape) != 3 or shape[0] != 1:
            raise InputError(
                f"{self.model_path}: cannot read output of shape {list(shape)} (expected [1, N, 5+C] "
                "YOLOv5 or [1, 4+C, N] YOLOv8/11)"
            )
        a, b = shape[1], shape[2]
        layout = None
        if self._names_from_model:
            c = len(self.class_names)
            if b == 5 + c:
                layout = "v5"
            elif a == 4 + c:
                layout = "v8"
        elif b < a and b >= 6:
            layout, c = "v5", b - 5  # features last, N (many boxes) first
        elif a < b and a >= 5:
            layout, c = "v8", a - 4
        if layout is None:
            known = f" with {len(self.class_names)} classes in its metadata" if self._names_from_model else ""
            raise InputError(
                f"{self.model_path}: cannot read output of shape {list(shape)}{known} (expected "
                "[1, N, 5+C] YOLOv5 or [1, 4+C, N] YOLOv8/11, raw, without NMS)"
            )
        self.layout = layout
        self._n_classes = c
        if not self._names_from_model:
            self.class_names = {i: f"class_{i}" for i in range(c)}
        self._resolve_classes(c)

    def _resolve_classes(self, c: int) -> None:
        if self._classes_arg is None:
            self._keep = None
            return
        by_name = {v: k for k, v in self.class_names.items()}
        ids = []
        for cl in self._classes_arg:
            if isinstance(cl, str) and cl in by_name:
                ids.append(by_name[cl])
            elif isinstance(cl, int | np.integer) and not isinstance(cl, bool) and 0 <= int(cl) < c:
                ids.append(int(cl))
            else:
                sample = ", ".join(list(by_name)[:8]) + (", …" if len(by_name) > 8 else "")
                raise InputError(f"{self.model_path}: no class {cl!r} in the model (classes: {sample})")
        self._keep = np.array(sorted(set(ids)), dtype=np.int64)

    # -- inference ---------------------------------------------------------------------------------------

    def preprocess(self, bgr: np.ndarray) -> tuple[np.ndarray, Letterbox]:
        """Frame (BGR uint8) → network input ``[1, 3, H, W]`` (RGB, 0–1) and its letterbox transform."""
        img, lb = letterbox(as_bgr(bgr), self.input_size, self.pad)
        blob = cv2.dnn.blobFromImage(img, scalefactor=1.0 / 255.0, swapRB=True)
        return blob.astype(self._input_dtype, copy=False), lb

    def detect(self, bgr: np.ndarray) -> list[Detection]:
        """Detections in a BGR frame (uint8, H×W×3), best score first."""
        bgr = as_bgr(bgr)
        blob, lb = self.preprocess(bgr)
        out = self.session.run([self.output_name], {self.input_name: blob})[0]
        return self.postprocess(np.asarray(out), lb, bgr.shape[:2])

    __call__ = detect

    def postprocess(self, out: np.ndarray, lb: Letterbox, frame_hw: tuple[int, int]) -> list[Detection]:
        """Raw output → detections in frame px (confidence, class filter, per-class NMS, map back, clip)."""
        if self.layout is None:
            self._resolve_layout(tuple(out.shape))
        shape = out.shape if out.ndim == 3 else (1, *out.shape)
        if (self.layout == "v5" and shape[2] != 5 + self._n_classes) or (
            self.layout == "v8" and shape[1] != 4 + self._n_classes
        ):
            raise InputError(
                f"{self.model_path}: output shape {list(out.shape)} changed from the model's layout"
            )
        rows = out.reshape(shape)[0]
        rows = rows if self.layout == "v5" else rows.T  # (N, features)
        rows = rows.astype(np.float32, copy=False)
        boxes = rows[:, :4]
        if self.layout == "v5":
            cls = rows[:, 5:] * rows[:, 4:5]
        else:
            cls = rows[:, 4:]
        ids = self._keep if self._keep is not None else np.arange(cls.shape[1])
        if self._keep is not None:
            cls = cls[:, self._keep]
        best = cls.argmax(axis=1)
        score = cls[np.arange(len(cls)), best]
        ok = score > self.min_confidence
        if not ok.any():
            return []
        boxes, score, class_id = boxes[ok], score[ok], ids[best[ok]]
        xywh = np.empty_like(boxes)  # top-left x, y, w, h in input px
        xywh[:, :2] = boxes[:, :2] - boxes[:, 2:4] / 2
        xywh[:, 2:] = boxes[:, 2:4]
        keep = cv2.dnn.NMSBoxesBatched(
            xywh.astype(np.float64).tolist(),
            score.tolist(),
            class_id.astype(np.int32).tolist(),
            self.min_confidence,
            self.iou,
            top_k=self.max_detections,
        )
        keep = np.asarray(keep, dtype=np.int64).reshape(-1)
        if keep.size == 0:
            return []
        keep = keep[np.argsort(-score[keep], kind="stable")]
        xywh, score, class_id = xywh[keep].astype(np.float64), score[keep], class_id[keep]
        h0, w0 = frame_hw
        x1 = np.clip((xywh[:, 0] - lb.left) / lb.sx, 0, w0)
        y1 = np.clip((xywh[:, 1] - lb.top) / lb.sy, 0, h0)
        x2 = np.clip((xywh[:, 0] + xywh[:, 2] - lb.left) / lb.sx, 0, w0)
        y2 = np.clip((xywh[:, 1] + xywh[:, 3] - lb.top) / lb.sy, 0, h0)
        dets = []
        for i in np.flatnonzero((x2 > x1) & (y2 > y1)):
            cid = int(class_id[i])
            dets.append(
                Detection(
                    cid,
                    self.class_names.get(cid, f"class_{cid}"),
                    float(score[i]),
                    (float(x1[i]), float(y1[i]), float(x2[i] - x1[i]), float(y2[i] - y1[i])),
                )
            )
        return dets
