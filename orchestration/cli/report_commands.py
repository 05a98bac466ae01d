"""`openego report primitives [--source S]`: how far the primitives agree with the hands."""

from __future__ import annotations

import typer

from orchestration.settings import Settings


def register(app: typer.Typer) -> None:
    """Add the `report` command group to the main CLI."""
    report = typer.Typer(help="Reports on the warehouse.", no_args_is_help=True)

    @report.command("primitives")
    def primitives_cmd(
        source: str = typer.Option(None, "--source", help="one source (default: all)"),
        data_dir: str = typer.Option(None, "--data-dir", help="warehouse folder (default: platform config)"),
    ) -> None:
        """Scores of every primitive per source: pass shares, distributions, worst examples."""
        from openego_assets import warehouse
        from openego_assets.annotation.report import failures, markdown, summarize

        path = Settings.load(data_dir=data_dir).data_dir
        if not warehouse.catalog_path(path).is_file():
            typer.echo(f"no catalog at {warehouse.catalog_path(path)}: run `openego ingest` first", err=True)
            raise typer.Exit(1)
        con = warehouse.connect(path)
        try:
            summary = summarize(con, source)
        finally:
            con.close()
        if not summary:
            typer.echo(f"no primitive scores{f' for {source}' if source else ''}", err=True)
            raise typer.Exit(1)
        for src, s in summary.items():
            typer.echo(markdown(src, s))
            bad = failures(s)
            typer.echo(f"check: {'FAIL ' + '; '.join(bad) if bad else 'pass'}\n")

    app.add_typer(report, name="report")
