"""The one small interface every source adapter implements."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol, runtime_checkable

from openego_assets.recording import RecordingData
from schemas.sources import recording_id


@dataclass(frozen=True)
class RecordingRef:
    """A recording found on disk, before it is read."""

    source: str
    native_id: str
    path: Path  # the recording's main file or folder (what a quarantine row names)
    files: dict[str, Path] = field(default_factory=dict, compare=False, hash=False)

    @property
    def recording_id(self) -> str:
        return recording_id(self.source, self.native_id)


@runtime_checkable
class SourceReader(Protocol):
    """Finds recordings under a root and reads each into canonical camera-frame form.

    `read` raises `openego_assets.errors.ReaderError` (file + reason) for bad input; the
    ingest quarantines that recording and goes on with the rest.
    """

    name: ClassVar[str]

    def discover(self, root: Path) -> Iterator[RecordingRef]: ...

    def read(self, ref: RecordingRef) -> RecordingData: ...


class ReaderOptions(dict[str, Any]):
    """Reader settings (e.g. a confidence threshold); a plain dict with a typed name."""
