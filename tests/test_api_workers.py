"""`openego serve --workers 2` as real processes: the same answers as one worker, two workers
answering, one rate budget per key across them, SIGTERM stops all, a killed worker is replaced."""

from __future__ import annotations

import os
import signal
import time

import httpx
import pytest
from live_server import LiveServer, api_warehouse_with_keys

from api.index import ClipFilter
from api.main import create_app
from api.settings import ApiSettings
from bench.server import start_server, stop_server, worker_pids
from bench.warehouse_gen import write_warehouse
from openego_assets.licenses import LICENSES
from openego_assets.samples.motion import generate_recording

BURST = 100  # each key's whole budget (refill 1 token per 1000 s: none during the test)


def _tags(url: str, n: int) -> set[str]:
    """Worker ids of `n` requests, each on a new connection (the kernel spreads accepts)."""
    tags = set()
    for _ in range(n):
        with httpx.Client(base_url=url, timeout=10) as c:
            tags.add(c.get("/healthz").headers["x-openego-worker"])
    return tags


def _wait(cond, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} within {timeout_s} s")
        time.sleep(0.1)


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    data_dir = tmp_path_factory.mktemp("wh")
    _, keys = api_warehouse_with_keys(
        data_dir,
        {k: (k, list(LICENSES)) for k in ("all", "rated", "poll")},
    )
    env = {
        "OPENEGO_API_RATE_PER_S": "0.001",
        "OPENEGO_API_RATE_BURST": str(BURST),
        "OPENEGO_API_INDEX_CHECK_INTERVAL_S": "0.5",
    }
    proc, url = start_server(data_dir, data_dir, workers=2, env=env)
    try:
        yield data_dir, keys, proc, url
    finally:
        stop_server(proc)


def test_two_workers_answer_like_one(served):
    data_dir, keys, proc, url = served
    index_dirs = sorted(p.name for p in (data_dir / "api").rglob("index-*") if p.is_dir())
    assert len(index_dirs) == 1, index_dirs  # built once, by the parent, and shared
    # The reference: one in-process worker on the same data dir (same cursor secret), no rate limit.
    one = create_app(ApiSettings(data_dir=data_dir, rate_per_s=0))
    idx = one.state.service.index
    clip_ids = [idx.list_clips(ClipFilter([s]), None, 1)[0].clip_id for s in ("hocap", "egodex", "hoi4d")]
    queries = [
        "/v1/clips?limit=3",
        "/v1/clips?task=coffee&actor=right_hand",
        "/v1/clips?text=picks%20cup&limit=5",
        "/v1/clips?source=egodex",
        "/v1/sources",
        *(f"/v1/clips/{c}/joints" for c in clip_ids),
        "/v1/clips/not-a-clip/joints",
    ]
    head = {"X-API-Key": keys["all"]}
    with LiveServer(one) as ref, httpx.Client(base_url=ref.url, headers=head, timeout=20) as a:
        first = a.get("/v1/clips?limit=2").json()
        assert first["next_cursor"]
        queries.append(f"/v1/clips?limit=2&cursor={first['next_cursor']}")
        expected = {q: a.get(q) for q in queries}
    seen = set()
    for q in queries:
        for _ in range(2):  # new connections: both workers get some
            with httpx.Client(base_url=url, headers=head, timeout=20) as b:
                got = b.get(q)
            seen.add(got.headers["x-openego-worker"])
            assert got.status_code == expected[q].status_code, q
            assert got.content == expected[q].content, q
    seen |= _tags(url, 40)
    assert len(seen) == 2, seen  # two worker processes answered, never more
    pids = worker_pids(proc.pid)
    assert len(pids) == 2 and all(p != proc.pid for p in pids)
    assert all(str(p) not in " ".join(seen) for p in pids)  # the header is not the pid


def test_rate_budget_is_shared_by_the_workers(served):
    _, keys, _, url = served
    codes, tags = [], set()
    for _ in range(BURST + 20):
        with httpx.Client(base_url=url, headers={"X-API-Key": keys["rated"]}, timeout=20) as c:
            r = c.get("/v1/sources")
        codes.append(r.status_code)
        tags.add(r.headers["x-openego-worker"])
    assert len(tags) == 2  # both workers took from the budget...
    assert codes.count(200) == BURST and codes.count(429) == 20  # ...which is one budget, not two


def test_a_changed_warehouse_is_rebuilt_once_and_served_by_every_worker(served):
    data_dir, keys, _, url = served
    log = data_dir / "server-2w.log"
    assert log.read_text().count("built serving index") == 1  # at start, by the parent
    rec = generate_recording("hot3d", "P0001_new", seed=7, duration_s=3.0, fps=10.0, task="make coffee")
    write_warehouse(data_dir, [rec])  # a new source's partitions: the fingerprint changes
    head = {"X-API-Key": keys["poll"]}
    seen: set[str] = set()
    deadline = time.monotonic() + 60
    while len(seen) < 2:
        assert time.monotonic() < deadline, f"new clips served by {len(seen)} worker(s) only"
        with httpx.Client(base_url=url, headers=head, timeout=20) as c:
            r = c.get("/v1/clips", params={"source": "hot3d"})
        assert r.status_code == 200, r.text
        if r.json()["items"]:
            seen.add(r.headers["x-openego-worker"])
        time.sleep(0.2)
    assert log.read_text().count("built serving index") == 2  # one more build, not one per worker
    assert len([p for p in (data_dir / "api").rglob("index-*") if p.is_dir()]) == 1  # the old one removed


def test_killed_worker_is_replaced_and_sigterm_stops_all(served):
    _, _, proc, url = served
    before = worker_pids(proc.pid)
    assert len(before) == 2
    os.kill(before[0], signal.SIGKILL)
    _wait(lambda: len(set(worker_pids(proc.pid)) - set(before)) == 1, 30, "no replacement worker")
    # A fresh worker imports and maps everything again: slow on a loaded CI machine.
    _wait(lambda: len(_tags(url, 30)) == 2, 150, "the replacement never answered")
    workers = worker_pids(proc.pid)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=20)
    _wait(lambda: not any(os.path.exists(f"/proc/{p}") for p in workers), 20, "workers outlived SIGTERM")
    with pytest.raises(httpx.TransportError):
        httpx.get(f"{url}/healthz", timeout=2)


def test_serve_fails_loudly_when_workers_cannot_start(tmp_path):
    """A worker that cannot build its app (here: an unreadable key store) stops the whole server."""
    api_warehouse_with_keys(tmp_path, {"k": ("k", ["hocap"])})
    (tmp_path / "api" / "keys.sqlite3").write_bytes(b"not a database" * 100)
    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match=r"did not start \(exit 1\)"):
        start_server(tmp_path, tmp_path, workers=2, ready_timeout_s=60)
    assert time.monotonic() - t0 < 60  # it exited by itself: no restart loop
    log = (tmp_path / "server-2w.log").read_text()
    assert "could not build the app" in log and "could not start the API" in log
