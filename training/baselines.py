"""Non-learned baselines the policy must beat, on the same filled current state the policy sees."""

from __future__ import annotations

import numpy as np

BASELINE_CONSTANT_POSITION = "baseline_constant_position"
BASELINE_CONSTANT_VELOCITY = "baseline_constant_velocity"
BASELINES = (BASELINE_CONSTANT_POSITION, BASELINE_CONSTANT_VELOCITY)


def constant_position(current: np.ndarray, horizon: int) -> np.ndarray:
    """(B, J, 3) q_t -> (B, T, J, 3): every future step equals q_t."""
    return np.repeat(np.asarray(current, np.float32)[:, None], horizon, axis=1)


def constant_velocity(current: np.ndarray, previous: np.ndarray, horizon: int) -> np.ndarray:
    """q_{t+k} = q_t + k (q_t - q_{t-1}), one step being one resampled frame."""
    cur = np.asarray(current, np.float32)
    vel = cur - np.asarray(previous, np.float32)
    k = np.arange(1, horizon + 1, dtype=np.float32)[None, :, None, None]
    return cur[:, None] + k * vel[:, None]


def predict_baseline(name: str, current: np.ndarray, previous: np.ndarray, horizon: int) -> np.ndarray:
    if name == BASELINE_CONSTANT_POSITION:
        return constant_position(current, horizon)
    if name == BASELINE_CONSTANT_VELOCITY:
        return constant_velocity(current, previous, horizon)
    raise ValueError(f"unknown baseline {name!r}; expected one of {BASELINES}")
