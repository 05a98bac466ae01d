"""The warehouse on an S3 prefix: the same tables and layout as the local one, published without
renames (object stores have none).

Layout under the prefix: `<table>/source=<id>[/shard=<kkk>]/part-<publish>-<n>.parquet` exactly as
locally, plus `_current/<name>.json`: one pointer per publish name (`<source>-<kkk>` for a shard,
`<source>` for a whole source, `_unpartitioned-<table>`) listing, for every folder that publish
replaced, its files with their sizes. A publish uploads its files under a fresh publish id (no
reader knows those names yet), then PUTs its pointer — a single PUT is atomic on S3, so readers
see the shard's tables wholly old or wholly new — then deletes the objects of those folders that
neither the new nor the previous pointer names (a process holding the previous catalog keeps
reading until the publish after next; when a per-shard publish supersedes a whole-source one,
the whole-source files of that shard go at once). A folder's files are those of the newest pointer
naming it, so a whole-source publish and later per-shard publishes compose. An upload that a crash
left behind is named by no pointer: it is never read, and the next publish of its folder deletes it.

Concurrency: two machines publishing the same shard at once are not excluded here (S3 has no
locks); Dagster runs one step per partition, which is what keeps them apart.
"""

from __future__ import annotations

import json
import shutil
import time
import uuid
from collections.abc import Iterable
from pathlib import Path

import pyarrow.fs as pafs

from openego_assets.storage import S3Location, s3_filesystem

CURRENT = "_current"


def _fs() -> pafs.FileSystem:
    return s3_filesystem()


def get_json(loc: S3Location, rel: str, fs: pafs.FileSystem | None = None) -> dict | None:
    fs = fs or _fs()
    try:
        with fs.open_input_stream(loc.key(rel)) as f:
            return json.loads(f.read())
    except FileNotFoundError:
        return None


def put_json(loc: S3Location, rel: str, obj: dict, fs: pafs.FileSystem | None = None) -> None:
    fs = fs or _fs()
    with fs.open_output_stream(loc.key(rel)) as f:
        f.write((json.dumps(obj, sort_keys=True, indent=1) + "\n").encode())


def upload(loc: S3Location, local: Path, rel: str, fs: pafs.FileSystem) -> None:
    with local.open("rb") as src, fs.open_output_stream(loc.key(rel)) as out:
        shutil.copyfileobj(src, out, 8 << 20)


# Pointer bodies by (object path, size, mtime): a listing is one LIST request, and only pointers
# that changed since the last one are fetched again.
_POINTER_CACHE: dict[tuple[str, int, int], dict] = {}


def pointers(loc: S3Location, fs: pafs.FileSystem | None = None) -> list[dict]:
    """Every publish pointer, oldest first."""
    fs = fs or _fs()
    infos = fs.get_file_info(pafs.FileSelector(loc.key(CURRENT), recursive=False, allow_not_found=True))
    out = []
    for i in infos:
        if i.type == pafs.FileType.File and i.path.endswith(".json"):
            key = (i.path, int(i.size or 0), int(i.mtime_ns or 0))
            # S3's LastModified has 1 s resolution: a pointer replaced within the same second by
            # one of the same size would look unchanged, so recent pointers are always fetched.
            recent = time.time_ns() - key[2] < 3_000_000_000
            if recent or key not in _POINTER_CACHE:
                with fs.open_input_stream(i.path) as f:
                    _POINTER_CACHE[key] = json.loads(f.read())
            out.append(_POINTER_CACHE[key])
    return sorted(out, key=lambda p: (p["published_at"], p["publish_id"]))


def current_folders(loc: S3Location, fs: pafs.FileSystem | None = None) -> dict[str, list[dict]]:
    """folder (e.g. 'hand_frames/source=egodex/shard=017') -> its files [{rel, size}], newest wins."""
    folders: dict[str, list[dict]] = {}
    for p in pointers(loc, fs):
        folders.update(p["folders"])
    return folders


def _selected(folder: str, table: str, source: str | None, shard_folder: str | None) -> bool:
    parts = folder.split("/")
    if parts[0] != table:
        return False
    if source is not None and (len(parts) < 2 or parts[1] != f"source={source}"):
        return False
    return shard_folder is None or (len(parts) >= 3 and parts[2] == shard_folder)


def table_files(
    loc: S3Location, table: str, source: str | None = None, shard_folder: str | None = None
) -> list[str]:
    """s3:// URLs of a table's current part files (of one source, of one shard folder), sorted."""
    return sorted(
        loc.url(f["rel"])
        for folder, files in current_folders(loc).items()
        if _selected(folder, table, source, shard_folder)
        for f in files
    )


def publish(
    loc: S3Location, name: str, folders: dict[str, list[Path]], extra: Iterable[tuple[Path, str]] = ()
) -> None:
    """Upload `folders` ({folder rel: local part files}) as one publish named `name`, then the
    `extra` (local file, rel) objects (the shard's native-file manifest), then clean up."""
    fs = _fs()
    publish_id = uuid.uuid4().hex[:12]
    entry: dict[str, list[dict]] = {}
    for folder, files in sorted(folders.items()):
        entry[folder] = []
        for n, f in enumerate(sorted(files)):
            rel = f"{folder}/part-{publish_id}-{n:05d}.parquet"
            upload(loc, f, rel, fs)
            entry[folder].append({"rel": rel, "size": f.stat().st_size})
    previous = get_json(loc, f"{CURRENT}/{name}.json", fs)
    empty = not any(entry.values())
    if not (empty and previous is None):  # a shard that never had rows needs no pointer
        put_json(
            loc,
            f"{CURRENT}/{name}.json",
            {"name": name, "publish_id": publish_id, "published_at": time.time_ns(), "folders": entry},
            fs,
        )
    for local, rel in extra:
        upload(loc, local, rel, fs)
    if previous is None:
        return
    # Keep what the new pointer and the one before it name; everything else in those folders goes
    # (uploads a crash left behind, and files of publishes before the previous one).
    keep = {f["rel"] for files in entry.values() for f in files}
    keep |= {f["rel"] for files in previous["folders"].values() for f in files}
    for folder in entry:
        for info in fs.get_file_info(
            pafs.FileSelector(loc.key(folder), recursive=True, allow_not_found=True)
        ):
            rel = info.path[len(loc.key("")) :].lstrip("/")
            if info.type == pafs.FileType.File and rel not in keep:
                fs.delete_file(info.path)
