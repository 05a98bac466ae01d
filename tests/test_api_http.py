"""The HTTP layer under attack (issue 15, F3/F7/F8/F9/F10), on loopback, bounded in count and time."""

from __future__ import annotations

import logging
import socket
import threading
import time

import httpx
import pytest
from live_server import LiveServer

from api.keys import KeyStore
from api.main import create_app
from api.settings import ApiSettings
from bench.warehouse_gen import build_api_warehouse
from openego_assets.licenses import LICENSES


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    data_dir = tmp_path_factory.mktemp("api_http")
    build_api_warehouse(data_dir)
    key = KeyStore.for_data_dir(data_dir).create("h", ["hocap"], LICENSES)[0]
    settings = ApiSettings(data_dir=data_dir, header_timeout_s=1.0, max_connections=40, rate_per_s=0)
    app = create_app(settings)
    with LiveServer(app) as s:
        yield {"url": s.url, "port": s.port, "key": key, "app": app}


def _raw(port: int, data: bytes, timeout: float = 10.0) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as sock:
        try:
            sock.sendall(data)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the server answered and closed before reading it all: read what it said
        out = b""
        try:
            while chunk := sock.recv(65536):
                out += chunk
                if b"\r\n\r\n" in out and b"connection: close" not in out.lower():
                    head, _, body = out.partition(b"\r\n\r\n")
                    n = [ln for ln in head.split(b"\r\n") if ln.lower().startswith(b"content-length")]
                    if n and len(body) >= int(n[0].split(b":")[1]):
                        break
        except (ConnectionResetError, TimeoutError):
            pass
        return out


def test_unknown_parameter_without_a_key_is_401_and_echoes_nothing(srv):
    many = "&".join(f"p{i}=1" for i in range(3000))
    r = httpx.get(f"{srv['url']}/v1/clips?{many}")
    assert r.status_code == 401 and "p1" not in r.text and len(r.content) < 200
    # With a key: a 422 naming one parameter only, whatever was sent.
    r = httpx.get(f"{srv['url']}/v1/clips?{many}", headers={"X-API-Key": srv["key"]})
    assert r.status_code == 422 and len(r.json()["detail"]) == 1 and len(r.content) < 1000
    # Bad values too are checked after the key.
    assert httpx.get(f"{srv['url']}/v1/clips?limit=0&bogus=1").status_code == 401


def test_a_parameter_given_twice_is_422_not_the_last_one_silently(srv):
    # Schemathesis found ?task=a&task=b&task=c accepted (FastAPI keeps the last value).
    key = {"X-API-Key": srv["key"]}
    r = httpx.get(f"{srv['url']}/v1/clips?task=a&task=b&limit=1", headers=key)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "task"]
    assert httpx.get(f"{srv['url']}/v1/clips?task=a&limit=1", headers=key).status_code == 200
    assert httpx.get(f"{srv['url']}/v1/clips?task=a&task=b").status_code == 401  # the key first
    many = "&".join(["source=hocap"] * 5000)
    t0 = time.monotonic()
    assert httpx.get(f"{srv['url']}/v1/clips?{many}", headers=key).status_code == 422
    assert time.monotonic() - t0 < 5


def test_no_host_reflection_in_redirects(srv):
    r = _raw(
        srv["port"], b"GET /v1/clips/?limit=1 HTTP/1.1\r\nHost: evil.example\r\nConnection: close\r\n\r\n"
    )
    assert r.startswith(b"HTTP/1.1 404") and b"evil.example" not in r and b"location" not in r.lower()


def test_access_log_has_key_id_route_status_duration_never_the_key(srv, caplog):
    store = srv["app"].state.service.keys
    key_id = next(k.key_id for k in store.list() if k.name == "h")
    with caplog.at_level(logging.INFO, logger="openego.api.access"):
        httpx.get(f"{srv['url']}/v1/clips?text=cup&limit=2", headers={"X-API-Key": srv["key"]})
        httpx.get(f"{srv['url']}/v1/clips", headers={"X-API-Key": "oek_wrong"})
        time.sleep(0.2)
    lines = [r.getMessage() for r in caplog.records if r.name == "openego.api.access"]
    assert any(f"key={key_id} GET /v1/clips 200 " in ln and ln.endswith("ms") for ln in lines), lines
    assert any("key=- GET /v1/clips 401 " in ln for ln in lines), lines
    assert not any(srv["key"] in ln or "oek_wrong" in ln or "cup" in ln for ln in lines)


def test_docs_are_local_and_answers_not_cached(srv):
    r = httpx.get(f"{srv['url']}/docs")
    assert r.status_code == 200 and "cdn." not in r.text and "https://" not in r.text
    # swagger-ui-bundle is a dependency: the real Swagger UI, its script served by this server.
    assert "/docs-assets/swagger-ui-bundle.js" in r.text
    js = httpx.get(f"{srv['url']}/docs-assets/swagger-ui-bundle.js")
    assert js.status_code == 200 and "SwaggerUIBundle" in js.text
    r = httpx.get(f"{srv['url']}/v1/sources", headers={"X-API-Key": srv["key"]})
    assert r.headers["cache-control"] == "no-store" and "X-API-Key" in r.headers["vary"]
    assert "server" not in r.headers


def test_header_flood_is_refused_fast_and_healthz_stays_up(srv):
    t0 = time.monotonic()
    big = b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Junk: " + b"a" * 2_000_000 + b"\r\n\r\n"
    got: list[bytes] = []
    th = threading.Thread(target=lambda: got.append(_raw(srv["port"], big)))
    th.start()
    assert httpx.get(f"{srv['url']}/healthz", timeout=5).status_code == 200
    th.join(timeout=20)
    assert got and time.monotonic() - t0 < 10
    # Refused with a 400; or, when the client was still sending as the server closed after its
    # 400, the kernel turns the close into a reset that can discard the 400 (seen once under CI
    # load): refused all the same, and fast.
    assert got[0].startswith(b"HTTP/1.1 400") or got[0] == b"", got[0][:80]
    # Many small header lines: 431.
    many = b"".join(b"X-%d: 1\r\n" % i for i in range(500))
    r = _raw(srv["port"], b"GET /healthz HTTP/1.1\r\nHost: x\r\n" + many + b"Connection: close\r\n\r\n")
    assert r.startswith(b"HTTP/1.1 431")


def test_slowloris_connections_are_closed_after_the_head_deadline(srv):
    """30 connections sending a head that never ends, and 5 that send nothing: all closed by the
    server within a few seconds (header_timeout_s = 1 here); a complete request still works."""
    socks = []
    try:
        for i in range(35):
            s = socket.create_connection(("127.0.0.1", srv["port"]), timeout=10)
            if i < 30:
                s.sendall(b"GET /v1/clips HTTP/1.1\r\nHost: x\r\nX-Partial: ")
            socks.append(s)
        t0 = time.monotonic()
        for s in socks[:30]:
            s.sendall(b"a")  # keep trickling: the deadline counts from the head's first byte
        closed = 0
        for s in socks:
            s.settimeout(max(0.1, 8 - (time.monotonic() - t0)))
            try:
                closed += s.recv(10) == b""
            except ConnectionResetError:
                closed += 1
            except TimeoutError:
                pass  # still open: counted as a failure below
        assert closed == 35 and time.monotonic() - t0 < 8
        assert httpx.get(f"{srv['url']}/healthz", timeout=5).status_code == 200
    finally:
        for s in socks:
            s.close()


def test_slow_head_after_a_completed_request_is_closed_too(srv):
    with socket.create_connection(("127.0.0.1", srv["port"]), timeout=10) as s:
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        time.sleep(0.3)
        assert s.recv(65536).startswith(b"HTTP/1.1 200")
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Slow: ")
        t0 = time.monotonic()
        s.settimeout(8)
        data = b""
        try:
            while chunk := s.recv(65536):
                data += chunk
        except (ConnectionResetError, TimeoutError):
            pass
        assert time.monotonic() - t0 < 8 and b"HTTP/1.1 200" not in data


def test_connection_limit_answers_503_beyond_it(srv):
    socks = [socket.create_connection(("127.0.0.1", srv["port"]), timeout=10) for _ in range(40)]
    try:
        time.sleep(0.3)
        r = httpx.get(f"{srv['url']}/healthz", timeout=5)
        assert r.status_code == 503
    finally:
        for s in socks:
            s.close()
    time.sleep(0.3)
    assert httpx.get(f"{srv['url']}/healthz", timeout=5).status_code == 200


def test_docs_serve_swagger_ui_from_a_local_folder(tmp_path, srv):
    assets = tmp_path / "swagger"
    assets.mkdir()
    (assets / "swagger-ui-bundle.js").write_text("/* local bundle */")
    (assets / "swagger-ui.css").write_text("/* local css */")
    data_dir = srv["app"].state.service.settings.data_dir
    app = create_app(ApiSettings(data_dir=data_dir, docs_assets_dir=assets))
    with LiveServer(app) as s:
        page = httpx.get(f"{s.url}/docs").text
        assert (
            "/docs-assets/swagger-ui-bundle.js" in page and "http://" not in page and "https://" not in page
        )
        assert httpx.get(f"{s.url}/docs-assets/swagger-ui-bundle.js").text == "/* local bundle */"


def test_two_key_headers_are_refused(srv):
    r = _raw(
        srv["port"],
        b"GET /v1/sources HTTP/1.1\r\nHost: x\r\nX-API-Key: "
        + srv["key"].encode()
        + b"\r\nX-API-Key: oek_other\r\nConnection: close\r\n\r\n",
    )
    assert r.startswith(b"HTTP/1.1 401")
