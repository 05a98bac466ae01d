"""Policy training data: warehouse tables -> resampled per-frame arrays -> windows as tensors.

Every recording is resampled by time to the policy rate (15 fps): a target time that falls on a
source frame takes it; otherwise both neighbouring source frames must be visible and close
(`max_gap_s`) and the joint is interpolated linearly, else it stays invisible. All recordings
are concatenated into flat arrays; a window is a start frame index, and a batch is gathered by
fancy indexing (no Python loop per window or joint). Windows never cross recordings: future
steps past the end are masked, history steps before the start are clamped to it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from openego_assets import storage, warehouse
from openego_assets.arrow_utils import fixed_to_numpy, row_ranges
from openego_assets.atomic import atomic_path
from openego_assets.errors import ReaderError
from openego_assets.tasks import read_task_texts
from openego_assets.transforms.geometry import finite_xyz
from schemas.joints import NUM_JOINTS

NUM_STATE_JOINTS = 2 * NUM_JOINTS  # left hand then right hand
_EXACT_S = 1e-6


# --- resampling ------------------------------------------------------------------------------


def resample_by_time(
    t_s: np.ndarray, joints: np.ndarray, visible: np.ndarray, fps: float, max_gap_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, J, 3) joints at irregular times -> joints and visibility at t0 + k / fps.

    Returns (times (M,), joints (M, J, 3) NaN where invisible, visible (M, J)).
    """
    t_s = np.asarray(t_s, np.float64)
    if len(t_s) == 0:
        return t_s, joints[:0].astype(np.float32), visible[:0].astype(bool)
    count = int(np.floor((t_s[-1] - t_s[0]) * fps + _EXACT_S)) + 1
    times = t_s[0] + np.arange(count) / fps
    i0 = np.clip(np.searchsorted(t_s, times + _EXACT_S, side="right") - 1, 0, len(t_s) - 1)
    i1 = np.minimum(i0 + 1, len(t_s) - 1)
    exact0 = np.abs(t_s[i0] - times) <= _EXACT_S
    exact1 = np.abs(t_s[i1] - times) <= _EXACT_S
    span = t_s[i1] - t_s[i0]
    w = np.where(span > 0, (times - t_s[i0]) / np.where(span > 0, span, 1.0), 0.0)
    w = np.where(exact0, 0.0, np.where(exact1, 1.0, w)).astype(np.float32)
    j0, j1 = joints[i0], joints[i1]
    v0, v1 = visible[i0], visible[i1]
    close = (span <= max_gap_s)[:, None]
    vis = np.where(exact0[:, None], v0, np.where(exact1[:, None], v1, v0 & v1 & close))
    out = (1.0 - w)[:, None, None] * np.where(v0[..., None], j0, 0.0) + w[:, None, None] * np.where(
        v1[..., None], j1, 0.0
    )
    out = np.where(vis[..., None], out, np.nan).astype(np.float32)
    return times, out, vis


def forward_fill(
    joints: np.ndarray, visible: np.ndarray, segment_start: np.ndarray, fallback: np.ndarray
) -> np.ndarray:
    """Per joint, the latest visible value at or before each frame within its segment, else `fallback`.

    joints (N, J, 3), visible (N, J), segment_start (N,) index of the first frame of each frame's
    recording, fallback (J, 3). Causal: a frame never sees its future.
    """
    n = len(joints)
    idx = np.where(visible, np.arange(n)[:, None], -1)
    np.maximum.accumulate(idx, axis=0, out=idx)
    ok = idx >= segment_start[:, None]
    src = np.where(ok, idx, 0)
    out = joints[src, np.arange(joints.shape[1])[None, :]]
    return np.where(ok[..., None], out, fallback[None]).astype(np.float32)


# --- video frames ----------------------------------------------------------------------------


def resolve_uri(uri: str, data_dir: str | Path) -> Path:
    if uri.startswith("s3://"):  # a native root on S3: the video is fetched once into the cache
        return storage.local_copy(uri, Path(data_dir) / "cache" / "remote-videos")
    path = Path(uri[7:] if uri.startswith("file://") else uri)
    if not path.is_absolute() and not path.exists():
        path = Path(data_dir) / path
    return path


class VideoFrameCache:
    """Decode each video once at the policy's image size; keep it as .npy keyed by file and size."""

    def __init__(self, cache_dir: str | Path | None, image_size: int):
        self.cache_dir = Path(cache_dir) / "frames" if cache_dir is not None else None
        self.image_size = image_size
        self.decoded = 0  # videos decoded (cache misses), for tests and logs

    def _key(self, path: Path) -> str:
        st = path.stat()
        raw = f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}|{self.image_size}"
        return hashlib.sha256(raw.encode()).hexdigest()[:32]

    def frames(self, path: Path) -> tuple[np.ndarray, float]:
        """(F, 3, S, S) uint8 RGB frames and the video's frame rate."""
        if not path.exists():
            raise ReaderError(str(path), "video file does not exist")
        cached = self.cache_dir / f"{self._key(path)}.npz" if self.cache_dir is not None else None
        if cached is not None and cached.exists():
            with np.load(cached) as z:
                return z["frames"], float(z["fps"])
        cap = cv2.VideoCapture(str(path))
        if not cap.isOpened():
            raise ReaderError(str(path), "OpenCV cannot open the video")
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        out = []
        s = self.image_size
        while True:
            ok, img = cap.read()
            if not ok:
                break
            img = cv2.resize(img, (s, s), interpolation=cv2.INTER_AREA)
            out.append(img[:, :, ::-1].transpose(2, 0, 1))
        cap.release()
        if not out:
            raise ReaderError(str(path), "video has no decodable frames")
        if fps <= 0:
            raise ReaderError(str(path), "video reports no frame rate")
        frames = np.ascontiguousarray(np.stack(out))
        self.decoded += 1
        if cached is not None:
            with atomic_path(cached) as tmp:
                np.savez(tmp, frames=frames, fps=np.float64(fps))
        return frames, fps


# --- the frame store -------------------------------------------------------------------------


@dataclass
class ResampledStore:
    """All recordings resampled and concatenated. Index r: recording; index i: resampled frame."""

    recording_ids: list[str]
    sources: list[str]
    subjects: list[str | None]
    environments: list[str | None]
    rec_start: np.ndarray  # (R,) first frame index
    rec_len: np.ndarray  # (R,)
    frame_rec: np.ndarray  # (N,) recording index
    t_s: np.ndarray  # (N,)
    joints: np.ndarray  # (N, 42, 3) float32, 0 where invisible
    visible: np.ndarray  # (N, 42) bool
    images: np.ndarray  # (N, 3, S, S) uint8; zeros for recordings without video
    prompt_id: np.ndarray  # (N,) int32 into prompts
    prompts: list[str]
    row_counts: dict[str, int] = field(default_factory=dict)
    frame_actor: np.ndarray | None = None  # (N,) object: actor of the primitive behind the prompt, or None
    filled: np.ndarray | None = None  # (N, 42, 3) after set_fill

    @property
    def num_frames(self) -> int:
        return len(self.t_s)

    def frame_segment_start(self) -> np.ndarray:
        return self.rec_start[self.frame_rec]

    def fill_value(self, recordings: np.ndarray) -> np.ndarray:
        """(42, 3) mean visible position per joint over the given recordings (input fill, not data)."""
        sel = np.isin(self.frame_rec, recordings)
        vis = self.visible[sel]
        tot = np.where(vis[..., None], self.joints[sel], 0.0).sum(0, dtype=np.float64)
        cnt = vis.sum(0)[:, None]
        default = np.array([0.0, 0.1, 0.45])  # in front of and below the camera
        return np.where(cnt > 0, tot / np.maximum(cnt, 1), default).astype(np.float32)

    def set_fill(self, fallback: np.ndarray) -> None:
        self.filled = forward_fill(self.joints, self.visible, self.frame_segment_start(), fallback)

    def window_starts(self, recordings: np.ndarray, min_future: int, min_past: int = 0, stride: int = 1):
        """Start frames of windows in `recordings` with >= min_future frames after and min_past before."""
        out = []
        for r in np.asarray(recordings, np.int64):
            a = self.rec_start[r] + min_past
            b = self.rec_start[r] + self.rec_len[r] - min_future  # exclusive
            if b > a:
                out.append(np.arange(a, b, stride, dtype=np.int64))
        return np.concatenate(out) if out else np.zeros(0, np.int64)


@dataclass
class Batch:
    """One batch as numpy arrays (see `to_torch`)."""

    image: np.ndarray  # (B, 3, S, S) uint8
    prompt_id: np.ndarray  # (B,) int64
    state: np.ndarray  # (B, H, 42, 3) float32, forward-filled
    state_visible: np.ndarray  # (B, 42) bool, at t
    base: np.ndarray  # (B, 42, 3) float32, filled q_t
    previous: np.ndarray  # (B, 42, 3) float32, filled q_{t-1} (within the recording)
    target: np.ndarray  # (B, T, 42, 3) float32, 0 where masked
    target_mask: np.ndarray  # (B, T, 42) bool
    recording: np.ndarray  # (B,) recording index

    def to_torch(self, device="cpu", non_blocking: bool = False) -> dict:
        import torch

        def t(a):
            return torch.from_numpy(np.ascontiguousarray(a)).to(device, non_blocking=non_blocking)

        return {k: t(getattr(self, k)) for k in self.__dataclass_fields__}


def gather(store: ResampledStore, starts: np.ndarray, horizon: int, history: int) -> Batch:
    """Windows at `starts` -> Batch, vectorized. Future steps past the recording's end are masked."""
    if store.filled is None:
        raise RuntimeError("ResampledStore.set_fill must run before windows are gathered")
    starts = np.asarray(starts, np.int64)
    rec = store.frame_rec[starts]
    first = store.rec_start[rec]
    end = first + store.rec_len[rec]  # exclusive
    fut = starts[:, None] + np.arange(1, horizon + 1)
    inside = fut < end[:, None]
    fut = np.minimum(fut, end[:, None] - 1)
    hist = np.maximum(starts[:, None] - np.arange(history - 1, -1, -1), first[:, None])
    prev = np.maximum(starts - 1, first)
    return Batch(
        image=store.images[starts],
        prompt_id=store.prompt_id[starts].astype(np.int64),
        state=store.filled[hist],
        state_visible=store.visible[starts],
        base=store.filled[starts],
        previous=store.filled[prev],
        target=store.joints[fut],
        target_mask=store.visible[fut] & inside[..., None],
        recording=rec,
    )


def _prompts_for(
    times: np.ndarray, primitives: list[dict], task: str | None, lookahead_s: float = 0.0
) -> tuple[list[str], list[str | None]]:
    """Per time: the label and actor of the primitive active then (latest started wins), else of the
    next one starting within `lookahead_s` (the instruction about to be carried out), else the task
    (actor None)."""
    out = np.full(len(times), task or "", dtype=object)
    actor = np.full(len(times), None, dtype=object)
    ordered = sorted(primitives, key=lambda p: p["t_start"])
    if lookahead_s > 0:  # latest-starting first, so the soonest upcoming primitive is written last
        for p in reversed(ordered):
            soon = (times < p["t_start"]) & (times >= p["t_start"] - lookahead_s)
            out[soon] = p["label"]
            actor[soon] = p.get("actor")
    for p in ordered:
        active = (times >= p["t_start"]) & (times <= p["t_end"])
        out[active] = p["label"]
        actor[active] = p.get("actor")
    return list(out), list(actor)


def hand_arrays(hf: pa.Table) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """hand_frames rows -> times (N,), joints (N, 42, 3) left then right, visible (N, 42) (and finite)."""
    t = hf.column("t_s").to_numpy()
    lj = fixed_to_numpy(hf.column("left_joints"), (NUM_JOINTS, 3), np.float32)
    rj = fixed_to_numpy(hf.column("right_joints"), (NUM_JOINTS, 3), np.float32)
    lv = fixed_to_numpy(hf.column("left_visible"), (NUM_JOINTS,), bool)
    rv = fixed_to_numpy(hf.column("right_visible"), (NUM_JOINTS,), bool)
    j = np.concatenate([lj, rj], axis=1)
    return t, j, np.concatenate([lv, rv], axis=1) & finite_xyz(j)


def resample_recording(
    rec: dict,
    frames: tuple[np.ndarray, np.ndarray, np.ndarray],
    primitives: list[dict],
    *,
    fps: float,
    max_gap_s: float,
    image_size: int,
    video_cache: VideoFrameCache | None,
    data_dir: str | Path,
    prompt_lookahead_s: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[str], list[str | None]] | None:
    """One recording's rows (sorted by frame_index) -> (times, joints 0 where invisible, visible,
    images, prompt per frame, actor per frame) at `fps`; None when fewer than 2 frames result. The
    in-memory store and the streaming loader (training/stream.py) both build their frames with this."""
    times, joints, vis = resample_by_time(*frames, fps, max_gap_s)
    if len(times) < 2:
        return None
    if video_cache is not None and rec.get("video_uri"):
        video, vfps = video_cache.frames(resolve_uri(rec["video_uri"], data_dir))
        idx = np.clip(np.rint(times * vfps).astype(np.int64), 0, len(video) - 1)
        imgs = video[idx]
    else:  # no video: a blank image, so language and state still train
        imgs = np.zeros((len(times), 3, image_size, image_size), np.uint8)
    labels, actors = _prompts_for(times, primitives, rec.get("task"), prompt_lookahead_s)
    return times, np.nan_to_num(joints, nan=0.0), vis, imgs, labels, actors


def load_store(
    data_dir: str | Path,
    *,
    fps: float = 15.0,
    max_gap_s: float = 0.1,
    image_size: int = 64,
    sources: list[str] | None = None,
    use_video: bool = True,
    cache_dir: str | Path | None = None,
    video_cache: VideoFrameCache | None = None,
    prompt_lookahead_s: float = 0.0,
) -> ResampledStore:
    """Read recordings, hand_frames and primitives from the warehouse and resample them."""
    recs = warehouse.read_table(data_dir, "recordings", sources).to_pylist()
    hf = warehouse.read_table(data_dir, "hand_frames", sources)
    prims = warehouse.read_table(data_dir, "primitives", sources).to_pylist()
    task_texts = read_task_texts(data_dir, sources)
    if cache_dir is None:
        cache_dir = Path(data_dir) / "cache"
    video_cache = video_cache or VideoFrameCache(cache_dir, image_size)
    row_counts = {"recordings": len(recs), "hand_frames": hf.num_rows, "primitives": len(prims)}
    hf = hf.take(pc.sort_indices(hf, [("recording_id", "ascending"), ("frame_index", "ascending")]))
    segments = row_ranges(hf.column("recording_id"))  # sorted: every recording is one run
    t_all, j_all, v_all = hand_arrays(hf)
    prims_by_rec: dict[str, list[dict]] = {}
    for p in prims:
        prims_by_rec.setdefault(p["recording_id"], []).append(p)

    parts: dict[str, list] = {k: [] for k in ("t", "j", "v", "img", "prompt", "actor")}
    kept: list[dict] = []
    lens = []
    for rec in sorted(recs, key=lambda r: r["recording_id"]):
        seg = segments.get(rec["recording_id"])
        if seg is None:
            continue
        a, b = seg
        # The prompt's task is the normalized text of the tasks table when there is one.
        rec = {**rec, "task": task_texts.get(rec["recording_id"]) or rec.get("task")}
        res = resample_recording(
            rec,
            (t_all[a:b], j_all[a:b], v_all[a:b]),
            prims_by_rec.get(rec["recording_id"], []),
            fps=fps,
            max_gap_s=max_gap_s,
            image_size=image_size,
            video_cache=video_cache if use_video else None,
            data_dir=data_dir,
            prompt_lookahead_s=prompt_lookahead_s,
        )
        if res is None:
            continue
        times, joints, vis, imgs, labels, actors = res
        parts["t"].append(times)
        parts["j"].append(joints)
        parts["v"].append(vis)
        parts["img"].append(imgs)
        parts["prompt"] += labels
        parts["actor"] += actors
        kept.append(rec)
        lens.append(len(times))
    if not kept:
        raise ValueError(f"{data_dir}: the warehouse has no recording with hand frames to train on")
    prompts = sorted(set(parts["prompt"]))
    lookup = {p: i for i, p in enumerate(prompts)}
    rec_len = np.asarray(lens, np.int64)
    rec_start = np.concatenate([[0], np.cumsum(rec_len)[:-1]]).astype(np.int64)
    return ResampledStore(
        recording_ids=[r["recording_id"] for r in kept],
        sources=[r["source"] for r in kept],
        subjects=[r.get("subject") for r in kept],
        environments=[r.get("environment") for r in kept],
        rec_start=rec_start,
        rec_len=rec_len,
        frame_rec=np.repeat(np.arange(len(kept), dtype=np.int64), rec_len),
        t_s=np.concatenate(parts["t"]),
        joints=np.concatenate(parts["j"]).astype(np.float32),
        visible=np.concatenate(parts["v"]),
        images=np.concatenate(parts["img"]),
        prompt_id=np.asarray([lookup[p] for p in parts["prompt"]], np.int32),
        prompts=prompts,
        row_counts=row_counts,
        frame_actor=np.asarray(parts["actor"], dtype=object),
    )


# --- splits ----------------------------------------------------------------------------------


@dataclass
class SplitAssignment:
    """The warehouse's `splits` table applied to the store: the one held-out scheme.

    The `splits` asset holds out by recording, or whole subjects or environments, as the platform
    config's `split_by` says (openego_assets.ingest.compute_splits); training never picks its own."""

    train: np.ndarray  # recording indices of the store
    heldout: np.ndarray
    hash: str
    heldout_groups: list[str]


def _hash_lines(lines: list[str]) -> str:
    return hashlib.sha256("\n".join(sorted(lines)).encode()).hexdigest()[:16]


def assign_split(store: ResampledStore, data_dir: str | Path) -> SplitAssignment:
    """Train/held-out recordings from the warehouse's `splits` table. A recording with no splits
    row yet is on neither side (it might be held out later)."""
    return assign_split_ids(store.recording_ids, data_dir)


def assign_split_ids(recording_ids: list[str], data_dir: str | Path) -> SplitAssignment:
    """`assign_split` for a list of recording ids (indices into that list)."""
    rows = warehouse.read_table(data_dir, "splits").to_pylist()
    if not rows:
        raise ValueError(f"{data_dir}: the splits table is empty; materialize `splits` first")
    split = {r["recording_id"]: r["split"] for r in rows}
    held = np.array([split.get(rid) == "heldout" for rid in recording_ids], bool)
    assigned = np.array([rid in split for rid in recording_ids], bool)
    groups = [rid for rid, h in zip(recording_ids, held, strict=True) if h]
    lines = [
        f"{rid}:{'heldout' if h else 'train' if a else 'unassigned'}"
        for rid, h, a in zip(recording_ids, held, assigned, strict=True)
    ]
    return SplitAssignment(
        train=np.flatnonzero(~held & assigned),
        heldout=np.flatnonzero(held),
        hash=_hash_lines(lines),
        heldout_groups=groups,
    )


def snapshot(store: ResampledStore, split: SplitAssignment) -> dict:
    """What data a run saw: row counts, split hash, the recordings on each side."""
    return {
        "row_counts": dict(store.row_counts),
        "resampled_frames": int(store.num_frames),
        "split": "warehouse splits",
        "split_hash": split.hash,
        "heldout_groups": split.heldout_groups,
        "train_recordings": [store.recording_ids[i] for i in split.train],
        "heldout_recordings": [store.recording_ids[i] for i in split.heldout],
        "prompts": len(store.prompts),
    }


def dumps(obj) -> str:
    return json.dumps(obj, indent=2, sort_keys=True, default=float)
