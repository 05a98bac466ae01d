"""`openego export rerun` and `openego export lerobot`: take clips elsewhere, under the license gates.

Selection goes through the API's own clip index and gating (api/client.OpenEgoClient, in process:
no server needed), so `--task/--actor/--text/--source` mean what they mean in GET /v1/clips and a
key sees exactly the sources it sees there. The grant is `--key` (an API key of this data dir),
or `--sources-allowed a,b` (sources whose licenses the caller accepts), or by default every source
the operator's platform config lists (every source in the warehouse when the data dir has no
config). Then openego_assets/export/gates.py refuses what may not be exported (docs/exports.md).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from orchestration.settings import Settings

if TYPE_CHECKING:
    from api.client import OpenEgoClient
    from api.index import ClipRow
    from openego_assets.export.gates import ExportGrant
    from schemas.records import LicenseInfo

export_app = typer.Typer(
    help="Export clips as a Rerun recording or a LeRobot v3 dataset (license-gated).", no_args_is_help=True
)

DataDir = Annotated[
    Path | None,
    typer.Option(
        "--data-dir", help="the platform's data directory [default: $OPENEGO_DATA_DIR or data/demo]"
    ),
]
Task = Annotated[str | None, typer.Option(help="clips of recordings whose task matches (as GET /v1/clips)")]
Actor = Annotated[str | None, typer.Option(help="left_hand, right_hand, both_hands or person")]
Text = Annotated[str | None, typer.Option(help="full-text search over primitive labels")]
SourceOpt = Annotated[str | None, typer.Option("--source", help="one source id")]
Key = Annotated[str | None, typer.Option("--key", help="an API key (oek_...): export what it may see")]
Allowed = Annotated[
    str | None,
    typer.Option(
        "--sources-allowed", help="comma-separated sources whose licenses you accept (instead of --key)"
    ),
]
LocalOnly = Annotated[
    bool,
    typer.Option(
        "--local-only",
        help="include sources whose license forbids redistributing derivatives: the export is for your "
        "own use only (written into its license files)",
    ),
]
Limit = Annotated[int | None, typer.Option(help="at most this many clips [default: all that match]")]
Episodes = Annotated[str, typer.Option("--episodes", help="one episode per 'clip' or per 'recording'")]


def _fail(message: str, code: int = 2) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def _operator_sources(data_dir: Path) -> list[str]:
    """The default grant: the sources the platform config lists, else every source in the warehouse."""
    from orchestration.resources import CONFIG_FILE, load_platform_config

    path = data_dir / CONFIG_FILE
    if path.exists():
        cfg = load_platform_config(Settings.load(data_dir=data_dir, config=path))
        if cfg.sources:
            return sorted(cfg.sources)
    from openego_assets import warehouse

    return sorted(set(warehouse.read_table(data_dir, "recordings").column("source").to_pylist()))


def _client(data_dir: Path, key: str | None, allowed: str | None) -> OpenEgoClient:
    from api.client import AccessDenied, OpenEgoClient

    if key is not None and allowed is not None:
        _fail("give --key or --sources-allowed, not both")
    try:
        if key is not None:
            return OpenEgoClient(data_dir, key=key)
        grants = [s.strip() for s in allowed.split(",") if s.strip()] if allowed is not None else None
        return OpenEgoClient(data_dir, grants=grants if grants is not None else _operator_sources(data_dir))
    except AccessDenied as e:
        _fail(str(e))
    except ValueError as e:  # an unknown source in --sources-allowed
        _fail(str(e))
    raise AssertionError("unreachable")


def _select(
    client: OpenEgoClient,
    clip_id: str | None,
    *,
    task: str | None,
    actor: str | None,
    text: str | None,
    source: str | None,
    limit: int | None,
) -> list[ClipRow]:
    from api.query import QueryError

    if clip_id is not None:
        if any(v is not None for v in (task, actor, text, source)):
            _fail("give a CLIP_ID or filters (--task/--actor/--text/--source), not both")
        clip = client.clip(clip_id)
        if clip is None:  # unknown, or of a source this grant may not see: the API's one answer
            _fail(f"unknown clip {clip_id!r} (or not visible to this grant)")
        assert clip is not None
        return [clip]
    if source is not None and source in client.access.refused:
        _fail(f"source {source} is not granted: {client.access.refused[source]}")
    clips: list[ClipRow] = []
    try:
        for c in client.iter_clips(task=task, actor=actor, text=text, source=source):
            clips.append(c)
            if limit is not None and len(clips) >= limit:
                break
    except QueryError as e:
        _fail(str(e))
    if not clips:
        _fail("no clip matches the selection among the sources this grant may see")
    return clips


def _gate(
    client: OpenEgoClient, data_dir: Path, clips: list[ClipRow], local_only: bool
) -> dict[str, LicenseInfo]:
    """License facts of the included sources, after the gates (refusal: exit 3, nothing written)."""
    from api.gating import license_facts
    from openego_assets.export.gates import ExportGrant, ExportRefused, check_export_sources

    licenses = {str(lic.source): lic for lic in license_facts(data_dir)}
    grant: ExportGrant = ExportGrant(client.access.visible, client.access.refused, local_only)
    try:
        sources = check_export_sources({c.source for c in clips}, grant, licenses)
    except ExportRefused as e:
        _fail(str(e), 3)
    return {s: licenses[s] for s in sources}


def _prepare(
    data_dir: Path | None,
    clip_id: str | None,
    key: str | None,
    allowed: str | None,
    local_only: bool,
    mode: str,
    **filters,
):
    from openego_assets.export.episodes import ExportError, load_episodes

    data_dir = Settings.load(data_dir=data_dir).data_dir
    if mode not in ("clip", "recording"):
        _fail("--episodes must be 'clip' or 'recording'")
    client = _client(data_dir, key, allowed)
    try:
        clips = _select(client, clip_id, **filters)
        licenses = _gate(client, data_dir, clips, local_only)
        try:
            episodes = load_episodes(data_dir, clips, mode)  # type: ignore[arg-type]
        except ExportError as e:
            _fail(str(e))
    finally:
        client.close()
    return episodes, licenses


@export_app.command("rerun")
def rerun_cmd(
    clip_id: Annotated[str | None, typer.Argument(help="one clip id (from GET /v1/clips)")] = None,
    out: Annotated[Path, typer.Option("--out", help="the .rrd file to write")] = Path("export.rrd"),
    task: Task = None,
    actor: Actor = None,
    text: Text = None,
    source: SourceOpt = None,
    key: Key = None,
    sources_allowed: Allowed = None,
    local_only: LocalOnly = False,
    limit: Limit = None,
    episodes_per: Episodes = "clip",
    image_fps: Annotated[float, typer.Option(help="video frames per second to embed (0: none)")] = 2.0,
    data_dir: DataDir = None,
) -> None:
    """Write a Rerun recording: camera, video frames, both hands' joints and bones, primitives, licenses."""
    from openego_assets.export.gates import licenses_markdown, write_license_files
    from openego_assets.export.rerun import export_rerun

    episodes, licenses = _prepare(
        data_dir, clip_id, key, sources_allowed, local_only, episodes_per,
        task=task, actor=actor, text=text, source=source, limit=limit,
    )  # fmt: skip
    md = licenses_markdown(licenses, licenses, local_only=local_only)
    # The licenses first: never a recording on disk without them beside it.
    files = write_license_files(out.parent, licenses, licenses, local_only=local_only, prefix=f"{out.stem}.")
    counts = export_rerun(out, episodes, licenses_md=md, mode=episodes_per, image_fps=image_fps)
    typer.echo(
        f"wrote {out}: {counts['episodes']} episodes, {counts['frames']} frames, {counts['images']} images "
        f"from {', '.join(licenses)}{' (local use only)' if local_only else ''}; licenses: "
        + ", ".join(str(f) for f in files)
    )


@export_app.command("lerobot")
def lerobot_cmd(
    out: Annotated[Path, typer.Option("--out", help="the dataset folder to write (replaced whole)")],
    task: Task = None,
    actor: Actor = None,
    text: Text = None,
    source: SourceOpt = None,
    key: Key = None,
    sources_allowed: Allowed = None,
    local_only: LocalOnly = False,
    limit: Limit = None,
    episodes_per: Episodes = "clip",
    video: Annotated[
        bool | None,
        typer.Option("--video/--no-video", help="camera video [default: when every episode has one]"),
    ] = None,
    repo_id: Annotated[
        str | None, typer.Option(help="the dataset's repo id [default: openego/<out name>]")
    ] = None,
    data_dir: DataDir = None,
) -> None:
    """Write a LeRobotDataset v3.0 folder: joints + visibility as observation.state, next poses as action."""
    from openego_assets.export.episodes import ExportError
    from openego_assets.export.lerobot import export_lerobot

    episodes, licenses = _prepare(
        data_dir, None, key, sources_allowed, local_only, episodes_per,
        task=task, actor=actor, text=text, source=source, limit=limit,
    )  # fmt: skip
    try:
        info = export_lerobot(
            out,
            episodes,
            repo_id=repo_id or f"openego/{out.resolve().name}",
            licenses=licenses,
            local_only=local_only,
            mode=episodes_per,
            video=video,
        )
    except ExportError as e:
        _fail(str(e))
    typer.echo(
        f"wrote {out}: {info['total_episodes']} episodes, {info['total_frames']} frames at {info['fps']} fps "
        f"from {', '.join(licenses)}{' (local use only)' if local_only else ''}"
    )


def register(app: typer.Typer) -> None:
    """Add `openego export ...` to the main CLI."""
    app.add_typer(export_app, name="export")
