"""bench/scale.py end to end at a tiny size: the corpus reads back as EgoDex, the JSON has every
measure with sane values, the corpus is cached and left as written (no timing thresholds)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench import scale
from openego_assets.shards import recording_shard
from openego_assets.sources.egodex import EgoDexReader
from schemas.joints import bone_lengths, reference_bone_lengths

REPO = Path(__file__).resolve().parent.parent
EPISODES, FRAMES = 60, 30


def test_the_corpus_reads_back_as_egodex_with_hand_sized_bones(tmp_path):
    scale.write_episodes(tmp_path, [0, 1, 195], 40, seed=3, skeleton="full", workers=1)
    reader = EgoDexReader()
    refs = list(reader.discover(tmp_path))
    index = {scale.episode_recording_id(i): i for i in (0, 1, 195)}
    assert sorted(r.recording_id for r in refs) == sorted(index)
    assert all("annotation" in r.files and "mp4" not in r.files for r in refs)
    for ref in refs:
        data = reader.read(ref)
        assert (
            len(data.frames) == 40 and data.recording.task == scale.episode_path(index[ref.recording_id])[1]
        )
        for hand in ("left", "right"):
            j, v = data.frames.joints(hand), data.frames.visible(hand)
            assert 0.5 < v.mean() < 1.0  # some untracked joints, most tracked
            assert np.isnan(j[~v]).all() and np.isfinite(j[v]).all()
            full = v.all(axis=1)
            np.testing.assert_allclose(
                bone_lengths(j[full]), np.broadcast_to(reference_bone_lengths(), (full.sum(), 20)), atol=1e-4
            )
            assert (j[v][:, 2] > 0.2).all()  # in front of the camera
        assert len(data.primitives) == 3  # the description and two release actions
        assert data.extras["release_task"] == data.recording.task


@pytest.mark.slow  # five `openego ingest` runs of 128 shards: ~3-5 min on a loaded 2-core machine
def test_the_bench_runs_end_to_end_and_reports_every_measure(tmp_path):
    out = tmp_path / "scale.json"
    corpora = tmp_path / "corpora"
    cmd = [
        sys.executable, str(REPO / "bench" / "scale.py"), "--frames", str(EPISODES * FRAMES),
        "--episode-frames", str(FRAMES), "--workers", "1", "2", "--out", str(out),
        "--corpus-dir", str(corpora), "--keep-corpus", "--gen-workers", "2", "--timeout-s", "300",
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    r = json.loads(out.read_text())
    frames = EPISODES * FRAMES

    c = r["corpus"]
    assert (c["episodes"], c["episode_frames"], c["frames"], c["reused"]) == (EPISODES, FRAMES, frames, False)
    assert c["generation_s"] > 0 and 1000 < c["bytes_per_frame"] < 10_000

    assert set(r["ingest"]) == {"1", "2"}
    for n, m in r["ingest"].items():
        assert m["frames"] == frames
        assert m["wall_s"] > 0
        assert math.isclose(m["frames_per_s_per_core"], frames / m["wall_s"] / int(n))
        assert 50 < m["peak_rss_worker_mb"] < 8000
        assert 100 < m["hand_frames_bytes_per_frame"] < m["warehouse_bytes_per_frame"] < 20_000
    two, one = r["ingest"]["2"], r["ingest"]["1"]
    assert math.isclose(two["scaling_efficiency"], two["frames_per_s"] / one["frames_per_s"] / 2)

    assert set(r["incremental"]) == {"unchanged", "scattered", "clustered"}
    for layout, m in r["incremental"].items():
        changed = 0 if layout == "unchanged" else 1  # 1% of 60, at least one
        assert m["episodes_changed"] == changed
        # The CLI runs only the shards that hold (or held) recordings: 60 episodes fill fewer than 128.
        assert m["shards"] == 128 and 1 <= m["shards_read"] + m["shards_skipped"] <= 60, layout
        assert m["shards_read"] == changed and (m["episodes_in_shards_read"] >= 1) == bool(changed)
        # Only the changed episode goes through the reader; its shard's others are copied.
        assert m["recordings_read"] == changed
        assert m["recordings_reused"] == m["episodes_in_shards_read"] - changed
        assert math.isclose(m["fraction_of_full"], m["wall_s"] / two["wall_s"])
        assert m["target_fraction"] == 0.05

    d = r["duckdb"]
    assert d["one_recording_joints"]["answer"] == FRAMES
    task0 = sum(1 for i in range(EPISODES) if scale.episode_path(i)[1] == scale.episode_path(0)[1])
    assert d["one_task_frames"]["answer"] == [task0 * FRAMES]
    assert all(0.5 < f < 1.0 for f in d["visible_fraction_per_hand"]["answer"])
    assert all(q["median_s"] > 0 for q in d.values())

    e = r["extrapolation"]
    assert e["workers_of_rate"] == 2
    assert math.isclose(e["cores_for_one_hour_rebuild"], 119.6e6 / (two["frames_per_s_per_core"] * 3600))
    assert e["detection_core_hours_captaincook4d"] == pytest.approx(5.6e6 * 0.037 / 3600)
    assert "| cores for a one-hour rebuild" in proc.stdout

    # Kept, marked complete, and every file as first written (the changed episodes restored).
    corpus = corpora / scale.corpus_key(EPISODES, FRAMES, 0, "hands")
    assert (corpus / ".complete").exists()
    fresh = tmp_path / "fresh"
    scale.write_episodes(fresh, list(range(EPISODES)), FRAMES, seed=0, skeleton="hands", workers=1)
    kept = sorted(p.relative_to(corpus) for p in corpus.rglob("*.hdf5"))
    assert kept == sorted(p.relative_to(fresh) for p in fresh.rglob("*.hdf5")) and len(kept) == EPISODES
    assert all((corpus / p).read_bytes() == (fresh / p).read_bytes() for p in kept)
    assert not [p for p in corpora.iterdir() if p.name.startswith("scale-")]  # work dirs removed

    # A second run reuses the corpus (the cache) instead of writing it again.
    root, seconds, reused = scale.ensure_corpus(corpora, EPISODES, FRAMES, 0, "hands", 1)
    assert (root, seconds, reused) == (corpus, 0.0, True)


def test_one_percent_clustered_changes_fill_the_fewest_shards():
    changed = scale.pick_changed(1000, clustered=True, seed=0)
    assert len(changed) == 10
    assert len({recording_shard(scale.episode_recording_id(i)) for i in changed}) <= 2
    scattered = scale.pick_changed(1000, clustered=False, seed=0)
    assert (
        len(scattered) == 10 and len({recording_shard(scale.episode_recording_id(i)) for i in scattered}) > 2
    )
