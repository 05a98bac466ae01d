"""The whole ingest measured at scale, on a synthetic EgoDex-like corpus.

1. Corpus (not timed with the ingest): `--frames` frames in episodes of `--episode-frames`
   (default 10M frames, 37,879 episodes of 264 frames: EgoDex's 829 h / 338k episodes at 30 fps),
   real HDF5 files in EgoDex's layout (`part<k>/<task>/<n>.hdf5`: `transforms/camera`, a 4x4
   world pose per skeleton joint, `confidences/<joint>`, `camera/intrinsic`, the description
   attributes) plus an OpenEgo-release annotation JSON per episode, no video (the EgoDex reader
   takes an episode without its mp4). The motion is smooth and random (a rigid hand template of
   adult bone lengths, moved and turned along a few sinusoids, seen by a moving camera), written
   with h5py from numpy in parallel processes. The corpus is kept in a folder named by its
   parameters; a later run with `--keep-corpus` reuses it without writing it again.
2. Whole ingest: the `openego ingest --source egodex --workers N` command users run, as a
   subprocess, into a fresh data dir, for each N of `--workers` (default 1 and 2). Wall time,
   frames/s per core (frames / wall / N), scaling efficiency ((fps_N / fps_1) / N), peak RSS of
   any single worker process (psutil over the process tree, sampled in a thread), bytes per frame
   (hand_frames Parquet bytes / frames; also the whole warehouse).
3. Incremental: the same command run again on the last (most workers) warehouse, its time as a
   fraction of the full ingest (target <= 5%), the shards it re-read and skipped (the
   `shards_read`, `skipped` and `unchanged_not_run` metadata of the hand_frames
   materializations: the command runs only the shards whose manifest changed) and, within the
   re-read shards, the recordings read through the reader and those whose files did not change,
   their published rows copied (`recordings_read`/`recordings_reused` of raw_recordings). First
   with nothing changed (the command's fixed cost), then after 1% of the episodes were rewritten
   with other values (same sizes, new mtimes and values): scattered at random (1% of 38k
   episodes lands in most of the 128 shards), then clustered in as few shards as 1% fills. The
   corpus is restored afterwards.
4. DuckDB through the catalog (`warehouse.connect`): one recording's joints, one task's frame
   count, the mean visible fraction per hand over the whole table; median of 5 runs each.
5. Extrapolation to EgoDex's 119.6M frames: cores for a one-hour rebuild at the per-core rate of
   the most-workers run.

    python bench/scale.py [--frames N] [--episode-frames N] [--workers 1 2] [--out PATH]
                          [--corpus-dir DIR] [--keep-corpus] [--gen-workers N]

JSON goes to --out (default bench/results/scale.json); a markdown table is printed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import h5py  # noqa: E402
import numpy as np  # noqa: E402
import psutil  # noqa: E402

from openego_assets import warehouse  # noqa: E402
from openego_assets.shards import recording_shard, shard_count  # noqa: E402
from schemas.joints import JOINT_NAMES, PARENTS, REFERENCE_BONE_LENGTHS_M  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
GENERATOR_VERSION = 1  # bump when the files written change: the cache key changes with it
EGODEX_FRAMES = 119.6e6  # 829 h at 30 fps
# Hand detection (CaptainCook4D) is not part of this corpus: 5.6M frames at ~37 ms a frame, one core.
DETECTION_FRAMES, DETECTION_S_PER_FRAME = 5.6e6, 0.037
TASKS = 194  # EgoDex's task count
EPISODES_PER_PART = 5000  # part1..part5 split the real corpus into folders of this order
UNTRACKED = np.float32(0.0032246036)  # the confidence real untracked joints score
DUCKDB_REPEATS = 5
RSS_SAMPLE_S = 0.2

# EgoDex transform names (Apple's skeleton): per side the 21 MANO-21 joints in canonical order,
# then the other 7; then the body. Written here from the published format, not from the reader.
_SEG = ("Knuckle", "IntermediateBase", "IntermediateTip", "Tip")
HAND_SUFFIXES = (
    ["Hand"]
    + [f"Thumb{s}" for s in _SEG]
    + [f"{f}Finger{s}" for f in ("Index", "Middle", "Ring", "Little") for s in _SEG]
)
ARM_SUFFIXES = ["Shoulder", "Arm", "Forearm"] + [
    f"{f}FingerMetacarpal" for f in ("Index", "Middle", "Ring", "Little")
]
BODY = ["hip"] + [f"spine{i}" for i in range(1, 8)] + [f"neck{i}" for i in range(1, 5)]
K = np.array([[736.6339, 0.0, 960.0], [0.0, 736.6339, 540.0], [0.0, 0.0, 1.0]], np.float32)


# --- corpus ---------------------------------------------------------------------------------


def hand_template(side: str) -> np.ndarray:
    """(21, 3) joints of a flat open hand at the origin (wrist), fingers along -y (up in the
    image), reference bone lengths; the left hand mirrors the right in x."""
    angles = {"thumb": 0.9, "index": 0.25, "middle": 0.0, "ring": -0.22, "little": -0.45}
    out = np.zeros((21, 3))
    for j, name in enumerate(JOINT_NAMES):
        if j == 0:
            continue
        a = angles[name.split("_")[0]]
        direction = np.array([np.sin(a), -np.cos(a), 0.08])  # a slight curl towards the camera
        out[j] = out[PARENTS[j]] + REFERENCE_BONE_LENGTHS_M[name] * direction / np.linalg.norm(direction)
    if side == "left":
        out[:, 0] *= -1
    return out


def _rotations(axis_angle: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of (N, 3) axis-angle vectors (Rodrigues, vectorized)."""
    theta = np.linalg.norm(axis_angle, axis=1, keepdims=True)
    k = axis_angle / np.maximum(theta, 1e-12)
    kx = np.zeros((len(k), 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx -= kx.transpose(0, 2, 1)
    s, c = np.sin(theta)[:, :, None], np.cos(theta)[:, :, None]
    return np.eye(3) + s * kx + (1 - c) * (kx @ kx)


def _smooth(rng: np.random.Generator, n: int, dims: int, amplitude: float, period_s: float) -> np.ndarray:
    """(n, dims) sum of three sinusoids per dimension with random phases: smooth random motion."""
    t = np.arange(n)[:, None] / 30.0
    out = np.zeros((n, dims))
    for k in (1.0, 2.3, 4.1):
        phase = rng.uniform(0, 2 * np.pi, dims)
        out += amplitude / k * np.sin(2 * np.pi * k * t / period_s + phase)
    return out


def _poses(positions: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """(N, 4, 4) float32 poses from (N, 3) translations and (N, 3, 3) rotations."""
    m = np.zeros((len(positions), 4, 4), np.float32)
    m[:, :3, :3], m[:, :3, 3], m[:, 3, 3] = rotations, positions, 1.0
    return m


def episode_path(index: int) -> tuple[str, str, int]:
    """(part folder, task folder, episode number) of episode `index`: episodes spread over the
    tasks, numbered within their task folder."""
    part = f"part{index // EPISODES_PER_PART + 1}"
    task = index % TASKS
    return part, f"task_{task:03d}", index // TASKS


def write_episode(root: Path, index: int, n: int, seed: int, skeleton: str = "hands") -> None:
    """Write episode `index` (HDF5 + annotation JSON), its values drawn from (seed, index).

    skeleton "full": all 68 joints of Apple's skeleton (~4.7 kB a frame, as real files);
    "hands": only the camera and the 42 hand joints the reader reads (~2.9 kB a frame)."""
    rng = np.random.default_rng([seed, index])
    part, task, ep = episode_path(index)
    cam_pos = np.array([0.0, 1.5, 0.0]) + _smooth(rng, n, 3, 0.05, 9.0)
    cam_rot = _rotations(_smooth(rng, n, 3, 0.08, 11.0))
    transforms: dict[str, np.ndarray] = {"camera": _poses(cam_pos, cam_rot)}
    confidences: dict[str, np.ndarray] = {}
    for side, x in (("left", -0.12), ("right", 0.12)):
        wrist = np.array([x, 0.08, 0.42]) + _smooth(rng, n, 3, 0.05, 6.0)  # camera frame, in front
        turn = _rotations(_smooth(rng, n, 3, 0.3, 7.0))
        joints_cam = wrist[:, None, :] + hand_template(side)[None] @ turn.transpose(0, 2, 1)
        joints_world = cam_pos[:, None, :] + joints_cam @ cam_rot.transpose(0, 2, 1)
        conf = rng.uniform(0.3, 1.0, (n, 21)).astype(np.float32)
        conf[rng.random((n, 21)) < 0.05] = UNTRACKED  # scattered untracked joints
        if rng.random() < 0.3:  # the hand leaves the view for a while
            t0 = int(rng.integers(0, n))
            conf[t0 : t0 + int(rng.integers(1, max(2, n // 4)))] = UNTRACKED
        for j, suffix in enumerate(HAND_SUFFIXES):
            transforms[side + suffix] = _poses(joints_world[:, j], turn)
            confidences[side + suffix] = conf[:, j]
        if skeleton == "hands":
            continue
        for k, suffix in enumerate(ARM_SUFFIXES):  # off the hand: the reader must not use them
            transforms[side + suffix] = _poses(joints_world[:, 0] + [0.0, 0.05 * (k + 1), -0.05], turn)
            confidences[side + suffix] = np.full(n, 0.9, np.float32)
    for k, name in enumerate(BODY if skeleton == "full" else ()):
        transforms[name] = _poses(cam_pos + [0.0, -0.4 - 0.05 * k, -0.1], cam_rot)
        confidences[name] = np.full(n, 0.9, np.float32)

    h5 = root / part / task / f"{ep}.hdf5"
    h5.parent.mkdir(parents=True, exist_ok=True)
    tmp = h5.with_name(f".{h5.name}.tmp")
    with h5py.File(tmp, "w") as f:
        f.create_dataset("camera/intrinsic", data=K)
        for name, m in transforms.items():
            f.create_dataset(f"transforms/{name}", data=m)
        for name, c in confidences.items():
            f.create_dataset(f"confidences/{name}", data=c)
        f.attrs["llm_type"] = "irreversible"
        f.attrs["llm_description"] = f"pick up the object of {task} and put it down (episode {ep})"
        f.attrs["which_llm_description"] = "1"
        f.attrs["task"] = task
        f.attrs["environment"] = "kitchen_counter" if index % 2 else "office_desk"
        f.attrs["object"] = "cup, plate"
    os.replace(tmp, h5)

    duration = n / 30.0
    cut = round(float(rng.uniform(0.3, 0.7)) * duration, 3)
    doc = {
        "task": task,
        "actions": [
            {"start_timestamp": 0.0, "end_timestamp": cut, "label": "reach for the cup", "objects": ["cup"], "actors": ["right_hand"]},
            {"start_timestamp": cut, "end_timestamp": duration, "label": "put the cup on the plate", "objects": ["cup", "plate"], "actors": ["left_hand", "right_hand"]},
        ],
    }  # fmt: skip
    ann = root / "annotations" / part / task / f"{ep}.json"
    ann.parent.mkdir(parents=True, exist_ok=True)
    ann_tmp = ann.with_name(f".{ann.name}.tmp")
    ann_tmp.write_text(json.dumps(doc))
    os.replace(ann_tmp, ann)


def write_episodes(root: Path, indices: list[int], n: int, seed: int, skeleton: str, workers: int) -> None:
    """Write the episodes `indices` in `workers` processes (contiguous chunks of ~200)."""
    chunks = [indices[i : i + 200] for i in range(0, len(indices), 200)]
    if workers <= 1:
        for c in chunks:
            for i in c:
                write_episode(root, i, n, seed, skeleton)
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(_write_many, str(root), c, n, seed, skeleton) for c in chunks]
        for fut in futures:
            fut.result()


def _write_many(root: str, indices: list[int], n: int, seed: int, skeleton: str) -> None:
    for i in indices:
        write_episode(Path(root), i, n, seed, skeleton)


def corpus_key(episodes: int, episode_frames: int, seed: int, skeleton: str) -> str:
    return f"egodex-scale-v{GENERATOR_VERSION}-{episodes}x{episode_frames}-{skeleton}-seed{seed}"


def ensure_corpus(
    base: Path, episodes: int, episode_frames: int, seed: int, skeleton: str, workers: int
) -> tuple[Path, float, bool]:
    """(corpus folder, seconds spent writing it, whether it was reused). A folder without its
    `.complete` marker (a killed write, or a bench killed between changing and restoring
    episodes) is written again."""
    root = base / corpus_key(episodes, episode_frames, seed, skeleton)
    if (root / ".complete").exists():
        return root, 0.0, True
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir(parents=True)
    t0 = time.perf_counter()
    write_episodes(root, list(range(episodes)), episode_frames, seed, skeleton, workers)
    seconds = time.perf_counter() - t0
    (root / ".complete").write_text("")
    return root, seconds, False


def episode_recording_id(index: int) -> str:
    part, task, ep = episode_path(index)
    return f"egodex/{part}/{task}/{ep}"


def pick_changed(episodes: int, clustered: bool, seed: int) -> list[int]:
    """1% of the episodes (at least one): at random, or those of the fewest shards that hold 1%."""
    k = max(1, round(0.01 * episodes))
    if not clustered:
        return sorted(np.random.default_rng([seed, 1]).choice(episodes, k, replace=False).tolist())
    by_shard: dict[int, list[int]] = {}
    for i in range(episodes):
        by_shard.setdefault(recording_shard(episode_recording_id(i)), []).append(i)
    out: list[int] = []
    for shard in sorted(by_shard, key=lambda s: -len(by_shard[s])):
        out += by_shard[shard][: k - len(out)]
        if len(out) == k:
            break
    return sorted(out)


# --- measuring ------------------------------------------------------------------------------


class RssSampler:
    """Peak RSS per process of a process tree, sampled every RSS_SAMPLE_S in a thread."""

    def __init__(self, pid: int):
        self.root = psutil.Process(pid)
        self.peak: dict[int, int] = {}
        self.cmdline: dict[int, str] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> RssSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                procs = [self.root, *self.root.children(recursive=True)]
            except psutil.Error:
                return
            for p in procs:
                try:
                    rss = p.memory_info().rss
                    if p.pid not in self.cmdline:
                        self.cmdline[p.pid] = " ".join(p.cmdline())
                except psutil.Error:
                    continue
                self.peak[p.pid] = max(self.peak.get(p.pid, 0), rss)
            self._stop.wait(RSS_SAMPLE_S)

    def worker_peak(self) -> int:
        """The largest peak of one process running shard runs: the command itself with one
        worker; with several, its spawned pool workers (not the parent or the resource tracker)."""
        workers = [
            rss
            for pid, rss in self.peak.items()
            if pid != self.root.pid and "spawn_main" in self.cmdline.get(pid, "")
        ]
        return max(workers) if workers else self.peak.get(self.root.pid, 0)


def run_ingest(corpus: Path, data_dir: Path, workers: int, log: Path, timeout_s: float) -> dict:
    """`openego ingest --source egodex --root corpus --workers N`; wall time and peak RSS."""
    cmd = [
        sys.executable, "-m", "orchestration.cli", "ingest", "--source", "egodex", "--root", str(corpus),
        "--data-dir", str(data_dir), "--workers", str(workers),
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    env.pop("DAGSTER_HOME", None)  # the command's own instance: <data-dir>/dagster_home
    with open(log, "ab") as out:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT)
        try:
            with RssSampler(proc.pid) as rss:
                rc = proc.wait(timeout=timeout_s)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=30)
        wall = time.perf_counter() - t0
    if rc != 0:
        raise SystemExit(f"`{' '.join(cmd)}` exited {rc}; its output: {log}")
    return {
        "wall_s": wall,
        "peak_rss_worker_mb": rss.worker_peak() / 2**20,
        "peak_rss_command_mb": rss.peak.get(proc.pid, 0) / 2**20,
    }


def shard_outcome(data_dir: Path, after: float) -> dict:
    """What the runs since `after` (epoch s) did: the shards read and skipped (the `shards_read`,
    `skipped` and `unchanged_not_run` metadata of the hand_frames materializations) and the
    recordings read and reused (raw_recordings' `recordings_read`/`recordings_reused`, once per run)
    and the hand_frames parts of the shards read that were hard-linked whole or written anew."""
    from orchestration.runner import dagster_home, local_instance

    os.environ["DAGSTER_HOME"] = str(dagster_home(data_dir))  # local_instance keeps a set one
    try:
        return _shard_outcome(local_instance(data_dir), after)
    finally:
        os.environ.pop("DAGSTER_HOME")


def _materializations(instance, asset: str, after: float):
    from dagster import AssetKey, AssetRecordsFilter

    cursor = None
    while True:
        res = instance.fetch_materializations(
            AssetRecordsFilter(asset_key=AssetKey(asset), after_timestamp=after), limit=1000, cursor=cursor
        )
        yield from res.records
        if not res.has_more:
            break
        cursor = res.cursor


def _shard_outcome(instance, after: float) -> dict:
    read: set[str] = set()
    skipped: set[str] = set()
    parts: dict[str, dict[str, int]] = {}  # per run, as for `counts`
    for rec in _materializations(instance, "hand_frames", after):
        md = rec.asset_materialization.metadata if rec.asset_materialization else {}
        for key, into in (("shards_read", read), ("skipped", skipped), ("unchanged_not_run", skipped)):
            if key in md:
                into.update(md[key].value)
        parts[rec.run_id] = {k: int(md[k].value) if k in md else 0 for k in ("parts_linked", "parts_written")}
    counts: dict[str, dict[str, int]] = {}  # per run: a range run repeats its metadata per partition
    for rec in _materializations(instance, "raw_recordings", after):
        md = rec.asset_materialization.metadata if rec.asset_materialization else {}
        counts[rec.run_id] = {
            k: int(md[k].value) if k in md else 0 for k in ("recordings_read", "recordings_reused")
        }
    return {
        "read": sorted(read),
        "skipped": sorted(skipped - read),
        "recordings_read": sum(c["recordings_read"] for c in counts.values()),
        "recordings_reused": sum(c["recordings_reused"] for c in counts.values()),
        "parts_linked": sum(c["parts_linked"] for c in parts.values()),
        "parts_written": sum(c["parts_written"] for c in parts.values()),
    }


def tree_bytes(path: Path, suffix: str = "") -> int:
    return sum(p.stat().st_size for p in path.rglob(f"*{suffix}") if p.is_file())


def duckdb_times(data_dir: Path, rid: str, task: str) -> dict:
    """Median seconds of 5 runs of three catalog queries on one connection, the first run's, and
    their answers."""
    con = warehouse.connect(data_dir, read_only=True)
    queries = {
        "one_recording_joints": (
            "SELECT frame_index, left_joints, right_joints, left_visible, right_visible "
            "FROM hand_frames WHERE recording_id = ? ORDER BY frame_index",
            [rid],
        ),
        "one_task_frames": (
            "SELECT count(*) FROM hand_frames f JOIN recordings r USING (recording_id) WHERE r.task = ?",
            [task],
        ),
        "visible_fraction_per_hand": (
            "SELECT avg(list_count(list_filter(left_visible, v -> v)) / 21.0), "
            "avg(list_count(list_filter(right_visible, v -> v)) / 21.0) FROM hand_frames",
            [],
        ),
    }
    out: dict = {}
    try:
        for name, (sql, params) in queries.items():
            times, rows = [], []
            for _ in range(DUCKDB_REPEATS):
                t0 = time.perf_counter()
                rows = con.execute(sql, params).fetchall()
                times.append(time.perf_counter() - t0)
            answer = len(rows) if name == "one_recording_joints" else [float(x) for x in rows[0]]
            # The first run reads the files' footers; later ones of the connection find them cached.
            out[name] = {"median_s": statistics.median(times), "first_s": times[0], "answer": answer}
    finally:
        con.close()
    return out


# --- the bench ------------------------------------------------------------------------------


def run(args: argparse.Namespace) -> dict:
    episodes = max(1, math.ceil(args.frames / args.episode_frames))
    frames = episodes * args.episode_frames
    base = Path(args.corpus_dir) if args.corpus_dir else Path(tempfile.gettempdir()) / "openego-bench-scale"
    corpus, gen_s, reused = ensure_corpus(
        base, episodes, args.episode_frames, args.seed, args.skeleton, args.gen_workers
    )
    corpus_bytes = tree_bytes(corpus)
    work = Path(tempfile.mkdtemp(prefix="scale-", dir=base))
    log = work / "ingest.log"
    result: dict = {
        "corpus": {
            "episodes": episodes,
            "episode_frames": args.episode_frames,
            "frames": frames,
            "bytes": corpus_bytes,
            "bytes_per_frame": corpus_bytes / frames,
            "generation_s": gen_s,
            "reused": reused,
            "generation_workers": args.gen_workers,
            "skeleton": args.skeleton,
        },
        "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0]},
        "ingest": {},
    }
    try:
        workers_list = sorted(set(args.workers))
        for i, n in enumerate(workers_list):
            data_dir = work / f"workers-{n}"
            m = run_ingest(corpus, data_dir, n, log, args.timeout_s)
            wh = warehouse.warehouse_dir(data_dir)
            hf_bytes = tree_bytes(warehouse.table_dir(data_dir, "hand_frames"), ".parquet")
            con = warehouse.connect(data_dir, read_only=True)
            try:
                (n_frames,) = con.execute("SELECT count(*) FROM hand_frames").fetchone() or (0,)
                (n_recs,) = con.execute("SELECT count(*) FROM recordings").fetchone() or (0,)
            finally:
                con.close()
            if n_frames != frames or n_recs != episodes:
                raise SystemExit(
                    f"workers={n}: the warehouse holds {n_recs} recordings, {n_frames} frames; expected {episodes}, {frames}"
                )
            result["ingest"][str(n)] = {
                **m,
                "frames": n_frames,
                "frames_per_s": n_frames / m["wall_s"],
                "frames_per_s_per_core": n_frames / m["wall_s"] / n,
                "hand_frames_bytes": hf_bytes,
                "hand_frames_bytes_per_frame": hf_bytes / n_frames,
                "warehouse_bytes": tree_bytes(wh),
                "warehouse_bytes_per_frame": tree_bytes(wh) / n_frames,
            }
            if i < len(workers_list) - 1:
                shutil.rmtree(data_dir)  # disk: only the last warehouse is kept for steps 3 and 4
        last = workers_list[-1]
        data_dir = work / f"workers-{last}"
        one = result["ingest"][str(workers_list[0])]
        for n in workers_list[1:]:
            r = result["ingest"][str(n)]
            r["scaling_efficiency"] = (r["frames_per_s"] / one["frames_per_s"]) / (n / workers_list[0])

        full_s = result["ingest"][str(last)]["wall_s"]
        result["incremental"] = {}
        shard_sizes: dict[str, int] = {}
        for i in range(episodes):
            key = f"egodex-{recording_shard(episode_recording_id(i)):03d}"
            shard_sizes[key] = shard_sizes.get(key, 0) + 1
        touched: set[int] = set()
        (corpus / ".complete").unlink()  # changed episodes: not the cached corpus until restored
        try:
            # One after the other on the same warehouse: the second change starts from the first's
            # re-ingest, so no re-ingest of the restored corpus is needed in between.
            # "unchanged": nothing changed, every shard skipped: the command's fixed cost.
            for k, layout in enumerate(("unchanged", "scattered", "clustered")):
                changed = (
                    [] if layout == "unchanged" else pick_changed(episodes, layout == "clustered", args.seed)
                )
                touched.update(changed)
                write_episodes(corpus, changed, args.episode_frames, args.seed + 1 + k, args.skeleton, 1)
                since = time.time()
                m = run_ingest(corpus, data_dir, last, log, args.timeout_s)
                outcome = shard_outcome(data_dir, since)
                read = outcome["read"]
                result["incremental"][layout] = {
                    "episodes_changed": len(changed),
                    "wall_s": m["wall_s"],
                    "fraction_of_full": m["wall_s"] / full_s,
                    "target_fraction": 0.05,
                    "shards": shard_count("egodex"),
                    "shards_read": len(read),
                    "shards_skipped": len(outcome["skipped"]),
                    "episodes_in_shards_read": sum(shard_sizes.get(s, 0) for s in read),
                    # Of those: read through the reader, and copied from the shard's published rows.
                    "recordings_read": outcome["recordings_read"],
                    "recordings_reused": outcome["recordings_reused"],
                    # hand_frames parts of the shards read: hard-linked unchanged, and written.
                    "parts_linked": outcome["parts_linked"],
                    "parts_written": outcome["parts_written"],
                }
        finally:
            write_episodes(corpus, sorted(touched), args.episode_frames, args.seed, args.skeleton, 1)
        (corpus / ".complete").write_text("")

        result["duckdb"] = duckdb_times(data_dir, episode_recording_id(0), episode_path(0)[1])
        per_core = result["ingest"][str(last)]["frames_per_s_per_core"]
        result["extrapolation"] = {
            "frames": EGODEX_FRAMES,
            "per_core_frames_per_s": per_core,
            "workers_of_rate": last,
            "core_hours": EGODEX_FRAMES / per_core / 3600,
            "cores_for_one_hour_rebuild": EGODEX_FRAMES / (per_core * 3600),
            "detection_core_hours_captaincook4d": DETECTION_FRAMES * DETECTION_S_PER_FRAME / 3600,
        }
    finally:
        shutil.rmtree(work, ignore_errors=True)
        if not args.keep_corpus:
            shutil.rmtree(corpus, ignore_errors=True)
    return result


def markdown(r: dict) -> str:
    c = r["corpus"]
    lines = [
        f"Corpus: {c['episodes']:,} episodes x {c['episode_frames']} frames = {c['frames']:,} frames, "
        f"{c['bytes'] / 2**30:.2f} GiB ({c['bytes_per_frame']:.0f} B/frame), written in "
        f"{c['generation_s']:.0f} s by {c['generation_workers']} processes"
        + (" (reused)" if c["reused"] else ""),
        "",
        "| measure | value |",
        "|---|---|",
    ]
    for n, m in r["ingest"].items():
        lines.append(f"| whole ingest, {n} worker(s): wall | {m['wall_s']:.1f} s |")
        lines.append(
            f"| whole ingest, {n} worker(s): frames/s per core | {m['frames_per_s_per_core']:,.0f} |"
        )
        if "scaling_efficiency" in m:
            lines.append(f"| scaling efficiency, {n} workers vs 1 | {m['scaling_efficiency']:.0%} |")
        lines.append(f"| peak RSS of one worker, {n} worker(s) | {m['peak_rss_worker_mb']:.0f} MiB |")
    last = list(r["ingest"].values())[-1]
    lines.append(f"| hand_frames bytes per frame | {last['hand_frames_bytes_per_frame']:.0f} B |")
    lines.append(f"| whole warehouse bytes per frame | {last['warehouse_bytes_per_frame']:.0f} B |")
    for layout, m in r["incremental"].items():
        what = (
            "nothing changed"
            if layout == "unchanged"
            else f"1% of episodes changed ({layout}, {m['episodes_changed']} episodes)"
        )
        lines.append(
            f"| re-ingest, {what} | {m['wall_s']:.1f} s = {m['fraction_of_full']:.0%} of full (target <= 5%); "
            f"{m['shards_read']} shards re-read, {m['shards_skipped']} skipped; "
            f"{m['recordings_read']} recordings read, {m['recordings_reused']} reused"
            + (
                f"; hand_frames parts {m['parts_written']} written, {m['parts_linked']} hard-linked |"
                if "parts_linked" in m
                else " |"
            )
        )
    for name, d in r["duckdb"].items():
        lines.append(
            f"| DuckDB {name.replace('_', ' ')} (median of {DUCKDB_REPEATS}; first) | "
            f"{d['median_s'] * 1000:.1f} ms; {d.get('first_s', d['median_s']) * 1000:.1f} ms |"
        )
    e = r["extrapolation"]
    lines.append(
        f"| cores for a one-hour rebuild of 119.6M frames ({e['workers_of_rate']}-worker rate) | "
        f"{e['cores_for_one_hour_rebuild']:.1f} |"
    )
    lines.append(
        f"| + hand detection (CaptainCook4D, 5.6M frames x 37 ms) | {e['detection_core_hours_captaincook4d']:.0f} core-hours |"
    )
    return "\n".join(lines)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--frames", type=int, default=10_000_000, help="frames in the corpus (rounded up to whole episodes)"
    )
    p.add_argument("--episode-frames", type=int, default=264, help="frames per episode (EgoDex average: 264)")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="ingest worker counts to measure")
    p.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "scale.json")
    p.add_argument(
        "--corpus-dir",
        type=Path,
        default=None,
        help="where corpora are kept [default: $TMPDIR/openego-bench-scale]",
    )
    p.add_argument(
        "--keep-corpus", action="store_true", help="keep the corpus for the next run (else deleted)"
    )
    p.add_argument(
        "--gen-workers", type=int, default=os.cpu_count() or 1, help="processes writing the corpus"
    )
    p.add_argument(
        "--skeleton",
        choices=("hands", "full"),
        default="hands",
        help="hands: only the datasets the reader reads (~0.77 MB a 264-frame episode); full: all "
        "68 joints as real files (~1.3 MB; 10M frames take ~49 GB)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timeout-s", type=float, default=6 * 3600, help="limit of one ingest command")
    args = p.parse_args(argv)
    if args.frames < 1 or args.episode_frames < 2 or min(args.workers) < 1:
        p.error("--frames and --workers must be >= 1, --episode-frames >= 2")
    return args


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    result = run(args)
    result["parameters"] = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(f".{args.out.name}.tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    os.replace(tmp, args.out)
    print(markdown(result))
    return result


if __name__ == "__main__":
    main()
