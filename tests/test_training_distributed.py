"""Distributed training run for real (torchrun, 2 CPU processes, gloo) and the streaming loader
(training/stream.py) against the in-memory store, on real small warehouses."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from training_helpers import TINY_MODEL

from bench.warehouse_gen import build_sample_warehouse
from openego_assets import warehouse
from openego_assets.errors import ReaderError
from training.config import TrainConfig
from training.data import gather
from training.distributed import DistEnv, GlobalBatchSampler
from training.loaders import MemoryLoader
from training.stream import StreamLoader, hand_frame_files
from training.train import models_dir, prepare_data, train

REPO = Path(__file__).resolve().parent.parent
TINY = dict(TINY_MODEL, horizon=8, text_encoder="hash", dropout=0.0, modality_dropout=0.0)


@pytest.fixture(scope="module")
def wh(tmp_path_factory) -> Path:
    """6 recordings of 5 s at 30 fps over three sources (2 held out); the first two with video."""
    d = tmp_path_factory.mktemp("wh")
    build_sample_warehouse(
        d, num_recordings=6, duration_s=5.0, width=96, height=72, heldout_every=3, num_videos=2, seed=3
    )
    return d


def _memory_windows(cfg: TrainConfig) -> dict[tuple[str, int], tuple]:
    store, split, _ = prepare_data(cfg)
    starts = store.window_starts(split.train, min_future=1)
    b = gather(store, starts, cfg.horizon, cfg.state_history)
    out = {}
    for i, s in enumerate(starts):
        r = int(b.recording[i])
        key = (store.recording_ids[r], int(s - store.rec_start[r]))
        out[key] = (b, i, store.prompts[b.prompt_id[i]])
    return out


def _stream_windows(loader: StreamLoader, batch_size: int) -> dict[tuple[str, int], tuple]:
    out: dict[tuple[str, int], tuple] = {}
    for b, ids, starts in loader.iter_batches(batch_size, epochs=1):
        for i, (rid, s) in enumerate(zip(ids, starts, strict=True)):
            key = (rid, int(s))
            assert key not in out, f"window {key} drawn twice in one epoch"
            out[key] = (b, i, loader.prompts[b.prompt_id[i]])
    return out


def _assert_same_windows(mem: dict, got: dict) -> None:
    assert set(got) == set(mem)
    for key, (bm, i, pm) in mem.items():
        bs, j, ps = got[key]
        assert ps == pm, key
        for f in ("image", "state_visible", "target_mask"):
            np.testing.assert_array_equal(getattr(bs, f)[j], getattr(bm, f)[i], err_msg=f"{key} {f}")
        for f in ("state", "base", "previous", "target"):
            np.testing.assert_allclose(getattr(bs, f)[j], getattr(bm, f)[i], atol=1e-6, err_msg=f"{key} {f}")


# --- streaming loader --------------------------------------------------------------------------


def test_stream_yields_the_in_memory_windows_in_a_bounded_buffer(wh: Path) -> None:
    cfg = TrainConfig(data_dir=str(wh), **TINY)
    mem = _memory_windows(cfg)
    loader = StreamLoader(cfg, buffer_recordings=2)
    got = _stream_windows(loader, 16)
    _assert_same_windows(mem, got)
    heldout = set(loader.snapshot()["heldout_recordings"])
    assert len(heldout) == 2 and not heldout & {rid for rid, _ in got}  # the split is respected
    assert loader.max_buffered == 3  # the buffer (2) plus a block (1) when stragglers cannot fill a batch
    # The frame cap binds before the recording cap (75 frames per recording, blocks of 1):
    capped = StreamLoader(cfg, buffer_recordings=8, buffer_frames=80)
    _assert_same_windows(mem, _stream_windows(capped, 16))
    assert capped.max_buffered <= 3 and capped.max_buffered_frames <= 80 + 2 * 75
    store, split, fill = prepare_data(cfg)
    np.testing.assert_allclose(loader.fill, fill, atol=1e-6)
    assert loader.prompts == store.prompts  # the same look-ahead prompts (prompt_lookahead_s 1 s)
    assert cfg.prompt_lookahead_s > 0
    mem_loader = MemoryLoader(store, split, fill, cfg)
    np.testing.assert_array_equal(loader.prompt_windows, mem_loader.prompt_windows)
    # The output scale from the statistics pass: every window, but a joint not yet seen in its
    # recording is left out (memory: compared with the fill), so close, not equal.
    assert loader.delta_scale.shape == mem_loader.delta_scale.shape == (cfg.horizon, 42)
    torch.testing.assert_close(loader.delta_scale, mem_loader.delta_scale, rtol=0.05, atol=1e-4)
    from training.data import snapshot

    mem_snap = snapshot(store, split)
    snap = loader.snapshot()
    for k in ("row_counts", "resampled_frames", "split_hash", "train_recordings", "heldout_recordings"):
        assert snap[k] == mem_snap[k], k


def test_ranks_stream_disjoint_recordings_that_cover_the_training_side(wh: Path) -> None:
    cfg = TrainConfig(data_dir=str(wh), **TINY)
    per_rank = [
        _stream_windows(StreamLoader(cfg, DistEnv(2, r, r), buffer_recordings=3), 8) for r in range(2)
    ]
    recs = [{rid for rid, _ in w} for w in per_rank]
    assert recs[0] and recs[1] and not recs[0] & recs[1]
    _assert_same_windows(_memory_windows(cfg), {**per_rank[0], **per_rank[1]})


def test_stream_reads_the_sharded_layout_and_row_groups_split_inside_recordings(
    wh: Path, tmp_path: Path
) -> None:
    """hand_frames/source=<id>/shard=<k>/part-*.parquet with 50-row row groups (recordings cross them)."""
    d = tmp_path / "wh"
    shutil.copytree(wh, d, ignore=shutil.ignore_patterns("cache", "models"))
    base = warehouse.table_dir(d, "hand_frames")
    for n, (src, f) in enumerate(hand_frame_files(d)):
        table = pq.read_table(f)
        f.unlink()
        ids = table.column("recording_id").to_pylist()
        cut = ids.index(ids[-1])  # the last recording goes to shard 1
        for k, part in enumerate([table.slice(0, cut), table.slice(cut)]):
            out = base / f"source={src}" / f"shard={k}" / f"part-{n:05d}.parquet"
            out.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(part, out, row_group_size=50)
    assert all("shard=" in str(f) for _, f in hand_frame_files(d))
    mem = _memory_windows(TrainConfig(data_dir=str(wh), **TINY))
    loader = StreamLoader(TrainConfig(data_dir=str(d), **TINY), buffer_recordings=1)
    _assert_same_windows(mem, _stream_windows(loader, 5))
    assert loader.max_buffered <= 2


def test_stream_rejects_rows_of_a_recording_that_are_not_contiguous(wh: Path, tmp_path: Path) -> None:
    d = tmp_path / "wh"
    shutil.copytree(wh, d, ignore=shutil.ignore_patterns("cache", "models"))
    # a file of a shard that holds two recordings at least
    f = next(
        f for _, f in hand_frame_files(d) if len(set(pq.read_table(f).column("recording_id").to_pylist())) > 1
    )
    table = pq.read_table(f)
    ids = table.column("recording_id").to_pylist()
    first = ids.count(ids[0])
    # rows of recording 0, then recording 1, then the rest of recording 0's rows
    order = list(range(first // 2)) + list(range(first, len(ids))) + list(range(first // 2, first))
    pq.write_table(table.take(pa.array(order)), f)
    with pytest.raises(ReaderError, match="not contiguous") as e:
        StreamLoader(TrainConfig(data_dir=str(d), **TINY))
    assert str(f) in str(e.value)


def test_global_batch_sampler_ranks_slice_the_one_process_batch() -> None:
    one = GlobalBatchSampler(100, 8, DistEnv(), seed=3)
    ranks = [GlobalBatchSampler(100, 4, DistEnv(2, r), seed=3) for r in range(2)]
    for _ in range(30):  # crosses several epoch boundaries
        a, b = ranks[0].next(), ranks[1].next()
        assert sorted(np.concatenate([a, b]).tolist()) == sorted(one.next().tolist())
    sampler = GlobalBatchSampler(100, 10, DistEnv(), seed=3)
    seen = np.concatenate([sampler.next() for _ in range(10)])
    assert sorted(seen.tolist()) == list(range(100))  # one epoch: every window once


def test_train_with_the_stream_loader_writes_an_artifact(wh: Path, tmp_path: Path) -> None:
    d = tmp_path / "wh"
    shutil.copytree(wh, d, ignore=shutil.ignore_patterns("models"))
    # The stream loader with the policy's per-batch features: mirror images, shuffled prompts, EMA.
    fields = dict(TINY, loader="stream", steps=3, batch_size=8, mirror_augment=True, ema_decay=0.5)
    res = train(TrainConfig(data_dir=str(d), ablation="shuffled-text", **fields))
    assert res.model_id.endswith("-shuffled-text")
    assert len(res.losses) == 3 and np.isfinite(res.losses).all()
    snap = json.loads((res.model_dir / "data_snapshot.json").read_text())
    assert snap["loader"] == "stream" and len(snap["train_recordings"]) == 4
    with pytest.raises(ValueError, match="data_fraction"):
        StreamLoader(TrainConfig(data_dir=str(d), data_fraction=0.5, **TINY))


# --- openego train-dist -> torchrun, 2 processes -----------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _train_dist(nproc: int, cfg_file: Path, timeout_s: float = 240) -> str:
    """`openego train-dist` (which starts torchrun), rendezvous on a free loopback port."""
    cmd = [
        sys.executable, "-m", "orchestration.cli.main", "train-dist", "--nproc", str(nproc),
        "--port", str(_free_port()), "--config", str(cfg_file),
    ]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    env.setdefault("GLOO_SOCKET_IFNAME", "lo")
    proc = subprocess.Popen(
        cmd,
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # torchrun and its workers
            proc.wait(timeout=30)
    assert proc.returncode == 0, out
    return out


def test_torchrun_two_processes_match_one_process_with_the_combined_batch(wh: Path, tmp_path: Path) -> None:
    # The distance loss (the default) with its per-step/joint scale, and EMA weights (the saved ones).
    # Mirror augmentation stays off here (TINY): its flips are rank-split like the windows (the test
    # below), but Adam turns float-order noise in the image stem's near-zero gradients into ~1e-5
    # weight differences, past this test's tolerance.
    fields = dict(TINY, steps=3, warmup_steps=1, seed=5, use_image=True, ema_decay=0.5)
    assert TrainConfig(data_dir=".", **fields).loss == "distance"
    two_dir, one_dir = tmp_path / "two", tmp_path / "one"
    for d in (two_dir, one_dir):
        shutil.copytree(wh, d, ignore=shutil.ignore_patterns("models"))
    cfg_file = tmp_path / "two.json"
    debug = dict(debug_windows_dir=str(tmp_path / "debug"))
    cfg_file.write_text(json.dumps(dict(fields, data_dir=str(two_dir), batch_size=4, **debug)))
    out = _train_dist(2, cfg_file)
    assert "model_id" in out

    one = train(
        TrainConfig(data_dir=str(one_dir), batch_size=8, debug_windows_dir=str(tmp_path / "debug1"), **fields)
    )

    # Only rank 0 wrote: exactly one artifact (and LATEST pointing at it).
    entries = sorted(p.name for p in models_dir(two_dir).iterdir())
    assert len(entries) == 2 and "LATEST" in entries, entries
    artifact = models_dir(two_dir) / (models_dir(two_dir) / "LATEST").read_text().strip()
    assert artifact.is_dir()

    # Gradients were averaged: the same parameters (and losses) as one process, combined batch.
    two_w = torch.load(artifact / "weights.pt", weights_only=True)
    one_w = torch.load(one.model_dir / "weights.pt", weights_only=True)
    assert two_w.keys() == one_w.keys()
    for k in one_w:
        torch.testing.assert_close(two_w[k], one_w[k], atol=1e-5, rtol=1e-4, msg=k)
    assert one_w["type_embed"].abs().sum() > 0  # starts at zero: the runs did train
    losses = json.loads((artifact / "train_log.json").read_text())["losses"]
    np.testing.assert_allclose(losses, one.losses, rtol=1e-4)

    # The ranks saw disjoint windows each step; together, the one-process batch.
    logs = [json.loads((tmp_path / "debug" / f"windows-rank{r}.json").read_text())["steps"] for r in range(2)]
    single = json.loads((tmp_path / "debug1" / "windows-rank0.json").read_text())["steps"]
    assert len(logs[0]) == len(logs[1]) == len(single) == 3
    for step in range(3):
        w0 = {tuple(w) for w in logs[0][step]}
        w1 = {tuple(w) for w in logs[1][step]}
        assert len(w0) == len(w1) == 4 and not w0 & w1
        assert w0 | w1 == {tuple(w) for w in single[step]}


def test_augmentation_draws_are_dealt_to_ranks_like_the_windows(wh: Path) -> None:
    """Mirror flips and shuffled-text prompts come from one draw per global batch (seed, step); rank r
    keeps positions r, r + world, ... as GlobalBatchSampler deals windows: two ranks' augmented
    batches are the one-process augmented batch, split."""
    from training.augment import BatchAugment, with_mirrored_prompts

    fields = dict(TINY, batch_size=4, mirror_augment=True, ablation="shuffled-text")
    cfg = TrainConfig(data_dir=str(wh), **fields)
    one_cfg = cfg.model_copy(update={"batch_size": 8})
    store, split, fill = prepare_data(cfg)
    _, mirror_of = with_mirrored_prompts(store.prompts)
    one = MemoryLoader(store, split, fill, one_cfg)
    ranks = [MemoryLoader(store, split, fill, cfg, DistEnv(2, r)) for r in range(2)]
    aug_one = BatchAugment(one_cfg, DistEnv(), one.prompt_windows, mirror_of)
    aug_ranks = [BatchAugment(cfg, DistEnv(2, r), ranks[r].prompt_windows, mirror_of) for r in range(2)]
    swapped = flipped = 0
    for step in range(3):
        plain = one.next_batch()[0]
        own_prompts, own_state = plain.prompt_id.copy(), plain.state.copy()
        whole = aug_one(plain, step)
        parts = [aug_ranks[r](ranks[r].next_batch()[0], step) for r in range(2)]
        for r in range(2):
            for k in ("prompt_id", "state", "state_visible", "target", "target_mask", "image"):
                np.testing.assert_array_equal(getattr(parts[r], k), getattr(whole, k)[r::2], err_msg=k)
        swapped += int((whole.prompt_id != own_prompts).sum())
        flipped += int((whole.state != own_state).any(axis=(1, 2, 3)).sum())
    assert swapped > 0 and 0 < flipped < 24  # the draws did something, not everything


def test_train_dist_passes_the_preset_and_ablation_to_every_rank(wh: Path, monkeypatch) -> None:
    """`openego train-dist --preset paper --ablation no-text`: the ranks' config file is the merged
    TrainConfig (torchrun itself replaced by a stub that reads it; the torchrun test above runs it)."""
    from typer.testing import CliRunner

    from orchestration.cli import distributed_commands
    from orchestration.cli.main import app

    seen: list[dict] = []

    def fake_call(cmd: list[str]) -> int:
        seen.append(json.loads(Path(cmd[cmd.index("--config") + 1]).read_text()))
        return 0

    monkeypatch.setattr(distributed_commands.subprocess, "call", fake_call)
    args = [
        "train-dist",
        "--data-dir",
        str(wh),
        "--preset",
        "paper",
        "--ablation",
        "no-text",
        "--batch-size",
        "112",
    ]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    cfg = TrainConfig.model_validate(seen[0])
    assert (cfg.ablation, cfg.batch_size, cfg.steps, cfg.d_model, cfg.data_fraction) == (
        "no-text",
        112,
        15000,
        256,
        0.001,
    )
    bad = CliRunner().invoke(app, ["train-dist", "--data-dir", str(wh), "--ablation", "no-words"])
    assert bad.exit_code != 0 and "unknown ablation" in bad.output and len(seen) == 1


def _stats_view(loader: StreamLoader) -> tuple:
    st = loader.stats
    return (
        st.kept_ids,
        st.prompts,
        st.prompt_windows.tolist(),
        st.resampled_frames,
        st.train_windows,
        st.fill.tolist(),
        st.state_std,
        st.delta_scale.tolist(),
    )


def test_stream_statistics_are_cached_per_shard_and_only_a_changed_shard_is_read_again(
    wh: Path, tmp_path: Path
) -> None:
    """The statistics pass (the training data's fill, scales and prompt counts) keeps per-recording
    sums per shard: a second loader reads no shard, a changed shard is the only one read again, and
    the result always equals a pass with no cache at all."""
    d = tmp_path / "wh"  # the sample warehouse is sharded like an ingest's (source=<id>/shard=<kkk>/)
    shutil.copytree(wh, d, ignore=shutil.ignore_patterns("cache", "models"))
    groups = len({f.parent for _, f in hand_frame_files(d)})
    assert groups >= 4
    cfg = TrainConfig(data_dir=str(d), **TINY)
    first = StreamLoader(cfg)
    assert (first.stats_shards_computed, first.stats_shards_cached) == (groups, 0)
    second = StreamLoader(cfg)
    assert (second.stats_shards_computed, second.stats_shards_cached) == (0, groups)
    assert _stats_view(second) == _stats_view(first)

    # Change one shard: drop the last 40 frames of its recording (a new file, as a publish writes).
    _, f = hand_frame_files(d)[-1]
    table = pq.read_table(f)
    f.unlink()
    pq.write_table(table.slice(0, table.num_rows - 40), f.with_name("part-new.parquet"))
    third = StreamLoader(cfg)
    assert (third.stats_shards_computed, third.stats_shards_cached) == (1, groups - 1)
    assert third.stats.resampled_frames < first.stats.resampled_frames
    shutil.rmtree(d / "cache" / "train_stats")
    fresh = StreamLoader(cfg)
    assert fresh.stats_shards_computed == groups
    assert _stats_view(third) == _stats_view(fresh)

    # A damaged cache file is computed again, never trusted.
    cache = next((d / "cache" / "train_stats").rglob("*.npz"))
    cache.write_bytes(b"not an npz")
    again = StreamLoader(cfg)
    assert (again.stats_shards_computed, again.stats_shards_cached) == (1, groups - 1)
    assert _stats_view(again) == _stats_view(fresh)
