"""Rerun recordings (.rrd) of exported episodes: camera, video frames, both hands, primitives, licenses.

Layout of one file (timeline "time": seconds of the recording's own clock):

    /licenses                               TextDocument (static): LICENSES.md of the included sources
    /<episodes>/<id>/info                   TextDocument (static): recording, task, camera notes
    /<episodes>/<id>/camera                 Transform3D (static, identity) + ViewCoordinates RDF
    /<episodes>/<id>/camera/image           Pinhole (static) + EncodedImage (JPEG, `image_fps` per s)
    /<episodes>/<id>/camera/image/<hand>    Points2D: fisheye projections (fisheye cameras only)
    /<episodes>/<id>/camera/<hand>/joints   Points3D: the visible joints, keypoint id = joint index
    /<episodes>/<id>/camera/<hand>/bones    LineStrips3D: bones whose both ends are visible
    /<episodes>/<id>/camera/<hand>/visible  Scalars: how many of the 21 joints are visible
    /<episodes>/<id>/primitives             TextLog at each primitive's start

`<episodes>` is `clips` or `recordings`, `<id>` the escaped clip or recording id. The joints are
already in the camera frame (OpenCV axes), so the hands sit under the camera entity; the warehouse
keeps no camera-to-world pose, so the camera is the world origin. Invisible joints are not logged
(never an invented position). A fisheye camera (HOT3D) gets the pinhole approximation of its
linear part for the 3D view (wrong away from the image centre) plus the exact 2D projections of
the joints by our own fisheye model drawn on the image.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import rerun as rr

from openego_assets.atomic import atomic_path
from openego_assets.export.episodes import Episode
from openego_assets.export.video import video_frames_at
from openego_assets.transforms import fisheye
from schemas.joints import BONES, HANDS

APPLICATION_ID = "openego_export"
HAND_COLORS = {"left": (66, 135, 245), "right": (245, 96, 66)}
JOINT_RADIUS_M = 0.004
DEFAULT_IMAGE_FPS = 2.0


def entity_root(episode: Episode, mode: str) -> str:
    group = "clips" if mode == "clip" else "recordings"
    return f"/{group}/{rr.escape_entity_path_part(episode.episode_id)}"


def _camera(rec: rr.RecordingStream, root: str, episode: Episode) -> tuple[dict | None, str]:
    """Log the static camera; returns (fisheye model or None, a note on the camera)."""
    r = episode.recording
    rec.log(f"{root}/camera", rr.Transform3D(translation=[0.0, 0.0, 0.0], mat3x3=np.eye(3)), static=True)
    rec.log(f"{root}/camera", rr.ViewCoordinates.RDF, static=True)
    model = json.loads(r.camera_model) if r.camera_model else None
    fish = model if model and model.get("model") == fisheye.MODEL_NAME else None
    if fish is not None:
        k = fisheye.pinhole_intrinsics(fish)
        note = (
            f"fisheye camera ({fisheye.MODEL_NAME}): the pinhole is only its linear part; joints are "
            "also drawn on the image by the exact fisheye projection (camera/image/<hand>)"
        )
        size = (fish.get("width") or r.width, fish.get("height") or r.height)
    elif r.intrinsics is not None:
        k = np.asarray(r.intrinsics, np.float64).reshape(3, 3)
        note = "pinhole camera (intrinsics from the recordings table)"
        size = (r.width, r.height)
    else:
        return None, "no intrinsics in the warehouse: 3D only"
    resolution = [float(size[0]), float(size[1])] if size[0] and size[1] else None
    rec.log(
        f"{root}/camera/image",
        rr.Pinhole(image_from_camera=k, camera_xyz=rr.ViewCoordinates.RDF, resolution=resolution),
        static=True,
    )
    return fish, note


def _info(episode: Episode, camera_note: str) -> str:
    r = episode.recording
    lines = [
        f"# {episode.episode_id}",
        "",
        f"- recording: {r.recording_id} (source {r.source}, license {r.license_id})",
        f"- task: {r.task or '-'}",
        f"- fps: {r.fps:g}; frames in this episode: {len(episode.frames)}",
        f"- camera: {camera_note}",
        "- joints: MANO-21 in the camera frame (OpenCV: x right, y down, z forward), metres; "
        "invisible joints are not drawn",
    ]
    if episode.label:
        lines.insert(3, f"- clip: {episode.label}")
    return "\n".join(lines)


def _log_hands(rec: rr.RecordingStream, root: str, episode: Episode, fish: dict | None) -> None:
    """Every frame of both hands in one columnar send per entity (one row per frame on `time`)."""
    f = episode.frames
    n = len(f)
    if n == 0:
        return
    time_col = [rr.TimeColumn("time", duration=np.asarray(f.t_s, np.float64))]
    parents = np.array([a for a, _ in BONES])
    children = np.array([b for _, b in BONES])
    for hand in HANDS:
        joints = np.asarray(getattr(f, f"{hand}_joints"), np.float32)
        visible = np.asarray(getattr(f, f"{hand}_visible"), bool)
        color = HAND_COLORS[hand]
        # Visible joints only (never an invented position), frame after frame, and how many per frame.
        rows, ids = np.nonzero(visible)
        counts = visible.sum(axis=1)
        points = joints[rows, ids]
        rec.send_columns(
            f"{root}/camera/{hand}/joints",
            indexes=time_col,
            columns=rr.Points3D.columns(
                positions=points,
                keypoint_ids=ids.astype(np.uint16),
                colors=np.tile(np.array(color, np.uint8), (len(points), 1)),
                radii=np.full(len(points), JOINT_RADIUS_M, np.float32),
            ).partition(counts),
        )
        both = visible[:, parents] & visible[:, children]  # (T, 20): bones with both ends visible
        b_rows, b_idx = np.nonzero(both)
        strips = np.stack([joints[b_rows, parents[b_idx]], joints[b_rows, children[b_idx]]], axis=1)
        rec.send_columns(
            f"{root}/camera/{hand}/bones",
            indexes=time_col,
            columns=rr.LineStrips3D.columns(
                strips=strips, colors=np.tile(np.array(color, np.uint8), (len(strips), 1))
            ).partition(both.sum(axis=1)),
        )
        rec.send_columns(
            f"{root}/camera/{hand}/visible",
            indexes=time_col,
            columns=rr.Scalars.columns(scalars=counts.astype(np.float64)),
        )
        if fish is not None:
            uv = fisheye.project_points(points.astype(np.float64), fish) if len(points) else np.zeros((0, 2))
            rec.send_columns(
                f"{root}/camera/image/{hand}",
                indexes=time_col,
                columns=rr.Points2D.columns(
                    positions=uv,
                    keypoint_ids=ids.astype(np.uint16),
                    colors=np.tile(np.array(color, np.uint8), (len(uv), 1)),
                ).partition(counts),
            )


def _log_images(rec: rr.RecordingStream, root: str, episode: Episode, image_fps: float) -> int:
    if image_fps <= 0 or not episode.recording.video_uri or not len(episode.frames):
        return 0
    t = episode.frames.t_s
    step = max(1, int(round(episode.recording.fps / image_fps)))
    picks = list(range(0, len(t), step))
    n = 0
    for k, bgr in video_frames_at(episode.recording.video_uri, [float(t[i]) for i in picks]):
        ok, jpeg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 85])
        if not ok:
            continue
        rec.set_time("time", duration=float(t[picks[k]]))
        rec.log(f"{root}/camera/image", rr.EncodedImage(contents=jpeg.tobytes(), media_type="image/jpeg"))
        n += 1
    return n


def _log_primitives(rec: rr.RecordingStream, root: str, episode: Episode) -> None:
    for p in sorted(episode.primitives, key=lambda p: (p.t_start, p.primitive_id)):
        rec.set_time("time", duration=float(p.t_start))
        objects = f" [{', '.join(p.objects)}]" if p.objects else ""
        rec.log(
            f"{root}/primitives",
            rr.TextLog(f"{p.actor}: {p.label}{objects} ({p.t_start:.2f}-{p.t_end:.2f} s)", level="INFO"),
        )


def export_rerun(
    out: str | Path,
    episodes: Sequence[Episode],
    *,
    licenses_md: str,
    mode: str = "clip",
    image_fps: float = DEFAULT_IMAGE_FPS,
) -> dict[str, int]:
    """Write one .rrd holding every episode; returns counts (episodes, frames, images)."""
    out = Path(out)
    frames = images = 0
    with atomic_path(out) as tmp:
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"openego-export-{out.stem}")
        try:
            rec.save(str(tmp))
            rec.log("/licenses", rr.TextDocument(licenses_md, media_type=rr.MediaType.MARKDOWN), static=True)
            for e in episodes:
                root = entity_root(e, mode)
                fish, note = _camera(rec, root, e)
                rec.log(
                    f"{root}/info",
                    rr.TextDocument(_info(e, note), media_type=rr.MediaType.MARKDOWN),
                    static=True,
                )
                _log_hands(rec, root, e, fish)
                images += _log_images(rec, root, e, image_fps)
                _log_primitives(rec, root, e)
                frames += len(e.frames)
            rec.flush()
        finally:
            rec.disconnect()
    return {"episodes": len(episodes), "frames": frames, "images": images}
