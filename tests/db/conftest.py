"""Fixtures of the grasp-database tests: a fresh, empty database per test."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from gad_support import drop_url, new_url


@pytest.fixture(params=["sqlite", "postgresql"])
def url(request, tmp_path) -> Iterator[str]:
    """Once on SQLite, once on the session's real PostgreSQL server."""
    u = new_url(request.param, tmp_path)
    yield u
    drop_url(u)


@pytest.fixture
def pg_url(tmp_path) -> Iterator[str]:
    u = new_url("postgresql", tmp_path)
    yield u
    drop_url(u)
