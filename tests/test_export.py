"""`openego export rerun|lerobot`: real files read back by Rerun's and LeRobot's own readers, and the gates."""

from __future__ import annotations

import json
import os
import subprocess
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from api.keys import KeyStore
from bench.warehouse_gen import write_warehouse
from openego_assets.licenses import LICENSES
from openego_assets.samples.motion import generate_recording
from openego_assets.transforms import fisheye
from orchestration.cli.main import app

REPO = Path(__file__).resolve().parent.parent
LEROBOT_PY = REPO / ".cache" / "lerobot-venv" / "bin" / "python"
FPS = 15.0
W, H = 160, 120


def _level(i: int) -> int:
    """The grey level of video frame i: steps of 24, far apart for two passes of a lossy codec."""
    return (i * 24) % 216 + 20


def _write_video(path: Path, n: int) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (W, H))
    for i in range(n):
        w.write(np.full((H, W, 3), _level(i), np.uint8))
    w.release()
    return path


@pytest.fixture(scope="module")
def wh(tmp_path_factory):
    """hocap (one with video, one without), hot3d (fisheye camera), egodex (no derivatives)."""
    data_dir = tmp_path_factory.mktemp("export_wh")
    recs = {}
    for i, (src, native, task) in enumerate(
        [
            ("hocap", "demo_0000", "make coffee"),
            ("hocap", "demo_0001", "tidy the desk"),
            ("hot3d", "P0001_abc", "pour water"),
            ("egodex", "add_remove_lid/0", "slice a tomato"),
        ]
    ):
        rec = generate_recording(
            src, native, seed=300 + i, duration_s=4.0, fps=FPS, width=W, height=H, task=task
        )
        recs[rec.recording_id] = rec
    video = _write_video(data_dir / "videos" / "demo_0000.mp4", len(recs["hocap/demo_0000"].frames))
    recs["hocap/demo_0000"].recording.video_uri = str(video)
    cam = fisheye.camera_model_dict(
        [120.0, 80.0, 60.0, 0.3, -0.1, 0.05, 0, 0, 0, 1e-4, -1e-4, 0, 0, 0, 0], W, H
    )
    recs["hot3d/P0001_abc"].recording.camera_model = json.dumps(cam)
    write_warehouse(data_dir, recs.values(), license_manifest=True, refresh=True)
    store = KeyStore.for_data_dir(data_dir)
    keys = {
        "hocap": store.create("hocap only", ["hocap"], LICENSES)[0],
        "all": store.create("all", list(LICENSES), LICENSES)[0],
    }
    return data_dir, recs, keys


def cli(*args: str) -> tuple[int, str]:
    r = CliRunner().invoke(app, [str(a) for a in args])
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        raise r.exception
    return r.exit_code, r.output


def _rrd_chunks(path: Path) -> dict[str, list[dict]]:
    """Entity path -> rows (dicts of its record batches), read with rerun-sdk's own reader."""
    from rerun.experimental import RrdReader

    out: dict[str, list[dict]] = {}
    for ch in RrdReader(str(path)).store().stream().to_chunks():
        out.setdefault(ch.entity_path, []).extend(ch.to_record_batch().to_pylist())
    return out


def _clip_span(recs, data_dir, source):
    """The API's clips of `source` (id, recording, span) in the index's order."""
    from api.client import OpenEgoClient

    c = OpenEgoClient(data_dir, grants=[source])
    try:
        return list(c.iter_clips(source=source))
    finally:
        c.close()


def test_rerun_export_reads_back(wh, tmp_path):
    data_dir, recs, keys = wh
    out = tmp_path / "hocap.rrd"
    code, text = cli(
        "export", "rerun", "--source", "hocap", "--key", keys["hocap"], "--out", out, "--data-dir", data_dir
    )
    assert code == 0, text
    chunks = _rrd_chunks(out)
    clips = _clip_span(recs, data_dir, "hocap")
    assert clips and all(c.source == "hocap" for c in clips)
    assert "/licenses" in chunks and "hocap: CC-BY-4.0" in chunks["/licenses"][0]["TextDocument:text"][0]
    # ... and beside the file, named after it.
    assert (tmp_path / "hocap.LICENSES.md").read_text() == chunks["/licenses"][0]["TextDocument:text"][0]
    assert LICENSES["hocap"].attribution in (tmp_path / "hocap.ATTRIBUTION").read_text()
    assert not any(p.startswith("/clips/") and "egodex" in p for p in chunks)
    for clip in clips:
        root = f"/clips/{clip.clip_id}"
        truth = recs[clip.recording_id]
        t = truth.frames.t_s
        in_span = np.flatnonzero((t >= clip.t_start) & (t <= clip.t_end))
        rows = chunks[f"{root}/camera/right/joints"]
        times = np.array([r["time"].total_seconds() for r in rows])
        # Time range of the clip on the "time" timeline: exactly its frames, in seconds.
        np.testing.assert_allclose(times, t[in_span], atol=1e-6)
        pinhole = [r for r in chunks[f"{root}/camera/image"] if r.get("Pinhole:image_from_camera")]
        np.testing.assert_allclose(
            np.array(pinhole[0]["Pinhole:image_from_camera"][0])
            .reshape(3, 3)
            .T,  # Rerun stores K column-major
            np.array(truth.recording.intrinsics).reshape(3, 3),
        )
        assert any(clip.label in r["TextLog:text"][0] for r in chunks[f"{root}/primitives"])
        # One frame's joints: the visible ones only, with their joint index, equal to the warehouse.
        k = len(in_span) // 2
        i = in_span[k]
        row = rows[k]
        vis = np.flatnonzero(truth.frames.right_visible[i])
        assert row["Points3D:keypoint_ids"] == vis.tolist()
        np.testing.assert_allclose(
            np.array(row["Points3D:positions"]), truth.frames.right_joints[i, vis], atol=1e-6
        )
        bones = chunks[f"{root}/camera/right/bones"][k]["LineStrips3D:strips"]
        assert all(len(s) == 2 for s in bones)
    # The recording with a video gets JPEG frames (about 2 per second) that decode to its pixels.
    video_clip = next(c for c in clips if c.recording_id == "hocap/demo_0000")
    images = [r for r in chunks[f"/clips/{video_clip.clip_id}/camera/image"] if r.get("EncodedImage:blob")]
    assert images
    first = images[0]
    img = cv2.imdecode(np.frombuffer(bytes(first["EncodedImage:blob"][0]), np.uint8), cv2.IMREAD_COLOR)
    frame = int(round(first["time"].total_seconds() * FPS))
    assert img.shape == (H, W, 3) and abs(float(img.mean()) - _level(frame)) < 10


def test_rerun_hot3d_fisheye_needs_local_only(wh, tmp_path):
    data_dir, recs, _ = wh
    out = tmp_path / "hot3d.rrd"
    args = ("export", "rerun", "--source", "hot3d", "--out", out, "--data-dir", data_dir)
    code, text = cli(*args)
    assert code == 3 and "hot3d" in text and "--local-only" in text and not out.exists()
    code, text = cli(*args, "--local-only")
    assert code == 0, text
    chunks = _rrd_chunks(out)
    assert "Local use only" in chunks["/licenses"][0]["TextDocument:text"][0]
    clip = _clip_span(recs, data_dir, "hot3d")[0]
    truth = recs[clip.recording_id]
    cam = json.loads(truth.recording.camera_model)
    t = truth.frames.t_s
    in_span = np.flatnonzero((t >= clip.t_start) & (t <= clip.t_end))
    hand, k = next(
        (h, k)
        for h in ("left", "right")
        for k, i in enumerate(in_span)
        if getattr(truth.frames, f"{h}_visible")[i].sum() >= 3
    )
    rows = chunks[f"/clips/{clip.clip_id}/camera/image/{hand}"]
    i = in_span[k]
    vis = np.flatnonzero(getattr(truth.frames, f"{hand}_visible")[i])
    expected = fisheye.project_points(getattr(truth.frames, f"{hand}_joints")[i, vis].astype(np.float64), cam)
    assert rows[k]["Points2D:keypoint_ids"] == vis.tolist()
    np.testing.assert_allclose(np.array(rows[k]["Points2D:positions"]), expected, atol=1e-3)
    info = chunks[f"/clips/{clip.clip_id}/info"][0]["TextDocument:text"][0]
    assert "fisheye" in info and "linear part" in info


def test_gates_refuse_ungranted_and_no_derivatives(wh, tmp_path):
    data_dir, _, keys = wh
    out = tmp_path / "x"
    code, text = cli(
        "export",
        "lerobot",
        "--source",
        "egodex",
        "--key",
        keys["hocap"],
        "--out",
        out,
        "--data-dir",
        data_dir,
    )
    assert code == 2 and "not granted" in text
    # Granted, but CC BY-NC-ND: converted joints are a derivative that may not be redistributed.
    code, text = cli(
        "export", "lerobot", "--source", "egodex", "--key", keys["all"], "--out", out, "--data-dir", data_dir
    )
    assert code == 3 and "CC-BY-NC-ND-4.0" in text and "--local-only" in text
    assert not out.exists()
    # No --source: the default grant sees every source, so egodex/hot3d clips are refused as a whole.
    code, text = cli("export", "lerobot", "--out", out, "--data-dir", data_dir)
    assert code == 3 and "egodex" in text and "hot3d" in text and not out.exists()
    code, text = cli(
        "export",
        "lerobot",
        "--sources-allowed",
        "hocap,captaincook4d",
        "--out",
        out,
        "--data-dir",
        data_dir,
        "--no-video",
    )
    assert code == 0, text
    lic = (out / "LICENSES.md").read_text()
    assert "hocap: CC-BY-4.0" in lic and LICENSES["hocap"].license_url in lic and "egodex" not in lic
    assert LICENSES["hocap"].attribution in (out / "ATTRIBUTION").read_text()
    code, text = cli(
        "export",
        "lerobot",
        "--source",
        "egodex",
        "--key",
        keys["all"],
        "--local-only",
        "--out",
        out,
        "--data-dir",
        data_dir,
    )
    assert code == 0, text
    assert "LOCAL USE ONLY" in (out / "README.md").read_text()
    assert "Local use only" in (out / "LICENSES.md").read_text()
    assert "CC-BY-NC-ND-4.0" in (out / "LICENSES.md").read_text()
    # A folder that is not an earlier export is never replaced.
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep")
    code, text = cli("export", "lerobot", "--source", "hocap", "--out", other, "--data-dir", data_dir)
    assert code == 2 and (other / "notes.txt").read_text() == "keep"


_LOAD = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    from ledataset.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    results = []
    for root, probe in json.loads(sys.argv[1]):
        meta = LeRobotDatasetMetadata("openego/test", root=root)
        out = {"video_keys": meta.video_keys, "total_episodes": meta.total_episodes}
        if meta.video_keys:  # decoded by LeRobot itself (torchcodec over ffmpeg)
            out["video_path"] = str(meta.get_video_file_path(0, meta.video_keys[0]))
            ds = LeRobotDataset("openego/test", root=root)
            key = meta.video_keys[0]
            out["frames_decoded"] = {
                str(i): [list(ds[i][key].shape), float(ds[i][key].float().mean())] for i in (0, 3, 7)
            }
        else:
            ds = LeRobotDataset("openego/test", root=root)
            item = ds[probe]
            out.update(
                num_frames=ds.num_frames,
                num_episodes=ds.num_episodes,
                fps=ds.fps,
                shapes={k: list(ds.features[k]["shape"]) for k in ("observation.state", "action")},
                state=[None if np.isnan(v) else v for v in item["observation.state"].tolist()],
                action_shape=list(item["action"].shape),
                episode_index=int(item["episode_index"]),
                frame_index=int(item["frame_index"]),
                task=item["task"],
            )
        results.append(out)
    print("RESULT " + json.dumps(results))
    """
)


def _lerobot_load(work: Path, datasets: list[tuple[Path, int]]) -> list[dict]:
    """Load each (root, probe frame) with LeRobot's own classes, in its separate environment."""
    if not LEROBOT_PY.exists():
        pytest.fail(f"LeRobot's test environment is missing ({LEROBOT_PY}): build it with `make lerobot-env`")
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HOME": str(work / "hf_home")}
    env.pop("PYTHONPATH", None)
    r = subprocess.run(
        [str(LEROBOT_PY), "-c", _LOAD, json.dumps([[str(root), probe] for root, probe in datasets])],
        capture_output=True, text=True, timeout=300, env=env, check=False,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-4000:]
    line = next(x for x in r.stdout.splitlines() if x.startswith("RESULT "))
    return json.loads(line[len("RESULT ") :])


def _spans(recs, clips) -> list[np.ndarray]:
    return [
        np.flatnonzero(
            (recs[c.recording_id].frames.t_s >= c.t_start) & (recs[c.recording_id].frames.t_s <= c.t_end)
        )
        for c in clips
    ]


@pytest.fixture(scope="module")
def lerobot(wh, tmp_path_factory):
    """Two exports (hocap clips without video; the video recording as one episode), loaded by LeRobot."""
    data_dir, recs, keys = wh
    work = tmp_path_factory.mktemp("lerobot")
    clips_out, video_out = work / "lerobot_hocap", work / "lerobot_video"
    code, text = cli(
        "export", "lerobot", "--source", "hocap", "--key", keys["hocap"], "--out", clips_out,
        "--data-dir", data_dir, "--no-video",
    )  # fmt: skip
    assert code == 0, text
    code, text = cli(
        "export", "lerobot", "--task", "make coffee", "--key", keys["hocap"], "--episodes", "recording",
        "--video", "--out", video_out, "--data-dir", data_dir,
    )  # fmt: skip
    assert code == 0, text
    clips = _clip_span(recs, data_dir, "hocap")
    probe_ep = 1
    probe = sum(len(s) for s in _spans(recs, clips)[:probe_ep]) + 2
    loaded = _lerobot_load(work, [(clips_out, probe), (video_out, 0)])
    return {
        "clips_out": clips_out,
        "video_out": video_out,
        "clips": clips,
        "probe": (probe_ep, probe),
        "loaded": loaded,
    }


def test_lerobot_export_loads_with_lerobot(wh, lerobot):
    _, recs, _ = wh
    out, clips, got = lerobot["clips_out"], lerobot["clips"], lerobot["loaded"][0]
    ep, probe = lerobot["probe"]
    spans = _spans(recs, clips)
    total = sum(len(s) for s in spans)
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 15 and info["total_frames"] == total
    assert got["num_frames"] == total and got["num_episodes"] == len(clips) and got["fps"] == 15
    assert got["shapes"] == {"observation.state": [168], "action": [168]} and got["action_shape"] == [168]
    assert got["episode_index"] == ep and got["frame_index"] == 2 and got["task"] == clips[ep].label
    f = recs[clips[ep].recording_id].frames
    i = spans[ep][2]
    expected = np.concatenate(
        [f.left_joints[i].ravel(), f.right_joints[i].ravel(), f.left_visible[i], f.right_visible[i]]
    ).astype(np.float32)
    state = np.array([np.nan if v is None else v for v in got["state"]], np.float32)
    np.testing.assert_array_equal(state, expected)  # NaN where the warehouse has no value, flags as 0/1
    # The next pose is the action; the last frame of an episode has none.
    data = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet")
    s = np.array(data["observation.state"].to_pylist(), np.float32)
    a = np.array(data["action"].to_pylist(), np.float32)
    np.testing.assert_array_equal(a[probe], s[probe + 1])
    end = len(spans[0]) - 1
    assert np.isnan(a[end, :126]).all() and (a[end, 126:] == 0).all()
    tasks = pq.read_table(out / "meta" / "tasks.parquet").to_pandas()
    assert set(tasks.index) == {c.label for c in clips}


def test_lerobot_recording_episodes_with_video(wh, lerobot):
    _, recs, _ = wh
    out, got = lerobot["video_out"], lerobot["loaded"][1]
    truth = recs["hocap/demo_0000"]
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 1 and info["total_frames"] == len(truth.frames)
    feat = info["features"]["observation.images.camera"]
    assert feat["dtype"] == "video" and feat["shape"] == [H, W, 3]
    episodes = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert episodes[0]["videos/observation.images.camera/to_timestamp"] == pytest.approx(
        len(truth.frames) / FPS
    )
    # Every frame of the mp4 is the recording's video frame at that time.
    cap = cv2.VideoCapture(str(out / "videos" / "observation.images.camera" / "chunk-000" / "file-000.mp4"))
    levels = []
    ok, img = cap.read()
    while ok:
        levels.append(float(img.mean()))
        ok, img = cap.read()
    cap.release()
    assert len(levels) == len(truth.frames)
    np.testing.assert_allclose(levels, [_level(i) for i in range(len(levels))], atol=10)
    # The whole recording; each frame's language is the primitive under it, else the task.
    data = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet")
    np.testing.assert_allclose(data["openego.t_s"].to_numpy(), truth.frames.t_s)
    tasks = pq.read_table(out / "meta" / "tasks.parquet").to_pandas()
    names = dict(zip(tasks["task_index"], tasks.index, strict=True))
    t = truth.frames.t_s
    for i in (0, len(t) // 2, len(t) - 1):
        under = [
            p.label for p in sorted(truth.primitives, key=lambda p: p.t_start) if p.t_start <= t[i] <= p.t_end
        ]
        assert names[data["task_index"][i].as_py()] == (under[-1] if under else "make coffee")
    # LeRobot's own dataset class decodes the video: frame i is the recording's frame i (grey level).
    for i, (shape, mean) in got["frames_decoded"].items():
        assert shape == [3, H, W]
        assert abs(mean * 255 - _level(int(i))) < 10, (i, mean * 255, _level(int(i)))
    # LeRobot's metadata class finds the video key and its file.
    assert got["video_keys"] == ["observation.images.camera"] and got["total_episodes"] == 1
    assert (out / got["video_path"]).exists()


def test_one_clip_by_id_and_hidden_clip_is_unknown(wh, tmp_path):
    data_dir, recs, keys = wh
    hocap = _clip_span(recs, data_dir, "hocap")[0]
    egodex = _clip_span(recs, data_dir, "egodex")[0]
    out = tmp_path / "one.rrd"
    code, text = cli(
        "export", "rerun", hocap.clip_id, "--key", keys["hocap"], "--out", out, "--data-dir", data_dir
    )
    assert code == 0, text
    roots = {p.split("/")[2] for p in _rrd_chunks(out) if p.startswith("/clips/")}
    assert roots == {hocap.clip_id}
    # A clip of a source the key may not see: the same answer as an id that does not exist.
    for clip_id in (egodex.clip_id, "bm90LWEtY2xpcA"):
        code, text = cli(
            "export",
            "rerun",
            clip_id,
            "--key",
            keys["hocap"],
            "--out",
            tmp_path / "x.rrd",
            "--data-dir",
            data_dir,
        )
        assert code == 2 and "unknown clip" in text and not (tmp_path / "x.rrd").exists()


def test_lerobot_refuses_mixed_frame_rates(wh, tmp_path):
    from openego_assets.export.episodes import ExportError, load_episodes
    from openego_assets.export.lerobot import export_lerobot

    data_dir, recs, _ = wh
    episodes = load_episodes(data_dir, _clip_span(recs, data_dir, "hocap"))
    other = next(e for e in episodes if e.recording.recording_id != episodes[0].recording.recording_id)
    # A rate measured from timestamps is its whole rate ...
    other.recording = other.recording.model_copy(update={"fps": 15.01})
    info = export_lerobot(
        tmp_path / "measured", episodes, repo_id="t/measured", licenses=LICENSES, video=False
    )
    assert info["fps"] == 15
    # ... but two rates make no one dataset.
    other.recording = other.recording.model_copy(update={"fps": 30.0})
    with pytest.raises(ExportError, match="different frame rates"):
        export_lerobot(tmp_path / "mixed", episodes, repo_id="t/mixed", licenses=LICENSES)
    assert not (tmp_path / "mixed").exists()
