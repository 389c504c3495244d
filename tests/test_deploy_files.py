"""The Dockerfile and docker-compose.yml, checked with what runs here (no Docker engine on this
machine): structure, persistence settings, and that every command they run is a valid ``vbi`` command."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import yaml

from app.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def _vbi_args(command: list[str]) -> list[str] | None:
    return command[1:] if command and command[0] == "vbi" else None


def test_compose_services_and_persistence(compose):
    services = compose["services"]
    assert {"api", "worker", "valkey", "postgres", "migrate", "sweeper"} <= set(services)
    valkey = " ".join(services["valkey"]["command"])
    assert "--appendonly yes" in valkey and "--maxmemory-policy noeviction" in valkey
    assert "ports" not in services["worker"], "workers must scale (--scale worker=N): no fixed ports"
    for name in ("api", "worker", "sweeper", "migrate"):
        env = services[name]["environment"]
        assert env["VBI_DATABASE_URL"].startswith("postgresql+psycopg://")
        assert env["VBI_BROKER_URL"].startswith("redis://valkey:")
        assert "vbi-data:/data" in services[name]["volumes"]
    assert set(compose["volumes"]) >= {"vbi-data", "valkey-data", "pg-data"}


def test_every_vbi_command_parses(compose):
    parser = build_parser()
    commands = [s["command"] for s in compose["services"].values() if "command" in s]
    dockerfile = (ROOT / "Dockerfile").read_text()
    cmd = re.search(r"^CMD (\[.*\])$", dockerfile, re.M)
    assert cmd is not None
    commands.append(json.loads(cmd.group(1)))
    vbi = [args for c in commands if (args := _vbi_args(c)) is not None]
    assert len(vbi) >= 4
    for args in vbi:
        parser.parse_args(args)  # SystemExit on a command the CLI does not know


def test_dockerfile_is_slim_and_non_root():
    text = (ROOT / "Dockerfile").read_text()
    assert re.findall(r"^FROM python:3\.11-slim", text, re.M)
    users = re.findall(r"^USER (\S+)", text, re.M)
    assert users and users[-1] not in ("root", "0")
    for path in ("pipeline", "app", "workers", "migrations"):
        assert f"COPY {path} " in text
