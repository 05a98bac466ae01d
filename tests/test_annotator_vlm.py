"""The vision-language annotator against a real OpenAI-compatible chat server on loopback.

The server (http.server in a thread) answers POST /v1/chat/completions the way the test asks:
a good answer (times read back from the clip facts it was sent), malformed JSON, answers that
break the schema, HTTP 500, or an answer slower than the timeout. It keeps every request.
"""

from __future__ import annotations

import base64
import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from bench.warehouse_gen import build_sample_warehouse
from openego_assets.annotation import Annotator, AnnotatorError, ClipInput, VideoFrame
from openego_assets.annotation.vlm import ChatAnnotator
from openego_assets.samples.motion import generate_recording
from orchestration.cli.main import app

KEY = "sk-test-0123456789"
MODEL = "tiny-vlm-7b"


class ChatServer:
    """A loopback chat-completions endpoint; `mode` picks its next answers."""

    def __init__(self) -> None:
        self.mode = "good"
        self.fail_for: str | None = None  # answer 500 to requests whose text names this recording
        self.requests: list[dict] = []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args) -> None:  # quiet
                pass

            def do_POST(self) -> None:
                body = self.rfile.read(int(self.headers["Content-Length"]))
                req = json.loads(body)
                outer.requests.append({"path": self.path, "headers": dict(self.headers), "body": req})
                text = req["messages"][1]["content"][0]["text"]
                facts = json.loads(text.split("\n")[1])
                mode = outer.mode
                if outer.fail_for and outer.fail_for in facts["recording_id"]:
                    mode = "500"
                if mode == "500":
                    return self._send(500, b'{"error": "model crashed"}')
                if mode == "slow":
                    time.sleep(3.0)
                t0, t1 = facts["clip"]["t_start"], facts["clip"]["t_end"]
                prims = [
                    {
                        "t_start": t0,
                        "t_end": t0 + 1.0,
                        "actor": "right_hand",
                        "objects": ["Cup"],
                        "label": "pick up  the cup",
                    },
                    {
                        "t_start": t0 + 1.0,
                        "t_end": t1,
                        "actor": "both_hands",
                        "objects": [],
                        "label": "pour water",
                    },
                ]
                if mode == "late":
                    prims[1]["t_end"] = t1 + 5.0
                if mode == "actor":
                    prims[0]["actor"] = "left_foot"
                content = json.dumps({"primitives": prims})
                if mode == "malformed":
                    content = content[:-7]
                answer = {
                    "id": "x",
                    "object": "chat.completion",
                    "model": req["model"],
                    "choices": [{"index": 0, "message": {"role": "assistant", "content": content}}],
                }
                self._send(200, json.dumps(answer).encode())

            def _send(self, status: int, data: bytes) -> None:
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def __enter__(self) -> ChatServer:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=10)


@pytest.fixture
def server():
    with ChatServer() as s:
        yield s


def _clip() -> ClipInput:
    rec = generate_recording("hoi4d", "vlm_0", seed=3, duration_s=4.0, fps=15.0, task="pour water")
    rng = np.random.default_rng(0)
    video = [
        VideoFrame(t, rng.integers(0, 255, (96, 128, 3), dtype=np.uint8)) for t in np.arange(0, 4.0, 0.25)
    ]
    return ClipInput(rec.recording, rec.frames, 0.0, 4.0, existing=rec.primitives, video_frames=video)


def test_good_answer_and_what_was_sent(server):
    clip = _clip()
    ann = ChatAnnotator(server.url, MODEL, KEY, timeout_s=10, max_frames=4)
    assert isinstance(ann, Annotator)
    prims = ann.annotate(clip)
    assert [(p.t_start, p.t_end, str(p.actor), p.objects, p.label) for p in prims] == [
        (0.0, 1.0, "right_hand", ["cup"], "pick up the cup"),
        (1.0, 4.0, "both_hands", [], "pour water"),
    ]
    assert {str(p.origin) for p in prims} == {"derived"} and {p.origin_detail for p in prims} == {
        f"vlm:{MODEL}"
    }
    assert len({p.primitive_id for p in prims}) == 2 and all(p.recording_id == "hoi4d/vlm_0" for p in prims)
    (req,) = server.requests
    assert req["path"] == "/v1/chat/completions"
    assert req["headers"]["Authorization"] == f"Bearer {KEY}"
    body = req["body"]
    assert body["model"] == MODEL and body["response_format"] == {"type": "json_object"}
    parts = body["messages"][1]["content"]
    images = [p["image_url"]["url"] for p in parts if p["type"] == "image_url"]
    assert len(images) == 4  # max_frames of the 16 frames
    for url in images:
        assert url.startswith("data:image/jpeg;base64,")
        img = cv2.imdecode(np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (96, 128, 3)
    facts = json.loads(parts[0]["text"].split("\n")[1])
    assert facts["task"] == "pour water" and facts["clip"] == {"t_start": 0.0, "t_end": 4.0}
    assert [e["label"] for e in facts["existing_labels"]] == [p.label for p in clip.existing]
    assert set(facts["hands"]) == {"left_hand", "right_hand"}
    assert facts["frame_times_s"] == [0.0, 1.25, 2.5, 3.75]


@pytest.mark.parametrize(
    "mode,message",
    [
        ("malformed", "message content is not valid JSON"),
        ("late", "primitives.1.t_end: 9 s is outside the clip [0, 4] s"),
        ("actor", "primitives.0.actor"),
        ("500", "HTTP 500"),
        ("slow", "no complete answer within 0.5 s"),
    ],
)
def test_bad_answers_are_clear_errors(server, mode, message):
    server.mode = mode
    ann = ChatAnnotator(server.url, MODEL, KEY, timeout_s=0.5, max_frames=2, retries=1, backoff_s=0.05)
    t0 = time.monotonic()
    with pytest.raises(AnnotatorError) as e:
        ann.annotate(_clip())
    assert message in str(e.value) and f"{server.url}/chat/completions" in str(e.value)
    retried = mode in ("500", "slow")  # transient: retried once; a bad answer is not asked again
    assert len(server.requests) == (2 if retried else 1)
    assert time.monotonic() - t0 < 5  # bounded: timeout x tries, not the server's 3 s x tries


@pytest.fixture(scope="module")
def warehouse(tmp_path_factory):
    d = tmp_path_factory.mktemp("wh")
    build_sample_warehouse(d, num_recordings=6, duration_s=3.0, fps=10.0, num_videos=3, sources=("hocap",))
    return d


def _annotate(server, data_dir, out, *extra):
    env = {
        "OPENEGO_ANNOTATOR_URL": server.url,
        "OPENEGO_ANNOTATOR_MODEL": MODEL,
        "OPENEGO_ANNOTATOR_API_KEY": KEY,
        "OPENEGO_ANNOTATOR_TIMEOUT_S": "0.5",
    }
    args = [
        "annotate",
        "--source",
        "hocap",
        "--annotator",
        "vlm",
        "--out",
        str(out),
        "--data-dir",
        str(data_dir),
    ]
    return CliRunner().invoke(app, [*args, *extra], env=env)


def test_cli_writes_primitives_of_every_recording(server, warehouse, tmp_path):
    out = tmp_path / "prims.parquet"
    r = _annotate(server, warehouse, out, "--max-frames", "3")
    assert r.exit_code == 0, r.output
    t = pq.read_table(out)
    assert t.num_rows == 12 and len(set(t["recording_id"].to_pylist())) == 6
    assert set(t["origin_detail"].to_pylist()) == {f"vlm:{MODEL}"}
    sent = [
        len([p for p in q["body"]["messages"][1]["content"] if p["type"] == "image_url"])
        for q in server.requests
    ]
    assert sorted(sent) == [0, 0, 0, 3, 3, 3]  # frames of the three recordings with a video
    assert KEY not in r.output


@pytest.mark.parametrize("mode", ["malformed", "late", "500", "slow"])
def test_cli_writes_nothing_when_a_clip_fails(server, warehouse, tmp_path, mode):
    server.mode = mode
    out = tmp_path / "prims.parquet"
    r = _annotate(server, warehouse, out)
    assert r.exit_code == 1 and "nothing written" in r.output
    assert not out.exists() and list(tmp_path.iterdir()) == []  # no temp file left either


def test_cli_keep_going_quarantines_failures(server, warehouse, tmp_path):
    server.fail_for = "rec_002"
    out = tmp_path / "prims.parquet"
    r = _annotate(server, warehouse, out, "--keep-going")
    assert r.exit_code == 0, r.output
    assert "quarantined 1 recordings" in r.output and "hocap/rec_002: " in r.output and "HTTP 500" in r.output
    rids = set(pq.read_table(out)["recording_id"].to_pylist())
    assert len(rids) == 5 and "hocap/rec_002" not in rids


def test_cli_without_endpoint_settings_fails_loudly(warehouse, tmp_path):
    args = [
        "annotate",
        "--source",
        "hocap",
        "--annotator",
        "vlm",
        "--out",
        str(tmp_path / "x.parquet"),
        "--data-dir",
        str(warehouse),
    ]
    r = CliRunner().invoke(app, args, env={"OPENEGO_ANNOTATOR_URL": None, "OPENEGO_ANNOTATOR_MODEL": None})
    assert r.exit_code == 2 and "OPENEGO_ANNOTATOR_URL" in r.output
    assert not (tmp_path / "x.parquet").exists()
    r = CliRunner().invoke(app, args[:3] + args[5:])  # no --annotator: it must be chosen
    assert r.exit_code == 2 and "--annotator" in r.output
