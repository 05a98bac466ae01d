"""A real `dagster dev` on loopback for tests, and the GraphQL calls the UI makes to it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from bench.server import free_port


def graphql(port: int, query: str, variables: dict | None = None) -> dict:
    """The `data` of a GraphQL answer; an answer with `errors` fails the test."""
    req = urllib.request.Request(
        f"http://127.0.0.1:{port}/graphql",
        data=json.dumps({"query": query, "variables": variables or {}}).encode(),
        headers={"Content-Type": "application/json"},
    )
    with urllib.request.urlopen(req, timeout=30) as r:
        body = json.loads(r.read())
    assert "errors" not in body, body["errors"]
    return body["data"]


_LOCATIONS = "{ workspaceOrError { ... on Workspace { locationEntries { loadStatus } } } }"


@contextmanager
def running_dagster_dev(
    data_dir: Path, dagster_home: Path, log: Path | None = None, start_timeout_s: float = 180
) -> Iterator[int]:
    """`dagster dev -m orchestration.definitions` (webserver and daemon) for `data_dir`; yields its
    port once its code location is loaded, and stops it with all its children afterwards."""
    port = free_port()
    env = os.environ | {"DAGSTER_HOME": str(dagster_home), "OPENEGO_DATA_DIR": str(data_dir)}
    dagster = str(Path(sys.executable).parent / "dagster")
    out = log.open("wb") if log is not None else subprocess.DEVNULL
    # Its own process group (like `set -m`): dagster dev then stops on SIGTERM with all its children.
    proc = subprocess.Popen(
        [dagster, "dev", "-m", "orchestration.definitions", "-h", "127.0.0.1", "-p", str(port)],
        env=env,
        stdout=out,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        deadline = time.time() + start_timeout_s
        while True:
            assert proc.poll() is None, "dagster dev exited"
            try:
                entries = graphql(port, _LOCATIONS)["workspaceOrError"]["locationEntries"]
                if entries and all(e["loadStatus"] == "LOADED" for e in entries):
                    break
            except OSError:
                pass
            assert time.time() < deadline, f"dagster dev did not load its code within {start_timeout_s:.0f} s"
            time.sleep(2)
        yield port
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        if log is not None:
            out.close()  # type: ignore[union-attr]
