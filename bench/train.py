"""Benchmarks of the policy pipeline, each beside the baseline it is compared against, measured in
the same run:

- loader: windows/s gathered by training.data.gather (T=16, one core) vs a per-window Python loop;
  target >= 20,000 windows/s so the loader never starves a GPU step;
- train step: seconds per optimizer step of the default model on this machine's CPU (and on CUDA
  when present) vs the time the loader needs for the same batch;
- metrics: DTW pairs/s at T=64, vectorized vs the plain reference implementation;
- `--heldout`: the demo preset trained as the full model and as each ablation (no-text, no-image,
  shuffled-text), evaluated on the warehouse's held-out windows beside both baselines (AED per
  horizon, the full model's margin over constant position, each ablation's AED over the full one's);
- `--paper-step`: one optimizer step of the `paper` preset at its real batch (896) on this machine's
  device (bf16 autocast on CUDA): seconds per step and peak memory (CUDA allocator peak, or the
  process's peak RSS on the CPU).

Prints a table and writes JSON (default bench/results/train.json).
Usage: .venv/bin/python bench/train.py [--data-dir DIR] [--out FILE] [--quick] [--heldout [--steps N]]
       [--paper-step]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run as a script: `bench` imports

from bench.warehouse_gen import build_sample_warehouse
from openego_assets.atomic import atomic_write_text
from training.config import ABLATIONS, TrainConfig, preset_config
from training.data import ResampledStore, assign_split, gather, load_store
from training.metrics import dtw, dtw_reference
from training.model import ViLTPolicy
from training.train import make_optimizer, train_step


def _timed(fn, repeat: int) -> float:
    fn()  # warm-up
    t = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - t) / repeat


def loop_gather(
    store: ResampledStore, starts: np.ndarray, horizon: int, history: int
) -> tuple[np.ndarray, ...]:
    """Baseline loader: one Python iteration per window, slicing and padding like a Dataset.__getitem__."""
    imgs, states, targets, masks = [], [], [], []
    for s in starts:
        r = store.frame_rec[s]
        a, e = store.rec_start[r], store.rec_start[r] + store.rec_len[r]
        fut = np.arange(s + 1, s + 1 + horizon)
        inside = fut < e
        fut = np.minimum(fut, e - 1)
        hist = np.maximum(np.arange(s - history + 1, s + 1), a)
        imgs.append(store.images[s])
        states.append(store.filled[hist])
        targets.append(store.joints[fut])
        masks.append(store.visible[fut] & inside[:, None])
    return np.stack(imgs), np.stack(states), np.stack(targets), np.stack(masks)


def bench_loader(store: ResampledStore, train: np.ndarray, batch: int, repeat: int) -> dict:
    starts_all = store.window_starts(train, min_future=1)
    rng = np.random.default_rng(0)
    batches = [rng.choice(starts_all, batch) for _ in range(8)]
    i = iter(range(10**9))
    vec = _timed(lambda: gather(store, batches[next(i) % 8], 16, 3), repeat)
    loop = _timed(lambda: loop_gather(store, batches[next(i) % 8], 16, 3), max(2, repeat // 10))
    return {
        "batch": batch,
        "horizon": 16,
        "vectorized_windows_per_s": batch / vec,
        "loop_windows_per_s": batch / loop,
    }


def bench_step(store: ResampledStore, train: np.ndarray, device: str, repeat: int) -> dict:
    cfg = TrainConfig(text_encoder="hash", device=device)
    dev = torch.device(device)
    model = ViLTPolicy(cfg, cfg.text_dim, torch.zeros(42, 3), 0.1).to(dev)
    opt = make_optimizer(model, cfg)
    text = torch.randn(len(store.prompts), cfg.text_dim, device=dev)
    starts_all = store.window_starts(train, min_future=1)
    rng = np.random.default_rng(0)
    amp = cfg.amp and device.startswith("cuda")

    def load():
        return gather(store, rng.choice(starts_all, cfg.batch_size), cfg.horizon, cfg.state_history)

    def step():  # the loader's batch, then the very step `training.train.train` runs
        b = load().to_torch(dev)
        train_step(model, opt, b, text, grad_clip=cfg.grad_clip, use_amp=amp)
        if amp:
            torch.cuda.synchronize()

    return {
        "device": device,
        "batch": cfg.batch_size,
        "horizon": cfg.horizon,
        "params": sum(p.numel() for p in model.parameters()),
        "step_s": _timed(step, repeat),
        "loader_batch_s": _timed(load, repeat * 4),
    }


def bench_dtw(n: int, t: int = 64) -> dict:
    rng = np.random.default_rng(0)
    target = rng.normal(0, 0.1, (n, t, 42, 3))
    pred = target + rng.normal(0, 0.02, target.shape)
    mask = rng.random((n, t, 42)) < 0.9
    vec = _timed(lambda: dtw(pred, target, mask), 3)
    m = max(1, n // 32)
    ref = _timed(lambda: dtw_reference(pred[:m], target[:m], mask[:m]), 1)
    return {"horizon": t, "vectorized_pairs_per_s": n / vec, "reference_pairs_per_s": m / ref}


def bench_heldout(data_dir: str, steps: int | None, seed: int) -> dict:
    """The demo preset as the full model and each ablation, on the held-out windows (AED, meters)."""
    from training.baselines import BASELINE_CONSTANT_POSITION, BASELINE_CONSTANT_VELOCITY
    from training.evaluate import evaluate, is_overall
    from training.train import train

    aed: dict[str, dict[int, float]] = {}
    seconds: dict[str, float] = {}
    windows: dict[int, int] = {}
    for ablation in ("none", *ABLATIONS):
        cfg = preset_config("demo", data_dir=data_dir, ablation=ablation, steps=steps, seed=seed)
        run = train(cfg)
        name = "full" if ablation == "none" else ablation
        seconds[name] = run.seconds
        for r in evaluate(data_dir, run.model_id).rows:
            if not is_overall(r):
                continue
            key = {run.model_id: name, BASELINE_CONSTANT_POSITION: "constant_position"}.get(
                r["model_id"], "constant_velocity" if r["model_id"] == BASELINE_CONSTANT_VELOCITY else None
            )
            if key is not None:
                aed.setdefault(key, {})[r["horizon"]] = r["aed"]
                windows[r["horizon"]] = r["n_windows"]
    full, cpos, cvel = aed["full"], aed["constant_position"], aed["constant_velocity"]
    return {
        "seed": seed,
        "steps": steps or TrainConfig().steps,
        "train_seconds": seconds,
        "windows": windows,
        "aed_m": aed,
        "full_vs_constant_position_pct": {h: 100 * (1 - full[h] / cpos[h]) for h in full},
        "full_beats_constant_velocity": {h: full[h] < cvel[h] for h in full},
        "ablation_worse_than_full_pct": {
            a: {h: 100 * (aed[a][h] / full[h] - 1) for h in full} for a in ABLATIONS
        },
    }


def bench_paper_step(data_dir: str, device: str, repeat: int) -> dict:
    """One `paper` preset step at batch 896 (bf16 autocast on CUDA): seconds and peak memory."""
    from training.train import output_scale, prepare_data, training_windows

    cfg = preset_config("paper", data_dir=data_dir, device=device, text_encoder="hash", text_dim=384)
    dev = torch.device(device)
    store, split, fill = prepare_data(cfg)
    starts = store.window_starts(split.train, min_future=1)  # the full train side, not 0.1 %: timing only
    scale = output_scale(store, training_windows(store, split, cfg), cfg)
    model = ViLTPolicy(cfg, cfg.text_dim, torch.from_numpy(fill), 0.1, scale).to(dev)
    opt = make_optimizer(model, cfg)
    text = torch.randn(len(store.prompts), cfg.text_dim, device=dev)
    rng = np.random.default_rng(0)
    amp = cfg.amp and dev.type == "cuda"
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)

    def step():
        b = gather(store, rng.choice(starts, cfg.batch_size), cfg.horizon, cfg.state_history).to_torch(dev)
        train_step(model, opt, b, text, grad_clip=cfg.grad_clip, use_amp=amp, loss_scale=model.delta_scale)
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)

    step_s = _timed(step, repeat)
    out = {
        "device": torch.cuda.get_device_name(dev)
        if dev.type == "cuda"
        else f"cpu ({torch.get_num_threads()} threads)",
        "batch": cfg.batch_size,
        "image_size": cfg.image_size,
        "d_model": cfg.d_model,
        "params": sum(p.numel() for p in model.parameters()),
        "bf16_autocast": amp,
        "step_s": step_s,
        "steps_15k_hours": step_s * cfg.steps / 3600,
    }
    if dev.type == "cuda":
        out["peak_gpu_memory_gib"] = torch.cuda.max_memory_allocated(dev) / 2**30
    else:  # ru_maxrss is KiB on Linux: the whole process (data, model, one step)
        out["peak_rss_gib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-dir", help="an existing warehouse (default: build a sample one in a temp dir)")
    ap.add_argument(
        "--out", help="default bench/results/train.json, or train_policy.json with --heldout/--paper-step"
    )
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--heldout", action="store_true", help="full model and ablations on held-out windows")
    ap.add_argument("--steps", type=int, help="--heldout: override the demo preset's steps (a smoke run)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--paper-step", action="store_true", help="time one paper-preset step (batch 896)")
    ap.add_argument("--device", default="auto", help="--paper-step: cpu, cuda or auto")
    args = ap.parse_args()
    if args.heldout or args.paper_step:
        if args.data_dir is None:
            ap.error("--heldout and --paper-step need --data-dir (e.g. the demo warehouse)")
        extra: dict = {}
        if args.paper_step:
            device = "cuda" if args.device == "auto" and torch.cuda.is_available() else args.device
            device = "cpu" if device == "auto" else device
            torch.set_num_threads(os.cpu_count() or 1)
            extra["paper_step"] = bench_paper_step(args.data_dir, device, 1 if args.quick else 3)
            print(json.dumps(extra["paper_step"], indent=2))
        if args.heldout:
            torch.set_num_threads(1)
            extra["heldout"] = bench_heldout(args.data_dir, args.steps, args.seed)
            print(json.dumps(extra["heldout"], indent=2))
        out = Path(args.out or "bench/results/train_policy.json")
        atomic_write_text(out, json.dumps(extra, indent=2))
        print(f"wrote {out}")
        return
    torch.set_num_threads(1)  # "one core": the loader and the CPU step are measured single-threaded
    repeat = 5 if args.quick else 20
    with tempfile.TemporaryDirectory() as tmp:
        data_dir = args.data_dir
        if data_dir is None:
            data_dir = tmp
            build_sample_warehouse(tmp, num_recordings=12, duration_s=12.0, num_videos=0)
        store = load_store(data_dir, image_size=TrainConfig().image_size)
        split = assign_split(store, data_dir)
        store.set_fill(store.fill_value(split.train))
        results = {
            "machine": {
                "cpu": platform.processor() or platform.machine(),
                "cores": os.cpu_count(),
                "torch": torch.__version__,
            },
            "data": {"recordings": len(store.recording_ids), "frames_15fps": store.num_frames},
            "loader": bench_loader(store, split.train, 256, repeat * 5),
            "train_step": [bench_step(store, split.train, "cpu", max(3, repeat // 4))],
            "dtw": bench_dtw(64 if args.quick else 256),
        }
        if torch.cuda.is_available():
            torch.set_num_threads(os.cpu_count() or 1)
            results["train_step"].append(bench_step(store, split.train, "cuda", repeat))
    ld, dt = results["loader"], results["dtw"]
    rows = [
        (
            "loader windows/s (T=16, 1 core)",
            f"{ld['vectorized_windows_per_s']:,.0f}",
            f"{ld['loop_windows_per_s']:,.0f} (per-window loop)",
            "target >= 20,000",
        ),
    ]
    for s in results["train_step"]:
        rows.append(
            (
                f"train step s ({s['device']}, B={s['batch']}, T={s['horizon']})",
                f"{s['step_s']:.3f}",
                f"{s['loader_batch_s']:.4f} (loader, same batch)",
                f"{s['params']:,} params",
            )
        )
    rows.append(
        (
            "DTW pairs/s (T=64)",
            f"{dt['vectorized_pairs_per_s']:,.0f}",
            f"{dt['reference_pairs_per_s']:,.1f} (plain reference)",
            "",
        )
    )
    width = max(len(r[0]) for r in rows)
    print(f"{'measure':{width}s}  {'value':>12s}  {'baseline':>34s}  note")
    for r in rows:
        print(f"{r[0]:{width}s}  {r[1]:>12s}  {r[2]:>34s}  {r[3]}")
    out = Path(args.out or "bench/results/train.json")
    atomic_write_text(out, json.dumps(results, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
