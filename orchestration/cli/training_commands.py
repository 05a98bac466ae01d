"""`openego train` and `openego evaluate`."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from orchestration.settings import Settings


def _data_dir(data_dir: str | None) -> str:
    """--data-dir, else the platform setting ($OPENEGO_DATA_DIR, the YAML file, data/demo)."""
    return str(Settings.load(data_dir=data_dir).data_dir)


def register(app: typer.Typer) -> None:
    """Add the training commands to the main CLI."""

    @app.command("train")
    def train_cmd(
        data_dir: str = typer.Option(None, "--data-dir", help="warehouse folder (default: platform config)"),
        preset: str = typer.Option(None, "--preset", help="demo (the default settings) or paper"),
        ablation: str = typer.Option(
            None, "--ablation", help="no-text, no-image or shuffled-text (model id gets that suffix)"
        ),
        device: str = typer.Option(None, "--device", help="cpu (default), cuda, cuda:N or auto"),
        steps: int = typer.Option(None, "--steps", help="optimizer steps"),
        batch_size: int = typer.Option(None, "--batch-size"),
        text_encoder: str = typer.Option(None, "--text-encoder", help="minilm (default) or hash"),
        seed: int = typer.Option(None, "--seed"),
        config: Path = typer.Option(None, "--config", help="JSON file with TrainConfig fields"),
        evaluate_after: bool = typer.Option(True, "--evaluate/--no-evaluate", help="evaluate when done"),
    ) -> None:
        """Train the language-conditioned policy on the warehouse; writes <data-dir>/models/<model_id>/."""
        from training.config import ABLATIONS, PRESETS, preset_config
        from training.train import train

        if preset is not None and preset not in PRESETS:
            raise typer.BadParameter(f"unknown preset {preset!r}; expected one of {sorted(PRESETS)}")
        if ablation is not None and ablation not in ABLATIONS:
            raise typer.BadParameter(f"unknown ablation {ablation!r}; expected one of {list(ABLATIONS)}")
        fields = json.loads(config.read_text()) if config else {}
        given = {
            "data_dir": _data_dir(data_dir),
            "device": device,
            "ablation": ablation,
            "steps": steps,
            "batch_size": batch_size,
            "text_encoder": text_encoder,
            "seed": seed,
        }
        fields.update({k: v for k, v in given.items() if v is not None})
        cfg = preset_config(preset or "demo", **fields)
        result = train(cfg, log=typer.echo)
        typer.echo(f"model_id {result.model_id}  final loss {result.losses[-1]:.6f}  {result.seconds:.1f} s")
        if evaluate_after:
            _evaluate(cfg.data_dir, result.model_id, cfg.device, None)

    @app.command("evaluate")
    def evaluate_cmd(
        data_dir: str = typer.Option(None, "--data-dir", help="warehouse folder (default: platform config)"),
        model_id: str = typer.Option(None, "--model-id", help="default: the latest trained model"),
        device: str = typer.Option("cpu", "--device"),
        horizons: str = typer.Option(None, "--horizons", help="comma-separated, e.g. 8,16,32,64"),
    ) -> None:
        """Evaluate a policy and the baselines on held-out windows; writes evaluation_metrics and a plot."""
        hs = [int(h) for h in horizons.split(",")] if horizons else None
        _evaluate(_data_dir(data_dir), model_id, device, hs)


def _evaluate(data_dir: str, model_id: str | None, device: str, horizons: list[int] | None) -> None:
    from openego_assets import warehouse
    from training.evaluate import evaluate, format_table

    result = evaluate(data_dir, model_id, horizons=horizons, device=device)
    warehouse.refresh_catalog(data_dir)
    typer.echo(format_table(result.rows))
    typer.echo(f"plot {result.plot_path}")
