"""Stored files (uploaded clips, job files) behind a small interface.

Keys are made by the server (:func:`video_key`, :func:`job_key`), never from a client's filename, and
look like object-store keys: ``orgs/{org}/videos/{uuid}``. :class:`Storage` is what the service needs;
:class:`LocalStorage` keeps the files under a directory, and an S3-compatible backend can implement the
same protocol later (its ``local_file`` would download to a temporary file).

Writes are atomic: the bytes go to a temporary file in the key's directory, are flushed to disk, and
the file is renamed onto the key. A failed, interrupted or oversized upload leaves nothing behind.
Streams are consumed chunk by chunk with a running SHA-256: memory stays flat whatever the size.
"""

from __future__ import annotations

import asyncio
import hashlib
import os
import re
import secrets
import shutil
from collections.abc import AsyncIterable, Iterable, Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path
from typing import IO, BinaryIO, Protocol, runtime_checkable

__all__ = [
    "InvalidKey",
    "LocalStorage",
    "Storage",
    "UploadTooLarge",
    "job_key",
    "job_prefix",
    "org_prefix",
    "validate_key",
    "video_key",
]

_SEGMENT = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
_ID = re.compile(r"[0-9a-f]{32}")
MAX_KEY_LENGTH = 1024
_TMP_PREFIX = ".tmp-"
_ASYNC_BUFFER = 1 << 20  # bytes gathered before one write in a worker thread


class InvalidKey(ValueError):
    """A storage key that is not of the form ``seg/seg/...`` with segments of ``[A-Za-z0-9_.-]``."""


class UploadTooLarge(Exception):
    """The stream was longer than ``max_bytes``; nothing was stored."""

    def __init__(self, max_bytes: int):
        self.max_bytes = max_bytes
        super().__init__(f"the upload is larger than the limit of {max_bytes} bytes")


def validate_key(key: str) -> str:
    """``key`` if it is a valid storage key, else :class:`InvalidKey`.

    Valid: 1 to 1024 characters, ``/``-separated segments of ``[A-Za-z0-9_.-]`` that do not start with
    a dot or a dash (so no ``.``, ``..``, hidden or temporary names); no leading, trailing or double slash.
    """
    if not isinstance(key, str) or not 0 < len(key) <= MAX_KEY_LENGTH:
        raise InvalidKey(f"invalid storage key {key!r}: must be 1 to {MAX_KEY_LENGTH} characters")
    for seg in key.split("/"):
        if not _SEGMENT.fullmatch(seg):
            raise InvalidKey(
                f"invalid storage key {key!r}: segment {seg!r} is not [A-Za-z0-9_.-] "
                "starting with a letter, a digit or '_'"
            )
    return key


def _check_id(what: str, value: str) -> str:
    if not isinstance(value, str) or not _ID.fullmatch(value):
        raise InvalidKey(f"invalid {what} {value!r}: must be 32 lowercase hex digits")
    return value


def org_prefix(org_id: str) -> str:
    """``orgs/{org}/``: everything stored for one organisation."""
    return f"orgs/{_check_id('organisation id', org_id)}/"


def video_key(org_id: str, video_id: str) -> str:
    """``orgs/{org}/videos/{uuid}``: an uploaded clip."""
    return f"{org_prefix(org_id)}videos/{_check_id('video id', video_id)}"


def job_prefix(org_id: str, job_id: str) -> str:
    """``orgs/{org}/jobs/{uuid}/``: the files of one job."""
    return f"{org_prefix(org_id)}jobs/{_check_id('job id', job_id)}/"


ANNOTATED_VIDEO = "annotated.mp4"
"""The worker's annotated MP4 of a job, under the job's prefix (too large for the database)."""


def job_key(org_id: str, job_id: str, filename: str) -> str:
    """``orgs/{org}/jobs/{uuid}/{filename}``; ``filename`` is a server-chosen single segment."""
    if not isinstance(filename, str) or "/" in filename:
        raise InvalidKey(f"invalid job file name {filename!r}: must be one path segment")
    return validate_key(job_prefix(org_id, job_id) + filename)


@runtime_checkable
class Storage(Protocol):
    """Where clips and job files are kept. Keys are validated by :func:`validate_key`."""

    def put_stream(self, key: str, chunks: Iterable[bytes], max_bytes: int | None = None) -> tuple[int, str]:
        """Store the chunks atomically; ``(size, sha256_hex)``; :class:`UploadTooLarge` past ``max_bytes``."""
        ...

    async def put_stream_async(
        self, key: str, chunks: AsyncIterable[bytes], max_bytes: int | None = None
    ) -> tuple[int, str]:
        """:meth:`put_stream` for an async stream (a request body), without blocking the event loop."""
        ...

    def put_bytes(self, key: str, data: bytes) -> tuple[int, str]:
        """Store ``data`` atomically; ``(size, sha256_hex)``."""
        ...

    def open(self, key: str) -> BinaryIO:
        """The stored bytes for reading; FileNotFoundError when absent."""
        ...

    def local_file(self, key: str) -> AbstractContextManager[Path]:
        """A local path holding the stored bytes, valid inside the ``with`` block (PyAV wants a path)."""
        ...

    def exists(self, key: str) -> bool:
        """Whether ``key`` is stored."""
        ...

    def delete(self, key: str) -> bool:
        """Remove ``key``; whether it existed."""
        ...

    def delete_prefix(self, prefix: str) -> int:
        """Remove every key under ``prefix`` (whole segments: ``orgs/a/jobs/b/``); how many were removed."""
        ...


class LocalStorage:
    """:class:`Storage` in a directory: the key ``a/b/c`` is the file ``root/a/b/c``."""

    def __init__(self, root: str | os.PathLike[str]):
        self.root = Path(root).expanduser().resolve()

    def __repr__(self) -> str:
        return f"LocalStorage({str(self.root)!r})"

    # -- paths --

    def local_path(self, key: str) -> Path:
        """The file that holds (or would hold) ``key``."""
        return self.root.joinpath(*validate_key(key).split("/"))

    # -- writing --

    @contextmanager
    def _atomic_writer(self, key: str) -> Iterator[IO[bytes]]:
        """A temporary file beside ``key``'s file, renamed onto it if the block succeeds, else removed
        together with the directories this call created."""
        path = self.local_path(key)
        tmp = path.parent / f"{_TMP_PREFIX}{path.name}-{secrets.token_hex(8)}"
        created: list[Path] = []
        for _ in range(5):  # a concurrent delete may prune the directory between mkdir and open
            created = self._make_parents(path.parent) or created
            try:
                fh = open(tmp, "xb")  # closed by the with block below
                break
            except FileNotFoundError:
                continue
        else:
            raise OSError(f"could not create a file in {path.parent}")
        try:
            with fh:
                yield fh
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            self._remove_empty(created)
            raise

    def _make_parents(self, directory: Path) -> list[Path]:
        """``mkdir -p directory``; the directories it made, deepest first."""
        made: list[Path] = []
        d = directory
        while d != self.root and not d.exists():
            made.append(d)
            d = d.parent
        directory.mkdir(parents=True, exist_ok=True)
        return made

    @staticmethod
    def _remove_empty(dirs: list[Path]) -> None:
        for d in dirs:
            try:
                d.rmdir()
            except OSError:
                return  # not empty (another upload uses it) or gone

    def put_stream(self, key: str, chunks: Iterable[bytes], max_bytes: int | None = None) -> tuple[int, str]:
        """Write the chunks to ``key`` atomically with a running SHA-256; ``(size, sha256_hex)``.

        Raises :class:`UploadTooLarge` (leaving nothing) as soon as more than ``max_bytes`` arrived.
        """
        digest, size = hashlib.sha256(), 0
        with self._atomic_writer(key) as fh:
            for chunk in chunks:
                size += len(chunk)
                if max_bytes is not None and size > max_bytes:
                    raise UploadTooLarge(max_bytes)
                digest.update(chunk)
                fh.write(chunk)
        return size, digest.hexdigest()

    async def put_stream_async(
        self, key: str, chunks: AsyncIterable[bytes], max_bytes: int | None = None
    ) -> tuple[int, str]:
        """:meth:`put_stream` for an async stream: chunks are gathered up to 1 MiB, then hashed and
        written in a worker thread, so the event loop never waits on the disk."""
        digest, size = hashlib.sha256(), 0

        with self._atomic_writer(key) as fh:

            def write(data: bytes) -> None:
                digest.update(data)
                fh.write(data)

            buf = bytearray()
            async for chunk in chunks:
                size += len(chunk)
                if max_bytes is not None and size > max_bytes:
                    raise UploadTooLarge(max_bytes)
                buf += chunk
                if len(buf) >= _ASYNC_BUFFER:
                    data, buf = bytes(buf), bytearray()
                    await asyncio.to_thread(write, data)
            if buf:
                await asyncio.to_thread(write, bytes(buf))
        return size, digest.hexdigest()

    def put_bytes(self, key: str, data: bytes) -> tuple[int, str]:
        """Store ``data`` at ``key`` atomically; ``(size, sha256_hex)``."""
        return self.put_stream(key, [data])

    # -- reading --

    def open(self, key: str) -> BinaryIO:
        """The file of ``key`` opened for binary reading; FileNotFoundError when absent."""
        path = self.local_path(key)
        if not path.is_file():
            raise FileNotFoundError(f"no stored file for key {key!r}")
        return open(path, "rb")

    @contextmanager
    def local_file(self, key: str) -> Iterator[Path]:
        """The stored file's own path (nothing is copied); FileNotFoundError when absent."""
        path = self.local_path(key)
        if not path.is_file():
            raise FileNotFoundError(f"no stored file for key {key!r}")
        yield path

    def exists(self, key: str) -> bool:
        """Whether ``key`` is stored."""
        return self.local_path(key).is_file()

    # -- deleting --

    def delete(self, key: str) -> bool:
        """Remove ``key``'s file (and its directories, when left empty); whether it existed."""
        path = self.local_path(key)
        try:
            path.unlink()
        except FileNotFoundError:
            return False
        self._prune(path.parent)
        return True

    def delete_prefix(self, prefix: str) -> int:
        """Remove every file under ``prefix`` (``orgs/a/jobs/b/``: a whole directory); how many."""
        stripped = prefix.rstrip("/")
        path = self.local_path(stripped)
        if path.is_file():
            return int(self.delete(stripped))
        if not path.is_dir():
            return 0
        n = sum(1 for p in path.rglob("*") if p.is_file() and not p.name.startswith(_TMP_PREFIX))
        shutil.rmtree(path, ignore_errors=True)
        self._prune(path.parent)
        return n

    def _prune(self, directory: Path) -> None:
        """Remove ``directory`` and its parents below the root while they are empty."""
        d = directory
        while d != self.root and self.root in d.parents:
            try:
                d.rmdir()
            except OSError:
                return
            d = d.parent
