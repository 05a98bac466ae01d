"""Native datasets on S3, read one unit at a time: never copied whole.

Every reader reads a local folder tree (h5py, OpenCV and numpy need real files). For an
`s3://bucket/prefix` root the ingest lists the objects once (key, size, ETag: no content), groups
them into units — a recording's folder (`unit_depth` path components below the root, 1 for
HOT3D's, HO-Cap's and HoloAssist's sequence folders) or, for sources with one file pair per
recording (EgoDex's `<task>/<n>.hdf5` + `.mp4`), a file stem — and streams one unit at a time into
a scratch folder, together with the root-level files every unit may need (annotation tables,
calibration), which are fetched once. The reader then discovers and reads the scratch tree as it
would a local root; the unit's files are deleted before the next unit is fetched, so disk use is
one unit plus the shared files. Errors and rows name the object's s3:// URL, not the scratch path.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import pyarrow.fs as pafs

from openego_assets.errors import ReaderError
from openego_assets.storage import S3Location, parse_s3_uri, s3_filesystem

CHUNK = 8 << 20  # bytes per streamed read
STEM_SUFFIXES = (".hdf5", ".mp4")


@dataclass(frozen=True)
class RemoteFile:
    rel: str  # path below the root, '/'-separated
    size: int
    mtime_ns: int


@dataclass(frozen=True)
class RemoteLayout:
    """How a source's root splits into units: `unit_depth` path components (or "stem": one file
    pair per recording), and top-level folders every unit needs (`shared`, fetched once)."""

    unit_depth: int | str = 1
    shared: tuple[str, ...] = ()


def unit_of(rel: str, unit_depth: int | str, shared: tuple[str, ...] = ()) -> str | None:
    """The unit a file belongs to, or None for a shared file (top-level file or shared folder)."""
    parts = PurePosixPath(rel).parts
    if parts[0] in shared:
        return None
    if unit_depth == "stem":  # a recording is a file pair; everything else (annotations) is shared
        return str(PurePosixPath(rel).with_suffix("")) if rel.endswith(STEM_SUFFIXES) else None
    depth = int(unit_depth)
    return None if len(parts) <= depth else "/".join(parts[:depth])


class RemoteRoot:
    """An s3:// root: its listing, its units, and a context that stages one unit locally."""

    def __init__(
        self, uri: str, scratch: Path, layout: RemoteLayout | None = None, fs: pafs.FileSystem | None = None
    ):
        self.location: S3Location = parse_s3_uri(uri)
        self.uri = self.location.uri
        self.scratch = Path(scratch)
        self.layout = layout or RemoteLayout()
        self.fs = fs or s3_filesystem()
        self._files: list[RemoteFile] | None = None

    def files(self) -> list[RemoteFile]:
        if self._files is None:
            base = self.location.key("")
            try:
                infos = self.fs.get_file_info(pafs.FileSelector(base, recursive=True, allow_not_found=False))
            except (OSError, FileNotFoundError) as e:
                raise ReaderError(self.uri, f"cannot list the S3 root ({e})") from e
            self._files = sorted(
                (
                    RemoteFile(i.path[len(base) :].lstrip("/"), int(i.size or 0), int(i.mtime_ns or 0))
                    for i in infos
                    if i.type == pafs.FileType.File
                ),
                key=lambda f: f.rel,
            )
        return self._files

    def shared(self) -> list[RemoteFile]:
        return [f for f in self.files() if unit_of(f.rel, self.layout.unit_depth, self.layout.shared) is None]

    def units(self) -> dict[str, list[RemoteFile]]:
        out: dict[str, list[RemoteFile]] = {}
        for f in self.files():
            u = unit_of(f.rel, self.layout.unit_depth, self.layout.shared)
            if u is not None:
                out.setdefault(u, []).append(f)
        return out

    def url(self, rel: str) -> str:
        return self.location.url(rel)

    def to_url(self, local: str | Path) -> str:
        """The s3:// URL of a staged file or folder (anything else is returned as it is)."""
        try:
            rel = Path(local).resolve().relative_to(self.scratch.resolve())
        except ValueError:
            return str(local)
        return self.url(rel.as_posix()) if str(rel) != "." else self.uri

    def _fetch(self, f: RemoteFile) -> None:
        dest = self.scratch / f.rel
        if dest.exists() and dest.stat().st_size == f.size:
            return
        dest.parent.mkdir(parents=True, exist_ok=True)
        part = dest.with_name(dest.name + ".part")
        try:
            with self.fs.open_input_stream(self.location.key(f.rel)) as src, part.open("wb") as out:
                while chunk := src.read(CHUNK):
                    out.write(chunk)
        except OSError as e:
            part.unlink(missing_ok=True)
            raise ReaderError(self.url(f.rel), f"cannot read the object ({e})") from e
        part.replace(dest)

    @contextmanager
    def staged(self, unit: str) -> Iterator[Path]:
        """The scratch root holding the shared files and this unit's files, removed on exit."""
        self.scratch.mkdir(parents=True, exist_ok=True)
        for f in self.shared():
            self._fetch(f)
        files = self.units()[unit]
        try:
            for f in files:
                self._fetch(f)
            yield self.scratch
        finally:
            for f in files:
                (self.scratch / f.rel).unlink(missing_ok=True)
            top = self.scratch / PurePosixPath(unit).parts[0]
            if top.is_dir() and not any(p.is_file() for p in top.rglob("*")):
                shutil.rmtree(top, ignore_errors=True)
