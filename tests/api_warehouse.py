"""A small real warehouse for the API tests, built from motion.generate_recording truth."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa

from openego_assets import warehouse
from openego_assets.licenses import LICENSES
from openego_assets.recording import RecordingData
from openego_assets.samples.motion import generate_recording
from schemas.tables import LICENSE_MANIFEST, PRIMITIVES, RECORDINGS

# (source, native id, task): three recordings per source in a few sources, plus odd ids.
RECORDINGS_SPEC = [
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


def build_warehouse(data_dir: Path) -> dict[str, RecordingData]:
    """Write recordings, hand_frames, primitives, license_manifest; return the truth by recording id."""
    truth: dict[str, RecordingData] = {}
    for i, (src, native, task) in enumerate(RECORDINGS_SPEC):
        rec = generate_recording(
            src, native, seed=100 + i, duration_s=6.0, fps=15.0, task=task, occlusions=True
        )
        truth[rec.recording_id] = rec
    for src in sorted({s for s, _, _ in RECORDINGS_SPEC}):
        recs = sorted((r for r in truth.values() if r.recording.source == src), key=lambda r: r.recording_id)
        rows = [r.recording.model_dump() for r in recs]
        warehouse.write_partition(data_dir, "recordings", src, pa.Table.from_pylist(rows, schema=RECORDINGS))
        prims = [p.model_dump() for r in recs for p in r.primitives]
        warehouse.write_partition(data_dir, "primitives", src, pa.Table.from_pylist(prims, schema=PRIMITIVES))
        frames = [warehouse.hand_frames_to_arrow(r.recording_id, r.frames) for r in recs]
        with warehouse.partition_writer(data_dir, "hand_frames", src, row_group_size=64) as w:
            w.write(pa.concat_tables(frames))
    for src, lic in LICENSES.items():
        table = pa.Table.from_pylist([lic.model_dump()], schema=LICENSE_MANIFEST)
        warehouse.write_partition(data_dir, "license_manifest", src, table)
    warehouse.refresh_catalog(data_dir)
    return truth


class LiveServer:
    """uvicorn serving `app` on 127.0.0.1 on a free port, in a thread (real sockets, real HTTP)."""

    def __init__(self, app):
        import socket

        import uvicorn

        from api.server import uvicorn_config

        sock = socket.socket()
        sock.bind(("127.0.0.1", 0))
        self.port = sock.getsockname()[1]
        sock.close()
        self.url = f"http://127.0.0.1:{self.port}"
        settings = app.state.service.settings.model_copy(update={"host": "127.0.0.1"})
        self.server = uvicorn.Server(uvicorn_config(app, settings, port=self.port))

    def __enter__(self) -> LiveServer:
        import threading
        import time

        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.02)
        return self

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)
