"""HOT3D reader: the full (VRS/MPS) layout, one folder per sequence `<participant>_<hash>/`, and
the HOT3D-Clips layout, `<split>/clip-<id>.tar` (per-frame cameras/hands/info JSON).

Frames are the timestamps of one image stream (Aria RGB `214-1` by default); the hand and
headset files interleave the entries of every stream, so each frame takes the entry with the
nearest timestamp (within `max_time_offset_ns`). Camera = T_world_device(t) @ T_device_camera.
Aria: the factory calibration in `recording.vrs` when it is present and projectaria-tools is
installed (the HOT3D toolkit's own source; the frames are then the VRS stream's time-code
timestamps), else `mps/slam/online_calibration.jsonl` (first calibration of the camera's label).
Quest3: always `camera_models.json`, as the toolkit's QuestDataProvider (a Quest3 `recording.vrs`
is never opened). Joints go world -> camera by the inverse of T_world_camera. Hands come from UmeTrack
forward kinematics of `umetrack_hand_user_profile.json` (clips: `__hand_shapes.json__`), so no
MANO licence is needed. Clips carry T_world_from_camera per frame and stream directly.
"""

from __future__ import annotations

import csv
import io
import json
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from openego_assets.annotation.base import ObjectTrack
from openego_assets.errors import ReaderError
from openego_assets.recording import HandFrames, RecordingData, make_recording
from openego_assets.safe_io import current_limits, display_path, read_text
from openego_assets.sources.base import RecordingRef, hardened
from openego_assets.transforms import fisheye, umetrack
from openego_assets.transforms.geometry import (
    apply_rigid,
    finite_xyz,
    invert_rigid,
    quat_wxyz_to_matrix,
    rigid,
)
from openego_assets.transforms.series import strictly_increasing
from schemas.joints import NUM_JOINTS

log = logging.getLogger(__name__)

SOURCE = "hot3d"
HAND_KEYS = {"left": "0", "right": "1"}  # HOT3D Handedness: 0 = left, 1 = right
ARIA_LABELS = {"214-1": "camera-rgb", "1201-1": "camera-slam-left", "1201-2": "camera-slam-right"}
ARIA_IMAGE_SIZE = {"214-1": (1408, 1408), "1201-1": (640, 480), "1201-2": (640, 480)}
HEADSETS = ("Aria", "Quest3")  # the toolkit's data_loaders/headsets.py Headset enum
DEFAULT_STREAM = {"Aria": "214-1", "Quest3": "1201-1"}
# headset_trajectory.csv columns (the toolkit's data_loaders/constants.py POSE_DATA_CSV_COLUMNS).
HEADSET_UID, HEADSET_TIMESTAMP = "object_uid", "timestamp[ns]"
HEADSET_POSE_COLUMNS = ("t_wo_x[m]", "t_wo_y[m]", "t_wo_z[m]", "q_wo_w", "q_wo_x", "q_wo_y", "q_wo_z")
HEADSET_COLUMNS = (HEADSET_UID, HEADSET_TIMESTAMP, *HEADSET_POSE_COLUMNS)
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
        return json.loads(read_text(path, "JSON file"))  # size-capped, strict UTF-8
    except json.JSONDecodeError as e:
        raise ReaderError(path, f"cannot parse JSON: {e}") from e


def _csv_rows(path: Path) -> list[list[str]]:
    return list(csv.reader(io.StringIO(read_text(path, "CSV file"), newline="")))


def _lines(path: Path) -> Iterator[tuple[int, str]]:
    """(line number, line) of a size-capped, strict-UTF-8 text file."""
    yield from enumerate(read_text(path, "JSON-lines file").split("\n"), start=1)


# Frames, headset and hand trajectories of a sequence span the same time (in the real and the
# sample files to within one frame). A file ending or starting earlier than the others by more
# than this lost lines (cut at a line boundary): the recording is quarantined, not shortened.
SPAN_TOLERANCE_NS = 1_000_000_000


def check_span(
    frame_ts: np.ndarray, frame_file: Path, other_ts: np.ndarray, other_file: Path, what: str
) -> None:
    """ReaderError when the frame list and a trajectory do not cover the same time span."""
    if frame_ts.size == 0 or other_ts.size == 0:
        return
    early_end = int(other_ts.max()) - int(frame_ts.max())
    late_start = int(frame_ts.min()) - int(other_ts.min())
    if early_end > SPAN_TOLERANCE_NS or late_start > SPAN_TOLERANCE_NS:
        raise ReaderError(
            frame_file,
            f"frame timestamps span {frame_ts.min()}..{frame_ts.max()} ns but the {what} "
            f"({other_file.name}) spans {other_ts.min()}..{other_ts.max()} ns: file cut short?",
        )
    if -early_end > SPAN_TOLERANCE_NS or -late_start > SPAN_TOLERANCE_NS:
        raise ReaderError(
            other_file,
            f"the {what} spans {other_ts.min()}..{other_ts.max()} ns but the frames run "
            f"{frame_ts.min()}..{frame_ts.max()} ns ({frame_file.name}): file cut short?",
        )


def read_stream_timestamps(folder: Path, stream: str) -> tuple[np.ndarray, Path]:
    """Sorted unique frame timestamps (ns) of `stream` from the masks or box files."""
    for rel in TIMESTAMP_FILES:
        path = folder / rel
        if not path.is_file():
            continue
        rows = _csv_rows(path)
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


def _timestamp_file(folder: Path, stream: str) -> Path:
    return next((folder / r for r in TIMESTAMP_FILES if (folder / r).is_file()), folder)


def read_headset_trajectory(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(N,) sorted timestamps and (N, 4, 4) T_world_device, columns found by their header names
    (HEADSET_COLUMNS, in any order; quaternion w, x, y, z); one headset uid per file."""
    if not path.is_file():
        raise ReaderError(path, "headset trajectory is missing")
    rows = _csv_rows(path)
    if len(rows) < 2:
        raise ReaderError(path, "no poses")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in HEADSET_COLUMNS if c not in header]
    unknown = [c for c in header if c not in HEADSET_COLUMNS]
    if missing or unknown or len(set(header)) != len(header):
        raise ReaderError(
            path,
            f"header {header} is not the columns {list(HEADSET_COLUMNS)} (missing {missing}, unknown {unknown})",
        )
    n_cols = len(header)
    bad = next((n for n, r in enumerate(rows[1:], start=2) if len(r) != n_cols), None)
    if bad is not None:
        raise ReaderError(path, f"line {bad} has {len(rows[bad - 1])} columns, expected {n_cols}")
    col = {c: header.index(c) for c in HEADSET_COLUMNS}
    value_cols = [col[c] for c in HEADSET_POSE_COLUMNS]
    try:
        ts = np.array([int(r[col[HEADSET_TIMESTAMP]]) for r in rows[1:]], np.int64)
        vals = np.array([[float(r[i]) for i in value_cols] for r in rows[1:]], np.float64)
    except ValueError as e:
        raise ReaderError(path, f"non-numeric value: {e}") from None
    uids = sorted({r[col[HEADSET_UID]] for r in rows[1:]})
    if len(uids) != 1:
        raise ReaderError(path, f"expected poses of one headset, got object_uid {uids}")
    if not np.isfinite(vals).all():
        n = int(np.argwhere(~np.isfinite(vals).all(axis=1))[0, 0]) + 2
        raise ReaderError(path, f"line {n}: headset pose is not finite")
    zero = np.linalg.norm(vals[:, 3:7], axis=1) < 1e-6
    if zero.any():
        raise ReaderError(path, f"line {int(np.argmax(zero)) + 2}: headset pose has a zero quaternion")
    order = np.argsort(ts, kind="stable")
    ts, vals = ts[order], vals[order]
    # vals columns: t_x, t_y, t_z, q_w, q_x, q_y, q_z (HEADSET_POSE_COLUMNS)
    return ts, rigid(quat_wxyz_to_matrix(vals[:, 3:7]), vals[:, :3])


def read_umetrack_trajectory(path: Path) -> dict[str, Any]:
    """Per hand: timestamps, presence, wrist transforms (N, 4, 4) and joint angles (N, 22)."""
    if not path.is_file():
        raise ReaderError(path, "UmeTrack hand pose trajectory is missing")
    ts: list[int] = []
    line_no: list[int] = []
    hands: dict[str, dict[str, list]] = {h: {"present": [], "q": [], "t": [], "a": []} for h in HAND_KEYS}
    for n, line in _lines(path):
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
                quat = [float(v) for v in h["wrist_xform"]["q_wxyz"]]
                trans = [float(v) for v in h["wrist_xform"]["t_xyz"]]
                angles = [float(v) for v in h["joint_angles"]]
            except (KeyError, TypeError, ValueError) as e:
                raise ReaderError(
                    path, f"line {n}: {hand} hand lacks wrist_xform/joint_angles ({e!r})"
                ) from None
            if len(quat) != 4 or len(trans) != 3 or len(angles) < umetrack.NUM_JOINTS:
                raise ReaderError(
                    path,
                    f"line {n}: {hand} hand has {len(quat)}/{len(trans)}/{len(angles)} values, expected 4/3/>=20",
                )
            rec["present"].append(True)
            rec["q"].append(quat)
            rec["t"].append(trans)
            rec["a"].append((angles + [0.0] * 22)[:22])
    ts_arr = np.array(ts, np.int64)
    order = np.argsort(ts_arr, kind="stable")
    out: dict[str, Any] = {"ts": ts_arr[order]}
    for hand, rec in hands.items():
        q = np.array(rec["q"], np.float64).reshape(-1, 4)
        t = np.array(rec["t"], np.float64).reshape(-1, 3)
        a = np.array(rec["a"], np.float64).reshape(-1, 22)
        present = np.array(rec["present"], bool)
        bad = present & ~np.isfinite(np.concatenate([q, t, a], axis=1)).all(axis=1)
        bad |= present & (np.linalg.norm(q, axis=1) < 1e-6)  # a zero quaternion is no rotation
        if bad.any():
            n = line_no[int(np.argmax(bad))]
            raise ReaderError(
                path, f"line {n}: {hand} hand is present but its pose is not finite (or a zero quaternion)"
            )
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


def camera_from_device_calibration(calib: Any, label: str, file: Path) -> tuple[np.ndarray, dict[str, Any]]:
    """T_device_camera (4, 4) and the fisheye model dict of `label` in a projectaria-tools
    DeviceCalibration (what a VRS file's factory calibration parses to)."""
    cam = calib.get_camera_calib(label)
    if cam is None:
        raise ReaderError(file, f"the device calibration has no camera {label!r}")
    model = str(cam.get_model_name()).rsplit(".", 1)[-1]
    if model != "FISHEYE624":
        raise ReaderError(file, f"camera {label} uses {model}, expected FISHEYE624 ({fisheye.MODEL_NAME})")
    t_dc = np.asarray(cam.get_transform_device_camera().to_matrix(), np.float64)
    if t_dc.shape != (4, 4) or not np.isfinite(t_dc).all():
        raise ReaderError(file, f"camera {label}: T_device_camera is not a finite 4x4 matrix")
    w_px, h_px = (int(v) for v in cam.get_image_size())
    return t_dc, fisheye.camera_model_dict(np.asarray(cam.get_projection_params()), w_px, h_px, label)


def read_vrs_camera(vrs: Path, stream: str) -> tuple[np.ndarray, np.ndarray, dict[str, Any]] | None:
    """(frame timestamps (ns, time code), T_device_camera, model) of `stream` from the VRS file, as
    the HOT3D toolkit reads them; None when projectaria-tools is not installed."""
    try:
        from projectaria_tools.core import data_provider
        from projectaria_tools.core.sensor_data import TimeDomain
        from projectaria_tools.core.stream_id import StreamId
    except ImportError:
        return None
    provider = data_provider.create_vrs_data_provider(str(vrs))
    if provider is None:
        raise ReaderError(vrs, "not a readable VRS file")
    sid = StreamId(stream)
    label = provider.get_label_from_stream_id(sid)
    if not label:
        raise ReaderError(vrs, f"no stream {stream} in the VRS file")
    # The hand, headset and mask files are stamped in the TIME_CODE domain, as the toolkit's
    # get_sequence_timestamps() is.
    ts = np.unique(np.asarray(provider.get_timestamps_ns(sid, TimeDomain.TIME_CODE), np.int64))
    if not len(ts):
        raise ReaderError(vrs, f"stream {stream} ({label}) has no frames")
    t_dc, model = camera_from_device_calibration(provider.get_device_calibration(), label, vrs)
    return ts, t_dc, model


def read_quest_camera(folder: Path, stream: str) -> tuple[np.ndarray, dict[str, Any], Path]:
    """T_device_camera (4, 4) and the fisheye model of `stream` from a Quest3 `camera_models.json`
    (a list of cameras, each with `stream_id`, `T_Device_Camera {quaternion_wxyz, translation_xyz}`,
    16 `projectionParams` fx, fy, cx, cy, k0-k5, p0, p1, s0-s3, `imageWidth`, `imageHeight`)."""
    quest = folder / "camera_models.json"
    if not quest.is_file():
        raise ReaderError(
            quest, f"a Quest3 sequence needs camera_models.json (calibration of stream {stream})"
        )
    cams = _read_json(quest)
    if not isinstance(cams, list):
        raise ReaderError(quest, "camera_models.json is not a list of cameras")
    for cam in cams:
        if isinstance(cam, dict) and str(cam.get("stream_id")) == stream:
            try:
                t_dc = _pose_from_json(cam["T_Device_Camera"])
                model = fisheye.camera_model_dict(
                    cam["projectionParams"], cam["imageWidth"], cam["imageHeight"], cam.get("label", "")
                )
            except (KeyError, TypeError, ValueError) as e:
                raise ReaderError(quest, f"malformed camera {stream} ({e!r})") from None
            if not np.isfinite(t_dc).all():
                raise ReaderError(quest, f"camera {stream}: T_Device_Camera is not finite")
            return t_dc, model, quest
    raise ReaderError(quest, f"no camera with stream_id {stream}")


def read_camera(folder: Path, headset: str, stream: str) -> tuple[np.ndarray, dict[str, Any], Path]:
    """T_device_camera (4, 4) and the fisheye model dict of `stream`."""
    online = folder / "mps" / "slam" / "online_calibration.jsonl"
    quest = folder / "camera_models.json"
    if online.is_file() and stream in ARIA_LABELS:
        label = ARIA_LABELS[stream]
        for n, line in _lines(online):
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
                    raise ReaderError(online, f"line {n}: malformed {label} calibration ({e!r})") from None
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
        return read_quest_camera(folder, stream)
    raise ReaderError(
        folder,
        f"no calibration for stream {stream} of a {headset} (need {online.relative_to(folder)} or camera_models.json)",
    )


def _first_nonzero_byte(path: Path, start: int) -> int | None:
    """Offset of the first non-zero byte at or after `start`, None if there is none."""
    with open(path, "rb") as f:
        f.seek(start)
        pos = start
        while chunk := f.read(1 << 20):
            stripped = chunk.lstrip(b"\0")
            if stripped:
                return pos + len(chunk) - len(stripped)
            pos += len(chunk)
    return None


def _read_clip_members(path: Path) -> tuple[dict[int, dict[str, bytes]], bytes | None]:
    """The clip tar's per-frame JSON members (frame index -> suffix -> bytes) and its
    `__hand_shapes.json__` (None when absent); a tar that does not end where its members stop
    is refused."""
    import tarfile

    wanted = ("cameras.json", "hands.json", "info.json")
    per_frame: dict[int, dict[str, bytes]] = {}
    shapes: bytes | None = None
    limits = current_limits()
    try:
        with tarfile.open(path) as tar:
            for member in tar:
                if not member.isfile():
                    continue
                name = Path(member.name).name
                key, _, suffix = name.partition(".")
                if name != "__hand_shapes.json__" and not (suffix in wanted and key.isdigit()):
                    continue
                if member.size > limits.tar_member_bytes:
                    raise ReaderError(
                        path, f"member {display_path(member.name)} is {member.size} bytes, over the "
                        f"{limits.tar_member_bytes}-byte limit (limits.tar_member_bytes)",
                    )  # fmt: skip
                if name == "__hand_shapes.json__":
                    shapes = tar.extractfile(member).read()  # type: ignore[union-attr]
                    continue
                per_frame.setdefault(int(key), {})[suffix] = tar.extractfile(member).read()  # type: ignore[union-attr]
            end = tar.offset  # where tarfile stopped: the end-of-archive marker, or a bad header
    except (tarfile.TarError, OSError, EOFError) as e:
        raise ReaderError(path, f"cannot read tar: {e}; truncated file?") from None
    # tarfile ends at the first header it cannot parse as if the archive ended there: what
    # follows must be the zero blocks of a real end, or members were lost to garbage.
    if (bad := _first_nonzero_byte(path, end)) is not None:
        raise ReaderError(
            path,
            f"tar has data after byte {end}, where its members stop (first at byte {bad}): garbled header?",
        )
    return per_frame, shapes


def _clip_frame_count(path: Path, per_frame: dict[int, dict[str, bytes]]) -> int:
    """Frames in the clip (highest info.json index + 1); every index below must have its info.json."""
    info_ids = [k for k, v in per_frame.items() if "info.json" in v]
    if not info_ids:
        raise ReaderError(path, "no <frame>.info.json members: not a HOT3D clip")
    n = max(info_ids) + 1  # frame count as the HOT3D clip tools derive it
    if n > len(info_ids):  # checked before (n, ...) arrays are allocated
        have = set(info_ids)
        first = next(k for k in range(len(have) + 1) if k not in have)
        raise ReaderError(
            path,
            f"frame indices run to {n - 1} but {n - len(have)} frames have no info.json "
            f"(first {first:06d}): members missing or a stray index",
        )
    return n


def _clip_json(
    path: Path, per_frame: dict[int, dict[str, bytes]], k: int, suffix: str, required: bool = True
) -> Any:
    """Frame `k`'s `<k>.<suffix>` member parsed as JSON; None when absent and not `required`."""
    raw = per_frame.get(k, {}).get(suffix)
    if raw is None:
        if required:
            raise ReaderError(path, f"frame {k:06d} lacks {suffix}")
        return None
    try:
        return json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ReaderError(path, f"{k:06d}.{suffix}: {e}") from None


class _ClipPoses:
    """What the clip's frames say, gathered frame by frame: timestamps and camera poses of the
    stream, its fisheye model, and per hand the wrist pose and UmeTrack joint angles."""

    def __init__(self, n: int) -> None:
        self.ts = np.zeros(n, np.int64)
        self.cam_qt = np.zeros((n, 7))  # quaternion w, x, y, z + translation; matrices built once at the end
        self.cam_model: dict[str, Any] | None = None
        self.hand_qt = {h: np.tile([1.0, 0, 0, 0, 0, 0, 0], (n, 1)) for h in HAND_KEYS}
        self.hands: dict[str, dict[str, np.ndarray]] = {
            h: {"present": np.zeros(n, bool), "angles": np.zeros((n, 22))} for h in HAND_KEYS
        }
        self.any_hands = False

    def add_camera(self, path: Path, k: int, info: Any, cams: Any, stream: str) -> None:
        """Frame `k`'s timestamp and T_world_from_camera of `stream` (and, once, its calibration)."""
        try:
            self.ts[k] = int(info["image_timestamps_ns"][stream])
            cam = cams[stream]
            p = cam["T_world_from_camera"]
            self.cam_qt[k, :4] = p["quaternion_wxyz"]
            self.cam_qt[k, 4:] = p["translation_xyz"]
        except (KeyError, TypeError, ValueError) as e:
            raise ReaderError(path, f"frame {k:06d}: no pose/timestamp of stream {stream} ({e!r})") from None
        if not np.isfinite(self.cam_qt[k]).all():
            raise ReaderError(path, f"frame {k:06d}: T_world_from_camera of {stream} is not finite")
        if self.cam_model is None:
            c = cam.get("calibration", {})
            try:
                self.cam_model = fisheye.camera_model_dict(
                    c["projection_params"], c["image_width"], c["image_height"], str(c.get("label", ""))
                )
            except (KeyError, TypeError, ValueError) as e:
                raise ReaderError(path, f"frame {k:06d}: bad calibration of {stream} ({e!r})") from None

    def add_hands(self, path: Path, k: int, hj: Any) -> None:
        """Frame `k`'s hands.json: each present side's wrist pose and joint angles."""
        self.any_hands = True
        hand_qt, hands = self.hand_qt, self.hands
        for hand in HAND_KEYS:
            h = hj.get(hand)
            if not h or "umetrack_pose" not in h:
                continue  # a missing side, or null
            try:
                u = h["umetrack_pose"]
                w = u["T_world_from_wrist"]
                hand_qt[hand][k, :4] = w["quaternion_wxyz"]
                hand_qt[hand][k, 4:] = w["translation_xyz"]
                angles = np.array((list(u["joint_angles"]) + [0.0] * 22)[:22], float)
            except (KeyError, TypeError, ValueError) as e:
                raise ReaderError(
                    path, f"{k:06d}.hands.json: {hand} umetrack_pose is malformed ({e!r})"
                ) from None
            if len(u["joint_angles"]) < umetrack.NUM_JOINTS or not (
                np.isfinite(hand_qt[hand][k]).all() and np.isfinite(angles).all()
            ):
                raise ReaderError(
                    path, f"{k:06d}.hands.json: {hand} hand is present but its pose is not finite/complete"
                )
            hands[hand]["present"][k] = True
            hands[hand]["angles"][k] = angles

    def check(self, path: Path, stream: str) -> None:
        """Increasing timestamps, and no zero quaternion of the camera or of a present wrist."""
        ts, cam_qt, hand_qt, hands = self.ts, self.cam_qt, self.hand_qt, self.hands
        if not strictly_increasing(ts):
            raise ReaderError(path, f"image timestamps of {stream} are not increasing")
        if (np.linalg.norm(cam_qt[:, :4], axis=1) < 1e-6).any():
            k = int(np.argmax(np.linalg.norm(cam_qt[:, :4], axis=1) < 1e-6))
            raise ReaderError(path, f"frame {k:06d}: T_world_from_camera of {stream} has a zero quaternion")
        for hand in HAND_KEYS:
            zero = hands[hand]["present"] & (np.linalg.norm(hand_qt[hand][:, :4], axis=1) < 1e-6)
            if zero.any():
                raise ReaderError(
                    path, f"{int(np.argmax(zero)):06d}.hands.json: {hand} wrist has a zero quaternion"
                )


def _read_clip_poses(path: Path, per_frame: dict[int, dict[str, bytes]], n: int, stream: str) -> _ClipPoses:
    """Every frame's camera of `stream` and hands, in frame order."""
    poses = _ClipPoses(n)
    for k in range(n):
        info = _clip_json(path, per_frame, k, "info.json")
        cams = _clip_json(path, per_frame, k, "cameras.json")
        poses.add_camera(path, k, info, cams, stream)
        hj = _clip_json(path, per_frame, k, "hands.json", required=False)
        if hj is None:
            continue
        poses.add_hands(path, k, hj)
    return poses


def _clip_hand_profile(
    path: Path, shapes: bytes | None, hands: dict[str, dict[str, np.ndarray]]
) -> umetrack.UmeTrackProfile | None:
    """The UmeTrack profile of `__hand_shapes.json__`; required once any hand is annotated."""
    profile = None
    if shapes is not None:
        try:
            profile = umetrack.UmeTrackProfile.from_json(json.loads(shapes)["umetrack"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            raise ReaderError(path, f"__hand_shapes.json__: {e}") from None
    elif any(h["present"].any() for h in hands.values()):
        raise ReaderError(
            path, "hands are annotated but __hand_shapes.json__ (the UmeTrack profile) is missing"
        )
    return profile


def read_clip(path: Path, stream_id: str | None) -> dict[str, Any]:
    """One HOT3D-Clips tar: per-frame camera poses of `stream_id`, its fisheye model, UmeTrack hands."""
    per_frame, shapes = _read_clip_members(path)
    n = _clip_frame_count(path, per_frame)
    info0 = _clip_json(path, per_frame, 0, "info.json")
    device = str(info0.get("device", "Aria"))
    stream = stream_id or DEFAULT_STREAM.get(device, "214-1")
    poses = _read_clip_poses(path, per_frame, n, stream)
    cam_qt, hand_qt, hands = poses.cam_qt, poses.hand_qt, poses.hands
    profile = _clip_hand_profile(path, shapes, hands)
    poses.check(path, stream)
    t_wc = rigid(quat_wxyz_to_matrix(cam_qt[:, :4]), cam_qt[:, 4:])
    for hand in HAND_KEYS:
        hands[hand]["wrist"] = rigid(quat_wxyz_to_matrix(hand_qt[hand][:, :4]), hand_qt[hand][:, 4:])
    return {
        "ts": poses.ts, "t_wc": t_wc, "cam_model": poses.cam_model, "device": device, "stream": stream,
        "hands": hands, "profile": profile, "annotated": poses.any_hands,
        "sequence_id": info0.get("sequence_id"), "participant_id": info0.get("participant_id"),
    }  # fmt: skip


# --- object tracks (dynamic_objects.csv + the object library's instance.json) ----------------


def _object_names(folder: Path) -> dict[str, str]:
    """object_uid -> instance_name from `object_library/instance.json` next to the data (the
    sequence's parent or grandparent folder); {} when there is none (names stay the uids)."""
    for base in (folder.parent, folder.parent.parent):
        path = base / "object_library" / "instance.json"
        if path.is_file():
            lib = _read_json(path)
            if not isinstance(lib, dict):
                raise ReaderError(path, "instance.json is not a mapping of object uids")
            return {
                str(k): str(v["instance_name"])
                for k, v in lib.items()
                if isinstance(v, dict)
                and "instance_name" in v
                and v.get("instance_type", "object") == "object"
            }
    return {}


def read_object_tracks(
    folder: Path, frame_ts: np.ndarray, t_cw: np.ndarray, max_time_offset_ns: int
) -> list[ObjectTrack]:
    """Each dynamic object's position in the camera frame at every frame (NaN where no pose is
    within `max_time_offset_ns`), by the same camera-from-world poses `t_cw` the hands use."""
    path = folder / "dynamic_objects.csv"
    if not path.is_file():
        return []
    rows = _csv_rows(path)
    if not rows:
        return []
    header = rows[0]
    cols = ("object_uid", "timestamp[ns]", "t_wo_x[m]", "t_wo_y[m]", "t_wo_z[m]")
    missing = [c for c in cols if c not in header]
    if missing:
        raise ReaderError(path, f"missing columns {missing}")
    ix = [header.index(c) for c in cols]
    by_uid: dict[str, list[tuple[int, float, float, float]]] = {}
    for k, r in enumerate(rows[1:], start=2):
        if not r:
            continue
        try:
            by_uid.setdefault(r[ix[0]], []).append(
                (int(r[ix[1]]), float(r[ix[2]]), float(r[ix[3]]), float(r[ix[4]]))
            )
        except (ValueError, IndexError):
            raise ReaderError(path, f"line {k}: bad object pose row") from None
    names = _object_names(folder)
    t_s = (frame_ts - frame_ts[0]) / 1e9 if frame_ts.size else np.zeros(0)
    tracks = []
    for uid in sorted(by_uid):
        a = np.array(sorted(by_uid[uid]), dtype=np.float64)
        ts = a[:, 0].astype(np.int64)
        i, dt = nearest(ts, frame_ts)
        world = np.where((dt <= max_time_offset_ns)[:, None], a[i, 1:4], np.nan)
        cam = apply_rigid(t_cw, world[:, None, :])[:, 0]
        tracks.append(ObjectTrack(names.get(uid, uid), t_s.astype(np.float64), cam.astype(np.float32)))
    return tracks


@hardened
class HOT3DReader:
    """Reads HOT3D sequences (full layout) into camera-frame MANO-21 joints.

    Options:
      stream_id: image stream whose frames are the recording's frames (default 214-1 on Aria, 1201-1 on Quest3).
      thumb_cmc: "model" = the UmeTrack thumb base pivot (joint 1), "invisible" = NaN, mask False.
      visibility: "in_image" = a joint is visible when its hand is tracked and it projects inside the
        image (the fisheye model); "tracked" = whenever its hand is tracked.
      max_time_offset_ns: largest gap between a frame and the hand/headset entry used for it.
      calibration_source (Aria only): "auto" (default: `recording.vrs` when present and
        projectaria-tools is installed, else `mps/slam/online_calibration.jsonl`), "vrs" (require
        it) or "mps" (ignore the VRS). Quest3 always uses `camera_models.json`, as the toolkit does.
    """

    name: ClassVar[str] = SOURCE

    def __init__(
        self,
        stream_id: str | None = None,
        thumb_cmc: str = "model",
        visibility: str = "in_image",
        max_time_offset_ns: int = 1_000_000,
        hand_model: str = "umetrack",
        calibration_source: str = "auto",
    ):
        if thumb_cmc not in ("model", "invisible"):
            raise ValueError(f"thumb_cmc must be 'model' or 'invisible', got {thumb_cmc!r}")
        if visibility not in ("in_image", "tracked"):
            raise ValueError(f"visibility must be 'in_image' or 'tracked', got {visibility!r}")
        if hand_model != "umetrack":
            raise ValueError(f"hand_model {hand_model!r} is not supported (only 'umetrack')")
        if calibration_source not in ("auto", "vrs", "mps"):
            raise ValueError(f"calibration_source must be 'auto', 'vrs' or 'mps', got {calibration_source!r}")
        self.calibration_source = calibration_source
        self.stream_id = stream_id
        self.thumb_cmc = thumb_cmc
        self.visibility = visibility
        self.max_time_offset_ns = int(max_time_offset_ns)

    def discover(self, root: Path) -> Iterator[RecordingRef]:
        root = Path(root)
        if root.is_file() and root.suffix == ".tar":  # a single clip
            yield RecordingRef(SOURCE, root.stem, root, {"split": root.parent})
            return
        candidates = [root / "metadata.json"] if (root / "metadata.json").is_file() else []
        candidates += sorted(root.glob("*/metadata.json")) + sorted(root.glob("*/*/metadata.json"))
        for meta in candidates:
            folder = meta.parent
            if (
                not (folder / "headset_trajectory.csv").is_file()
                and not (folder / "umetrack_hand_pose_trajectory.jsonl").is_file()
            ):
                continue  # not a HOT3D sequence folder
            try:  # a bad metadata.json is the read's to report (with the file), not discover's
                gt = json.loads(read_text(meta, "metadata.json")).get("gt_available_status", {})
            except (OSError, ValueError, AttributeError, ReaderError):
                gt = {}
            # Test-split sequences ship without hand ground truth: nothing to read, not a bad file.
            if (
                gt.get("umetrack_hand_pose_gt") is False
                and not (folder / "umetrack_hand_pose_trajectory.jsonl").is_file()
            ):
                continue
            yield RecordingRef(SOURCE, folder.name, folder, {"metadata": meta})
        # HOT3D-Clips: <split>/clip-<id>.tar
        clips = (
            sorted(root.glob("clip-*.tar"))
            + sorted(root.glob("*/clip-*.tar"))
            + sorted(root.glob("*/*/clip-*.tar"))
        )
        for tar in clips:
            yield RecordingRef(SOURCE, tar.stem, tar, {"split": tar.parent})

    def _camera_frame_hands(
        self,
        profile: umetrack.UmeTrackProfile | None,
        hands: dict[str, dict[str, np.ndarray]],
        ok_frames: np.ndarray,
        t_cw: np.ndarray,
        cam_model: dict[str, Any],
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """UmeTrack FK in world, then into the camera; `hands` are already aligned to the frames."""
        n = ok_frames.shape[0]
        joints_out: dict[str, np.ndarray] = {}
        visible_out: dict[str, np.ndarray] = {}
        for hand in ("left", "right"):
            h = hands[hand]
            j = np.full((n, NUM_JOINTS, 3), np.nan)
            vis = np.zeros((n, NUM_JOINTS), bool)
            ok = ok_frames & h["present"]
            if ok.any() and profile is not None:
                world = umetrack.mano21(
                    profile, h["angles"][ok], h["wrist"][ok], hand == "right", self.thumb_cmc
                )
                cam = apply_rigid(t_cw[ok], world)
                j[ok] = cam
                fin = finite_xyz(cam)
                if self.visibility == "in_image":
                    fin &= fisheye.in_image(cam, cam_model)
                vis[ok] = fin
            j[~vis] = np.nan
            joints_out[hand], visible_out[hand] = j.astype(np.float32), vis
        return joints_out, visible_out

    def _recording_data(
        self,
        native_id: str,
        subject: str | None,
        frame_ts: np.ndarray,
        joints: dict[str, np.ndarray],
        visible: dict[str, np.ndarray],
        cam_model: dict[str, Any],
        raw_uri: Path,
        extras: dict[str, Any],
        file_for_errors: Path,
    ) -> RecordingData:
        n = frame_ts.size
        t_s = (frame_ts - frame_ts[0]) / 1e9 if n else np.zeros(0)
        fps = float(1e9 / np.median(np.diff(frame_ts))) if n > 1 else 30.0
        frames = HandFrames(
            t_s=t_s.astype(np.float64),
            left_joints=joints["left"],
            right_joints=joints["right"],
            left_visible=visible["left"],
            right_visible=visible["right"],
            source_ts_ns=frame_ts.astype(np.int64),
        )
        K = fisheye.pinhole_intrinsics(cam_model)
        recording = make_recording(
            SOURCE,
            native_id,
            subject=subject,
            fps=fps,
            num_frames=n,
            width=cam_model["width"],
            height=cam_model["height"],
            intrinsics=K,
            camera_model=json.dumps(cam_model),
            raw_uri=str(raw_uri),
        )
        data = RecordingData(recording, frames, [], extras)
        data.validate(str(file_for_errors))
        return data

    def read(self, ref: RecordingRef) -> RecordingData:
        path = Path(ref.path)
        if path.suffix == ".tar":
            return self._read_clip(ref)
        return self._read_sequence(ref)

    def _read_clip(self, ref: RecordingRef) -> RecordingData:
        path = Path(ref.path)
        clip = read_clip(path, self.stream_id)
        n = clip["ts"].size
        joints, visible = self._camera_frame_hands(
            clip["profile"], clip["hands"], np.ones(n, bool), invert_rigid(clip["t_wc"]), clip["cam_model"]
        )
        extras = {
            "stream_id": clip["stream"],
            "headset": clip["device"],
            "hand_model": "umetrack",
            "camera_to_world": clip["t_wc"],
            "layout": "clips",
            "split": path.parent.name,
            "sequence_id": clip["sequence_id"],
            "hand_annotations": clip["annotated"],
        }
        subject = clip["participant_id"]
        return self._recording_data(
            ref.native_id, None if subject is None else str(subject), clip["ts"], joints, visible,
            clip["cam_model"], path, extras, path,
        )  # fmt: skip

    def _frames_and_camera(
        self, folder: Path, headset: str, stream: str
    ) -> tuple[np.ndarray, np.ndarray, dict[str, Any], Path]:
        """(frame timestamps, T_device_camera, camera model, the file they came from).

        Only an Aria sequence reads `recording.vrs` (projectaria-tools' VRS data provider), as the
        toolkit's dataset_api.py routes Aria to AriaDataProvider; a Quest3 sequence always takes
        its calibration from `camera_models.json` (the toolkit's QuestDataProvider does, even though
        Quest3 sequences ship a `recording.vrs`), whatever `calibration_source` says.
        """
        if headset == "Quest3":
            frame_ts, _ = read_stream_timestamps(folder, stream)
            t_dc, cam_model, calib_file = read_quest_camera(folder, stream)
            return frame_ts, t_dc, cam_model, calib_file
        vrs = folder / "recording.vrs"
        if self.calibration_source != "mps" and vrs.is_file():
            got = read_vrs_camera(vrs, stream)
            if got is not None:
                return (*got, vrs)
            if self.calibration_source == "vrs":
                raise ReaderError(
                    vrs, "calibration_source 'vrs' needs projectaria-tools (pip install .[aria])"
                )
        elif self.calibration_source == "vrs":
            raise ReaderError(vrs, "calibration_source is 'vrs' but the sequence has no recording.vrs")
        frame_ts, _ = read_stream_timestamps(folder, stream)
        t_dc, cam_model, calib_file = read_camera(folder, headset, stream)
        return frame_ts, t_dc, cam_model, calib_file

    def _read_sequence(self, ref: RecordingRef) -> RecordingData:
        folder = Path(ref.path)
        meta = _read_json(folder / "metadata.json")
        headset = str(meta.get("headset", "Aria"))
        if headset not in HEADSETS:
            raise ReaderError(folder / "metadata.json", f"unknown headset {headset!r} (HOT3D has {HEADSETS})")
        stream = self.stream_id or DEFAULT_STREAM.get(headset, "214-1")
        native_id = str(meta.get("recording_name", folder.name))

        frame_ts, t_dc, cam_model, calib_file = self._frames_and_camera(folder, headset, stream)
        head_ts, t_wd = read_headset_trajectory(folder / "headset_trajectory.csv")
        hand_path = folder / "umetrack_hand_pose_trajectory.jsonl"
        traj = read_umetrack_trajectory(hand_path)
        profile_path = folder / "umetrack_hand_user_profile.json"
        if not profile_path.is_file():
            raise ReaderError(profile_path, "UmeTrack hand profile is missing")
        try:
            profile = umetrack.UmeTrackProfile.from_json(_read_json(profile_path))
        except ValueError as e:
            raise ReaderError(profile_path, str(e)) from None

        # Each frame takes the nearest headset and hand entry (the files interleave all streams).
        hi, hdt = nearest(head_ts, frame_ts)
        has_cam = hdt <= self.max_time_offset_ns
        t_wc = t_wd[hi] @ t_dc
        frame_file = calib_file if calib_file.suffix == ".vrs" else _timestamp_file(folder, stream)
        check_span(frame_ts, frame_file, head_ts, folder / "headset_trajectory.csv", "headset trajectory")
        check_span(frame_ts, frame_file, traj["ts"], hand_path, "hand pose trajectory")
        idx, dt = nearest(traj["ts"], frame_ts)
        ok = has_cam & (dt <= self.max_time_offset_ns)
        aligned = {
            hand: {"present": traj[hand]["present"][idx], "wrist": traj[hand]["wrist"][idx], "angles": traj[hand]["angles"][idx]}
            for hand in HAND_KEYS
        }  # fmt: skip
        joints, visible = self._camera_frame_hands(profile, aligned, ok, invert_rigid(t_wc), cam_model)
        extras = {
            "stream_id": stream,
            "headset": headset,
            "hand_model": "umetrack",
            "camera_to_world": t_wc,
            "layout": "full",
            "calibration_file": str(calib_file),
        }
        subject = meta.get("participant_id")
        data = self._recording_data(
            native_id, None if subject is None else str(subject), frame_ts, joints, visible, cam_model, folder,
            extras, hand_path,
        )  # fmt: skip
        data.objects = read_object_tracks(folder, frame_ts, invert_rigid(t_wc), self.max_time_offset_ns)
        return data
