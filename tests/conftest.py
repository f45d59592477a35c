"""Shared fixtures.  Real recorded data lives in ../shared/data beside the checkout and is
never copied into the repository: tests that need it skip with a visible reason."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

SHARED_DATA = Path(
    os.environ.get("GYROD_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder of real recordings; skips the test when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real recordings not found at {SHARED_DATA} (set GYROD_SHARED_DATA)")
    return SHARED_DATA


def shared_file(rel: str) -> Path:
    """A file under the shared data folder, skipping the test if it is absent."""
    p = SHARED_DATA / rel
    if not p.is_file():
        pytest.skip(f"recorded data file {p} is absent")
    return p
