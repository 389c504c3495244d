"""``/api/v1/jobs/{id}/comparisons``: a succeeded job's result against a contact-sensor record (LVDTs,
accelerometers), by :func:`pipeline.compare.compare` in the API's thread pool; list, one, aligned series.

The record comes as the multipart field ``file`` (at most ``VBI_MAX_SENSOR_CSV_BYTES``); the other fields
are text: ``map`` (``p4=LVDT1,p2=ACC1``), optional ``kinds`` (``ACC1=acceleration``), ``units``
(``LVDT1=mm``), ``time_column`` or ``fs_hz``, ``lag_s`` (a known lag: no search) or ``lag_guess_s`` and
``max_lag_s`` (the search window), ``f_min_hz``, ``f_max_hz`` (the accelerometers' band).
Nothing is stored unless the comparison succeeds.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import FormData, UploadFile

from app import repositories as repo
from app.deps import OrgDep, SessionDep, SettingsDep
from app.models import Comparison
from app.problems import Problem, not_found, validation_problem
from app.schemas import ComparisonOut, PageOut
from pipeline.compare import Pairing, compare, parse_assignments, parse_pairing, write_comparison
from pipeline.errors import InputError

router = APIRouter(prefix="/api/v1/jobs/{job_id}/comparisons", tags=["comparisons"])

MULTIPART_ENVELOPE = 64 << 10  # room for the boundaries, part headers and text fields, bytes
TEXT_FIELDS = ("map", "kinds", "units", "time_column")
NUMBER_FIELDS = ("fs_hz", "lag_s", "lag_guess_s", "max_lag_s", "f_min_hz", "f_max_hz")
_CLI_PREFIX = re.compile(r"^--(map|kind|unit)\b\s*:?\s*")
_FLAGS = {
    "--max-lag": "max_lag_s",
    "--lag-guess": "lag_guess_s",
    "--f-max": "f_max_hz",
    "--f-min": "f_min_hz",
}


@dataclass(frozen=True)
class CompareRequest:
    """The form's fields, parsed: what :func:`pipeline.compare.compare` is called with."""

    pairings: list[Pairing]
    kinds: dict[str, str]
    units: dict[str, str]
    time_column: str | None
    numbers: dict[str, float]

    def document(self, filename: str, size: int) -> dict[str, Any]:
        """The ``request`` stored with the comparison."""
        return {
            "filename": filename,
            "size_bytes": size,
            "map": [f"{p.point}{'' if p.axis == 'y' else ':' + p.axis}={p.sensor}" for p in self.pairings],
            "kinds": self.kinds,
            "units": self.units,
            "time_column": self.time_column,
            **{k: self.numbers.get(k) for k in NUMBER_FIELDS},
        }


def _items(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _cli_free(message: str) -> str:
    """A pipeline message in the form's terms: without its CLI flag (``--map p9=X: ...`` → ``p9=X: ...``),
    the other flags it names as the form's fields (``--max-lag`` → ``max_lag_s``)."""
    message = _CLI_PREFIX.sub("", message)
    for flag, name in _FLAGS.items():
        message = message.replace(flag, name)
    return message


def parse_form(form: FormData) -> CompareRequest:
    """The form's fields; 422 naming each bad or unknown field."""
    errors: list[tuple[str, str]] = []
    for name in form.keys():
        if name not in ("file", *TEXT_FIELDS, *NUMBER_FIELDS):
            errors.append((name, "unknown field"))
    text: dict[str, str] = {}
    for name in TEXT_FIELDS:
        value = form.get(name)
        if isinstance(value, UploadFile):
            errors.append((name, "must be text, not a file"))
        elif value is not None and value.strip():
            text[name] = value.strip()
    if not isinstance(form.get("file"), UploadFile):
        errors.append(("file", "required: the sensor record (CSV)"))
    pairings: list[Pairing] = []
    if "map" not in text:
        errors.append(("map", "required: POINT=SENSOR pairs such as p4=LVDT1,p2=ACC1"))
    else:
        for item in _items(text["map"]):
            try:
                pairings.append(parse_pairing(item))
            except InputError as err:
                errors.append(("map", _cli_free(str(err))))
    assignments: dict[str, dict[str, str]] = {}
    for name, what in (("kinds", "kind"), ("units", "unit")):
        try:
            assignments[name] = parse_assignments(_items(text.get(name, "")), what)
        except InputError as err:
            errors.append((name, _cli_free(str(err))))
    numbers: dict[str, float] = {}
    for name in NUMBER_FIELDS:
        value = form.get(name)
        if value is None or (isinstance(value, str) and not value.strip()):
            continue
        try:
            x = float(value) if isinstance(value, str) else math.nan
        except ValueError:
            x = math.nan
        if not math.isfinite(x):
            errors.append((name, f"must be a number (got {str(value)[:40]!r})"))
        else:
            numbers[name] = x
    if "fs_hz" in numbers and "time_column" in text:
        errors.append(("fs_hz", "give time_column or fs_hz, not both"))
    if errors:
        raise validation_problem(errors, "Invalid comparison request")
    return CompareRequest(
        pairings, assignments.get("kinds", {}), assignments.get("units", {}), text.get("time_column"), numbers
    )


def _field_of(message: str, req: CompareRequest) -> str:
    """The form field a pipeline InputError is about."""
    if message.startswith("--map") or "no sensor column" in message or "names no bridge point" in message:
        return "map"
    if message.startswith("--kind") or " its kind is " in message:
        return "kinds"
    if message.startswith("--unit") or (req.units and "unit" in message):
        return "units"
    if "time column" in message:
        return "time_column"
    if "sample rate" in message:
        return "fs_hz"
    for flag, name in _FLAGS.items():
        if message.startswith(flag):
            return name
    if message.startswith("the band"):
        return "f_min_hz"
    return "file"


def _safe_name(filename: str) -> str:
    """The client's file name as one harmless path segment (it names the file in error messages)."""
    name = re.sub(r"[^A-Za-z0-9._-]", "_", Path(filename or "").name)[:120].lstrip(".-")
    return name or "sensors.csv"


def _require_result(sm: sessionmaker[Session], org_id: str, job_id: str) -> None:
    """404 for a job that is not the organisation's; 409 for one without a result (not succeeded, or a
    calibration)."""
    with sm() as session:
        job = repo.get_job(session, org_id, job_id)
        if job is None:
            raise not_found("Job", job_id)
        if job.kind != "analyze" or repo.get_result(session, org_id, job_id) is None:
            what = "a calibration job" if job.kind != "analyze" else f"the job is {job.status}"
            raise Problem(409, "not-ready", "No result", f"{what}: only a succeeded analysis can be compared")


def _compute(
    sm: sessionmaker[Session], org_id: str, job_id: str, work: Path, csv_path: Path, req: CompareRequest
) -> tuple[dict[str, Any], bytes | None]:
    """Write the job's ``result.json`` and ``displacement.csv`` from the database into ``work``, compare,
    and return ``(comparison.json, aligned.csv or None)``; 422 for the pipeline's InputError."""
    result_dir = work / "result"
    result_dir.mkdir()
    with sm() as session:
        result = repo.get_result(session, org_id, job_id)
        data = repo.get_result_file(session, org_id, job_id, "displacement.csv")
        if result is None or data is None:
            raise not_found("Job", job_id)
        (result_dir / "result.json").write_text(json.dumps(result.summary), encoding="utf-8")
        (result_dir / "displacement.csv").write_bytes(data)
    n = req.numbers
    optional = {k: n[k] for k in ("lag_s", "lag_guess_s", "max_lag_s", "f_min_hz", "f_max_hz") if k in n}
    try:
        cmp = compare(
            result_dir,
            csv_path,
            req.pairings,
            kinds=req.kinds,
            units=req.units,
            time_column=req.time_column,
            fs_hz=n.get("fs_hz"),
            **optional,
        )
        paths = write_comparison(cmp, work / "out")
    except InputError as err:
        message = _cli_free(str(err).replace(str(result_dir), "the job's result").replace(str(work), "."))
        raise Problem(
            422,
            "validation-error",
            "Cannot compare",
            message,
            [{"field": _field_of(str(err), req), "message": message}],
        ) from err
    aligned = next((p.read_bytes() for p in paths if p.name == "aligned.csv"), None)
    summary = cmp.summary()
    summary["result_dir"] = f"/api/v1/jobs/{job_id}"
    return summary, aligned


def _store(
    sm: sessionmaker[Session],
    org_id: str,
    job_id: str,
    request: dict[str, Any],
    summary: dict[str, Any],
    aligned: bytes | None,
) -> ComparisonOut:
    with sm() as session:
        try:
            row = repo.create_comparison(
                session, org_id, job_id, request=request, summary=summary, aligned_csv=aligned
            )
        except repo.NotFound as err:  # the job was deleted meanwhile
            raise not_found("Job", job_id) from err
        session.commit()
        return _out(row)


def _aligned_url(row: Comparison) -> str | None:
    has = any(p.get("kind") == "displacement" for p in (row.summary or {}).get("pairs", []))
    return f"/api/v1/jobs/{row.job_id}/comparisons/{row.id}/aligned.csv" if has else None


def _out(row: Comparison) -> ComparisonOut:
    return ComparisonOut(
        id=row.id,
        job_id=row.job_id,
        created_at=row.created_at,
        request=row.request,
        summary=row.summary,
        aligned_csv=_aligned_url(row),
    )


def _copy(src: Any, dst: Path) -> None:
    src.seek(0)
    with dst.open("wb") as fh:
        shutil.copyfileobj(src, fh, 1 << 20)


@router.post("", status_code=201, response_model=ComparisonOut)
async def create_comparison(job_id: str, request: Request, org: OrgDep, settings: SettingsDep) -> Response:
    """Compare the succeeded job's result with the sensor record in the multipart field ``file`` (module
    docstring): 201 with the comparison (``summary``: the lag found, per displacement sensor RMSE, peak
    error and correlation, per accelerometer the two ridges). 422 naming the field for a bad record or
    pairing (no overlap in time, an unknown point or column, a cell that is not a number), 409 for a job
    without a result, 413 for a record over the limit."""
    sm = request.app.state.sessionmaker
    await run_in_threadpool(_require_result, sm, org.id, job_id)
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype != "multipart/form-data":
        raise Problem(
            415,
            "unsupported-media-type",
            "Unsupported media type",
            f"send the sensor record as multipart/form-data, not '{ctype or 'nothing'}'",
        )
    limit = settings.max_sensor_csv_bytes
    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > limit + MULTIPART_ENVELOPE:
        raise Problem(413, "too-large", "Sensor record too large", f"the limit is {limit} bytes")
    form = await request.form(max_files=1, max_fields=len(TEXT_FIELDS) + len(NUMBER_FIELDS))
    try:
        req = parse_form(form)
        upload = form["file"]
        assert isinstance(upload, UploadFile)
        size = upload.size if upload.size is not None else -1
        if size > limit:
            raise Problem(413, "too-large", "Sensor record too large", f"the limit is {limit} bytes")
        filename = upload.filename or ""
        with tempfile.TemporaryDirectory(prefix="vbi-compare-") as tmp:
            work = Path(tmp)
            csv_path = work / _safe_name(filename)
            await run_in_threadpool(_copy, upload.file, csv_path)
            size = csv_path.stat().st_size
            if size > limit:
                raise Problem(413, "too-large", "Sensor record too large", f"the limit is {limit} bytes")
            summary, aligned = await run_in_threadpool(_compute, sm, org.id, job_id, work, csv_path, req)
        summary["sensors_file"] = filename
        doc = req.document(filename, size)
        out = await run_in_threadpool(_store, sm, org.id, job_id, doc, summary, aligned)
    finally:
        await form.close()
    return Response(
        out.model_dump_json(),
        status_code=201,
        media_type="application/json",
        headers={"Location": f"/api/v1/jobs/{job_id}/comparisons/{out.id}"},
    )


def _job_or_404(session: Session, org_id: str, job_id: str) -> None:
    if repo.get_job(session, org_id, job_id) is None:
        raise not_found("Job", job_id)


@router.get("", response_model=PageOut)
def list_comparisons(
    job_id: str,
    org: OrgDep,
    session: SessionDep,
    limit: Annotated[int, Query(ge=1, le=200)] = 50,
    offset: Annotated[int, Query(ge=0)] = 0,
) -> PageOut:
    """The job's comparisons, newest first."""
    _job_or_404(session, org.id, job_id)
    page = repo.list_comparisons(session, org.id, job_id, limit=limit, offset=offset)
    return PageOut(
        items=[_out(c) for c in page.items],
        total=page.total,
        limit=page.limit,
        offset=page.offset,
        next_offset=page.next_offset,
    )


@router.get("/{comparison_id}", response_model=ComparisonOut)
def get_comparison(job_id: str, comparison_id: str, org: OrgDep, session: SessionDep) -> ComparisonOut:
    """One comparison of the job."""
    row = repo.get_comparison(session, org.id, job_id, comparison_id)
    if row is None:
        raise not_found("Comparison", comparison_id)
    return _out(row)


@router.get("/{comparison_id}/aligned.csv", response_class=Response)
def get_aligned(job_id: str, comparison_id: str, org: OrgDep, session: SessionDep) -> Response:
    """``aligned.csv`` of ``vbi compare``: one row per clip frame, ``t_s`` (vision time), ``t_sensor_s``,
    then per displacement pair the vision's and the zeroed sensor's mm, empty where not shared."""
    row = repo.get_comparison(session, org.id, job_id, comparison_id)
    if row is None:
        raise not_found("Comparison", comparison_id)
    data = repo.get_comparison_aligned(session, org.id, job_id, comparison_id)
    if data is None:
        raise Problem(404, "not-found", "No aligned series", "this comparison has no displacement sensor")
    return Response(
        data,
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="{comparison_id}-aligned.csv"'},
    )
