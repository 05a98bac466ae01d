"""How well the primitive verification finds known errors, and how well derived primitives segment.

Sample recordings (openego_assets.samples.motion, the writers' ground truth) get a copy of their
primitives with known errors injected (openego_assets.samples.primitive_errors: wrong actor on
20% of the hand primitives, whole span shifted by 0.5-1.5 s on 20%). The product's scoring
(openego_assets.annotation.scoring) flags `actor_ok == False` and `boundaries_ok == False`; we
report precision and recall per error kind (target >= 0.9 each), over all primitives and over
those without the other kind of error (`*_alone`). The derived annotator's
segments are compared with the writers' motion-defined truth segments (`motion_segments`, when
each hand's script moves it): temporal IoU per recording over both hands (target >= 0.7).

    .venv/bin/python bench/primitives.py [--recordings 60] [--seeds 0 1 2] [--json bench/results/primitives.json]

With several seeds the output is {"runs": [one result per seed]} (check a change on more than one draw).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from openego_assets.annotation.base import ClipInput, ObjectTrack  # noqa: E402
from openego_assets.annotation.derived import DerivedAnnotator  # noqa: E402
from openego_assets.annotation.scoring import score_primitives  # noqa: E402
from openego_assets.atomic import atomic_write_text  # noqa: E402
from openego_assets.samples.motion import generate_recording  # noqa: E402
from openego_assets.samples.primitive_errors import inject_errors  # noqa: E402

SOURCES = ("hot3d", "hocap", "egodex")  # the sources that get derived primitives


def _mask(spans: list[tuple[float, float]], t: np.ndarray) -> np.ndarray:
    m = np.zeros(len(t), bool)
    for a, b in spans:
        m |= (t >= a) & (t <= b)
    return m


def _pr(tp: int, fp: int, fn: int) -> dict[str, float | int]:
    return {
        "precision": round(tp / (tp + fp), 4) if tp + fp else 1.0,
        "recall": round(tp / (tp + fn), 4) if tp + fn else 1.0,
        "tp": tp,
        "fp": fp,
        "fn": fn,
    }


def run(num_recordings: int = 60, seed: int = 0) -> dict:
    kinds = ("wrong_actor", "shifted", "wrong_actor_alone", "shifted_alone")
    counts = {k: {"tp": 0, "fp": 0, "fn": 0} for k in kinds}
    ious: list[float] = []
    n_prims = 0
    # Refinement: wrong actors restored, shifted starts brought back, clean starts left alone.
    refine = {
        "actor_restored": 0,
        "actor_wrong": 0,
        "start_restored": 0,
        "shifted": 0,
        "clean_moved": 0,
        "clean": 0,
    }
    for i in range(num_recordings):
        source = SOURCES[i % len(SOURCES)]
        truth = generate_recording(source, f"bench_{i:04d}", seed=seed * 100_000 + i)
        f, t = truth.frames, truth.frames.t_s
        objects = [ObjectTrack(nm, t, np.asarray(p, np.float32)) for nm, p in truth.extras["objects"].items()]
        c2w = truth.extras["camera_to_world"]
        inj = inject_errors(
            truth.primitives, truth.recording.duration_s, np.random.default_rng(seed * 7919 + i)
        )
        n_prims += len(inj.primitives)
        truth_by_id = {p.primitive_id: p for p in truth.primitives}
        for row in score_primitives(inj.primitives, f, objects, c2w):
            pid = row.primitive_id
            true = truth_by_id[pid]
            if pid in inj.wrong_actor:
                refine["actor_wrong"] += 1
                refine["actor_restored"] += int(row.actor_refined == true.actor)
            if pid in inj.shifted:
                refine["shifted"] += 1
                refine["start_restored"] += int(abs(row.t_start_refined - true.t_start) <= 0.3)
            elif pid not in inj.wrong_actor and true.actor != "person":
                refine["clean"] += 1
                refine["clean_moved"] += int(abs(row.t_start_refined - true.t_start) > 0.3)
            checks = [
                ("wrong_actor", row.actor_ok is False, pid in inj.wrong_actor),
                ("shifted", row.boundaries_ok is False, pid in inj.shifted),
            ]
            # "_alone": only primitives without the other kind of error (a shifted span puts the
            # other hand's action in it; a wrong actor brings the wrong hand's onsets).
            if pid not in inj.shifted:
                checks.append(("wrong_actor_alone", row.actor_ok is False, pid in inj.wrong_actor))
            if pid not in inj.wrong_actor:
                checks.append(("shifted_alone", row.boundaries_ok is False, pid in inj.shifted))
            for kind, flagged, wrong in checks:
                if flagged or wrong:
                    counts[kind]["tp" if flagged and wrong else "fp" if flagged else "fn"] += 1
        derived = DerivedAnnotator(c2w).annotate(
            ClipInput(truth.recording, f, 0.0, float(t[-1]), objects=objects)
        )
        inter = union = 0
        for h in ("left", "right"):
            want = _mask(truth.extras["motion_segments"][h], t)
            got = _mask([(p.t_start, p.t_end) for p in derived if p.actor in (f"{h}_hand", "both_hands")], t)
            inter += int((want & got).sum())
            union += int((want | got).sum())
        ious.append(inter / union if union else 1.0)
    return {
        "recordings": num_recordings,
        "primitives": n_prims,
        "seed": seed,
        **{kind: _pr(**c) for kind, c in counts.items()},
        "refinement": {
            "wrong_actor_restored": round(refine["actor_restored"] / max(1, refine["actor_wrong"]), 4),
            "shifted_start_within_0.3s": round(refine["start_restored"] / max(1, refine["shifted"]), 4),
            "clean_start_moved_over_0.3s": round(refine["clean_moved"] / max(1, refine["clean"]), 4),
        },
        "derived_temporal_iou": {
            "mean": round(float(np.mean(ious)), 4),
            "p10": round(float(np.percentile(ious, 10)), 4),
            "min": round(float(np.min(ious)), 4),
        },
        "targets": {"precision": 0.9, "recall": 0.9, "temporal_iou": 0.7},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--recordings", type=int, default=60)
    ap.add_argument("--seed", type=int, default=None, help="one seed (default 0)")
    ap.add_argument("--seeds", type=int, nargs="+", default=None, help="several seeds, one result each")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.seeds and args.seed is not None:
        ap.error("give --seed or --seeds, not both")
    out: dict = (
        {"runs": [run(args.recordings, s) for s in args.seeds]}
        if args.seeds
        else run(args.recordings, 0 if args.seed is None else args.seed)
    )
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        atomic_write_text(args.json, text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
