"""The verification finds injected primitive errors; derived primitives land on the truth motion;
scores reach the warehouse through the ingest."""

from __future__ import annotations

import numpy as np

from bench.primitives import run
from openego_assets.annotation.base import ObjectTrack
from openego_assets.annotation.scoring import score_primitives
from openego_assets.samples.motion import generate_recording
from openego_assets.samples.primitive_errors import inject_errors

# Floors below the bench's measured numbers (docs/primitives.md): a regression trips them.
# This run (18 recordings, seed 1) measures wrong actor 1.0 / 1.0 (alone 1.0 / 1.0) and shifted
# 0.82 / 0.90 (alone 0.90 / 0.90); the floors leave about 0.1 of margin.
RECALL_FLOOR = {"wrong_actor": 0.9, "shifted": 0.8, "wrong_actor_alone": 0.9, "shifted_alone": 0.8}
PRECISION_FLOOR = {"wrong_actor": 0.9, "shifted": 0.7, "wrong_actor_alone": 0.9, "shifted_alone": 0.8}
IOU_FLOOR = 0.75


def test_injected_errors_are_found_above_a_floor():
    out = run(num_recordings=18, seed=1)
    for kind in RECALL_FLOOR:
        assert out[kind]["tp"] + out[kind]["fn"] > 0, out
        assert out[kind]["recall"] >= RECALL_FLOOR[kind], out
        assert out[kind]["precision"] >= PRECISION_FLOOR[kind], out
    assert out["derived_temporal_iou"]["mean"] >= IOU_FLOOR, out


def test_refinement_restores_a_swapped_actor_and_keeps_the_original():
    truth = generate_recording("hot3d", "refine", seed=3)
    f, t = truth.frames, truth.frames.t_s
    objects = [ObjectTrack(nm, t, np.asarray(p, np.float32)) for nm, p in truth.extras["objects"].items()]
    hand = [p for p in truth.primitives if p.actor in ("left_hand", "right_hand")][0]
    wrong = hand.model_copy(update={"actor": "left_hand" if hand.actor == "right_hand" else "right_hand"})
    (row,) = score_primitives([wrong], f, objects, truth.extras["camera_to_world"])
    assert row.actor_ok is False and row.actor == wrong.actor
    assert row.actor_refined == hand.actor and row.refined
    (clean,) = score_primitives([hand], f, objects, truth.extras["camera_to_world"])
    assert clean.actor_ok is True and clean.actor_refined == hand.actor
    assert 0.0 <= clean.coverage <= 1.0


def test_injection_is_what_it_says():
    truth = generate_recording("egodex", "inject", seed=5, num_primitives=8)
    inj = inject_errors(
        truth.primitives, truth.recording.duration_s, np.random.default_rng(0), wrong_actor_rate=1.0
    )
    by_id = {p.primitive_id: p for p in truth.primitives}
    for q in inj.primitives:
        p = by_id[q.primitive_id]
        assert (q.actor != p.actor) == (q.primitive_id in inj.wrong_actor)
        assert (q.t_start != p.t_start) == (q.primitive_id in inj.shifted)
        if q.primitive_id in inj.shifted:
            assert 0.5 <= abs(q.t_start - p.t_start) <= 1.5 + 1e-6


def test_ingest_writes_derived_primitives_and_scores(tmp_path):
    from openego_assets import warehouse
    from openego_assets.ingest import ingest_source
    from openego_assets.samples import write_samples
    from schemas.records import SourceRoot

    write_samples("hot3d", tmp_path / "raw", seed=0, num_recordings=2)
    data_dir = tmp_path / "data"
    ingest_source(data_dir, "hot3d", [SourceRoot(reader="hot3d", root=str(tmp_path / "raw"))])
    warehouse.refresh_catalog(data_dir)
    con = warehouse.connect(data_dir)
    try:
        n_prims, n_derived = con.execute(
            "SELECT count(*), count(*) FILTER (origin_detail LIKE 'derived:v1%') FROM primitives"
        ).fetchone()
        scored = con.execute(
            "SELECT count(*) FROM primitives p JOIN primitive_scores s USING (primitive_id)"
        ).fetchone()[0]
    finally:
        con.close()
    assert n_derived > 0
    assert scored == n_prims  # every primitive of every origin has its score row

    from typer.testing import CliRunner

    from orchestration.cli.main import app

    res = CliRunner().invoke(app, ["report", "primitives", "--source", "hot3d", "--data-dir", str(data_dir)])
    assert res.exit_code == 0, res.output
    assert f"hot3d: {n_prims} primitives" in res.output and "| actor_agreement | count |" in res.output
    res = CliRunner().invoke(app, ["report", "primitives", "--source", "hocap", "--data-dir", str(data_dir)])
    assert res.exit_code == 1 and "no primitive scores for hocap" in res.output


def test_api_serves_original_or_refined_spans(tmp_path):
    import httpx
    from live_server import LiveServer

    from api.keys import KeyStore
    from api.main import create_app
    from api.settings import ApiSettings
    from openego_assets import warehouse
    from openego_assets.ingest import ingest_source
    from openego_assets.licenses import LICENSES
    from openego_assets.samples import write_samples
    from schemas.records import SourceRoot

    write_samples("hot3d", tmp_path / "raw", seed=0, num_recordings=3)
    data_dir = tmp_path / "data"
    ingest_source(data_dir, "hot3d", [SourceRoot(reader="hot3d", root=str(tmp_path / "raw"))])
    warehouse.refresh_catalog(data_dir)
    con = warehouse.connect(data_dir)
    try:
        want = {
            r[0]: (r[1], r[2], r[3], r[4])
            for r in con.execute(
                "SELECT p.label || p.recording_id, p.t_start, p.t_end, s.t_start_refined, s.t_end_refined "
                "FROM primitives p JOIN primitive_scores s USING (primitive_id)"
            ).fetchall()
        }
    finally:
        con.close()
    assert any(v[:2] != v[2:] for v in want.values()), "no refined span to tell the two apart"
    key = KeyStore.for_data_dir(data_dir).create("p", ["hot3d"], LICENSES)[0]
    app = create_app(ApiSettings(data_dir=data_dir, rate_per_s=0))
    with LiveServer(app) as s, httpx.Client(base_url=s.url, headers={"X-API-Key": key}, timeout=20) as c:
        got = {}
        for spans in ("original", "refined"):
            r = c.get("/v1/clips", params={"source": "hot3d", "limit": 100, "spans": spans})
            assert r.status_code == 200, r.text
            got[spans] = {
                i["label"] + i["recording_id"]: (i["t_start"], i["t_end"]) for i in r.json()["items"]
            }
        assert got["original"] == {k: v[:2] for k, v in want.items()}
        assert got["refined"] == {k: v[2:] for k, v in want.items()}
        clip = next(
            i
            for i in r.json()["items"]
            if got["refined"][i["label"] + i["recording_id"]]
            != got["original"][i["label"] + i["recording_id"]]
        )
        j = c.get(f"/v1/clips/{clip['clip_id']}/joints", params={"spans": "refined"}).json()
        assert (j["t_start"], j["t_end"]) == (clip["t_start"], clip["t_end"])
        assert all(clip["t_start"] <= f["t_s"] <= clip["t_end"] for f in j["frames"])
        assert c.get("/v1/clips", params={"spans": "bogus"}).status_code == 422


def test_check_thresholds_fail_on_a_bad_source():
    from openego_assets.annotation.report import failures

    good = {"actor_ok_share": 0.95, "boundaries_ok_share": 0.7, "mean_coverage": 0.9}
    assert failures(good) == []
    bad = failures({"actor_ok_share": 0.4, "boundaries_ok_share": 0.1, "mean_coverage": 0.2})
    assert len(bad) == 3 and "actor_ok share 0.40" in bad[0]
    assert failures({"actor_ok_share": None, "boundaries_ok_share": None, "mean_coverage": None}) == []
