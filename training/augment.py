"""Per-batch changes to the training windows, the same for every loader (training/loaders.py):
the mirror image of a window (hands swapped, x negated, image flipped, left/right swapped in the
prompt) and the shuffled-text ablation (each window gets the prompt of another training window).

Random draws are made for the whole global batch from a generator seeded by (seed, step) and each
rank keeps its strided share (positions rank, rank + world, ...; as the batch sampler deals
windows), so a `torchrun` run flips and swaps exactly what one process with the combined batch
does (tests/test_training_distributed.py).
"""

from __future__ import annotations

import re

import numpy as np

from training.config import TrainConfig
from training.data import NUM_STATE_JOINTS, Batch
from training.distributed import DistEnv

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


class BatchAugment:
    """Shuffled-text prompt swap (ablation "shuffled-text") and mirror augmentation (`mirror_augment`)
    of this rank's batch at a step. `prompt_windows` (P,): training windows per prompt of the
    loader's vocabulary (a swapped prompt is drawn as a random training window's prompt);
    `mirror_of`: from `with_mirrored_prompts` of that vocabulary."""

    def __init__(self, cfg: TrainConfig, env: DistEnv, prompt_windows: np.ndarray, mirror_of: np.ndarray):
        self.cfg, self.env, self.mirror_of = cfg, env, mirror_of
        total = float(prompt_windows.sum())
        if cfg.ablation == "shuffled-text" and total <= 0:
            raise ValueError(f"{cfg.data_dir}: shuffled-text needs training windows with prompts")
        self.prompt_p = prompt_windows / total if total > 0 else None

    def __call__(self, batch: Batch, step: int) -> Batch:
        n = len(batch.prompt_id)
        global_n = max(self.cfg.batch_size, n) * self.env.world
        rng = np.random.default_rng([self.cfg.seed, step, 23])
        # Both draws always happen, so switching one off does not change the other's windows.
        swap = (
            rng.choice(len(self.prompt_p), global_n, p=self.prompt_p) if self.prompt_p is not None else None
        )
        flip = rng.random(global_n) < 0.5
        mine = slice(self.env.rank, None, self.env.world)
        if self.cfg.ablation == "shuffled-text" and swap is not None:
            batch.prompt_id = swap[mine][:n].astype(np.int64)
        if self.cfg.mirror_augment:
            batch = mirror_batch(batch, flip[mine][:n], self.mirror_of)
        return batch
