"""`openego annotate`: run an annotator over warehouse recordings, write its primitives to Parquet."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from orchestration.settings import Settings


def _annotator(kind: str, settings: Settings, max_frames: int):
    if kind == "vlm":
        from openego_assets.annotation.vlm import ChatAnnotator

        if not settings.annotator_url or not settings.annotator_model:
            raise typer.BadParameter(
                "the vlm annotator needs OPENEGO_ANNOTATOR_URL and OPENEGO_ANNOTATOR_MODEL "
                "(or annotator_url/annotator_model in the YAML file); see docs/annotators.md",
                param_hint="--annotator",
            )
        return ChatAnnotator(
            settings.annotator_url,
            settings.annotator_model,
            settings.annotator_api_key,
            settings.annotator_timeout_s,
            max_frames,
        )
    if kind == "derived":
        import importlib

        try:  # another module of the platform; imported only when asked for
            derived = importlib.import_module("openego_assets.annotation.derived")
        except ImportError as e:
            raise typer.BadParameter(f"the derived annotator is not available here ({e})") from None
        return derived.DerivedAnnotator()
    raise typer.BadParameter(f"unknown annotator {kind!r}; expected vlm or derived", param_hint="--annotator")


def annotate(
    source: Annotated[str, typer.Option(help="source id whose recordings to annotate")],
    out: Annotated[Path, typer.Option("--out", help="Parquet file to write the primitives to")],
    annotator: Annotated[str, typer.Option(help="vlm (settings annotator_*) or derived (from the joints)")],
    recording: Annotated[str | None, typer.Option(help="only this recording id")] = None,
    keep_going: Annotated[
        bool,
        typer.Option("--keep-going", help="skip clips that fail (listed at the end) instead of stopping"),
    ] = False,
    max_frames: Annotated[int, typer.Option(help="video frames sent per clip (vlm)")] = 8,
    data_dir: Annotated[Path | None, typer.Option("--data-dir", help="the platform's data directory")] = None,
) -> None:
    """Annotate recordings; the Parquet file appears only when every clip succeeded (or --keep-going)."""
    import pyarrow as pa

    from openego_assets.annotation.base import AnnotatorError
    from openego_assets.annotation.clips import recording_clips
    from openego_assets.atomic import atomic_path
    from schemas.sources import SOURCE_IDS
    from schemas.tables import PRIMITIVES

    if source not in SOURCE_IDS:
        raise typer.BadParameter(f"unknown source {source!r}; expected one of {list(SOURCE_IDS)}")
    settings = Settings.load(data_dir=data_dir)
    ann = _annotator(annotator, settings, max_frames)
    rows: list[dict] = []
    failed: list[tuple[str, str]] = []
    n = 0
    try:
        for clip in recording_clips(settings.data_dir, source, recording, num_video_frames=max_frames):
            n += 1
            try:
                rows += [p.model_dump() for p in ann.annotate(clip)]
            except AnnotatorError as e:
                if not keep_going:
                    typer.echo(f"error: {clip.recording.recording_id}: {e} (nothing written)", err=True)
                    raise typer.Exit(1) from None
                failed.append((clip.recording.recording_id, str(e)))
    except KeyError as e:
        typer.echo(f"error: {e.args[0]}", err=True)
        raise typer.Exit(2) from None
    import pyarrow.parquet as pq

    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        pq.write_table(pa.Table.from_pylist(rows, schema=PRIMITIVES), tmp)
    typer.echo(f"wrote {len(rows)} primitives of {n - len(failed)}/{n} recordings ({ann.name}) to {out}")
    if failed:
        typer.echo(f"quarantined {len(failed)} recordings:")
        for rid, why in failed:
            typer.echo(f"  {rid}: {why}")


def register(app: typer.Typer) -> None:
    """Add `openego annotate` to the main CLI."""
    app.command("annotate")(annotate)
