"""The tiny policy the training tests train (seconds on a CPU)."""

from __future__ import annotations

TINY_MODEL = dict(
    d_model=32, num_heads=2, num_layers=1, image_size=32, patch_size=16, eval_horizons=[8, 16], text_dim=32,
    warmup_steps=5, log_every=1000, state_history=3,
    mirror_augment=False,  # doubles the data, so a few dozen steps learn less: off for short test runs
)  # fmt: skip
