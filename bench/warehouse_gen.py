"""The one generator of small warehouses for tests and benchmarks (never used by the product).

Recordings come from `samples.motion.generate_recording` (motion follows primitives), so every
table the ingest pipeline writes can be checked against a known truth. Two front ends share one
writer: `build_sample_warehouse` (N recordings cycling over sources, splits, optional rendered
videos; the training tests and bench/train.py) and `build_api_warehouse` (a fixed set of ids,
including hostile ones, plus the license manifest and the catalog; the API tests).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import pyarrow as pa

from openego_assets import warehouse
from openego_assets.licenses import LICENSES
from openego_assets.recording import RecordingData
from openego_assets.samples.motion import generate_recording
from openego_assets.samples.render import render_recording_video
from openego_assets.tasks import tasks_table
from schemas.tables import LICENSE_MANIFEST, PRIMITIVES, RECORDINGS, SPLITS

DEFAULT_SOURCES = ("hoi4d", "egodex", "hocap")

# (source, native id, task): three recordings per source in a few sources, plus odd ids.
API_RECORDINGS = [
    ("hocap", "demo_0000", "make coffee"),
    ("hocap", "demo_0001", "tidy the desk"),
    ("hocap", "demo_0002", "pour water"),
    ("egodex", "add_remove_lid/0", "make coffee"),
    ("egodex", "add_remove_lid/1", "tidy the desk"),
    ("egodex", "basic_pick_place/'; DROP TABLE clips; --", "fix a shelf"),
    ("hoi4d", "ZY20210800001/H1/C1/N19/S100/s01/T1", "pour water"),
    ("captaincook4d", "1_7", "make coffee"),
    ("captaincook4d", "9_2", "slice a tomato"),
    ("holoassist", "R007-7July-DSLR", "fix a shelf"),
]


def write_warehouse(
    data_dir: str | Path,
    recordings: Iterable[RecordingData],
    *,
    heldout: set[str] | None = None,
    license_manifest: bool = False,
    row_group_size: int | None = None,
    refresh: bool = False,
) -> None:
    """Write recordings, tasks, hand_frames and primitives per source, in recording-id order.

    `heldout`: also write `splits` (these ids held out, the rest train). `license_manifest`: one
    row per source from `licenses.LICENSES`. `refresh`: (re)build the catalog at the end.
    """
    data_dir = Path(data_dir)
    by_source: dict[str, list[RecordingData]] = {}
    for rec in recordings:
        by_source.setdefault(rec.recording.source, []).append(rec)
    for src, recs in sorted(by_source.items()):
        recs = sorted(recs, key=lambda r: r.recording_id)
        rows = [r.recording.model_dump() for r in recs]
        rec_table = pa.Table.from_pylist(rows, schema=RECORDINGS)
        warehouse.write_partition(data_dir, "recordings", src, rec_table)
        warehouse.write_partition(data_dir, "tasks", src, tasks_table(rec_table))  # as the ingest does
        prims = [p.model_dump() for r in recs for p in r.primitives]
        warehouse.write_partition(data_dir, "primitives", src, pa.Table.from_pylist(prims, schema=PRIMITIVES))
        with warehouse.partition_writer(data_dir, "hand_frames", src, row_group_size=row_group_size) as w:
            w.write(
                pa.concat_tables([warehouse.hand_frames_to_arrow(r.recording_id, r.frames) for r in recs])
            )
        if heldout is not None:
            splits = [
                {"recording_id": r.recording_id, "split": "heldout" if r.recording_id in heldout else "train"}
                for r in recs
            ]
            warehouse.write_partition(data_dir, "splits", src, pa.Table.from_pylist(splits, schema=SPLITS))
    if license_manifest:
        for src, lic in LICENSES.items():
            table = pa.Table.from_pylist([lic.model_dump()], schema=LICENSE_MANIFEST)
            warehouse.write_partition(data_dir, "license_manifest", src, table)
    if refresh:
        warehouse.refresh_catalog(data_dir)


def build_sample_warehouse(
    data_dir: str | Path,
    *,
    num_recordings: int = 24,
    duration_s: float = 12.0,
    fps: float = 30.0,
    width: int = 160,
    height: int = 120,
    seed: int = 0,
    sources: tuple[str, ...] = DEFAULT_SOURCES,
    heldout_every: int = 5,
    num_videos: int | None = None,
) -> list[RecordingData]:
    """Generate, render and write `num_recordings` recordings; every `heldout_every`-th is held out.

    The first `num_videos` recordings (default: all) get a rendered MP4 as video_uri, the others
    a null video_uri (rendering is the slow part).
    """
    data_dir = Path(data_dir)
    truths = []
    for i in range(num_recordings):
        src = sources[i % len(sources)]
        truth = generate_recording(
            src,
            f"rec_{i:03d}",
            seed=seed * 1000 + i,
            duration_s=duration_s,
            fps=fps,
            width=width,
            height=height,
        )
        if num_videos is None or i < num_videos:
            path = render_recording_video(truth, data_dir / "videos" / src / f"rec_{i:03d}.mp4")
            truth.recording.video_uri = str(path.resolve())
        truths.append(truth)
    heldout = {t.recording_id for i, t in enumerate(truths) if i % heldout_every == heldout_every - 1}
    write_warehouse(data_dir, truths, heldout=heldout)
    return truths


def build_large_warehouse(
    data_dir: str | Path,
    *,
    frames: int,
    duration_s: float = 12.0,
    fps: float = 30.0,
    base_recordings: int = 24,
    seed: int = 0,
    sources: tuple[str, ...] = DEFAULT_SOURCES,
    heldout_every: int = 5,
    recordings_per_file: int = 128,
) -> int:
    """A warehouse of about `frames` hand frames, written in bounded memory (no videos).

    `base_recordings` generated recordings are repeated under new ids (`<source>/big_<i:07d>`)
    until `frames` is reached; each source's hand_frames are written as files of
    `recordings_per_file` recordings with the ingest's row-group size. Returns the frame count."""
    data_dir = Path(data_dir)
    base = [
        generate_recording(sources[0], f"base_{i:03d}", seed=seed * 1000 + i, duration_s=duration_s, fps=fps)
        for i in range(base_recordings)
    ]
    base_frames = [warehouse.hand_frames_to_arrow(b.recording_id, b.frames) for b in base]
    per_rec = len(base[0].frames)
    total = max(1, -(-frames // per_rec))
    written = 0
    for k, src in enumerate(sources):
        ids = list(range(k, total, len(sources)))
        rec_rows, prim_rows, split_rows = [], [], []
        with warehouse.partition_writer(
            data_dir, "hand_frames", src, row_group_size=warehouse.HAND_FRAMES_ROW_GROUP
        ) as w:
            chunk: list[pa.Table] = []
            for n, i in enumerate(ids):
                b = i % base_recordings
                native = f"big_{i:07d}"
                rid = f"{src}/{native}"
                t = base_frames[b]
                chunk.append(
                    t.set_column(0, "recording_id", pa.repeat(pa.scalar(rid, pa.string()), t.num_rows))
                )
                rec = base[b].recording.model_copy(
                    update={"recording_id": rid, "source": src, "native_id": native}
                )
                rec_rows.append(rec.model_dump())
                prim_rows += [
                    p.model_dump() | {"recording_id": rid, "primitive_id": f"{rid}#{j}"}
                    for j, p in enumerate(base[b].primitives)
                ]
                split_rows.append(
                    {
                        "recording_id": rid,
                        "split": "heldout" if i % heldout_every == heldout_every - 1 else "train",
                    }
                )
                written += t.num_rows
                if len(chunk) == recordings_per_file or n == len(ids) - 1:
                    w.write(pa.concat_tables(chunk))
                    chunk = []
        warehouse.write_partition(
            data_dir, "recordings", src, pa.Table.from_pylist(rec_rows, schema=RECORDINGS)
        )
        warehouse.write_partition(
            data_dir, "primitives", src, pa.Table.from_pylist(prim_rows, schema=PRIMITIVES)
        )
        warehouse.write_partition(data_dir, "splits", src, pa.Table.from_pylist(split_rows, schema=SPLITS))
    return written


def build_api_warehouse(data_dir: str | Path) -> dict[str, RecordingData]:
    """The API tests' warehouse (API_RECORDINGS, license manifest, catalog); the truth by recording id."""
    truth: dict[str, RecordingData] = {}
    for i, (src, native, task) in enumerate(API_RECORDINGS):
        rec = generate_recording(
            src, native, seed=100 + i, duration_s=6.0, fps=15.0, task=task, occlusions=True
        )
        truth[rec.recording_id] = rec
    write_warehouse(data_dir, truth.values(), license_manifest=True, row_group_size=64, refresh=True)
    return truth


def main() -> None:  # pragma: no cover - convenience entry point
    import argparse

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("data_dir")
    ap.add_argument("--num-recordings", type=int, default=24)
    ap.add_argument("--duration-s", type=float, default=12.0)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    build_sample_warehouse(a.data_dir, num_recordings=a.num_recordings, duration_s=a.duration_s, seed=a.seed)
    print(f"wrote {a.num_recordings} recordings to {a.data_dir}")


if __name__ == "__main__":  # pragma: no cover
    main()
