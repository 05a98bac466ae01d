"""Train the policy: data -> model -> AdamW + cosine schedule -> an atomic artifact in models/<model_id>/.

The artifact holds weights.pt, config.json (the TrainConfig), data_snapshot.json (row counts,
split hash, the recordings on each side), code_version.json (git sha when available),
train_log.json (loss per step) and prompts.json. On CUDA it autocasts to bfloat16; under
`torchrun` (WORLD_SIZE > 1) it wraps the model in DistributedDataParallel, each rank trains on its
share of every global batch and only rank 0 writes (training/distributed.py; docs/training.md).
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import subprocess
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch

from openego_assets.atomic import atomic_dir, atomic_write_text
from training import distributed
from training.augment import BatchAugment, with_mirrored_prompts
from training.augment import mirror_batch as mirror_batch  # re-exported: tests and bench use these names
from training.augment import mirror_text as mirror_text
from training.config import TrainConfig
from training.data import ResampledStore, SplitAssignment, assign_split, dumps, load_store
from training.loaders import MemoryLoader, TrainData
from training.loaders import output_scale as output_scale
from training.loaders import training_windows as training_windows
from training.model import ViLTPolicy, masked_distance, masked_mse
from training.stream import StreamLoader
from training.text import make_encoder

LATEST = "LATEST"


@dataclass
class TrainResult:
    model_id: str
    model_dir: Path
    losses: list[float]
    seconds: float
    snapshot: dict


def models_dir(data_dir: str | Path) -> Path:
    return Path(data_dir) / "models"


def code_version() -> dict:
    """Git commit of this checkout (and whether it has local changes), or null outside git."""
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "training"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
        return {"git_sha": sha, "training_code_modified": bool(dirty)}
    except (OSError, subprocess.SubprocessError):
        return {"git_sha": None, "training_code_modified": None}


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(name)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError(f"device {name!r} requested but CUDA is not available")
    return dev


def lr_factor(step: int, warmup: int, total: int) -> float:
    """Linear warmup, then cosine decay to 0 at `total`."""
    if step < warmup:
        return (step + 1) / max(1, warmup)
    progress = (step - warmup) / max(1, total - warmup)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


def prepare_data(cfg: TrainConfig) -> tuple[ResampledStore, SplitAssignment, np.ndarray]:
    """Load and resample the warehouse, split it, set the input fill from the training side only."""
    store = load_store(
        cfg.data_dir,
        fps=cfg.fps,
        max_gap_s=cfg.max_gap_s,
        image_size=cfg.image_size,
        sources=cfg.sources,
        use_video=cfg.image_input,
        prompt_lookahead_s=cfg.prompt_lookahead_s,
    )
    split = assign_split(store, cfg.data_dir)
    if len(split.train) == 0:
        raise ValueError(f"{cfg.data_dir}: no training recordings in the splits table")
    fill = store.fill_value(split.train)
    store.set_fill(fill)
    return store, split, fill


def encode_prompts(cfg: TrainConfig, prompts: list[str]) -> np.ndarray:
    enc = make_encoder(cfg.text_encoder, cfg.text_dim, Path(cfg.data_dir) / "cache" / "text", cfg.device)
    return enc.encode(prompts)


def _make_model_id(cfg: TrainConfig, split_hash: str) -> str:
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
    digest = hashlib.sha256(f"{cfg.model_dump_json()}|{split_hash}|{uuid.uuid4()}".encode()).hexdigest()[:8]
    suffix = "" if cfg.ablation == "none" else f"-{cfg.ablation}"  # e.g. vilt-...-no-text
    return f"vilt-{stamp}-{digest}{suffix}"


def make_optimizer(model: torch.nn.Module, cfg: TrainConfig) -> torch.optim.Optimizer:
    return torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)


def train_step(
    net: torch.nn.Module,
    opt: torch.optim.Optimizer,
    b: dict[str, torch.Tensor],
    text_table: torch.Tensor,
    *,
    grad_clip: float,
    use_amp: bool,
    loss_weight: float = 1.0,
    loss_scale: torch.Tensor | None = None,
    loss_kind: str = "mse",
) -> torch.Tensor:
    """One optimizer step on a batch already on the device (bfloat16 autocast when `use_amp`);
    returns the loss: masked MSE, or with loss_kind "distance" the masked Euclidean error (per step
    and joint over `loss_scale` when given). `train` runs exactly this; bench/train.py times it.
    `loss_weight` scales the gradient (this rank's share of the global batch's visible target
    joints, distributed.loss_weight: both losses are a sum over visible joints over their number,
    so the ranks' weighted mean is the combined batch's loss)."""
    device_type = b["state"].device.type
    with torch.autocast(device_type=device_type, dtype=torch.bfloat16, enabled=use_amp):
        pred = net(b["image"], text_table[b["prompt_id"]], b["state"], b["state_visible"])
    if loss_kind == "distance":
        loss = masked_distance(pred.float(), b["target"], b["target_mask"], loss_scale)
    else:
        loss = masked_mse(pred.float(), b["target"], b["target_mask"], loss_scale)
    opt.zero_grad(set_to_none=True)
    (loss * loss_weight if loss_weight != 1.0 else loss).backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), grad_clip)
    opt.step()
    return loss


def train(cfg: TrainConfig, log: Callable[[str], None] | None = None) -> TrainResult:
    """Train one policy per `cfg` and write its artifact; returns where it went and the loss curve."""
    log = log or (lambda _msg: None)
    start = time.perf_counter()
    cpu_start = time.process_time()  # CPU seconds: a budget that a shared machine's load does not skew
    # --- distributed: process group from the torchrun environment (training/distributed.py) ---
    env = distributed.env_from_os()
    device = distributed.init(env, cfg.device) or resolve_device(cfg.device)
    if cfg.num_threads and device.type == "cpu":
        torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)

    # --- data: in-memory store or streaming loader, this rank's share of each global batch ---
    data: TrainData
    if cfg.loader == "stream":
        data = StreamLoader(cfg, env)
    else:
        data = MemoryLoader(*prepare_data(cfg), cfg, env)
    window_log = distributed.WindowLog(env, cfg.debug_windows_dir)
    # The vocabulary plus its mirror images (appended: the loaders' prompt ids stay valid).
    prompt_table, mirror_of = with_mirrored_prompts(data.prompts)
    augment = BatchAugment(cfg, env, data.prompt_windows, mirror_of)
    text_table = torch.from_numpy(encode_prompts(cfg, prompt_table)).to(device)
    log(f"{data.describe()}, device {device}, rank {env.rank} of {env.world}")

    model = ViLTPolicy(
        cfg, text_table.shape[1], torch.from_numpy(data.fill), data.state_std, data.delta_scale
    ).to(device)
    loss_scale = model.delta_scale if cfg.loss != "meters" else None
    loss_kind = "distance" if cfg.loss == "distance" else "mse"
    # Weights saved: an exponential moving average of the trained ones (when ema_decay > 0). DDP
    # keeps every rank's parameters equal, so every rank's average is the same.
    ema = copy.deepcopy(model).eval() if cfg.ema_decay > 0 else None
    net = distributed.wrap_model(model, env, device)
    opt = make_optimizer(model, cfg)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, cfg.warmup_steps, cfg.steps))
    use_amp = cfg.amp and device.type == "cuda"
    losses: list[float] = []
    model.train()
    for step in range(cfg.steps):
        batch, window_ids, window_starts = data.next_batch()
        window_log.add(window_ids, window_starts)
        batch = augment(batch, step)  # shuffled-text prompts, mirror images (training/augment.py)
        b = batch.to_torch(device, non_blocking=device.type == "cuda")
        weight = distributed.loss_weight(b["target_mask"], env)  # 1.0 in one process
        loss = train_step(
            net,
            opt,
            b,
            text_table,
            grad_clip=cfg.grad_clip,
            use_amp=use_amp,
            loss_weight=weight,
            loss_scale=loss_scale,
            loss_kind=loss_kind,
        )
        sched.step()
        if ema is not None:
            with torch.no_grad():
                for p_ema, p in zip(ema.parameters(), model.parameters(), strict=True):
                    p_ema.lerp_(p, 1.0 - cfg.ema_decay)
        losses.append(distributed.global_loss(loss, weight, env))
        if step % cfg.log_every == 0 or step == cfg.steps - 1:
            log(f"step {step:5d}  loss {losses[-1]:.6f}  lr {sched.get_last_lr()[0]:.2e}")

    snap = data.snapshot()
    # --- distributed: one model id (rank 0's), only rank 0 writes the artifact ---
    model_id = distributed.broadcast_str(_make_model_id(cfg, snap["split_hash"]), env)
    out = models_dir(cfg.data_dir) / model_id
    window_log.write()
    if env.is_main:
        save_artifact(
            out,
            ema if ema is not None else model,
            cfg,
            snap,
            data.prompts,
            losses,
            time.perf_counter() - start,
            cpu_seconds=time.process_time() - cpu_start,
        )
    distributed.teardown(env)
    log(f"wrote {out}")
    return TrainResult(model_id, out, losses, time.perf_counter() - start, snap)


def save_artifact(
    out: Path,
    model: ViLTPolicy,
    cfg: TrainConfig,
    snap: dict,
    prompts: list[str],
    losses: list[float],
    seconds: float,
    cpu_seconds: float | None = None,
) -> None:
    """Write everything into a temp folder, rename it to models/<model_id>, then point LATEST at it."""
    with atomic_dir(out) as tmp:
        torch.save({k: v.detach().cpu() for k, v in model.state_dict().items()}, tmp / "weights.pt")
        (tmp / "config.json").write_text(cfg.model_dump_json(indent=2))
        (tmp / "data_snapshot.json").write_text(dumps(snap))
        (tmp / "code_version.json").write_text(dumps(code_version()))
        (tmp / "prompts.json").write_text(json.dumps(prompts, indent=0))
        (tmp / "train_log.json").write_text(
            dumps(
                {
                    "losses": losses,
                    "seconds": seconds,
                    "cpu_seconds": cpu_seconds,
                    "finished_at": datetime.now(UTC).isoformat(),
                }
            )
        )
    atomic_write_text(out.parent / LATEST, out.name + "\n")


def latest_model_id(data_dir: str | Path) -> str:
    path = models_dir(data_dir) / LATEST
    if not path.exists():
        raise FileNotFoundError(f"{path}: no trained model yet; run `openego train` first")
    return path.read_text().strip()


def load_policy(data_dir: str | Path, model_id: str | None = None, device: str = "cpu"):
    """(model in eval mode, its TrainConfig, its data snapshot) of a stored artifact."""
    model_id = model_id or latest_model_id(data_dir)
    d = models_dir(data_dir) / model_id
    if not (d / "weights.pt").exists():
        raise FileNotFoundError(f"{d}: no such model artifact (weights.pt missing)")
    cfg = TrainConfig.model_validate_json((d / "config.json").read_text())
    state = torch.load(d / "weights.pt", map_location="cpu", weights_only=True)
    text_dim = state["text_proj.0.weight"].shape[1]
    model = ViLTPolicy(
        cfg, text_dim, state["state_mean"].reshape(-1, 3), float(state["state_std"]), state["delta_scale"]
    )
    model.load_state_dict(state)
    model.to(resolve_device(device)).eval()
    return model, cfg, json.loads((d / "data_snapshot.json").read_text())
