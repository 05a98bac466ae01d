"""Policy data, text encoders, model, training artifact, evaluation and CLI on a real small warehouse
(Parquet tables written by openego_assets.warehouse, MP4 videos rendered by the sample renderer)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pytest
import torch
from training_helpers import TINY_MODEL

from bench.warehouse_gen import build_sample_warehouse
from openego_assets import warehouse
from openego_assets.errors import ReaderError
from schemas.tables import RECORDINGS, SPLITS
from training.baselines import constant_position, constant_velocity
from training.config import TrainConfig
from training.data import (
    VideoFrameCache,
    assign_split,
    forward_fill,
    gather,
    load_store,
    resample_by_time,
)
from training.model import ViLTPolicy, masked_mse
from training.text import CachedEncoder, HashingEncoder, MiniLMEncoder

TINY = dict(TINY_MODEL, horizon=8, batch_size=16, text_encoder="hash")


@pytest.fixture(scope="module")
def wh(tmp_path_factory) -> Path:
    """6 recordings of 5 s at 30 fps over three sources; the first two with a 96x72 video."""
    d = tmp_path_factory.mktemp("wh")
    build_sample_warehouse(
        d, num_recordings=6, duration_s=5.0, width=96, height=72, heldout_every=3, num_videos=2, seed=3
    )
    return d


# --- resampling ------------------------------------------------------------------------------


def test_resample_30fps_to_15fps_takes_the_source_frames_at_those_times() -> None:
    t = np.arange(30) / 30.0
    joints = np.random.default_rng(0).normal(size=(30, 2, 3)).astype(np.float32)
    vis = np.ones((30, 2), bool)
    vis[4, 1] = False
    times, out, v = resample_by_time(t, joints, vis, 15.0, 0.1)
    np.testing.assert_allclose(times, np.arange(15) / 15.0)
    np.testing.assert_array_equal(out[v], joints[::2][vis[::2]])
    assert not v[2, 1] and np.isnan(out[2, 1]).all()  # frame 4 (t = 2/15) was invisible: stays so


def test_resample_is_by_time_for_irregular_and_slower_sources() -> None:
    # 10 fps source, one frame missing (a 0.2 s gap): 15 fps targets interpolate by time.
    t = np.array([0.0, 0.1, 0.2, 0.4, 0.5])
    joints = (t[:, None, None] * np.ones((1, 1, 3))).astype(np.float32)  # value == time
    vis = np.ones((5, 1), bool)
    times, out, v = resample_by_time(t, joints, vis, 15.0, max_gap_s=0.15)
    np.testing.assert_allclose(times, np.arange(8) / 15.0)
    inside_gap = (times > 0.2) & (times < 0.4)
    assert not v[inside_gap].any()  # never bridge a gap wider than max_gap_s
    np.testing.assert_allclose(out[~inside_gap, 0, 0], times[~inside_gap], atol=1e-6)
    times2, _, v2 = resample_by_time(t, joints, vis, 15.0, max_gap_s=0.25)  # the other branch
    assert v2.all() and len(times2) == 8


def test_forward_fill_is_causal_and_stays_inside_its_recording() -> None:
    j = np.arange(6, dtype=np.float32)[:, None, None] * np.ones((1, 1, 3), np.float32)
    vis = np.array([[True], [False], [False], [False], [True], [False]])
    seg = np.array([0, 0, 0, 3, 3, 3])  # two recordings: frames 0-2 and 3-5
    out = forward_fill(j, vis, seg, fallback=np.full((1, 3), -1.0, np.float32))
    np.testing.assert_array_equal(out[:, 0, 0], [0, 0, 0, -1, 4, 4])


# --- store, windows, video cache -------------------------------------------------------------


def test_store_resamples_and_windows_never_cross_recordings(wh: Path) -> None:
    store = load_store(wh, image_size=32)
    assert len(store.recording_ids) == 6
    assert (store.rec_len == 75).all()  # 5 s at 15 fps
    split = assign_split(store, wh)
    store.set_fill(store.fill_value(split.train))
    rng = np.random.default_rng(0)
    starts = rng.integers(0, store.num_frames, 300)
    starts = np.concatenate([starts, store.rec_start + store.rec_len - 1, store.rec_start])  # edges
    b = gather(store, starts, horizon=8, history=3)
    for i, s in enumerate(starts):  # plain per-window reference
        r = store.frame_rec[s]
        a, e = store.rec_start[r], store.rec_start[r] + store.rec_len[r]
        for k in range(8):
            f = s + 1 + k
            if f < e:
                np.testing.assert_array_equal(b.target_mask[i, k], store.visible[f])
                np.testing.assert_array_equal(b.target[i, k], store.joints[f])
            else:
                assert not b.target_mask[i, k].any()
        for h in range(3):
            np.testing.assert_array_equal(b.state[i, h], store.filled[max(a, s - 2 + h)])
    assert b.image.shape == (len(starts), 3, 32, 32) and b.image.dtype == np.uint8


def test_video_frames_are_decoded_once_cached_and_match_the_video(wh: Path, tmp_path: Path) -> None:
    cache = VideoFrameCache(tmp_path, 32)
    store = load_store(wh, image_size=32, video_cache=cache)
    assert cache.decoded == 2  # two recordings have a video
    again = VideoFrameCache(tmp_path, 32)
    store2 = load_store(wh, image_size=32, video_cache=again)
    assert again.decoded == 0  # served from the on-disk cache
    np.testing.assert_array_equal(store.images, store2.images)
    # Frame 10 at 15 fps is video frame 20 at 30 fps.
    rec = warehouse.read_table(wh, "recordings").to_pylist()
    first = sorted(rec, key=lambda r: r["recording_id"])[0]
    cap = cv2.VideoCapture(first["video_uri"])
    cap.set(cv2.CAP_PROP_POS_FRAMES, 20)
    ok, img = cap.read()
    assert ok
    expect = cv2.resize(img, (32, 32), interpolation=cv2.INTER_AREA)[:, :, ::-1].transpose(2, 0, 1)
    r0 = store.recording_ids.index(first["recording_id"])
    np.testing.assert_array_equal(store.images[store.rec_start[r0] + 10], expect)
    # The recording without video gets blank images, the others do not.
    no_video = [r["recording_id"] for r in rec if r["video_uri"] is None]
    assert len(no_video) == 4
    rv = store.recording_ids.index(no_video[0])
    sl = slice(store.rec_start[rv], store.rec_start[rv] + store.rec_len[rv])
    assert not store.images[sl].any() and store.images[store.rec_start[r0] : store.rec_start[r0] + 5].any()


def test_missing_video_file_is_a_clear_error(wh: Path, tmp_path: Path) -> None:
    d = tmp_path / "wh"
    for table in ("hand_frames", "primitives", "splits"):
        for src_dir in (wh / "warehouse" / table).glob("source=*"):
            t = warehouse.read_table(wh, table, [src_dir.name.split("=")[1]])
            warehouse.write_partition(d, table, src_dir.name.split("=")[1], t)
    recs = warehouse.read_table(wh, "recordings", ["hoi4d"]).to_pylist()
    recs[0]["video_uri"] = str(tmp_path / "gone.mp4")
    warehouse.write_partition(d, "recordings", "hoi4d", pa.Table.from_pylist(recs, schema=RECORDINGS))
    with pytest.raises(ReaderError, match="gone.mp4.*does not exist"):
        load_store(d, image_size=32, sources=["hoi4d"])


def test_prompt_is_the_active_primitive_else_the_task(wh: Path) -> None:
    store = load_store(wh, image_size=32, use_video=False)
    prims = warehouse.read_table(wh, "primitives").to_pylist()
    recs = {r["recording_id"]: r for r in warehouse.read_table(wh, "recordings").to_pylist()}
    r = 0
    rid = store.recording_ids[r]
    mine = sorted((p for p in prims if p["recording_id"] == rid), key=lambda p: p["t_start"])
    for i in range(store.rec_start[r], store.rec_start[r] + store.rec_len[r]):
        t = store.t_s[i]
        active = [p for p in mine if p["t_start"] <= t <= p["t_end"]]
        want = active[-1]["label"] if active else recs[rid]["task"]
        assert store.prompts[store.prompt_id[i]] == want


def test_training_holds_out_what_the_warehouse_splits_table_says(wh: Path, tmp_path: Path) -> None:
    import shutil

    from openego_assets.ingest import compute_splits
    from schemas.records import PlatformConfig

    store = load_store(wh, image_size=32, use_video=False)
    by_rec = assign_split(store, wh)
    assert [store.recording_ids[i] for i in by_rec.heldout] == sorted(
        r["recording_id"] for r in warehouse.read_table(wh, "splits").to_pylist() if r["split"] == "heldout"
    )
    # The same warehouse split by subject (PlatformConfig.split_by): training follows the table.
    d = tmp_path / "wh"
    shutil.copytree(wh / "warehouse", d / "warehouse")
    cfg = PlatformConfig(split_by="subject", heldout_fraction=0.3, split_seed=1)
    for src in sorted({rid.split("/")[0] for rid in store.recording_ids}):
        recs = warehouse.read_table(d, "recordings", [src])
        warehouse.write_partition(d, "splits", src, compute_splits(recs, cfg))
    split = assign_split(store, d)

    def subject(i: int) -> tuple[str, str | None]:  # subjects are grouped within their source
        return store.recording_ids[i].split("/")[0], store.subjects[i]

    train_subjects = {subject(i) for i in split.train}
    held_subjects = {subject(i) for i in split.heldout}
    assert held_subjects and train_subjects and not (train_subjects & held_subjects)
    assert by_rec.hash != split.hash


# --- text ------------------------------------------------------------------------------------


def test_hashing_encoder_and_cache_by_text_hash(tmp_path: Path) -> None:
    base = HashingEncoder(64)
    enc = CachedEncoder(base, tmp_path)
    texts = ["right hand picks up the mug", "left hand grasps the cup", "right hand picks up the mug"]
    e = enc.encode(texts)
    assert e.shape == (3, 64) and e.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(e, axis=1), 1.0, rtol=1e-6)
    np.testing.assert_array_equal(e[0], e[2])
    assert enc.encoded_count == 2  # the repeated text is encoded once
    fresh = CachedEncoder(HashingEncoder(64), tmp_path)
    np.testing.assert_array_equal(fresh.encode(texts[:2]), e[:2])
    assert fresh.encoded_count == 0  # read back from disk by hash
    assert (e[0] @ e[1]) < 0.9


def test_minilm_encoder_is_offline_and_semantic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    enc = CachedEncoder(MiniLMEncoder(), tmp_path)
    e = enc.encode(["right hand picks up the mug", "left hand picks up the cup", "tidy the desk"])
    assert e.shape == (3, 384)
    assert e[0] @ e[1] > e[0] @ e[2] + 0.3


# --- model, loss, baselines --------------------------------------------------------------------


@pytest.mark.parametrize("state_tokens", ["hand", "joint"])
def test_policy_shapes_and_starts_as_constant_position(state_tokens: str) -> None:
    cfg = TrainConfig(**{**TINY, "state_tokens": state_tokens})
    torch.manual_seed(0)
    model = ViLTPolicy(cfg, 32, torch.zeros(42, 3), 0.1)
    state = torch.randn(4, cfg.state_history, 42, 3)
    out = model(
        torch.zeros(4, 3, 32, 32, dtype=torch.uint8),
        torch.randn(4, 32),
        state,
        torch.ones(4, 42, dtype=torch.bool),
    )
    assert out.shape == (4, 8, 42, 3)
    torch.testing.assert_close(out, state[:, -1:].expand(-1, 8, -1, -1))


def test_masked_mse_ignores_invisible_target_joints() -> None:
    pred = torch.randn(2, 3, 42, 3, requires_grad=True)
    target = torch.randn(2, 3, 42, 3)
    mask = torch.rand(2, 3, 42) > 0.5
    loss = masked_mse(pred, target, mask)
    expect = ((pred - target) ** 2).sum(-1)[mask].mean()
    torch.testing.assert_close(loss, expect)
    target2 = torch.where(mask[..., None], target, torch.full_like(target, 1e6))
    torch.testing.assert_close(masked_mse(pred, target2, mask), loss)
    loss.backward()
    assert (pred.grad[~mask] == 0).all() and (pred.grad[mask] != 0).any()


def test_baselines() -> None:
    cur = np.ones((2, 42, 3), np.float32)
    prev = cur - 0.01
    np.testing.assert_array_equal(constant_position(cur, 4)[:, 3], cur)
    np.testing.assert_allclose(constant_velocity(cur, prev, 4)[:, 3], cur + 0.04, rtol=1e-6)


# --- training, evaluation, CLI -----------------------------------------------------------------


@pytest.fixture(scope="module")
def trained(wh: Path):
    from training.train import train

    cfg = TrainConfig(data_dir=str(wh), steps=40, lr=3e-3, seed=0, **TINY)
    return train(cfg)


def test_training_writes_a_complete_atomic_artifact(trained, wh: Path) -> None:
    d = trained.model_dir
    assert d.parent == wh / "models" and d.name == trained.model_id
    assert {p.name for p in d.iterdir()} >= {
        "weights.pt", "config.json", "data_snapshot.json", "code_version.json", "prompts.json", "train_log.json"
    }  # fmt: skip
    assert (wh / "models" / "LATEST").read_text().strip() == trained.model_id
    assert not [p for p in (wh / "models").iterdir() if p.name.startswith(".")]  # no temporaries
    cfg = TrainConfig.model_validate_json((d / "config.json").read_text())
    assert cfg.steps == 40 and cfg.seed == 0
    snap = json.loads((d / "data_snapshot.json").read_text())
    assert snap["row_counts"]["recordings"] == 6 and snap["row_counts"]["hand_frames"] == 6 * 150
    assert len(snap["split_hash"]) == 16 and len(snap["heldout_recordings"]) == 2
    assert not set(snap["train_recordings"]) & set(snap["heldout_recordings"])
    code = json.loads((d / "code_version.json").read_text())
    assert code["git_sha"] is None or len(code["git_sha"]) == 40


def test_training_loss_is_finite_and_decreases(trained) -> None:
    losses = np.asarray(trained.losses)
    assert np.isfinite(losses).all() and len(losses) == 40
    assert losses[-10:].mean() < losses[:10].mean()


def test_training_is_seeded(wh: Path, trained) -> None:
    from training.train import train

    again = train(TrainConfig(data_dir=str(wh), steps=5, lr=3e-3, seed=0, **TINY))
    np.testing.assert_allclose(
        again.losses, trained.losses[:5], rtol=1e-4
    )  # same first steps (cosine differs later)


def test_evaluate_writes_metric_rows_plot_and_keeps_other_models(trained, wh: Path) -> None:
    from training.evaluate import evaluate, write_metrics

    write_metrics(
        wh, [dict(model_id="older-model", horizon=8, aed=0.1, fed=0.2, dtw=0.8, n_windows=3, source=None)]
    )
    res = evaluate(wh, trained.model_id)
    assert res.plot_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    warehouse.refresh_catalog(wh)
    con = warehouse.connect(wh)
    try:
        got = con.execute(
            "SELECT model_id, horizon, source, aed, fed, dtw, n_windows, actor FROM evaluation_metrics "
            "ORDER BY ALL"
        ).fetchall()
    finally:
        con.close()
    models = {r[0] for r in got}
    assert models == {
        trained.model_id,
        "baseline_constant_position",
        "baseline_constant_velocity",
        "older-model",
    }
    mine = [r for r in got if r[0] != "older-model"]
    held_sources = {s for s in (r[2] for r in mine) if s is not None}
    actors = {a for a in (r[7] for r in mine) if a is not None}
    assert actors  # per-actor rows too
    # models x horizons x (overall + per source + per actor)
    assert len(mine) == 3 * 2 * (1 + len(held_sources) + len(actors))
    assert all(np.isfinite(r[3:6]).all() and r[6] > 0 for r in mine)
    assert not [r for r in mine if r[2] is not None and r[7] is not None]
    overall = {(r[0], r[1]): r for r in mine if r[2] is None and r[7] is None}
    per_source = [r for r in mine if r[2] is not None and r[1] == 8 and r[0] == trained.model_id]
    assert sum(r[6] for r in per_source) == overall[(trained.model_id, 8)][6]
    assert overall[(trained.model_id, 8)][6] >= overall[(trained.model_id, 16)][6]  # longer needs more future
    report = json.loads((trained.model_dir / "evaluation.json").read_text())
    assert set(report["window_recordings"]) <= set(report["heldout_recordings"])


def test_evaluate_refuses_when_a_training_recording_is_now_held_out(
    trained, wh: Path, tmp_path: Path
) -> None:
    import shutil

    from training.evaluate import evaluate

    d = tmp_path / "wh"
    shutil.copytree(wh / "warehouse", d / "warehouse")
    shutil.copytree(wh / "models", d / "models")
    snap = json.loads((trained.model_dir / "data_snapshot.json").read_text())
    victim = snap["train_recordings"][0]
    src = victim.split("/")[0]
    rows = warehouse.read_table(d, "splits", [src]).to_pylist()
    for r in rows:
        if r["recording_id"] == victim:
            r["split"] = "heldout"
    warehouse.write_partition(d, "splits", src, pa.Table.from_pylist(rows, schema=SPLITS))
    with pytest.raises(ValueError, match="trained on them"):
        evaluate(d, trained.model_id)


def test_cli_train_and_evaluate(wh: Path, tmp_path: Path) -> None:
    import typer
    from typer.testing import CliRunner

    from orchestration.cli.training_commands import register

    app = typer.Typer()
    register(app)
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({k: v for k, v in TINY.items() if k not in ("text_encoder",)}))
    runner = CliRunner()
    res = runner.invoke(
        app,
        [
            "train",
            "--data-dir",
            str(wh),
            "--steps",
            "3",
            "--text-encoder",
            "hash",
            "--config",
            str(cfg),
            "--no-evaluate",
        ],
    )
    assert res.exit_code == 0, res.output
    model_id = res.output.split("model_id ")[1].split()[0]
    assert (wh / "models" / model_id / "weights.pt").exists()
    res = runner.invoke(app, ["evaluate", "--data-dir", str(wh), "--model-id", model_id, "--horizons", "8"])
    assert res.exit_code == 0, res.output
    assert "baseline_constant_position" in res.output and model_id in res.output
    bad = runner.invoke(app, ["evaluate", "--data-dir", str(wh), "--model-id", "no-such-model"])
    assert bad.exit_code != 0 and "no such model" in str(bad.exception)


def test_rollout_beyond_the_model_horizon_feeds_predictions_back(wh: Path) -> None:
    from training.data import Batch
    from training.evaluate import predict

    cfg = TrainConfig(**{**TINY, "horizon": 4})
    torch.manual_seed(1)
    model = ViLTPolicy(cfg, 32, torch.zeros(42, 3), 0.1)
    for p in model.head[-1].parameters():  # leave the constant-position start
        torch.nn.init.normal_(p, std=0.05)
    model.eval()
    rng = np.random.default_rng(0)
    state = rng.normal(0, 0.1, (2, cfg.state_history, 42, 3)).astype(np.float32)
    batch = Batch(
        image=np.zeros((2, 3, 32, 32), np.uint8), prompt_id=np.zeros(2, np.int64), state=state,
        state_visible=np.ones((2, 42), bool), base=state[:, -1], previous=state[:, -2],
        target=np.zeros((2, 10, 42, 3), np.float32), target_mask=np.ones((2, 10, 42), bool), recording=np.zeros(2, np.int64),
    )  # fmt: skip
    text = torch.zeros(1, 32)
    out = predict(model, text, batch, torch.device("cpu"), horizon=10)
    assert out.shape == (2, 10, 42, 3)
    with torch.no_grad():
        first = model(
            torch.zeros(2, 3, 32, 32, dtype=torch.uint8),
            text[[0, 0]],
            torch.from_numpy(state),
            torch.ones(2, 42, dtype=torch.bool),
        )
        hist = torch.cat([torch.from_numpy(state), first], 1)[:, -cfg.state_history :]
        second = model(
            torch.zeros(2, 3, 32, 32, dtype=torch.uint8),
            text[[0, 0]],
            hist,
            torch.ones(2, 42, dtype=torch.bool),
        )
    np.testing.assert_allclose(out[:, :4], first.numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(out[:, 4:8], second.numpy(), rtol=1e-5, atol=1e-6)


def test_recordings_without_a_split_row_are_on_neither_side(wh: Path, tmp_path: Path) -> None:
    import shutil

    shutil.copytree(wh / "warehouse", tmp_path / "warehouse")
    rows = warehouse.read_table(tmp_path, "splits", ["hoi4d"]).to_pylist()
    dropped = rows.pop(0)["recording_id"]
    warehouse.write_partition(tmp_path, "splits", "hoi4d", pa.Table.from_pylist(rows, schema=SPLITS))
    store = load_store(tmp_path, image_size=32, use_video=False)
    split = assign_split(store, tmp_path)
    i = store.recording_ids.index(dropped)
    assert i not in split.train and i not in split.heldout
    assert len(split.train) + len(split.heldout) == 5


def test_metrics_table_is_one_table_for_text_and_markdown():
    from training.evaluate import METRICS_HEADER, format_table, metrics_table

    rows = [
        dict(model_id="vilt-x", horizon=16, aed=0.1, fed=0.2, dtw=0.3, n_windows=5, source=None),
        dict(
            model_id="baseline_constant_position",
            horizon=8,
            aed=0.01,
            fed=0.02,
            dtw=0.03,
            n_windows=7,
            source=None,
        ),
        dict(model_id="vilt-x", horizon=8, aed=9.0, fed=9.0, dtw=9.0, n_windows=1, source="hocap"),
    ]
    cells = metrics_table(rows)
    assert [c[:2] for c in cells] == [("baseline_constant_position", "8"), ("vilt-x", "16")]
    text = format_table(rows).splitlines()
    assert text[0].split() == ["model", "horizon", "AED", "(m)", "FED", "(m)", "DTW", "(m)", "windows"]
    assert text[1].split() == list(cells[0]) and len(text) == 3
    md = format_table(rows, markdown=True).splitlines()
    assert md[0] == "| " + " | ".join(METRICS_HEADER) + " |" and md[2] == "| " + " | ".join(cells[0]) + " |"
