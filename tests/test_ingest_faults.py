"""Fault injection into `openego ingest`: failures end the command within seconds with a one-line
cause, interrupts leave every source wholly old or wholly new, only bad data is quarantined, roots
are set rather than piled up. Small samples, bounded time, no network."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import duckdb
import pytest
import yaml

from openego_assets import ingest, warehouse
from openego_assets.errors import SharedFileError
from openego_assets.samples import write_samples
from schemas.records import SourceRoot

OPENEGO = str(Path(sys.executable).parent / "openego")
ENV = os.environ | {"COLUMNS": "400", "NO_COLOR": "1"}
QUICK_S = 30  # "within seconds" on a loaded 2-core machine: start-up is ~3 s of it


def run(*args, env=None, timeout=120, python_prelude=None):
    """The real command line; with `python_prelude`, the same app after that code ran (a stand-in
    reader patched in the process)."""
    cmd = [OPENEGO, *args]
    if python_prelude:
        code = python_prelude + "\nfrom orchestration.cli import app\napp()\n"
        cmd = [sys.executable, "-c", code, *args]
    t0 = time.monotonic()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env or ENV)
    p.seconds = time.monotonic() - t0
    return p


def _error_line(p) -> str:
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert lines and lines[0].startswith("error:"), p.stderr[-3000:]
    assert "Traceback" not in lines[0]
    return lines[0]


def _orphans(data_dir: Path) -> list:
    con = duckdb.connect(str(data_dir / "openego.duckdb"), read_only=True)
    try:
        return con.execute(
            """
            select 'primitives', recording_id from primitives anti join recordings using (recording_id)
            union all select 'splits', recording_id from splits anti join recordings using (recording_id)
            union all select 'hand_frames', recording_id from (select distinct recording_id from hand_frames)
                anti join recordings using (recording_id)
            """
        ).fetchall()
    finally:
        con.close()


def _state(data_dir: Path, source: str) -> dict:
    return {
        t: sorted(set(warehouse.read_table(data_dir, t, [source])["recording_id"].to_pylist()))
        for t in ("recordings", "hand_frames", "primitives", "splits")
    }


# --- failures exit within seconds, cause first ------------------------------------------------


def test_a_reader_bug_fails_the_step_fast_with_a_one_line_cause_and_publishes_nothing(tmp_path):
    """Dagster re-raises an error chained to itself; the command must still exit (it used to spin
    forever in the pretty traceback printer) and must not quarantine a bug as bad data."""
    write_samples("hocap", tmp_path / "root", seed=1)
    data_dir = tmp_path / "wh"
    assert (
        run(
            "ingest", "--source", "hocap", "--root", str(tmp_path / "root"), "--data-dir", str(data_dir)
        ).returncode
        == 0
    )
    before = _state(data_dir, "hocap")
    prelude = textwrap.dedent(
        """
        from openego_assets.sources.hocap import HOCapReader
        def read(self, ref):
            raise ZeroDivisionError("stand-in reader bug")
        HOCapReader.read = read
        """
    )
    p = run(
        "ingest",
        "--source",
        "hocap",
        "--root",
        str(tmp_path / "root"),
        "--data-dir",
        str(data_dir),
        "--force",  # the files did not change: only a forced re-read reaches the broken reader
        python_prelude=prelude,
    )
    assert p.returncode == 1, p.stderr[-2000:]
    assert p.seconds < QUICK_S
    line = _error_line(p)
    assert "ZeroDivisionError: stand-in reader bug" in line and "bug in the reader" in line
    assert "published nothing" in line
    assert "Traceback (most recent call last)" in p.stderr  # the plain traceback follows
    assert _state(data_dir, "hocap") == before  # nothing published, nothing quarantined
    assert warehouse.read_table(data_dir, "quarantine", ["hocap"]).num_rows == 0


def test_a_moved_root_fails_fast_naming_the_config_file_and_roots_can_be_fixed(tmp_path):
    write_samples("hocap", tmp_path / "A", seed=1)
    data_dir = tmp_path / "wh"
    args = ("--data-dir", str(data_dir))
    assert run("ingest", "--source", "hocap", "--root", str(tmp_path / "A"), *args).returncode == 0
    # The same data under a second path replaces the root: no bogus "duplicate" quarantine.
    (tmp_path / "A").rename(tmp_path / "B")
    p = run("ingest", "--source", "hocap", "--root", str(tmp_path / "B"), *args)
    assert p.returncode == 0, p.stderr
    cfg = yaml.safe_load((data_dir / "openego.yaml").read_text())
    assert [r["root"] for r in cfg["sources"]["hocap"]] == [str(tmp_path / "B")]
    assert warehouse.read_table(data_dir, "quarantine", ["hocap"]).num_rows == 0
    # --add-root adds; a root that then disappears is an error naming the config file.
    (tmp_path / "C").mkdir()
    assert (
        run("ingest", "--source", "hocap", "--root", str(tmp_path / "C"), "--add-root", *args).returncode == 0
    )
    (tmp_path / "C").rmdir()
    p = run("ingest", "--source", "hocap", "--root", str(tmp_path / "B"), "--add-root", *args)
    assert p.returncode == 1 and p.seconds < QUICK_S
    line = _error_line(p)
    assert str(tmp_path / "C") in line and str(data_dir / "openego.yaml") in line
    assert "openego roots remove hocap" in line
    listed = run("roots", "list", *args).stdout
    assert "MISSING" in listed and str(tmp_path / "B") in listed
    assert run("roots", "remove", "hocap", str(tmp_path / "C"), *args).returncode == 0
    cfg = yaml.safe_load((data_dir / "openego.yaml").read_text())
    assert [r["root"] for r in cfg["sources"]["hocap"]] == [str(tmp_path / "B")]
    assert run("roots", "remove", "hocap", str(tmp_path / "nope"), *args).returncode != 0


def test_a_missing_hand_model_fails_with_what_to_build_not_a_quarantine(tmp_path):
    write_samples("captaincook4d", tmp_path / "root", seed=1)
    data_dir = tmp_path / "wh"
    env = ENV | {"OPENEGO_MODEL_DIR": str(tmp_path / "no-models")}
    p = run(
        "ingest",
        "--source",
        "captaincook4d",
        "--root",
        str(tmp_path / "root"),
        "--data-dir",
        str(data_dir),
        env=env,
    )
    assert p.returncode == 1 and p.seconds < QUICK_S, p.stderr[-2000:]
    line = _error_line(p)
    assert "python -m openego_assets.detection.model" in line and "OPENEGO_MODEL_DIR" in line
    assert warehouse.read_table(data_dir, "quarantine").num_rows == 0
    assert warehouse.read_table(data_dir, "recordings").num_rows == 0


def test_a_mano_folder_asked_for_and_absent_fails_the_source(tmp_path):
    write_samples("hoi4d", tmp_path / "root", seed=1)
    roots = [
        SourceRoot(
            reader="hoi4d", root=str(tmp_path / "root"), options={"mano_model_dir": str(tmp_path / "x")}
        )
    ]
    with pytest.raises(ingest.IngestError, match="MANO_RIGHT.pkl"):
        ingest.ingest_source(tmp_path / "wh", "hoi4d", roots)
    assert warehouse.read_table(tmp_path / "wh", "recordings").num_rows == 0


def test_a_corrupt_shared_file_fails_the_source_once_and_others_still_ingest(
    release_sample, tmp_path, monkeypatch
):
    """Chosen behaviour: SharedFileError fails the source's step with one error (nothing of the
    source published, its previous state kept); other sources under the same root ingest."""
    from openego_assets.sources.openego_release import OpenEgoReleaseReader

    root, _ = release_sample
    data_dir = tmp_path / "wh"
    roots = [SourceRoot(reader="openego_release", root=str(root))]
    ingest.ingest_source(data_dir, "holoassist", roots)
    before = _state(data_dir, "holoassist")
    real_read = OpenEgoReleaseReader.read

    def read(self, ref):
        if ref.source == "holoassist":
            raise SharedFileError(root / "data-annotation-trainval-v1_1.json", "JSON does not parse")
        return real_read(self, ref)

    monkeypatch.setattr(OpenEgoReleaseReader, "read", read)
    with pytest.raises(ingest.IngestError) as e:
        ingest.ingest_source(data_dir, "holoassist", roots, force=True)  # same files: force a re-read
    assert "data-annotation-trainval-v1_1.json" in str(e.value) and "JSON does not parse" in str(e.value)
    assert _state(data_dir, "holoassist") == before
    assert warehouse.read_table(data_dir, "quarantine", ["holoassist"]).num_rows == 0  # no row per recording
    assert ingest.ingest_source(data_dir, "hocap", roots).recordings == 2


def test_quarantine_above_the_configured_rate_is_an_error(release_sample, tmp_path, monkeypatch):
    from openego_assets.errors import ReaderError
    from openego_assets.sources.openego_release import OpenEgoReleaseReader

    root, _ = release_sample
    roots = [SourceRoot(reader="openego_release", root=str(root))]

    def read(self, ref):
        raise ReaderError(ref.path, "stand-in bad file")

    monkeypatch.setattr(OpenEgoReleaseReader, "read", read)
    with pytest.raises(ingest.IngestError, match=r"2 of 2 recordings quarantined, more than the allowed 50%"):
        ingest.ingest_source(tmp_path / "wh", "hot3d", roots, max_quarantine_fraction=0.5)
    assert warehouse.read_table(tmp_path / "wh", "quarantine").num_rows == 0
    res = ingest.ingest_source(tmp_path / "wh", "hot3d", roots, max_quarantine_fraction=1.0)
    assert len(res.quarantined) == 2


def test_a_name_that_is_not_utf8_quarantines_that_recording_only(tmp_path):
    root = tmp_path / "root"
    write_samples("egodex", root, seed=1)
    task = next(p for p in root.rglob("*") if p.is_dir() and any(p.glob("*.hdf5")))
    n_good = sum(1 for _ in root.rglob("*.hdf5")) - sum(1 for _ in task.glob("*.hdf5"))
    os.rename(task, os.fsencode(task) + b"\xff")
    data_dir = tmp_path / "wh"
    p = run("ingest", "--source", "egodex", "--root", str(root), "--data-dir", str(data_dir))
    assert p.returncode == 0 and p.seconds < 120, p.stderr[-2000:]
    assert warehouse.read_table(data_dir, "recordings").num_rows == n_good
    q = warehouse.read_table(data_dir, "quarantine").to_pylist()
    assert q and all("not valid UTF-8" in r["reason"] and "\\udcff" in r["reason"] for r in q)


# --- interrupts ------------------------------------------------------------------------------


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupt_leaves_each_source_wholly_old_or_wholly_new(tmp_path, sig):
    root = tmp_path / "root"
    write_samples("openego_release", root, seed=3, num_recordings=2)
    data_dir = tmp_path / "wh"
    args = ("ingest", "--source", "openego_release", "--root", str(root), "--data-dir", str(data_dir))
    assert run(*args).returncode == 0
    sources = sorted(set(warehouse.read_table(data_dir, "recordings")["source"].to_pylist()))
    old = {s: _state(data_dir, s) for s in sources}
    for demo in sorted(root.glob("*/demo_0001")):
        for f in demo.iterdir():
            f.unlink()
        demo.rmdir()
    for h5 in sorted(root.glob("EgoDex/**/1.hdf5")):
        h5.unlink()
    # Started in its own process group (like a shell job), so the signal reaches only the command.
    p = subprocess.Popen(
        [OPENEGO, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
        start_new_session=True,
    )
    try:
        for line in p.stdout:  # interrupt once the first source is published: the rest is mid-way
            if line.startswith("published "):
                break
        t0 = time.monotonic()
        os.kill(p.pid, sig)
        out, err = p.communicate(timeout=60)
        exit_s = time.monotonic() - t0
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err[-2000:]
    assert exit_s < 10, exit_s
    assert "interrupted — published [" in err
    published = err.split("published ", 1)[1].split(";")[0]
    warehouse.refresh_catalog(data_dir)
    assert _orphans(data_dir) == []
    n_new = 0
    for s in sources:
        now = _state(data_dir, s)
        if now != old[s]:
            n_new += 1
            assert f"'{s}'" in published, (s, published)  # said so
            assert len(now["recordings"]) == len(old[s]["recordings"]) - 1
        assert set(now["hand_frames"]) == set(now["recordings"])
    assert 1 <= n_new < len(sources)
    assert not [
        q for q in (data_dir / "warehouse").iterdir() if q.name.startswith((".tmp", ".old", ".publish"))
    ]


def test_an_error_chained_to_itself_is_cut_so_tracebacks_end():
    """What Dagster re-raises: the user's error, whose context's cause is the error itself."""
    import traceback

    from orchestration.runner import break_cycles, root_cause

    user = ValueError("bad")
    wrapper = RuntimeError("step failed")
    wrapper.__cause__ = user
    user.__context__ = wrapper
    assert root_cause(user) is user
    break_cycles(user)
    seen, e = set(), user
    while e is not None:
        assert id(e) not in seen
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    assert "ValueError: bad" in "".join(traceback.format_exception(user))
