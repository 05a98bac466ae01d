"""Dagster wiring of the policy experiment: materialize the real assets and checks against a small
real warehouse, and drive the retraining sensor and schedule on a real (ephemeral) instance."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pytest
from dagster import (
    AssetKey,
    AssetMaterialization,
    AssetSelection,
    AssetSpec,
    DagsterInstance,
    Definitions,
    RunRequest,
    SkipReason,
    StaticPartitionsDefinition,
    build_schedule_context,
    build_sensor_context,
    materialize,
)
from training_helpers import TINY_MODEL

from bench.warehouse_gen import build_sample_warehouse
from openego_assets import warehouse
from orchestration.resources import OpenEgoResource
from orchestration.training_assets import (
    TRAINING_ASSETS,
    TRAINING_CHECKS,
    TRAINING_JOBS,
    TRAINING_SCHEDULES,
    TRAINING_SENSORS,
    heldout_windows_held_out,
    policy_training_job,
    retrain_on_new_data,
    weekly_policy_retraining,
)
from schemas.sources import SOURCE_IDS
from schemas.tables import SPLITS

TINY = dict(TINY_MODEL, horizon=16, lr=3e-3)
UPSTREAM = [
    AssetSpec(k, partitions_def=StaticPartitionsDefinition(list(SOURCE_IDS)))
    for k in ("hand_frames", "primitives", "splits")
]


def _run_config(steps: int = 60) -> dict:
    # 60 steps: at 25 the loss check's first/last tenth (2 batches each) is a coin flip on this data
    train = {"steps": steps, "batch_size": 16, "text_encoder": "hash", "overrides_json": json.dumps(TINY)}
    return {"ops": {"policy_model": {"config": train}}}


@pytest.fixture(scope="module")
def materialized(tmp_path_factory):
    d = tmp_path_factory.mktemp("wh")
    build_sample_warehouse(
        d, num_recordings=5, duration_s=4.0, width=96, height=72, heldout_every=3, num_videos=1
    )
    instance = DagsterInstance.ephemeral()
    result = materialize(
        [*TRAINING_ASSETS, *TRAINING_CHECKS],
        instance=instance,
        resources={"openego": OpenEgoResource(data_dir=str(d))},
        run_config=_run_config(),
    )
    return d, instance, result


def test_definitions_load_with_partitioned_upstream_assets() -> None:
    defs = Definitions(
        assets=[*UPSTREAM, *TRAINING_ASSETS],
        asset_checks=TRAINING_CHECKS,
        jobs=TRAINING_JOBS,
        schedules=TRAINING_SCHEDULES,
        sensors=TRAINING_SENSORS,
        resources={"openego": OpenEgoResource()},
    )
    Definitions.validate_loadable(defs)
    graph = defs.resolve_asset_graph()
    assert graph.get(AssetKey("policy_model")).parent_keys == {
        AssetKey("hand_frames"), AssetKey("primitives"), AssetKey("splits")
    }  # fmt: skip
    assert AssetKey("policy_model") in graph.get(AssetKey("evaluation_metrics")).parent_keys
    assert not graph.get(AssetKey("policy_model")).is_partitioned  # trains on all sources at once
    job = defs.resolve_job_def("policy_training_job")
    assert {k for k in job.asset_layer.selected_asset_keys} == {
        AssetKey("policy_model"),
        AssetKey("evaluation_metrics"),
    }


def test_materialize_trains_evaluates_and_the_checks_pass(materialized) -> None:
    d, instance, result = materialized
    assert result.success
    mats = {m.asset_key.to_user_string(): m for m in result.get_asset_materialization_events()}
    model_meta = mats["policy_model"].step_materialization_data.materialization.metadata
    model_id = model_meta["model_id"].value
    assert (d / "models" / model_id / "weights.pt").exists()
    assert model_meta["heldout_recordings"].value == 1 and model_meta["train_recordings"].value == 4
    eval_meta = mats["evaluation_metrics"].step_materialization_data.materialization.metadata
    assert eval_meta["model_id"].value == model_id
    assert eval_meta["plot"].value.startswith("![metrics vs horizon](data:image/png;base64,")
    assert Path(eval_meta["plot_path"].value).exists()
    assert eval_meta["trajectories"].value.startswith("![trajectories](data:image/png;base64,")
    assert Path(eval_meta["trajectories_path"].value).name == "trajectories.png"
    assert "| actor " in eval_meta["per_source_and_actor_h16"].value
    checks = {e.check_name: e for e in result.get_asset_check_evaluations()}
    assert set(checks) == {
        "loss_finite_and_decreasing", "metrics_finite", "heldout_windows_held_out", "policy_beats_constant_position"
    }  # fmt: skip
    for name in ("loss_finite_and_decreasing", "metrics_finite", "heldout_windows_held_out"):
        assert checks[name].passed, (name, checks[name].metadata)
    rows = warehouse.read_table(d, "evaluation_metrics").to_pylist()
    assert {r["model_id"] for r in rows} == {
        model_id,
        "baseline_constant_position",
        "baseline_constant_velocity",
    }
    assert sorted({r["horizon"] for r in rows}) == [8, 16]


def test_heldout_check_fails_when_an_evaluated_recording_is_not_held_out(materialized) -> None:
    d, instance, _ = materialized
    rows = [r for r in warehouse.read_table(d, "splits").to_pylist()]
    heldout = [r for r in rows if r["split"] == "heldout"]
    src = heldout[0]["recording_id"].split("/")[0]
    part = [dict(r, split="train") if r["recording_id"] == heldout[0]["recording_id"] else r for r in rows]
    part = [r for r in part if r["recording_id"].startswith(src + "/")]
    warehouse.write_partition(d, "splits", src, pa.Table.from_pylist(part, schema=SPLITS))
    result = materialize(
        [*TRAINING_ASSETS, heldout_windows_held_out],
        instance=instance,
        resources={"openego": OpenEgoResource(data_dir=str(d))},
        selection=AssetSelection.checks(heldout_windows_held_out),
        raise_on_error=False,
    )
    (check,) = result.get_asset_check_evaluations()
    assert check.check_name == "heldout_windows_held_out" and not check.passed
    assert heldout[0]["recording_id"] in check.metadata["not_heldout_in_splits"].value


def test_sensor_requests_retraining_only_for_new_data() -> None:
    instance = DagsterInstance.ephemeral()
    first = retrain_on_new_data(build_sensor_context(instance=instance))
    assert isinstance(first, SkipReason)
    instance.report_runless_asset_event(AssetMaterialization("hand_frames", partition="hoi4d"))
    res = retrain_on_new_data(build_sensor_context(instance=instance))
    assert len(res.run_requests) == 1 and isinstance(res.run_requests[0], RunRequest)
    again = retrain_on_new_data(build_sensor_context(instance=instance, cursor=res.cursor))
    assert not again.run_requests  # nothing new since the cursor
    instance.report_runless_asset_event(AssetMaterialization("primitives", partition="egodex"))
    res2 = retrain_on_new_data(build_sensor_context(instance=instance, cursor=again.cursor))
    assert len(res2.run_requests) == 1 and res2.run_requests[0].run_key != res.run_requests[0].run_key
    # A model trained after the newest data: nothing to do, even for a sensor with no cursor.
    instance.report_runless_asset_event(AssetMaterialization("policy_model"))
    assert not retrain_on_new_data(build_sensor_context(instance=instance)).run_requests
    assert retrain_on_new_data.job_name == policy_training_job.name


def test_weekly_schedule_targets_the_training_job() -> None:
    assert weekly_policy_retraining.cron_schedule == "0 4 * * 1"
    assert weekly_policy_retraining.job_name == "policy_training_job"
    req = weekly_policy_retraining.evaluate_tick(build_schedule_context())
    assert len(req.run_requests) == 1
