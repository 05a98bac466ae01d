"""Where the warehouse's Parquet lives: a local folder (the default) or an S3 prefix.

A data dir is bound to one warehouse location by `<data-dir>/warehouse.json` ({"uri": ...});
without it the warehouse is `<data-dir>/warehouse`. Binding is explicit and checked, never
silent: `bind_warehouse` refuses to re-point a data dir that already has one. Only the Parquet
goes to S3; the DuckDB catalog, the API's serving copies and the models stay in the data dir.

Credentials and the endpoint come from the standard AWS environment (AWS_ACCESS_KEY_ID,
AWS_SECRET_ACCESS_KEY, AWS_SESSION_TOKEN, AWS_REGION / AWS_DEFAULT_REGION, AWS_ENDPOINT_URL_S3 /
AWS_ENDPOINT_URL), as boto3, s3fs and the AWS CLI read them; nothing secret is written anywhere.

Object stores have no rename, so a remote publish never moves files: it uploads the shard's new
files under names no reader knows yet, then replaces ONE manifest object per (source, shard)
listing every table's files (a single PUT is atomic on S3), and only then deletes files that
neither the new nor the previous manifest names (a reader holding the previous catalog keeps
working until the publish after next).
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlparse

import duckdb
import duckdb_extension_httpfs
import pyarrow.fs as pafs

from openego_assets.atomic import atomic_path

POINTER_FILE = "warehouse.json"
MANIFESTS = "_manifests"  # <root>/_manifests/source=<id>/shard=<k>.json on a remote warehouse

HTTPFS_EXTENSION = (
    Path(duckdb_extension_httpfs.__file__).resolve().parent
    / "extensions"
    / "v1.5.5"
    / "httpfs.duckdb_extension"
)


class StorageError(RuntimeError):
    """A warehouse location that cannot be used (bad URI, re-pointed data dir, no credentials)."""


@dataclass(frozen=True)
class S3Location:
    bucket: str
    prefix: str  # no leading or trailing slash; may be ""

    @property
    def uri(self) -> str:
        return f"s3://{self.bucket}/{self.prefix}".rstrip("/")

    def key(self, rel: str) -> str:
        """The object key (bucket-relative path, as pyarrow's S3FileSystem names it) of `rel`."""
        rel = rel.strip("/")
        return "/".join(p for p in (self.bucket, self.prefix, rel) if p)

    def url(self, rel: str) -> str:
        return "s3://" + self.key(rel)


def parse_s3_uri(uri: str) -> S3Location:
    parsed = urlparse(uri)
    if parsed.scheme != "s3" or not parsed.netloc:
        raise StorageError(f"{uri!r} is not an s3://bucket/prefix URI")
    if parsed.query or parsed.fragment:
        raise StorageError(f"{uri!r}: an S3 URI takes no query or fragment")
    return S3Location(parsed.netloc, parsed.path.strip("/"))


def is_remote(uri: str | Path) -> bool:
    return isinstance(uri, str) and uri.startswith("s3://")


def pointer_path(data_dir: str | Path) -> Path:
    return Path(data_dir) / POINTER_FILE


def warehouse_location(data_dir: str | Path) -> S3Location | None:
    """The data dir's remote warehouse, or None when the warehouse is the local `warehouse/`."""
    path = pointer_path(data_dir)
    if not path.exists():
        return None
    try:
        uri = json.loads(path.read_text())["uri"]
    except (ValueError, KeyError, TypeError) as e:
        raise StorageError(f'{path}: not a warehouse pointer ({{"uri": "s3://..."}}): {e}') from e
    return parse_s3_uri(uri)


def bind_warehouse(data_dir: str | Path, uri: str | None) -> S3Location | None:
    """Bind the data dir to `uri` (an s3:// URI, or None/'' for the local folder), or check it is.

    A data dir's warehouse never changes silently: binding one that is bound elsewhere, or that
    already holds a local warehouse, is an error naming both."""
    current = warehouse_location(data_dir)
    wanted = parse_s3_uri(uri) if uri else None
    if current == wanted:
        return current
    if current is not None:
        raise StorageError(
            f"{pointer_path(data_dir)} binds this data dir to {current.uri}, not {uri or 'the local warehouse'}; "
            "use another data dir (or remove the pointer and its catalog if you mean to move it)"
        )
    local = Path(data_dir) / "warehouse"
    if wanted is not None and any(local.glob("*/source=*")):
        raise StorageError(f"{local} already holds a local warehouse; bind {uri} to a new data dir")
    if wanted is not None:
        Path(data_dir).mkdir(parents=True, exist_ok=True)
        with atomic_path(pointer_path(data_dir)) as tmp:
            tmp.write_text(json.dumps({"uri": wanted.uri}) + "\n")
    return wanted


def _env(*names: str) -> str | None:
    """The first set of the AWS SDK's own variables (not platform settings: boto3, s3fs and the
    AWS CLI read the same ones)."""
    for n in names:
        if not n.startswith("AWS_"):
            raise ValueError(f"{n} is not an AWS_* variable")
        if value := os.environ.get(n):  # AWS_* only
            return value
    return None


def endpoint_url() -> str | None:
    return _env("AWS_ENDPOINT_URL_S3", "AWS_ENDPOINT_URL")


def region() -> str:
    return _env("AWS_REGION", "AWS_DEFAULT_REGION") or "us-east-1"


def s3_filesystem() -> pafs.S3FileSystem:
    """pyarrow's S3 filesystem from the standard AWS environment (endpoint included)."""
    endpoint = endpoint_url()
    kwargs: dict = {"region": region()}
    if endpoint:
        parsed = urlparse(endpoint)
        kwargs["endpoint_override"] = parsed.netloc or parsed.path
        kwargs["scheme"] = parsed.scheme or "https"
    key, secret = _env("AWS_ACCESS_KEY_ID"), _env("AWS_SECRET_ACCESS_KEY")
    if key and secret:
        kwargs.update(access_key=key, secret_key=secret, session_token=_env("AWS_SESSION_TOKEN"))
    return pafs.S3FileSystem(**kwargs)


def fsspec_s3():
    """An s3fs filesystem from the same environment (for streaming native files)."""
    import s3fs

    endpoint = endpoint_url()
    return s3fs.S3FileSystem(
        key=_env("AWS_ACCESS_KEY_ID"),
        secret=_env("AWS_SECRET_ACCESS_KEY"),
        token=_env("AWS_SESSION_TOKEN"),
        client_kwargs={"endpoint_url": endpoint, "region_name": region()}
        if endpoint
        else {"region_name": region()},
    )


def _sql_str(s: str) -> str:
    return "'" + s.replace("'", "''") + "'"


def duckdb_s3_setup(con: duckdb.DuckDBPyConnection) -> None:
    """Load httpfs (by file path: DuckDB cannot INSTALL offline) and an S3 secret from the AWS env.

    The secret is TEMPORARY (this connection only), so no credential is ever stored in a catalog."""
    con.execute(f"LOAD {_sql_str(str(HTTPFS_EXTENSION))}")
    opts = {"REGION": region()}
    key, secret, token = _env("AWS_ACCESS_KEY_ID"), _env("AWS_SECRET_ACCESS_KEY"), _env("AWS_SESSION_TOKEN")
    if key and secret:
        opts.update(KEY_ID=key, SECRET=secret)
    if token:
        opts["SESSION_TOKEN"] = token
    endpoint = endpoint_url()
    sql_opts = ", ".join(f"{k} {_sql_str(v)}" for k, v in opts.items())
    if endpoint:
        parsed = urlparse(endpoint)
        sql_opts += f", ENDPOINT {_sql_str(parsed.netloc or parsed.path)}, URL_STYLE 'path'"
        sql_opts += f", USE_SSL {'true' if parsed.scheme == 'https' else 'false'}"
    con.execute(f"CREATE OR REPLACE TEMPORARY SECRET openego_s3 (TYPE s3, {sql_opts})")


def local_copy(uri: str, cache_dir: str | Path) -> Path:
    """A local file for an s3:// object (a recording's video, for decoders that need a path),
    downloaded once into `cache_dir` and reused while the object's size and mtime are unchanged."""
    import hashlib

    fs = s3_filesystem()
    key = uri[len("s3://") :]
    info = fs.get_file_info(key)
    if info.type != pafs.FileType.File:
        raise FileNotFoundError(f"{uri}: no such object")
    tag = hashlib.blake2b(f"{uri}|{info.size}|{info.mtime_ns}".encode(), digest_size=10).hexdigest()
    dest = Path(cache_dir) / f"{tag}{Path(key).suffix}"
    if not dest.exists():
        dest.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(dest) as tmp, fs.open_input_stream(key) as src, open(tmp, "wb") as out:
            shutil.copyfileobj(src, out, 8 << 20)
    return dest
