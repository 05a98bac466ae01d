"""The training loop's data behind one interface: the in-memory store or the streaming loader.

Both give this rank's batches (each rank a disjoint share of the global batch), the input fill,
the state scale, the per-step/joint output scale (ViLTPolicy.delta_scale), the prompt vocabulary
(prompts look ahead `prompt_lookahead_s` to the next primitive in both), the training windows per
prompt (for the shuffled-text ablation) and the data snapshot stored with the artifact. The
per-batch augmentation (mirror, shuffled text) is applied on top by training/augment.py, the same
for both. Only the memory loader trains on a fraction of the windows (`data_fraction` < 1).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import torch

from training.config import TrainConfig
from training.data import Batch, ResampledStore, SplitAssignment, gather, snapshot
from training.distributed import DistEnv, GlobalBatchSampler
from training.model import delta_scale_from


class TrainData(Protocol):
    prompts: list[str]
    fill: np.ndarray
    state_std: float
    delta_scale: torch.Tensor  # (T, 42) per-step, per-joint typical motion of the training windows
    prompt_windows: np.ndarray  # (len(prompts),) training windows per prompt

    def next_batch(self) -> tuple[Batch, list[str], np.ndarray]:
        """(batch, recording id per window, start frame within its recording)."""
        ...

    def describe(self) -> str: ...

    def snapshot(self) -> dict: ...


class MemoryLoader:
    """Windows of the resampled in-memory store; global batches from `GlobalBatchSampler`."""

    def __init__(
        self,
        store: ResampledStore,
        split: SplitAssignment,
        fill: np.ndarray,
        cfg: TrainConfig,
        env: DistEnv | None = None,
    ):
        self.store, self.split, self.fill, self.cfg = store, split, fill, cfg
        self.env = env or DistEnv()
        self.prompts = store.prompts
        self.starts = training_windows(store, split, cfg)
        if len(self.starts) == 0:
            raise ValueError(f"{cfg.data_dir}: the training recordings have no window with a future frame")
        on_train = np.isin(store.frame_rec, split.train)
        train_j = store.joints[on_train][store.visible[on_train]]
        self.state_std = float(train_j.std()) if len(train_j) else 0.1
        self.delta_scale = output_scale(store, self.starts, cfg)  # same on every rank (seeded, no rank)
        self.prompt_windows = np.bincount(store.prompt_id[self.starts], minlength=len(self.prompts))
        self.sampler = GlobalBatchSampler(len(self.starts), cfg.batch_size, self.env, cfg.seed)

    def next_batch(self) -> tuple[Batch, list[str], np.ndarray]:
        starts = self.starts[self.sampler.next()]
        batch = gather(self.store, starts, self.cfg.horizon, self.cfg.state_history)
        ids = [self.store.recording_ids[r] for r in batch.recording]
        return batch, ids, starts - self.store.rec_start[batch.recording]

    def describe(self) -> str:
        return (
            f"{len(self.split.train)} train / {len(self.split.heldout)} held-out recordings, "
            f"{len(self.starts)} train windows, {len(self.prompts)} prompts"
        )

    def snapshot(self) -> dict:
        return snapshot(self.store, self.split)


def training_windows(store: ResampledStore, split: SplitAssignment, cfg: TrainConfig) -> np.ndarray:
    """Start frames of the training windows; `data_fraction` < 1 keeps a seeded subset (the paper's
    0.1 %), at least one window."""
    starts = store.window_starts(split.train, min_future=1)
    if cfg.data_fraction < 1 and len(starts):
        keep = max(1, int(round(cfg.data_fraction * len(starts))))
        pick = np.random.default_rng(cfg.seed + 7).choice(len(starts), keep, replace=False)
        starts = starts[np.sort(pick)]
    return starts


def output_scale(
    store: ResampledStore, starts: np.ndarray, cfg: TrainConfig, max_windows: int = 20000
) -> torch.Tensor:
    """(T, 42) per-step, per-joint typical motion of the training windows (ViLTPolicy.delta_scale)."""
    if len(starts) > max_windows:
        starts = np.sort(np.random.default_rng(cfg.seed + 11).choice(starts, max_windows, replace=False))
    b = gather(store, starts, cfg.horizon, cfg.state_history)
    return delta_scale_from(
        torch.from_numpy(b.target), torch.from_numpy(b.base), torch.from_numpy(b.target_mask)
    )
