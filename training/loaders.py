"""The training loop's data behind one interface: the in-memory store or the streaming loader.

Both give this rank's batches (each rank a disjoint share of the global batch), the input fill,
the state scale, the prompt vocabulary and the data snapshot stored with the artifact.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from training.config import TrainConfig
from training.data import Batch, ResampledStore, SplitAssignment, gather, snapshot
from training.distributed import DistEnv, GlobalBatchSampler


class TrainData(Protocol):
    prompts: list[str]
    fill: np.ndarray
    state_std: float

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
        self.starts = store.window_starts(split.train, min_future=1)
        if len(self.starts) == 0:
            raise ValueError(f"{cfg.data_dir}: the training recordings have no window with a future frame")
        on_train = np.isin(store.frame_rec, split.train)
        train_j = store.joints[on_train][store.visible[on_train]]
        self.state_std = float(train_j.std()) if len(train_j) else 0.1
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
