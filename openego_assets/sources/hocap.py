"""HO-Cap reader, current release layout (meta.yaml): hands in the HoloLens PV camera frame.

Layout: `<root>/calibration/{intrinsics,extrinsics,mano}/` beside `<root>/<subject>/<sequence>/`
holding `meta.yaml`, `poses_pv.npy`, `poses_m.npy`, `poses_o.npy` and one folder per RealSense
serial with `label_%06d.npz`.

Keypoint path (default): `hand_joints_3d` (metres, that RealSense camera's frame) -> world with
T_world_rs = inv(tag_1) @ extrinsics[serial] (each extrinsic a row-major 3x4 camera -> rs_master)
-> PV camera with inv(T_world_pv); `poses_pv.npy` rows are x, y, z, w quaternion + translation.
MANO path (`hand_source="mano"`, needs the user's MANO files): `poses_m.npy` (2, N, 51), row 0
right, row 1 left: axis-angle root, 45 PCA coefficients over the full basis, translation; world
frame. FK runs in world, then the points move to the camera (never the parameters). The fits
were made with manopth (HO-Cap-Annotation installs gobanana520/manopth): by default the left
model's shapedirs are used as shipped (no smplx#48 fix) and the index tip is vertex 319;
`mano_left_shapedirs` / `mano_tips` = "auto" pick by the shipped keypoints.
Label rows: as many as `mano_sides`, in its order (the official image_label_viewer), or two rows
[right, left] with -1 for an absent hand (the 2025-01-13 fixed labels).
A side absent from `mano_sides`, or an all -1 row, is a missing hand.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import yaml

from openego_assets.annotation.base import ObjectTrack
from openego_assets.errors import ReaderError
from openego_assets.mano import FINGERTIP_VERTICES, LEFT_SHAPEDIRS
from openego_assets.recording import HandFrames, RecordingData, make_recording
from openego_assets.safe_io import open_npy, read_text
from openego_assets.sources.base import RecordingRef, hardened
from openego_assets.transforms.geometry import (
    apply_rigid,
    finite_xyz,
    invert_rigid,
    project_pinhole,
    quat_xyzw_to_matrix,
    rigid,
)
from schemas.joints import NUM_JOINTS

SOURCE = "hocap"
FPS = 30.0  # frames are indexed, no timestamps are shipped
POSES_M_ROW = {"right": 0, "left": 1}  # official loader: poses[0 if side == "right" else 1]
# Fixed labels (README news 2025-01-13) with both rows whatever mano_sides says: [right, left].
LABEL_ROWS_BOTH = ("right", "left")
# Tip conventions a HO-Cap fit may have used, the annotation pipeline's fork first (the default).
HOCAP_TIPS = ("manopth_gobanana520", "manopth")
# config/hocap_info.yaml object_descriptors (the ids seen in the public sample; others stay ids).
OBJECT_NAMES = {
    "G18_1": "green_tea_latte_mix",
    "G18_2": "projector_remote",
    "G18_3": "right_shoe",
    "G18_4": "left_shoe",
}


def _yaml(path: Path) -> Any:
    if not path.is_file():
        raise ReaderError(path, "file is missing")
    try:
        return yaml.safe_load(read_text(path, "YAML file"))  # size-capped, strict UTF-8
    except (OSError, yaml.YAMLError) as e:
        raise ReaderError(path, f"cannot parse YAML: {e}") from None


def _npy(path: Path, shape_tail: tuple[int, ...], expected: tuple[int, ...] | None = None) -> np.ndarray:
    """A float64 copy of the .npy at `path`: its header is checked (shape, dtype, file length)
    against what meta.yaml implies before a byte of data is read (safe_io.open_npy)."""
    if not path.is_file():
        raise ReaderError(path, "file is missing")

    def check(shape: tuple[int, ...]) -> str | None:
        if shape[-len(shape_tail) :] != shape_tail:
            return f"expected (..., {', '.join(map(str, shape_tail))})"
        if expected is not None and shape != expected:
            return f"expected {expected} (the frames meta.yaml says)"
        return None

    a = open_npy(path, check, "array")
    try:
        return np.asarray(a, np.float64)
    except (OSError, ValueError) as e:
        raise ReaderError(path, f"cannot read array: {e}; truncated file?") from None


def _object_tracks(
    path: Path, object_ids: list[str], pv_from_world: np.ndarray, t_s: np.ndarray
) -> list[ObjectTrack]:
    """Each object of meta.yaml's `object_ids` in the PV camera frame per frame, from
    `poses_o.npy` ((objects, frames, 7): qx, qy, qz, qw, tx, ty, tz in the world frame, as the
    toolkit's sequence_loader.load_object_poses reads it); [] when the file is absent."""
    if not path.is_file() or not object_ids:
        return []
    n = len(t_s)
    poses = _npy(path, (n, 7), (len(object_ids), n, 7))
    out = []
    for k, oid in enumerate(object_ids):
        world = poses[k, :, 4:7]
        gone = np.asarray(missing_rows(poses[k][:, None, :]), bool)
        world = np.where(gone[:, None], np.nan, world)
        cam = apply_rigid(pv_from_world, world[:, None, :])[:, 0]
        out.append(
            ObjectTrack(OBJECT_NAMES.get(oid, oid), np.asarray(t_s, np.float64), cam.astype(np.float32))
        )
    return out


def _mat34(values: Any, path: Path, key: str) -> np.ndarray:
    v = np.asarray(values, np.float64).reshape(-1)
    if v.size != 12 or not np.isfinite(v).all():
        raise ReaderError(path, f"extrinsics[{key}] must be 12 finite numbers (row-major 3x4), got {v.size}")
    m = np.eye(4)
    m[:3] = v.reshape(3, 4)
    return m


def missing_rows(a: np.ndarray) -> np.ndarray | np.bool:
    """Rows (over the last axes) that are the -1 'missing' sentinel (one bool for a single row)."""
    return np.all(a.reshape(a.shape[: a.ndim - 2] + (-1,)) == -1, axis=-1) if a.ndim >= 2 else np.all(a == -1)


@hardened
class HOCapReader:
    """Reads HO-Cap sequences into HoloLens-PV-frame MANO-21 joints.

    Options:
      hand_source: "keypoints" (label_*.npz hand_joints_3d) or "mano" (poses_m.npy + MANO files).
      mano_model_dir: folder with MANO_RIGHT.pkl / MANO_LEFT.pkl (mano path only).
      flat_hand_mean: MANO PCA poses are relative to the flat hand (first toolkit) or to hands_mean
        (current toolkit, default False).
      label_hand_order: "mano_sides" (default): the first axis of hand_joints_3d has one row per
        `mano_sides` entry in that order, or two rows [right, left] (-1 for an absent hand) when
        mano_sides names one hand; "right_left": always two rows [right, left].
      mano_left_shapedirs: "manopth" (default, as HO-Cap's manopth fitted), "fixed" (smplx#48
        flip) or "auto" (the one whose joints match the shipped label keypoints better).
      mano_tips: fingertip vertices, "manopth_gobanana520" (default, index tip 319), "manopth"
        (hassony2, 317), "smplx", or "auto" (the manopth set matching the keypoints better).
      keypoint_serial: RealSense serial whose labels to use (default: per frame and hand, the first
        serial, in meta.yaml order, whose label has that hand).
      visibility: "tracked" (a hand's 21 joints whenever it has a value) or "in_image" (also inside
        the PV image).
    """

    name: ClassVar[str] = SOURCE

    def __init__(
        self,
        hand_source: str = "keypoints",
        mano_model_dir: str | Path | None = None,
        flat_hand_mean: bool = False,
        label_hand_order: str = "mano_sides",
        keypoint_serial: str | None = None,
        visibility: str = "tracked",
        calibration_dir: str | Path | None = None,
        mano_left_shapedirs: str = "manopth",
        mano_tips: str = "manopth_gobanana520",
    ):
        if hand_source not in ("keypoints", "mano"):
            raise ValueError(f"hand_source must be 'keypoints' or 'mano', got {hand_source!r}")
        if label_hand_order not in ("mano_sides", "right_left"):
            raise ValueError(
                f"label_hand_order must be 'mano_sides' or 'right_left', got {label_hand_order!r}"
            )
        if visibility not in ("tracked", "in_image"):
            raise ValueError(f"visibility must be 'tracked' or 'in_image', got {visibility!r}")
        if mano_left_shapedirs not in (*LEFT_SHAPEDIRS, "auto"):
            raise ValueError(f"mano_left_shapedirs must be one of {(*LEFT_SHAPEDIRS, 'auto')}")
        if mano_tips != "auto" and mano_tips not in FINGERTIP_VERTICES:
            raise ValueError(f"mano_tips must be 'auto' or one of {sorted(FINGERTIP_VERTICES)}")
        self.mano_left_shapedirs = mano_left_shapedirs
        self.mano_tips = mano_tips
        self.hand_source = hand_source
        self.mano_model_dir = mano_model_dir
        self.flat_hand_mean = bool(flat_hand_mean)
        self.label_hand_order = label_hand_order
        self.keypoint_serial = keypoint_serial
        self.visibility = visibility
        self.calibration_dir = Path(calibration_dir) if calibration_dir else None
        # (side, left shapedirs, tips) -> MANO layer; "<side>_pca" -> (components, mean)
        self._mano_layers: dict[tuple[str, str, str] | str, Any] = {}

    def discover(self, root: Path) -> Iterator[RecordingRef]:
        root = Path(root)
        metas = [root / "meta.yaml"] if (root / "meta.yaml").is_file() else []
        metas += sorted(root.glob("*/meta.yaml")) + sorted(root.glob("*/*/meta.yaml"))
        for meta in metas:
            seq = meta.parent
            yield RecordingRef(SOURCE, f"{seq.parent.name}_{seq.name}", seq, {"meta": meta})

    # --- calibration ---------------------------------------------------------------------------

    def _calib(self, seq: Path) -> Path:
        return self.calibration_dir or seq.parent.parent / "calibration"

    def _world_from_rs(self, calib: Path, meta: dict[str, Any], serials: list[str]) -> dict[str, np.ndarray]:
        path = calib / "extrinsics" / str(meta.get("extrinsics", ""))
        data = _yaml(path)
        try:
            ext = data["extrinsics"]
            tag_1 = _mat34(ext["tag_1"], path, "tag_1")
        except (KeyError, TypeError):
            raise ReaderError(path, "needs extrinsics: {<serial>: [12], tag_1: [12]}") from None
        out = {}
        for s in serials:
            if s not in ext:
                raise ReaderError(path, f"no extrinsics for RealSense {s}")
            out[s] = np.linalg.inv(tag_1) @ _mat34(ext[s], path, s)
        return out

    def _pv_intrinsics(self, calib: Path, serial: str) -> tuple[np.ndarray, Path]:
        path = calib / "intrinsics" / f"{serial}.yaml"
        data = _yaml(path)
        try:
            c = data["color"]
            K = np.array([[c["fx"], 0.0, c["ppx"]], [0.0, c["fy"], c["ppy"]], [0.0, 0.0, 1.0]], np.float64)
        except (KeyError, TypeError):
            raise ReaderError(path, "needs color: {fx, fy, ppx, ppy}") from None
        return K, path

    # --- hands ---------------------------------------------------------------------------------

    def _keypoints_world(
        self, seq: Path, meta: dict[str, Any], n: int, world_from_rs: dict[str, np.ndarray]
    ) -> dict[str, np.ndarray]:
        sides = list(meta.get("mano_sides") or [])
        serials = [self.keypoint_serial] if self.keypoint_serial else list(world_from_rs)
        out = {h: np.full((n, NUM_JOINTS, 3), np.nan) for h in ("left", "right")}
        found = 0
        for i in range(n):
            wanted = set(sides)
            for s in serials:
                if not wanted:
                    break
                path = seq / s / f"label_{i:06d}.npz"
                if not path.is_file():
                    continue
                found += 1
                try:
                    with np.load(path, allow_pickle=False) as z:
                        kp = np.asarray(z["hand_joints_3d"], np.float64)
                except KeyError:
                    raise ReaderError(path, "label lacks hand_joints_3d") from None
                except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
                    raise ReaderError(path, f"cannot read label: {e}; truncated file?") from None
                order = self._label_order(kp.shape, sides, path)
                for row, hand in enumerate(order):
                    if hand not in sides and not missing_rows(kp[row]):
                        raise ReaderError(path, f"row {row} ({hand}) has values but mano_sides is {sides}")
                    if hand not in wanted or missing_rows(kp[row]):
                        continue  # -1 here: another camera's label may still have this hand
                    if not np.isfinite(kp[row]).all():
                        raise ReaderError(path, f"{hand} hand row is neither -1 (missing) nor finite")
                    out[hand][i] = apply_rigid(world_from_rs[s], kp[row])
                    wanted.discard(hand)
        if n and sides and not found:
            raise ReaderError(
                seq,
                f"no label_*.npz of any camera ({', '.join(serials)}) for any of the {n} frames: labels missing",
            )
        return out

    def _label_order(self, shape: tuple[int, ...], sides: list[str], path: Path) -> list[str]:
        """Which hand each row of a label's hand_joints_3d is."""
        rows = shape[0] if len(shape) == 3 and shape[1:] == (NUM_JOINTS, 3) else -1
        if self.label_hand_order == "right_left":
            if rows == 2:
                return list(LABEL_ROWS_BOTH)
        elif rows == len(sides):
            return sides  # examples/image_label_viewer.py: side = mano_sides[idx]
        elif rows == 2 and len(sides) == 1:
            return list(LABEL_ROWS_BOTH)  # fixed labels: both rows, the absent hand all -1
        expected = (
            "(2, 21, 3)" if self.label_hand_order == "right_left" else f"({len(sides)}, 21, 3) or (2, 21, 3)"
        )
        raise ReaderError(path, f"hand_joints_3d has shape {shape}, expected {expected} for hands {sides}")

    def _mano_layer(self, side: str, left_shapedirs: str, tips: str):
        from openego_assets import mano

        key = (side, left_shapedirs if side == "left" else "-", tips)
        if key not in self._mano_layers:
            self._mano_layers[key] = mano.ManoLayer(
                self.mano_model_dir,
                side,
                use_pca=False,
                flat_hand_mean=True,
                fingertips=tips,
                fix_left_shapedirs=left_shapedirs == "fixed",
            )
        if side + "_pca" not in self._mano_layers:
            data = mano.load_mano_pickle(mano.model_file(self.mano_model_dir, side))
            self._mano_layers[side + "_pca"] = (
                np.asarray(data["hands_components"], np.float64),
                np.asarray(data["hands_mean"], np.float64).reshape(-1),
            )
        return self._mano_layers[key], self._mano_layers[side + "_pca"]

    def _mano_world(
        self,
        seq: Path,
        meta: dict[str, Any],
        n: int,
        calib: Path,
        keypoints: Any,
        provenance: dict[str, Any],
    ) -> dict[str, np.ndarray]:
        """World-frame MANO joints; `keypoints()` gives the label keypoints in world for "auto"."""
        path = seq / "poses_m.npy"
        poses = _npy(path, (51,), (2, n, 51))
        if poses.shape[:2] != (2, n):
            raise ReaderError(path, f"array has shape {poses.shape}, expected (2, {n}, 51)")
        betas_path = calib / "mano" / f"{meta.get('subject_id')}.yaml"
        betas = np.asarray((_yaml(betas_path) or {}).get("betas", []), np.float64)
        if betas.shape != (10,) or not np.isfinite(betas).all():
            raise ReaderError(betas_path, f"betas must be 10 finite numbers, got shape {betas.shape}")
        sides = list(meta.get("mano_sides") or [])
        shapedirs = LEFT_SHAPEDIRS if self.mano_left_shapedirs == "auto" else (self.mano_left_shapedirs,)
        tips = HOCAP_TIPS if self.mano_tips == "auto" else (self.mano_tips,)
        variants = [(sd, tp) for sd in shapedirs for tp in tips]  # the defaults come first
        results = {v: {h: np.full((n, NUM_JOINTS, 3), np.nan) for h in ("left", "right")} for v in variants}
        for hand in sides:
            p = poses[POSES_M_ROW[hand]]
            ok = ~missing_rows(p[:, None, :])
            bad = ok & ~np.isfinite(p).all(axis=1)
            if bad.any():
                raise ReaderError(
                    path, f"{hand} hand frame {int(np.argmax(bad))} is neither -1 (missing) nor finite"
                )
            if not ok.any():
                continue
            for v in variants:
                layer, (components, mean) = self._mano_layer(hand, *v)
                # 45 PCA coefficients over the full basis -> axis-angle, relative to the flat hand.
                aa = p[ok, 3:48] @ components[:45]
                if not self.flat_hand_mean:
                    aa = aa + mean[None]
                results[v][hand][ok] = layer.forward(p[ok, :3], aa, betas, p[ok, 48:51])
        chosen = variants[0]
        if len(variants) > 1:
            kp = keypoints()
            # Every variant has the same finite joints (those of the labelled frames), so the
            # same count: with any, each variant has its error.
            errors: dict[tuple[str, str], float] = {}
            count = 0
            for v in variants:
                per_hand = [np.linalg.norm(results[v][h] - kp[h], axis=-1) for h in ("left", "right")]
                d = np.concatenate([x[np.isfinite(x)] for x in per_hand])
                count = d.size // NUM_JOINTS
                if d.size:
                    errors[v] = float(d.mean())
            if count:
                # Mean, not median: the tip sets differ in one joint only. Ties keep the default.
                chosen = min(variants, key=lambda v: (round(errors[v], 7), variants.index(v)))
                provenance["mano_auto_mean_error_mm"] = {
                    "/".join(v): round(e * 1000.0, 3) for v, e in errors.items()
                }
            provenance["mano_auto_hand_frames"] = count
        if self.mano_left_shapedirs != "manopth" and "left" in sides:
            provenance["mano_left_shapedirs"] = chosen[0]
        if self.mano_tips != "manopth_gobanana520":
            provenance["mano_tips"] = chosen[1]
        return results[chosen]

    # --- read ----------------------------------------------------------------------------------

    def read(self, ref: RecordingRef) -> RecordingData:
        seq = Path(ref.path)
        meta_path = seq / "meta.yaml"
        meta = _yaml(meta_path)
        if not isinstance(meta, dict):
            raise ReaderError(meta_path, "meta.yaml is not a mapping")
        try:
            n = int(meta["num_frames"])
            serials = [str(s) for s in meta["realsense"]["serials"]]
            hl = meta["hololens"]
            hl_serial = str(hl["serial"])
            width, height = int(hl["pv_width"]), int(hl["pv_height"])
        except (KeyError, TypeError, ValueError) as e:
            raise ReaderError(meta_path, f"missing or bad key {e}") from None
        sides = list(meta.get("mano_sides") or [])
        if any(s not in POSES_M_ROW for s in sides):
            raise ReaderError(meta_path, f"mano_sides {sides} must name 'left'/'right'")
        calib = self._calib(seq)
        K, _ = self._pv_intrinsics(calib, hl_serial)

        pv_path = seq / "poses_pv.npy"
        pv = _npy(pv_path, (7,), (n, 7))
        if pv.shape != (n, 7):
            raise ReaderError(pv_path, f"array has shape {pv.shape}, expected ({n}, 7)")
        qn = np.linalg.norm(pv[:, :4], axis=1)
        pv_ok = np.isfinite(pv).all(axis=1) & ~missing_rows(pv[:, None, :]) & (np.abs(qn - 1.0) < 1e-3)
        safe = np.where(pv_ok[:, None], pv, np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
        world_from_pv = rigid(quat_xyzw_to_matrix(safe[:, :4]), safe[:, 4:7])
        pv_from_world = invert_rigid(world_from_pv)

        provenance: dict[str, Any] = {}
        if self.hand_source == "keypoints":
            world = self._keypoints_world(seq, meta, n, self._world_from_rs(calib, meta, serials))
        else:

            def keypoints() -> dict[str, np.ndarray]:
                return self._keypoints_world(seq, meta, n, self._world_from_rs(calib, meta, serials))

            world = self._mano_world(seq, meta, n, calib, keypoints, provenance)
        joints, visible = {}, {}
        for hand in ("left", "right"):
            cam = apply_rigid(pv_from_world, world[hand])
            vis = finite_xyz(cam) & pv_ok[:, None]
            if self.visibility == "in_image":
                with np.errstate(invalid="ignore"):
                    uv = project_pinhole(cam, K)
                    vis &= (
                        (cam[..., 2] > 0)
                        & (uv[..., 0] >= 0)
                        & (uv[..., 0] < width)
                        & (uv[..., 1] >= 0)
                        & (uv[..., 1] < height)
                    )
            cam[~vis] = np.nan
            joints[hand], visible[hand] = cam.astype(np.float32), vis

        frames = HandFrames(
            t_s=np.arange(n, dtype=np.float64) / FPS,
            left_joints=joints["left"],
            right_joints=joints["right"],
            left_visible=visible["left"],
            right_visible=visible["right"],
        )
        object_ids = [str(o) for o in meta.get("object_ids") or []]
        subject = meta.get("subject_id")
        rec = make_recording(
            SOURCE,
            ref.native_id,
            task=f"task_{meta['task_id']}" if meta.get("task_id") is not None else None,
            subject=str(subject) if subject is not None else None,
            fps=FPS,
            num_frames=n,
            width=width,
            height=height,
            intrinsics=K,
            camera_model=json.dumps({"model": "pinhole", "camera": f"hololens {hl_serial} PV"}),
            raw_uri=str(seq),
            provenance=provenance,
        )
        extras = {
            "object_ids": object_ids,
            "objects": [OBJECT_NAMES.get(o, o) for o in object_ids],
            "mano_sides": sides,
            "hand_source": self.hand_source,
            "camera_to_world": world_from_pv,
            "pv_pose_valid": pv_ok,
        }
        data = RecordingData(rec, frames, [], extras)
        data.validate(str(meta_path))
        data.objects = _object_tracks(seq / "poses_o.npy", object_ids, pv_from_world, frames.t_s)
        return data
