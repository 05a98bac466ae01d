"""Data-parallel training under `torchrun`: process group, per-rank window shards, averaged gradients.

`torchrun --nproc_per_node N -m training.train_cli ...` sets WORLD_SIZE / RANK / LOCAL_RANK (and the
rendezvous address); `init` joins the process group (gloo on the CPU, NCCL on CUDA). Every rank
draws the same global batch of `batch_size x world` windows from one seeded stream of epoch
permutations and keeps its strided slice, so the ranks' windows are disjoint and the union is what
one process with the combined batch would train on. DistributedDataParallel averages gradients; the
per-rank loss is weighted by its share of the visible target joints (`loss_weight`) so the average
of the ranks' gradients is the gradient of the combined batch's masked MSE, not a mean of means.
Only rank 0 writes the artifact.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch


@dataclass(frozen=True)
class DistEnv:
    world: int = 1
    rank: int = 0
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def env_from_os() -> DistEnv:
    """The torchrun environment (world 1, rank 0 outside torchrun)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if not 0 <= rank < max(world, 1):
        raise RuntimeError(f"RANK {rank} is outside WORLD_SIZE {world}")
    return DistEnv(world, rank, int(os.environ.get("LOCAL_RANK", "0")))


def init(env: DistEnv, device_name: str) -> torch.device | None:
    """Join the process group when world > 1; returns the rank's device (None: use `device_name`)."""
    if not env.enabled:
        return None
    import torch.distributed as dist

    cuda = device_name.startswith("cuda") or (device_name == "auto" and torch.cuda.is_available())
    backend = "nccl" if cuda else "gloo"
    if cuda:
        if not torch.cuda.is_available():
            raise RuntimeError(f"device {device_name!r} requested but CUDA is not available")
        device = torch.device(f"cuda:{env.local_rank}")
        torch.cuda.set_device(device)
    else:
        device = torch.device("cpu")
    dist.init_process_group(backend)
    if dist.get_world_size() != env.world or dist.get_rank() != env.rank:
        raise RuntimeError("the process group disagrees with WORLD_SIZE / RANK")
    return device


def teardown(env: DistEnv) -> None:
    """Wait for every rank (rank 0 may still be writing), then leave the process group."""
    if not env.enabled:
        return
    import torch.distributed as dist

    if dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()


def wrap_model(model: torch.nn.Module, env: DistEnv, device: torch.device) -> torch.nn.Module:
    """DistributedDataParallel (which broadcasts rank 0's parameters and averages gradients)."""
    if not env.enabled:
        return model
    from torch.nn.parallel import DistributedDataParallel

    return DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)


def loss_weight(target_mask: torch.Tensor, env: DistEnv) -> float:
    """world x (this rank's visible target joints) / (all ranks'): DDP's mean of the weighted
    per-rank gradients is then the gradient of the combined batch's masked MSE."""
    if not env.enabled:
        return 1.0
    import torch.distributed as dist

    counts = torch.tensor([float(target_mask.sum())], dtype=torch.float64, device=target_mask.device)
    total = counts.clone()
    dist.all_reduce(total)
    return float(env.world * counts / total.clamp_min(1.0))


def global_loss(loss: torch.Tensor, weight: float, env: DistEnv) -> float:
    """The combined batch's loss (mean over ranks of the weighted per-rank losses)."""
    if not env.enabled:
        return float(loss.detach())
    import torch.distributed as dist

    v = (loss.detach().double() * weight).reshape(1)
    dist.all_reduce(v)
    return float(v / env.world)


def broadcast_str(value: str, env: DistEnv) -> str:
    """Rank 0's `value` on every rank (e.g. the model id, so all ranks agree on it)."""
    if not env.enabled:
        return value
    import torch.distributed as dist

    box = [value]
    dist.broadcast_object_list(box, src=0)
    return str(box[0])


class GlobalBatchSampler:
    """Positions into `n` windows: consecutive global batches from seeded epoch permutations.

    Global batch k is the next `per_rank x world` positions of perm(seed, epoch 0), perm(seed,
    epoch 1), ...; rank r keeps positions r, r + world, ... of it (as DistributedSampler strides).
    One process with `per_rank x world` windows per batch draws exactly the union. A global batch
    spanning an epoch boundary may hold a window twice (only when n is not a multiple of it).
    """

    def __init__(self, n: int, per_rank: int, env: DistEnv, seed: int):
        if n <= 0:
            raise ValueError("no windows to sample from")
        self.n, self.per_rank, self.env, self.seed = n, per_rank, env, seed
        self.epoch = 0
        self._pending = np.zeros(0, np.int64)

    def _permutation(self, epoch: int) -> np.ndarray:
        return np.random.default_rng([self.seed, epoch]).permutation(self.n)

    def next(self) -> np.ndarray:
        size = self.per_rank * self.env.world
        while len(self._pending) < size:
            self._pending = np.concatenate([self._pending, self._permutation(self.epoch)])
            self.epoch += 1
        chunk, self._pending = self._pending[:size], self._pending[size:]
        return chunk[self.env.rank :: self.env.world]


def shard_ids(ids: list[str], env: DistEnv) -> list[str]:
    """This rank's contiguous block of the sorted ids (sorted ids follow the warehouse's file
    order, so a rank reads few row groups of the others); blocks differ in size by at most one."""
    ids = sorted(ids)
    n, w, r = len(ids), env.world, env.rank
    return ids[r * n // w : (r + 1) * n // w]


class WindowLog:
    """Per step, the (recording_id, start frame) windows this rank trained on, written as JSON to
    <folder>/windows-rank<r>.json at the end (TrainConfig.debug_windows_dir; off when None)."""

    def __init__(self, env: DistEnv, folder: str | None):
        self.path = Path(folder) / f"windows-rank{env.rank}.json" if folder else None
        self.steps: list[list[list]] = []

    def add(self, recording_ids: list[str], local_starts: np.ndarray) -> None:
        if self.path is not None:
            self.steps.append([[r, int(s)] for r, s in zip(recording_ids, local_starts, strict=True)])

    def write(self) -> None:
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.write_text(json.dumps({"steps": self.steps}))
