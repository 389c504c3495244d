"""``app.storage``: server-made keys, atomic streamed writes, nothing left by a failed upload, flat memory."""

from __future__ import annotations

import asyncio
import hashlib
import tracemalloc
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import pytest

from app.models import new_id
from app.storage import (
    InvalidKey,
    LocalStorage,
    Storage,
    UploadTooLarge,
    job_key,
    job_prefix,
    validate_key,
    video_key,
)

MiB = 1 << 20
ORG, VID, JOB = new_id(), new_id(), new_id()


@pytest.fixture
def store(tmp_path: Path) -> LocalStorage:
    return LocalStorage(tmp_path / "files")


def files_under(root: Path) -> list[Path]:
    """Everything (files and directories) under ``root``."""
    return sorted(root.rglob("*")) if root.exists() else []


def chunks(n: int, size: int = MiB) -> Iterator[bytes]:
    for i in range(n):
        yield bytes([i % 251]) * size


def test_is_a_storage(store: LocalStorage) -> None:
    assert isinstance(store, Storage)


def test_keys_are_made_by_the_server() -> None:
    assert video_key(ORG, VID) == f"orgs/{ORG}/videos/{VID}"
    assert job_key(ORG, JOB, "displacement.csv") == f"orgs/{ORG}/jobs/{JOB}/displacement.csv"
    assert job_prefix(ORG, JOB) == f"orgs/{ORG}/jobs/{JOB}/"
    for bad in ["../x", "a" * 31, "A" * 32, f"{ORG}/x", ""]:
        with pytest.raises(InvalidKey):
            video_key(bad, VID)
        with pytest.raises(InvalidKey):
            video_key(ORG, bad)
    with pytest.raises(InvalidKey):
        job_key(ORG, JOB, "../../x")
    with pytest.raises(InvalidKey):
        job_key(ORG, JOB, "a/b")


@pytest.mark.parametrize(
    "key",
    [
        "",
        "/abs/path",
        "a/../b",
        "..",
        "a/./b",
        "a//b",
        "a/b/",
        "a\\b",
        "a b",
        "ünï",
        "a/.hidden",
        "a/-dash",
        "a\x00b",
        "x" * 1025,
        "C:/x",
    ],
)
def test_invalid_keys_are_refused(store: LocalStorage, key: str) -> None:
    with pytest.raises(InvalidKey):
        validate_key(key)
    with pytest.raises(InvalidKey):
        store.put_bytes(key, b"x")
    with pytest.raises(InvalidKey):
        store.exists(key)
    assert files_under(store.root) == []


@pytest.mark.parametrize("key", ["a", "a/b.c", "orgs/x_y/videos/Z-9", "v1.2.3/file_name.tar.gz"])
def test_valid_keys(key: str) -> None:
    assert validate_key(key) == key


def test_round_trip(store: LocalStorage) -> None:
    key = video_key(ORG, VID)
    data = b"".join(chunks(3, 1000))
    size, digest = store.put_stream(key, chunks(3, 1000))
    assert (size, digest) == (len(data), hashlib.sha256(data).hexdigest())
    assert store.exists(key)
    with store.open(key) as fh:
        assert fh.read() == data
    assert store.local_path(key) == store.root / "orgs" / ORG / "videos" / VID
    with store.local_file(key) as path:
        assert path.read_bytes() == data
    assert [p.name for p in store.local_path(key).parent.iterdir()] == [VID]  # no temporary file left


def test_put_bytes_and_overwrite(store: LocalStorage) -> None:
    key = job_key(ORG, JOB, "result.json")
    assert store.put_bytes(key, b"one") == (3, hashlib.sha256(b"one").hexdigest())
    store.put_bytes(key, b"second")
    assert store.local_path(key).read_bytes() == b"second"


def test_empty_stream(store: LocalStorage) -> None:
    assert store.put_stream("a/empty", iter(())) == (0, hashlib.sha256(b"").hexdigest())
    assert store.local_path("a/empty").read_bytes() == b""


def test_oversized_upload_leaves_nothing(store: LocalStorage) -> None:
    consumed = []

    def gen() -> Iterator[bytes]:
        for i, c in enumerate(chunks(10, 1000)):
            consumed.append(i)
            yield c

    with pytest.raises(UploadTooLarge) as err:
        store.put_stream(video_key(ORG, VID), gen(), max_bytes=4500)
    assert err.value.max_bytes == 4500
    assert "4500" in str(err.value)
    assert consumed == [0, 1, 2, 3, 4]  # stopped at the first chunk past the limit
    assert files_under(store.root) == []  # no file, no temporary file, no directory


def test_exactly_the_limit_is_accepted(store: LocalStorage) -> None:
    assert store.put_stream("a/b", chunks(3, 10), max_bytes=30)[0] == 30


def test_failed_upload_leaves_nothing(store: LocalStorage) -> None:
    def broken() -> Iterator[bytes]:
        yield b"x" * 1000
        raise ConnectionResetError("client went away")

    with pytest.raises(ConnectionResetError):
        store.put_stream(video_key(ORG, VID), broken())
    assert files_under(store.root) == []


def test_failed_overwrite_keeps_the_old_file_and_its_directory(store: LocalStorage) -> None:
    key = video_key(ORG, VID)
    store.put_bytes(key, b"old")
    with pytest.raises(UploadTooLarge):
        store.put_stream(key, chunks(2, 10), max_bytes=15)
    assert store.local_path(key).read_bytes() == b"old"
    assert [p.name for p in store.local_path(key).parent.iterdir()] == [VID]


def test_a_failed_upload_leaves_other_files_alone(store: LocalStorage) -> None:
    other = video_key(ORG, new_id())
    store.put_bytes(other, b"keep")
    with pytest.raises(UploadTooLarge):
        store.put_stream(video_key(ORG, VID), chunks(2, 10), max_bytes=5)
    assert [p for p in files_under(store.root) if p.is_file()] == [store.local_path(other)]


def test_open_and_local_file_of_a_missing_key(store: LocalStorage) -> None:
    with pytest.raises(FileNotFoundError):
        store.open("a/missing")
    with pytest.raises(FileNotFoundError), store.local_file("a/missing"):
        pass
    assert not store.exists("a/missing")


def test_delete_and_delete_prefix(store: LocalStorage) -> None:
    vkey = video_key(ORG, VID)
    store.put_bytes(vkey, b"v")
    for name in ("displacement.csv", "tracks_px.csv"):
        store.put_bytes(job_key(ORG, JOB, name), b"j")
    other_job = new_id()
    store.put_bytes(job_key(ORG, other_job, "displacement.csv"), b"k")

    assert store.delete_prefix(job_prefix(ORG, JOB)) == 2
    assert not store.exists(job_key(ORG, JOB, "displacement.csv"))
    assert store.exists(job_key(ORG, other_job, "displacement.csv"))
    assert store.delete_prefix(job_prefix(ORG, JOB)) == 0

    assert store.delete(vkey) is True
    assert store.delete(vkey) is False
    assert not (store.root / "orgs" / ORG / "videos").exists()  # emptied directories are pruned
    assert store.delete_prefix(f"orgs/{ORG}/") == 1
    assert files_under(store.root) == []
    assert store.root.is_dir()  # the root itself stays
    with pytest.raises(InvalidKey):
        store.delete_prefix("../")


def test_async_stream(store: LocalStorage) -> None:
    async def body() -> AsyncIterator[bytes]:
        for c in chunks(5, 300_000):
            yield c

    data = b"".join(chunks(5, 300_000))
    size, digest = asyncio.run(store.put_stream_async(video_key(ORG, VID), body()))
    assert (size, digest) == (len(data), hashlib.sha256(data).hexdigest())
    assert store.local_path(video_key(ORG, VID)).read_bytes() == data


def test_async_oversized_and_failed_leave_nothing(store: LocalStorage) -> None:
    async def body(fail: bool) -> AsyncIterator[bytes]:
        for c in chunks(8, 400_000):
            yield c
        if fail:
            raise ConnectionResetError

    with pytest.raises(UploadTooLarge):
        asyncio.run(store.put_stream_async(video_key(ORG, VID), body(False), max_bytes=2_000_000))
    assert files_under(store.root) == []
    with pytest.raises(ConnectionResetError):
        asyncio.run(store.put_stream_async(video_key(ORG, VID), body(True)))
    assert files_under(store.root) == []


def _peak_traced(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_memory_stays_flat(store: LocalStorage) -> None:
    n = 128  # 128 MiB streamed, in 1 MiB chunks
    peak = _peak_traced(lambda: store.put_stream(video_key(ORG, VID), chunks(n)))
    assert store.local_path(video_key(ORG, VID)).stat().st_size == n * MiB
    assert peak < 4 * MiB, f"peak {peak / MiB:.1f} MiB while streaming {n} MiB"


def test_memory_stays_flat_async(store: LocalStorage) -> None:
    n = 128

    async def body() -> AsyncIterator[bytes]:
        for c in chunks(n * 16, 64 * 1024):  # request bodies come in small chunks
            yield c

    peak = _peak_traced(lambda: asyncio.run(store.put_stream_async(video_key(ORG, VID), body())))
    assert store.local_path(video_key(ORG, VID)).stat().st_size == n * MiB
    assert peak < 8 * MiB, f"peak {peak / MiB:.1f} MiB while streaming {n} MiB"
