"""EgoDex (Apple, 2025) native reader: `<split>/<task>/<n>.hdf5` (+ `<n>.mp4`).

Every `transforms/<joint>` is the joint's pose in the ARKit world frame (T_world_joint) and
`transforms/camera` is the camera pose T_world_camera; a joint in the camera frame is
inv(T_world_camera) @ T_world_joint, per frame. MANO-21 takes 21 of the 25 joints per hand: the
wrist is `<side>Hand` (never `<side>Arm`) and the four finger metacarpals are dropped.
Visibility is `confidences/<joint>` above a floor threshold; the raw confidences are kept
(HandFrames.*_confidence). A part1 file's empty (0, 3) `camera/intrinsic` is replaced with
Apple's constant K, and Recording.provenance says so. Facts and doubts: docs/sources/egodex.md.
"""

from __future__ import annotations

import json
import math
import mmap
import os
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar, Literal

import h5py
import numpy as np

from openego_assets.errors import HDF5_DAMAGE, ReaderError
from openego_assets.hdf5_layout import H5Layout, Unsupported
from openego_assets.recording import HandFrames, RecordingData, make_recording
from openego_assets.safe_io import read_text
from openego_assets.sources.base import RecordingRef, hardened
from openego_assets.transforms.actors import primitive_over
from openego_assets.transforms.geometry import finite_xyz
from openego_assets.transforms.hand_units import check_meters
from schemas.joints import NUM_JOINTS
from schemas.records import Primitive
from schemas.sources import ACTORS, Actor, Origin, Source, recording_id

SOURCE = Source.EGODEX.value
FPS = 30.0  # HDF5 row i is MP4 frame i; the files carry no timestamps
ANNOTATIONS_DIR = "annotations"  # the OpenEgo release's EgoDex annotations, not native

_FINGERS = ("Index", "Middle", "Ring", "Little")
_SEGMENTS = ("Knuckle", "IntermediateBase", "IntermediateTip", "Tip")


def mano21_joint_names(side: str) -> list[str]:
    """EgoDex transform names of one side's MANO-21 joints, in canonical order."""
    thumb = [f"{side}Thumb{s}" for s in _SEGMENTS]  # Knuckle=CMC, IntermediateBase=MCP, ...Tip=IP
    fingers = [f"{side}{f}Finger{s}" for f in _FINGERS for s in _SEGMENTS]  # Knuckle=MCP .. Tip
    return [f"{side}Hand", *thumb, *fingers]


def all_joint_names() -> list[str]:
    """All 68 EgoDex skeleton transforms (without `camera`)."""
    names: list[str] = []
    for side in ("left", "right"):
        names += [f"{side}Shoulder", f"{side}Arm", f"{side}Forearm"]
        names += mano21_joint_names(side)
        names += [f"{side}{f}FingerMetacarpal" for f in _FINGERS]
    names += ["hip"] + [f"spine{i}" for i in range(1, 8)] + [f"neck{i}" for i in range(1, 5)]
    return names


LEFT_JOINTS = mano21_joint_names("left")
RIGHT_JOINTS = mano21_joint_names("right")
HAND_JOINTS = LEFT_JOINTS + RIGHT_JOINTS

# ARKit cameras look down -z with y up; OpenCV looks down +z with y down.
ARKIT_TO_OPENCV = np.diag([1.0, -1.0, -1.0])

# Apple's constant K (ml-egodex utils/data_utils.py, get_camera_intrinsics: "it is always the
# same"), float32 as there. Used when a file's `camera/intrinsic` is empty: every part1 file
# ships it with shape (0, 3) (ml-egodex issue #10).
APPLE_INTRINSICS = np.array(
    [[736.6339, 0.0, 960.0], [0.0, 736.6339, 540.0], [0.0, 0.0, 1.0]], np.float32
).astype(np.float64)
EMPTY_INTRINSIC_SHAPE = (0, 3)
DEFAULT_INTRINSICS_NOTE = "default (ml-egodex get_camera_intrinsics)"

# Real test split: untracked joints score 0.0032246 (printed "0.0032") or 0.0; the default sits
# just above that floor (docs/sources/egodex.md).
DEFAULT_CONFIDENCE_THRESHOLD = 0.01
ALL_ZERO_CONFIDENCE = ("visible", "invisible")


def decode_attr(value: Any) -> Any:
    """HDF5 string attributes come back as str, bytes or numpy scalars/arrays of them."""
    if isinstance(value, np.ndarray):
        if value.shape == ():
            return decode_attr(value[()])
        return [decode_attr(v) for v in value.tolist()]
    if isinstance(value, bytes | np.bytes_):
        return bytes(value).decode("utf-8", errors="replace")
    if isinstance(value, np.generic):
        return value.item()
    return value


def select_description(attrs: dict[str, Any]) -> str | None:
    """The episode description by the official rule (ml-egodex simple_dataset.py)."""
    d1 = attrs.get("llm_description") or None
    d2 = attrs.get("llm_description2") or None
    if str(attrs.get("llm_type", "")).strip() == "reversible":
        which = str(attrs.get("which_llm_description", "1")).strip()
        chosen, other = (d1, d2) if which == "1" else (d2, d1)
        return chosen or other
    return d1 or d2


def release_actor(actors: Any, file: Path) -> str:
    """The OpenEgo release's `actors` list -> one canonical actor."""
    if isinstance(actors, str):
        actors = [actors]
    if not isinstance(actors, list) or not actors or not all(a in ACTORS for a in actors):
        raise ReaderError(file, f"actors {actors!r} is not a non-empty list of {ACTORS}")
    found = set(actors)
    if Actor.BOTH_HANDS in found or {Actor.LEFT_HAND, Actor.RIGHT_HAND} <= found:
        return Actor.BOTH_HANDS.value
    if len(found) == 1:
        return actors[0]
    hands = found - {Actor.PERSON}
    return hands.pop() if len(hands) == 1 else Actor.PERSON.value


def read_release_annotation(path: Path, rid: str) -> tuple[str | None, list[Primitive]]:
    """(task, primitives) of an OpenEgo release annotation JSON (task, actions[...])."""
    try:
        doc = json.loads(read_text(path, "JSON annotation"))  # size-capped, strict UTF-8
    except json.JSONDecodeError as e:
        raise ReaderError(path, f"not a readable JSON annotation: {e}") from e
    if not isinstance(doc, dict) or not isinstance(doc.get("actions", []), list):
        raise ReaderError(path, "expected an object with an `actions` list")
    out = []
    for i, a in enumerate(doc.get("actions", [])):
        try:
            t0, t1 = float(a["start_timestamp"]), float(a["end_timestamp"])
            label = str(a["label"])
            objects = [str(o) for o in a.get("objects", [])]
            actors = a["actors"]
        except (KeyError, TypeError, ValueError) as e:
            raise ReaderError(path, f"action {i} lacks start/end_timestamp, label or actors: {e!r}") from e
        if not (np.isfinite(t0) and np.isfinite(t1)) or t1 < t0:
            raise ReaderError(path, f"action {i} has start {t0} after end {t1}")
        out.append(
            Primitive(
                primitive_id=f"{rid}#release{i}",
                recording_id=rid,
                t_start=t0,
                t_end=t1,
                actor=release_actor(actors, path),
                objects=objects,
                label=label,
                origin=Origin.RELEASE.value,
            )
        )
    task = doc.get("task")
    return (str(task) if task else None), out


def split_list_attr(value: Any) -> list[str]:
    """`object`/`llm_objects` attrs: a list, or a comma-separated string."""
    if value is None:
        return []
    if isinstance(value, list):
        return [str(v).strip() for v in value if str(v).strip()]
    return [s.strip() for s in str(value).split(",") if s.strip()]


def _existing_entries(folder: Path) -> dict[str, bool]:
    """Per name in `folder`, whether it exists as `Path.exists()` says (a link: if its target
    does); a missing or unreadable folder lists nothing."""
    got: dict[str, bool] = {}
    try:
        with os.scandir(folder) as it:
            for e in it:
                got[e.name] = not e.is_symlink() or os.path.exists(e.path)
    except OSError:
        pass
    return got


@hardened
class EgoDexReader:
    """EgoDex episodes -> camera-frame MANO-21 hands, the episode description as a primitive.

    Options:
      confidence_threshold: a joint is visible when `confidences/<joint>` > this (default 0.01,
        just above the untracked floor 0.0032246/0.0 of real files); without a `confidences` group
        every finite joint is visible. The raw confidences go to HandFrames.*_confidence (the
        warehouse columns), so a stricter threshold needs no re-ingest.
      all_zero_confidence: what a hand whose confidences are all 0 in the whole episode, while
        its transforms are finite, becomes: "visible" (default; treated as "no confidence
        recorded": every finite joint visible, its stored confidences NaN) or "invisible"
        (thresholded like any other hand: all hidden). Either way the hand is named in
        Recording.provenance `all_zero_confidence_hands`.
      camera_axes: "opencv" (default; `transforms/camera` has x right, y down, z forward, which
        the official drawing code implies) or "arkit" (x right, y up, z backward; flipped to OpenCV).
      image_size: (width, height); None derives it from the principal point (EgoDex K has it at
        the exact image centre: 960, 540 -> 1920x1080).
      read_annotations: also read `annotations/<split>/<task>/<n>.json` of the OpenEgo release.
    """

    name: ClassVar[str] = SOURCE

    def __init__(
        self,
        confidence_threshold: float = DEFAULT_CONFIDENCE_THRESHOLD,
        all_zero_confidence: Literal["visible", "invisible"] = "visible",
        camera_axes: Literal["opencv", "arkit"] = "opencv",
        image_size: tuple[int, int] | None = None,
        read_annotations: bool = True,
        fps: float = FPS,
    ):
        if camera_axes not in ("opencv", "arkit"):
            raise ValueError(f"camera_axes must be 'opencv' or 'arkit', got {camera_axes!r}")
        if all_zero_confidence not in ALL_ZERO_CONFIDENCE:
            raise ValueError(
                f"all_zero_confidence must be one of {ALL_ZERO_CONFIDENCE}, got {all_zero_confidence!r}"
            )
        if not math.isfinite(float(confidence_threshold)):
            raise ValueError(f"confidence_threshold must be finite, got {confidence_threshold!r}")
        self.confidence_threshold = float(confidence_threshold)
        self.all_zero_confidence = all_zero_confidence
        self.camera_axes = camera_axes
        self.image_size = tuple(image_size) if image_size is not None else None
        self.read_annotations = read_annotations
        self.fps = float(fps)

    # --- discovery -------------------------------------------------------------------------

    def discover(self, root: Path) -> Iterator[RecordingRef]:
        # By folder listings, not a stat per candidate file (~2 a episode; 338k episodes).
        root = Path(root)
        for dirpath, dirnames, filenames in os.walk(root):
            dirnames.sort()
            folder = Path(dirpath)
            if folder == root and ANNOTATIONS_DIR in dirnames:
                dirnames.remove(ANNOTATIONS_DIR)
            if not any(fn.endswith(".hdf5") for fn in filenames):
                continue
            listed = _existing_entries(folder)
            rel_dir = folder.relative_to(root)
            annotations = root / ANNOTATIONS_DIR / rel_dir
            annotated = _existing_entries(annotations) if self.read_annotations else {}
            prefix = "" if rel_dir == Path(".") else f"{rel_dir.as_posix()}/"
            for fn in sorted(filenames):
                if not fn.endswith(".hdf5"):
                    continue
                # Names by string, as Path.with_suffix would make them (a Path per name costs).
                stem = fn[: -len(".hdf5")] if len(fn) > len(".hdf5") else fn
                h5 = folder / fn
                files = {"hdf5": h5}
                if listed.get(f"{stem}.mp4"):
                    files["mp4"] = folder / f"{stem}.mp4"
                ann_name = Path(stem).with_suffix(".json").name if "." in stem else f"{stem}.json"
                if annotated.get(ann_name):
                    files["annotation"] = annotations / ann_name
                yield RecordingRef(SOURCE, prefix + stem, h5, files)

    # --- reading ---------------------------------------------------------------------------

    def read(self, ref: RecordingRef) -> RecordingData:
        path = Path(ref.files.get("hdf5", ref.path))
        try:
            arrays = _read_arrays_direct(path)
        except _DIRECT_FAILURES:
            arrays = self._read_arrays_h5py(path)
        return self._build(ref, path, *arrays)

    def _read_arrays_h5py(self, path: Path):
        try:
            f = h5py.File(path, "r")
        except OSError as e:
            raise ReaderError(path, f"not a readable HDF5 file (truncated or corrupt?): {e}") from e
        try:
            with f:
                cam, world, conf, attrs, K = self._read_arrays(f, path)
        except ReaderError:
            raise
        except HDF5_DAMAGE as e:
            raise ReaderError(path, f"could not read HDF5 contents (truncated?): {e}") from e
        return cam, world, conf, attrs, K

    def _visibility(self, finite: np.ndarray, conf: np.ndarray | None):
        """(visible (N,42), stored confidences (N,42) float32 or None, all-zero hands)."""
        if conf is None:
            return finite, None, []
        conf = np.asarray(conf, np.float32)
        above = conf > self.confidence_threshold
        zero_hands, owned = [], False
        for h, side in enumerate(("left", "right")):
            cols = slice(h * NUM_JOINTS, (h + 1) * NUM_JOINTS)
            # NaN != 0, so a hand with any NaN or non-zero score is not "all zero"
            if finite[:, cols].any() and not np.any(conf[:, cols] != 0):
                zero_hands.append(side)
                if self.all_zero_confidence == "visible":
                    if not owned:
                        conf, owned = conf.copy(), True  # the caller's array stays as read
                    above[:, cols] = True
                    conf[:, cols] = np.nan
        return finite & above, conf, zero_hands

    def _build(self, ref: RecordingRef, path: Path, cam, world, conf, attrs, K) -> RecordingData:
        provenance: dict[str, Any] = {}
        if K is None:  # an empty camera/intrinsic (part1)
            K = APPLE_INTRINSICS.copy()
            provenance["intrinsics"] = DEFAULT_INTRINSICS_NOTE
        p_cam = self._to_camera(cam, world)
        finite = finite_xyz(p_cam)
        visible, conf, zero_hands = self._visibility(finite, conf)
        if zero_hands:
            provenance["all_zero_confidence_hands"] = zero_hands
            provenance["all_zero_confidence_as"] = self.all_zero_confidence
        # NaN where invisible, as one (N, 3J) add (a boolean-mask assignment is ~5x slower)
        nan_or_zero = np.where(visible, np.float32(0), np.float32(np.nan))
        p_cam.reshape(len(p_cam), -1)[...] += np.repeat(nan_or_zero, 3, axis=1)

        n = p_cam.shape[0]
        frames = HandFrames(
            t_s=np.arange(n, dtype=np.float64) / self.fps,
            left_joints=p_cam[:, :NUM_JOINTS],
            right_joints=p_cam[:, NUM_JOINTS:],
            left_visible=visible[:, :NUM_JOINTS],
            right_visible=visible[:, NUM_JOINTS:],
            left_confidence=None if conf is None else conf[:, :NUM_JOINTS],
            right_confidence=None if conf is None else conf[:, NUM_JOINTS:],
        )
        for hand in ("left", "right"):
            check_meters(frames.joints(hand), frames.visible(hand), path, hand)

        rid = recording_id(SOURCE, ref.native_id)
        width, height = self.image_size or (int(round(2 * K[0, 2])), int(round(2 * K[1, 2])))
        task = Path(ref.native_id).parent.name or None
        mp4 = ref.files.get("mp4")
        rec = make_recording(
            SOURCE,
            ref.native_id,
            task=task,
            subject=None,
            environment=_opt_str(attrs.get("environment")),
            fps=self.fps,
            num_frames=n,
            width=width,
            height=height,
            intrinsics=K,
            camera_model=json.dumps({"model": "pinhole"}),
            video_uri=str(mp4) if mp4 else None,
            raw_uri=str(path),
            provenance=provenance,
        )
        primitives = []
        description = select_description(attrs)
        if description:
            objects = split_list_attr(attrs.get("object"))
            primitives.append(
                primitive_over(
                    frames,
                    f"{rid}#description",
                    rid,
                    0.0,
                    rec.duration_s,
                    description.strip(),
                    objects=objects,
                )
            )
        release_task = None
        if "annotation" in ref.files:
            release_task, release = read_release_annotation(Path(ref.files["annotation"]), rid)
            primitives += release
        data = RecordingData(
            rec,
            frames,
            primitives,
            extras={
                "attrs": attrs,
                "has_confidences": conf is not None,
                "release_task": release_task,
                # Head poses, so the primitive scoring measures hand speed in the world frame.
                "camera_to_world": self._camera_to_world(cam),
            },
        )
        return data  # shapes and the NaN/mask rule hold by construction; the ingest validates

    def _read_arrays(self, f: h5py.File, path: Path):
        """(camera (N,4,4), world joint positions (N,42,3), confidences (N,42) or None, attrs, K).

        K is None when `camera/intrinsic` is empty ((0, 3), as in part1); any other shape than
        (3, 3), or a non-finite K, is a ReaderError."""
        with _DatasetReader(f, path) as rd:
            cam = rd.read_any("transforms/camera", np.float64)
            if cam.ndim != 3 or cam.shape[1:] != (4, 4):
                raise ReaderError(path, f"transforms/camera has shape {cam.shape}, expected (N, 4, 4)")
            n = cam.shape[0]
            buf = np.empty((len(HAND_JOINTS), n, 4, 4), np.float32)
            for k, name in enumerate(HAND_JOINTS):
                rd.read_into(f"transforms/{name}", buf[k])
            world = buf[:, :, :3, 3].transpose(1, 0, 2)
            conf = None
            if "confidences" in f:
                cbuf = np.empty((len(HAND_JOINTS), n), np.float32)
                for k, name in enumerate(HAND_JOINTS):
                    rd.read_into(f"confidences/{name}", cbuf[k])
                conf = cbuf.T
            k_ds = _open_dataset(rd.fid, "camera/intrinsic", path)
            K = None if k_ds.shape == EMPTY_INTRINSIC_SHAPE else rd.read_any("camera/intrinsic", np.float64)
        if K is not None and (K.shape != (3, 3) or not np.isfinite(K).all()):
            raise ReaderError(path, f"camera/intrinsic has shape {K.shape} or non-finite values")
        attrs = {k: decode_attr(v) for k, v in f.attrs.items()}
        return cam, world, conf, attrs, K

    def _camera_to_world(self, cam: np.ndarray) -> np.ndarray:
        """(N, 4, 4) T_world_camera with the OpenCV camera axes _to_camera maps into."""
        out = np.asarray(cam, np.float64).copy()
        if self.camera_axes == "arkit":
            out[:, :3, :3] = out[:, :3, :3] @ ARKIT_TO_OPENCV
        return out

    def _to_camera(self, cam: np.ndarray, world: np.ndarray) -> np.ndarray:
        """World joints (N,J,3) -> OpenCV camera frame with T_world_camera (N,4,4): R^T (p - t).

        One batched float32 matmul over all frames and joints ((p - t)^T R is (R^T (p - t))^T);
        float32 keeps ~1e-7 relative error, far below the 0.1 mm budget, at 3x the speed.
        """
        r = cam[:, :3, :3].astype(np.float32)
        if self.camera_axes == "arkit":
            r = r @ ARKIT_TO_OPENCV.astype(np.float32)  # the pose becomes T_world_cam(OpenCV)
        n, j, _ = world.shape
        # (N,126) - tiled (N,126): numpy broadcasting over a trailing axis of 3 is ~10x slower
        t = np.tile(cam[:, :3, 3].astype(np.float32), j)
        return (world.reshape(n, 3 * j) - t).reshape(n, j, 3) @ r


_F32 = np.dtype("<f4")
# Whatever the direct parser cannot or will not read goes through libhdf5, which also gives
# the precise error for a truncated or malformed file.
_DIRECT_FAILURES = (Unsupported, KeyError, IndexError, ValueError, struct.error, UnicodeDecodeError)


_MAP_FROM_BYTES = 4 << 20  # ~900 frames; measured: below, read() is faster, above, mmap
_TRANSLATION = np.array([3, 7, 11])  # flat indices of [:3, 3] in a row-major 4x4
_SCALAR = np.array([0])


def _gather(buf: bytes | mmap.mmap, located: list, shape: tuple[int, ...], pick: np.ndarray) -> np.ndarray:
    """(N, datasets, len(pick)) float32 (squeezed when pick is one value): `pick` elements of each
    frame's record of every located float32 dataset of `shape`, in one numpy gather."""
    if any(s != shape or d != _F32 or o % 4 for o, s, d in located):
        raise Unsupported("a dataset of another shape or dtype, or unaligned")
    per_frame = math.prod(shape[1:])
    words = np.array([o for o, _, _ in located], np.int64) // 4
    # 2-D outer sums: numpy's 3-D broadcast add is ~5x slower here than the gather itself
    idx = np.add.outer(np.arange(shape[0]) * per_frame, np.add.outer(words, pick).ravel())
    out = np.take(np.frombuffer(buf, np.float32, len(buf) // 4), idx)
    return out if len(pick) == 1 else out.reshape(shape[0], len(located), len(pick))


def _read_arrays_direct(path: Path):
    """`_read_arrays` without libhdf5: offsets from the file's own metadata (hdf5_layout)."""
    buf: bytes | mmap.mmap
    try:
        with open(path, "rb") as fh:
            if os.fstat(fh.fileno()).st_size < _MAP_FROM_BYTES:
                buf = fh.read()  # one read beats mapping and faulting in a small file
            else:
                # Only the pages of the metadata and of the 43 needed datasets are touched. The
                # map is freed with its last numpy view (every returned array is a copy), not
                # closed here: closing while a view is alive raises BufferError.
                buf = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
    except (OSError, ValueError) as e:  # ValueError: an empty file cannot be mapped
        raise Unsupported(f"cannot map: {e}") from e
    lay = H5Layout(buf)
    root = lay.links(lay.root)
    tf = lay.links(root["transforms"])
    cam = lay.array(tf["camera"]).astype(np.float64)
    if cam.ndim != 3 or cam.shape[1:] != (4, 4):
        raise Unsupported("camera shape")  # h5py path words the error
    n = cam.shape[0]
    world = _gather(buf, [lay.locate(tf[name]) for name in HAND_JOINTS], (n, 4, 4), _TRANSLATION)
    conf = None
    if "confidences" in root:
        cg = lay.links(root["confidences"])
        conf = _gather(buf, [lay.locate(cg[name]) for name in HAND_JOINTS], (n,), _SCALAR)
    k_addr = lay.links(root["camera"])["intrinsic"]
    K = None
    if lay.shape(k_addr) != EMPTY_INTRINSIC_SHAPE:  # part1's empty K: None, the default is used
        K = lay.array(k_addr).astype(np.float64)
        if K.shape != (3, 3) or not np.isfinite(K).all():
            raise Unsupported("intrinsic")  # h5py path words the error
    attrs = {k: decode_attr(v) for k, v in lay.attrs(lay.root).items()}
    return cam, world, conf, attrs, K


def _open_dataset(fid: h5py.h5f.FileID, key: str, path: Path) -> h5py.h5d.DatasetID:
    try:
        return h5py.h5d.open(fid, key.encode())
    except (KeyError, ValueError) as e:
        if not _exists(fid, key):
            raise ReaderError(path, f"missing dataset {key}") from e
        raise ReaderError(path, f"could not open dataset {key} (truncated?): {e}") from e


def _exists(fid: h5py.h5f.FileID, key: str) -> bool:
    """Whether every link on the way to `key` exists (H5Lexists fails on a missing parent)."""
    root = h5py.h5g.open(fid, b"/")
    parts = key.split("/")
    return all(root.links.exists("/".join(parts[: i + 1]).encode()) for i in range(len(parts)))


class _DatasetReader:
    """Reads whole datasets, each once, as fast as HDF5 allows.

    A contiguous, unfiltered little-endian dataset of the expected byte size is copied straight
    from a memory map of the file at its offset (~15 us per dataset instead of ~60 us through
    h5py); anything else (chunked, compressed, other dtype) goes through HDF5's own read.
    """

    def __init__(self, f: h5py.File, path: Path):
        self.fid = f.id
        self.path = path
        self._dtype_ok: dict[str, bool] = {}
        self._fh = open(path, "rb")  # noqa: SIM115 (closed in __exit__)
        self._size = os.fstat(self._fh.fileno()).st_size
        self._mm = mmap.mmap(self._fh.fileno(), 0, access=mmap.ACCESS_READ) if self._size else None

    def __enter__(self) -> _DatasetReader:
        return self

    def __exit__(self, *exc) -> None:
        if self._mm is not None:
            self._mm.close()
        self._fh.close()

    def read_into(self, key: str, out: np.ndarray) -> None:
        """Fill the C-contiguous `out` with dataset `key`, which must have out's shape."""
        ds = _open_dataset(self.fid, key, self.path)
        group = key.rsplit("/", 1)[0]
        if group not in self._dtype_ok:  # one dtype check per group: ds.dtype costs as much as a read
            self._dtype_ok[group] = ds.dtype == out.dtype and out.dtype.byteorder in "=<|"
        offset = ds.get_offset() if self._dtype_ok[group] else None
        if offset is not None and ds.get_storage_size() == out.nbytes:
            if offset + out.nbytes > self._size:
                raise ReaderError(self.path, f"{key} ends past the end of the file (truncated)")
            assert self._mm is not None  # h5py opened the file: it is not empty, so it is mapped
            out[...] = np.frombuffer(self._mm, out.dtype, out.size, offset).reshape(out.shape)
            return
        if ds.shape != out.shape:
            raise ReaderError(self.path, f"{key} has shape {ds.shape}, expected {out.shape}")
        ds.read(h5py.h5s.ALL, h5py.h5s.ALL, out)

    def read_any(self, key: str, dtype) -> np.ndarray:
        ds = _open_dataset(self.fid, key, self.path)
        out = np.empty(ds.shape, dtype)
        ds.read(h5py.h5s.ALL, h5py.h5s.ALL, out)
        return out


def _opt_str(v: Any) -> str | None:
    return None if v is None or str(v) == "" else str(v)
