"""Issue 14's policy features on a real small warehouse: prompts that look ahead to the next primitive,
mirror augmentation, per-step output scaling, ablations as runs with suffixed model ids, presets,
per-actor evaluation rows, the trajectory plot, and bit-exact determinism for a seed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from training_helpers import TINY_MODEL

from bench.warehouse_gen import build_sample_warehouse
from openego_assets import warehouse
from training.config import PRESETS, TrainConfig, preset_config
from training.data import gather, load_store

TINY = dict(TINY_MODEL, horizon=8, batch_size=16, text_encoder="hash", state_history=4)


@pytest.fixture(scope="module")
def wh(tmp_path_factory) -> Path:
    """6 recordings of 5 s at 30 fps over three sources, without video (fast)."""
    d = tmp_path_factory.mktemp("policy_wh")
    build_sample_warehouse(d, num_recordings=6, duration_s=5.0, heldout_every=3, num_videos=0, seed=5)
    return d


def test_prompt_looks_ahead_to_the_next_primitive_and_knows_its_actor(wh: Path) -> None:
    plain = load_store(wh, use_video=False)
    ahead = load_store(wh, use_video=False, prompt_lookahead_s=1.0)
    prims = warehouse.read_table(wh, "primitives").to_pylist()
    recs = {r["recording_id"]: r for r in warehouse.read_table(wh, "recordings").to_pylist()}
    checked_ahead = 0
    for r, rid in enumerate(ahead.recording_ids):
        mine = sorted((p for p in prims if p["recording_id"] == rid), key=lambda p: p["t_start"])
        for i in range(ahead.rec_start[r], ahead.rec_start[r] + ahead.rec_len[r]):
            t = ahead.t_s[i]
            active = [p for p in mine if p["t_start"] <= t <= p["t_end"]]
            upcoming = [p for p in mine if t < p["t_start"] <= t + 1.0]
            want = active[-1] if active else upcoming[0] if upcoming else None
            label = want["label"] if want else recs[rid]["task"]
            assert ahead.prompts[ahead.prompt_id[i]] == label
            assert ahead.frame_actor[i] == (want["actor"] if want else None)
            if not active:  # without look-ahead: the task
                assert plain.prompts[plain.prompt_id[i]] == recs[rid]["task"]
                checked_ahead += bool(upcoming)
    assert checked_ahead > 10  # the look-ahead case really occurs


def test_mirror_swaps_hands_negates_x_flips_image_and_prompt() -> None:
    from training.data import Batch
    from training.train import mirror_batch, mirror_text, with_mirrored_prompts

    assert mirror_text("Left hand picks up the cup, then right hand grasps it") == (
        "Right hand picks up the cup, then left hand grasps it"
    )
    assert mirror_text("both hands lift the box") == "both hands lift the box"
    table, mirror_of = with_mirrored_prompts(["left hand grasps the pen", "pour water"])
    assert table == ["left hand grasps the pen", "pour water", "right hand grasps the pen"]
    assert mirror_of.tolist() == [2, 1, 0]
    rng = np.random.default_rng(0)
    b = Batch(
        image=rng.integers(0, 255, (3, 3, 8, 8), dtype=np.uint8),
        prompt_id=np.array([0, 1, 2]),
        state=rng.normal(size=(3, 2, 42, 3)).astype(np.float32),
        state_visible=rng.random((3, 42)) < 0.5,
        base=rng.normal(size=(3, 42, 3)).astype(np.float32),
        previous=rng.normal(size=(3, 42, 3)).astype(np.float32),
        target=rng.normal(size=(3, 4, 42, 3)).astype(np.float32),
        target_mask=rng.random((3, 4, 42)) < 0.5,
        recording=np.arange(3),
    )
    flip = np.array([True, False, True])
    m = mirror_batch(b, flip, mirror_of)
    np.testing.assert_array_equal(m.base[0, 21:, 0], -b.base[0, :21, 0])
    np.testing.assert_array_equal(m.base[0, :21, 1:], b.base[0, 21:, 1:])
    np.testing.assert_array_equal(m.target_mask[2, :, :21], b.target_mask[2, :, 21:])
    np.testing.assert_array_equal(m.image[0], b.image[0, :, :, ::-1])
    np.testing.assert_array_equal(m.base[1], b.base[1])  # not flipped: unchanged
    assert m.prompt_id.tolist() == [2, 1, 0]
    back = mirror_batch(m, flip, mirror_of)
    for name in ("image", "prompt_id", "state", "state_visible", "base", "previous", "target", "target_mask"):
        np.testing.assert_array_equal(getattr(back, name), getattr(b, name))


def test_output_scale_is_the_per_step_motion_of_the_training_windows(wh: Path) -> None:
    from training.train import output_scale, prepare_data, training_windows

    cfg = TrainConfig(data_dir=str(wh), use_image=False, **TINY)
    store, split, _ = prepare_data(cfg)
    starts = training_windows(store, split, cfg)
    scale = output_scale(store, starts, cfg).numpy()
    assert scale.shape == (8, 42) and (scale >= 1e-3).all()
    b = gather(store, starts, 8, 4)
    d = np.linalg.norm(b.target - b.base[:, None], axis=-1)
    m = b.target_mask
    wrist_rms = np.sqrt((d[:, :, 21] ** 2 * m[:, :, 21]).sum(0) / m[:, :, 21].sum(0) / 3)
    np.testing.assert_allclose(scale[:, 21], np.maximum(wrist_rms, 1e-3), rtol=1e-4)
    assert scale[-1].mean() > 2 * scale[0].mean()  # far steps move more than near ones
    few = training_windows(store, split, cfg.model_copy(update={"data_fraction": 0.01}))
    assert len(few) == max(1, round(0.01 * len(starts))) and set(few) <= set(starts)


def test_training_is_deterministic_for_a_seed(wh: Path) -> None:
    from training.evaluate import evaluate
    from training.train import train

    cfg = TrainConfig(data_dir=str(wh), steps=6, seed=3, ema_decay=0.5, **{**TINY, "mirror_augment": True})
    runs = [train(cfg) for _ in range(2)]
    assert runs[0].losses == runs[1].losses
    w = [torch.load(r.model_dir / "weights.pt", weights_only=True) for r in runs]
    assert w[0].keys() == w[1].keys()
    for k in w[0]:
        assert torch.equal(w[0][k], w[1][k]), k
    other = train(cfg.model_copy(update={"seed": 4}))
    assert other.losses != runs[0].losses
    rows = [evaluate(wh, r.model_id, write=False).rows for r in runs]
    strip = [[{k: v for k, v in row.items() if k != "model_id"} for row in rs] for rs in rows]
    assert strip[0] == strip[1]


def test_ablations_are_runs_with_suffixed_ids_and_their_own_metric_rows(wh: Path) -> None:
    from training.evaluate import evaluate, format_groups, is_overall
    from training.train import load_policy, train

    ids = {}
    for ablation in ("none", "no-text", "no-image", "shuffled-text"):
        cfg = TrainConfig(data_dir=str(wh), steps=3, ablation=ablation, **TINY)
        ids[ablation] = train(cfg).model_id
        res = evaluate(wh, ids[ablation])
        assert res.trajectory_plot_path is not None and res.trajectory_plot_path.stat().st_size > 1000
    assert not ids["none"].endswith(("-no-text", "-no-image", "-shuffled-text"))
    for ablation in ("no-text", "no-image", "shuffled-text"):
        assert ids[ablation].endswith(f"-{ablation}")
    model, _, _ = load_policy(wh, ids["no-text"])
    assert not model.use_language and model.use_image
    model, _, _ = load_policy(wh, ids["no-image"])
    assert model.use_language and not model.use_image
    stored = warehouse.read_table(wh, "evaluation_metrics").to_pylist()
    for model_id in ids.values():
        mine = [r for r in stored if r["model_id"] == model_id]
        assert {r["horizon"] for r in mine if is_overall(r)} == {8, 16}
        actors = {r["actor"] for r in mine if r["actor"] is not None}
        assert actors and actors <= {"left_hand", "right_hand", "both_hands", "person", "no_primitive"}
        assert all(r["source"] is None for r in mine if r["actor"] is not None)
    # Per-actor windows partition the overall ones.
    rows = [r for r in stored if r["model_id"] == ids["none"] and r["horizon"] == 8]
    overall = next(r for r in rows if is_overall(r))
    assert sum(r["n_windows"] for r in rows if r["actor"] is not None) == overall["n_windows"]
    assert sum(r["n_windows"] for r in rows if r["source"] is not None) == overall["n_windows"]
    table = format_groups(rows, 8)
    assert "| actor " in table and "| source " in table


def test_shuffled_text_evaluation_gives_windows_other_prompts(wh: Path) -> None:
    """Same weights, evaluated as shuffled-text: a language-reading policy's predictions change."""
    import json
    import shutil

    from training.evaluate import evaluate, is_overall
    from training.train import models_dir, train

    cfg = TrainConfig(data_dir=str(wh), steps=30, lr=3e-3, use_image=False, **TINY)
    run = train(cfg)
    twin = models_dir(wh) / (run.model_id + "-shuffled-text")
    shutil.copytree(run.model_dir, twin)
    conf = json.loads((twin / "config.json").read_text())
    (twin / "config.json").write_text(json.dumps({**conf, "ablation": "shuffled-text"}))
    a = [r for r in evaluate(wh, run.model_id, write=False).rows if is_overall(r)]
    b = [r for r in evaluate(wh, twin.name, write=False).rows if is_overall(r)]
    assert [r["aed"] for r in a[:2]] != [r["aed"] for r in b[:2]]


def test_presets() -> None:
    paper = preset_config("paper", device="cpu")
    assert paper.batch_size == 896 and paper.steps == 15000 and paper.data_fraction == 0.001
    assert paper.device == "cpu"  # explicit values win
    assert preset_config("demo") == TrainConfig()
    assert set(PRESETS) == {"demo", "paper"}
    with pytest.raises(ValueError, match="unknown preset"):
        preset_config("huge")


def test_cli_preset_and_ablation(wh: Path) -> None:
    import typer
    from typer.testing import CliRunner

    from orchestration.cli.training_commands import register

    app = typer.Typer()
    register(app)
    runner = CliRunner()
    args = ["train", "--data-dir", str(wh), "--text-encoder", "hash", "--no-evaluate"]
    # The paper preset's model, two small steps on the CPU (bench/train.py times its real batch).
    res = runner.invoke(
        app, [*args, "--preset", "paper", "--steps", "2", "--batch-size", "32", "--device", "cpu"]
    )
    assert res.exit_code == 0, res.output
    model_id = res.output.split("model_id ")[1].split()[0]
    cfg = TrainConfig.model_validate_json((wh / "models" / model_id / "config.json").read_text())
    assert (cfg.batch_size, cfg.d_model, cfg.steps, cfg.data_fraction) == (32, 256, 2, 0.001)
    res = runner.invoke(app, [*args, "--steps", "2", "--ablation", "no-image", "--batch-size", "4"])
    assert res.exit_code == 0, res.output
    assert res.output.split("model_id ")[1].split()[0].endswith("-no-image")
    bad = runner.invoke(app, [*args, "--ablation", "no-hands"])
    assert bad.exit_code != 0 and "unknown ablation" in bad.output
