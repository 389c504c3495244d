"""The job spec of CONTRACT §2: pydantic models, their defaults, and validation with field paths.

One document drives ``vbi analyze --spec`` and ``POST /api/v1/jobs``. Conventions:

- Pixels ``[x, y]`` are in the frame numbered ``frame`` (0 = first decoded frame, upright after the
  clip's rotation metadata), x right, y down, (0, 0) the centre of the top-left pixel (OpenCV).
- World coordinates ``[X, Y]`` are millimetres in the bridge's plane: X along the span, Y downward.
- Numbers are JSON numbers (an integer is accepted where a real is expected, never a string or a
  boolean), finite (NaN and infinities are rejected); integers must be integers.
- Unknown fields are rejected everywhere.

Every failure raises :class:`~pipeline.errors.SpecError`, whose ``errors`` are ``(field, message)``
pairs in CONTRACT style: ``("bridge_points[2].pixel", "outside the 1920×1080 frame")``.
"""

from __future__ import annotations

import itertools
import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    Strict,
    Tag,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from pipeline.errors import SpecError

if TYPE_CHECKING:
    from pipeline.video import VideoInfo

__all__ = [
    "BridgePoint",
    "Camera",
    "CameraOrProfile",
    "CameraProfileRef",
    "FisheyeCamera",
    "PinholeCamera",
    "ReferencePoint",
    "Spec",
    "Tfa",
    "TfaParams",
    "Tracking",
    "VbiModel",
    "Vehicle",
    "VehicleDetect",
    "VehicleOff",
    "VehicleTrack",
    "Wheel",
    "check_against_video",
    "load_spec",
    "parse_spec",
]


# ----------------------------------------------------------------------------------------------
# Field types


def _fail(message: str) -> PydanticCustomError:
    """An error whose message is already final (the template holds no user text, so no brace escaping)."""
    return PydanticCustomError("vbi", "{msg}", {"msg": message})


def _length(n: int, shape: str) -> Callable[[Any], Any]:
    def check(v: Any) -> Any:
        if isinstance(v, list | tuple) and len(v) != n:
            raise _fail(f"must be {shape} (got {len(v)} values)")
        return v

    return check


def _version_int(v: Any) -> Any:
    if isinstance(v, bool) or not isinstance(v, int):
        raise _fail(f"must be 1 (got {_show(v)})")
    return v


def _point_id(v: str) -> str:
    ok = 0 < len(v) <= 64 and v[0].isascii() and v[0].isalnum()
    ok = ok and all(c.isascii() and (c.isalnum() or c in "_-.") for c in v)
    if not ok:
        raise _fail(
            f"must be 1 to 64 ASCII letters, digits, '_', '-' or '.', starting with a letter or "
            f"digit (got {_show(v)})"
        )
    return v


def _odd(v: int) -> int:
    if v % 2 == 0:
        raise _fail(f"must be odd (got {v})")
    return v


def _box_size(v: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    if v[2] <= 0 or v[3] <= 0:
        raise _fail(f"width and height must be > 0 (got {_num(v[2])} × {_num(v[3])})")
    return v


def _pinhole_dist(v: list[float]) -> list[float]:
    if len(v) not in (4, 5, 8, 12, 14):
        raise _fail(f"must have 4, 5, 8, 12 or 14 coefficients (got {len(v)})")
    return v


Float = Annotated[float, Strict()]
"""A finite JSON number (an integer is accepted)."""
Int = Annotated[int, Strict()]
"""A JSON integer (not 5.0, not a string, not a boolean)."""
Str = Annotated[str, Strict()]
PositiveFloat = Annotated[float, Strict(), Field(gt=0)]
PointId = Annotated[str, Strict(), AfterValidator(_point_id)]
"""1 to 64 ASCII letters, digits, ``_``, ``-``, ``.``; it names CSV columns (``<id>_dx_mm``)."""
XY = Annotated[tuple[Float, Float], BeforeValidator(_length(2, "[x, y]"))]
Box = Annotated[
    tuple[Float, Float, Float, Float], BeforeValidator(_length(4, "[x, y, w, h]")), AfterValidator(_box_size)
]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


# ----------------------------------------------------------------------------------------------
# Points


class BridgePoint(_Model):
    """A point on the bridge whose displacement is measured."""

    id: PointId = Field(description="Unique among all bridge and reference points. Required.")
    pixel: XY = Field(description="[x, y] in px, in frame `frame`. Required.")
    label: Str = Field("", description="Free text shown with the results (e.g. '1/8 L'). Default ''.")


class ReferencePoint(_Model):
    """A fixed point (support, pier, abutment): removes camera motion and fixes the world frame."""

    id: PointId = Field(description="Unique among all bridge and reference points. Required.")
    pixel: XY = Field(description="[x, y] in px, in frame `frame`. Required.")
    world_mm: XY = Field(description="[X, Y] in mm, X along the span, Y downward. Required.")


# ----------------------------------------------------------------------------------------------
# Camera


class PinholeCamera(_Model):
    """OpenCV's pinhole model with radial/tangential distortion (``cv2.undistortPoints``)."""

    model: Literal["pinhole"] = Field("pinhole", description="Selects this model.")
    fx: PositiveFloat = Field(description="Focal length along x, px. Required.")
    fy: PositiveFloat = Field(description="Focal length along y, px. Required.")
    cx: Float = Field(description="Principal point x, px. Required.")
    cy: Float = Field(description="Principal point y, px. Required.")
    skew: Float = Field(0.0, description="K[0, 1], px. Default 0.")
    dist: Annotated[list[Float], AfterValidator(_pinhole_dist)] = Field(
        default_factory=lambda: [0.0] * 5,
        description="OpenCV coefficients [k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, τx, τy]]]]]: "
        "4, 5, 8, 12 or 14 of them. Default [0, 0, 0, 0, 0] (no distortion).",
    )


class FisheyeCamera(_Model):
    """OpenCV's fisheye (equidistant) model (``cv2.fisheye``)."""

    model: Literal["fisheye"] = Field("fisheye", description="Selects this model.")
    fx: PositiveFloat = Field(description="Focal length along x, px. Required.")
    fy: PositiveFloat = Field(description="Focal length along y, px. Required.")
    cx: Float = Field(description="Principal point x, px. Required.")
    cy: Float = Field(description="Principal point y, px. Required.")
    dist: Annotated[tuple[Float, Float, Float, Float], BeforeValidator(_length(4, "[k1, k2, k3, k4]"))] = (
        Field((0.0, 0.0, 0.0, 0.0), description="[k1, k2, k3, k4]. Default [0, 0, 0, 0].")
    )


Camera = Annotated[PinholeCamera | FisheyeCamera, Field(discriminator="model")]
"""A lens model: what ``vbi calibrate`` writes and what the analysis runs with."""


class CameraProfileRef(_Model):
    """A camera profile of the service (``POST /api/v1/cameras``), named by its id. The service replaces
    it by the profile's lens model when the job is created; the pipeline itself cannot resolve it."""

    profile: Annotated[Str, Field(min_length=1, max_length=64)] = Field(
        description="The id of one of the organisation's camera profiles. Required."
    )


def _camera_tag(v: Any) -> str | None:
    if isinstance(v, CameraProfileRef):
        return "profile"
    if isinstance(v, PinholeCamera | FisheyeCamera):
        return v.model
    if isinstance(v, Mapping):
        if "profile" in v and "model" not in v:
            return "profile"
        return v.get("model")  # type: ignore[no-any-return]
    return "pinhole"  # not an object: the pinhole model's "must be an object"


CameraOrProfile = Annotated[
    Annotated[PinholeCamera, Tag("pinhole")]
    | Annotated[FisheyeCamera, Tag("fisheye")]
    | Annotated[CameraProfileRef, Tag("profile")],
    Discriminator(_camera_tag),
]
"""The spec's ``camera``: a lens model, or ``{"profile": id}`` (resolved by the service)."""


# ----------------------------------------------------------------------------------------------
# Tracking


KLT_WINDOW_PX = 21
"""The conventional KLT's window when the spec names none: OpenCV's default."""


class Tracking(_Model):
    """How points are followed from frame to frame."""

    method: Literal["pfp", "klt"] = Field(
        "pfp",
        description="'pfp': the tracker of seed 000 §3.2 (with failure checks and ROI reset); 'klt': "
        "conventional pyramidal KLT with no failure checks (the baseline of seed 000 Fig. 9). Default 'pfp'.",
    )
    window_px: Annotated[Int, Field(ge=3, le=31), AfterValidator(_odd)] = Field(
        5,
        description="Full side of the square window, px, odd, 3 to 31 (5 = 5×5). Default 5 for 'pfp' (the "
        "seed's PFP window) and 21 for 'klt' (OpenCV's default: the conventional tracker).",
    )
    min_error_score: Annotated[Float, Field(ge=0, le=1)] = Field(
        0.98,
        description="PFP: a match scoring below this (seed 000 Eq. 6, 0 to 1) is a failure. Default 0.98.",
    )
    max_fb_error_px: Annotated[Float, Field(gt=0)] = Field(
        1.0, description="PFP: a forward-backward error above this, px, is a failure. Default 1.0."
    )
    predict: Literal["background", "velocity"] = Field(
        "background",
        description="Where each point is looked for first: moved by the background's frame-to-frame motion "
        "('background') or by its own constant velocity ('velocity'). Default 'background'.",
    )
    refine: Literal["anchor", "none"] = Field(
        "anchor",
        description="'anchor': refine each position against the point's template from frame `frame`, so "
        "that it does not drift; 'none': frame-to-frame only. Default 'anchor'.",
    )

    @model_validator(mode="before")
    @classmethod
    def _window_default_of_the_method(cls, data: Any) -> Any:
        if isinstance(data, Mapping) and "window_px" not in data and data.get("method") == "klt":
            return {**data, "window_px": KLT_WINDOW_PX}
        return data


# ----------------------------------------------------------------------------------------------
# Vehicle


class VehicleOff(_Model):
    """No vehicle: no ``vehicle.csv``."""

    mode: Literal["off"] = Field("off", description="Selects this mode (the default).")


class VehicleDetect(_Model):
    """Wheels found in every k-th frame by a YOLO detector (ONNX)."""

    mode: Literal["detect"] = Field("detect", description="Selects this mode.")
    model: Annotated[Str, Field(min_length=1)] = Field(
        "default", description="'default' (the bundled wheel model), a path or a model id. Default 'default'."
    )
    classes: Annotated[list[Annotated[Str, Field(min_length=1)]], Field(min_length=1)] = Field(
        default_factory=lambda: ["wheel"], description="Detector classes taken as wheels. Default ['wheel']."
    )
    min_confidence: Annotated[Float, Field(gt=0, le=1)] = Field(
        0.4, description="Detections below this confidence, in (0, 1], are ignored. Default 0.4."
    )
    every_k_frames: Annotated[Int, Field(ge=1)] = Field(
        1, description="Run the detector on every k-th frame (1 = every frame). Default 1."
    )


class Wheel(_Model):
    """One wheel, boxed by the user in frame ``vehicle.frame``."""

    id: PointId = Field(description="Unique among the wheels; names the CSV columns. Required.")
    box_px: Box = Field(description="[x, y, w, h] px: top-left corner, width and height (> 0). Required.")


class VehicleTrack(_Model):
    """Wheels given once and followed by the correlation tracker of seed 001."""

    mode: Literal["track"] = Field("track", description="Selects this mode.")
    frame: Annotated[Int, Field(ge=0)] = Field(0, description="Frame the boxes are drawn in. Default 0.")
    wheels: Annotated[list[Wheel], Field(min_length=1)] = Field(description="At least one wheel. Required.")


Vehicle = Annotated[VehicleOff | VehicleDetect | VehicleTrack, Field(discriminator="mode")]


# ----------------------------------------------------------------------------------------------
# Time-frequency analysis and the expected frequencies


class TfaParams(_Model):
    """Window parameters of the (R)MST, chosen by hand."""

    alpha: PositiveFloat = Field(description="> 0. Required.")
    beta: Annotated[Float, Field(ge=0)] = Field(description="≥ 0. Required.")
    gamma: Annotated[Float, Field(ge=0)] = Field(description="≥ 0. Required.")


def _params_tag(v: Any) -> str | None:
    if isinstance(v, str):
        return "auto" if v == "auto" else None
    return "custom" if isinstance(v, Mapping | TfaParams) else None


TfaParamsOrAuto = Annotated[
    Annotated[Literal["auto"], Tag("auto")] | Annotated[TfaParams, Tag("custom")],
    Discriminator(
        _params_tag,
        custom_error_type="vbi",
        custom_error_message="must be 'auto' or an object with alpha, beta and gamma",
    ),
]


class Tfa(_Model):
    """Time-frequency analysis of one bridge point's displacement."""

    signal: PointId = Field(description="The id of a bridge point. Required.")
    axis: Literal["y", "x"] = Field("y", description="'y' (vertical, the default) or 'x'.")
    method: Literal["rmst", "mst", "st"] = Field("rmst", description="The transform. Default 'rmst'.")
    f_min_hz: PositiveFloat = Field(
        0.5, description="Lower edge of the band searched for the ridge, Hz. Default 0.5."
    )
    f_max_hz: Float = Field(
        30.0,
        description="Upper edge, Hz: above f_min_hz and below half the clip's median frame rate. Default 30.",
    )
    params: TfaParamsOrAuto = Field(
        "auto", description="'auto' (optimised window) or {alpha, beta, gamma}. Default 'auto'."
    )

    @field_validator("f_max_hz")
    @classmethod
    def _above_f_min(cls, v: float, info: ValidationInfo) -> float:
        f_min = info.data.get("f_min_hz")
        if f_min is not None and v <= f_min:
            raise _fail(f"must be above f_min_hz ({_num(f_min)} Hz), got {_num(v)} Hz")
        return v


class VbiModel(_Model):
    """The vehicle-bridge model whose expected frequencies are drawn over the spectrogram."""

    span_mm: PositiveFloat = Field(description="Span length, mm. Required.")
    span_start_mm: Float = Field(0.0, description="World X of the span's first support, mm. Default 0.")
    bridge_freqs_hz: Annotated[list[PositiveFloat], Field(min_length=1)] = Field(
        description="Natural frequencies of the bridge alone, Hz, one per mode. Required."
    )
    vehicle_freq_hz: PositiveFloat = Field(
        description="Natural frequency of the vehicle alone, Hz. Required."
    )
    mass_ratio: Annotated[Float, Field(ge=0)] = Field(description="Vehicle mass / span mass. Required.")
    speed_mm_s: Float | None = Field(
        None,
        description="Constant crossing speed, mm/s, used when no vehicle track is measured. Default null.",
    )
    entry_s: Float = Field(
        0.0, description="Time the vehicle enters the span on that crossing, s. Default 0."
    )


# ----------------------------------------------------------------------------------------------
# The spec


class Spec(_Model):
    """The whole job spec (CONTRACT §2). Only ``bridge_points`` and ``reference_points`` are required."""

    version: Annotated[Literal[1], BeforeValidator(_version_int)] = Field(
        1, description="The spec's format; always 1. Default 1."
    )
    frame: Annotated[Int, Field(ge=0)] = Field(
        0, description="The frame the pixels are given in, and displacements are relative to. Default 0."
    )
    bridge_points: Annotated[list[BridgePoint], Field(min_length=1)] = Field(
        description="At least one. Required."
    )
    reference_points: Annotated[list[ReferencePoint], Field(min_length=2)] = Field(
        description="At least 2: 2 give a similarity per frame, 3 (not collinear) an affine map, 4 or more "
        "(4 of them with no 3 on a line) a homography. Required."
    )
    camera: CameraOrProfile | None = Field(
        None,
        description='Lens model; null (the default): no lens correction. {"profile": id} names a camera '
        "profile of the service, which replaces it by the profile's lens model.",
    )
    tracking: Tracking = Field(default_factory=Tracking, description="Default: all of Tracking's defaults.")
    vehicle: Vehicle = Field(default_factory=VehicleOff, description='Default {"mode": "off"}.')
    tfa: Tfa | None = Field(None, description="null (the default) turns the time-frequency analysis off.")
    vbi_model: VbiModel | None = Field(None, description="Expected frequencies to overlay. Default null.")

    @model_validator(mode="after")
    def _cross_checks(self) -> Spec:
        errors = _cross_field_errors(self)
        if errors:
            # One pydantic error carrying them all; parse_spec unpacks it into SpecError.errors.
            raise PydanticCustomError(
                "vbi_cross", "{msg}", {"msg": _join(errors), "errors": [list(e) for e in errors]}
            )
        return self

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict with every default filled in; ``parse_spec(spec.to_dict()) == spec``."""
        return self.model_dump(mode="json")


def _cross_field_errors(spec: Spec) -> list[tuple[str, str]]:
    errors: list[tuple[str, str]] = []
    seen: set[str] = set()
    for kind, points in (("bridge_points", spec.bridge_points), ("reference_points", spec.reference_points)):
        for i, p in enumerate(points):
            if p.id in seen:
                errors.append((f"{kind}[{i}].id", f"duplicate id '{p.id}'"))
            seen.add(p.id)

    if isinstance(spec.vehicle, VehicleTrack):
        wheel_ids: set[str] = set()
        for i, w in enumerate(spec.vehicle.wheels):
            if w.id in wheel_ids:
                errors.append((f"vehicle.wheels[{i}].id", f"duplicate id '{w.id}'"))
            wheel_ids.add(w.id)

    if spec.tfa is not None:
        bridge_ids = [p.id for p in spec.bridge_points]
        if spec.tfa.signal not in bridge_ids:
            if spec.tfa.signal in {p.id for p in spec.reference_points}:
                msg = f"'{spec.tfa.signal}' is a reference point; name a bridge point"
            else:
                msg = f"'{spec.tfa.signal}' names no bridge point"
            listed = ", ".join(f"'{b}'" for b in bridge_ids[:6]) + (", ..." if len(bridge_ids) > 6 else "")
            errors.append(("tfa.signal", f"{msg} (have {listed})"))

    errors.extend(_reference_geometry_errors(spec.reference_points))
    return errors


def _reference_geometry_errors(points: Sequence[ReferencePoint]) -> list[tuple[str, str]]:
    """Distinct world positions; 3 points not collinear; of 4 or more, 4 with no 3 on a line.

    "On a line" is within 0.1 % of the points' extent. 4 points in general position exist unless all
    the points but at most one lie on one line (take the line with the most points: two points off it
    and two on it, off the line through those two, make such a quadruple).
    """
    world = [p.world_mm for p in points]
    errors = []
    for i, j in itertools.combinations(range(len(world)), 2):
        if world[i] == world[j]:
            errors.append((f"reference_points[{j}].world_mm", f"same position as '{points[i].id}'"))
    n = len(world)
    if errors or n < 3:
        return errors
    extent = max(math.dist(a, b) for a, b in itertools.combinations(world, 2))
    tol = 1e-3 * extent
    most_on_a_line = 2
    for a, b in itertools.combinations(world, 2):
        ux, uy = b[0] - a[0], b[1] - a[1]
        length = math.hypot(ux, uy)
        on = sum(abs(ux * (p[1] - a[1]) - uy * (p[0] - a[0])) / length <= tol for p in world)
        most_on_a_line = max(most_on_a_line, on)
    if n == 3 and most_on_a_line == 3:
        msg = "the 3 points are on a line in world_mm; an affine fit needs a triangle"
        return [("reference_points", msg)]
    if n >= 4 and most_on_a_line >= n - 1:
        which = "3 of the 4 points are" if n == 4 else f"{most_on_a_line} of the {n} points are"
        return [
            (
                "reference_points",
                f"{which} on a line in world_mm; a homography needs 4 points with no 3 on a line",
            )
        ]
    return []


# ----------------------------------------------------------------------------------------------
# Parsing, loading, checking against the clip


def parse_spec(data: Mapping[str, Any]) -> Spec:
    """Validate a spec dict (e.g. from ``json.loads``) into a :class:`Spec`, defaults filled in.

    Raises SpecError listing every problem pydantic finds (then the cross-field checks: unique ids,
    ``tfa.signal``, reference geometry, which run once the fields themselves are valid).
    """
    if isinstance(data, Spec):
        return data
    if not isinstance(data, Mapping):
        raise SpecError([("", f"the spec must be a JSON object (got {_json_type(data)})")])
    try:
        return Spec.model_validate(dict(data))
    except ValidationError as err:
        raise SpecError(_spec_errors(err)) from None


class _DuplicateKey(Exception):
    def __init__(self, key: str):
        self.key = key


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKey(k)
        out[k] = v
    return out


def load_spec(path: str | os.PathLike[str]) -> Spec:
    """Read and validate a spec file (UTF-8 JSON). Problems with the file itself give a SpecError whose
    one message names the file (and the line and column of a JSON syntax error)."""
    name = os.fspath(path)

    def fail(what: str) -> SpecError:
        return SpecError([("", f"{name}: {what}")])

    try:
        with open(name, "rb") as f:
            raw = f.read()
    except FileNotFoundError:
        raise fail("no such file") from None
    except IsADirectoryError:
        raise fail("is a directory, not a spec file") from None
    except PermissionError:
        raise fail("cannot read the file (permission denied)") from None
    except OSError as err:
        raise fail(f"cannot read the file ({err.strerror or err})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise fail(f"not UTF-8 text (byte {err.start})") from None
    if not text.strip():
        raise fail("empty file, expected a JSON object")
    try:
        data = json.loads(text, object_pairs_hook=_no_duplicate_keys)
    except json.JSONDecodeError as err:
        raise fail(f"invalid JSON at line {err.lineno}, column {err.colno}: {err.msg}") from None
    except _DuplicateKey as err:
        raise fail(f"invalid spec: the key '{err.key}' appears twice in one JSON object") from None
    except RecursionError:
        raise fail("invalid JSON: nested too deeply") from None
    return parse_spec(data)


def check_against_video(spec: Spec, info: VideoInfo) -> None:
    """Check the spec against the clip it will run on; raises SpecError listing every problem.

    A camera profile (``{"profile": id}``) must have been resolved into its lens model (by the service)
    first. Every pixel must lie in the upright frame (x in [0, width − 1], y in [0, height − 1]), every
    wheel box inside it, ``frame`` and ``vehicle.frame`` must be frames of the clip, and ``tfa.f_max_hz``
    below half the median frame rate (the displacement is resampled to that rate).
    """
    errors: list[tuple[str, str]] = []
    if isinstance(spec.camera, CameraProfileRef):
        raise SpecError([("camera.profile", UNRESOLVED_PROFILE)])
    w, h = info.width, info.height
    outside = f"outside the {w}×{h} frame"
    for kind, points in (("bridge_points", spec.bridge_points), ("reference_points", spec.reference_points)):
        for i, p in enumerate(points):
            x, y = p.pixel
            if not (0 <= x <= w - 1 and 0 <= y <= h - 1):
                errors.append((f"{kind}[{i}].pixel", outside))
    if spec.frame >= info.frames:
        errors.append(("frame", _past_end(spec.frame, info.frames)))
    if isinstance(spec.vehicle, VehicleTrack):
        if spec.vehicle.frame >= info.frames:
            errors.append(("vehicle.frame", _past_end(spec.vehicle.frame, info.frames)))
        for i, wheel in enumerate(spec.vehicle.wheels):
            bx, by, bw, bh = wheel.box_px
            if not (bx >= 0 and by >= 0 and bx + bw <= w and by + bh <= h):
                errors.append((f"vehicle.wheels[{i}].box_px", outside))
    if spec.tfa is not None and info.fps > 0:
        nyquist = info.fps / 2
        f = spec.tfa.f_max_hz
        if f >= nyquist:
            where = "above" if f > nyquist else "at"
            msg = (
                f"{_num(f)} Hz is {where} the Nyquist frequency {_num(nyquist)} Hz "
                f"of this {_num(info.fps)} fps clip"
            )
            errors.append(("tfa.f_max_hz", msg))
    if errors:
        raise SpecError(errors)


UNRESOLVED_PROFILE = (
    "a camera profile is resolved by the service when the job is created; give the lens model itself "
    "(the camera object that vbi calibrate writes)"
)


def _past_end(k: int, frames: int) -> str:
    return f"{k} is past the end of the clip ({frames} frames, 0 to {frames - 1})"


# ----------------------------------------------------------------------------------------------
# Pydantic's errors in CONTRACT style

# Where a discriminated union sits: pydantic puts the chosen tag in the location after it.
_UNIONS: dict[tuple[str, ...], tuple[str, str] | None] = {
    ("camera",): ("model", "'pinhole' or 'fisheye'"),
    ("vehicle",): ("mode", "'off', 'detect' or 'track'"),
    ("tfa", "params"): None,
}


def _spec_errors(err: ValidationError) -> list[tuple[str, str]]:
    out: list[tuple[str, str]] = []
    for e in err.errors(include_url=False):
        if e["type"] == "vbi_cross":
            out.extend((str(f), str(m)) for f, m in e["ctx"]["errors"])
            continue
        loc = _strip_union_tags(e["loc"])
        path = _path(loc)
        kind = e["type"]
        if kind in ("union_tag_invalid", "union_tag_not_found") and tuple(loc) in _UNIONS:
            tag, tags = _UNIONS[tuple(loc)] or ("", "")
            path = f"{path}.{tag}"
            if kind == "union_tag_not_found":
                msg = f"required: {tags}"
            else:
                msg = f"must be {tags} (got {_show(e['ctx'].get('tag'))})"
        else:
            msg = _message(e)
        if (path, msg) not in out:
            out.append((path, msg))
    return out


def _strip_union_tags(loc: Sequence[str | int]) -> list[str | int]:
    parts: list[str | int] = []
    skip = False
    for item in loc:
        if skip:
            skip = False
            continue
        parts.append(item)
        skip = tuple(parts) in _UNIONS
    return parts


def _path(loc: Sequence[str | int]) -> str:
    path = ""
    for item in loc:
        if isinstance(item, int):
            path += f"[{item}]"
        else:
            path += f".{item}" if path else str(item)
    return path


def _message(e: Any) -> str:
    kind = e["type"]
    ctx = e.get("ctx") or {}
    got = f" (got {_show(e.get('input'))})"
    simple = {
        "missing": "required",
        "extra_forbidden": "unknown field",
        "int_type": "must be an integer" + got,
        "int_parsing": "must be an integer" + got,
        "int_from_float": "must be an integer" + got,
        "float_type": "must be a number" + got,
        "float_parsing": "must be a number" + got,
        "finite_number": "must be a finite number" + got,
        "string_type": "must be a string" + got,
        "bool_type": "must be true or false" + got,
        "list_type": "must be a list" + got,
        "tuple_type": "must be a list" + got,
        "dict_type": "must be an object" + got,
        "model_type": "must be an object" + got,
        "model_attributes_type": "must be an object" + got,
        "frozen_instance": "cannot be changed",
    }
    if kind in simple:
        return simple[kind]
    if kind in ("vbi", "vbi_cross"):
        return str(ctx.get("msg", e["msg"]))
    if kind == "value_error":
        return str(ctx.get("error", e["msg"]))
    if kind == "literal_error":
        return f"must be {ctx.get('expected')}{got}"
    if kind == "greater_than":
        return f"must be > {_num(ctx['gt'])}{got}"
    if kind == "greater_than_equal":
        return f"must be ≥ {_num(ctx['ge'])}{got}"
    if kind == "less_than":
        return f"must be < {_num(ctx['lt'])}{got}"
    if kind == "less_than_equal":
        return f"must be ≤ {_num(ctx['le'])}{got}"
    if kind == "too_short":
        n, actual = ctx.get("min_length"), ctx.get("actual_length")
        return f"at least {n} {'is' if n == 1 else 'are'} needed (got {actual})"
    if kind == "too_long":
        return f"at most {ctx.get('max_length')} allowed (got {ctx.get('actual_length')})"
    if kind == "string_too_short":
        return "must not be empty"
    msg = str(e["msg"])
    return msg[:1].lower() + msg[1:]


def _show(v: Any) -> str:
    """A short rendering of a bad input for a message: JSON (NaN shows as NaN), strings in single quotes."""
    if isinstance(v, str):
        text = f"'{v}'"
    else:
        try:
            text = json.dumps(v, ensure_ascii=False)
        except (TypeError, ValueError):
            text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _json_type(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, int | float):
        return "a number"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, list | tuple):
        return "a list"
    return type(v).__name__


def _num(v: float) -> str:
    """A number as people write it: 30, 0.5, 29.97."""
    return f"{v:.5g}" if isinstance(v, float) else str(v)


def _join(errors: list[tuple[str, str]]) -> str:
    return "; ".join(f"{f}: {m}" if f else m for f, m in errors)
