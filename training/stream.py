"""Streaming training windows from the warehouse's hand_frames Parquet files, in bounded memory.

The in-memory loader (`data.load_store`) resamples and concatenates every recording; this one
holds at most `buffer_recordings` resampled recordings (plus one Parquet record batch) at a time:

1. A statistics pass streams every recording once (joints only, no video) for what needs the
   whole training side: the input fill (mean visible position per joint), the state scale, the
   output scale (per-step, per-joint RMS motion of every training window: ViLTPolicy.delta_scale;
   a window whose q_t joint was not yet seen in its recording is left out of that joint's RMS,
   where the memory loader compares with the input fill), the prompt vocabulary (looking ahead
   `prompt_lookahead_s`, as the memory loader) and training windows per prompt (shuffled-text
   ablation), which recordings have >= 2 frames (for the split hash and snapshot). It goes shard
   by shard and keeps each shard's per-recording sums in `<data-dir>/cache/train_stats/`, keyed
   by the signatures of the shard's files (hand_frames, recordings, primitives, tasks) and the
   settings it depends on: after an incremental ingest only the shards that changed are read
   again; the split decides only which cached recordings are summed.
2. Batches: the rank's training recordings are read unit by unit (runs of row groups that no
   recording crosses, found from the row-group statistics of recording_id, in a seeded order per
   epoch), a recording at a time; each is resampled with the same `data.resample_recording` the
   in-memory store uses and joins a shuffle buffer of about K recordings and F frames
   (`stream_buffer_recordings`, `stream_buffer_frames`; in blocks of K/8); a batch draws
   windows uniformly without replacement from the buffer's remaining windows; a block leaves the
   buffer when all its windows were drawn. Every window of every training recording is drawn once
   per epoch. The recordings and primitives tables (metadata, not frames) are held whole.
   Mirror augmentation and the shuffled-text ablation apply per batch (training/augment.py), as
   for the memory loader; `data_fraction` < 1 is not supported here (an error).

Every rank runs the statistics pass over all recordings (so all agree on the fill, the scale and
the vocabulary without communicating); it costs one read of the joints, no video.

Files: every `*.parquet` under warehouse/hand_frames/ below a `source=<id>` folder (any depth, so
`source=<id>/part-*.parquet` and `source=<id>/shard=<k>/part-*.parquet` both work). The writers
keep one recording's rows contiguous and sorted; a recording whose rows come back non-contiguous
is an error naming the file. Ranks own disjoint blocks of the sorted training recording ids
(`distributed.shard_ids`) and skip row groups holding none of theirs.
"""

from __future__ import annotations

import bisect
import hashlib
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import torch

from openego_assets import warehouse
from openego_assets.atomic import atomic_path
from openego_assets.errors import ReaderError
from openego_assets.tasks import read_task_texts
from training.config import TrainConfig
from training.data import (
    Batch,
    ResampledStore,
    SplitAssignment,
    VideoFrameCache,
    assign_split_ids,
    forward_fill,
    gather,
    hand_arrays,
    resample_by_time,
    resample_recording,
)
from training.data import (
    _prompts_for as prompts_for,
)
from training.distributed import DistEnv, shard_ids
from training.model import delta_scale_from_sums

_COLUMNS = [
    "recording_id",
    "frame_index",
    "t_s",
    "left_joints",
    "right_joints",
    "left_visible",
    "right_visible",
]
_READ_BATCH_ROWS = 8192
_DEFAULT_FILL = np.array([0.0, 0.1, 0.45])  # as data.ResampledStore.fill_value


def hand_frame_files(data_dir: str | Path, sources: list[str] | None = None) -> list[tuple[str, Path]]:
    """(source, file) of every hand_frames part file (every shard; local paths or s3:// URLs),
    sorted by path."""
    out = []
    for f in warehouse.table_files(data_dir, "hand_frames"):
        src, _ = _partition_of(f)
        if src is None:
            raise ReaderError(str(f), "hand_frames file outside a source=<id> folder")
        if sources is None or src in sources:
            out.append((src, f))
    return out


@dataclass(frozen=True)
class ReadUnit:
    """Row groups of one file that no recording crosses out of; [first_id, last_id] by statistics."""

    path: Path
    row_groups: tuple[int, ...]
    first_id: str | None  # None: no statistics, the unit may hold any id
    last_id: str | None

    def may_hold(self, wanted_sorted: list[str]) -> bool:
        if self.first_id is None or self.last_id is None:
            return True
        i = bisect.bisect_left(wanted_sorted, self.first_id)
        return i < len(wanted_sorted) and wanted_sorted[i] <= self.last_id


def read_units(path: Path) -> list[ReadUnit]:
    """Split a file into runs of row groups, merging neighbours that share a boundary recording."""
    meta = warehouse.parquet_file(path).metadata
    col = meta.schema.to_arrow_schema().get_field_index("recording_id")
    units: list[list] = []  # [row groups, first, last]
    for g in range(meta.num_row_groups):
        if meta.row_group(g).num_rows == 0:
            continue
        st = meta.row_group(g).column(col).statistics
        if st is None or not st.has_min_max:
            return [ReadUnit(path, tuple(range(meta.num_row_groups)), None, None)]
        lo, hi = str(st.min), str(st.max)
        if units and units[-1][2] >= lo:  # the previous row group ends inside (or after) this one
            units[-1][0].append(g)
            units[-1][2] = max(units[-1][2], hi)
        else:
            units.append([[g], lo, hi])
    return [ReadUnit(path, tuple(gs), lo, hi) for gs, lo, hi in units]


def iter_recording_rows(
    units: list[ReadUnit], wanted: set[str], seen: set[str] | None = None
) -> Iterator[tuple[str, pa.Table]]:
    """(recording_id, its rows sorted by frame_index) for each wanted recording in `units`, in order.

    Holds one record batch plus the rows of the current recording. `seen`: ids already yielded
    (a recording that comes back is not contiguous: an error)."""
    seen = set() if seen is None else seen
    wanted_sorted = sorted(wanted)
    for unit in units:
        if not unit.may_hold(wanted_sorted):
            continue
        current: str | None = None
        pieces: list[pa.Table] = []
        pf = warehouse.parquet_file(unit.path, read_dictionary=["recording_id"])  # ids as small ints
        for rb in pf.iter_batches(
            batch_size=_READ_BATCH_ROWS, row_groups=list(unit.row_groups), columns=_COLUMNS
        ):
            col = rb.column(0)
            if not isinstance(col, pa.DictionaryArray):
                col = pc.dictionary_encode(col)
            codes = col.indices.to_numpy(zero_copy_only=False)
            cuts = np.flatnonzero(codes[1:] != codes[:-1]) + 1
            bounds = [0, *cuts.tolist(), len(codes)]
            table = pa.Table.from_batches([rb]).drop_columns(["recording_id"])
            for a, b in zip(bounds[:-1], bounds[1:], strict=True):
                rid = str(col.dictionary[int(codes[a])])
                if rid != current:
                    if current is not None and pieces:
                        yield current, _sorted_rows(pieces)
                    pieces = []
                    current = rid
                    if rid in wanted:
                        if rid in seen:
                            raise ReaderError(str(unit.path), f"rows of recording {rid!r} are not contiguous")
                        seen.add(rid)
                if rid in wanted:
                    pieces.append(table.slice(a, b - a))
        if current is not None and pieces:
            yield current, _sorted_rows(pieces)


STATS_CACHE_FORMAT = 1


def _partition_of(path: str | Path) -> tuple[str | None, str | None]:
    """(source, shard folder name such as `017`) of a part file from its `source=`/`shard=` folders."""
    parts = str(path).split("/")
    src = next((p.split("=", 1)[1] for p in parts if p.startswith("source=")), None)
    return src, next((p.split("=", 1)[1] for p in parts if p.startswith("shard=")), None)


def _units_by_shard(units: list[ReadUnit]) -> list[tuple[tuple[str, str], list[ReadUnit]]]:
    """Units grouped by (source, shard folder name, or `all` for a source without shard folders),
    sorted by that key; within a group in file order."""
    groups: dict[tuple[str, str], list[ReadUnit]] = {}
    for u in units:
        src, shard = _partition_of(u.path)
        groups.setdefault((src or "", shard or "all"), []).append(u)
    return sorted(groups.items())


# The per-recording arrays of a shard's statistics (beside "rids", "labels", "window_labels").
_STATS_ARRAYS = ("frames", "d2_sum", "d2_cnt", "tot", "cnt", "s1", "s2", "n_vis")


def _save_stats(path: Path, key: str, per: dict) -> None:
    meta = {"key": key, "rids": per["rids"], "labels": per["labels"], "window_labels": per["window_labels"]}
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, meta=np.asarray(json.dumps(meta)), **{k: per[k] for k in _STATS_ARRAYS})


def _load_stats(path: Path, key: str) -> dict | None:
    """The cached per-recording sums of a shard, or None when absent, stale or unreadable (then
    they are computed again and the file replaced)."""
    try:
        with np.load(path) as z:
            meta = json.loads(str(z["meta"]))
            if meta.get("key") != key:
                return None
            return {
                "rids": meta["rids"],
                "labels": meta["labels"],
                "window_labels": meta["window_labels"],
                **{k: z[k] for k in _STATS_ARRAYS},
            }
    except (OSError, ValueError, KeyError):
        return None


def _motion_sums(joints: np.ndarray, vis: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """(T, 42) sum of |q_{s+k} - q_s|^2 / 3 over one recording's windows s (visible targets, q_s
    forward-filled within the recording; a joint not yet seen is left out) and their number."""
    n = len(joints)
    nan = np.full((joints.shape[1], 3), np.nan, np.float32)
    base = forward_fill(joints, vis, np.zeros(n, np.int64), nan)[: n - 1]  # windows: every frame but the last
    fut = np.arange(n - 1)[:, None] + np.arange(1, horizon + 1)
    inside = fut < n
    fut = np.minimum(fut, n - 1)
    m = vis[fut] & inside[..., None] & np.isfinite(base[:, None, :, 0])
    d2 = ((joints[fut] - base[:, None]) ** 2).sum(-1) / 3.0
    d2 = np.where(m, d2, 0.0)
    return d2.sum(0, dtype=np.float64), m.sum(0).astype(np.float64)


def _sorted_rows(pieces: list[pa.Table]) -> pa.Table:
    t = pa.concat_tables(pieces)
    fi = t.column("frame_index").to_numpy()
    if len(fi) > 1 and not (np.diff(fi) > 0).all():
        t = t.take(pc.sort_indices(t, [("frame_index", "ascending")]))
    return t


@dataclass
class StreamStats:
    """What the statistics pass found (identical on every rank: it reads every recording)."""

    kept_ids: list[str]  # recordings with >= 2 resampled frames, sorted (as load_store's store)
    split: SplitAssignment  # indices into kept_ids
    fill: np.ndarray  # (42, 3) float32
    state_std: float
    delta_scale: torch.Tensor  # (T, 42)
    prompts: list[str]
    prompt_windows: np.ndarray  # (len(prompts),) training windows per prompt
    resampled_frames: int
    train_windows: int
    row_counts: dict[str, int]


class StreamLoader:
    """Batches of training windows for one rank, streamed from the warehouse (see the module doc)."""

    def __init__(
        self,
        cfg: TrainConfig,
        env: DistEnv | None = None,
        *,
        buffer_recordings: int | None = None,
        buffer_frames: int | None = None,
    ):
        if cfg.data_fraction < 1:
            raise ValueError(
                "loader 'stream' trains on every window: data_fraction < 1 needs loader 'memory'"
            )
        self.cfg = cfg
        self.env = env or DistEnv()
        self.buffer_recordings = buffer_recordings or cfg.stream_buffer_recordings
        self.buffer_frames = buffer_frames or cfg.stream_buffer_frames
        self.data_dir = cfg.data_dir
        recs = warehouse.read_table(cfg.data_dir, "recordings", cfg.sources).to_pylist()
        task_texts = read_task_texts(cfg.data_dir, cfg.sources)  # prompts use the normalized task
        self.recordings = {
            r["recording_id"]: {**r, "task": task_texts.get(r["recording_id"]) or r.get("task")} for r in recs
        }
        self.primitives: dict[str, list[dict]] = {}
        for p in warehouse.read_table(cfg.data_dir, "primitives", cfg.sources).to_pylist():
            self.primitives.setdefault(p["recording_id"], []).append(p)
        self.files = hand_frame_files(cfg.data_dir, cfg.sources)
        self.units = [u for _, f in self.files for u in read_units(f)]
        self.video_cache = (
            VideoFrameCache(Path(cfg.data_dir) / "cache", cfg.image_size) if cfg.image_input else None
        )
        self.stats = self._statistics(len(recs))
        self.prompts = self.stats.prompts
        self.fill = self.stats.fill
        self.state_std = self.stats.state_std
        self.delta_scale = self.stats.delta_scale
        self.prompt_windows = self.stats.prompt_windows
        self._lookup = {p: i for i, p in enumerate(self.prompts)}
        train_ids = [self.stats.kept_ids[i] for i in self.stats.split.train]
        self.rank_ids = shard_ids(train_ids, self.env)
        self._index = {rid: i for i, rid in enumerate(self.stats.kept_ids)}
        self._rng = np.random.default_rng([cfg.seed, self.env.rank, 7])
        self._batches: Iterator[tuple[Batch, list[str], np.ndarray]] | None = None
        self.max_buffered = 0  # most recordings held at once (tests and the bench check the bound)
        self.max_buffered_frames = 0  # most resampled frames held at once

    # --- statistics pass ---------------------------------------------------------------------

    def _statistics(self, n_recordings: int) -> StreamStats:
        split_rows = warehouse.read_table(self.data_dir, "splits").to_pylist()
        if not split_rows:
            raise ValueError(f"{self.data_dir}: the splits table is empty; materialize `splits` first")
        train_side = {r["recording_id"] for r in split_rows if r["split"] == "train"}
        tot = np.zeros((2 * 21, 3))
        cnt = np.zeros(2 * 21)
        s1 = s2 = 0.0
        n_vis = 0
        kept: list[str] = []
        prompts: set[str] = set()
        prompt_windows: dict[str, int] = {}
        frames = windows = 0
        cfg = self.cfg
        d2_sum = np.zeros((cfg.horizon, 2 * 21))
        d2_cnt = np.zeros((cfg.horizon, 2 * 21))
        seen: set[str] = set()
        self.stats_shards_computed = self.stats_shards_cached = 0
        # Shard by shard: each shard's per-recording sums come from its cache when none of its
        # files changed (training after an incremental ingest re-reads only the changed shards);
        # the split only decides which recordings are added, so a new split reuses every cache.
        for group, units in _units_by_shard(self.units):
            per = self._shard_stats(group, units, seen)
            for i, rid in enumerate(per["rids"]):
                kept.append(rid)
                frames += int(per["frames"][i])
                labels = per["labels"][i]
                prompts.update(labels)
                if rid in train_side:
                    windows += int(per["frames"][i]) - 1
                    for label, n in per["window_labels"][i].items():
                        prompt_windows[label] = prompt_windows.get(label, 0) + n
                    d2_sum += per["d2_sum"][i]
                    d2_cnt += per["d2_cnt"][i]
                    tot += per["tot"][i]
                    cnt += per["cnt"][i]
                    s1 += float(per["s1"][i])
                    s2 += float(per["s2"][i])
                    n_vis += int(per["n_vis"][i])
        if not kept:
            raise ValueError(f"{self.data_dir}: the warehouse has no recording with hand frames to train on")
        kept.sort()
        split = assign_split_ids(kept, self.data_dir)
        if len(split.train) == 0:
            raise ValueError(f"{self.data_dir}: no training recordings in the splits table")
        fill = np.where(cnt[:, None] > 0, tot / np.maximum(cnt, 1)[:, None], _DEFAULT_FILL).astype(np.float32)
        std = float(np.sqrt(max(s2 / n_vis - (s1 / n_vis) ** 2, 0.0))) if n_vis else 0.1
        hf_rows = sum(warehouse.parquet_file(f).metadata.num_rows for _, f in self.files)
        counts = {
            "recordings": n_recordings,
            "hand_frames": hf_rows,
            "primitives": sum(map(len, self.primitives.values())),
        }
        vocab = sorted(prompts)
        scale = delta_scale_from_sums(torch.from_numpy(d2_sum).float(), torch.from_numpy(d2_cnt).float())
        per_prompt = np.asarray([prompt_windows.get(p, 0) for p in vocab], np.int64)
        return StreamStats(kept, split, fill, std, scale, vocab, per_prompt, frames, windows, counts)

    def _shard_stats(self, group: tuple[str, str], units: list[ReadUnit], seen: set[str]) -> dict:
        """Per recording of one shard (sorted by id): resampled frames, prompt labels, training
        windows per label and the fill/scale sums; from `<data-dir>/cache/train_stats/` when the
        key (the shard's files of every table the sums read, and the settings) is unchanged."""
        cfg = self.cfg
        src, shard = group
        files = sorted({str(u.path) for u in units})
        sigs = [warehouse.file_signature(self.data_dir, f) for f in files]
        shard_no = int(shard) if shard.isdigit() else None
        for table in ("recordings", "primitives", "tasks"):
            # The shard's own files; where a table is not sharded like hand_frames, the source's.
            found = warehouse.table_files(self.data_dir, table, src, shard_no) if shard_no is not None else []
            found = found or warehouse.table_files(self.data_dir, table, src)
            sigs += [f"{table}|{warehouse.file_signature(self.data_dir, f)}" for f in found]
        settings = (STATS_CACHE_FORMAT, cfg.fps, cfg.max_gap_s, cfg.horizon, cfg.prompt_lookahead_s)
        key = hashlib.sha256(json.dumps([settings, sigs]).encode()).hexdigest()[:32]
        path = Path(self.data_dir) / "cache" / "train_stats" / f"source={src}" / f"shard={shard}.npz"
        cached = _load_stats(path, key)
        if cached is not None:
            if seen.intersection(cached["rids"]):
                raise ReaderError(str(path.parent), "a recording's rows are in two shards")
            seen.update(cached["rids"])
            self.stats_shards_cached += 1
            return cached
        wanted = {r for r in self.recordings if r.startswith(f"{src}/")}
        rows: list[tuple[str, list[str], dict[str, int], dict]] = []
        for rid, table in iter_recording_rows(units, wanted, seen):
            times, joints, vis = resample_by_time(*hand_arrays(table), cfg.fps, cfg.max_gap_s)
            if len(times) < 2:
                continue
            labels, _ = prompts_for(
                times, self.primitives.get(rid, []), self.recordings[rid].get("task"), cfg.prompt_lookahead_s
            )
            window_labels: dict[str, int] = {}
            for label in labels[:-1]:  # a window starts at every frame but the last
                window_labels[label] = window_labels.get(label, 0) + 1
            j0 = np.nan_to_num(joints, nan=0.0)
            d2s, d2c = _motion_sums(j0, vis, cfg.horizon)
            j = np.where(vis[..., None], j0, 0.0).astype(np.float64)
            sums = {
                "frames": len(times),
                "d2_sum": d2s,
                "d2_cnt": d2c,
                "tot": j.sum(0),
                "cnt": vis.sum(0).astype(np.float64),
                "s1": j.sum(),
                "s2": (j * j).sum(),
                "n_vis": int(vis.sum()) * 3,
            }
            rows.append((rid, sorted(set(labels)), window_labels, sums))
        rows.sort(key=lambda r: r[0])
        per: dict = {
            "rids": [r[0] for r in rows],
            "labels": [r[1] for r in rows],
            "window_labels": [r[2] for r in rows],
        }
        for name in _STATS_ARRAYS:  # one array per sum, a row per recording
            per[name] = np.asarray([r[3][name] for r in rows])
        _save_stats(path, key, per)
        self.stats_shards_computed += 1
        return per

    # --- recordings -> shuffle buffer -> batches -----------------------------------------------

    def _recordings(self, epoch: int) -> Iterator[tuple[dict, tuple]]:
        """This rank's training recordings, resampled, one at a time (units in a seeded order)."""
        order = np.random.default_rng([self.cfg.seed, epoch, 11]).permutation(len(self.units))
        units = [self.units[i] for i in order]
        cfg = self.cfg
        for rid, rows in iter_recording_rows(units, set(self.rank_ids)):
            rec = self.recordings[rid]
            res = resample_recording(
                rec,
                hand_arrays(rows),
                self.primitives.get(rid, []),
                fps=cfg.fps,
                max_gap_s=cfg.max_gap_s,
                image_size=cfg.image_size,
                video_cache=self.video_cache,
                data_dir=self.data_dir,
                prompt_lookahead_s=cfg.prompt_lookahead_s,
            )
            if res is not None:
                yield rec, res

    def _block(self, items: list[tuple[dict, tuple]]) -> ResampledStore:
        """A few resampled recordings concatenated into one store (fewer gathers per batch)."""
        lens = np.asarray([len(res[0]) for _, res in items], np.int64)
        store = ResampledStore(
            recording_ids=[rec["recording_id"] for rec, _ in items],
            sources=[rec["source"] for rec, _ in items],
            subjects=[rec.get("subject") for rec, _ in items],
            environments=[rec.get("environment") for rec, _ in items],
            rec_start=np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64),
            rec_len=lens,
            frame_rec=np.repeat(np.arange(len(items), dtype=np.int64), lens),
            t_s=np.concatenate([res[0] for _, res in items]),
            joints=np.concatenate([res[1] for _, res in items]).astype(np.float32),
            visible=np.concatenate([res[2] for _, res in items]),
            images=np.concatenate([res[3] for _, res in items]),
            prompt_id=np.asarray([self._lookup[p] for _, res in items for p in res[4]], np.int32),
            prompts=self.prompts,
            frame_actor=np.asarray([a for _, res in items for a in res[5]], dtype=object),
        )
        store.set_fill(self.fill)
        return store

    def iter_batches(
        self, batch_size: int, epochs: int | None = None
    ) -> Iterator[tuple[Batch, list[str], np.ndarray]]:
        """(batch, recording id per window, start frame within its recording); `epochs` None: forever.

        Recordings enter the buffer in blocks of about K/8 (concatenated, so a batch gathers from
        a few blocks, not from every recording); a block leaves when all its windows were drawn. A
        new block is read while the buffer holds at most K minus a block recordings and fewer than
        F resampled frames (`buffer_frames`: with long recordings the frame cap binds first), or
        when the remaining windows cannot fill a batch (the next batch then drains them): it holds
        about K recordings or F frames, plus a block. The last batch of a finite run may be
        smaller; in an endless run the buffer carries windows over epoch boundaries."""
        block_size = max(1, self.buffer_recordings // 8)
        epoch = 0
        source = self._recordings(epoch)
        blocks: dict[int, ResampledStore] = {}
        held = 0  # recordings in the live blocks
        held_frames = 0
        pool_slot = np.zeros(0, np.int64)  # block of each window in the pool
        pool_start = np.zeros(0, np.int64)  # its start frame within the block
        next_slot = 0
        exhausted = False
        while True:
            while not exhausted and (
                len(pool_slot) < batch_size
                or (held + block_size <= self.buffer_recordings and held_frames < self.buffer_frames)
            ):
                items: list[tuple[dict, tuple]] = []
                while len(items) < block_size:
                    item = next(source, None)
                    if item is not None:
                        items.append(item)
                        continue
                    epoch += 1
                    if epochs is not None and epoch >= epochs:
                        exhausted = True
                        break
                    if not items and not blocks and next_slot == 0:
                        raise ValueError(f"{self.data_dir}: rank {self.env.rank} has no training windows")
                    source = self._recordings(epoch)
                if not items:
                    break
                store = self._block(items)
                blocks[next_slot] = store
                held += len(items)
                held_frames += store.num_frames
                end = store.rec_start + store.rec_len - 1  # windows need >= 1 future frame
                starts = np.concatenate([np.arange(a, e) for a, e in zip(store.rec_start, end, strict=True)])
                pool_slot = np.concatenate([pool_slot, np.full(len(starts), next_slot)])
                pool_start = np.concatenate([pool_start, starts])
                next_slot += 1
            self.max_buffered = max(self.max_buffered, held)
            self.max_buffered_frames = max(self.max_buffered_frames, held_frames)
            if len(pool_slot) == 0:
                return
            take = self._rng.choice(len(pool_slot), min(batch_size, len(pool_slot)), replace=False)
            keep = np.ones(len(pool_slot), bool)
            keep[take] = False
            yield self._gather(blocks, pool_slot[take], pool_start[take])
            pool_slot, pool_start = pool_slot[keep], pool_start[keep]
            for slot in set(blocks) - set(np.unique(pool_slot).tolist()):
                gone = blocks.pop(slot)
                held -= len(gone.recording_ids)
                held_frames -= gone.num_frames

    def _gather(
        self, blocks: dict[int, ResampledStore], slots: np.ndarray, starts: np.ndarray
    ) -> tuple[Batch, list[str], np.ndarray]:
        """The windows grouped by block (their order within a batch carries no meaning)."""
        parts, rids, local = [], [], []
        for slot in np.unique(slots):
            store = blocks[int(slot)]
            st = starts[slots == slot]
            part = gather(store, st, self.cfg.horizon, self.cfg.state_history)
            ids = [store.recording_ids[r] for r in part.recording]
            part.recording = np.asarray([self._index[r] for r in ids], np.int64)
            parts.append(part)
            rids += ids
            local.append(st - store.rec_start[store.frame_rec[st]])
        if len(parts) == 1:
            return parts[0], rids, local[0]
        fields = {k: np.concatenate([getattr(q, k) for q in parts]) for k in Batch.__dataclass_fields__}
        return Batch(**fields), rids, np.concatenate(local)

    def next_batch(self) -> tuple[Batch, list[str], np.ndarray]:
        if self._batches is None:
            self._batches = self.iter_batches(self.cfg.batch_size)
        return next(self._batches)

    # --- what train() needs ------------------------------------------------------------------

    def describe(self) -> str:
        s = self.stats
        return (
            f"{len(s.split.train)} train / {len(s.split.heldout)} held-out recordings, {s.train_windows} train "
            f"windows (streamed: rank {self.env.rank} owns {len(self.rank_ids)} recordings, buffer "
            f"{self.buffer_recordings}), {len(self.prompts)} prompts"
        )

    def snapshot(self) -> dict:
        s = self.stats
        return {
            "row_counts": dict(s.row_counts),
            "resampled_frames": int(s.resampled_frames),
            "split": "warehouse splits",
            "split_hash": s.split.hash,
            "heldout_groups": s.split.heldout_groups,
            "train_recordings": [s.kept_ids[i] for i in s.split.train],
            "heldout_recordings": [s.kept_ids[i] for i in s.split.heldout],
            "prompts": len(self.prompts),
            "loader": "stream",
        }
