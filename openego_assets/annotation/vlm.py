"""A vision-language annotator: a user-configured OpenAI-compatible chat endpoint labels a clip.

`ChatAnnotator` sends a few frames of the clip (JPEG, base64 `image_url` parts) and a text part
(task, clip span, existing labels, a per-hand wrist summary) to POST {base_url}/chat/completions
with `response_format` JSON, and accepts only a strict JSON answer
`{"primitives": [{"t_start", "t_end", "actor", "objects", "label"}]}` inside the clip. Nothing
is downloaded: the model runs wherever the endpoint is. Any failure (HTTP status, timeout,
invalid JSON, a schema violation) raises `AnnotatorError` naming the endpoint and the reason.
The prompt and the answer schema are documented in docs/annotators.md.
"""

from __future__ import annotations

import json
import math
import time
from base64 import b64encode
from typing import Annotated, Any, Literal

import cv2
import httpx
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, SecretStr, ValidationError

from openego_assets.annotation.base import AnnotatorError, ClipInput, VideoFrame
from schemas.records import Primitive
from schemas.sources import ACTORS, Origin

MAX_ANSWER_BYTES = 4 * 1024 * 1024  # an answer beyond this is refused, not read on
MAX_PRIMITIVES = 200  # per clip
TIME_SLACK_S = 1e-3  # rounding of times in the answer's text
_RETRY_STATUS = {429, 500, 502, 503, 504}

SYSTEM_PROMPT = (
    "You annotate egocentric videos of hands manipulating objects. Given frames of one clip and "
    "facts about it, list the atomic hand actions (primitives) you see, in time order. Answer with "
    "one JSON object only, no prose: "
    '{"primitives": [{"t_start": <seconds>, "t_end": <seconds>, "actor": "left_hand" | '
    '"right_hand" | "both_hands" | "person", "objects": [<object name>, ...], "label": '
    '"<short lower-case verb phrase, e.g. pick up the cup>"}]}. Times are seconds from the '
    "recording's start and must lie inside the clip's span. Use an empty list when nothing happens."
)


class AnswerPrimitive(BaseModel):
    """One primitive of the endpoint's answer (strict: no other fields)."""

    model_config = ConfigDict(extra="forbid", strict=False)

    t_start: Annotated[float, Field(allow_inf_nan=False)]
    t_end: Annotated[float, Field(allow_inf_nan=False)]
    actor: Literal["left_hand", "right_hand", "both_hands", "person"]
    objects: list[Annotated[str, Field(min_length=1, max_length=100)]] = Field(default_factory=list)
    label: Annotated[str, Field(min_length=1, max_length=300)]


class Answer(BaseModel):
    """The whole answer: `{"primitives": [...]}`."""

    model_config = ConfigDict(extra="forbid")

    primitives: list[AnswerPrimitive] = Field(max_length=MAX_PRIMITIVES)


assert set(ACTORS) == set(AnswerPrimitive.model_fields["actor"].annotation.__args__)  # type: ignore[union-attr]


def sample_frames(frames: list[VideoFrame], max_frames: int) -> list[VideoFrame]:
    """At most `max_frames` frames, evenly spaced in the list (first and last kept)."""
    if len(frames) <= max_frames:
        return list(frames)
    if max_frames == 1:
        return [frames[len(frames) // 2]]
    idx = np.linspace(0, len(frames) - 1, max_frames).round().astype(int)
    return [frames[i] for i in idx]


def jpeg_data_url(rgb: np.ndarray, *, max_side: int = 512, quality: int = 85) -> str:
    """A base64 JPEG data URL of an (H, W, 3) uint8 RGB frame, its longer side at most `max_side`."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise AnnotatorError(f"video frame is not (H, W, 3) uint8 RGB: shape {rgb.shape}, {rgb.dtype}")
    h, w = rgb.shape[:2]
    scale = max_side / max(h, w)
    if scale < 1:
        rgb = cv2.resize(
            rgb, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA
        )
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise AnnotatorError("could not encode a video frame as JPEG")
    return "data:image/jpeg;base64," + b64encode(buf.tobytes()).decode()


def wrist_summary(clip: ClipInput) -> dict[str, Any]:
    """Per hand: how often the wrist is seen, where it is on average, and how far it moves
    (camera frame, metres; None where the wrist is never seen)."""
    out: dict[str, Any] = {}
    for hand in ("left", "right"):
        vis = getattr(clip.frames, f"{hand}_visible")[:, 0]
        pos = getattr(clip.frames, f"{hand}_joints")[:, 0][vis].astype(np.float64)
        seen = float(vis.mean()) if len(vis) else 0.0
        if len(pos) == 0:
            out[f"{hand}_hand"] = {
                "visible_fraction": round(seen, 3),
                "mean_wrist_m": None,
                "path_length_m": None,
            }
            continue
        path = float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum()) if len(pos) > 1 else 0.0
        out[f"{hand}_hand"] = {
            "visible_fraction": round(seen, 3),
            "mean_wrist_m": [round(float(v), 3) for v in pos.mean(axis=0)],
            "path_length_m": round(path, 3),
        }
    return out


def clip_facts(clip: ClipInput, frames: list[VideoFrame]) -> dict[str, Any]:
    """The text part's facts: what the endpoint learns about the clip besides the images."""
    return {
        "recording_id": clip.recording.recording_id,
        "task": clip.recording.task,
        "clip": {"t_start": round(clip.t_start, 3), "t_end": round(clip.t_end, 3)},
        "frame_times_s": [round(f.t_s, 3) for f in frames],
        "existing_labels": [
            {
                "t_start": round(p.t_start, 3),
                "t_end": round(p.t_end, 3),
                "actor": str(p.actor),
                "objects": list(p.objects),
                "label": p.label,
            }
            for p in clip.existing
        ],
        "objects_tracked": sorted({o.name for o in clip.objects}),
        "hands": wrist_summary(clip),
        "coordinates": "camera frame (OpenCV: x right, y down, z forward), metres",
    }


class ChatAnnotator:
    """Primitives from an OpenAI-compatible chat endpoint (`POST {base_url}/chat/completions`)."""

    def __init__(
        self,
        base_url: str,
        model: str,
        api_key: str | SecretStr | None = None,
        timeout_s: float = 60.0,
        max_frames: int = 8,
        *,
        retries: int = 2,
        backoff_s: float = 0.5,
        max_side: int = 512,
        transport: httpx.BaseTransport | None = None,
    ):
        if not base_url.startswith(("http://", "https://")):
            raise ValueError(f"annotator URL {base_url!r} is not http(s)://...")
        if not model:
            raise ValueError("annotator model is empty")
        if timeout_s <= 0 or max_frames < 1 or retries < 0:
            raise ValueError("timeout_s must be > 0, max_frames >= 1, retries >= 0")
        self.endpoint = base_url.rstrip("/") + "/chat/completions"
        self.model = model
        self.name = f"vlm:{model}"
        self._key = api_key.get_secret_value() if isinstance(api_key, SecretStr) else api_key
        self.timeout_s = timeout_s
        self.max_frames = max_frames
        self.retries = retries
        self.backoff_s = backoff_s
        self.max_side = max_side
        self._transport = transport

    # --- the request ------------------------------------------------------------------------

    def request_body(self, clip: ClipInput) -> dict[str, Any]:
        """The JSON body POSTed for a clip (also what docs/annotators.md shows)."""
        inside = [f for f in clip.video_frames if clip.t_start <= f.t_s <= clip.t_end]
        frames = sample_frames(inside, self.max_frames)
        text = (
            "Clip facts (JSON):\n"
            + json.dumps(clip_facts(clip, frames), ensure_ascii=False)
            + f"\nThe {len(frames)} images are frames of this clip at frame_times_s, in order. "
            "List its primitives as instructed."
        )
        content: list[dict[str, Any]] = [{"type": "text", "text": text}]
        content += [
            {"type": "image_url", "image_url": {"url": jpeg_data_url(f.rgb, max_side=self.max_side)}}
            for f in frames
        ]
        return {
            "model": self.model,
            "messages": [
                {"role": "system", "content": SYSTEM_PROMPT},
                {"role": "user", "content": content},
            ],
            "response_format": {"type": "json_object"},
            "temperature": 0,
        }

    def _post(self, body: dict[str, Any]) -> bytes:
        """The answer's bytes; retries (bounded) on timeouts, lost connections, 429 and 5xx."""
        headers = {"Content-Type": "application/json"}
        if self._key:
            headers["Authorization"] = f"Bearer {self._key}"
        payload = json.dumps(body).encode()
        last = ""
        for attempt in range(self.retries + 1):
            if attempt:
                time.sleep(self.backoff_s * 2 ** (attempt - 1))
            try:
                status, data = self._post_once(payload, headers)
            except (httpx.TimeoutException, TimeoutError):
                last = f"no complete answer within {self.timeout_s:g} s"
                continue
            except httpx.TransportError as e:
                last = f"connection failed ({type(e).__name__}: {e})"
                continue
            if status == 200:
                return data
            last = f"HTTP {status}: {data[:200].decode('utf-8', 'replace')}"
            if status not in _RETRY_STATUS:
                break  # the same request would get the same answer
        tries = f" after {self.retries + 1} tries" if self.retries else ""
        raise AnnotatorError(f"{self.endpoint}: {last}{tries}")

    def _post_once(self, payload: bytes, headers: dict[str, str]) -> tuple[int, bytes]:
        # httpx's timeouts bound each read; the deadline bounds the whole answer (a server
        # trickling bytes cannot hold us), and the size cap bounds memory.
        deadline = time.monotonic() + self.timeout_s
        with httpx.Client(timeout=self.timeout_s, transport=self._transport, trust_env=False) as http:
            with http.stream("POST", self.endpoint, content=payload, headers=headers) as r:
                chunks, size = [], 0
                for chunk in r.iter_bytes():
                    size += len(chunk)
                    if size > MAX_ANSWER_BYTES:
                        raise AnnotatorError(f"{self.endpoint}: answer larger than {MAX_ANSWER_BYTES} bytes")
                    if time.monotonic() > deadline:
                        raise TimeoutError
                    chunks.append(chunk)
                return r.status_code, b"".join(chunks)

    # --- the answer -------------------------------------------------------------------------

    def parse_answer(self, data: bytes, clip: ClipInput) -> list[Primitive]:
        """Primitives from the endpoint's raw answer, or AnnotatorError saying what is wrong."""
        where = self.endpoint
        try:
            outer = json.loads(data)
        except ValueError as e:
            raise AnnotatorError(f"{where}: the answer is not JSON ({e})") from None
        try:
            content = outer["choices"][0]["message"]["content"]
        except (KeyError, IndexError, TypeError):
            raise AnnotatorError(f"{where}: the answer has no choices[0].message.content") from None
        if not isinstance(content, str):
            raise AnnotatorError(f"{where}: choices[0].message.content is not a string")
        try:
            raw = json.loads(content)
        except ValueError as e:
            raise AnnotatorError(f"{where}: the message content is not valid JSON ({e})") from None
        try:
            answer = Answer.model_validate(raw)
        except ValidationError as e:
            err = e.errors()[0]
            loc = ".".join(str(p) for p in err["loc"]) or "(answer)"
            raise AnnotatorError(f"{where}: answer field {loc}: {err['msg']}") from None
        rid = clip.recording.recording_id
        out = []
        for i, p in enumerate(answer.primitives):
            for name in ("t_start", "t_end"):
                t = getattr(p, name)
                if not clip.t_start - TIME_SLACK_S <= t <= clip.t_end + TIME_SLACK_S:
                    raise AnnotatorError(
                        f"{where}: answer field primitives.{i}.{name}: {t:g} s is outside the clip "
                        f"[{clip.t_start:g}, {clip.t_end:g}] s"
                    )
            if p.t_end < p.t_start:
                raise AnnotatorError(
                    f"{where}: answer field primitives.{i}.t_end: {p.t_end:g} s is before t_start {p.t_start:g} s"
                )
            t0, t1 = (
                min(max(p.t_start, clip.t_start), clip.t_end),
                min(max(p.t_end, clip.t_start), clip.t_end),
            )
            out.append(
                Primitive(
                    primitive_id=f"{rid}#vlm{math.floor(clip.t_start * 1000)}-{i}",
                    recording_id=rid,
                    t_start=t0,
                    t_end=t1,
                    actor=p.actor,
                    objects=[o.strip().lower() for o in p.objects],
                    label=" ".join(p.label.split()),
                    origin=Origin.DERIVED,
                    origin_detail=self.name,
                )
            )
        return out

    def annotate(self, clip: ClipInput) -> list[Primitive]:
        if not clip.t_end >= clip.t_start:
            raise AnnotatorError(f"{clip.recording.recording_id}: clip ends before it starts")
        return self.parse_answer(self._post(self.request_body(clip)), clip)
