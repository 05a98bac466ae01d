"""Train the policy: data -> model -> AdamW + cosine schedule -> an atomic artifact in models/<model_id>/.

The artifact holds weights.pt, config.json (the TrainConfig), data_snapshot.json (row counts,
split hash, the recordings on each side), code_version.json (git sha when available),
train_log.json (loss per step) and prompts.json. On CUDA it autocasts to bfloat16; under
`torchrun` (WORLD_SIZE > 1) it wraps the model in DistributedDataParallel and only rank 0 writes.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import re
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
from training.config import TrainConfig
from training.data import (
    NUM_STATE_JOINTS,
    Batch,
    ResampledStore,
    SplitAssignment,
    assign_split,
    dumps,
    gather,
    load_store,
    snapshot,
)
from training.model import ViLTPolicy, delta_scale_from, masked_distance, masked_mse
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


_SIDE = re.compile(r"\b(left|right)\b", re.IGNORECASE)
_HAND_SWAP = np.r_[NUM_STATE_JOINTS // 2 : NUM_STATE_JOINTS, 0 : NUM_STATE_JOINTS // 2]


def mirror_text(text: str) -> str:
    """The prompt of the mirrored scene: left and right swapped, case kept."""

    def swap(m: re.Match) -> str:
        word = m.group(0)
        other = "right" if word.lower() == "left" else "left"
        return other.capitalize() if word[0].isupper() else other

    return _SIDE.sub(swap, text)


def with_mirrored_prompts(prompts: list[str]) -> tuple[list[str], np.ndarray]:
    """`prompts` plus the mirror images not among them (appended, so indices into `prompts` stay), and
    for each entry the index of its mirror image."""
    table = list(prompts)
    index = {p: i for i, p in enumerate(table)}
    for p in prompts:
        m = mirror_text(p)
        if m not in index:
            index[m] = len(table)
            table.append(m)
    return table, np.asarray([index[mirror_text(p)] for p in table], np.int64)


def mirror_batch(batch: Batch, flip: np.ndarray, mirror_of: np.ndarray) -> Batch:
    """The windows where `flip` (B,) is true as their mirror image: left and right hands swapped,
    camera x negated, the image flipped left-right, the prompt's left/right swapped. The sample
    scenes are left/right symmetric, so this doubles the training data without inventing motion."""
    if not flip.any():
        return batch

    def hands(a: np.ndarray, axis: int, xyz: bool) -> np.ndarray:
        out = np.take(a, _HAND_SWAP, axis=axis)
        if xyz:
            out = out * np.array([-1.0, 1.0, 1.0], out.dtype)
        shape = (-1,) + (1,) * (a.ndim - 1)
        return np.where(flip.reshape(shape), out, a)

    return Batch(
        image=np.where(flip[:, None, None, None], batch.image[..., ::-1], batch.image),
        prompt_id=np.where(flip, mirror_of[batch.prompt_id], batch.prompt_id),
        state=hands(batch.state, 2, True),
        state_visible=hands(batch.state_visible, 1, False),
        base=hands(batch.base, 1, True),
        previous=hands(batch.previous, 1, True),
        target=hands(batch.target, 2, True),
        target_mask=hands(batch.target_mask, 2, False),
        recording=batch.recording,
    )


def encode_prompts(cfg: TrainConfig, prompts: list[str]) -> np.ndarray:
    enc = make_encoder(cfg.text_encoder, cfg.text_dim, Path(cfg.data_dir) / "cache" / "text", cfg.device)
    return enc.encode(prompts)


def _distributed() -> tuple[int, int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return world, int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0"))


def _make_model_id(cfg: TrainConfig, split_hash: str) -> str:
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
    digest = hashlib.sha256(f"{cfg.model_dump_json()}|{split_hash}|{uuid.uuid4()}".encode()).hexdigest()[:8]
    suffix = "" if cfg.ablation == "none" else f"-{cfg.ablation}"  # e.g. vilt-...-no-text
    return f"vilt-{stamp}-{digest}{suffix}"


def training_windows(store: ResampledStore, split: SplitAssignment, cfg: TrainConfig) -> np.ndarray:
    """Start frames of the training windows; `data_fraction` < 1 keeps a seeded subset (the paper's
    0.1 %), at least one window."""
    starts = store.window_starts(split.train, min_future=1)
    if cfg.data_fraction < 1 and len(starts):
        keep = max(1, int(round(cfg.data_fraction * len(starts))))
        pick = np.random.default_rng(cfg.seed + 7).choice(len(starts), keep, replace=False)
        starts = starts[np.sort(pick)]
    return starts


def output_scale(store: ResampledStore, starts: np.ndarray, cfg: TrainConfig, max_windows: int = 20000):
    """(T, 42) per-step, per-joint typical motion of the training windows (ViLTPolicy.delta_scale)."""
    if len(starts) > max_windows:
        starts = np.sort(np.random.default_rng(cfg.seed + 11).choice(starts, max_windows, replace=False))
    b = gather(store, starts, cfg.horizon, cfg.state_history)
    return delta_scale_from(
        torch.from_numpy(b.target), torch.from_numpy(b.base), torch.from_numpy(b.target_mask)
    )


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
    loss_scale: torch.Tensor | None = None,
    loss_kind: str = "mse",
) -> torch.Tensor:
    """One optimizer step on a batch already on the device (bfloat16 autocast when `use_amp`);
    returns the loss: masked MSE, or with loss_kind "distance" the masked Euclidean error (per step
    and joint over `loss_scale` when given). `train` runs exactly this;
    bench/train.py times it."""
    device_type = b["state"].device.type
    with torch.autocast(device_type=device_type, dtype=torch.bfloat16, enabled=use_amp):
        pred = net(b["image"], text_table[b["prompt_id"]], b["state"], b["state_visible"])
    if loss_kind == "distance":
        loss = masked_distance(pred.float(), b["target"], b["target_mask"], loss_scale)
    else:
        loss = masked_mse(pred.float(), b["target"], b["target_mask"], loss_scale)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), grad_clip)
    opt.step()
    return loss


def train(cfg: TrainConfig, log: Callable[[str], None] | None = None) -> TrainResult:
    """Train one policy per `cfg` and write its artifact; returns where it went and the loss curve."""
    log = log or (lambda _msg: None)
    start = time.perf_counter()
    cpu_start = time.process_time()  # CPU seconds: a budget that a shared machine's load does not skew
    world, rank, local_rank = _distributed()
    if world > 1:
        import torch.distributed as dist

        backend = "nccl" if cfg.device.startswith("cuda") else "gloo"
        dist.init_process_group(backend)
        device = torch.device(f"cuda:{local_rank}") if backend == "nccl" else torch.device("cpu")
        if device.type == "cuda":
            torch.cuda.set_device(device)
    else:
        device = resolve_device(cfg.device)
    if cfg.num_threads and device.type == "cpu":
        torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed + 1000 * rank)

    store, split, fill = prepare_data(cfg)
    prompt_table, mirror_of = with_mirrored_prompts(store.prompts)
    text_table = torch.from_numpy(encode_prompts(cfg, prompt_table)).to(device)
    starts = training_windows(store, split, cfg)
    if len(starts) == 0:
        raise ValueError(f"{cfg.data_dir}: the training recordings have no window with a future frame")
    train_vis = store.visible[np.isin(store.frame_rec, split.train)]
    train_j = store.joints[np.isin(store.frame_rec, split.train)][train_vis]
    state_std = float(train_j.std()) if len(train_j) else 0.1
    log(
        f"{len(split.train)} train / {len(split.heldout)} held-out recordings, {len(starts)} train windows, "
        f"{len(store.prompts)} prompts, device {device}"
    )

    scale = output_scale(store, starts, cfg)
    model = ViLTPolicy(cfg, text_table.shape[1], torch.from_numpy(fill), state_std, scale).to(device)
    loss_scale = model.delta_scale if cfg.loss != "meters" else None
    loss_kind = "distance" if cfg.loss == "distance" else "mse"
    # Weights saved: an exponential moving average of the trained ones (when ema_decay > 0).
    ema = copy.deepcopy(model).eval() if cfg.ema_decay > 0 else None
    net: torch.nn.Module = model
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    opt = make_optimizer(model, cfg)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, cfg.warmup_steps, cfg.steps))
    use_amp = cfg.amp and device.type == "cuda"
    losses: list[float] = []
    model.train()
    for step in range(cfg.steps):
        batch = gather(store, rng.choice(starts, cfg.batch_size), cfg.horizon, cfg.state_history)
        if cfg.ablation == "shuffled-text":  # each window gets the prompt of another, random window
            batch.prompt_id = store.prompt_id[rng.choice(starts, cfg.batch_size)].astype(np.int64)
        if cfg.mirror_augment:
            batch = mirror_batch(batch, rng.random(cfg.batch_size) < 0.5, mirror_of)
        b = batch.to_torch(device, non_blocking=device.type == "cuda")
        loss = train_step(
            net,
            opt,
            b,
            text_table,
            grad_clip=cfg.grad_clip,
            use_amp=use_amp,
            loss_scale=loss_scale,
            loss_kind=loss_kind,
        )
        sched.step()
        if ema is not None:
            with torch.no_grad():
                for p_ema, p in zip(ema.parameters(), model.parameters(), strict=True):
                    p_ema.lerp_(p, 1.0 - cfg.ema_decay)
        losses.append(float(loss.detach()))
        if step % cfg.log_every == 0 or step == cfg.steps - 1:
            log(f"step {step:5d}  loss {losses[-1]:.6f}  lr {sched.get_last_lr()[0]:.2e}")

    snap = snapshot(store, split)
    model_id = _make_model_id(cfg, split.hash)
    out = models_dir(cfg.data_dir) / model_id
    if rank == 0:
        kept = ema if ema is not None else model
        save_artifact(
            out,
            kept,
            cfg,
            snap,
            store.prompts,
            losses,
            time.perf_counter() - start,
            cpu_seconds=time.process_time() - cpu_start,
        )
    if world > 1:
        import torch.distributed as dist

        dist.barrier()
        dist.destroy_process_group()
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
