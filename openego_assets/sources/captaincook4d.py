"""CaptainCook4D: HoloLens 2 RGB-D cooking recordings with step annotations; hands by detection.

Layout (shared docs, holoassist_hoi4d_captaincook.md §3):
  annotation_json/{complete_step_annotations,step_annotations,error_annotations}.json  (or
  annotation_csv/step_annotations.csv), metadata/video_information.csv, task_graphs/<recipe>.json
  hololens/<rid>/sync/pv/frames/color-%06d.jpg       sync/pv/<rid>_pv_pose.pkl
  hololens/<rid>/sync/depth_ahat/depth/depth-%06d.png sync/depth_ahat/<rid>_depth_ahat_pose.pkl
  hololens/<rid>/sync/meta.yaml                       calibration/<device_id>/...  (hl2ss layout)

Sync pose pickles are one dict {pv_ts: (4x4 float32 pose, matched_ts)}; poses are hl2ss
row-vector matrices (p' = p @ T), rig -> world. The PV camera looks down -z with y up, so
OpenCV = diag(1, -1, -1) of it. Intrinsics come from the calibration tree, not the pickles.

Hands are not stored (the Spatial Input stream is not read here): MediaPipe HandLandmarker
finds them in the PV frames and they are back-projected with depth. AHAT depth is a different
camera, so it is first registered into the PV camera: AHAT pixels are unprojected through the
per-pixel uv2xy table (raw values are ranges along the ray, divided by ||xy1|| * scale), taken
AHAT -> rig -> world -> PV, and z-buffered into PV pixels.

Steps become primitives (task = recipe); skipped steps (start = end = -1) are dropped and
counted; the actor of each step is inferred from the detected hands' motion.
"""

from __future__ import annotations

import csv
import functools
import json
import logging
import pickle
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import cv2
import numpy as np
import yaml

from openego_assets.detection.backproject import DepthSampling, hand_frames_from_detections
from openego_assets.errors import ReaderError
from openego_assets.licenses import license_id
from openego_assets.recording import RecordingData
from openego_assets.sources.base import RecordingRef
from openego_assets.transforms.actors import infer_actor
from schemas.records import Primitive, Recording
from schemas.sources import Origin, recording_id

log = logging.getLogger(__name__)

SOURCE = "captaincook4d"
TICKS_PER_S = 10_000_000  # hl2ss timestamps are 100-ns ticks
PV_FROM_HL2SS = np.diag([1.0, -1.0, -1.0])  # hl2ss PV camera (y up, looks down -z) -> OpenCV
CAPTAINCOOK_AHAT_SCALE = 250.0  # CaptainCook4D's loader hard-codes this when scale.bin is absent
FRAME_RE = re.compile(r"^(color|depth)-(\d+)\.(jpg|png)$")


def split_description(description: str) -> tuple[str, str]:
    """'Coat -Coat a 6-oz. ramekin cup' -> ('coat', 'Coat a 6-oz. ramekin cup'); no dash: (.., all)."""
    head, sep, tail = description.partition("-")
    if not sep or not tail.strip():
        return description.strip().lower(), description.strip()
    return head.strip().lower(), tail.strip()


def is_skipped(step: dict[str, Any]) -> bool:
    return float(step.get("start_time", -1)) < 0 or float(step.get("end_time", -1)) < 0


@functools.lru_cache(maxsize=8)
def _load_annotations(root: str) -> dict[str, dict[str, Any]]:
    """Per recording id: activity, person, environment, steps, is_error, errors (by step index)."""
    base = Path(root)
    ann = base / "annotation_json"
    out: dict[str, dict[str, Any]] = {}
    complete = ann / "complete_step_annotations.json"
    steps_json = ann / "step_annotations.json"
    steps_csv = base / "annotation_csv" / "step_annotations.csv"
    if complete.is_file():
        data = _read_json(complete)
        for rid, rec in data.items():
            out[rid] = {
                "activity_id": rec.get("activity_id"),
                "activity_name": rec.get("activity_name"),
                "person_id": rec.get("person_id"),
                "environment": rec.get("environment"),
                "steps": list(rec.get("steps") or []),
            }
    elif steps_json.is_file():
        for rid, rec in _read_json(steps_json).items():
            out[rid] = {"steps": list(rec.get("steps") or [])}
    elif steps_csv.is_file():
        with open(steps_csv, newline="") as f:
            for row in csv.DictReader(f):
                step = {
                    "step_id": int(row["step_id"]),
                    "start_time": float(row["start_time"]),
                    "end_time": float(row["end_time"]),
                    "description": row["description"],
                    "has_errors": row.get("has_errors") == "True",
                }
                out.setdefault(row["recording_id"], {"steps": []})["steps"].append(step)
    errors = ann / "error_annotations.json"
    if errors.is_file():
        for rec in _read_json(errors):
            rid = rec.get("recording_id")
            entry = out.setdefault(rid, {"steps": list(rec.get("step_annotations") or [])})
            entry["is_error"] = bool(rec.get("is_error"))
            entry["errors"] = {
                int(s["step_id"]): s.get("errors") or []
                for s in rec.get("step_annotations") or []
                if s.get("errors")
            }
            entry.setdefault("activity_id", rec.get("activity_id"))
    return out


def load_annotations(root: str | Path) -> dict[str, dict[str, Any]]:
    return _load_annotations(str(Path(root).resolve()))


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ReaderError(path, f"unreadable JSON: {e}") from e


def read_sync_pose_pkl(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(pv_ts (T,) int64 sorted, poses (T, 4, 4) float64 row-vector) from a sync pose pickle."""
    if not path.is_file():
        raise ReaderError(path, "pose pickle not found")
    try:
        with open(path, "rb") as f:
            data = pickle.load(f)
    except Exception as e:  # noqa: BLE001 - any unpickling failure is a bad file
        raise ReaderError(path, f"unreadable pose pickle: {type(e).__name__}: {e}") from e
    if not isinstance(data, dict) or not data:
        raise ReaderError(path, "sync pose pickle must be a non-empty dict {pv_ts: (pose, ts)}")
    ts = np.array(sorted(data), np.int64)
    poses = []
    for t in ts:
        entry = data[int(t)]
        pose = np.asarray(entry[0] if isinstance(entry, tuple | list) else entry, np.float64)
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise ReaderError(path, f"pose at ts {t} has shape {pose.shape} or is not finite")
        poses.append(pose)
    return ts, np.stack(poses)


def _bin(path: Path, count: int | None = None) -> np.ndarray:
    if not path.is_file():
        raise ReaderError(path, "calibration file not found")
    a = np.fromfile(path, np.float32)
    if count is not None and a.size != count:
        raise ReaderError(path, f"calibration file holds {a.size} float32 values, expected {count}")
    return a.astype(np.float64)


def ahat_ray_table(uv2xy: np.ndarray, depth_scale: float) -> np.ndarray:
    """(H*W, 3) float32 [x, y, 1] / (||xy1|| * scale): times a raw AHAT range gives the camera point."""
    xy1 = np.concatenate([uv2xy, np.ones(uv2xy.shape[:2] + (1,))], axis=-1).reshape(-1, 3)
    return (xy1 / (np.linalg.norm(xy1, axis=-1, keepdims=True) * depth_scale)).astype(np.float32)


def register_ahat_to_pv(
    raw: np.ndarray,
    rays: np.ndarray,
    ahat_to_pv_cv: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
) -> np.ndarray:
    """AHAT raw depth (ranges along the ray) -> (H, W) z-depth in meters in the PV (OpenCV) camera; 0 = hole.

    `rays` is ahat_ray_table(uv2xy, scale); `ahat_to_pv_cv` (4x4, column-vector) takes AHAT
    camera points into the PV OpenCV frame.
    """
    rng = raw.reshape(-1).astype(np.float32)
    m = ahat_to_pv_cv.astype(np.float32)
    # Written out rather than a (N,3)@(3,3) matmul: that goes through BLAS threads, slow on a busy CPU.
    cols = [rays[:, k] * rng for k in range(3)]
    p = np.stack([m[r, 0] * cols[0] + m[r, 1] * cols[1] + m[r, 2] * cols[2] + m[r, 3] for r in range(3)], 1)
    p = p[(rng > 0) & (p[:, 2] > 0.05)]
    u = K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2]
    v = K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]
    ui = np.round(u).astype(np.int64)
    vi = np.round(v).astype(np.int64)
    ok = (ui >= 0) & (ui < width) & (vi >= 0) & (vi < height)
    out = np.full(height * width, np.inf, np.float32)
    np.minimum.at(out, vi[ok] * width + ui[ok], p[ok, 2].astype(np.float32))  # z-buffer: nearest wins
    out = out.reshape(height, width)
    # AHAT is coarser than PV: fill the holes between splats from their nearest 3x3 neighbour.
    holes = ~np.isfinite(out)
    filled = cv2.erode(np.where(holes, np.float32(1e9), out), np.ones((3, 3), np.uint8))
    out = np.where(holes & (filled < 1e8), filled, out)
    out[~np.isfinite(out)] = 0.0
    return out.astype(np.float32)


class CaptainCook4DReader:
    """Reads CaptainCook4D HoloLens sync recordings; hands by MediaPipe + registered AHAT depth.

    Options:
      annotations_root: folder with annotation_json/ (default: the recording root).
      calibration_dir: hl2ss calibration tree (default `<root>/calibration`).
      ahat_depth_scale: raw AHAT units per meter; None reads `scale.bin`, and without it uses
        CaptainCook4D's 250 (the shared docs say: prefer scale.bin).
      handedness / surface_offset_m / model_path: detection settings (openego_assets.detection).
    """

    name: ClassVar[str] = SOURCE

    def __init__(
        self,
        annotations_root: str | None = None,
        calibration_dir: str | None = None,
        ahat_depth_scale: float | None = None,
        handedness: str = "chirality",
        surface_offset_m: float = 0.01,
        model_path: str | None = None,
    ):
        self.annotations_root = Path(annotations_root) if annotations_root else None
        self.calibration_dir = Path(calibration_dir) if calibration_dir else None
        self.ahat_depth_scale = ahat_depth_scale
        self.handedness = handedness
        self.sampling = DepthSampling(surface_offset_m=surface_offset_m)
        self.model_path = model_path

    def discover(self, root: Path) -> Iterator[RecordingRef]:
        root = Path(root)
        holo = root / "hololens"
        if not holo.is_dir():
            return
        for sync in sorted(holo.glob("*/sync")):
            rid = sync.parent.name
            files = {
                "root": root,
                "sync": sync,
                "meta": sync / "meta.yaml",
                "frames": sync / "pv" / "frames",
                "pv_pose": sync / "pv" / f"{rid}_pv_pose.pkl",
                "depth": sync / "depth_ahat" / "depth",
                "depth_pose": sync / "depth_ahat" / f"{rid}_depth_ahat_pose.pkl",
            }
            yield RecordingRef(SOURCE, rid, sync, files)

    # --- reading -----------------------------------------------------------------------------

    def read(self, ref: RecordingRef) -> RecordingData:
        files = ref.files
        root = Path(files["root"])
        meta = self._meta(files["meta"])
        width, height = int(meta["pv_width"]), int(meta["pv_height"])
        color = self._indexed(files["frames"], "color", ".jpg")
        depth_files = self._indexed(files["depth"], "depth", ".png")
        pv_ts, pv_pose = read_sync_pose_pkl(files["pv_pose"])
        d_ts, d_pose = read_sync_pose_pkl(files["depth_pose"])
        n = int(meta["num_of_frames"])
        for what, count in (("PV frames", len(color)), ("PV poses", len(pv_ts)), ("depth frames", len(depth_files)),
                            ("depth poses", len(d_ts))):  # fmt: skip
            if count != n:
                raise ReaderError(ref.path, f"meta.yaml says {n} frames but there are {count} {what}")
        if not np.array_equal(pv_ts, d_ts):
            raise ReaderError(files["depth_pose"], "depth poses are not keyed by the PV timestamps")
        if n > 1 and np.any(np.diff(pv_ts) <= 0):
            raise ReaderError(files["pv_pose"], "PV timestamps are not strictly increasing")
        t_s = (pv_ts - pv_ts[0]) / TICKS_PER_S
        fps = float(1.0 / np.median(np.diff(t_s))) if n > 1 else 30.0

        calib = (self.calibration_dir or root / "calibration") / str(meta["device_id"])
        K, pv_extr = self._pv_calibration(calib, width, height)
        uv2xy, ahat_extr, scale = self._ahat_calibration(calib, meta)
        rays = ahat_ray_table(uv2xy, scale)

        def images() -> Iterator[np.ndarray]:  # streamed: a recording's frames do not fit in memory
            for p in color:
                img = cv2.imread(str(p))
                if img is None or img.shape[:2] != (height, width):
                    raise ReaderError(p, f"PV frame is unreadable or not {width}x{height}")
                yield img

        def depths() -> Iterator[np.ndarray]:
            for i, p in enumerate(depth_files):
                raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
                if raw is None or raw.dtype != np.uint16 or raw.shape != uv2xy.shape[:2]:
                    raise ReaderError(p, f"AHAT depth is not a {uv2xy.shape[1]}x{uv2xy.shape[0]} uint16 PNG")
                yield register_ahat_to_pv(
                    raw,
                    rays,
                    self._ahat_to_pv(ahat_extr, d_pose[i], pv_pose[i], pv_extr),
                    K,
                    width,
                    height,
                )

        from openego_assets.detection.landmarker import detect_recording

        dets = detect_recording(images(), t_s, handedness=self.handedness, model_path=self.model_path)
        frames = hand_frames_from_detections(dets, depths(), K, t_s, self.sampling)
        frames.source_ts_ns = (pv_ts * 100).astype(np.int64)

        ann_root = self.annotations_root or root
        ann = load_annotations(ann_root).get(ref.native_id)
        if ann is None:
            raise ReaderError(
                Path(ann_root) / "annotation_json", f"no step annotations for recording {ref.native_id}"
            )
        rid = recording_id(SOURCE, ref.native_id)
        primitives, skipped = [], 0
        for step in ann["steps"]:
            if is_skipped(step):
                skipped += 1
                continue
            t0, t1 = float(step["start_time"]), float(step["end_time"])
            if t1 < t0:
                raise ReaderError(
                    Path(ann_root) / "annotation_json",
                    f"step {step.get('step_id')} of {ref.native_id} ends before it starts",
                )
            _, sentence = split_description(str(step["description"]))
            primitives.append(
                Primitive(
                    primitive_id=f"{rid}#{len(primitives)}",
                    recording_id=rid,
                    t_start=t0,
                    t_end=t1,
                    actor=infer_actor(frames, t0, t1),
                    objects=[],
                    label=sentence,
                    origin=Origin.NATIVE.value,
                )
            )
        rec = Recording(
            recording_id=rid,
            source=SOURCE,
            native_id=ref.native_id,
            task=ann.get("activity_name"),
            subject=f"person_{ann['person_id']}" if ann.get("person_id") is not None else None,
            environment=f"environment_{ann['environment']}" if ann.get("environment") is not None else None,
            fps=fps,
            num_frames=n,
            duration_s=n / fps,
            width=width,
            height=height,
            intrinsics=[float(x) for x in K.reshape(-1)],
            camera_model=json.dumps({"model": "pinhole"}),
            raw_uri=str(ref.path),
            license_id=license_id(SOURCE),
        )
        data = RecordingData(
            rec,
            frames.normalized(),
            primitives,
            extras={
                "skipped_steps": skipped,
                "is_error": ann.get("is_error"),
                "errors": ann.get("errors", {}),
                "device_id": str(meta["device_id"]),
            },
        )
        data.validate(str(ref.path))
        return data

    # --- pieces ------------------------------------------------------------------------------

    @staticmethod
    def _meta(path: Path) -> dict[str, Any]:
        if not path.is_file():
            raise ReaderError(path, "meta.yaml not found")
        try:
            meta = yaml.safe_load(path.read_text())
        except yaml.YAMLError as e:
            raise ReaderError(path, f"unreadable YAML: {e}") from e
        need = ("device_id", "num_of_frames", "pv_width", "pv_height", "depth_width", "depth_height")
        missing = [k for k in need if not isinstance(meta, dict) or k not in meta]
        if missing:
            raise ReaderError(path, f"meta.yaml lacks {missing}")
        if meta.get("depth_mode", "ahat") != "ahat":
            raise ReaderError(path, f"depth_mode {meta['depth_mode']!r} is not supported (only ahat)")
        return meta

    @staticmethod
    def _indexed(folder: Path, prefix: str, suffix: str) -> list[Path]:
        if not folder.is_dir():
            raise ReaderError(folder, f"folder of {prefix}-%06d{suffix} frames not found")
        items = []
        for p in folder.iterdir():
            m = FRAME_RE.match(p.name)
            if m and m.group(1) == prefix and p.suffix == suffix:
                items.append((int(m.group(2)), p))
        items.sort()
        if [i for i, _ in items] != list(range(len(items))):
            raise ReaderError(folder, f"{prefix} frames are not numbered 0..{len(items) - 1} without gaps")
        return [p for _, p in items]

    @staticmethod
    def _pv_calibration(calib: Path, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        pv = calib / "personal_video"
        folder = pv / f"1000_{width}_{height}"
        f = _bin(folder / "focal_length.bin", 2)
        c = _bin(folder / "principal_point.bin", 2)
        if not (f > 0).all():
            raise ReaderError(folder / "focal_length.bin", f"focal lengths must be positive, got {f}")
        K = np.array([[f[0], 0.0, c[0]], [0.0, f[1], c[1]], [0.0, 0.0, 1.0]])
        extr_path = pv / "extrinsics.bin"
        extr = _bin(extr_path, 16).reshape(4, 4) if extr_path.is_file() else np.eye(4)
        return K, extr

    def _ahat_calibration(self, calib: Path, meta: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, float]:
        ahat = calib / "rm_depth_ahat"
        h, w = int(meta["depth_height"]), int(meta["depth_width"])
        uv2xy = _bin(ahat / "uv2xy.bin", h * w * 2).reshape(h, w, 2)
        extr = _bin(ahat / "extrinsics.bin", 16).reshape(4, 4)
        if self.ahat_depth_scale is not None:
            scale = float(self.ahat_depth_scale)
        elif (ahat / "scale.bin").is_file():
            scale = float(_bin(ahat / "scale.bin", 1)[0])
        else:
            log.warning(
                "%s: no scale.bin; using CaptainCook4D's AHAT depth scale %s", ahat, CAPTAINCOOK_AHAT_SCALE
            )
            scale = CAPTAINCOOK_AHAT_SCALE
        if not scale > 0:
            raise ReaderError(ahat / "scale.bin", f"AHAT depth scale must be positive, got {scale}")
        return uv2xy, extr, scale

    @staticmethod
    def _ahat_to_pv(
        ahat_extr: np.ndarray, depth_pose: np.ndarray, pv_pose: np.ndarray, pv_extr: np.ndarray
    ) -> np.ndarray:
        """Column-vector 4x4: AHAT camera -> PV OpenCV camera, from hl2ss row-vector matrices.

        Row form: p_pv = p_ahat @ inv(E_ahat) @ P_depth @ inv(P_pv) @ E_pv (camera <- rig <- world).
        """
        row = np.linalg.inv(ahat_extr) @ depth_pose @ np.linalg.inv(pv_pose) @ pv_extr
        col = row.T
        flip = np.eye(4)
        flip[:3, :3] = PV_FROM_HL2SS
        return flip @ col
