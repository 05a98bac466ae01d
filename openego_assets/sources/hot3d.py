"""HOT3D reader, full (VRS/MPS) layout: one folder per sequence, `<participant>_<hash>/`.

Frames are the timestamps of one image stream (Aria RGB `214-1` by default); the hand and
headset files interleave the entries of every stream, so each frame takes the entry with the
nearest timestamp (within `max_time_offset_ns`). Camera = T_world_device(t) @ T_device_camera
from `mps/slam/online_calibration.jsonl` (Aria; first calibration of the camera's label) or
`camera_models.json` (Quest3); joints go world -> camera by its inverse. Hands come from UmeTrack
forward kinematics of `umetrack_hand_user_profile.json` (no MANO licence needed).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from openego_assets.errors import ReaderError
from openego_assets.licenses import license_id
from openego_assets.recording import HandFrames, RecordingData
from openego_assets.sources.base import RecordingRef
from openego_assets.transforms import fisheye, umetrack
from openego_assets.transforms.geometry import apply_rigid, invert_rigid, quat_wxyz_to_matrix, rigid
from schemas.joints import NUM_JOINTS
from schemas.records import Recording
from schemas.sources import recording_id

SOURCE = "hot3d"
HAND_KEYS = {"left": "0", "right": "1"}  # HOT3D Handedness: 0 = left, 1 = right
ARIA_LABELS = {"214-1": "camera-rgb", "1201-1": "camera-slam-left", "1201-2": "camera-slam-right"}
ARIA_IMAGE_SIZE = {"214-1": (1408, 1408), "1201-1": (640, 480), "1201-2": (640, 480)}
DEFAULT_STREAM = {"Aria": "214-1", "Quest3": "1201-1"}
HEADSET_COLUMNS = 9  # object_uid, timestamp[ns], t_wo_x/y/z, q_wo_w/x/y/z
# Where the frame timestamps of a stream are listed when the VRS is not read, in order of preference.
TIMESTAMP_FILES = (
    "masks/mask_hand_pose_available.csv",
    "masks/mask_headset_pose_available.csv",
    "masks/mask_hand_visible.csv",
    "masks/mask_good_exposure.csv",
    "box2d_hands.csv",
)


def nearest(sorted_ts: np.ndarray, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest entry of `sorted_ts` for each query, and |time difference|."""
    if sorted_ts.size == 0:
        return np.zeros(query.shape, np.int64), np.full(query.shape, np.iinfo(np.int64).max)
    hi = np.clip(np.searchsorted(sorted_ts, query), 1, max(1, sorted_ts.size - 1))
    lo = hi - 1
    hi = np.minimum(hi, sorted_ts.size - 1)
    d_lo = np.abs(query - sorted_ts[lo])
    d_hi = np.abs(sorted_ts[hi] - query)
    idx = np.where(d_hi < d_lo, hi, lo)
    return idx, np.minimum(d_lo, d_hi)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ReaderError(path, f"cannot parse JSON: {e}") from e


def read_stream_timestamps(folder: Path, stream: str) -> tuple[np.ndarray, Path]:
    """Sorted unique frame timestamps (ns) of `stream` from the masks or box files."""
    for rel in TIMESTAMP_FILES:
        path = folder / rel
        if not path.is_file():
            continue
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
        if not rows:
            raise ReaderError(path, "empty file")
        header = rows[0]
        try:
            ts_col = next(i for i, h in enumerate(header) if h.startswith("timestamp"))
            st_col = header.index("stream_id")
        except (StopIteration, ValueError):
            raise ReaderError(path, f"header {header} lacks timestamp / stream_id columns") from None
        ts = []
        for n, row in enumerate(rows[1:], start=2):
            if len(row) != len(header):
                raise ReaderError(path, f"line {n} has {len(row)} columns, expected {len(header)}")
            if row[st_col] == stream:
                try:
                    ts.append(int(row[ts_col]))
                except ValueError:
                    raise ReaderError(
                        path, f"line {n}: timestamp {row[ts_col]!r} is not an integer"
                    ) from None
        if ts:
            return np.unique(np.array(ts, np.int64)), path
    raise ReaderError(
        folder, f"no file lists the timestamps of stream {stream} (looked for {TIMESTAMP_FILES})"
    )


def read_headset_trajectory(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(N,) sorted timestamps and (N, 4, 4) T_world_device (quaternion w, x, y, z)."""
    if not path.is_file():
        raise ReaderError(path, "headset trajectory is missing")
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if len(rows) < 2:
        raise ReaderError(path, "no poses")
    if len(rows[0]) != HEADSET_COLUMNS:
        raise ReaderError(path, f"header has {len(rows[0])} columns, expected {HEADSET_COLUMNS}")
    bad = next((n for n, r in enumerate(rows[1:], start=2) if len(r) != HEADSET_COLUMNS), None)
    if bad is not None:
        raise ReaderError(path, f"line {bad} has {len(rows[bad - 1])} columns, expected {HEADSET_COLUMNS}")
    try:
        ts = np.array([int(r[1]) for r in rows[1:]], np.int64)
        vals = np.array([[float(v) for v in r[2:]] for r in rows[1:]], np.float64)
    except ValueError as e:
        raise ReaderError(path, f"non-numeric value: {e}") from None
    if not np.isfinite(vals).all():
        n = int(np.argwhere(~np.isfinite(vals).all(axis=1))[0, 0]) + 2
        raise ReaderError(path, f"line {n}: headset pose is not finite")
    order = np.argsort(ts, kind="stable")
    ts, vals = ts[order], vals[order]
    return ts, rigid(quat_wxyz_to_matrix(vals[:, 3:7]), vals[:, :3])


def read_umetrack_trajectory(path: Path) -> dict[str, Any]:
    """Per hand: timestamps, presence, wrist transforms (N, 4, 4) and joint angles (N, 22)."""
    if not path.is_file():
        raise ReaderError(path, "UmeTrack hand pose trajectory is missing")
    ts: list[int] = []
    line_no: list[int] = []
    hands: dict[str, dict[str, list]] = {h: {"present": [], "q": [], "t": [], "a": []} for h in HAND_KEYS}
    with path.open() as f:
        for n, line in enumerate(f, start=1):
            if not line.strip():
                continue
            try:
                entry = json.loads(line)
                ts.append(int(entry["timestamp_ns"]))
                poses = entry["hand_poses"]
            except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
                raise ReaderError(path, f"line {n}: not a hand pose entry ({e!r}); truncated file?") from None
            line_no.append(n)
            for hand, key in HAND_KEYS.items():
                h = poses.get(key)
                rec = hands[hand]
                if h is None:
                    rec["present"].append(False)
                    rec["q"].append([1.0, 0.0, 0.0, 0.0])
                    rec["t"].append([0.0, 0.0, 0.0])
                    rec["a"].append([0.0] * 22)
                    continue
                try:
                    q = [float(v) for v in h["wrist_xform"]["q_wxyz"]]
                    t = [float(v) for v in h["wrist_xform"]["t_xyz"]]
                    a = [float(v) for v in h["joint_angles"]]
                except (KeyError, TypeError, ValueError) as e:
                    raise ReaderError(
                        path, f"line {n}: {hand} hand lacks wrist_xform/joint_angles ({e!r})"
                    ) from None
                if len(q) != 4 or len(t) != 3 or len(a) < umetrack.NUM_JOINTS:
                    raise ReaderError(
                        path,
                        f"line {n}: {hand} hand has {len(q)}/{len(t)}/{len(a)} values, expected 4/3/>=20",
                    )
                a = (a + [0.0] * 22)[:22]
                rec["present"].append(True)
                rec["q"].append(q)
                rec["t"].append(t)
                rec["a"].append(a)
    ts_arr = np.array(ts, np.int64)
    order = np.argsort(ts_arr, kind="stable")
    out: dict[str, Any] = {"ts": ts_arr[order]}
    for hand, rec in hands.items():
        q = np.array(rec["q"], np.float64).reshape(-1, 4)
        t = np.array(rec["t"], np.float64).reshape(-1, 3)
        a = np.array(rec["a"], np.float64).reshape(-1, 22)
        present = np.array(rec["present"], bool)
        bad = present & ~np.isfinite(np.concatenate([q, t, a], axis=1)).all(axis=1)
        if bad.any():
            n = line_no[int(np.argmax(bad))]
            raise ReaderError(path, f"line {n}: {hand} hand is present but its pose is not finite")
        out[hand] = {
            "present": present[order],
            "wrist": rigid(quat_wxyz_to_matrix(q[order]), t[order]),
            "angles": a[order],
        }
    return out


def _pose_from_json(p: dict[str, Any]) -> np.ndarray:
    return rigid(
        quat_wxyz_to_matrix(np.array(p["quaternion_wxyz"], float)), np.array(p["translation_xyz"], float)
    )


def read_camera(folder: Path, headset: str, stream: str) -> tuple[np.ndarray, dict[str, Any], Path]:
    """T_device_camera (4, 4) and the fisheye model dict of `stream`."""
    online = folder / "mps" / "slam" / "online_calibration.jsonl"
    quest = folder / "camera_models.json"
    if online.is_file() and stream in ARIA_LABELS:
        label = ARIA_LABELS[stream]
        with online.open() as f:
            for n, line in enumerate(f, start=1):
                if not line.strip():
                    continue
                try:
                    entry = json.loads(line)
                except json.JSONDecodeError as e:
                    raise ReaderError(online, f"line {n}: {e}; truncated file?") from None
                for cam in entry.get("CameraCalibrations", []):
                    if cam.get("Label") != label:
                        continue
                    try:
                        proj = cam["Projection"]
                        tq = cam["T_Device_Camera"]
                        w, xyz = tq["UnitQuaternion"]
                        q = np.array([w, *xyz], float)
                        t_dc = rigid(quat_wxyz_to_matrix(q), np.array(tq["Translation"], float))
                    except (KeyError, TypeError, ValueError) as e:
                        raise ReaderError(
                            online, f"line {n}: malformed {label} calibration ({e!r})"
                        ) from None
                    if proj.get("Name") != fisheye.MODEL_NAME or len(proj.get("Params", [])) not in (15, 16):
                        raise ReaderError(
                            online,
                            f"line {n}: {label} projection {proj.get('Name')} is not a 15/16-parameter {fisheye.MODEL_NAME}",
                        )
                    if not np.isfinite(t_dc).all():
                        raise ReaderError(online, f"line {n}: {label} T_Device_Camera is not finite")
                    w_px, h_px = ARIA_IMAGE_SIZE[stream]
                    return t_dc, fisheye.camera_model_dict(proj["Params"], w_px, h_px, label), online
        raise ReaderError(online, f"no calibration with label {label}")
    if quest.is_file():
        cams = _read_json(quest)
        for cam in cams if isinstance(cams, list) else []:
            if str(cam.get("stream_id")) == stream:
                try:
                    t_dc = _pose_from_json(cam["T_Device_Camera"])
                    model = fisheye.camera_model_dict(
                        cam["projectionParams"], cam["imageWidth"], cam["imageHeight"], cam.get("label", "")
                    )
                except (KeyError, TypeError, ValueError) as e:
                    raise ReaderError(quest, f"malformed camera {stream} ({e!r})") from None
                return t_dc, model, quest
        raise ReaderError(quest, f"no camera with stream_id {stream}")
    raise ReaderError(
        folder,
        f"no calibration for stream {stream} of a {headset} (need {online.relative_to(folder)} or camera_models.json)",
    )


class HOT3DReader:
    """Reads HOT3D sequences (full layout) into camera-frame MANO-21 joints.

    Options:
      stream_id: image stream whose frames are the recording's frames (default 214-1 on Aria, 1201-1 on Quest3).
      thumb_cmc: "model" = the UmeTrack thumb base pivot (joint 1), "invisible" = NaN, mask False.
      visibility: "in_image" = a joint is visible when its hand is tracked and it projects inside the
        image (the fisheye model); "tracked" = whenever its hand is tracked.
      max_time_offset_ns: largest gap between a frame and the hand/headset entry used for it.
    """

    name: ClassVar[str] = SOURCE

    def __init__(
        self,
        stream_id: str | None = None,
        thumb_cmc: str = "model",
        visibility: str = "in_image",
        max_time_offset_ns: int = 1_000_000,
        hand_model: str = "umetrack",
    ):
        if thumb_cmc not in ("model", "invisible"):
            raise ValueError(f"thumb_cmc must be 'model' or 'invisible', got {thumb_cmc!r}")
        if visibility not in ("in_image", "tracked"):
            raise ValueError(f"visibility must be 'in_image' or 'tracked', got {visibility!r}")
        if hand_model != "umetrack":
            raise ValueError(f"hand_model {hand_model!r} is not supported (only 'umetrack')")
        self.stream_id = stream_id
        self.thumb_cmc = thumb_cmc
        self.visibility = visibility
        self.max_time_offset_ns = int(max_time_offset_ns)

    def discover(self, root: Path) -> Iterator[RecordingRef]:
        root = Path(root)
        candidates = [root / "metadata.json"] if (root / "metadata.json").is_file() else []
        candidates += sorted(root.glob("*/metadata.json")) + sorted(root.glob("*/*/metadata.json"))
        for meta in candidates:
            folder = meta.parent
            if (
                not (folder / "headset_trajectory.csv").is_file()
                and not (folder / "umetrack_hand_pose_trajectory.jsonl").is_file()
            ):
                continue  # not a HOT3D sequence folder
            try:
                gt = json.loads(meta.read_text()).get("gt_available_status", {})
            except (OSError, json.JSONDecodeError, AttributeError):
                gt = {}
            # Test-split sequences ship without hand ground truth: nothing to read, not a bad file.
            if (
                gt.get("umetrack_hand_pose_gt") is False
                and not (folder / "umetrack_hand_pose_trajectory.jsonl").is_file()
            ):
                continue
            yield RecordingRef(SOURCE, folder.name, folder, {"metadata": meta})

    def read(self, ref: RecordingRef) -> RecordingData:
        folder = Path(ref.path)
        meta = _read_json(folder / "metadata.json")
        headset = str(meta.get("headset", "Aria"))
        stream = self.stream_id or DEFAULT_STREAM.get(headset, "214-1")
        native_id = str(meta.get("recording_name", folder.name))
        rid = recording_id(SOURCE, native_id)

        frame_ts, _ = read_stream_timestamps(folder, stream)
        t_dc, cam_model, _ = read_camera(folder, headset, stream)
        head_path = folder / "headset_trajectory.csv"
        head_ts, t_wd = read_headset_trajectory(head_path)
        hand_path = folder / "umetrack_hand_pose_trajectory.jsonl"
        traj = read_umetrack_trajectory(hand_path)
        profile_path = folder / "umetrack_hand_user_profile.json"
        if not profile_path.is_file():
            raise ReaderError(profile_path, "UmeTrack hand profile is missing")
        try:
            profile = umetrack.UmeTrackProfile.from_json(_read_json(profile_path))
        except ValueError as e:
            raise ReaderError(profile_path, str(e)) from None

        n = frame_ts.size
        hi, hdt = nearest(head_ts, frame_ts)
        has_cam = hdt <= self.max_time_offset_ns
        t_wc = t_wd[hi] @ t_dc
        t_cw = invert_rigid(t_wc)
        frames = HandFrames.empty(n, 30.0)
        joints_out: dict[str, np.ndarray] = {}
        visible_out: dict[str, np.ndarray] = {}
        for hand in HAND_KEYS:
            j = np.full((n, NUM_JOINTS, 3), np.nan)
            vis = np.zeros((n, NUM_JOINTS), bool)
            h = traj[hand]
            idx, dt = nearest(traj["ts"], frame_ts)
            ok = has_cam & (dt <= self.max_time_offset_ns)
            ok[ok] = h["present"][idx[ok]]
            if ok.any():
                world = umetrack.mano21(
                    profile, h["angles"][idx[ok]], h["wrist"][idx[ok]], hand == "right", self.thumb_cmc
                )
                cam = apply_rigid(t_cw[ok], world)
                j[ok] = cam
                fin = np.isfinite(cam).all(axis=-1)
                if self.visibility == "in_image":
                    fin &= fisheye.in_image(cam, cam_model)
                vis[ok] = fin
            j[~vis] = np.nan
            joints_out[hand], visible_out[hand] = j.astype(np.float32), vis

        t_s = (frame_ts - frame_ts[0]) / 1e9 if n else np.zeros(0)
        fps = float(1e9 / np.median(np.diff(frame_ts))) if n > 1 else 30.0
        frames = HandFrames(
            t_s=t_s.astype(np.float64),
            left_joints=joints_out["left"],
            right_joints=joints_out["right"],
            left_visible=visible_out["left"],
            right_visible=visible_out["right"],
            source_ts_ns=frame_ts.astype(np.int64),
        )
        K = fisheye.pinhole_intrinsics(cam_model)
        recording = Recording(
            recording_id=rid,
            source=SOURCE,
            native_id=native_id,
            subject=meta.get("participant_id"),
            fps=fps,
            num_frames=n,
            duration_s=float(n / fps),
            width=cam_model["width"],
            height=cam_model["height"],
            intrinsics=[float(v) for v in K.reshape(-1)],
            camera_model=json.dumps(cam_model),
            raw_uri=str(folder),
            license_id=license_id(SOURCE),
        )
        data = RecordingData(
            recording,
            frames,
            [],
            {"stream_id": stream, "headset": headset, "hand_model": "umetrack", "camera_to_world": t_wc},
        )
        data.validate(str(hand_path))
        return data
