"""Fixtures of the telemetry tests (the helpers live in telemetry_helpers.py)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from telemetry_helpers import Procs, free_port


@pytest.fixture
def procs() -> Iterator[Procs]:
    ps = Procs()
    try:
        yield ps
    finally:
        ps.end_all()


@pytest.fixture
def port() -> int:
    return free_port()
