"""In-memory form of one unified recording: metadata, camera-frame hand joints, primitives."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from openego_assets.errors import ReaderError
from openego_assets.licenses import license_id
from openego_assets.transforms.geometry import finite_xyz
from openego_assets.transforms.series import strictly_increasing
from schemas.joints import BONES, NUM_JOINTS, reference_bone_lengths
from schemas.records import Primitive, Recording
from schemas.sources import recording_id

if TYPE_CHECKING:  # annotation.base imports this module
    from openego_assets.annotation.base import ObjectTrack


def make_recording(
    source: str,
    native_id: str,
    *,
    fps: float,
    num_frames: int,
    intrinsics: np.ndarray | None = None,
    provenance: dict[str, Any] | None = None,
    **fields: Any,
) -> Recording:
    """A `recordings` row, its derived fields computed here once: the id `<source>/<native id>`,
    the duration, the source's license; K (3x3) flattened row-major; provenance as JSON (or null)."""
    return Recording(
        recording_id=recording_id(source, native_id),
        source=source,
        native_id=native_id,
        fps=fps,
        num_frames=num_frames,
        duration_s=num_frames / fps,
        intrinsics=None if intrinsics is None else [float(v) for v in np.asarray(intrinsics).reshape(-1)],
        license_id=license_id(source),
        provenance=json.dumps(provenance, sort_keys=True) if provenance else None,
        **fields,
    )


@dataclass
class HandFrames:
    """Per-frame hands of one recording, camera frame (OpenCV), meters, canonical MANO-21 order.

    A joint with no value is NaN with visible False; a visible joint is always finite.
    """

    t_s: np.ndarray  # (T,) float64 seconds from recording start
    left_joints: np.ndarray  # (T, 21, 3) float32
    right_joints: np.ndarray  # (T, 21, 3) float32
    left_visible: np.ndarray  # (T, 21) bool
    right_visible: np.ndarray  # (T, 21) bool
    source_ts_ns: np.ndarray | None = None  # (T,) int64, the source's own clock
    # (T, 21) float32: the source's own per-joint tracking score (EgoDex), kept so a user can
    # re-threshold visibility without re-ingesting; None for sources that have none.
    left_confidence: np.ndarray | None = None
    right_confidence: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @classmethod
    def from_full(
        cls,
        t_s: np.ndarray,
        joints: dict[str, np.ndarray],
        visible: dict[str, np.ndarray],
        source_ts_ns: np.ndarray | None = None,
        confidence: dict[str, np.ndarray] | None = None,
    ) -> HandFrames:
        """Frames from complete joints {hand: (T, 21, 3)} and masks: invisible joints become NaN."""
        masked = {
            h: np.where(visible[h][..., None], joints[h], np.nan).astype(np.float32)
            for h in ("left", "right")
        }
        return cls(
            t_s=np.asarray(t_s, np.float64),
            left_joints=masked["left"],
            right_joints=masked["right"],
            left_visible=np.asarray(visible["left"], bool),
            right_visible=np.asarray(visible["right"], bool),
            source_ts_ns=None if source_ts_ns is None else np.asarray(source_ts_ns, np.int64),
            left_confidence=None if confidence is None else np.asarray(confidence["left"], np.float32),
            right_confidence=None if confidence is None else np.asarray(confidence["right"], np.float32),
        )

    @classmethod
    def empty(cls, num_frames: int, fps: float) -> HandFrames:
        nan = np.full((num_frames, NUM_JOINTS, 3), np.nan, np.float32)
        off = np.zeros((num_frames, NUM_JOINTS), bool)
        return cls(np.arange(num_frames) / fps, nan, nan.copy(), off, off.copy())

    def joints(self, hand: str) -> np.ndarray:
        return self.left_joints if hand == "left" else self.right_joints

    def visible(self, hand: str) -> np.ndarray:
        return self.left_visible if hand == "left" else self.right_visible

    def confidence(self, hand: str) -> np.ndarray | None:
        return self.left_confidence if hand == "left" else self.right_confidence

    def validate(self, file: str) -> None:
        """Raise ReaderError (naming `file`) unless shapes, dtypes and the NaN/mask rule hold."""
        n = len(self)
        for name in ("left_joints", "right_joints"):
            a = getattr(self, name)
            if a.shape != (n, NUM_JOINTS, 3):
                raise ReaderError(file, f"{name} has shape {a.shape}, expected ({n}, {NUM_JOINTS}, 3)")
        for name in ("left_visible", "right_visible"):
            a = getattr(self, name)
            if a.shape != (n, NUM_JOINTS) or a.dtype != bool:
                raise ReaderError(
                    file, f"{name} has shape {a.shape} {a.dtype}, expected ({n}, {NUM_JOINTS}) bool"
                )
        for name in ("left_confidence", "right_confidence"):
            a = getattr(self, name)
            if a is not None and a.shape != (n, NUM_JOINTS):
                raise ReaderError(file, f"{name} has shape {a.shape}, expected ({n}, {NUM_JOINTS})")
        if self.source_ts_ns is not None and self.source_ts_ns.shape != (n,):
            raise ReaderError(file, f"source_ts_ns has shape {self.source_ts_ns.shape}, expected ({n},)")
        if n and not np.all(np.isfinite(self.t_s)):
            raise ReaderError(file, "frame times are not finite")
        if not strictly_increasing(self.t_s):
            raise ReaderError(file, "frame times are not strictly increasing")
        for hand in ("left", "right"):
            j, v = self.joints(hand), self.visible(hand)
            bad = v & ~finite_xyz(j)
            if bad.any():
                f, k = np.argwhere(bad)[0]
                raise ReaderError(file, f"{hand} joint {k} of frame {f} is marked visible but is not finite")

    def normalized(self) -> HandFrames:
        """Cast to canonical dtypes (float32 joints, bool masks, float64 times)."""
        return HandFrames(
            t_s=np.asarray(self.t_s, np.float64),
            left_joints=np.asarray(self.left_joints, np.float32),
            right_joints=np.asarray(self.right_joints, np.float32),
            left_visible=np.asarray(self.left_visible, bool),
            right_visible=np.asarray(self.right_visible, bool),
            source_ts_ns=None if self.source_ts_ns is None else np.asarray(self.source_ts_ns, np.int64),
            left_confidence=_float32_or_none(self.left_confidence),
            right_confidence=_float32_or_none(self.right_confidence),
        )


def _float32_or_none(a: np.ndarray | None) -> np.ndarray | None:
    return None if a is None else np.asarray(a, np.float32)


@dataclass
class RecordingData:
    """What a reader returns for one recording, and what a sample writer encodes."""

    recording: Recording
    frames: HandFrames
    primitives: list[Primitive] = field(default_factory=list)
    # Source-specific ground truth or context a writer needs (e.g. camera_to_world (T,4,4)).
    extras: dict[str, Any] = field(default_factory=dict)
    # Object poses in the camera frame where the source has them (HOT3D, HO-Cap); not stored in
    # the warehouse, used to derive and score primitives (openego_assets/annotation/).
    objects: list[ObjectTrack] = field(default_factory=list)

    @property
    def recording_id(self) -> str:
        return self.recording.recording_id

    def validate(self, file: str) -> None:
        self.frames.validate(file)
        if self.recording.num_frames != len(self.frames):
            raise ReaderError(
                file, f"recording says {self.recording.num_frames} frames but {len(self.frames)} were read"
            )
        for p in self.primitives:
            if p.recording_id != self.recording_id:
                raise ReaderError(file, f"primitive {p.primitive_id} belongs to {p.recording_id}")
            if not (np.isfinite(p.t_start) and np.isfinite(p.t_end)) or p.t_end < p.t_start:
                raise ReaderError(
                    file, f"primitive {p.primitive_id} has t_start {p.t_start} > t_end {p.t_end}"
                )


@dataclass(frozen=True)
class PhysicalBounds:
    """Where a visible joint can physically be (docs/ingest_limits.md); beyond it, it is masked.

    - `max_distance_m`: every coordinate of a camera-frame joint is within this many meters;
    - `min_depth_m`: z (forward) is more than this (a joint behind or at the camera is not seen);
    - `bone_factor`: a bone between two visible joints is at most this times the adult reference
      length (schemas.joints.REFERENCE_BONE_LENGTHS_M) plus `bone_slack_m`. Only an upper bound:
      sources that fill a joint from its neighbour (coincident joints) stay valid.
    """

    max_distance_m: float = 4.0
    min_depth_m: float = 0.01
    bone_factor: float = 3.0
    bone_slack_m: float = 0.02

    @classmethod
    def from_options(cls, options: dict[str, Any] | None) -> PhysicalBounds:
        if not options:
            return cls()
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(options) - known)
        if unknown:
            raise ValueError(f"unknown bounds {unknown}; known: {sorted(known)}")
        return cls(**{k: float(v) for k, v in options.items()})


_BONE_PARENT = np.array([p for p, _ in BONES])
_BONE_CHILD = np.array([c for _, c in BONES])
_LEAF = np.ones(NUM_JOINTS, bool)
_LEAF[_BONE_PARENT] = False


def _mask_bones(joints: np.ndarray, visible: np.ndarray, max_len: np.ndarray) -> np.ndarray:
    """(T, 21) bool: joints to mask because bones to them are longer than `max_len` (20,).

    A joint is blamed when most of its bones to visible neighbours are too long (a tip, with one
    bone, when that bone is); a too-long bone left with both ends visible blames its child.
    """
    both = visible[:, _BONE_PARENT] & visible[:, _BONE_CHILD]
    with np.errstate(invalid="ignore", over="ignore"):
        length = np.linalg.norm(joints[:, _BONE_CHILD] - joints[:, _BONE_PARENT], axis=-1)
    bad = both & ~(length <= max_len)  # (T, 20)
    if not bad.any():
        return np.zeros_like(visible)
    n_bad = np.zeros(visible.shape, np.int32)
    n_all = np.zeros(visible.shape, np.int32)
    for arr, w in ((n_bad, bad), (n_all, both)):
        # numpy's stubs type `indices` as an int array only; a tuple of per-axis indices is valid.
        np.add.at(arr, (slice(None), _BONE_PARENT), w)  # type: ignore[arg-type]
        np.add.at(arr, (slice(None), _BONE_CHILD), w)  # type: ignore[arg-type]
    blame = (n_bad > 0) & ((2 * n_bad > n_all) | (_LEAF[None] & (n_bad == n_all)))
    left = bad & ~blame[:, _BONE_PARENT] & ~blame[:, _BONE_CHILD]
    rows, cols = np.nonzero(left)
    blame[rows, _BONE_CHILD[cols]] = True
    return blame


# Reader option `bounds=UNBOUNDED` switches the masking off (a test that must see every joint).
UNBOUNDED: dict[str, float] = {
    "max_distance_m": float("inf"),
    "min_depth_m": float("-inf"),
    "bone_factor": float("inf"),
}


def apply_physical_bounds(data: RecordingData, file: str, bounds: PhysicalBounds | None = None) -> dict:
    """Mask visible joints outside `bounds`, count them in the recording's provenance, and
    quarantine (ReaderError) a recording with no frame or no visible joint at all.

    Idempotent: a second call masks nothing more and leaves the counts as they are.
    """
    bounds = bounds or PhysicalBounds()
    f = data.frames
    if len(f) == 0:
        raise ReaderError(file, "the recording has 0 frames (nothing to ingest)")
    max_len = bounds.bone_factor * reference_bone_lengths() + bounds.bone_slack_m
    counts = {"far": 0, "behind_camera": 0, "bone_length": 0}
    for hand in ("left", "right"):
        j = np.asarray(f.joints(hand))
        v0 = np.asarray(f.visible(hand), bool)
        ok = v0 & finite_xyz(j)  # visible but not finite is a reader error validate() reports
        with np.errstate(invalid="ignore", over="ignore"):
            far = ok & ~(np.abs(j) <= bounds.max_distance_m).all(-1)
            behind = ok & ~far & ~(j[..., 2] > bounds.min_depth_m)
        bone = _mask_bones(j, ok & ~far & ~behind, max_len)
        counts["far"] += int(far.sum())
        counts["behind_camera"] += int(behind.sum())
        counts["bone_length"] += int(bone.sum())
        if far.any() or behind.any() or bone.any():
            v = v0 & ~far & ~behind & ~bone
            setattr(f, f"{hand}_joints", np.where(v[..., None], j, np.nan).astype(j.dtype))
            setattr(f, f"{hand}_visible", v)
    # A recording whose source ships no hands by design (a HOT3D test clip) says so in extras.
    if data.extras.get("hand_annotations", True) and not (f.left_visible.any() or f.right_visible.any()):
        raise ReaderError(
            file, f"no visible joint in any of the {len(f)} frames (hand files missing or empty?)"
        )
    masked = {f"joints_masked_{k}": n for k, n in counts.items() if n}
    if masked:
        prov = json.loads(data.recording.provenance) if data.recording.provenance else {}
        for k, n in masked.items():
            prov[k] = int(prov.get(k, 0)) + n
        data.recording.provenance = json.dumps(prov, sort_keys=True)
    return masked
