"""Shared fixtures: a real Zenoh router on a free loopback port, a unique key prefix per test."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.support import Router, start_router, unique_prefix


@pytest.fixture(scope="session")
def router() -> Iterator[Router]:
    r = start_router()
    yield r
    r.stop()


@pytest.fixture
def prefix() -> str:
    return unique_prefix()
