"""What an export holds: episodes (one per selected clip, or one per recording) read from the warehouse.

The selection itself (which clips match --task/--actor/--text/--source, and which of them the key
may see) is the caller's: the CLI asks the API's clip index (api/index.py through api/client.py),
so exports filter and gate exactly like GET /v1/clips. This module gets the chosen clips as plain
values and reads their recordings, frames and primitives from the warehouse's Parquet.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Protocol

import numpy as np
import pyarrow as pa

from openego_assets import shards, warehouse
from openego_assets.recording import HandFrames
from schemas.records import Primitive, Recording
from schemas.tables import HAND_FRAMES

EpisodeMode = Literal["clip", "recording"]


class ClipLike(Protocol):
    """A selected clip (api.index.ClipRow has these fields)."""

    @property
    def clip_id(self) -> str: ...
    @property
    def recording_id(self) -> str: ...
    @property
    def source(self) -> str: ...
    @property
    def label(self) -> str: ...
    @property
    def t_start(self) -> float: ...
    @property
    def t_end(self) -> float: ...


class ExportError(ValueError):
    """The selection cannot be exported as asked (nothing selected, mixed frame rates, ...)."""


@dataclass
class Episode:
    """One episode: a clip's span of its recording, or a whole recording."""

    episode_id: str  # the clip id, or the recording id
    recording: Recording
    frames: HandFrames  # the episode's frames only, in time order
    frame_index: np.ndarray  # (T,) the recording's own frame indices
    primitives: list[Primitive] = field(default_factory=list)  # those overlapping the episode
    label: str | None = None  # the clip's primitive label (clip episodes)

    @property
    def source(self) -> str:
        return self.recording.source

    def task_at(self) -> list[str]:
        """The language of each frame: the clip's label, else the primitive under the frame, else
        the recording's task (else its id)."""
        default = self.recording.task or self.recording.recording_id
        if self.label is not None:
            return [self.label] * len(self.frames)
        out = [default] * len(self.frames)
        for p in sorted(self.primitives, key=lambda p: p.t_start):
            for i in np.flatnonzero((self.frames.t_s >= p.t_start) & (self.frames.t_s <= p.t_end)):
                out[int(i)] = p.label
        return out


def _hand_frames(data_dir: str | Path, source: str, recording_ids: Sequence[str]) -> pa.Table:
    """The rows of `recording_ids`, read from their shards' files only (local or s3://)."""
    wanted = sorted(set(recording_ids))
    by_shard: dict[int, list[str]] = {}
    for rid in wanted:
        by_shard.setdefault(shards.recording_shard(rid), []).append(rid)
    parts = [
        warehouse.read_parquet(f, schema=HAND_FRAMES, filters=[("recording_id", "in", rids)])
        for k, rids in sorted(by_shard.items())
        for f in warehouse.table_files(data_dir, "hand_frames", source, k)
    ]
    return pa.concat_tables(parts).combine_chunks() if parts else HAND_FRAMES.empty_table()


def _frames_of(table: pa.Table) -> tuple[HandFrames, np.ndarray]:
    order = np.argsort(table.column("frame_index").to_numpy(), kind="stable")
    table = table.take(pa.array(order)).combine_chunks() if len(table) else table
    return warehouse.hand_frames_from_arrow(table), table.column("frame_index").to_numpy().astype(np.int64)


def _slice(frames: HandFrames, index: np.ndarray, mask: np.ndarray) -> tuple[HandFrames, np.ndarray]:
    def cut(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else a[mask]

    return (
        HandFrames(
            t_s=frames.t_s[mask],
            left_joints=frames.left_joints[mask],
            right_joints=frames.right_joints[mask],
            left_visible=frames.left_visible[mask],
            right_visible=frames.right_visible[mask],
            source_ts_ns=cut(frames.source_ts_ns),
            left_confidence=cut(frames.left_confidence),
            right_confidence=cut(frames.right_confidence),
        ),
        index[mask],
    )


def load_episodes(
    data_dir: str | Path, clips: Iterable[ClipLike], mode: EpisodeMode = "clip"
) -> list[Episode]:
    """The episodes of the selected clips, in selection order (recordings in first-seen order)."""
    if mode not in ("clip", "recording"):
        raise ExportError(f"episode mode must be 'clip' or 'recording', not {mode!r}")
    chosen = list(clips)
    if not chosen:
        raise ExportError("no clip matches the selection (or none of the matches is visible to this grant)")
    by_source: dict[str, list[str]] = {}
    for rid, src in dict.fromkeys((c.recording_id, c.source) for c in chosen):
        by_source.setdefault(src, []).append(rid)
    recordings: dict[str, Recording] = {}
    frames: dict[str, tuple[HandFrames, np.ndarray]] = {}
    primitives: dict[str, list[Primitive]] = {}
    for source, ids in by_source.items():
        wanted = set(ids)
        rec_rows = warehouse.read_table(data_dir, "recordings", [source]).to_pylist()
        recordings.update(
            {r["recording_id"]: Recording(**r) for r in rec_rows if r["recording_id"] in wanted}
        )
        for r in warehouse.read_table(data_dir, "primitives", [source]).to_pylist():
            if r["recording_id"] in wanted:
                primitives.setdefault(r["recording_id"], []).append(Primitive(**r))
        table = _hand_frames(data_dir, source, ids)
        rid_col = table.column("recording_id").to_numpy(zero_copy_only=False)
        for rid in ids:
            rows = np.flatnonzero(rid_col == rid)
            frames[rid] = _frames_of(table.take(pa.array(rows)))
    missing = [rid for ids in by_source.values() for rid in ids if rid not in recordings]
    if missing:
        raise ExportError(f"selected clips name recordings the warehouse does not hold: {missing[:5]}")
    episodes: list[Episode] = []
    if mode == "recording":
        for rid in dict.fromkeys(c.recording_id for c in chosen):
            f, idx = frames[rid]
            episodes.append(Episode(rid, recordings[rid], f, idx, primitives.get(rid, [])))
    else:
        for c in chosen:
            f, idx = frames[c.recording_id]
            # The same span the API serves for a clip: t_start <= t_s <= t_end.
            f2, idx2 = _slice(f, idx, (f.t_s >= c.t_start) & (f.t_s <= c.t_end))
            prims = [
                p for p in primitives.get(c.recording_id, []) if p.t_end >= c.t_start and p.t_start <= c.t_end
            ]
            episodes.append(Episode(c.clip_id, recordings[c.recording_id], f2, idx2, prims, c.label))
    empty = [e.episode_id for e in episodes if len(e.frames) == 0]
    if empty:
        raise ExportError(f"episodes without frames in the warehouse: {empty[:5]}")
    return episodes
