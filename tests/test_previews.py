"""Previews in the ingestion asset's metadata (issue 13), read back from a real materialization."""

from __future__ import annotations

import base64
import re

import cv2
import numpy as np
import pytest
from dagster import AssetKey, materialize

from openego_assets import quality, warehouse
from openego_assets.render import overlay
from orchestration.assets.ingestion import INGESTION_ASSETS
from orchestration.assets.previews import preview_metadata
from orchestration.resources import OpenEgoResource, save_platform_config
from schemas.records import PlatformConfig, SourceRoot
from schemas.sources import SOURCE_IDS

DATA_URI = re.compile(r"data:(image/(?:png|jpeg));base64,([A-Za-z0-9+/=]+)\)")


def _images(md: str) -> list[np.ndarray]:
    out = []
    for _, b64 in DATA_URI.findall(md):
        img = cv2.imdecode(np.frombuffer(base64.b64decode(b64), np.uint8), cv2.IMREAD_COLOR)
        assert img is not None
        out.append(img)
    return out


def _skeleton_pixels(img: np.ndarray) -> int:
    d = lambda bgr: (np.abs(img.astype(int) - np.array(bgr)).sum(axis=2) < 90).sum()  # noqa: E731 (JPEG)
    return int(d(overlay.LEFT_BGR) + d(overlay.RIGHT_BGR))


def test_materialization_metadata_has_overlay_frames_and_charts(release_sample, tmp_path, dagster_instance):
    root, truth = release_sample
    cfg = PlatformConfig(
        data_dir=str(tmp_path / "wh"),
        sources={s: [SourceRoot(reader="openego_release", root=str(root))] for s in SOURCE_IDS},
    )
    resource = OpenEgoResource(config_path=str(save_platform_config(cfg, tmp_path / "openego.yaml")))
    result = materialize(
        INGESTION_ASSETS,
        partition_key="hocap-000",
        resources={"openego": resource},
        instance=dagster_instance,
    )
    assert result.success
    mats = {m.asset_key: m for m in result.asset_materializations_for_node("ingest_source")}
    frames_meta = mats[AssetKey("hand_frames")].metadata
    assert "preview_error" not in frames_meta
    md = frames_meta["overlay_frames"].value
    shots = _images(md)
    n_recordings = sum(1 for rid in truth if rid.startswith("hocap/"))
    assert len(shots) == min(3, n_recordings) and "(video)" in md
    assert all(s.shape[1] <= 320 for s in shots)
    assert all(_skeleton_pixels(s) > 30 for s in shots)
    (vis,) = _images(frames_meta["visibility_chart"].value)
    assert vis.shape[0] > 100 and vis.shape[1] == 400
    (quar,) = _images(mats[AssetKey("quarantine")].metadata["quarantine_chart"].value)
    assert quar.size > 0
    # The stored event log has them too (what the UI shows).
    stored = dagster_instance.fetch_materializations(AssetKey("hand_frames"), limit=1).records[0]
    assert "overlay_frames" in stored.asset_materialization.metadata


class _Log:
    def __init__(self):
        self.warnings: list[str] = []

    def warning(self, msg: str) -> None:
        self.warnings.append(msg)


def test_a_preview_that_cannot_be_drawn_is_a_warning_and_a_reason_not_a_failure(tmp_path):
    from bench.viewer_data import build_viewer_warehouse

    build_viewer_warehouse(tmp_path)
    recs = warehouse.read_table(tmp_path, "recordings", ["hocap"])
    frames = quality.frame_stats(warehouse.read_table(tmp_path, "hand_frames", ["hocap"]), "hocap")
    for f in warehouse.table_files(tmp_path, "hand_frames", "hocap"):
        f.write_bytes(b"not parquet")  # what the preview reads after publish is broken
    log = _Log()
    meta = preview_metadata(tmp_path, "hocap", recs, frames, ["bad file"], log)
    assert "preview_error" in meta["hand_frames"] and "overlay_frames" not in meta["hand_frames"]
    assert log.warnings and "hocap" in log.warnings[0]
    assert "quarantine_chart" in meta["quarantine"]
    # A bug is not swallowed.
    with pytest.raises(AttributeError):
        preview_metadata(tmp_path, "hocap", None, frames, [], log)  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        preview_metadata(tmp_path, "hocap", recs, frames, [1], log)  # type: ignore[list-item]
