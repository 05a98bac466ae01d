"""LeRobotDataset v3.0 folders of exported episodes, written with pyarrow (format: docs/exports.md).

    <out>/meta/info.json                                  codebase_version "v3.0", fps, features
    <out>/meta/tasks.parquet                              task string (index) -> task_index
    <out>/meta/episodes/chunk-000/file-000.parquet        one row per episode
    <out>/meta/stats.json                                 NaN-aware min/max/mean/std/count
    <out>/data/chunk-000/file-000.parquet                 one row per frame
    <out>/videos/observation.images.camera/chunk-000/file-000.mp4   (when every episode has video)
    <out>/README.md, LICENSES.md, ATTRIBUTION             dataset card and the sources' licenses

`observation.state` (float32, 168) is both hands' 42 joints x (x, y, z) in the camera frame in
metres (left hand's 21 first, MANO-21 order), then the 42 visibility flags as 0/1. A joint with no
value stays NaN with its flag 0, as in the warehouse. `action` is the next frame's state; the
last frame of an episode has no next frame, so its action is all NaN with flags 0 (never a copy).
The language of a frame (`task_index`) is its clip's primitive label, or for recording episodes
the primitive under the frame, else the recording's task.
"""

from __future__ import annotations

import json
import logging
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from openego_assets.atomic import replace_dir, temp_dir_for
from openego_assets.export import gates
from openego_assets.export.episodes import Episode, ExportError
from openego_assets.export.video import video_frames_at
from schemas.joints import HANDS, JOINT_NAMES, NUM_JOINTS
from schemas.records import LicenseInfo

log = logging.getLogger(__name__)

CODEBASE_VERSION = "v3.0"
ROBOT_TYPE = "human_hands_mano21"
STATE_KEY = "observation.state"
ACTION_KEY = "action"
VIDEO_KEY = "observation.images.camera"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
VIDEO_CODEC = "mp4v"  # MPEG-4 Part 2: what OpenCV writes here, and what LeRobot's FFmpeg-based decoders read
STATE_DIM = 2 * NUM_JOINTS * 3 + 2 * NUM_JOINTS

STATE_NAMES: list[str] = [f"{h}_{j}_{a}" for h in HANDS for j in JOINT_NAMES for a in "xyz"] + [
    f"{h}_{j}_visible" for h in HANDS for j in JOINT_NAMES
]


def episode_state(e: Episode) -> np.ndarray:
    """(T, 168) float32: left then right joints (x, y, z), then left then right visibility."""
    f = e.frames
    n = len(f)
    return np.concatenate(
        [
            f.left_joints.reshape(n, -1),
            f.right_joints.reshape(n, -1),
            f.left_visible.astype(np.float32),
            f.right_visible.astype(np.float32),
        ],
        axis=1,
    ).astype(np.float32)


def next_action(state: np.ndarray) -> np.ndarray:
    """The next frame's state; the last frame has none (NaN joints, flags 0)."""
    action = np.empty_like(state)
    action[:-1] = state[1:]
    action[-1, : 2 * NUM_JOINTS * 3] = np.nan
    action[-1, 2 * NUM_JOINTS * 3 :] = 0.0
    return action


def _fixed(values: np.ndarray, dim: int) -> pa.FixedSizeListArray:
    return pa.FixedSizeListArray.from_arrays(
        pa.array(np.ascontiguousarray(values, np.float32).reshape(-1)), dim
    )


def _stats(values: np.ndarray) -> dict[str, list[float]]:
    """NaN-aware per-dimension statistics; a dimension with no value at all gets NaN."""
    v = np.asarray(values, np.float64).reshape(len(values), -1)
    have = np.isfinite(v)
    count = have.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        safe = np.where(have, v, 0.0)
        mean = np.where(count > 0, safe.sum(0) / np.maximum(count, 1), np.nan)
        var = np.where(count > 0, (np.where(have, v - mean, 0.0) ** 2).sum(0) / np.maximum(count, 1), np.nan)
        lo = np.where(count > 0, np.where(have, v, np.inf).min(0), np.nan)
        hi = np.where(count > 0, np.where(have, v, -np.inf).max(0), np.nan)
    return {
        "min": lo.tolist(),
        "max": hi.tolist(),
        "mean": mean.tolist(),
        "std": np.sqrt(var).tolist(),
        "count": [int(len(v))],
    }


def _tasks_table(tasks: dict[str, int]) -> pa.Table:
    """meta/tasks.parquet as LeRobot reads it (`pd.read_parquet`): the task string is the pandas
    index, `task_index` the one column. The pandas metadata says which column is the index."""
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
            {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
    }  # fmt: skip
    schema = pa.schema(
        [pa.field("task_index", pa.int64()), pa.field("__index_level_0__", pa.string())],
        metadata={b"pandas": json.dumps(pandas_meta).encode()},
    )
    return pa.table([list(tasks.values()), list(tasks.keys())], schema=schema)


def _write_parquet(table: pa.Table, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path, compression="snappy")


class _VideoWriter:
    """All episodes' frames, one after the other, into one mp4 (LeRobot v3 concatenates episodes)."""

    def __init__(self, path: Path, fps: float):
        self.path = path
        self.fps = fps
        self.size: tuple[int, int] | None = None
        self.frames = 0
        self._w: cv2.VideoWriter | None = None

    def add(self, bgr: np.ndarray) -> None:
        if self._w is None:
            self.size = (bgr.shape[1], bgr.shape[0])
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._w = cv2.VideoWriter(
                str(self.path), cv2.VideoWriter.fourcc(*VIDEO_CODEC), self.fps, self.size
            )
            if not self._w.isOpened():
                raise ExportError(f"{self.path}: OpenCV cannot write {VIDEO_CODEC} video here")
        assert self.size is not None
        if (bgr.shape[1], bgr.shape[0]) != self.size:
            bgr = cv2.resize(bgr, self.size, interpolation=cv2.INTER_AREA)
        self._w.write(bgr)
        self.frames += 1

    def close(self) -> None:
        if self._w is not None:
            self._w.release()


def _episode_video(e: Episode) -> list[np.ndarray] | None:
    """The video frame at each of the episode's frames, or None where the video lacks any of them."""
    if not e.recording.video_uri:
        return None
    got = dict(video_frames_at(e.recording.video_uri, [float(t) for t in e.frames.t_s]))
    if len(got) != len(e.frames):
        return None
    return [got[i] for i in range(len(e.frames))]


def _nominal_fps(fps: float) -> float:
    """A rate measured from timestamps (29.995) as the whole rate it is (30) when within 0.1%."""
    whole = round(fps)
    return float(whole) if whole > 0 and abs(fps - whole) <= 1e-3 * fps else fps


def _fps(episodes: Sequence[Episode]) -> int:
    rates = sorted({_nominal_fps(float(e.recording.fps)) for e in episodes})
    if len(rates) != 1:
        raise ExportError(
            f"the selected clips have different frame rates {rates}: a LeRobot dataset has one fps; "
            "export each rate separately (e.g. with --source)"
        )
    fps = rates[0]
    if fps != round(fps):
        raise ExportError(
            f"frame rate {fps} is not a whole number; LeRobot's info.json keeps fps as an integer"
        )
    return int(fps)


def dataset_card(
    repo_id: str,
    episodes: Sequence[Episode],
    info: dict[str, Any],
    licenses_md: str,
    *,
    local_only: bool,
    mode: str,
) -> str:
    sources = sorted({e.source for e in episodes})
    lines = [
        "---",
        "tags: [LeRobot, openego, egocentric, hands]",
        "license: other  # per source, see LICENSES.md",
        "---",
        "",
        f"# {repo_id}",
        "",
        f"Exported by the OpenEgo Platform: {info['total_episodes']} episodes (one per {mode}), "
        f"{info['total_frames']} frames at {info['fps']} fps, from {', '.join(sources)}.",
        "",
        f"- `{STATE_KEY}` (float32, {STATE_DIM}): left then right hand, 21 MANO joints each, (x, y, z) in the "
        "camera frame (OpenCV: x right, y down, z forward), metres; then 42 visibility flags (1 visible). "
        "A joint with no value is NaN with flag 0.",
        f"- `{ACTION_KEY}` (float32, {STATE_DIM}): the next frame's state; the last frame of each episode has "
        "no next frame (NaN, flags 0).",
        "- `task_index` / meta/tasks.parquet: the clip's primitive label (clip episodes) or the primitive "
        "under the frame, else the recording's task (recording episodes).",
        "- `openego.t_s` (float64): the frame's time on its recording's clock; `timestamp` counts from the "
        "episode's first frame at the dataset fps.",
    ]
    if VIDEO_KEY in info["features"]:
        lines.append(f"- `{VIDEO_KEY}`: the recording's video at each frame ({VIDEO_CODEC}).")
    if local_only:
        lines += [
            "",
            "**LOCAL USE ONLY.** This export includes sources whose license does not allow "
            "redistributing derivatives. Do not share, publish or push it to a hub.",
        ]
    lines += ["", licenses_md.replace("# Licenses of this export", "## Licenses", 1)]
    return "\n".join(lines) + "\n"


def export_lerobot(
    out_dir: str | Path,
    episodes: Sequence[Episode],
    *,
    repo_id: str,
    licenses: Mapping[str, LicenseInfo],
    local_only: bool = False,
    mode: str = "clip",
    video: bool | None = None,
) -> dict[str, Any]:
    """Write the dataset into out_dir (replaced whole, never half-written); returns its info.json.

    video None: include the camera video when every episode's video decodes at all its frames;
    True: require it (ExportError otherwise); False: joints only.
    """
    if not episodes:
        raise ExportError("nothing to export")
    fps = _fps(episodes)
    sources = sorted({e.source for e in episodes})
    licenses_md = gates.licenses_markdown(sources, licenses, local_only=local_only)
    out = Path(out_dir)
    if out.exists() and (
        not out.is_dir() or (any(out.iterdir()) and not (out / "meta" / "info.json").exists())
    ):
        # The folder is replaced whole: never one that holds something other than an earlier export.
        raise ExportError(
            f"{out}: exists and is not an earlier LeRobot export; choose an empty or new folder"
        )
    frames_video: list[list[np.ndarray] | None] = [None] * len(episodes)
    if video is not False:
        frames_video = [_episode_video(e) for e in episodes]
        lacking = [e.episode_id for e, v in zip(episodes, frames_video, strict=True) if v is None]
        if lacking and video:
            raise ExportError(f"no decodable video for every frame of episodes {lacking[:5]}; use --no-video")
        if lacking:
            log.warning("%d episodes lack video; exporting joints without video", len(lacking))
    with_video = video is not False and all(v is not None for v in frames_video)

    tasks: dict[str, int] = {}
    per_episode_tasks = []
    for e in episodes:
        names = e.task_at()
        per_episode_tasks.append(names)
        for t in names:
            tasks.setdefault(t, len(tasks))

    tmp = temp_dir_for(out)
    try:
        columns: dict[str, list[Any]] = {k: [] for k in ("state", "action", "ts", "fi", "ei", "ti", "t_s")}
        episode_rows: list[dict[str, Any]] = []
        writer = _VideoWriter(tmp / VIDEO_PATH.format(video_key=VIDEO_KEY, chunk_index=0, file_index=0), fps)
        start = 0
        try:
            for k, (e, names, vframes) in enumerate(
                zip(episodes, per_episode_tasks, frames_video, strict=True)
            ):
                n = len(e.frames)
                state = episode_state(e)
                columns["state"].append(state)
                columns["action"].append(next_action(state))
                columns["ts"].append(np.arange(n, dtype=np.float32) / fps)
                columns["fi"].append(np.arange(n, dtype=np.int64))
                columns["ei"].append(np.full(n, k, np.int64))
                columns["ti"].append(np.array([tasks[t] for t in names], np.int64))
                columns["t_s"].append(np.asarray(e.frames.t_s, np.float64))
                row: dict[str, Any] = {
                    "episode_index": k,
                    "tasks": list(dict.fromkeys(names)),
                    "length": n,
                    "data/chunk_index": 0,
                    "data/file_index": 0,
                    "dataset_from_index": start,
                    "dataset_to_index": start + n,
                    "meta/episodes/chunk_index": 0,
                    "meta/episodes/file_index": 0,
                    "openego/episode_id": e.episode_id,
                    "openego/recording_id": e.recording.recording_id,
                    "openego/source": e.source,
                    "openego/license_id": e.recording.license_id,
                    "openego/first_frame_index": int(e.frame_index[0]),
                }
                if with_video:
                    assert vframes is not None
                    row[f"videos/{VIDEO_KEY}/chunk_index"] = 0
                    row[f"videos/{VIDEO_KEY}/file_index"] = 0
                    row[f"videos/{VIDEO_KEY}/from_timestamp"] = writer.frames / fps
                    for bgr in vframes:
                        writer.add(bgr)
                    row[f"videos/{VIDEO_KEY}/to_timestamp"] = writer.frames / fps
                episode_rows.append(row)
                start += n
        finally:
            writer.close()

        state = np.concatenate(columns["state"])
        action = np.concatenate(columns["action"])
        total = len(state)
        data = pa.table(
            {
                STATE_KEY: _fixed(state, STATE_DIM),
                ACTION_KEY: _fixed(action, STATE_DIM),
                "timestamp": pa.array(np.concatenate(columns["ts"]), pa.float32()),
                "frame_index": pa.array(np.concatenate(columns["fi"]), pa.int64()),
                "episode_index": pa.array(np.concatenate(columns["ei"]), pa.int64()),
                "index": pa.array(np.arange(total, dtype=np.int64)),
                "task_index": pa.array(np.concatenate(columns["ti"]), pa.int64()),
                "openego.t_s": pa.array(np.concatenate(columns["t_s"]), pa.float64()),
            }
        )
        _write_parquet(data, tmp / DATA_PATH.format(chunk_index=0, file_index=0))

        features: dict[str, Any] = {
            STATE_KEY: {"dtype": "float32", "shape": [STATE_DIM], "names": STATE_NAMES},
            ACTION_KEY: {"dtype": "float32", "shape": [STATE_DIM], "names": STATE_NAMES},
            "openego.t_s": {"dtype": "float64", "shape": [1], "names": None},
        }
        if with_video:
            w, h = writer.size or (0, 0)
            features[VIDEO_KEY] = {
                "dtype": "video",
                "shape": [h, w, 3],
                "names": ["height", "width", "channels"],
                "info": {
                    "video.height": h,
                    "video.width": w,
                    "video.codec": "mpeg4",
                    "video.pix_fmt": "yuv420p",
                    "video.is_depth_map": False,
                    "video.fps": fps,
                    "video.channels": 3,
                    "has_audio": False,
                },
            }
        features.update(
            {
                "timestamp": {"dtype": "float32", "shape": [1], "names": None},
                "frame_index": {"dtype": "int64", "shape": [1], "names": None},
                "episode_index": {"dtype": "int64", "shape": [1], "names": None},
                "index": {"dtype": "int64", "shape": [1], "names": None},
                "task_index": {"dtype": "int64", "shape": [1], "names": None},
            }
        )
        info: dict[str, Any] = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": ROBOT_TYPE,
            "total_episodes": len(episodes),
            "total_frames": total,
            "total_tasks": len(tasks),
            "chunks_size": 1000,
            "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200,
            "fps": fps,
            "splits": {"train": f"0:{len(episodes)}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH if with_video else None,
            "features": features,
        }
        (tmp / "meta").mkdir(parents=True, exist_ok=True)
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4), encoding="utf-8")
        _write_parquet(_tasks_table(tasks), tmp / "meta" / "tasks.parquet")
        _write_parquet(
            pa.Table.from_pylist(episode_rows), tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
        )
        stats = {
            STATE_KEY: _stats(state),
            ACTION_KEY: _stats(action),
            "timestamp": _stats(data["timestamp"].to_numpy()),
        }
        # Python's json writes NaN (a dimension never observed) as the literal NaN, which it reads back.
        (tmp / "meta" / "stats.json").write_text(json.dumps(stats, indent=2), encoding="utf-8")
        (tmp / "README.md").write_text(
            dataset_card(repo_id, episodes, info, licenses_md, local_only=local_only, mode=mode),
            encoding="utf-8",
        )
        gates.write_license_files(tmp, sources, licenses, local_only=local_only)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    replace_dir(tmp, out)
    return info
