"""The clip viewer: the page at /viewer (static files, no build step, no network) and the keyed,
gated endpoints it draws from (a clip's view, its frames with the skeleton drawn, its trajectories).

The page itself holds no data and needs no key; everything it shows comes from /v1 routes with the
caller's `X-API-Key`, gated like /v1/clips and /v1/clips/{id}/joints (a clip of a source the key may
not see is a 404, the same answer as an unknown id).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import orjson
from fastapi import APIRouter, HTTPException, Query
from fastapi import Path as PathParam
from fastapi.responses import Response

from api.clip_ids import encode_clip_id
from api.deps import AccessDep, ServiceDep
from api.index import ClipRow, check_deadline
from api.service import Service
from api.work import run_work
from openego_assets.render import clip_data, trajectories
from openego_assets.render import overlay as drawing

router = APIRouter(tags=["viewer"])

STATIC = Path(__file__).resolve().parent.parent / "static" / "viewer"
_PAGES = {"viewer.js": "text/javascript", "viewer.css": "text/css"}
# Nothing but this origin: no CDN, no inline script or style, no framing.
CSP = (
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:; "
    "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
)
_PAGE_HEADERS = {
    "Content-Security-Policy": CSP,
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-cache",
}
_IMAGE_TYPES = {"jpg": "image/jpeg", "png": "image/png"}
_NOT_VISIBLE: dict[int | str, dict[str, Any]] = {
    404: {"description": "no such clip (or frame) among the sources this key may see"}
}


def _image_responses(media_type: str) -> dict[int | str, dict[str, Any]]:
    return {200: {"content": {media_type: {}}, "description": "the picture"}, **_NOT_VISIBLE}


def _header(text: str) -> str:
    """A header value: ASCII (headers are latin-1), one line, bounded."""
    return " ".join(text.encode("ascii", "replace").decode("ascii").split())[:300]


def _static(name: str, media_type: str) -> Response:
    return Response((STATIC / name).read_bytes(), media_type=media_type, headers=_PAGE_HEADERS)


@router.get("/viewer", include_in_schema=False)
async def viewer_page() -> Response:
    return _static("index.html", "text/html; charset=utf-8")


@router.get("/viewer/{name}", include_in_schema=False)
async def viewer_file(name: str) -> Response:
    if name not in _PAGES:
        raise HTTPException(404, "not found")
    return _static(name, _PAGES[name])


def _visible_clip(service: Service, access, clip_id: str) -> ClipRow:
    clip = service.index.clip(clip_id, sorted(access.visible))
    if clip is None:
        raise HTTPException(404, "unknown clip")
    return clip


def _clip_frames(service: Service, clip: ClipRow) -> list[drawing.Frame]:
    return clip_data.frames_of(service.frames.read(clip.source, clip.recording_id, clip.t_start, clip.t_end))


def _recording(service: Service, clip: ClipRow) -> drawing.RecordingView:
    row = clip_data.recording_row(service.data_dir, clip.source, clip.recording_id)
    if row is None:  # the index and the warehouse disagree until the next rebuild
        raise HTTPException(404, "the clip's recording is not in the warehouse (any more)")
    return drawing.RecordingView.from_row(row)


def view_body(service: Service, clip: ClipRow, deadline: float | None = None) -> dict[str, Any]:
    """What the viewer shows of a clip besides pixels: the clip, its recording's camera and video,
    the frame times, the recording's primitive timeline (with scores where they exist)."""
    rec_row = clip_data.recording_row(service.data_dir, clip.source, clip.recording_id) or {}
    rec = drawing.RecordingView.from_row({"recording_id": clip.recording_id, **rec_row})
    t_s = service.frames.read(clip.source, clip.recording_id, clip.t_start, clip.t_end)["t_s"].to_pylist()
    check_deadline(deadline)
    prims = clip_data.recording_primitives(service.data_dir, clip.source, clip.recording_id)
    scores = clip_data.primitive_scores(service.data_dir, clip.source, clip.recording_id)
    timeline = [
        {
            "clip_id": encode_clip_id(p["primitive_id"]),
            "label": p["label"],
            "actor": p["actor"],
            "t_start": p["t_start"],
            "t_end": p["t_end"],
            "current": p["primitive_id"] == clip.primitive_id,
            "scores": scores.get(p["primitive_id"], {}),
        }
        for p in prims
    ]
    base = f"/v1/clips/{clip.clip_id}"
    return {
        "clip": {
            "clip_id": clip.clip_id,
            "recording_id": clip.recording_id,
            "source": clip.source,
            "task": clip.task,
            "actor": clip.actor,
            "label": clip.label,
            "objects": list(clip.objects),
            "t_start": clip.t_start,
            "t_end": clip.t_end,
        },
        "recording": {
            "recording_id": clip.recording_id,
            "width": rec.size[0],
            "height": rec.size[1],
            "fps": rec_row.get("fps"),
            "duration_s": rec_row.get("duration_s"),
            "camera": rec.camera,
            "has_video": bool(rec.video_uri) and Path(rec.video_uri or "").is_file(),
        },
        "frames": {"count": len(t_s), "t_s": t_s},
        "timeline": timeline,
        "links": {
            "frame": base + "/frames/{k}.jpg",
            "trajectories": base + "/trajectories.png",
            "joints_arrow": base + "/joints?format=arrow",
            "joints_parquet": base + "/joints?format=parquet",
        },
    }


@router.get(
    "/v1/clips/{clip_id}/view",
    summary="what the viewer shows of a clip: recording, camera, frame times, primitive timeline",
    responses={200: {"content": {"application/json": {"schema": {"type": "object"}}}}, **_NOT_VISIBLE},
)
async def clip_view(
    service: ServiceDep, access: AccessDep, clip_id: Annotated[str, PathParam(max_length=1000)]
) -> Response:
    clip = _visible_clip(service, access, clip_id)
    body = await run_work(service, access.principal, lambda deadline: view_body(service, clip, deadline))
    return Response(orjson.dumps(body), media_type="application/json")


async def _frame(service: Service, access, clip_id: str, k: int, overlay_on: bool, ext: str) -> Response:
    clip = _visible_clip(service, access, clip_id)

    def work(deadline: float) -> Response:
        table = service.frames.read(clip.source, clip.recording_id, clip.t_start, clip.t_end)
        if not 0 <= k < table.num_rows:
            raise HTTPException(404, f"the clip has {table.num_rows} frames; no frame {k}")
        rec = _recording(service, clip)
        check_deadline(deadline)
        drawn = drawing.render_frame(rec, clip_data.frame_at(table, k), overlay=overlay_on)
        headers = {
            "X-OpenEgo-Background": _header(drawn.background),
            "X-OpenEgo-Notes": _header("; ".join(drawn.notes)),
            "X-OpenEgo-Camera": rec.camera or "none",
            "Cache-Control": "private, max-age=300",
        }
        return Response(drawing.encode_image(drawn.image, ext), media_type=_IMAGE_TYPES[ext], headers=headers)

    return await run_work(service, access.principal, work)


_FRAME_DOC = (
    "Frame `k` (0-based, of the clip's frames) of the recording's video at that frame's time, with "
    "both hands' joints projected through the recording's camera model (pinhole K, or HOT3D's "
    "fisheye) when `overlay`: left bones green, right bones magenta, joints the source marks "
    "invisible as grey rings. Without a video, a blank canvas of the image size "
    "(`X-OpenEgo-Background` says why)."
)


@router.get("/v1/clips/{clip_id}/frames/{k}.jpg", summary="a frame with the skeleton drawn (JPEG)",
            description=_FRAME_DOC, response_class=Response,
            responses=_image_responses("image/jpeg"))  # fmt: skip
async def clip_frame_jpg(
    service: ServiceDep,
    access: AccessDep,
    clip_id: Annotated[str, PathParam(max_length=1000)],
    k: Annotated[int, PathParam(ge=0, le=10**7)],
    overlay: Annotated[bool, Query(description="draw the joints")] = True,
) -> Response:
    return await _frame(service, access, clip_id, k, overlay, "jpg")


@router.get("/v1/clips/{clip_id}/frames/{k}.png", summary="a frame with the skeleton drawn (PNG)",
            description=_FRAME_DOC, response_class=Response,
            responses=_image_responses("image/png"))  # fmt: skip
async def clip_frame_png(
    service: ServiceDep,
    access: AccessDep,
    clip_id: Annotated[str, PathParam(max_length=1000)],
    k: Annotated[int, PathParam(ge=0, le=10**7)],
    overlay: Annotated[bool, Query(description="draw the joints")] = True,
) -> Response:
    return await _frame(service, access, clip_id, k, overlay, "png")


@router.get("/v1/clips/{clip_id}/trajectories.png", summary="wrist and fingertip trajectories (PNG)",
            response_class=Response, responses=_image_responses("image/png"))  # fmt: skip
async def clip_trajectories(
    service: ServiceDep,
    access: AccessDep,
    clip_id: Annotated[str, PathParam(max_length=1000)],
    size: Annotated[Literal["small", "large"], Query()] = "small",
) -> Response:
    clip = _visible_clip(service, access, clip_id)
    w, h = (640, 420) if size == "small" else (1100, 700)

    def work(deadline: float) -> Response:
        frames = _clip_frames(service, clip)
        check_deadline(deadline)
        png = trajectories.trajectories_png(
            frames, f"{clip.recording_id}: {clip.label}", width_px=w, height_px=h
        )
        return Response(png, media_type="image/png", headers={"Cache-Control": "private, max-age=300"})

    return await run_work(service, access.principal, work)
