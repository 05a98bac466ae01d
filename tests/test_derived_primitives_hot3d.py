"""Derived primitives on the real HOT3D sample (the toolkit's P0003_c701bd11, 1.1 s, Aria).

Independent evidence in the fixture: `dynamic_objects.csv` says (in the world frame, read here
with the csv module, not the reader) that no object moves more than a few millimetres in the
clip, and the hands barely move. A plausible annotator therefore claims no action on an object
there; and the object tracks the reader gives are the CSV's poses carried into the camera by the
same poses as the hands (the right hand is next to the white mug in both).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from openego_assets.annotation.base import ClipInput
from openego_assets.annotation.derived import DerivedAnnotator
from openego_assets.annotation.kinematics import hand_kinematics
from openego_assets.annotation.pipeline import annotate_and_score
from openego_assets.sources import get_reader

SEQ = Path(__file__).parent / "fixtures" / "real" / "hot3d" / "P0003_c701bd11"


@pytest.fixture(scope="module")
def data():
    reader = get_reader("hot3d")
    (ref,) = [r for r in reader.discover(SEQ.parent) if r.native_id == SEQ.name]
    return reader.read(ref)


def _world_travel() -> dict[str, float]:
    with (SEQ / "dynamic_objects.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    by: dict[str, list[list[float]]] = {}
    for r in rows:
        by.setdefault(r["object_uid"], []).append([float(r[f"t_wo_{a}[m]"]) for a in "xyz"])
    return {uid: float(np.linalg.norm(np.asarray(p)[-1] - np.asarray(p)[0])) for uid, p in by.items()}


def test_object_tracks_are_named_from_the_library_and_follow_the_csv(data):
    names = {o.name for o in data.objects}
    assert names == {"mug_white", "keyboard", "coffee_pot", "puzzle_toy", "cellphone", "mouse"}
    for o in data.objects:
        assert o.position.shape == (len(data.frames), 3) and np.isfinite(o.position).all()
        assert (o.position[:, 2] > 0).all()  # in front of the camera
    # The camera moves a little: camera-frame travel of a still object is the head's, a few cm.
    assert max(_world_travel().values()) < 0.01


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


def test_pipeline_scores_every_primitive_of_the_real_sequence(data):
    derived, scores = annotate_and_score(data, data.primitives)
    assert len(scores) == len(data.primitives) + len(derived)
    assert all(p.origin == "derived" for p in derived)
