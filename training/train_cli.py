"""Entry point of one training process, for `torchrun` (or a plain `python -m`):

    torchrun --standalone --nproc_per_node 2 -m training.train_cli --data-dir data/demo --steps 300

Every rank builds the same TrainConfig from a JSON file plus flags; `batch_size` is per rank
(the global batch is batch_size x nproc). Only rank 0 writes the artifact and prints its id.
Evaluation is a separate step (`openego evaluate`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from training.config import TrainConfig
from training.distributed import env_from_os
from training.train import train


def parse_config(argv: list[str] | None = None) -> TrainConfig:
    ap = argparse.ArgumentParser(prog="training.train_cli", description=__doc__)
    ap.add_argument("--config", type=Path, help="JSON file with TrainConfig fields")
    ap.add_argument("--data-dir")
    ap.add_argument("--steps", type=int)
    ap.add_argument("--batch-size", type=int, help="per rank")
    ap.add_argument("--seed", type=int)
    ap.add_argument("--device", help="cpu (gloo), cuda (NCCL, one GPU per rank) or auto")
    ap.add_argument("--loader", choices=["memory", "stream"])
    ap.add_argument("--text-encoder", choices=["minilm", "hash"])
    a = ap.parse_args(argv)
    fields = json.loads(a.config.read_text()) if a.config else {}
    given = {
        "data_dir": a.data_dir,
        "steps": a.steps,
        "batch_size": a.batch_size,
        "seed": a.seed,
        "device": a.device,
        "loader": a.loader,
        "text_encoder": a.text_encoder,
    }
    fields.update({k: v for k, v in given.items() if v is not None})
    return TrainConfig.model_validate(fields)


def main(argv: list[str] | None = None) -> None:
    cfg = parse_config(argv)
    env = env_from_os()

    def log(msg: str) -> None:
        if env.is_main:
            print(msg, flush=True)

    result = train(cfg, log=log)
    if env.is_main:
        print(
            f"model_id {result.model_id}  final loss {result.losses[-1]:.6f}  {result.seconds:.1f} s",
            flush=True,
        )


if __name__ == "__main__":
    main(sys.argv[1:])
