"""``/api/v1/cameras``: camera profiles of an organisation, calibrated from an uploaded checkerboard clip by
a job of kind ``calibrate`` (run by the workers like any analysis: polled, cancelled and failed through
``/api/v1/jobs/{id}``); list, one, delete. :func:`resolve_profile` turns a spec's ``{"profile": id}``
camera into the profile's lens model when a job is created."""

from __future__ import annotations

import logging
from typing import Annotated

from fastapi import APIRouter, Header, Query, Response
from sqlalchemy.orm import Session

from app import repositories as repo
from app.deps import OrgDep, SessionDep, SettingsDep
from app.job_creation import accepted, create_and_enqueue, video_or_422
from app.problems import not_found, validation_problem
from app.schemas import CameraCreate, CameraOut, JobOut, PageOut
from pipeline.calibration import parse_board
from pipeline.errors import InputError
from pipeline.spec import CameraProfileRef, Spec, parse_spec

log = logging.getLogger("vbi.api")
router = APIRouter(prefix="/api/v1/cameras", tags=["cameras"])


def resolve_profile(session: Session, org_id: str, spec: Spec) -> Spec:
    """``spec`` with a ``camera`` of ``{"profile": id}`` replaced by that profile's lens model (so the
    stored spec runs the same even once the profile is deleted); other specs unchanged. 422 with the
    field ``spec.camera.profile`` for a profile that is not the organisation's."""
    if not isinstance(spec.camera, CameraProfileRef):
        return spec
    profile = repo.get_camera_profile(session, org_id, spec.camera.profile)
    if profile is None:
        raise validation_problem(
            [("spec.camera.profile", f"no camera profile '{spec.camera.profile}'")], "Invalid job spec"
        )
    return parse_spec({**spec.to_dict(), "camera": profile.camera})


def calibration_spec(body: CameraCreate) -> dict:
    """The spec of a ``calibrate`` job: ``{board: [cols, rows], square_mm, model, name}``."""
    try:
        cols, rows = parse_board(body.board)
    except InputError as err:
        message = str(err).removeprefix("--board: ")
        raise validation_problem([("board", message)]) from err
    return {
        "board": [cols, rows],
        "square_mm": body.square_mm,
        "model": "fisheye" if body.fisheye else "pinhole",
        "name": body.name,
    }


@router.post("", status_code=202, response_model=JobOut)
def create_camera(
    body: CameraCreate,
    org: OrgDep,
    session: SessionDep,
    settings: SettingsDep,
    idempotency_key: Annotated[str | None, Header(max_length=255)] = None,
) -> Response:
    """Start calibrating a camera from the checkerboard clip ``video_id``: 202 with the job (kind
    ``calibrate``; ``Location: /api/v1/jobs/{id}``). Once it succeeds the profile is listed (``GET
    /api/v1/cameras?job_id=...``); a clip with no board, another board size or fewer than 5 usable views
    fails the job with the reason in its ``error``."""
    spec = calibration_spec(body)
    video = video_or_422(session, org.id, body.video_id)
    job = create_and_enqueue(
        session,
        settings,
        org.id,
        video.id,
        spec,
        idempotency_key=idempotency_key,
        body_hash=repo.request_hash(video.id, {"calibrate": body.model_dump(mode="json")}),
        kind="calibrate",
    )
    return accepted(job)


@router.get("", response_model=PageOut)
def list_cameras(
    org: OrgDep,
    session: SessionDep,
    job_id: str | None = None,
    limit: Annotated[int, Query(ge=1, le=200)] = 50,
    offset: Annotated[int, Query(ge=0)] = 0,
) -> PageOut:
    """The organisation's camera profiles, newest first (without their reports); ``job_id``: the one
    that calibration job made."""
    page = repo.list_camera_profiles(session, org.id, job_id=job_id, limit=limit, offset=offset)
    return PageOut(
        items=[CameraOut.of(p) for p in page.items],
        total=page.total,
        limit=page.limit,
        offset=page.offset,
        next_offset=page.next_offset,
    )


@router.get("/{camera_id}", response_model=CameraOut)
def get_camera(camera_id: str, org: OrgDep, session: SessionDep) -> CameraOut:
    """One profile with the calibration's report (RMS reprojection error, views used, warnings)."""
    profile = repo.get_camera_profile(session, org.id, camera_id)
    if profile is None:
        raise not_found("Camera profile", camera_id)
    return CameraOut.of(profile, with_report=True)


@router.delete("/{camera_id}", status_code=204)
def delete_camera(camera_id: str, org: OrgDep, session: SessionDep) -> Response:
    """Delete the profile; jobs that used it keep their copy of its lens model."""
    if not repo.delete_camera_profile(session, org.id, camera_id):
        raise not_found("Camera profile", camera_id)
    session.commit()
    return Response(status_code=204)
