"""Ingest throughput per reader: frames/s per core (read + canonicalize, and the whole ingest)
and warehouse bytes per frame.

For each registered reader with a sample writer (the release reader first): write a sample, read it
(CPU time of this one process = per-core rate), write it to a fresh warehouse partition and measure
the bytes per frame on disk; then run the ingest itself (`ingest_source`: read, validate,
write, publish all tables together) for `ingest_frames_per_s`. Best of 3 each.
EgoDex is also measured at its average episode length (264 frames: 829 h / 338k episodes at 30 fps),
row `egodex@264` (200 episodes). Baselines measured in the same run:
- `write_frames_per_s`: the warehouse write alone, so `read_to_write_ratio` < 1 means the write is not
  the bottleneck;
- for the release reader, `raw_h5py_frames_per_s`: reading the same joints.hdf5 arrays with bare h5py
  and nothing else (the I/O floor), and our reader's fraction of it.

    python bench/ingest.py [--json PATH] [--recordings N] [--duration S] [--only NAME ...]
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import h5py  # noqa: E402
import pyarrow as pa  # noqa: E402

from openego_assets import ingest, warehouse  # noqa: E402
from openego_assets.atomic import atomic_write_text  # noqa: E402
from openego_assets.samples import WRITERS, get_writer  # noqa: E402
from openego_assets.sources import get_reader  # noqa: E402
from schemas.records import SourceRoot  # noqa: E402


def _write_sample(name: str, out: Path, recordings: int, duration: float):
    writer = get_writer(name)
    kwargs = {"num_recordings": recordings, "duration_s": duration}
    params = inspect.signature(writer).parameters
    for flag in ("video", "render_video"):  # pose-only ingest: no video to render or read
        if flag in params:
            kwargs[flag] = False
    try:
        return writer(out, seed=0, **kwargs)
    except TypeError:
        return writer(out, seed=0, num_recordings=recordings)


def bench_reader(name: str, recordings: int, duration: float, repeats: int = 3) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        _write_sample(name, tmp / "sample", recordings, duration)
        reader = get_reader(name)
        refs = list(reader.discover(tmp / "sample"))
        best = float("inf")
        datas = []
        for _ in range(repeats):
            t0 = time.process_time()
            datas = [reader.read(r) for r in refs]
            best = min(best, time.process_time() - t0)
        frames = sum(len(d.frames) for d in datas)
        tables = [warehouse.hand_frames_to_arrow(d.recording_id, d.frames) for d in datas]
        write_s = float("inf")
        for _ in range(repeats):
            t0 = time.process_time()
            with warehouse.partition_writer(
                tmp / "wh", "hand_frames", "bench", row_group_size=warehouse.HAND_FRAMES_ROW_GROUP
            ) as w:
                w.write(pa.concat_tables(tables))
            write_s = min(write_s, time.process_time() - t0)
        sources = sorted({d.recording.source for d in datas})  # the release sample holds several
        roots = [SourceRoot(reader=name, root=str(tmp / "sample"))]
        ingest_s = float("inf")
        for _ in range(repeats if frames / best > 1000 else 1):  # detection sources: once
            t0 = time.process_time()
            for source in sources:
                ingest.ingest_source(tmp / "data", source, roots)
            ingest_s = min(ingest_s, time.process_time() - t0)
        size = sum(p.stat().st_size for p in warehouse.table_files(tmp / "wh", "hand_frames", "bench"))
        row = {
            "recordings": len(refs),
            "frames": frames,
            "frames_per_s": frames / best,
            "write_frames_per_s": frames / max(write_s, 1e-9),
            "read_to_write_ratio": (frames / best) / (frames / max(write_s, 1e-9)),
            "ingest_frames_per_s": frames / ingest_s,
            "bytes_per_frame": size / max(frames, 1),
        }
        if name == "openego_release":
            files = sorted((tmp / "sample").glob("*/demo_*/joints.hdf5"))
            t0 = time.process_time()
            for _ in range(repeats):
                for f in files:
                    with h5py.File(f, "r") as h:
                        (
                            h["left_hand"][()],
                            h["right_hand"][()],
                            h["left_hand_visibility"][()],
                            h["right_hand_visibility"][()],
                        )
            raw = (time.process_time() - t0) / repeats
            row["raw_h5py_frames_per_s"] = frames / raw
            row["fraction_of_raw_h5py"] = row["frames_per_s"] / row["raw_h5py_frames_per_s"]
        return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--recordings", type=int, default=6, help="recordings per source sample")
    ap.add_argument("--duration", type=float, default=20.0, help="seconds per recording")
    ap.add_argument("--only", nargs="*", help="reader names to run")
    args = ap.parse_args()
    names = ["openego_release"] + [n for n in WRITERS if n != "openego_release"]
    results: dict[str, dict] = {}
    for name in names:
        if args.only and name not in args.only:
            continue
        try:
            get_writer(name), get_reader(name)
        except (ImportError, AttributeError) as e:
            print(f"skip {name}: {e}", file=sys.stderr)
            continue
        runs = [(name, args.recordings, args.duration)]
        if name == "egodex":
            # EgoDex's mean episode, and enough of them to amortize the per-partition files
            # (~10 ms a source), as a real shard of thousands of episodes does
            runs.append(("egodex@264", 200, 8.8))
        for label, recordings, duration in runs:
            results[label] = bench_reader(name, recordings, duration)
            r = results[label]
            print(
                f"{label:16s} {r['frames']:7d} frames  {r['frames_per_s']:>10,.0f} frames/s/core  "
                f"ingest {r['ingest_frames_per_s']:>10,.0f}  write {r['write_frames_per_s']:>10,.0f} "
                f"frames/s  {r['bytes_per_frame']:6.1f} B/frame",
                flush=True,
            )
    print()
    print(
        "| reader | frames | read frames/s per core | ingest frames/s per core "
        "| warehouse write frames/s | read/write | bytes/frame |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, r in results.items():
        print(
            f"| {name} | {r['frames']} | {r['frames_per_s']:,.0f} | {r['ingest_frames_per_s']:,.0f} | "
            f"{r['write_frames_per_s']:,.0f} | {r['read_to_write_ratio']:.2f} | {r['bytes_per_frame']:.1f} |"
        )
    if "openego_release" in results:
        r = results["openego_release"]
        print(
            f"\nrelease reader at {r['fraction_of_raw_h5py']:.0%} of bare h5py reads "
            f"({r['raw_h5py_frames_per_s']:,.0f} frames/s), same files, same run"
        )
    if args.json:
        atomic_write_text(args.json, json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
