"""`openego serve` and `openego keys ...` (the query API's commands)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from orchestration.settings import Settings

DataDir = Annotated[
    Path | None,
    typer.Option(
        "--data-dir", help="the platform's data directory [default: $OPENEGO_DATA_DIR or data/demo]"
    ),
]


def _data_dir(data_dir: Path | None) -> Path:
    return Settings.load(data_dir=data_dir).data_dir


def serve(
    data_dir: DataDir = None,
    host: Annotated[
        str | None, typer.Option(help="address to listen on [default: $OPENEGO_API_HOST or 127.0.0.1]")
    ] = None,
    port: Annotated[int | None, typer.Option(help="TCP port [default: $OPENEGO_API_PORT or 8000]")] = None,
    workers: Annotated[
        int | None,
        typer.Option(
            help="server processes sharing the socket and the index [default: $OPENEGO_API_WORKERS or 1]"
        ),
    ] = None,
) -> None:
    """Serve the query API (builds the serving index first if the warehouse changed)."""
    from api.workers import serve as serve_api

    serve_api(Settings.load(data_dir=data_dir).api_settings(host=host, port=port, workers=workers))


keys_app = typer.Typer(help="API keys: create, list, revoke", no_args_is_help=True)


@keys_app.command("create")
def keys_create(
    name: Annotated[str, typer.Option(help="who the key is for")],
    grant: Annotated[str, typer.Option(help="sources whose licenses the holder accepted: SRC[,SRC...]")],
    commercial: Annotated[bool, typer.Option(help="refuse sources that forbid commercial use")] = False,
    data_dir: DataDir = None,
) -> None:
    """Create a key; prints it alone on the last line (it is stored only as a hash)."""
    from api.gating import license_facts
    from api.keys import KeyStore, KeyStoreError

    data_dir = _data_dir(data_dir)
    licenses = {str(lic.source): lic for lic in license_facts(data_dir)}  # the warehouse's; no index build
    try:
        key, info = KeyStore.for_data_dir(data_dir).create(
            name, grant.split(","), licenses, commercial=commercial
        )
    except KeyStoreError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2) from None
    for g in info.grants:
        typer.echo(f"granted {g.source}: accepted {g.license_id} at {g.accepted_at}")
    typer.echo(f"key id {info.key_id} ({'commercial' if info.commercial else 'non-commercial'} use)")
    typer.echo(key)


@keys_app.command("list")
def keys_list(data_dir: DataDir = None) -> None:
    """Keys with their grants (never the keys themselves)."""
    from api.keys import KeyStore

    for k in KeyStore.for_data_dir(_data_dir(data_dir)).list():
        state = f"revoked {k.revoked_at}" if k.revoked else "active"
        grants = ",".join(f"{g.source}({g.license_id})" for g in k.grants) or "-"
        typer.echo(f"{k.key_id}\t{k.name}\t{state}\tcommercial={k.commercial}\t{grants}")


@keys_app.command("revoke")
def keys_revoke(
    key_id: Annotated[str, typer.Argument(help="id from `keys list`")], data_dir: DataDir = None
) -> None:
    """Revoke a key: it stops authenticating at once."""
    from api.keys import KeyStore, KeyStoreError

    try:
        k = KeyStore.for_data_dir(_data_dir(data_dir)).revoke(key_id)
    except KeyStoreError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"revoked {k.key_id} ({k.name}) at {k.revoked_at}")


def register(app: typer.Typer) -> None:
    """Add the API's commands to the main CLI."""
    app.command("serve")(serve)
    app.add_typer(keys_app, name="keys")
