"""Native datasets on S3, streamed one recording at a time: never copied whole.

Every reader reads a local folder tree (h5py, OpenCV and numpy need real files). For an
`s3://bucket/prefix` root the ingest keeps a *skeleton* of it in a cache folder: one LIST of the
prefix (key, size, modification time), the small files (annotation JSON, calibration, metadata,
at most `SMALL_FILE_BYTES`) downloaded, every large file a sparse placeholder of its real size and
modification time (no disk used). Discovery, shard assignment and the shard manifests (path,
size, mtime, hash of small files) therefore run on the skeleton exactly as on a local root, and an
unchanged remote shard is skipped without downloading anything. Just before a recording is read,
the large files it names (`RecordingRef.path`, a file or a folder, and `RecordingRef.files`) are
streamed in; after the read they become placeholders again, so disk use is one recording plus the
small files. A placeholder is zeros: a reader that read a large file its ref does not name would
fail on the file's magic number (HDF5, MP4, NPY, VRS all have one), never read made-up values.
Rows and errors name the object's s3:// URL (`to_url`), not the cache path.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pyarrow.fs as pafs

from openego_assets.errors import ReaderError
from openego_assets.storage import S3Location, is_remote, parse_s3_uri, s3_filesystem

CHUNK = 8 << 20  # bytes per streamed read
SMALL_FILE_BYTES = 1 << 20  # downloaded into the skeleton (listing-time reads need them)
_ACTIVE: dict[Path, RemoteRoot] = {}  # skeleton folder -> its root, for to_url / fetched


@dataclass(frozen=True)
class RemoteFile:
    rel: str  # path below the root, '/'-separated
    size: int
    mtime_ns: int


def skeleton_dir(cache_dir: str | Path, uri: str) -> Path:
    return Path(cache_dir) / hashlib.blake2b(uri.rstrip("/").encode(), digest_size=8).hexdigest()


class RemoteRoot:
    """An s3:// root: its listing and its local skeleton (see the module's docstring)."""

    def __init__(self, uri: str, cache_dir: str | Path, fs: pafs.FileSystem | None = None):
        self.location: S3Location = parse_s3_uri(uri)
        self.uri = self.location.uri
        self.local = skeleton_dir(cache_dir, self.uri)
        self.fs = fs or s3_filesystem()
        self._files: dict[str, RemoteFile] | None = None

    def files(self) -> dict[str, RemoteFile]:
        if self._files is None:
            base = self.location.key("")
            try:
                infos = self.fs.get_file_info(pafs.FileSelector(base, recursive=True, allow_not_found=False))
            except OSError as e:  # FileNotFoundError included: the prefix holds nothing
                raise ReaderError(self.uri, f"cannot list the S3 root ({e})") from e
            self._files = {
                f.rel: f
                for f in (
                    RemoteFile(i.path[len(base) :].lstrip("/"), int(i.size or 0), int(i.mtime_ns or 0))
                    for i in infos
                    if i.type == pafs.FileType.File
                )
            }
        return self._files

    def skeleton(self) -> Path:
        """Bring the skeleton up to date with the listing; returns its folder (a local root)."""
        files = self.files()
        self.local.mkdir(parents=True, exist_ok=True)
        for f in files.values():
            dest = self.local / f.rel
            st = dest.stat() if dest.exists() else None
            if st is not None and st.st_size == f.size and st.st_mtime_ns == f.mtime_ns:
                continue
            if f.size <= SMALL_FILE_BYTES:
                self._download(f, dest)
            else:
                self._placeholder(f, dest)
        for p in sorted(self.local.rglob("*"), reverse=True):  # gone from the bucket: gone here
            rel = p.relative_to(self.local).as_posix()
            if p.is_file() and rel not in files:
                p.unlink()
            elif p.is_dir() and not any(p.iterdir()):
                p.rmdir()
        _ACTIVE[self.local.resolve()] = self
        return self.local

    def _download(self, f: RemoteFile, dest: Path) -> None:
        dest.parent.mkdir(parents=True, exist_ok=True)
        part = dest.with_name(dest.name + ".part")
        try:
            with self.fs.open_input_stream(self.location.key(f.rel)) as src, part.open("wb") as out:
                shutil.copyfileobj(src, out, CHUNK)
        except OSError as e:
            part.unlink(missing_ok=True)
            raise ReaderError(self.url(f.rel), f"cannot read the object ({e})") from e
        os.utime(part, ns=(f.mtime_ns, f.mtime_ns))
        part.replace(dest)

    def _placeholder(self, f: RemoteFile, dest: Path) -> None:
        dest.parent.mkdir(parents=True, exist_ok=True)
        with dest.open("wb") as out:
            out.truncate(f.size)  # sparse: the size is right, no block is written
        os.utime(dest, ns=(f.mtime_ns, f.mtime_ns))

    def url(self, rel: str) -> str:
        return self.location.url(rel)

    def rel(self, local: str | Path) -> str | None:
        try:
            rel = Path(local).resolve().relative_to(self.local.resolve()).as_posix()
        except ValueError:
            return None
        return "" if rel == "." else rel

    def large_files_under(self, paths: Iterable[str | Path]) -> list[RemoteFile]:
        out: dict[str, RemoteFile] = {}
        for p in paths:
            rel = self.rel(p)
            if rel is None:
                continue
            for f in self.files().values():
                if f.size > SMALL_FILE_BYTES and (f.rel == rel or f.rel.startswith(rel + "/") or rel == ""):
                    out[f.rel] = f
        return [out[k] for k in sorted(out)]

    @contextmanager
    def fetched(self, paths: Iterable[str | Path]) -> Iterator[None]:
        """The large files under `paths` with their real content for the block, placeholders after."""
        big = self.large_files_under(paths)
        try:
            for f in big:
                self._download(f, self.local / f.rel)
            yield
        finally:
            for f in big:
                self._placeholder(f, self.local / f.rel)


def root_of(path: str | Path) -> RemoteRoot | None:
    """The remote root whose skeleton holds `path`, if any."""
    p = Path(path).resolve()
    for local, root in _ACTIVE.items():
        if p == local or local in p.parents:
            return root
    return None


def to_url(path: str | Path | None) -> str | None:
    """A skeleton path as its s3:// URL; anything else as it is."""
    if path is None or is_remote(str(path)):
        return None if path is None else str(path)
    root = root_of(path)
    if root is None:
        return str(path)
    rel = root.rel(path)
    return root.uri if not rel else root.url(rel)


@contextmanager
def fetched_for(paths: list[str | Path]) -> Iterator[None]:
    """Stream in the large files a recording's read needs when they sit in a remote skeleton."""
    root = next((r for p in paths if (r := root_of(p)) is not None), None)
    if root is None:
        yield
        return
    with root.fetched(paths):
        yield


def clear(cache_dir: str | Path) -> None:
    shutil.rmtree(cache_dir, ignore_errors=True)
