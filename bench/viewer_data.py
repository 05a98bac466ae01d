"""A small warehouse for the clip viewer's tests and screenshot: a video, no video, a fisheye camera.

- hocap/demo_0000, hocap/demo_0001: rendered MP4s (pinhole K), so frames show the skeleton on video;
- egodex/add_remove_lid/0: no video (the skeleton on a blank canvas);
- hot3d/P0001_0a2c3f: no video, a FisheyeRadTanThinPrism camera model (HOT3D's), so projection
  goes through `transforms.fisheye.project_points`.

The primitives of hocap/demo_0000 also get `primitive_scores` rows with chosen numbers (the viewer
shows a primitive's numeric scores).
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa

from bench.warehouse_gen import write_warehouse
from openego_assets import warehouse
from openego_assets.recording import RecordingData
from openego_assets.render.clip_data import SCORES_TABLE
from openego_assets.samples.motion import generate_recording
from openego_assets.samples.render import render_recording_video
from openego_assets.transforms import fisheye
from schemas.records import PrimitiveScore
from schemas.tables import TABLES

VIEWER_RECORDINGS = [
    ("hocap", "demo_0000", "make coffee", True),
    ("hocap", "demo_0001", "tidy the desk", True),
    ("egodex", "add_remove_lid/0", "pour water", False),
    ("hot3d", "P0001_0a2c3f", "make coffee", False),
]
# f, cx, cy, k0..k5, p0, p1, s0..s3 (15 values, as Aria calibrations store them): a mild fisheye.
FISHEYE_PARAMS = [230.0, 160.0, 120.0, 0.08, -0.02, 0.0, 0.0, 0.0, 0.0, 1e-4, -1e-4, 0.0, 0.0, 0.0, 0.0]


def build_viewer_warehouse(
    data_dir: str | Path, *, width: int = 320, height: int = 240, duration_s: float = 5.0, fps: float = 10.0
) -> dict[str, RecordingData]:
    data_dir = Path(data_dir)
    truth: dict[str, RecordingData] = {}
    for i, (src, native, task, video) in enumerate(VIEWER_RECORDINGS):
        rec = generate_recording(
            src, native, seed=300 + i, duration_s=duration_s, fps=fps, width=width, height=height, task=task
        )
        if src == "hot3d":
            model = fisheye.camera_model_dict(FISHEYE_PARAMS, width, height, label="camera-rgb")
            rec.recording.camera_model = json.dumps(model)
            rec.recording.intrinsics = fisheye.pinhole_intrinsics(model).reshape(-1).tolist()
        if video:
            path = render_recording_video(rec, data_dir / "videos" / src / f"{native}.mp4")
            rec.recording.video_uri = str(path.resolve())
        truth[rec.recording_id] = rec
    write_warehouse(data_dir, truth.values(), license_manifest=True, refresh=True)
    # Scores for one recording's primitives (numbers chosen, not computed), in the table's own schema.
    scored = truth["hocap/demo_0000"].primitives
    rows = [
        PrimitiveScore(
            primitive_id=p.primitive_id,
            recording_id=p.recording_id,
            origin=p.origin,
            actor=p.actor,
            actor_agreement=round(0.5 + 0.1 * i, 3),
            onset_drift_s=0.1 * i,
            end_drift_s=-0.1 * i,
            coverage=1.0,
            t_start_refined=p.t_start,
            t_end_refined=p.t_end,
            actor_refined=p.actor,
            scorer="viewer-test",
        ).model_dump()
        for i, p in enumerate(scored)
    ]
    warehouse.write_partition(
        data_dir, SCORES_TABLE, "hocap", pa.Table.from_pylist(rows, schema=TABLES[SCORES_TABLE])
    )
    warehouse.refresh_catalog(data_dir)
    return truth
