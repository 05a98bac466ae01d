"""Peak memory of the training loaders: the streaming loader (training/stream.py) on a large
warehouse against the in-memory store (training.data.load_store) on a smaller one, where it fits.

Each measurement runs in its own child process (`--child`) and reports its peak RSS
(resource.getrusage ru_maxrss, the kernel's high-water mark, so nothing between samples is
missed), its setup time and its windows/s over `--batches` batches of `--batch-size`. A child
that only imports the same modules gives the interpreter + torch baseline. The in-memory
loader's peak on the large warehouse is extrapolated linearly from its measured growth over the
baseline per source frame (its arrays are per frame); the streaming loader is measured on both
sizes, so its (flat) growth with the warehouse is measured, not assumed.

Warehouses come from bench.warehouse_gen.build_large_warehouse (no videos: the images are blank,
so both loaders hold image arrays of the configured size). Prints a Markdown table, writes JSON
(default bench/results/train_stream.json).

Usage: .venv/bin/python bench/train_stream.py [--frames 10000000] [--memory-frames 500000]
       [--batches 200] [--work-dir DIR] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run as a script: `bench` imports

ROOT = Path(__file__).resolve().parent.parent


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def child(kind: str, data_dir: str, batches: int, batch_size: int, image_size: int, buffer: int) -> dict:
    """One measurement in this process; returns what main() tabulates."""
    import numpy as np
    import torch

    from training.config import TrainConfig
    from training.distributed import DistEnv
    from training.loaders import MemoryLoader
    from training.stream import StreamLoader
    from training.train import prepare_data

    torch.set_num_threads(1)
    cfg = TrainConfig(
        data_dir=data_dir,
        batch_size=batch_size,
        image_size=image_size,
        use_image=False,
        text_encoder="hash",
        text_dim=32,
        stream_buffer_recordings=buffer,
    )
    if kind == "baseline":
        return {"kind": kind, "peak_rss_mb": _peak_rss_mb()}
    t0 = time.perf_counter()
    loader: MemoryLoader | StreamLoader
    loader = StreamLoader(cfg, DistEnv()) if kind == "stream" else MemoryLoader(*prepare_data(cfg), cfg)
    setup_s = time.perf_counter() - t0
    checksum = 0.0
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(batches):
        b, _, _ = loader.next_batch()
        checksum += float(np.abs(b.target).sum())  # touch the batch
    loop_s, loop_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    out = {
        "kind": kind,
        "peak_rss_mb": _peak_rss_mb(),
        "setup_s": setup_s,
        "windows_per_s": batches * batch_size / loop_s,
        "windows_per_cpu_s": batches * batch_size / loop_cpu_s,  # less sensitive to a shared machine
        "batches": batches,
        "batch_size": batch_size,
        "checksum": checksum,
    }
    if isinstance(loader, StreamLoader):
        out["max_buffered_recordings"] = loader.max_buffered
    return out


def _run_child(kind: str, data_dir: Path, a: argparse.Namespace) -> dict:
    cmd = [
        sys.executable, str(Path(__file__).resolve()), "--child", kind, "--data-dir", str(data_dir),
        "--batches", str(a.batches), "--batch-size", str(a.batch_size), "--image-size", str(a.image_size),
        "--buffer", str(a.buffer),
    ]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=a.child_timeout_s, env=env, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"child {kind} on {data_dir} failed:\n{res.stderr[-4000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _warehouse(path: Path, frames: int) -> int:
    from bench.warehouse_gen import build_large_warehouse
    from openego_assets import warehouse

    marker = path / "frames.txt"
    if marker.exists():
        return int(marker.read_text())
    t0 = time.perf_counter()
    n = build_large_warehouse(path, frames=frames)
    marker.write_text(str(n))
    files = sorted(warehouse.table_dir(path, "hand_frames").rglob("*.parquet"))
    size = sum(f.stat().st_size for f in files)
    print(
        f"built {path}: {n:,} frames, {size / 1e6:,.0f} MB of hand_frames, {time.perf_counter() - t0:.0f} s"
    )
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=10_000_000, help="source frames of the large warehouse")
    ap.add_argument("--memory-frames", type=int, default=500_000, help="the warehouse load_store is run on")
    ap.add_argument("--batches", type=int, default=200)
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--buffer", type=int, default=64, help="stream shuffle buffer, recordings")
    ap.add_argument("--work-dir", help="keep the generated warehouses here (reused when present)")
    ap.add_argument("--out", default="bench/results/train_stream.json")
    ap.add_argument("--quick", action="store_true", help="60k / 20k frames, 20 batches: proves it runs")
    ap.add_argument("--child-timeout-s", type=float, default=3600)
    ap.add_argument("--child", choices=["baseline", "memory", "stream"], help=argparse.SUPPRESS)
    ap.add_argument("--data-dir", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        print(json.dumps(child(a.child, a.data_dir, a.batches, a.batch_size, a.image_size, a.buffer)))
        return
    if a.quick:
        a.frames, a.memory_frames, a.batches = 60_000, 20_000, 20

    from openego_assets.atomic import atomic_write_text

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(a.work_dir) if a.work_dir else Path(tmp)
        small_dir, large_dir = work / f"wh-{a.memory_frames}", work / f"wh-{a.frames}"
        small_n, large_n = _warehouse(small_dir, a.memory_frames), _warehouse(large_dir, a.frames)
        for d in (small_dir, large_dir):  # the stream's statistics cache: the first runs are cold
            shutil.rmtree(d / "cache" / "train_stats", ignore_errors=True)
        base = _run_child("baseline", small_dir, a)
        runs = {
            "memory_small": _run_child("memory", small_dir, a),
            "stream_small": _run_child("stream", small_dir, a),
            "stream_large": _run_child("stream", large_dir, a),
            # Again on the same warehouse: the statistics pass comes from its per-shard cache.
            "stream_large_cached": _run_child("stream", large_dir, a),
        }
    b = base["peak_rss_mb"]
    per_frame = (runs["memory_small"]["peak_rss_mb"] - b) / small_n
    extrapolated = b + per_frame * large_n
    results = {
        "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count()},
        "settings": {k: getattr(a, k) for k in ("batches", "batch_size", "image_size", "buffer")},
        "frames": {"small": small_n, "large": large_n},
        "baseline_rss_mb": b,
        "runs": runs,
        "memory_large_extrapolated_rss_mb": extrapolated,
        "memory_bytes_per_frame": per_frame * 2**20,
    }
    rows = [
        ("interpreter + imports", "-", f"{b:,.0f}", "-", "-", "-"),
        ("load_store (memory)", f"{small_n:,}", f"{runs['memory_small']['peak_rss_mb']:,.0f}",
         f"{runs['memory_small']['setup_s']:.1f}", f"{runs['memory_small']['windows_per_s']:,.0f}",
         f"{runs['memory_small']['windows_per_cpu_s']:,.0f}"),
        ("load_store (memory), extrapolated", f"{large_n:,}", f"{extrapolated:,.0f}", "-", "-", "-"),
        ("stream", f"{small_n:,}", f"{runs['stream_small']['peak_rss_mb']:,.0f}",
         f"{runs['stream_small']['setup_s']:.1f}", f"{runs['stream_small']['windows_per_s']:,.0f}",
         f"{runs['stream_small']['windows_per_cpu_s']:,.0f}"),
        ("stream", f"{large_n:,}", f"{runs['stream_large']['peak_rss_mb']:,.0f}",
         f"{runs['stream_large']['setup_s']:.1f}", f"{runs['stream_large']['windows_per_s']:,.0f}",
         f"{runs['stream_large']['windows_per_cpu_s']:,.0f}"),
        ("stream, statistics cached", f"{large_n:,}", f"{runs['stream_large_cached']['peak_rss_mb']:,.0f}",
         f"{runs['stream_large_cached']['setup_s']:.1f}",
         f"{runs['stream_large_cached']['windows_per_s']:,.0f}",
         f"{runs['stream_large_cached']['windows_per_cpu_s']:,.0f}"),
    ]  # fmt: skip
    print(
        f"\nbatch {a.batch_size}, {a.batches} batches, image {a.image_size}, stream buffer {a.buffer} recordings\n"
    )
    print("| loader | source frames | peak RSS MB | setup s | windows/s | windows per CPU s |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")
    out = Path(a.out)
    atomic_write_text(out, json.dumps(results, indent=2))
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
