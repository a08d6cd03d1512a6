"""Fixtures of the grasp-database tests: a fresh, empty database per test."""

from __future__ import annotations

import pytest

from gad_support import new_url


@pytest.fixture(params=["sqlite", "postgresql"])
def url(request, tmp_path) -> str:
    """Once on SQLite, once on the session's real PostgreSQL server."""
    return new_url(request.param, tmp_path)


@pytest.fixture
def pg_url(tmp_path) -> str:
    return new_url("postgresql", tmp_path)
