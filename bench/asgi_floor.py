"""The floor of ``bench/api.py``: a bare ASGI app answering every request with a fixed job-sized JSON body,
served by the same uvicorn set-up as ``vbi api`` (what the HTTP server alone costs)."""

from __future__ import annotations

from typing import Any

BODY = b'{"id":"0123456789abcdef0123456789abcdef","status":"running","stage":"tracking","progress":0.5}'
_HEADERS = [(b"content-type", b"application/json"), (b"content-length", str(len(BODY)).encode())]


async def app(scope: dict[str, Any], receive: Any, send: Any) -> None:
    if scope["type"] != "http":
        return
    await send({"type": "http.response.start", "status": 200, "headers": _HEADERS})
    await send({"type": "http.response.body", "body": BODY})
