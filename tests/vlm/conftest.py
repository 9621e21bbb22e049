"""Fixtures for the VLM tests: real loopback HTTP servers around WSGI apps."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest

from services.heuristic_vlm.service import HttpServer


@pytest.fixture
def http_server() -> Iterator[Callable[[Any], HttpServer]]:
    """Start real loopback HTTP servers around WSGI apps; all closed at teardown."""
    servers: list[HttpServer] = []

    def start(app: Any) -> HttpServer:
        s = HttpServer(app, "127.0.0.1", 0)
        servers.append(s)
        return s

    yield start
    for s in servers:
        s.close()
