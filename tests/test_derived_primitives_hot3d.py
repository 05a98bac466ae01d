"""Derived primitives on the real HOT3D samples (the toolkit's own test sequences).

Independent evidence in the fixtures, read here with the csv module, not the reader:
- P0002_273c2819 (Quest3, 0.47 s): in `dynamic_objects.csv` the mouse is the only object that
  travels (about 10 cm in the world; every other object < 1 cm), and in `box2d_objects.csv` /
  `box2d_hands.csv` the mouse's 2D box lies inside the right hand's box in every frame of stream
  1201-1 while the mouse is mostly hidden (visibility ratio < 0.5): the right hand moves the
  mouse. The annotator must say exactly that.
- P0003_c701bd11 (Aria, 1.1 s): no object moves more than a few millimetres and the hands barely
  move, so no primitive may claim an object is picked up, moved or put down.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from openego_assets.annotation.base import ClipInput
from openego_assets.annotation.derived import DerivedAnnotator
from openego_assets.annotation.kinematics import hand_kinematics
from openego_assets.annotation.pipeline import annotate_and_score
from openego_assets.sources import get_reader
from schemas.records import Primitive

ROOT = Path(__file__).parent / "fixtures" / "real" / "hot3d"
SEQ = ROOT / "P0003_c701bd11"
QUEST = ROOT / "P0002_273c2819"


def _read(folder: Path):
    reader = get_reader("hot3d")
    (ref,) = [r for r in reader.discover(ROOT) if r.native_id == folder.name]
    return reader.read(ref)


@pytest.fixture(scope="module")
def data():
    return _read(SEQ)


def _world_travel(folder: Path = SEQ, path: bool = False) -> dict[str, float]:
    """Per object name, its world-frame net displacement (or path length) from the CSV."""
    names = {
        k: v["instance_name"]
        for k, v in json.loads((ROOT / "object_library" / "instance.json").read_text()).items()
    }
    with (folder / "dynamic_objects.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    by: dict[str, dict[int, list[float]]] = {}
    for r in rows:
        by.setdefault(names[r["object_uid"]], {})[int(r["timestamp[ns]"])] = [
            float(r[f"t_wo_{a}[m]"]) for a in "xyz"
        ]
    out = {}
    for nm, poses in by.items():
        p = np.asarray([poses[k] for k in sorted(poses)])
        out[nm] = float(
            np.linalg.norm(np.diff(p, axis=0), axis=1).sum() if path else np.linalg.norm(p[-1] - p[0])
        )
    return out


def _boxes(
    folder: Path, stream: str = "1201-1"
) -> tuple[dict[int, list[float]], dict[int, tuple[list[float], float]]]:
    """Right-hand boxes and mouse boxes (with visibility) per timestamp of `stream`."""
    names = {
        k: v["instance_name"]
        for k, v in json.loads((ROOT / "object_library" / "instance.json").read_text()).items()
    }
    box = ("x_min[pixel]", "x_max[pixel]", "y_min[pixel]", "y_max[pixel]")
    with (folder / "box2d_hands.csv").open() as fh:
        hands = {int(r["timestamp[ns]"]): [float(r[k]) for k in box] for r in csv.DictReader(fh)
                 if r["stream_id"] == stream and r["hand_index"] == "1"}  # fmt: skip
    with (folder / "box2d_objects.csv").open() as fh:
        mouse = {int(r["timestamp[ns]"]): ([float(r[k]) for k in box], float(r["visibility_ratio[%]"]))
                 for r in csv.DictReader(fh) if r["stream_id"] == stream and names[r["object_uid"]] == "mouse"}  # fmt: skip
    return hands, mouse


def test_real_quest_sequence_right_hand_moves_the_mouse():
    # The independent evidence first: the mouse alone travels, under the right hand.
    travel = _world_travel(QUEST, path=True)
    assert travel["mouse"] > 0.05 and all(v < 0.01 for k, v in travel.items() if k != "mouse"), travel
    hands, mouse = _boxes(QUEST)
    assert hands and set(mouse) <= set(hands)
    for ts, (b, vis) in mouse.items():
        h = hands[ts]
        assert h[0] <= b[0] and b[1] <= h[1] and h[2] <= b[2] and b[3] <= h[3] + 30, (ts, h, b)
        assert vis < 0.5  # hidden by the hand holding it
    q = _read(QUEST)
    clip = ClipInput(q.recording, q.frames, 0.0, float(q.frames.t_s[-1]), objects=q.objects)
    (p,) = DerivedAnnotator(q.extras["camera_to_world"]).annotate(clip)
    assert (p.actor, p.objects, p.label) == ("right_hand", ["mouse"], "right hand moves the mouse")
    assert p.t_end - p.t_start >= 0.8 * float(q.frames.t_s[-1])  # it moves the whole clip
    derived, scores = annotate_and_score(q, [])
    assert [s.actor_ok for s in scores] == [True] and scores[0].coverage == 1.0


def test_object_tracks_are_named_from_the_library_and_follow_the_csv(data):
    names = {o.name for o in data.objects}
    assert names == {"mug_white", "keyboard", "coffee_pot", "puzzle_toy", "cellphone", "mouse"}
    for o in data.objects:
        assert o.position.shape == (len(data.frames), 3) and np.isfinite(o.position).all()
        assert (o.position[:, 2] > 0).all()  # in front of the camera
    assert max(_world_travel().values()) < 0.01  # nothing moves in this sequence


def test_derived_primitives_are_plausible_for_what_happens(data):
    kin = hand_kinematics(data.frames, data.objects, data.extras["camera_to_world"])
    # The hands are slower than the onset threshold in the world frame: nothing starts.
    for h in ("left", "right"):
        assert np.nanmax(kin.hands[h].speed) < 0.05
    clip = ClipInput(data.recording, data.frames, 0.0, float(data.frames.t_s[-1]), objects=data.objects)
    prims = DerivedAnnotator(data.extras["camera_to_world"]).annotate(clip)
    # No object moves (csv): no primitive may say a hand picks up, moves or puts down anything.
    assert not [p for p in prims if any(v in p.label for v in ("picks up", "moves the", "puts down"))]
    # Right hand fingertips within 10 cm of the white mug (the object it is next to).
    g = kin.hands["right"].grip_point
    mug = kin.objects["mug_white"]
    assert np.nanmin(np.linalg.norm(mug - g, axis=1)) < 0.1


def test_derived_annotator_is_the_pluggable_interface(data):
    from openego_assets.annotation.base import Annotator

    assert isinstance(DerivedAnnotator(), Annotator)

    class Fixed:  # any Annotator plugs into the pipeline in its place
        name = "fixed"

        def annotate(self, clip):
            rid = clip.recording.recording_id
            return [
                Primitive(primitive_id=f"{rid}#fixed", recording_id=rid, t_start=clip.t_start, t_end=clip.t_end,
                          actor="left_hand", label="left hand rests", origin="derived", origin_detail="fixed")
            ]  # fmt: skip

    derived, scores = annotate_and_score(data, [], annotator=Fixed())
    assert [p.label for p in derived] == ["left hand rests"] and len(scores) == 1


def test_pipeline_scores_every_primitive_of_the_real_sequence(data):
    derived, scores = annotate_and_score(data, data.primitives)
    assert len(scores) == len(data.primitives) + len(derived)
    assert all(p.origin == "derived" for p in derived)
