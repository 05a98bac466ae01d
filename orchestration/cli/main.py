"""The `openego` command line: demo, samples, ingest, sql (+ train/evaluate and serve/keys)."""

from __future__ import annotations

import logging
import shutil
import signal
import sys
import time
import traceback
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console
from rich.table import Table

if TYPE_CHECKING:
    from schemas.records import PlatformConfig

# No pretty exceptions: rich's traceback printer follows __cause__/__context__ without cycle
# detection, and the errors Dagster re-raises can be chained to themselves (it then never ends).
# Failures print a one-line cause and a plain traceback instead (`_fail`).
app = typer.Typer(
    help="OpenEgo Platform: unified egocentric hand data.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
samples_app = typer.Typer(help="Write tiny faithful copies of the native formats.", no_args_is_help=True)
app.add_typer(samples_app, name="samples")
roots_app = typer.Typer(help="Show and edit where each source is read from.", no_args_is_help=True)
app.add_typer(roots_app, name="roots")
console = Console(width=140)
err_console = Console(width=140, stderr=True)

DataDir = Annotated[
    Path | None,
    typer.Option(
        "--data-dir",
        help="Warehouse folder (Parquet + openego.duckdb) [default: $OPENEGO_DATA_DIR, else data/demo].",
    ),
]


def _data_dir(data_dir: Path | None) -> Path:
    """--data-dir, else the platform setting (orchestration.settings; docs/configuration.md)."""
    from orchestration.settings import Settings

    return Settings.load(data_dir=data_dir).data_dir


def _quiet_dagster() -> None:
    for name in ("dagster", "dagster.builtin"):
        logging.getLogger(name).setLevel(logging.WARNING)


@samples_app.command("write")
def samples_write(
    source: Annotated[str, typer.Argument(help="A source id or openego_release.")],
    out_dir: Annotated[Path, typer.Argument(help="Folder to write into.")],
    seed: int = 0,
    num_recordings: Annotated[
        int | None, typer.Option(help="Recordings to write (writer default if unset).")
    ] = None,
) -> None:
    """Write a sample of SOURCE's native layout from known ground truth."""
    from openego_assets.samples import write_samples

    truths = write_samples(source, out_dir, seed=seed, num_recordings=num_recordings)
    console.print(
        f"wrote {len(truths)} recordings ({sum(t.recording.num_frames for t in truths)} frames) to {out_dir}"
    )


def _config_file(data_dir: Path) -> Path:
    from orchestration.resources import CONFIG_FILE

    return data_dir / CONFIG_FILE


def _load_config(data_dir: Path) -> PlatformConfig:
    from orchestration.resources import load_platform_config
    from orchestration.settings import Settings

    path = _config_file(data_dir)
    return load_platform_config(Settings.load(data_dir=data_dir, config=path if path.exists() else None))


def _ingest_roots(data_dir: Path, source: str, root: Path | str, add: bool = False) -> list[str]:
    """Set `root` as the roots of the source(s) it holds (or add it, `add`); return those sources."""
    from orchestration.resources import config_lock

    with config_lock(_config_file(data_dir)):
        return _set_roots(data_dir, source, root, add)


def _set_roots(data_dir: Path, source: str, root: Path | str, add: bool) -> list[str]:
    from openego_assets.sources import get_reader
    from openego_assets.storage import is_remote
    from orchestration.resources import save_platform_config
    from schemas.records import SourceRoot

    cfg = _load_config(data_dir)
    if is_remote(str(root)):  # an s3:// root: listed (and checked) by the ingest itself
        root = str(root).rstrip("/")
        if source == "openego_release":
            raise typer.BadParameter("the release layout is read from a local folder", param_hint="--root")
    else:
        root = Path(root).resolve()
        if not root.exists():
            raise typer.BadParameter(f"{root} does not exist", param_hint="--root")
    if source == "openego_release":
        assert isinstance(root, Path)
        found = sorted({ref.source for ref in get_reader("openego_release").discover(root)})
        if not found:
            raise typer.BadParameter(
                f"{root} holds no OpenEgo release demos (<benchmark>/demo_*/annotation.json)"
            )
    else:
        found = [source]
    sources = {k: list(v) for k, v in cfg.sources.items()}
    entry = SourceRoot(reader=source, root=str(root))
    for s in found:
        kept = [
            r for r in sources.get(s, []) if add and not (r.reader == entry.reader and _same(r.root, root))
        ]
        # Options of the same reader and root survive a replace (e.g. a MANO folder).
        prev = next((r for r in sources.get(s, []) if r.reader == entry.reader and _same(r.root, root)), None)
        sources[s] = [*kept, prev or entry]
    save_platform_config(
        cfg.model_copy(update={"sources": sources, "data_dir": str(data_dir)}), _config_file(data_dir)
    )
    return found


def _same(a: str | Path, b: str | Path) -> bool:
    if str(a).startswith("s3://") or str(b).startswith("s3://"):
        return str(a).rstrip("/") == str(b).rstrip("/")
    return Path(a).resolve() == Path(b).resolve()


@roots_app.command("list")
def roots_list(data_dir: DataDir = None) -> None:
    """Show every source's roots in the data dir's config, and whether each still exists."""
    data_dir = _data_dir(data_dir)
    cfg = _load_config(data_dir)
    t = Table(title=f"roots in {_config_file(data_dir)}")
    for c in ("source", "reader", "root", "exists", "options"):
        t.add_column(c)
    for s in sorted(cfg.sources):
        for r in cfg.sources[s]:
            t.add_row(
                s, r.reader, r.root, "yes" if Path(r.root).exists() else "MISSING", str(r.options or "")
            )
    console.print(t)


@roots_app.command("remove")
def roots_remove(
    source: Annotated[str, typer.Argument(help="The source id (hocap, egodex, ...).")],
    root: Annotated[
        Path | None, typer.Argument(help="The root to drop; all of the source's if unset.")
    ] = None,
    data_dir: DataDir = None,
) -> None:
    """Drop a root (or all roots) of SOURCE from the config; the warehouse's rows stay until re-ingest."""
    data_dir = _data_dir(data_dir)
    from orchestration.resources import config_lock

    with config_lock(_config_file(data_dir)):
        _remove_roots(data_dir, source, root)


def _remove_roots(data_dir: Path, source: str, root: Path | None) -> None:
    from orchestration.resources import save_platform_config

    cfg = _load_config(data_dir)
    have = cfg.sources.get(source, [])
    keep = [r for r in have if root is not None and not _same(r.root, root)]
    if len(keep) == len(have):
        listed = ", ".join(r.root for r in have) or "none"
        raise typer.BadParameter(
            f"{source} has no root {root} in {_config_file(data_dir)} (its roots: {listed})"
            if root is not None
            else f"{source} has no roots in {_config_file(data_dir)}"
        )
    sources = {k: list(v) for k, v in cfg.sources.items()}
    if keep:
        sources[source] = keep
    else:
        sources.pop(source, None)
    save_platform_config(cfg.model_copy(update={"sources": sources}), _config_file(data_dir))
    console.print(f"removed {len(have) - len(keep)} root(s) of {source} from {_config_file(data_dir)}")


def _summary(data_dir: Path) -> Table:
    from openego_assets import warehouse

    con = warehouse.connect(data_dir)
    try:
        rows = con.execute(
            """
            SELECT r.source, count(*) AS recordings, sum(r.num_frames) AS frames,
                   (SELECT count(*) FROM primitives p WHERE p.source = r.source) AS primitives,
                   (SELECT count(*) FROM splits s WHERE s.source = r.source AND s.split = 'heldout') AS heldout,
                   (SELECT count(*) FROM quarantine q WHERE q.source = r.source) AS quarantined,
                   any_value(r.license_id) AS license
            FROM recordings r GROUP BY r.source ORDER BY r.source
            """
        ).fetchall()
    finally:
        con.close()
    t = Table(title=f"OpenEgo warehouse: {data_dir}")
    for c in ("source", "recordings", "frames", "primitives", "held out", "quarantined", "license"):
        t.add_column(c, justify="right" if c not in ("source", "license") else "left")
    for r in rows:
        t.add_row(*[str(x) for x in r])
    return t


def _sigterm_as_interrupt() -> None:
    """SIGINT and SIGTERM stop an ingest: the current source stays as it was, the command exits.

    SIGINT gets Python's handler back even where it was inherited as ignored (a background job of
    a non-interactive shell starts that way, and `kill -INT` would then do nothing)."""

    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, handler)


def _fail(headline: str, exc: BaseException | None, code: int = 1):
    """One line saying what failed and what to do, then the plain traceback; exit non-zero."""
    from rich.markup import escape

    from orchestration.runner import break_cycles

    err_console.print(f"[bold red]error:[/] {escape(headline)}", highlight=False, soft_wrap=True)
    if exc is not None and not isinstance(exc, KeyboardInterrupt):
        break_cycles(exc)
        traceback.print_exception(exc, file=sys.stderr)
    raise typer.Exit(code)


def _materialize(
    data_dir: Path,
    sources: list[str],
    *,
    max_quarantine_fraction: float | None = None,
    what: str = "ingest",
    shards: list[int] | None = None,
    workers: int = 1,
    force: bool = False,
) -> list[str]:
    """Materialize each source; on a failure or an interrupt say which sources were published and exit."""
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    from orchestration.runner import MaterializationFailed, materialize_sources

    _quiet_dagster()
    _sigterm_as_interrupt()
    published: list[str] = []
    try:
        with Progress(
            SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(), console=console
        ) as bar:
            task = bar.add_task("materializing", total=len(sources))

            def on_source(s: str) -> None:
                bar.update(task, description=f"materializing ingest_source → licenses → splits [{s}]")

            from orchestration.settings import Settings

            settings = Settings.load(data_dir=data_dir)

            def on_published(s: str) -> None:
                published.append(s)
                console.print(f"published {s}")
                bar.advance(task)

            # Source by source in one process; with --workers N all sources' shard runs at once.
            for group in [[s] for s in sources] if workers <= 1 else [sources]:
                materialize_sources(
                    data_dir,
                    group,
                    on_source=on_source,
                    on_published=on_published,
                    log_level="CRITICAL",  # a failure is reported once, below, cause first
                    max_quarantine_fraction=max_quarantine_fraction,
                    shards=shards,
                    workers=workers,
                    detection_workers=settings.detection_workers,
                    force=force,
                )
    except MaterializationFailed as e:
        rest = [s for s in sources if s not in published]
        _fail(
            f"{e.cause} — {what} stopped: published {published or 'nothing'}; "
            f"not published (left as they were): {rest}",
            e.__cause__ or e,
        )
    except KeyboardInterrupt:
        rest = [s for s in sources if s not in published]
        _fail(
            f"interrupted — published {published or 'nothing'}; not published (left as they were): {rest}",
            None,
            130,
        )
    except Exception as e:  # outside a step (the Dagster instance, the config): still cause first
        rest = [s for s in sources if s not in published]
        _fail(
            f"{type(e).__name__}: {' '.join(str(e).split())[:500]} — {what} stopped: published "
            f"{published or 'nothing'}; not published (left as they were): {rest}",
            e,
        )
    _report_failed_checks(data_dir, published)
    return published


def _report_failed_checks(data_dir: Path, sources: list[str]) -> None:
    from rich.markup import escape

    from orchestration.check_gate import failed_error_checks
    from orchestration.runner import local_instance

    bad = failed_error_checks(local_instance(data_dir), sources)
    for b in bad:
        err_console.print(f"[yellow]check failed:[/] {escape(str(b))}", highlight=False, soft_wrap=True)
    if bad:
        err_console.print("training on this warehouse is blocked until these pass", highlight=False)


@app.command()
def ingest(
    source: Annotated[
        str, typer.Option(help="Reader: a source id, or openego_release for the release layout.")
    ],
    root: Annotated[
        str, typer.Option(help="The downloaded dataset's folder, or an s3://bucket/prefix (streamed).")
    ],
    data_dir: DataDir = None,
    add_root: Annotated[
        bool,
        typer.Option("--add-root", help="Add ROOT to the source's roots instead of replacing them with it."),
    ] = False,
    max_quarantine_fraction: Annotated[
        float | None,
        typer.Option(
            help="Fail (publish nothing of the shard being read) when more than this fraction of the "
            "source's recordings is quarantined [default: $OPENEGO_MAX_QUARANTINE_FRACTION or 0.5]."
        ),
    ] = None,
    shard: Annotated[
        list[int] | None,
        typer.Option(help="Ingest only this shard of the source (repeatable) [default: all its shards]."),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(
            min=1,
            help="Worker processes running shard runs at once (1: in this process) "
            "[default: $OPENEGO_INGEST_WORKERS or 1].",
        ),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Re-read shards whose native files did not change.")
    ] = False,
) -> None:
    """Ingest a dataset through the Dagster assets: a backfill over every shard of the source.

    ROOT becomes the source's only root (`--add-root` adds it). Each shard is published whole or
    not at all, and a shard whose native files did not change since its last ingest is skipped
    without reading them; a failure or Ctrl-C/SIGTERM stops the command with a non-zero exit and
    says which sources were published."""
    data_dir = _data_dir(data_dir)
    from openego_assets.shards import SHARD_COUNTS
    from openego_assets.sources import READERS
    from orchestration.settings import Settings

    if source not in READERS:
        raise typer.BadParameter(
            f"unknown reader {source!r}; known: {', '.join(sorted(READERS))}", param_hint="--source"
        )
    if shard and source not in SHARD_COUNTS:
        raise typer.BadParameter(
            "--shard needs a single source (the release reader ingests several)", param_hint="--shard"
        )
    for k in shard or []:
        if not 0 <= k < SHARD_COUNTS[source]:
            raise typer.BadParameter(
                f"{source} has shards 0..{SHARD_COUNTS[source] - 1}", param_hint="--shard"
            )
    settings = Settings.load(data_dir=data_dir)
    settings.bind_warehouse()  # warehouse_uri set: the Parquet goes to S3 (docs/object_storage.md)
    sources = _ingest_roots(data_dir, source, root, add=add_root)
    _materialize(
        data_dir,
        sources,
        max_quarantine_fraction=max_quarantine_fraction,
        shards=shard or None,
        workers=workers or settings.ingest_workers,
        force=force,
    )
    console.print(_summary(data_dir))


@app.command()
def sql(
    query: Annotated[str, typer.Argument(help="SQL over the views (recordings, hand_frames, ...).")],
    data_dir: DataDir = None,
) -> None:
    """Run a read-only SQL query against the warehouse catalog."""
    data_dir = _data_dir(data_dir)
    from openego_assets import warehouse

    con = warehouse.connect(data_dir, read_only=True)
    try:
        rel = con.sql(query)
        if rel is None:
            return
        cols = rel.columns
        rows = rel.fetchall()
    finally:
        con.close()
    t = Table(*cols)
    for r in rows:
        t.add_row(*[str(x) for x in r])
    console.print(t)


def demo_config(data_dir: Path, sample_dirs: dict[str, Path]):
    """Sources -> roots for the demo: the release sample for every benchmark, plus each native sample."""
    from openego_assets.sources.openego_release import OpenEgoReleaseReader
    from schemas.records import PlatformConfig, SourceRoot

    sources: dict[str, list[SourceRoot]] = {}
    release = sample_dirs.pop("openego_release", None)
    if release is not None:
        for s in sorted({r.source for r in OpenEgoReleaseReader().discover(release)}):
            sources.setdefault(s, []).append(
                SourceRoot(reader="openego_release", root=str(release.resolve()))
            )
    for name, d in sample_dirs.items():
        # The HOI4D sample ships a synthetic MANO-structured model (real MANO files are licensed).
        options = (
            {"mano_model_dir": str((d / "mano").resolve())}
            if name == "hoi4d" and (d / "mano").exists()
            else {}
        )
        sources.setdefault(name, []).append(SourceRoot(reader=name, root=str(d.resolve()), options=options))
    return PlatformConfig(data_dir=str(data_dir), sources=sources)


@app.command()
def demo(
    data_dir: DataDir = None,
    seed: int = 0,
    fresh: Annotated[bool, typer.Option(help="Delete the data dir first.")] = True,
    train: Annotated[bool, typer.Option(help="Train and evaluate the policy too.")] = True,
    release_demos: Annotated[int, typer.Option(help="Demos per benchmark in the release sample.")] = 8,
) -> None:
    """Write the embedded samples, materialize every asset through Dagster, print a summary."""
    data_dir = _data_dir(data_dir)
    from openego_assets.samples import available_writers, write_samples
    from orchestration.resources import CONFIG_FILE, save_platform_config

    t0 = time.time()
    if fresh and data_dir.exists():
        shutil.rmtree(data_dir)
    data_dir.mkdir(parents=True, exist_ok=True)
    sample_dirs: dict[str, Path] = {}
    writers = available_writers()
    if "openego_release" in writers:
        # The release keeps EgoDex in its native layout, so the release sample already holds it.
        writers = [w for w in writers if w != "egodex"]
    with console.status("writing samples") as status:
        for name in writers:
            status.update(f"writing the {name} sample")
            d = data_dir / "samples" / name
            # The release sample is the policy's main training data: enough demos per benchmark that
            # the 10% held out is more than a handful of recordings.
            kwargs = {"num_recordings": release_demos} if name == "openego_release" else {}
            truths = write_samples(name, d, seed=seed, **kwargs)
            sample_dirs[name] = d
            console.print(
                f"  sample {name}: {len(truths)} recordings, {sum(t.recording.num_frames for t in truths)} frames → {d}"
            )
    cfg = demo_config(data_dir, sample_dirs)
    save_platform_config(cfg, data_dir / CONFIG_FILE)
    _materialize(data_dir, sorted(cfg.sources))
    if train:
        _train_demo(data_dir)
    console.print(_summary(data_dir))
    if train:
        _print_metrics(data_dir)
    console.print(f"done in {time.time() - t0:.0f} s. Look at it:")
    console.print(
        f'  .venv/bin/duckdb {data_dir}/openego.duckdb -c "select * from recording_overview limit 10"'
    )
    console.print(
        f"  DAGSTER_HOME={(data_dir / 'dagster_home').resolve()} OPENEGO_DATA_DIR={data_dir} .venv/bin/dagster dev -m orchestration.definitions"
    )


def _train_demo(data_dir: Path) -> None:
    """Train and evaluate the policy on the demo warehouse, when the training package provides it."""
    try:
        from orchestration.training_runner import materialize_training  # type: ignore[import-not-found]
    except ImportError:
        console.print("  (training assets not available in this installation)")
        return
    from orchestration.runner import MaterializationFailed

    _quiet_dagster()
    try:
        with console.status("training the policy and evaluating it (policy_model → evaluation_metrics)"):
            materialize_training(data_dir)
    except MaterializationFailed as e:
        _fail(str(e), None)


def _print_metrics(data_dir: Path) -> None:
    """The held-out metrics of the demo's policy and baselines, and where the plot is."""
    from openego_assets import warehouse

    con = warehouse.connect(data_dir)
    try:
        rows = con.execute(
            "SELECT model_id, horizon, aed, fed, dtw, n_windows, source FROM evaluation_metrics "
            "WHERE source IS NULL AND actor IS NULL ORDER BY horizon, model_id"
        ).fetchall()
    finally:
        con.close()
    if not rows:
        return
    from training.evaluate import METRICS_HEADER, metrics_table

    names = ("model_id", "horizon", "aed", "fed", "dtw", "n_windows", "source")
    t = Table(title="held-out evaluation (15 fps; meters)")
    for c in METRICS_HEADER:
        t.add_column(c, justify="left" if c == "model" else "right")
    for cells in metrics_table([dict(zip(names, r, strict=True)) for r in rows]):
        t.add_row(*cells)
    console.print(t)
    plots = sorted((data_dir / "models").glob("*/metrics.png"), key=lambda p: p.stat().st_mtime)
    if plots:
        console.print(f"  metrics plot: {plots[-1]}")


def _register_subcommands() -> None:
    from orchestration.cli.annotate_commands import register as register_annotate
    from orchestration.cli.api_commands import register as register_api
    from orchestration.cli.distributed_commands import register as register_distributed
    from orchestration.cli.export_commands import register as register_export
    from orchestration.cli.plot_commands import register as register_plot
    from orchestration.cli.report_commands import register as register_report
    from orchestration.cli.training_commands import register as register_training

    register_training(app)
    register_distributed(app)
    register_api(app)
    register_plot(app)
    register_export(app)
    register_annotate(app)
    register_report(app)


_register_subcommands()

if __name__ == "__main__":
    app()
