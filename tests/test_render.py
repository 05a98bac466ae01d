"""Skeleton overlays (openego_assets/render): projection through each camera model, video or blank
canvas, and `openego plot clip` in a subprocess, gated by key or grant list."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from api.clip_ids import encode_clip_id
from api.keys import KeyStore
from bench.viewer_data import FISHEYE_PARAMS, build_viewer_warehouse
from openego_assets.licenses import LICENSES
from openego_assets.render import clip_data, overlay, trajectories
from openego_assets.transforms import fisheye

REPO = Path(__file__).resolve().parent.parent


def _count(img: np.ndarray, bgr: tuple[int, int, int], tol: int = 60) -> int:
    return int((np.abs(img.astype(int) - np.array(bgr)).sum(axis=2) < tol).sum())


@pytest.fixture(scope="module")
def wh(tmp_path_factory):
    d = tmp_path_factory.mktemp("render")
    return d, build_viewer_warehouse(d)


def _frame(wh, rid: str, i: int = 10) -> tuple[overlay.RecordingView, overlay.Frame]:
    d, truth = wh
    src = rid.split("/")[0]
    row = clip_data.recording_row(d, src, rid)
    table = clip_data.recording_frames(d, src, rid, 0.0, 1e9)
    return overlay.RecordingView.from_row(row), clip_data.frames_of(table)[i]


def test_fisheye_recordings_project_through_the_fisheye_model(wh):
    rec, frame = _frame(wh, "hot3d/P0001_0a2c3f")
    assert rec.camera == "fisheye"
    project = overlay.projector(rec.camera_model, rec.intrinsics)
    pts = np.array([[0.3, -0.2, 0.4], [0.0, 0.0, 1.0], [0.1, 0.1, -0.5]])
    np.testing.assert_array_equal(project(pts), fisheye.project_points(pts, json.loads(rec.camera_model)))
    assert np.isnan(project(pts)[2]).all()  # behind the camera: no pixel
    # Off-axis, where fisheye and pinhole disagree: one joint (the wrist) alone, drawn where the
    # fisheye puts it and not where the pinhole K would.
    wrist = np.array([0.26, 0.05, 0.4])
    joints = np.full((21, 3), np.nan)
    joints[0] = wrist
    alone = overlay.Frame(frame.t_s, {"left": np.full((21, 3), np.nan), "right": joints},
                          {"left": np.zeros(21, bool), "right": np.arange(21) == 0})  # fmt: skip
    drawn = overlay.render_frame(rec, alone)
    assert drawn.background.startswith("blank: no video")
    assert "right: 20/21 joints without a value" in drawn.notes
    model = json.loads(rec.camera_model)
    u_fish, v_fish = fisheye.project_points(wrist, model)
    K = np.asarray(rec.intrinsics).reshape(3, 3)
    u_pin, v_pin = K[0, 0] * wrist[0] / wrist[2] + K[0, 2], K[1, 1] * wrist[1] / wrist[2] + K[1, 2]
    assert abs(u_fish - u_pin) > 10
    win = lambda u, v: drawn.image[round(v) - 1 : round(v) + 2, round(u) - 1 : round(u) + 2]  # noqa: E731
    assert _count(win(u_fish, v_fish), overlay.RIGHT_BGR) >= 6
    assert _count(win(u_pin, v_pin), overlay.RIGHT_BGR) == 0
    assert FISHEYE_PARAMS[0] == model["fx"]


def test_a_video_frame_gets_both_skeletons_and_none_without_overlay(wh):
    rec, frame = _frame(wh, "hocap/demo_0000")
    on = overlay.render_frame(rec, frame)
    off = overlay.render_frame(rec, frame, overlay=False)
    assert on.background == off.background == "video"
    assert on.image.shape == (240, 320, 3)
    assert _count(off.image, overlay.LEFT_BGR) + _count(off.image, overlay.RIGHT_BGR) < 10
    visible = {h: frame.visible[h].sum() for h in ("left", "right")}
    for hand, bgr in (("left", overlay.LEFT_BGR), ("right", overlay.RIGHT_BGR)):
        if visible[hand] >= 2:
            assert _count(on.image, bgr) > 40, hand
    # The video frame under the skeleton is the one at the frame's time (not the first one).
    cap = cv2.VideoCapture(rec.video_uri)
    cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
    _, first = cap.read()
    cap.release()
    assert np.abs(off.image.astype(int) - first.astype(int)).mean() > 0.5


def test_without_a_camera_model_nothing_is_projected(wh):
    rec, frame = _frame(wh, "egodex/add_remove_lid/0")
    rec.camera_model, rec.intrinsics = json.dumps({"model": "pinhole"}), None
    drawn = overlay.render_frame(rec, frame)
    assert "no camera model" in " ".join(drawn.notes)
    assert _count(drawn.image, overlay.LEFT_BGR) + _count(drawn.image, overlay.RIGHT_BGR) == 0


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "orchestration.cli", *args],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=180,
    )


def test_plot_clip_writes_frames_and_trajectories_within_the_grants(wh, tmp_path):
    d, truth = wh
    clip = encode_clip_id(truth["hocap/demo_0000"].primitives[0].primitive_id)
    out = tmp_path / "clip.png"
    r = _cli("plot", "clip", clip, "--out", str(out), "--grant", "hocap", "--data-dir", str(d))
    assert r.returncode == 0, r.stderr
    img = cv2.imread(str(out))
    assert img.shape == (1100, 1600, 3)
    assert _count(img, overlay.LEFT_BGR, 40) + _count(img, overlay.RIGHT_BGR, 40) > 200
    assert "on video" in r.stdout
    # A key without hocap, or a grant list without it: the clip is unknown, and nothing is written.
    key = KeyStore.for_data_dir(d).create("no hocap", ["egodex"], LICENSES)[0]
    hidden = tmp_path / "hidden.png"
    for gate in (("--key", key), ("--grant", "egodex,hot3d")):
        r = _cli("plot", "clip", clip, "--out", str(hidden), *gate, "--data-dir", str(d))
        assert r.returncode == 1 and "unknown clip" in r.stderr and not hidden.exists()
    r = _cli("plot", "clip", clip, "--out", str(hidden), "--key", "oek_bogus", "--data-dir", str(d))
    assert r.returncode == 2 and "unknown or revoked" in r.stderr
    r = _cli("plot", "clip", clip, "--out", str(hidden), "--data-dir", str(d))
    assert r.returncode == 2 and "exactly one" in r.stderr


def test_labels_are_drawn_as_text_never_as_mathtext(wh):
    # "$x^{ ... $" is a mathtext syntax error for matplotlib: a label like it must still draw.
    _, frame = _frame(wh, "hocap/demo_0000")
    png = trajectories.trajectories_png([frame, frame], "pour $x^{ into $ the cup")
    assert cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).shape == (600, 900, 3)
    assert trajectories.plain("a $b$") == r"a \$b\$"


def test_frame_at_is_the_row_of_frames_of(wh):
    d, _ = wh
    table = clip_data.recording_frames(d, "hocap", "hocap/demo_0001", 0.0, 1e9)
    every = clip_data.frames_of(table)
    assert len(every) == table.num_rows > 10
    for k in (0, 7, table.num_rows - 1):
        one = clip_data.frame_at(table, k)
        assert one.t_s == every[k].t_s
        for h in ("left", "right"):
            np.testing.assert_array_equal(one.joints[h], every[k].joints[h])
            np.testing.assert_array_equal(one.visible[h], every[k].visible[h])
    with pytest.raises(IndexError):
        clip_data.frame_at(table, table.num_rows)
