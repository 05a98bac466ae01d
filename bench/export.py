"""Export throughput: frames per CPU second of `openego export rerun` and `openego export lerobot`.

A generated warehouse (bench/warehouse_gen.build_sample_warehouse, hocap only so one fps, every
recording with a rendered video), every clip selected through the API's index with a grant list,
then per stage (best of `--repeats`, CPU time of this process): reading the episodes from the
warehouse (`load_episodes`), the Rerun file (joints only, and with 2 JPEG frames per second), the
LeRobot folder (joints only, and with the video re-encoded). Baseline in the same run: reading
the same recordings' hand_frames Parquet alone (`read_table`), the floor of any export.

    python bench/export.py [--recordings N] [--duration-s S] [--repeats N] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from api.client import OpenEgoClient  # noqa: E402
from bench.warehouse_gen import build_sample_warehouse  # noqa: E402
from openego_assets import warehouse  # noqa: E402
from openego_assets.atomic import atomic_write_text  # noqa: E402
from openego_assets.export.episodes import load_episodes  # noqa: E402
from openego_assets.export.gates import licenses_markdown  # noqa: E402
from openego_assets.export.lerobot import export_lerobot  # noqa: E402
from openego_assets.export.rerun import export_rerun  # noqa: E402
from openego_assets.licenses import LICENSES  # noqa: E402


def _cpu(fn, repeats: int):
    best, out = float("inf"), None
    for _ in range(repeats):
        t = time.process_time()
        out = fn()
        best = min(best, time.process_time() - t)
    return best, out


def run(recordings: int, duration_s: float, repeats: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        data_dir = tmp / "wh"
        build_sample_warehouse(
            data_dir,
            num_recordings=recordings,
            duration_s=duration_s,
            sources=("hocap",),
            heldout_every=10**9,
        )
        warehouse.refresh_catalog(data_dir)
        client = OpenEgoClient(data_dir, grants=["hocap"])
        clips = list(client.iter_clips(source="hocap"))
        client.close()
        md = licenses_markdown(["hocap"], LICENSES, local_only=False)
        stages = {
            "read hand_frames (baseline)": lambda: warehouse.read_table(data_dir, "hand_frames", ["hocap"]),
            "load_episodes": lambda: load_episodes(data_dir, clips),
        }
        episodes = load_episodes(data_dir, clips)
        frames = sum(len(e.frames) for e in episodes)
        stages |= {
            "rerun (joints)": lambda: export_rerun(tmp / "a.rrd", episodes, licenses_md=md, image_fps=0),
            "rerun (+2 JPEG/s)": lambda: export_rerun(tmp / "b.rrd", episodes, licenses_md=md, image_fps=2),
            "lerobot (joints)": lambda: export_lerobot(
                tmp / "lr", episodes, repo_id="b/lr", licenses=LICENSES, video=False
            ),
            "lerobot (+video)": lambda: export_lerobot(
                tmp / "lv", episodes, repo_id="b/lv", licenses=LICENSES, video=True
            ),
        }
        rows = []
        for name, fn in stages.items():
            cpu, _ = _cpu(fn, repeats)
            rows.append(
                {
                    "stage": name,
                    "cpu_s": round(cpu, 4),
                    "frames_per_cpu_s": round(frames / cpu) if cpu else None,
                }
            )
        return {
            "recordings": recordings,
            "clips": len(clips),
            "frames": frames,
            "repeats": repeats,
            "stages": rows,
        }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recordings", type=int, default=12)
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    result = run(a.recordings, a.duration_s, a.repeats)
    print(f"{result['recordings']} recordings, {result['clips']} clips, {result['frames']} clip frames")
    print(f"{'stage':32} {'cpu s':>9} {'frames/cpu s':>14}")
    for r in result["stages"]:
        print(f"{r['stage']:32} {r['cpu_s']:9.3f} {r['frames_per_cpu_s'] or 0:14,}")
    if a.json:
        atomic_write_text(a.json, json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
