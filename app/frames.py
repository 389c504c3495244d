"""Redacted frames of stored videos (for point picking): decode frame k, blur people and faces
(``pipeline.privacy``), encode as JPEG, cache it in storage. No unredacted image leaves this module."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cv2

from app.storage import Storage, validate_key
from pipeline.privacy import Redactor
from pipeline.video import read_frame

JPEG_QUALITY = 88


def preview_key(org_id: str, video_id: str, k: int) -> str:
    """``orgs/{org}/previews/{video}/{k}.jpg``: cached redacted frames, deleted with the video."""
    return validate_key(f"orgs/{org_id}/previews/{video_id}/{int(k)}.jpg")


def preview_prefix(org_id: str, video_id: str) -> str:
    return validate_key(f"orgs/{org_id}/previews/{video_id}")


@lru_cache(maxsize=2)
def redactor(model: str | None) -> Redactor:
    """One redactor per process (loading the detectors costs more than a frame)."""
    return Redactor(model)


def redacted_jpeg(
    storage: Storage, clip: Path, org_id: str, video_id: str, k: int, privacy_model: str | None
) -> bytes:
    """The JPEG of frame ``k`` with people and faces blurred (cached)."""
    key = preview_key(org_id, video_id, k)
    if storage.exists(key):
        with storage.open(key) as fh:
            return fh.read()
    frame = read_frame(clip, k, color=True)
    img = redactor(privacy_model).redact(frame.bgr)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    data = buf.tobytes()
    storage.put_bytes(key, data)
    return data
