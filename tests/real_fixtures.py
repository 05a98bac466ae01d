"""Where the real public samples live (../shared/fixtures/real beside the checkout)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
REAL_FIXTURES = (REPO.parent / "shared" / "fixtures" / "real").resolve()


def real_fixture(*parts: str) -> Path:
    """Path of a real fixture; skips the test (saying why) when the shared folder is absent."""
    path = REAL_FIXTURES.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"real fixture {path} is not present beside this checkout")
    return path
