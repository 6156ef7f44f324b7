"""Fixtures: the ``paprl`` binary (the tests skip without one, or fail when
``PAPRL_REQUIRE_PYTHON_SDK=1``), and real servers started on loopback port 0."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from paprl import local
from paprl.errors import BinaryNotFound

REQUIRED = os.environ.get("PAPRL_REQUIRE_PYTHON_SDK") == "1"


def need(reason: str) -> None:
    """Skips (or, where the suite is required, fails) for a missing prerequisite."""
    if REQUIRED:
        pytest.fail(f"required but missing: {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def paprl_bin() -> Path:
    try:
        return local.find_binary()
    except BinaryNotFound as e:
        need(str(e))
        raise


@pytest.fixture
def env_server(paprl_bin: Path) -> Iterator[local.Child]:
    """A plain environment (single-rotating, seed 0, generous deadlines), stopped after the test."""
    child = local.start_env("single-rotating", 0, driven=True, binary=paprl_bin)
    yield child
    child.close()
