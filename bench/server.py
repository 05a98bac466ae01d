"""`openego serve` in a subprocess on a free port, for the benchmarks and the tests that need a real one."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parent.parent


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def start_server(
    data_dir: Path,
    work: Path,
    *,
    workers: int = 1,
    env: dict[str, str] | None = None,
    ready_timeout_s: float = 120.0,
) -> tuple[subprocess.Popen, str]:
    """`openego serve` (no rate limit unless `env` sets one) in a subprocess, once /healthz
    answers; its access log in work/server.log (server-<workers>w.log with several workers).
    Raises (after killing it) if it exits or does not answer within `ready_timeout_s`."""
    port = free_port()
    log_name = "server.log" if workers == 1 else f"server-{workers}w.log"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "orchestration.cli",
            "serve",
            "--data-dir",
            str(data_dir),
            "--port",
            str(port),
            "--workers",
            str(workers),
        ],
        cwd=REPO,
        env={**os.environ, "OPENEGO_API_RATE_PER_S": "0", **(env or {})},
        stderr=(work / log_name).open("wb"),  # the access log: one line a request
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + ready_timeout_s
    while True:
        try:
            if httpx.get(f"{url}/healthz").status_code == 200:
                return proc, url
        except httpx.TransportError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            stop_server(proc)
            raise RuntimeError(f"openego serve did not start (exit {proc.returncode}); see {work / log_name}")
        time.sleep(0.2)


def stop_server(proc: subprocess.Popen, timeout_s: float = 20.0) -> None:
    """SIGTERM, then SIGKILL if it has not exited within `timeout_s`."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout_s)


def worker_pids(parent_pid: int) -> list[int]:
    """The pids of the server's worker processes (children running multiprocessing's spawn)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == parent_pid and b"spawn_main" in cmd:
            pids.append(int(d.name))
    return sorted(pids)
