"""`openego ingest`'s runs on a re-ingest: only changed shards go into Dagster runs (the unchanged
ones cost no events), what was skipped is recorded, and the rows are those of a fresh ingest."""

import os

import pytest
from dagster import AssetKey, DagsterEventType

from openego_assets import shards, warehouse
from openego_assets.samples import write_samples
from openego_assets.sources.egodex import EgoDexReader
from orchestration import runner
from orchestration.resources import CONFIG_FILE, save_platform_config
from schemas.records import PlatformConfig, SourceRoot


@pytest.fixture(scope="module")
def three_egodex_recordings(tmp_path_factory):
    """Three recordings in three shards (conftest's `egodex_sample` has six)."""
    root = tmp_path_factory.mktemp("egodex") / "root"
    write_samples("egodex", root, seed=0, num_recordings=3)
    return root


def _setup(tmp_path, root):
    data_dir = tmp_path / "wh"
    data_dir.mkdir()
    cfg = PlatformConfig(
        data_dir=str(data_dir), sources={"egodex": [SourceRoot(reader="egodex", root=str(root))]}
    )
    save_platform_config(cfg, data_dir / CONFIG_FILE)
    return data_dir


def _hand_frames_metadata(instance, run_ids):
    out = []
    for run_id in run_ids:
        for rec in instance.get_records_for_run(
            run_id, of_type=DagsterEventType.ASSET_MATERIALIZATION
        ).records:
            mat = rec.event_log_entry.asset_materialization
            if mat.asset_key == AssetKey("hand_frames"):
                out.append((mat.partition, {k: v.value for k, v in mat.metadata.items()}))
    return out


def _new_runs(instance, before):
    return [r.run_id for r in instance.get_runs() if r.run_id not in before]


def test_a_reingest_runs_only_the_changed_shard_and_records_the_rest(
    three_egodex_recordings, tmp_path, monkeypatch
):
    import shutil

    root = tmp_path / "root"
    shutil.copytree(three_egodex_recordings, root)
    data_dir = _setup(tmp_path, root)
    # local_instance() exports DAGSTER_HOME; set it through monkeypatch so it is undone afterwards.
    monkeypatch.setenv("DAGSTER_HOME", str(runner.dagster_home(data_dir)))
    monkeypatch.delenv(runner.PLANNED_EVENTS_ENV, raising=False)
    instance = runner.local_instance(data_dir)
    assert runner.materialize_sources(data_dir, ["egodex"], instance=instance) == {"egodex": True}
    ids = warehouse.read_table(data_dir, "recordings", ["egodex"])["recording_id"].to_pylist()
    keys = sorted({shards.partition_key("egodex", shards.recording_shard(r)) for r in ids})
    assert len(ids) == 3 and len(keys) == 3

    def no_read(self, ref):
        raise AssertionError(f"{ref.recording_id} was read although its files did not change")

    real_read = EgoDexReader.read
    monkeypatch.setattr(EgoDexReader, "read", no_read)
    before = {r.run_id for r in instance.get_runs()}
    assert runner.materialize_sources(data_dir, ["egodex"], instance=instance) == {"egodex": True}
    (run_id,) = _new_runs(instance, before)  # one run of one shard records the skip
    ((part, meta),) = _hand_frames_metadata(instance, [run_id])
    assert part == keys[0] and meta["skipped"] == [keys[0]] and meta["shards_read"] == []
    assert meta["unchanged_not_run"] == keys[1:] and meta["all_skipped"] is True
    planned = instance.get_records_for_run(run_id, of_type=DagsterEventType.ASSET_MATERIALIZATION_PLANNED)
    assert len(planned.records) <= 7  # one per asset of the run, not one per asset and partition
    assert runner.PLANNED_EVENTS_ENV not in os.environ  # set only while a run is created

    changed = ids[-1]
    h5 = root / f"{changed.split('/', 1)[1]}.hdf5"
    st = h5.stat()
    os.utime(h5, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))  # the manifest sees the mtime
    reads: list[str] = []

    def counted(self, ref):
        reads.append(ref.recording_id)
        return real_read(self, ref)

    monkeypatch.setattr(EgoDexReader, "read", counted)
    before = {r.run_id for r in instance.get_runs()}
    assert runner.materialize_sources(data_dir, ["egodex"], instance=instance) == {"egodex": True}
    key = shards.partition_key("egodex", shards.recording_shard(changed))
    (run_id,) = _new_runs(instance, before)
    ((part, meta),) = _hand_frames_metadata(instance, [run_id])
    assert reads == [changed] and part == key and meta["shards_read"] == [key]
    assert meta["unchanged_not_run"] == [k for k in keys if k != key]
    recs = [
        m
        for rec in instance.get_records_for_run(
            run_id, of_type=DagsterEventType.ASSET_MATERIALIZATION
        ).records
        if (m := rec.event_log_entry.asset_materialization).asset_key == AssetKey("raw_recordings")
    ]
    assert [(m.metadata["recordings_read"].value, m.metadata["recordings_reused"].value) for m in recs] == [
        (1, 0)
    ]
    assert (
        warehouse.read_manifest(data_dir, "egodex", shards.recording_shard(changed))["recordings_read"] == 1
    )

    # --force runs every shard with data again, whatever their manifests say.
    reads.clear()
    before = {r.run_id for r in instance.get_runs()}
    runner.materialize_sources(data_dir, ["egodex"], instance=instance, force=True)
    assert sorted(reads) == sorted(ids)
    parts = sorted(p for p, _ in _hand_frames_metadata(instance, _new_runs(instance, before)))
    assert parts == keys


def test_unchanged_shards_between_changed_ones_join_their_run_up_to_a_gap():
    gap = runner.RUN_GAP_SHARDS
    far = 5 + gap + 2
    plan = runner.plan_of(list(range(40)), [2, 5, far])
    assert plan.run == [2, 3, 4, 5, far] and plan.unchanged == [0, 1, *range(6, far), *range(far + 1, 40)]
    assert runner.shard_runs("egodex", plan.run) == [
        ["egodex-002", "egodex-003", "egodex-004", "egodex-005"],
        [f"egodex-{far:03d}"],
    ]
    assert runner.plan_of(list(range(40)), [5, 5 + gap + 1]).run == list(range(5, 5 + gap + 2))
    nothing = runner.plan_of([3, 9, 40], [])
    assert (nothing.run, nothing.unchanged) == ([3], [9, 40])
    assert runner.plan_of([], []).run == []
