"""`openego plot clip CLIP_ID --out x.png`: a clip's frames with the skeleton drawn and its trajectories.

Reads the local data directory, gated exactly like the API: give an API key (`--key`, or
$OPENEGO_API_KEY) or the sources whose licenses you accept (`--grant`); a clip of any other
source is "unknown", as over HTTP.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from orchestration.settings import Settings

plot_app = typer.Typer(help="Pictures of the data.", no_args_is_help=True)


@plot_app.command("clip")
def plot_clip(
    clip_id: Annotated[str, typer.Argument(help="a clip id from /v1/clips (or `openego` API clients)")],
    out: Annotated[Path, typer.Option("--out", help="PNG file to write")],
    key: Annotated[
        str | None, typer.Option("--key", envvar="OPENEGO_API_KEY", help="API key whose grants apply")
    ] = None,
    grant: Annotated[
        str | None, typer.Option("--grant", help="sources whose licenses you accept: SRC[,SRC...]")
    ] = None,
    frames: Annotated[int, typer.Option(min=1, max=8, help="frames to draw")] = 4,
    width: Annotated[int, typer.Option(min=400, max=6000, help="picture width (px)")] = 1600,
    height: Annotated[int, typer.Option(min=300, max=6000, help="picture height (px)")] = 1100,
    data_dir: Annotated[
        Path | None, typer.Option("--data-dir", help="[default: $OPENEGO_DATA_DIR or data/demo]")
    ] = None,
) -> None:
    """Draw CLIP_ID: a few frames with both hands' skeletons, then wrist and fingertip trajectories."""
    from api.gating import access_for_grants, access_for_key
    from api.index import ClipIndex
    from api.index_build import build_index
    from api.keys import KeyStore
    from openego_assets.atomic import atomic_path
    from openego_assets.render import clip_data, overlay, sheet

    if (key is None) == (grant is None):
        typer.echo("error: give exactly one of --key (or $OPENEGO_API_KEY) and --grant", err=True)
        raise typer.Exit(2)
    data_dir = Settings.load(data_dir=data_dir).data_dir
    index = ClipIndex(build_index(data_dir))
    try:
        if key is not None:
            found = KeyStore.for_data_dir(data_dir).authenticate(key)
            if found is None:
                typer.echo("error: unknown or revoked API key", err=True)
                raise typer.Exit(2)
            access = access_for_key(found, index.licenses)
        else:
            try:
                access = access_for_grants(grant.split(",") if grant else [], index.licenses)
            except ValueError as e:
                typer.echo(f"error: {e}", err=True)
                raise typer.Exit(2) from None
        clip = index.clip(clip_id, sorted(access.visible))
    finally:
        index.close()
    if clip is None:  # unknown, or of a source this key may not see: the same answer
        typer.echo(f"error: unknown clip {clip_id!r}", err=True)
        raise typer.Exit(1)
    row = clip_data.recording_row(data_dir, clip.source, clip.recording_id)
    if row is None:
        typer.echo(
            f"error: recording {clip.recording_id} of clip {clip_id} is not in the warehouse", err=True
        )
        raise typer.Exit(1)
    table = clip_data.recording_frames(data_dir, clip.source, clip.recording_id, clip.t_start, clip.t_end)
    title = f"{clip.recording_id} {clip.t_start:.2f}-{clip.t_end:.2f} s: {clip.label} ({clip.actor})"
    png, info = sheet.clip_sheet_png(
        overlay.RecordingView.from_row(row),
        clip_data.frames_of(table),
        title,
        num_frames=frames,
        width_px=width,
        height_px=height,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        Path(tmp).write_bytes(png)
    shown = (
        "video" if all(b == "video" for b in info.backgrounds) else "; ".join(sorted(set(info.backgrounds)))
    )
    typer.echo(f"wrote {out} ({width}x{height}, {len(info.backgrounds)} frames on {shown})")
    for n in info.notes:
        typer.echo(f"  {n}")


def register(app: typer.Typer) -> None:
    app.add_typer(plot_app, name="plot")
