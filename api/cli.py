"""`openego serve` and `openego keys ...` (the query API's commands)."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add the API's commands to the main CLI."""
