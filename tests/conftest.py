"""Shared test fixtures. Real data lives beside the checkout in ../shared/data (never copied)."""

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip("shared data folder is not beside the checkout")
    return SHARED_DATA
