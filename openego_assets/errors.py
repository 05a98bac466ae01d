"""Errors that name the file and the problem."""

from __future__ import annotations

from pathlib import Path


class ReaderError(Exception):
    """A recording could not be read: which file, and what is wrong with it."""

    def __init__(self, file: str | Path, reason: str, recording_id: str | None = None):
        self.file = str(file)
        self.reason = reason
        self.recording_id = recording_id
        super().__init__(f"{self.file}: {reason}")
