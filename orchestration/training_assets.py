"""Dagster assets of the policy experiment: `policy_model` and `evaluation_metrics`, their checks,
a weekly retraining schedule and a sensor that retrains when `hand_frames` or `primitives` change.

The domain work lives in training/ (no Dagster there); these definitions only wire it to the
platform config (resource key "openego") and record what each run produced as metadata.
"""

# No `from __future__ import annotations`: Dagster reads the config and context annotations at runtime.

import json
import math

from dagster import (
    AssetCheckExecutionContext,
    AssetCheckResult,
    AssetCheckSeverity,
    AssetExecutionContext,
    AssetKey,
    AssetSelection,
    Config,
    Failure,
    MaterializeResult,
    MetadataValue,
    RunRequest,
    ScheduleDefinition,
    SensorEvaluationContext,
    SensorResult,
    SkipReason,
    asset,
    asset_check,
    define_asset_job,
    sensor,
)

from orchestration.resources import OpenEgoResource
from training.baselines import BASELINE_CONSTANT_POSITION
from training.evaluate import format_groups, format_table, is_overall
from training.train import latest_model_id, models_dir

UPSTREAM = [AssetKey("hand_frames"), AssetKey("primitives"), AssetKey("splits")]
WATCHED = [AssetKey("hand_frames"), AssetKey("primitives")]  # new data of these triggers retraining
POLICY_MODEL = AssetKey("policy_model")
EVALUATION_METRICS = AssetKey("evaluation_metrics")
GROUP = "training"


class PolicyTrainingConfig(Config):
    """Run settings on top of a preset (training.config.PRESETS; unset: the preset's value); anything
    else of TrainConfig goes in `overrides_json` (a JSON object)."""

    preset: str = "demo"
    ablation: str = "none"  # or no-text, no-image, shuffled-text
    steps: int | None = None
    batch_size: int | None = None
    device: str = "cpu"
    text_encoder: str | None = None
    seed: int = 0
    overrides_json: str = "{}"
    # Train although an ingestion check failed at ERROR severity (the data is known bad).
    ignore_failed_checks: bool = False


class EvaluationConfig(Config):
    device: str = "cpu"
    model_id: str | None = None  # default: the model of the latest policy_model materialization


def _latest_metadata(instance, key: AssetKey, name: str):
    event = instance.get_latest_materialization_event(key)
    if event is None or event.asset_materialization is None:
        return None
    value = event.asset_materialization.metadata.get(name)
    return None if value is None else value.value


def _model_id(instance, data_dir: str, key: AssetKey) -> str:
    return _latest_metadata(instance, key, "model_id") or latest_model_id(data_dir)


@asset(
    key=POLICY_MODEL,
    deps=UPSTREAM,
    group_name=GROUP,
    pool="gpu",  # limited apart from the ingest pools (docs/scale_out.md)
    description="Language-conditioned ViLT policy trained on the train split (artifact in <data-dir>/models/).",
)
def policy_model(
    context: AssetExecutionContext, config: PolicyTrainingConfig, openego: OpenEgoResource
) -> MaterializeResult:
    from training.config import preset_config
    from training.train import train

    _refuse_known_bad_data(context, config.ignore_failed_checks)
    fields = json.loads(config.overrides_json or "{}")
    fields.update(
        data_dir=openego.platform_config().data_dir,
        ablation=config.ablation,
        steps=config.steps,
        batch_size=config.batch_size,
        device=config.device,
        text_encoder=config.text_encoder,
        seed=config.seed,
    )
    result = train(preset_config(config.preset, **fields), log=context.log.info)
    snap = result.snapshot
    code = json.loads((result.model_dir / "code_version.json").read_text())
    return MaterializeResult(
        metadata={
            "model_id": result.model_id,
            "model_dir": MetadataValue.path(str(result.model_dir)),
            "first_loss": float(result.losses[0]),
            "final_loss": float(result.losses[-1]),
            "steps": len(result.losses),
            "train_seconds": float(result.seconds),
            "split_hash": snap["split_hash"],
            "train_recordings": len(snap["train_recordings"]),
            "heldout_recordings": len(snap["heldout_recordings"]),
            "row_counts": MetadataValue.json(snap["row_counts"]),
            "git_sha": str(code.get("git_sha")),
        }
    )


def _refuse_known_bad_data(context: AssetExecutionContext, ignore: bool) -> None:
    """Ingestion checks that last failed at ERROR severity block training on that data."""
    from orchestration.check_gate import failed_error_checks

    bad = failed_error_checks(context.instance)
    if not bad:
        return
    if ignore:
        context.log.warning("training despite failed checks: " + "; ".join(map(str, bad)))
        return
    raise Failure(
        description=f"{len(bad)} ingestion check(s) failed at ERROR severity, so the data is known bad: "
        + "; ".join(map(str, bad[:5]))
        + ". Fix the data and re-ingest those sources, or set ignore_failed_checks.",
        metadata={"failed_checks": MetadataValue.json([str(b) for b in bad])},
    )


@asset(
    key=EVALUATION_METRICS,
    deps=[POLICY_MODEL, *UPSTREAM],
    group_name=GROUP,
    description="AED/FED/DTW at horizons 8-64 of the policy and the baselines on held-out recordings.",
)
def evaluation_metrics(
    context: AssetExecutionContext, config: EvaluationConfig, openego: OpenEgoResource
) -> MaterializeResult:
    from openego_assets import warehouse
    from training.evaluate import evaluate
    from training.plots import png_markdown

    data_dir = openego.platform_config().data_dir
    model_id = config.model_id or _model_id(context.instance, data_dir, POLICY_MODEL)
    result = evaluate(data_dir, model_id, device=config.device)
    warehouse.refresh_catalog(data_dir)
    overall = {(r["model_id"], r["horizon"]): r for r in result.rows if is_overall(r)}
    meta: dict = {
        "model_id": model_id,
        "n_windows": result.n_windows,
        "heldout_recordings": len(result.heldout_recordings),
        "metrics": MetadataValue.md(format_table(result.rows, markdown=True)),
        "plot": MetadataValue.md(png_markdown(result.plot_path)),
        "plot_path": MetadataValue.path(str(result.plot_path)),
        "per_source_and_actor_h16": MetadataValue.md(format_groups(result.rows, 16)),
    }
    if result.trajectory_plot_path is not None:
        meta["trajectories"] = MetadataValue.md(png_markdown(result.trajectory_plot_path, "trajectories"))
        meta["trajectories_path"] = MetadataValue.path(str(result.trajectory_plot_path))
    for h in (8, 16):
        for name, label in ((model_id, "policy"), (BASELINE_CONSTANT_POSITION, "constant_position")):
            if (name, h) in overall:
                meta[f"{label}_aed_h{h}"] = float(overall[(name, h)]["aed"])
    return MaterializeResult(metadata=meta)


# --- checks ----------------------------------------------------------------------------------


@asset_check(asset=POLICY_MODEL, name="loss_finite_and_decreasing", blocking=True)
def loss_finite_and_decreasing(
    context: AssetCheckExecutionContext, openego: OpenEgoResource
) -> AssetCheckResult:
    """Every training loss is finite and the last tenth of the curve sits below the first tenth."""
    data_dir = openego.platform_config().data_dir
    model_id = _model_id(context.instance, data_dir, POLICY_MODEL)
    losses = json.loads((models_dir(data_dir) / model_id / "train_log.json").read_text())["losses"]
    k = max(1, len(losses) // 10)
    first, last = sum(losses[:k]) / k, sum(losses[-k:]) / k
    finite = all(math.isfinite(v) for v in losses)
    return AssetCheckResult(
        passed=bool(finite and last < first),
        metadata={
            "model_id": model_id,
            "first_tenth_loss": first,
            "last_tenth_loss": last,
            "all_finite": finite,
        },
    )


def _evaluation(context, openego: OpenEgoResource) -> tuple[str, str, dict]:
    from training.evaluate import load_evaluation

    data_dir = openego.platform_config().data_dir
    model_id = _model_id(context.instance, data_dir, EVALUATION_METRICS)
    return data_dir, model_id, load_evaluation(data_dir, model_id)


@asset_check(asset=EVALUATION_METRICS, name="metrics_finite", blocking=True)
def metrics_finite(context: AssetCheckExecutionContext, openego: OpenEgoResource) -> AssetCheckResult:
    """All metric rows with windows are finite, in the warehouse table as in the run's report."""
    from openego_assets import warehouse

    data_dir, model_id, report = _evaluation(context, openego)
    stored = [
        r
        for r in warehouse.read_table(data_dir, "evaluation_metrics").to_pylist()
        if r["model_id"] == model_id
    ]
    bad = [
        (r["model_id"], r["horizon"], r["source"])
        for r in report["rows"] + stored
        if r["n_windows"] > 0 and not all(math.isfinite(r[m]) for m in ("aed", "fed", "dtw"))
    ]
    return AssetCheckResult(
        passed=not bad and bool(stored),
        metadata={
            "model_id": model_id,
            "rows_in_table": len(stored),
            "non_finite": MetadataValue.json(bad[:20]),
        },
    )


@asset_check(asset=EVALUATION_METRICS, name="heldout_windows_held_out", blocking=True)
def heldout_windows_held_out(
    context: AssetCheckExecutionContext, openego: OpenEgoResource
) -> AssetCheckResult:
    """No evaluation window comes from a recording the model trained on, and every window's
    recording is marked heldout in the current `splits` table."""
    from openego_assets import warehouse

    data_dir, model_id, report = _evaluation(context, openego)
    snap = json.loads((models_dir(data_dir) / model_id / "data_snapshot.json").read_text())
    windows = set(report["window_recordings"])
    leaked = sorted(windows & set(snap["train_recordings"]))
    split = {r["recording_id"]: r["split"] for r in warehouse.read_table(data_dir, "splits").to_pylist()}
    not_heldout = sorted(r for r in windows if split.get(r) != "heldout")
    return AssetCheckResult(
        passed=not leaked and not not_heldout and bool(windows),
        metadata={
            "model_id": model_id,
            "window_recordings": len(windows),
            "trained_on": MetadataValue.json(leaked[:20]),
            "not_heldout_in_splits": MetadataValue.json(not_heldout[:20]),
        },
    )


@asset_check(asset=EVALUATION_METRICS, name="policy_beats_constant_position", blocking=False)
def policy_beats_constant_position(
    context: AssetCheckExecutionContext, openego: OpenEgoResource
) -> AssetCheckResult:
    """The paper's sanity bar: lower AED than constant position at horizons 8 and 16 (a warning)."""
    _, model_id, report = _evaluation(context, openego)
    overall = {(r["model_id"], r["horizon"]): r["aed"] for r in report["rows"] if is_overall(r)}
    margins = {
        h: overall[(BASELINE_CONSTANT_POSITION, h)] - overall[(model_id, h)]
        for h in (8, 16)
        if (model_id, h) in overall and (BASELINE_CONSTANT_POSITION, h) in overall
    }
    return AssetCheckResult(
        passed=len(margins) == 2 and all(m > 0 for m in margins.values()),
        severity=AssetCheckSeverity.WARN,
        metadata={"model_id": model_id, **{f"aed_margin_h{h}_m": float(m) for h, m in margins.items()}},
    )


# --- retraining: a job, a weekly schedule, a sensor on new data -------------------------------

policy_training_job = define_asset_job(
    "policy_training_job",
    selection=AssetSelection.assets(POLICY_MODEL, EVALUATION_METRICS),
    description="Retrain the policy and evaluate it (with the checks).",
)

weekly_policy_retraining = ScheduleDefinition(
    name="weekly_policy_retraining",
    job=policy_training_job,
    cron_schedule="0 4 * * 1",  # Mondays 04:00 UTC
    execution_timezone="UTC",
)


def _latest_storage_id(instance, key: AssetKey) -> int | None:
    return _latest_change(instance, key, limit=1)


def _latest_change(instance, key: AssetKey, limit: int = 200) -> int | None:
    """The newest materialization of `key` that changed data: an ingest run whose every shard was
    unchanged (metadata `all_skipped`) is no new data to retrain on."""
    for rec in instance.fetch_materializations(key, limit=limit).records:
        meta = rec.asset_materialization.metadata if rec.asset_materialization else {}
        skipped = meta.get("all_skipped")
        if not (skipped is not None and skipped.value is True):
            return rec.storage_id
    return None


@sensor(job=policy_training_job, name="retrain_on_new_data", minimum_interval_seconds=300)
def retrain_on_new_data(context: SensorEvaluationContext):
    """Request a retraining run when hand_frames or primitives got a materialization (any partition)
    newer than both the last one this sensor acted on and the latest policy_model."""
    seen = json.loads(context.cursor) if context.cursor else {}
    latest = {key.to_user_string(): _latest_change(context.instance, key) for key in WATCHED}
    newest = max((v for v in latest.values() if v is not None), default=None)
    if newest is None:
        return SkipReason("no materialization of hand_frames or primitives yet")
    model_id = _latest_storage_id(context.instance, POLICY_MODEL) or 0
    cursor = json.dumps({"data_storage_id": newest})
    if newest <= int(seen.get("data_storage_id", 0)) or newest <= model_id:
        return SensorResult(
            skip_reason=SkipReason("no new hand_frames/primitives since the last training"), cursor=cursor
        )
    return SensorResult(
        run_requests=[RunRequest(run_key=f"data-{newest}", tags={"openego/trigger": "new_data"})],
        cursor=cursor,
    )


TRAINING_ASSETS = [policy_model, evaluation_metrics]
TRAINING_CHECKS = [
    loss_finite_and_decreasing,
    metrics_finite,
    heldout_windows_held_out,
    policy_beats_constant_position,
]
TRAINING_JOBS = [policy_training_job]
TRAINING_SCHEDULES = [weekly_policy_retraining]
TRAINING_SENSORS = [retrain_on_new_data]
