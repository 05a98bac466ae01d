"""EgoDex reader vs the sample writer's ground truth, the classic mistakes, and bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import h5py
import numpy as np
import pyarrow.compute as pc
import pytest
from source_helpers import assert_left_is_left, max_err, sample_fixtures

from openego_assets import ingest, warehouse
from openego_assets.errors import ReaderError
from openego_assets.hdf5_layout import Unsupported
from openego_assets.recording import UNBOUNDED
from openego_assets.samples import get_writer
from openego_assets.sources import egodex, get_reader
from openego_assets.sources.base import RecordingRef
from openego_assets.sources.egodex import (
    LEFT_JOINTS,
    RIGHT_JOINTS,
    EgoDexReader,
    decode_attr,
    mano21_joint_names,
    select_description,
)
from openego_assets.transforms.geometry import project_pinhole
from schemas.joints import bone_lengths, reference_bone_lengths
from schemas.records import SourceRoot

TOL_M = 1e-4  # 0.1 mm


sample, read_all = sample_fixtures("egodex", seed=3, duration_s=2.0)


def _ref(root: Path, native_id: str) -> RecordingRef:
    return next(r for r in EgoDexReader().discover(root) if r.native_id == native_id)


def _world_positions(h5: Path, names: list[str]) -> np.ndarray:
    with h5py.File(h5, "r") as f:
        return np.stack([f[f"transforms/{n}"][()][:, :3, 3] for n in names], axis=1).astype(np.float64)


def _camera_pose(h5: Path) -> np.ndarray:
    with h5py.File(h5, "r") as f:
        return f["transforms/camera"][()].astype(np.float64)


def _bone_ratio_ok(joints: np.ndarray, visible: np.ndarray, tol: float = 1.6) -> bool:
    """Every bone's median length within 1/tol..tol of the anatomical reference."""
    sel = visible.all(axis=1)
    if not sel.any():
        return True  # nothing to check
    med = np.median(bone_lengths(joints[sel].astype(np.float64)), axis=0)
    ratio = med / reference_bone_lengths()
    return bool(np.all((ratio > 1 / tol) & (ratio < tol)))


# --- round trip -------------------------------------------------------------------------------


def test_discover_finds_layout_with_optional_files(sample):
    root, truths = sample
    refs = {r.native_id: r for r in get_reader("egodex").discover(root)}
    assert (
        set(refs)
        == set(truths)
        == {
            "test/basic_pick_place/0",
            "part1/basic_pick_place/1",
            "part1/add_remove_lid/0",
            "part1/basic_pick_place/2",
        }
    )
    assert "mp4" not in refs["part1/add_remove_lid/0"].files  # the episode without a video
    assert "annotation" in refs["test/basic_pick_place/0"].files
    assert "annotation" not in refs["part1/basic_pick_place/1"].files
    assert refs["test/basic_pick_place/0"].recording_id == "egodex/test/basic_pick_place/0"


def test_round_trip_joints_within_0_1_mm_masks_exact(sample, read_all):
    _, truths = sample
    for nid, truth in truths.items():
        got = read_all[nid]
        got.validate(nid)
        for hand in ("left", "right"):
            m = truth.frames.visible(hand)
            np.testing.assert_array_equal(got.frames.visible(hand), m, err_msg=f"{nid} {hand}")
            assert max_err(got.frames.joints(hand), truth.frames.joints(hand), m) < TOL_M, (nid, hand)
            assert np.isnan(got.frames.joints(hand)[~m]).all()
        np.testing.assert_allclose(got.frames.t_s, truth.frames.t_s)
        assert got.recording == truth.recording
        assert got.primitives == truth.primitives
    # The awkward cases really are in the sample.
    assert not truths["part1/add_remove_lid/0"].frames.left_visible.any()  # absent hand
    assert read_all["part1/basic_pick_place/1"].extras["has_confidences"] is False
    with h5py.File(_ref(sample[0], "part1/add_remove_lid/0").path, "r") as f:
        assert np.isnan(f["transforms/rightHand"][()]).all(axis=(1, 2)).any()  # NaN rows
        assert (f["confidences/leftHand"][()] < 0.5).all()


def test_visible_joints_project_into_the_image(read_all):
    for got in read_all.values():
        K = np.array(got.recording.intrinsics).reshape(3, 3)
        for hand in ("left", "right"):
            v = got.frames.visible(hand)
            uv = project_pinhole(got.frames.joints(hand)[v], K)
            assert (got.frames.joints(hand)[v][:, 2] > 0).all()
            assert ((uv >= 0) & (uv < [got.recording.width, got.recording.height])).all()
            assert _bone_ratio_ok(got.frames.joints(hand), v)


def test_primitives_description_release_and_actor(read_all):
    got = read_all["test/basic_pick_place/0"]
    native = [p for p in got.primitives if p.origin == "native"]
    release = [p for p in got.primitives if p.origin == "release"]
    attrs = got.extras["attrs"]
    assert attrs["which_llm_description"] == "2" and attrs["llm_type"] == "reversible"  # bytes, decoded
    assert len(native) == 1 and native[0].label == attrs["llm_description2"] != attrs["llm_description"]
    assert native[0].t_start == 0.0 and native[0].t_end == pytest.approx(got.recording.duration_s)
    assert release and all(p.actor in {"left_hand", "right_hand", "both_hands", "person"} for p in release)
    # The absent-left-hand episode's description is attributed to the right hand by its motion.
    absent = read_all["part1/add_remove_lid/0"]
    assert [p.actor for p in absent.primitives] == ["right_hand"]


def test_mp4_has_the_hdf5_frame_count(read_all):
    got = read_all["test/basic_pick_place/0"]
    cap = cv2.VideoCapture(got.recording.video_uri)
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    assert n == got.recording.num_frames
    assert read_all["part1/add_remove_lid/0"].recording.video_uri is None


def test_description_rule_and_bytes_attrs():
    attrs = {"llm_type": "reversible", "llm_description": "a", "llm_description2": "b"}
    assert select_description(attrs | {"which_llm_description": "1"}) == "a"
    assert select_description(attrs | {"which_llm_description": "2"}) == "b"
    assert (
        select_description({"llm_type": "irreversible", "llm_description": "a", "llm_description2": "b"})
        == "a"
    )
    assert select_description({}) is None
    assert decode_attr(np.bytes_(b"reversible")) == "reversible"
    assert decode_attr(np.array(b"x")) == "x"


def test_confidence_threshold_is_a_setting(sample):
    root, truths = sample
    ref = _ref(root, "test/basic_pick_place/0")
    strict = EgoDexReader(confidence_threshold=0.9).read(ref)
    with h5py.File(ref.path, "r") as f:
        conf = np.stack([f[f"confidences/{n}"][()] for n in RIGHT_JOINTS], axis=1)
    np.testing.assert_array_equal(strict.frames.right_visible, conf > 0.9)
    assert strict.frames.right_visible.sum() < truths[ref.native_id].frames.right_visible.sum()
    full_hd = EgoDexReader(image_size=(1920, 1080)).read(ref).recording
    assert (full_hd.width, full_hd.height) == (1920, 1080)
    with pytest.raises(TypeError):
        get_reader("egodex", no_such_option=1)


# --- camera axis convention: both branches --------------------------------------------------


def test_arkit_camera_axes_setting_both_branches(tmp_path):
    truth = get_writer("egodex")(
        tmp_path, seed=5, num_recordings=1, duration_s=1.0, render_video=False, camera_axes="arkit"
    )[0]
    ref = next(EgoDexReader().discover(tmp_path))
    right = EgoDexReader(camera_axes="arkit").read(ref)
    m = truth.frames.right_visible
    np.testing.assert_array_equal(right.frames.right_visible, m)
    assert max_err(right.frames.right_joints, truth.frames.right_joints, m) < TOL_M
    # The same file read with the OpenCV convention puts the hands behind the camera.
    wrong = EgoDexReader(camera_axes="opencv", bounds=UNBOUNDED).read(ref)  # bounds would mask them all
    assert (wrong.frames.right_joints[m][:, 2] < 0).all()
    with pytest.raises(ValueError, match="camera_axes"):
        EgoDexReader(camera_axes="opengl")


# --- the classic mistakes, each as a deliberately wrong variant the checks catch ---------------


def test_mistake_world_frame_left_as_camera_frame(sample):
    root, truths = sample
    nid = "test/basic_pick_place/0"
    truth = truths[nid]
    world = _world_positions(_ref(root, nid).path, RIGHT_JOINTS)  # what the OpenEgo loader returns
    m = truth.frames.right_visible
    assert max_err(world, truth.frames.right_joints, m) > 0.2


def test_mistake_inverted_extrinsics(sample):
    root, truths = sample
    nid = "test/basic_pick_place/0"
    h5, truth = _ref(root, nid).path, truths[nid]
    cam, world = _camera_pose(h5), _world_positions(h5, RIGHT_JOINTS)
    wrong = np.einsum("nij,nkj->nki", cam[:, :3, :3], world) + cam[:, None, :3, 3]  # T_world_cam applied
    assert max_err(wrong, truth.frames.right_joints, truth.frames.right_visible) > 0.2


def test_mistake_transposed_rotation(sample):
    """EgoDex stores matrices, not quaternions: the analogue of a wrong quaternion order is a transposed rotation."""
    root, truths = sample
    nid = "test/basic_pick_place/0"
    h5, truth = _ref(root, nid).path, truths[nid]
    cam, world = _camera_pose(h5), _world_positions(h5, RIGHT_JOINTS)
    r = cam[:, :3, :3]  # should be r.T for the inverse
    wrong = np.einsum("nij,nkj->nki", r, world - cam[:, None, :3, 3])
    assert max_err(wrong, truth.frames.right_joints, truth.frames.right_visible) > 0.05


def test_mistake_left_right_swapped(sample, read_all):
    _, truths = sample
    nid = "test/basic_pick_place/0"
    assert_left_is_left(read_all[nid], truths[nid])


def test_mistake_wrist_from_left_arm_and_finger_shift(sample, read_all):
    """The public OpenEgo loader takes leftArm as the wrist and the metacarpals as MCPs."""
    root, truths = sample
    nid = "test/basic_pick_place/0"
    h5, truth, got = _ref(root, nid).path, truths[nid], read_all[nid]
    m = truth.frames.left_visible
    assert _bone_ratio_ok(got.frames.left_joints, m)
    openego = [
        "leftArm",
        *LEFT_JOINTS[1:5],
        *[
            f"left{f}Finger{s}"
            for f in ("Index", "Middle", "Ring", "Little")
            for s in ("Metacarpal", "Knuckle", "IntermediateBase", "Tip")
        ],
    ]
    cam = _camera_pose(h5)
    rt = np.swapaxes(cam[:, :3, :3], 1, 2)
    wrong = np.einsum("nij,nkj->nki", rt, _world_positions(h5, openego) - cam[:, None, :3, 3])
    assert max_err(wrong[:, :1], truth.frames.left_joints[:, :1], m[:, :1]) > 0.1
    assert not _bone_ratio_ok(wrong, m)
    # Only the finger shift (correct wrist): the bone-length check still catches it.
    wrong[:, 0] = got.frames.left_joints[:, 0]
    assert not _bone_ratio_ok(wrong, m)
    assert mano21_joint_names("left")[0] == "leftHand"


def test_mistake_millimetres_is_rejected(sample, tmp_path):
    root, _ = sample
    src = _ref(root, "part1/basic_pick_place/1").path
    dst = tmp_path / "part1" / "basic_pick_place" / "1.hdf5"
    dst.parent.mkdir(parents=True)
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        for name in f["transforms"]:
            ds = f["transforms"][name]
            m = ds[()]
            m[:, :3, 3] *= 1000.0
            ds[...] = m
    ref = next(EgoDexReader().discover(tmp_path))
    with pytest.raises(ReaderError, match="not in meters") as e:
        EgoDexReader().read(ref)
    assert str(dst) in str(e.value)


# --- bad input -------------------------------------------------------------------------------


def _copy_episode(root: Path, tmp_path: Path, nid: str = "part1/basic_pick_place/1") -> Path:
    dst = tmp_path / f"{nid}.hdf5"
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(_ref(root, nid).path, dst)
    return dst


def test_truncated_hdf5_raises_reader_error(sample, tmp_path):
    root, _ = sample
    dst = _copy_episode(root, tmp_path)
    data = dst.read_bytes()
    dst.write_bytes(data[: len(data) // 2])
    with pytest.raises(ReaderError) as e:
        EgoDexReader().read(next(EgoDexReader().discover(tmp_path)))
    assert e.value.file == str(dst) and "truncated" in e.value.reason


def test_missing_joint_and_wrong_shape_raise_reader_error(sample, tmp_path):
    root, _ = sample
    dst = _copy_episode(root, tmp_path)
    with h5py.File(dst, "r+") as f:
        del f["transforms/rightIndexFingerTip"]
    with pytest.raises(ReaderError, match="transforms/rightIndexFingerTip"):
        EgoDexReader().read(next(EgoDexReader().discover(tmp_path)))
    with h5py.File(dst, "r+") as f:
        f["transforms/rightIndexFingerTip"] = np.zeros((5, 4, 4), np.float32)
    with pytest.raises(ReaderError, match=r"has shape \(5, 4, 4\)"):
        EgoDexReader().read(next(EgoDexReader().discover(tmp_path)))


def test_bad_release_annotation_raises_reader_error(sample, tmp_path):
    root, _ = sample
    nid = "part1/basic_pick_place/1"
    _copy_episode(root, tmp_path, nid)
    ann = tmp_path / "annotations" / f"{nid}.json"
    ann.parent.mkdir(parents=True)
    ann.write_text(
        json.dumps(
            {
                "task": "t",
                "actions": [
                    {"start_timestamp": 2.0, "end_timestamp": 1.0, "label": "x", "actors": ["left_hand"]}
                ],
            }
        )
    )
    with pytest.raises(ReaderError, match="after end") as e:
        EgoDexReader().read(next(EgoDexReader().discover(tmp_path)))
    assert e.value.file == str(ann)
    ann.write_text(
        json.dumps(
            {"actions": [{"start_timestamp": 0, "end_timestamp": 1, "label": "x", "actors": ["left_foot"]}]}
        )
    )
    with pytest.raises(ReaderError, match="actors"):
        EgoDexReader().read(next(EgoDexReader().discover(tmp_path)))
    # Without the annotation option the same folder reads.
    assert EgoDexReader(read_annotations=False).read(
        next(EgoDexReader(read_annotations=False).discover(tmp_path))
    )


def test_chunked_compressed_file_reads_the_same(sample, tmp_path):
    """Datasets that are not contiguous float32 go through HDF5's own read path."""
    root, truths = sample
    nid = "test/basic_pick_place/0"
    src = _ref(root, nid).path
    dst = tmp_path / f"{nid}.hdf5"
    dst.parent.mkdir(parents=True)
    with h5py.File(src, "r") as a, h5py.File(dst, "w") as b:
        for k, v in a.attrs.items():
            b.attrs[k] = v
        b["camera/intrinsic"] = a["camera/intrinsic"][()]
        for group in ("transforms", "confidences"):
            for name, ds in a[group].items():
                dtype = np.float64 if group == "confidences" else np.float32
                b.create_dataset(
                    f"{group}/{name}", data=ds[()].astype(dtype), compression="gzip", chunks=True
                )
    got = EgoDexReader(read_annotations=False).read(next(EgoDexReader().discover(tmp_path)))
    truth = truths[nid]
    for hand in ("left", "right"):
        np.testing.assert_array_equal(got.frames.visible(hand), truth.frames.visible(hand))
        assert max_err(got.frames.joints(hand), truth.frames.joints(hand), truth.frames.visible(hand)) < TOL_M


def test_ingest_quarantines_the_bad_episode_and_stores_the_rest(sample, tmp_path):
    root, truths = sample
    src = tmp_path / "egodex"
    shutil.copytree(root, src)
    bad = src / "part1" / "basic_pick_place" / "7.hdf5"
    good = (src / "part1" / "basic_pick_place" / "1.hdf5").read_bytes()
    bad.write_bytes(good[: len(good) // 3])
    data_dir = tmp_path / "wh"
    result = ingest.ingest_source(data_dir, "egodex", [SourceRoot(reader="egodex", root=str(src))])
    assert result.recordings == len(truths)
    assert [(q.recording_id, q.file) for q in result.quarantined] == [
        ("egodex/part1/basic_pick_place/7", str(bad))
    ]
    assert "truncated" in result.quarantined[0].reason
    table = warehouse.read_table(data_dir, "hand_frames", ["egodex"])
    nid = "test/basic_pick_place/0"
    rows = table.filter(pc.equal(table["recording_id"], f"egodex/{nid}"))
    stored = warehouse.hand_frames_from_arrow(rows)
    truth = truths[nid].frames
    for hand in ("left", "right"):
        np.testing.assert_array_equal(stored.visible(hand), truth.visible(hand))
        assert max_err(stored.joints(hand), truth.joints(hand), truth.visible(hand)) < TOL_M


# --- part1's empty intrinsic (ml-egodex issue #10) --------------------------------------------

APPLE_K = [736.6339, 0.0, 960.0, 0.0, 736.6339, 540.0, 0.0, 0.0, 1.0]  # get_camera_intrinsics
DEFAULT_K_NOTE = {"intrinsics": "default (ml-egodex get_camera_intrinsics)"}


def _force_h5py(monkeypatch) -> None:
    def decline(path):
        raise Unsupported("forced h5py path")

    monkeypatch.setattr(egodex, "_read_arrays_direct", decline)


@pytest.mark.parametrize("path_kind", ["direct", "h5py"])
def test_empty_intrinsic_reads_with_apple_default_k(sample, monkeypatch, path_kind):
    root, truths = sample
    nid = "part1/basic_pick_place/2"
    ref = _ref(root, nid)
    with h5py.File(ref.path, "r") as f:
        assert f["camera/intrinsic"].shape == (0, 3)  # as in every part1 file
    if path_kind == "direct":
        assert egodex._read_arrays_direct(ref.path)[4] is None  # parsed, not declined
    else:
        _force_h5py(monkeypatch)
    got = EgoDexReader().read(ref)
    rec = got.recording
    assert rec.intrinsics == [float(np.float32(v)) for v in APPLE_K]
    assert (rec.width, rec.height) == (1920, 1080)
    assert json.loads(rec.provenance) == DEFAULT_K_NOTE
    truth = truths[nid]
    for hand in ("left", "right"):
        m = truth.frames.visible(hand)
        np.testing.assert_array_equal(got.frames.visible(hand), m)
        assert max_err(got.frames.joints(hand), truth.frames.joints(hand), m) < TOL_M
    # A file with its own K says nothing about intrinsics.
    assert EgoDexReader().read(_ref(root, "test/basic_pick_place/0")).recording.provenance is None


@pytest.mark.parametrize("path_kind", ["direct", "h5py"])
@pytest.mark.parametrize("shape", [(2, 3), (0, 4), (3,), (0, 3, 3)])
def test_other_wrong_intrinsic_shapes_stay_reader_errors(sample, tmp_path, monkeypatch, path_kind, shape):
    root, _ = sample
    dst = _copy_episode(root, tmp_path)
    with h5py.File(dst, "r+") as f:
        del f["camera/intrinsic"]
        f["camera/intrinsic"] = np.ones(shape, np.float32)
    if path_kind == "h5py":
        _force_h5py(monkeypatch)
    with pytest.raises(ReaderError, match="camera/intrinsic has shape") as e:
        EgoDexReader().read(next(EgoDexReader().discover(tmp_path)))
    assert e.value.file == str(dst)


# --- confidence threshold, stored confidences --------------------------------------------------


def _file_confidences(h5: Path, names: list[str]) -> np.ndarray:
    with h5py.File(h5, "r") as f:
        return np.stack([f[f"confidences/{n}"][()] for n in names], axis=1)


def test_default_threshold_sits_just_above_the_untracked_floor(sample):
    """0.0032246 and 0.0 (the floor of real files) hide a joint; any score above 0.01 does not."""
    root, _ = sample
    assert EgoDexReader().confidence_threshold == 0.01
    ref = _ref(root, "test/basic_pick_place/0")
    got = EgoDexReader().read(ref)
    for hand, names in (("left", LEFT_JOINTS), ("right", RIGHT_JOINTS)):
        conf = _file_confidences(ref.path, names)
        finite = np.isfinite(got.frames.joints(hand)).all(axis=-1) | ~got.frames.visible(hand)
        assert finite.all()
        np.testing.assert_array_equal(got.frames.visible(hand), conf > 0.01)
        floor = np.isin(conf, np.float32([0.0032246036, 0.0]))
        low = (conf > 0.01) & (conf <= 0.5)  # tracked joints a 0.5 threshold would hide
        assert floor.any() and low.any()
        assert not got.frames.visible(hand)[floor].any() and got.frames.visible(hand)[low].all()
        np.testing.assert_array_equal(got.frames.confidence(hand), conf)  # raw, per joint
    no_conf = EgoDexReader().read(_ref(root, "part1/basic_pick_place/1")).frames
    assert no_conf.left_confidence is None and no_conf.right_confidence is None


def _zero_left_confidences(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        for n in LEFT_JOINTS:
            f[f"confidences/{n}"][...] = 0.0


def _read_left_zeroed(root: Path, tmp_path: Path, group: str, names: list[str], value: float):
    """Episode 0 with its left confidences zeroed and `<group>/<name>` set to `value`, read."""
    dst = tmp_path / "test" / "basic_pick_place" / "0.hdf5"
    _zero_left_confidences(_ref(root, "test/basic_pick_place/0").path, dst)
    with h5py.File(dst, "r+") as f:
        for n in names:
            f[f"{group}/{n}"][...] = value
    return EgoDexReader().read(next(EgoDexReader().discover(tmp_path)))


@pytest.mark.parametrize("path_kind", ["direct", "h5py"])
def test_all_zero_confidence_hand_both_branches(sample, tmp_path, monkeypatch, path_kind):
    root, _ = sample
    src = _ref(root, "test/basic_pick_place/0").path
    dst = tmp_path / "test" / "basic_pick_place" / "0.hdf5"
    _zero_left_confidences(src, dst)
    if path_kind == "h5py":
        _force_h5py(monkeypatch)
    ref = next(EgoDexReader().discover(tmp_path))
    normal = EgoDexReader(read_annotations=False).read(
        RecordingRef(ref.source, ref.native_id, src, {"hdf5": src})
    )
    cam, world = _camera_pose(dst), _world_positions(dst, LEFT_JOINTS)
    rt = np.swapaxes(cam[:, :3, :3], 1, 2)
    left_cam = np.einsum("nij,nkj->nki", rt, world - cam[:, None, :3, 3])
    finite = np.isfinite(left_cam).all(axis=-1)
    assert finite.any()

    # Default "visible": read as "no confidence recorded", so every finite joint is visible.
    kept = EgoDexReader().read(ref)
    np.testing.assert_array_equal(kept.frames.left_visible, finite)
    assert np.abs(kept.frames.left_joints[finite] - left_cam[finite]).max() < TOL_M
    assert np.isnan(kept.frames.left_confidence).all()  # no confidence, not a score of 0
    assert json.loads(kept.recording.provenance) == {
        "all_zero_confidence_as": "visible",
        "all_zero_confidence_hands": ["left"],
    }
    # "invisible": thresholded like any hand, so all of it is hidden; the zeros are kept.
    hidden = EgoDexReader(all_zero_confidence="invisible").read(ref)
    assert not hidden.frames.left_visible.any() and np.isnan(hidden.frames.left_joints).all()
    np.testing.assert_array_equal(hidden.frames.left_confidence, np.zeros_like(hidden.frames.left_confidence))
    assert json.loads(hidden.recording.provenance) == {
        "all_zero_confidence_as": "invisible",
        "all_zero_confidence_hands": ["left"],
    }
    # The other hand is untouched in both branches.
    for got in (kept, hidden):
        np.testing.assert_array_equal(got.frames.right_visible, normal.frames.right_visible)
        np.testing.assert_array_equal(got.frames.right_confidence, normal.frames.right_confidence)
    assert normal.recording.provenance is None
    with pytest.raises(ValueError, match="all_zero_confidence"):
        EgoDexReader(all_zero_confidence="drop")


def test_all_zero_confidence_of_an_untracked_hand_is_not_flagged(sample, tmp_path):
    """Zero scores for a hand whose transforms are all NaN say nothing new: not flagged."""
    got = _read_left_zeroed(sample[0], tmp_path, "transforms", LEFT_JOINTS, np.nan)
    assert got.recording.provenance is None and not got.frames.left_visible.any()


def test_warehouse_keeps_confidences_and_rethresholds_without_reingest(sample, tmp_path):
    root, truths = sample
    src = tmp_path / "egodex"
    shutil.copytree(root, src)
    zero_nid = "test/basic_pick_place/0"
    zeroed = src / f"{zero_nid}.hdf5"
    original = tmp_path / "original.hdf5"
    shutil.copy(zeroed, original)
    _zero_left_confidences(original, zeroed)
    data_dir = tmp_path / "wh"
    result = ingest.ingest_source(data_dir, "egodex", [SourceRoot(reader="egodex", root=str(src))])
    assert result.recordings == len(truths) and not result.quarantined
    warehouse.refresh_catalog(data_dir)
    table = warehouse.read_table(data_dir, "hand_frames", ["egodex"])

    def stored(nid: str):
        rows = table.filter(pc.equal(table["recording_id"], f"egodex/{nid}"))
        return warehouse.hand_frames_from_arrow(rows.sort_by("frame_index"))

    nid = "part1/add_remove_lid/0"
    frames = stored(nid)
    h5 = src / f"{nid}.hdf5"
    for hand, names in (("left", LEFT_JOINTS), ("right", RIGHT_JOINTS)):
        conf = _file_confidences(h5, names)
        np.testing.assert_array_equal(frames.confidence(hand), conf)
        # Re-threshold at 0.5 from the warehouse alone: the same mask a 0.5 reader gives.
        strict = EgoDexReader(confidence_threshold=0.5).read(_ref(src, nid)).frames.visible(hand)
        np.testing.assert_array_equal(frames.visible(hand) & ~(frames.confidence(hand) <= 0.5), strict)
    assert stored("part1/basic_pick_place/1").left_confidence is None  # no confidences: null column
    # The all-zero left hand is stored with NaN scores (no confidence), which a re-threshold keeps.
    z = stored(zero_nid)
    assert np.isnan(z.left_confidence).all() and z.left_visible.any()

    con = warehouse.connect(data_dir)
    # DuckDB: joints visible now and still visible at 0.5, per recording (NaN sorts above all in DuckDB).
    sql = """
        select recording_id,
               sum(len(list_filter(list_zip(right_visible::boolean[], right_confidence::float[]),
                                   x -> x[1] and x[2] > 0.5)))
        from hand_frames where source = 'egodex' and right_confidence is not null
        group by recording_id order by recording_id
    """
    got = dict(con.execute(sql).fetchall())
    for rid, n in got.items():
        nid = rid.removeprefix("egodex/")
        want = EgoDexReader(confidence_threshold=0.5).read(_ref(src, nid)).frames.right_visible.sum()
        assert n == want, rid
    assert set(got) == {f"egodex/{n}" for n in truths if n != "part1/basic_pick_place/1"}
    nulls = con.execute(
        "select count(*) from hand_frames where source = 'egodex' and left_confidence is null"
    ).fetchone()[0]
    assert nulls == truths["part1/basic_pick_place/1"].recording.num_frames
    # Recordings flagged in provenance can be counted.
    flags = con.execute(
        """select count(*) filter (where json_extract(provenance, '$.all_zero_confidence_hands') is not null),
                  count(*) filter (where json_extract_string(provenance, '$.intrinsics') like 'default%')
           from recordings where source = 'egodex'"""
    ).fetchone()
    assert flags == (1, 1)


def test_sample_writer_takes_no_convention_from_the_reader():
    """The writer encodes Apple's format from its own literal tables, never the reader's."""
    import ast

    import openego_assets.samples.egodex as writer

    tree = ast.parse(Path(writer.__file__).read_text())
    imported = [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    imported += [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    assert not [m for m in imported if m.startswith("openego_assets.sources")], imported
    # Its table agrees with Apple's names for the canonical order (checked here, not shared).
    assert writer.side_names("left", writer.MANO21_SUFFIXES) == LEFT_JOINTS
    assert writer.side_names("right", writer.MANO21_SUFFIXES) == RIGHT_JOINTS


def test_all_zero_confidence_on_both_hands(sample, tmp_path):
    got = _read_left_zeroed(sample[0], tmp_path, "confidences", RIGHT_JOINTS, 0.0)
    assert json.loads(got.recording.provenance)["all_zero_confidence_hands"] == ["left", "right"]
    for hand in ("left", "right"):
        assert np.isnan(got.frames.confidence(hand)).all()
        np.testing.assert_array_equal(got.frames.visible(hand), np.isfinite(got.frames.joints(hand)).all(-1))
        assert got.frames.visible(hand).any()


def test_discovery_pairs_each_episode_with_its_video_and_annotation_by_name(tmp_path):
    """Discovery lists folders instead of testing each candidate file: a video or annotation is
    found exactly when its file exists (a link to nothing is no video), dotted names keep Path's
    suffix rules, and episodes at the root work."""
    for rel in [
        "a.hdf5", "a.mp4", "x/0.hdf5", "x/0.mp4", "x/1.hdf5", "x/a.b.hdf5", "x/notes.txt",
        "annotations/a.json", "annotations/x/0.json", "annotations/x/a.json", "annotations/x/1.txt",
    ]:  # fmt: skip
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("")
    (tmp_path / "x" / "1.mp4").symlink_to(tmp_path / "nowhere.mp4")
    found = {r.native_id: r.files for r in get_reader("egodex").discover(tmp_path)}
    x, ann = tmp_path / "x", tmp_path / "annotations"
    assert found == {
        "a": {"hdf5": tmp_path / "a.hdf5", "mp4": tmp_path / "a.mp4", "annotation": ann / "a.json"},
        "x/0": {"hdf5": x / "0.hdf5", "mp4": x / "0.mp4", "annotation": ann / "x" / "0.json"},
        "x/1": {"hdf5": x / "1.hdf5"},
        # Path("x/a.b").with_suffix(".json"): the annotation of a dotted name drops its last suffix.
        "x/a.b": {"hdf5": x / "a.b.hdf5", "annotation": ann / "x" / "a.json"},
    }
