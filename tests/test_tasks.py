"""The `tasks` table: per source, rows from what the readers read (samples and real fixtures);
written by the ingest; the API's `task` filter finds clips by the normalized text."""

from __future__ import annotations

import json

import httpx
import pyarrow as pa
import pytest
from live_server import LiveServer
from real_fixtures import real_fixture
from source_helpers import read_all, write_sample

from api.keys import KeyStore
from api.main import create_app
from api.settings import ApiSettings
from bench.warehouse_gen import write_warehouse
from openego_assets import warehouse
from openego_assets.ingest import ingest_source
from openego_assets.licenses import LICENSES
from openego_assets.samples.motion import generate_recording
from openego_assets.tasks import normalize_task_text, task_row, tasks_table
from schemas.records import SourceRoot
from schemas.tables import TASKS


def _rows(source, tmp_path):
    write_sample(tmp_path, source)
    recs = [d.recording for d in read_all(tmp_path, source).values()]
    return {r.native_id: task_row(r.source, r.recording_id, r.native_id, r.task).model_dump() for r in recs}


def test_holoassist_names_and_missing_task(tmp_path):
    rows = _rows("holoassist", tmp_path)
    named = [r for r in rows.values() if r["source_task_name"]]
    assert named and all(r["task_text"] == normalize_task_text(r["source_task_name"]) for r in named)
    assert all(r["source_task_id"] is None for r in rows.values())  # HoloAssist has names, no ids
    missing = [r for r in rows.values() if r["source_task_name"] is None]
    assert missing and all(r["task_text"] is None and r["task_text_origin"] == "none" for r in missing)


def test_egodex_folder_names_become_words(tmp_path):
    rows = _rows("egodex", tmp_path)
    assert rows and all(r["task_text"] and "_" not in r["task_text"] for r in rows.values())
    r = next(r for n, r in rows.items() if "basic_pick_place" in n)
    assert (r["source_task_id"], r["source_task_name"], r["task_text"]) == (
        "basic_pick_place",
        "basic_pick_place",
        "basic pick place",
    )


def test_hocap_ids_stay_ids_and_say_so(tmp_path):
    rows = _rows("hocap", tmp_path)
    assert rows
    for r in rows.values():
        assert r["source_task_id"].startswith("task_") and r["task_text"] == r["source_task_id"]
        assert r["source_task_name"] is None and r["task_text_origin"] == "source_id"
        assert "no public map from HO-Cap task ids to names" in r["notes"]


def test_hot3d_has_no_task(tmp_path):
    rows = _rows("hot3d", tmp_path)
    assert rows and all(r["task_text_origin"] == "none" and r["task_text"] is None for r in rows.values())


def test_captaincook4d_hoi4d_and_the_release_from_their_native_fields():
    # CaptainCook4D: the recipe name of the real annotations; the id is the activity id.
    ann = json.loads(
        real_fixture("captaincook4d", "annotation_json", "complete_step_annotations.json").read_text()
    )
    name = ann["1_7"]["activity_name"]
    r = task_row("captaincook4d", "captaincook4d/1_7", "1_7", name)
    assert (r.source_task_id, r.source_task_name, r.task_text) == ("1", name, normalize_task_text(name))
    assert r.task_text == "microwave egg sandwich"
    # HOI4D: a task definition's text, or the category-and-number fallback (said in the notes).
    nid = "ZY20210800001/H1/C5/N01/S10/s01/T2"
    r = task_row("hoi4d", f"hoi4d/{nid}", nid, "Pour all the water into a mug")
    assert (r.source_task_id, r.task_text, r.notes) == ("C5/T2", "pour all the water into a mug", None)
    r = task_row("hoi4d", f"hoi4d/{nid}", nid, "ToyCar T2")
    assert r.task_text == "toy car t2" and "no task definitions file" in r.notes
    # The OpenEgo release's HO-Cap demo carries a sentence: a name, not an id.
    sentence = json.loads(
        real_fixture("openego_release", "HO-Cap", "demo_0000", "annotation.json").read_text()
    )["task"]
    r = task_row("hocap", "hocap/demo_0000", "demo_0000", sentence)
    assert r.task_text_origin == "source_name" and r.task_text == normalize_task_text(sentence)
    assert r.task_text == "picking up and moving various objects on a table"


def test_normalize():
    assert normalize_task_text("Add_Remove_Lid") == "add remove lid"
    assert normalize_task_text("  Make   Chef's Coffee! ") == "make chef's coffee"
    assert normalize_task_text("ToyCar T1") == "toy car t1"


def test_ingest_writes_the_tasks_table(tmp_path):
    root = tmp_path / "egodex"
    write_sample(root, "egodex")
    res = ingest_source(tmp_path / "data", "egodex", [SourceRoot(reader="egodex", root=str(root))])
    assert "tasks" in res.published
    t = warehouse.read_table(tmp_path / "data", "tasks", ["egodex"])
    recs = warehouse.read_table(tmp_path / "data", "recordings", ["egodex"])
    assert t.schema.equals(TASKS) or set(TASKS.names) <= set(t.column_names)
    assert sorted(t["recording_id"].to_pylist()) == sorted(recs["recording_id"].to_pylist())
    assert all(x and "_" not in x for x in t["task_text"].to_pylist())
    con = warehouse.connect(tmp_path / "data")
    assert con.execute("SELECT count(*) FROM tasks WHERE source = 'egodex'").fetchone()[0] == t.num_rows


def test_api_task_filter_matches_the_normalized_text(tmp_path):
    recs = [
        generate_recording(
            "egodex", "basic_pick_place/0", seed=1, duration_s=3.0, fps=10.0, task="make coffee"
        ),
        generate_recording("hocap", "subject_1_x", seed=2, duration_s=3.0, fps=10.0, task="make coffee"),
    ]
    recs[0].recording.task, recs[1].recording.task = "basic_pick_place", "task_3"  # as the readers set them
    key = KeyStore.for_data_dir(tmp_path).create("t", list(LICENSES), LICENSES)[0]

    def clips(app, task):
        with LiveServer(app) as srv:
            r = httpx.get(
                f"{srv.url}/v1/clips", params={"task": task}, headers={"X-API-Key": key}, timeout=20
            )
        assert r.status_code == 200, r.text
        return {i["recording_id"] for i in r.json()["items"]}

    # Before: a warehouse without the tasks table (as written before issue 12).
    write_warehouse(tmp_path, recs, license_manifest=True, refresh=True)
    for src in ("egodex", "hocap"):
        warehouse.write_partition(tmp_path, "tasks", src, TASKS.empty_table())
    before = create_app(ApiSettings(data_dir=tmp_path, rate_per_s=0))
    assert clips(before, "pick place") == set()
    assert clips(before, "basic_pick") == {"egodex/basic_pick_place/0"}
    # After: the tasks table the ingest writes.
    for src in ("egodex", "hocap"):
        t = warehouse.read_table(tmp_path, "recordings", [src])
        warehouse.write_partition(tmp_path, "tasks", src, tasks_table(t))
    after = create_app(ApiSettings(data_dir=tmp_path, rate_per_s=0))
    assert clips(after, "pick place") == {"egodex/basic_pick_place/0"}  # the normalized text
    assert clips(after, "basic_pick") == {"egodex/basic_pick_place/0"}  # the source's own name
    assert clips(after, "task_3") == {"hocap/subject_1_x"}  # the id, which is also its text
    assert clips(after, "cup") == set()


@pytest.mark.parametrize("bad", [None, "", "   "])
def test_no_task_is_none(bad):
    r = task_row("holoassist", "holoassist/x", "x", bad)
    assert r.task_text is None and r.task_text_origin == "none"
    assert pa.Table.from_pylist([r.model_dump()], schema=TASKS).num_rows == 1


def test_task_names_of_a_hidden_source_match_nothing_visible(tmp_path):
    """A hidden source's task id ('1', CaptainCook4D's activity id) must not select the visible
    clips that share its task name: task ids are per (source, task)."""
    answers = []
    for with_hidden in (False, True):
        d = tmp_path / f"wh{with_hidden}"
        recs = [
            generate_recording(
                "egodex", "make_coffee/0", seed=1, duration_s=3.0, fps=10.0, task="make coffee"
            )
        ]
        if with_hidden:
            recs.append(
                generate_recording(
                    "captaincook4d", "1_7", seed=2, duration_s=3.0, fps=10.0, task="make coffee"
                )
            )
        write_warehouse(d, recs, license_manifest=True, refresh=True)
        key = KeyStore.for_data_dir(d).create("t", ["egodex"], LICENSES)[0]
        app = create_app(ApiSettings(data_dir=d, rate_per_s=0))
        with LiveServer(app) as srv, httpx.Client(base_url=srv.url, headers={"X-API-Key": key}) as c:
            got = [c.get("/v1/clips", params={"task": t}).json()["items"] for t in ("1", "make coffee")]
        answers.append(got)
    assert answers[0] == answers[1]
    assert answers[1][0] == [] and answers[1][1]  # the id matches nothing; the visible name still does
