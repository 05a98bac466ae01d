"""Known errors injected into a copy of a sample's primitives: what the verification must find.

A bench (bench/primitives.py) and a test use this to measure the scoring's precision and recall
per error kind. Only hand primitives are corrupted (a `person` primitive names no hand to swap).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.records import Primitive
from schemas.sources import Actor

_SWAP = {"left_hand": "right_hand", "right_hand": "left_hand"}


@dataclass(frozen=True)
class InjectedErrors:
    primitives: list[Primitive]  # the corrupted copy, same ids
    wrong_actor: set[str]  # ids whose actor was changed
    shifted: set[str]  # ids whose span was moved


def inject_errors(
    primitives: list[Primitive],
    duration_s: float,
    rng: np.random.Generator,
    *,
    wrong_actor_rate: float = 0.2,
    shift_rate: float = 0.2,
    shift_range_s: tuple[float, float] = (0.5, 1.5),
) -> InjectedErrors:
    """Wrong actor on `wrong_actor_rate` of the hand primitives (left <-> right, both -> one hand),
    the whole span shifted by ±U(shift_range_s) on `shift_rate` of them (kept inside the recording;
    a primitive may get both errors)."""
    out, wrong, shifted = [], set(), set()
    for p in primitives:
        q = p.model_copy()
        if p.actor in ("left_hand", "right_hand", "both_hands"):
            if rng.random() < wrong_actor_rate:
                new = _SWAP.get(p.actor) or ("left_hand" if rng.random() < 0.5 else "right_hand")
                q = q.model_copy(update={"actor": Actor(new)})
                wrong.add(p.primitive_id)
            if rng.random() < shift_rate:
                length = p.t_end - p.t_start
                d = float(rng.uniform(*shift_range_s)) * (1 if rng.random() < 0.5 else -1)
                t0 = float(np.clip(p.t_start + d, 0.0, max(0.0, duration_s - length)))
                if abs(t0 - p.t_start) >= shift_range_s[0]:  # clipping must not undo the shift
                    q.t_start, q.t_end = round(t0, 4), round(t0 + length, 4)
                    shifted.add(p.primitive_id)
        out.append(q)
    return InjectedErrors(out, wrong, shifted)
