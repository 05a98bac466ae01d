"""`openego train` and `openego evaluate`."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add the training commands to the main CLI."""
