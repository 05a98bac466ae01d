"""A small warehouse of generated recordings (motion follows primitives) for tests, benches and demos.

Writes the same tables the ingest pipeline produces: recordings, hand_frames, primitives, splits,
with each recording's video rendered at a small size.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa

from openego_assets import warehouse
from openego_assets.samples.motion import generate_recording
from openego_assets.samples.render import render_recording_video
from schemas.tables import PRIMITIVES, RECORDINGS, SPLITS

DEFAULT_SOURCES = ("hoi4d", "egodex", "hocap")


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
) -> list:
    """Generate, render and write `num_recordings` recordings; every `heldout_every`-th is held out.

    The first `num_videos` recordings (default: all) get a rendered MP4 as video_uri, the others
    a null video_uri (rendering is the slow part).
    """
    data_dir = Path(data_dir)
    truths = []
    by_source: dict[str, list] = {s: [] for s in sources}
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
        by_source[src].append((i, truth))
    for src, items in by_source.items():
        if not items:
            continue
        recs = [t.recording.model_dump() for _, t in items]
        warehouse.write_partition(data_dir, "recordings", src, pa.Table.from_pylist(recs, schema=RECORDINGS))
        warehouse.write_partition(
            data_dir,
            "hand_frames",
            src,
            [warehouse.hand_frames_to_arrow(t.recording_id, t.frames) for _, t in items],
        )
        prims = [p.model_dump() for _, t in items for p in t.primitives]
        warehouse.write_partition(data_dir, "primitives", src, pa.Table.from_pylist(prims, schema=PRIMITIVES))
        splits = [
            {
                "recording_id": t.recording_id,
                "split": "heldout" if i % heldout_every == heldout_every - 1 else "train",
            }
            for i, t in items
        ]
        warehouse.write_partition(data_dir, "splits", src, pa.Table.from_pylist(splits, schema=SPLITS))
    return truths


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
