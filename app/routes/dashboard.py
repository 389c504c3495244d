"""The browser dashboard: static files of ``app/dashboard/`` at ``/`` and ``/static/``, and plotly's
``plotly.min.js`` from the installed ``plotly`` package (no CDN: it works with no internet).

The page is one HTML shell whose ES modules use only the public API under ``/api/v1`` (signed in with
the session cookie of :mod:`app.sessions`). Every page carries a strict Content-Security-Policy: scripts
only from this origin (no inline script, no eval), no plugins, no framing, requests only to this origin.
"""

from __future__ import annotations

import re
from functools import lru_cache
from importlib import resources
from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse, Response

from app.problems import not_found

router = APIRouter(include_in_schema=False)

DASHBOARD_DIR = Path(__file__).resolve().parent.parent / "dashboard"

# style-src allows inline style attributes: plotly sets them on the SVG it draws (scripts stay strict)
CSP = "; ".join(
    [
        "default-src 'none'",
        "script-src 'self'",
        "style-src 'self' 'unsafe-inline'",
        "img-src 'self' data: blob:",
        "media-src 'self'",
        "font-src 'self'",
        "connect-src 'self'",
        "base-uri 'none'",
        "form-action 'self'",
        "frame-ancestors 'none'",
        "object-src 'none'",
    ]
)
PAGE_HEADERS = {
    "Content-Security-Policy": CSP,
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "X-Frame-Options": "DENY",
    "Cache-Control": "no-cache",
}
MEDIA_TYPES = {
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".svg": "image/svg+xml",
    ".png": "image/png",
}
_NAME = re.compile(r"[A-Za-z0-9_-]+(?:/[A-Za-z0-9_-]+)*\.[a-z]+")


@lru_cache(maxsize=1)
def plotly_js() -> Path | None:
    """``plotly.min.js`` of the installed ``plotly`` package, None when it is missing."""
    try:
        path = Path(str(resources.files("plotly") / "package_data" / "plotly.min.js"))
    except ModuleNotFoundError:
        return None
    return path if path.is_file() else None


@router.get("/")
def index() -> FileResponse:
    """The dashboard's page (one shell; the views are chosen by the URL's fragment)."""
    return FileResponse(
        DASHBOARD_DIR / "index.html", media_type="text/html; charset=utf-8", headers=PAGE_HEADERS
    )


@router.get("/static/plotly.min.js")
def plotly() -> Response:
    """plotly.js, from the installed Python package."""
    path = plotly_js()
    if path is None:
        raise not_found("File", "plotly.min.js")
    return FileResponse(
        path, media_type=MEDIA_TYPES[".js"], headers={"Cache-Control": "public, max-age=86400"}
    )


@router.get("/static/{name:path}")
def static(name: str) -> Response:
    """A file of ``app/dashboard/`` (scripts, styles, icons); nothing outside it."""
    path = DASHBOARD_DIR / name
    if not _NAME.fullmatch(name) or path.suffix not in MEDIA_TYPES or not path.is_file():
        raise not_found("File", name)
    return FileResponse(
        path,
        media_type=MEDIA_TYPES[path.suffix],
        headers={"Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff"},
    )
