"""The direct HDF5 metadata parser agrees with libhdf5 (h5py) or declines; it never guesses."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from real_fixtures import real_fixture

from openego_assets.hdf5_layout import H5Layout, Unsupported
from openego_assets.samples import get_writer
from openego_assets.sources import egodex
from openego_assets.sources.egodex import EgoDexReader, decode_attr


def _layout(path) -> H5Layout:
    return H5Layout(path.read_bytes())


def _h5py_attrs(path) -> dict:
    with h5py.File(path, "r") as f:
        return {k: decode_attr(v) for k, v in f.attrs.items()}


@pytest.fixture(scope="module")
def episodes(tmp_path_factory):
    root = tmp_path_factory.mktemp("egodex_layout")
    get_writer("egodex")(root, seed=5, num_recordings=4, duration_s=1.5, render_video=False)
    return sorted(root.rglob("*.hdf5"))


def test_sample_episodes_read_directly_and_equal_h5py(episodes):
    reader = EgoDexReader()
    for path in episodes:
        direct = egodex._read_arrays_direct(path)  # raises Unsupported if it would fall back
        with h5py.File(path, "r") as f:
            via_h5py = reader._read_arrays(f, path)
        for name, a, b in zip(("camera", "world", "conf", "attrs", "K"), direct, via_h5py, strict=True):
            if name == "attrs" or a is None:
                assert a == b, name
            else:
                assert a.dtype == b.dtype and a.shape == b.shape, name
                np.testing.assert_array_equal(a, b, err_msg=name)


def test_groups_datasets_and_attribute_kinds_equal_h5py(tmp_path):
    path = tmp_path / "kinds.h5"
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        g = f.create_group("many")
        for i in range(300):  # far past one symbol table node: a multi-level B-tree
            g.create_dataset(f"d{i:03d}", data=rng.normal(size=(i % 7 + 1, 3)).astype(np.float32))
        f["f64"] = rng.normal(size=(4, 4))
        f["i32"] = np.arange(12, dtype=np.int32).reshape(3, 4)
        f["scalar"] = np.float32(2.5)
        f.attrs["vlen"] = "a variable-length string, ünïcode"
        f.attrs["fixed"] = np.bytes_(b"fixed bytes")
        f.attrs["empty"] = ""
        f.attrs["int"] = 7
        f.attrs["float"] = 0.25
        f.attrs["ints"] = np.arange(3)
        f.attrs["strings"] = ["x", "yz"]
    lay = _layout(path)
    root = lay.links(lay.root)
    with h5py.File(path, "r") as f:
        assert sorted(root) == sorted(f.keys())
        many = lay.links(root["many"])
        assert sorted(many) == sorted(f["many"].keys())
        for name in ("d000", "d137", "d299"):
            np.testing.assert_array_equal(lay.array(many[name]), f["many"][name][()])
        for name in ("f64", "i32", "scalar"):
            got = lay.array(root[name])
            assert got.dtype == f[name].dtype
            np.testing.assert_array_equal(got, f[name][()])
    assert {k: decode_attr(v) for k, v in lay.attrs(lay.root).items()} == _h5py_attrs(path)


def test_dtype_mismatch_is_declined(tmp_path):
    path = tmp_path / "f64.h5"
    with h5py.File(path, "w") as f:
        f["x"] = np.zeros((2, 4, 4))
    lay = _layout(path)
    with pytest.raises(Unsupported, match="dtype"):
        lay.array(lay.links(lay.root)["x"], np.dtype("<f4"))


@pytest.mark.parametrize(
    "make",
    [
        pytest.param(lambda p: h5py.File(p, "w", libver="latest"), id="latest-format"),
        pytest.param(lambda p: h5py.File(p, "w", userblock_size=512), id="user-block"),
    ],
)
def test_other_file_formats_are_declined(tmp_path, make):
    path = tmp_path / "other.h5"
    with make(path) as f:
        f["g/x"] = np.zeros(3, np.float32)
    with pytest.raises(Unsupported):
        lay = _layout(path)
        lay.array(lay.links(lay.links(lay.root)["g"])["x"])


def test_chunked_compressed_and_unallocated_data_are_declined(tmp_path):
    path = tmp_path / "chunked.h5"
    with h5py.File(path, "w") as f:
        f.create_dataset("gz", data=np.zeros((64, 4), np.float32), compression="gzip", chunks=True)
        f.create_dataset("never_written", shape=(8,), dtype=np.float32)
    lay = _layout(path)
    root = lay.links(lay.root)
    for name in ("gz", "never_written"):
        with pytest.raises(Unsupported):
            lay.array(root[name])


def test_truncated_file_is_declined_not_misread(episodes, tmp_path):
    data = episodes[0].read_bytes()
    path = tmp_path / "truncated.hdf5"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(egodex._DIRECT_FAILURES):
        egodex._read_arrays_direct(path)


def test_reader_falls_back_to_h5py_for_a_latest_format_episode(episodes, tmp_path):
    """The same episode rewritten in HDF5's newest format reads identically (via libhdf5)."""
    src = episodes[0]
    dst = tmp_path / "part1" / src.parent.name / src.name
    dst.parent.mkdir(parents=True)
    with h5py.File(src, "r") as a, h5py.File(dst, "w", libver="latest") as b:
        for k, v in a.attrs.items():
            b.attrs[k] = v

        def copy(name, obj):  # returns None: a non-None return would stop visititems
            if isinstance(obj, h5py.Dataset):
                b.create_dataset(name, data=obj[()])

        a.visititems(copy)
    with pytest.raises(egodex._DIRECT_FAILURES):
        egodex._read_arrays_direct(dst)
    reader = EgoDexReader(read_annotations=False)
    got = reader.read(next(reader.discover(tmp_path)))
    ref = next(r for r in reader.discover(src.parents[2]) if r.path == src)
    want = reader.read(ref)
    for hand in ("left", "right"):
        np.testing.assert_array_equal(got.frames.visible(hand), want.frames.visible(hand))
        np.testing.assert_array_equal(got.frames.joints(hand), want.frames.joints(hand))
    assert got.primitives[0].label == want.primitives[0].label


def test_real_release_files_written_by_others_agree_with_h5py():
    """The OpenEgo release's own HDF5 files: every numeric dataset reads the same as h5py,
    string datasets are declined, attributes agree."""
    files = sorted(real_fixture("openego_release", "HO-Cap", "demo_0000").glob("*.hdf5"))
    assert len(files) == 3
    numeric = 0
    for path in files:
        lay = _layout(path)
        root = lay.links(lay.root)
        with h5py.File(path, "r") as f:
            assert sorted(root) == sorted(f.keys())
            for name, addr in root.items():
                if f[name].dtype.kind in "fiu":
                    got = lay.array(addr)
                    assert got.dtype == f[name].dtype
                    np.testing.assert_array_equal(got, f[name][()])
                    numeric += 1
                else:
                    with pytest.raises(Unsupported, match="not a number"):
                        lay.array(addr)
        assert {k: decode_attr(v) for k, v in lay.attrs(lay.root).items()} == _h5py_attrs(path)
    assert numeric >= 15
