"""A bounded load on loopback (50 clients, at most 6 s / 1500 requests): zero errors."""

from __future__ import annotations

from api_warehouse import LiveServer, build_warehouse

from api.keys import KeyStore
from api.loadgen import run_load
from api.main import create_app
from api.settings import ApiSettings
from openego_assets.licenses import LICENSES


def test_fifty_clients_no_errors(tmp_path):
    build_warehouse(tmp_path)
    key = KeyStore.for_data_dir(tmp_path).create("load", list(LICENSES), LICENSES)[0]
    app = create_app(ApiSettings(data_dir=tmp_path))
    with LiveServer(app) as srv:
        clip = app.state.service.index.list_clips.__self__  # the live index
        from api.index import ClipFilter

        clip_id = clip.list_clips(ClipFilter(["hocap"]), None, 1)[0].clip_id
        paths = [
            "/v1/clips?limit=20",
            "/v1/clips?text=picks%20cup",
            "/v1/clips?task=coffee&actor=right_hand",
            "/v1/sources",
            f"/v1/clips/{clip_id}/joints",
            f"/v1/clips/{clip_id}/joints?format=arrow",
        ]
        res = run_load(srv.url, key, paths, clients=50, duration_s=6.0, max_requests=1500)
    print("load:", res.summary())
    assert res.requests >= 200
    assert res.errors == 0, res.error_samples
