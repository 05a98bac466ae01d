"""`openego train-dist`: data-parallel training, N processes on this machine, through torchrun."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import typer

from orchestration.settings import Settings


def torchrun_command(nproc: int, train_args: list[str], port: int | None = None) -> list[str]:
    """torchrun (as `python -m torch.distributed.run`) starting `nproc` training.train_cli ranks;
    rendezvous on 127.0.0.1:`port` (None: torchrun's --standalone picks a free port)."""
    rdzv = (
        ["--standalone"]
        if port is None
        else ["--rdzv-backend", "c10d", "--rdzv-endpoint", f"127.0.0.1:{port}"]
    )
    return [
        sys.executable, "-m", "torch.distributed.run", "--nnodes", "1", "--nproc_per_node", str(nproc),
        *rdzv, "--max-restarts", "0", "-m", "training.train_cli", *train_args,
    ]  # fmt: skip


def register(app: typer.Typer) -> None:
    @app.command("train-dist")
    def train_dist_cmd(
        nproc: int = typer.Option(2, "--nproc", min=1, help="processes (one per GPU with --device cuda)"),
        data_dir: str = typer.Option(None, "--data-dir", help="warehouse folder (default: platform config)"),
        preset: str = typer.Option(None, "--preset", help="demo (the default settings) or paper"),
        ablation: str = typer.Option(
            None, "--ablation", help="no-text, no-image or shuffled-text (model id gets that suffix)"
        ),
        device: str = typer.Option(
            None, "--device", help="cpu (gloo; default) or cuda (NCCL, GPU = local rank); paper preset: auto"
        ),
        steps: int = typer.Option(None, "--steps"),
        batch_size: int = typer.Option(None, "--batch-size", help="per process; global = this x nproc"),
        loader: str = typer.Option(None, "--loader", help="memory or stream"),
        text_encoder: str = typer.Option(None, "--text-encoder", help="minilm (default) or hash"),
        seed: int = typer.Option(None, "--seed"),
        config: Path = typer.Option(None, "--config", help="JSON file with TrainConfig fields"),
        port: int = typer.Option(None, "--port", help="rendezvous port on 127.0.0.1 (default: any free one)"),
    ) -> None:
        """Train the policy with `nproc` processes (torchrun, DistributedDataParallel); rank 0 writes
        <data-dir>/models/<model_id>/. Evaluate afterwards with `openego evaluate`."""
        fields = json.loads(config.read_text()) if config else {}
        given = {"device": device, "steps": steps, "batch_size": batch_size, "loader": loader}
        given |= {"text_encoder": text_encoder, "seed": seed, "ablation": ablation}
        fields.update({k: v for k, v in given.items() if v is not None})
        fields["data_dir"] = str(Settings.load(data_dir=data_dir or fields.get("data_dir")).data_dir)
        from training.config import ABLATIONS, PRESETS, preset_config

        if preset is not None and preset not in PRESETS:
            raise typer.BadParameter(f"unknown preset {preset!r}; expected one of {sorted(PRESETS)}")
        if ablation is not None and ablation not in ABLATIONS:
            raise typer.BadParameter(f"unknown ablation {ablation!r}; expected one of {list(ABLATIONS)}")
        cfg = preset_config(preset or "demo", **fields)  # a bad field fails here, not in N processes
        with tempfile.TemporaryDirectory(prefix="openego-train-dist-") as tmp:
            cfg_file = Path(tmp) / "train_config.json"  # every rank reads the same (whole) config
            cfg_file.write_text(cfg.model_dump_json())
            rc = subprocess.call(torchrun_command(nproc, ["--config", str(cfg_file)], port))
        if rc != 0:
            raise typer.Exit(rc)
