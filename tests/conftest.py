"""Shared fixtures: the real fixtures folder, a written release sample, a Dagster-built warehouse."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def release_sample(tmp_path_factory) -> tuple[Path, dict]:
    """Two demos per benchmark in the release layout (one with video each), and their truth by id."""
    from openego_assets.samples.openego_release import write_samples

    root = tmp_path_factory.mktemp("release")
    truths = write_samples(root, seed=7, num_recordings=2, duration_s=6.0, video=True)
    return root, {t.recording_id: t for t in truths}


@pytest.fixture(scope="session")
def egodex_sample(tmp_path_factory) -> Path:
    """Six EgoDex-layout recordings (tests copy the folder before they change it)."""
    from openego_assets.samples import write_samples

    root = tmp_path_factory.mktemp("egodex") / "root"
    write_samples("egodex", root, seed=0, num_recordings=6)
    return root


@pytest.fixture()
def egodex_reads(monkeypatch) -> list[str]:
    """The recording ids each EgoDex read was asked for, in order."""
    from openego_assets.sources.egodex import EgoDexReader

    got: list[str] = []
    real = EgoDexReader.read

    def read(self, ref):
        got.append(ref.recording_id)
        return real(self, ref)

    monkeypatch.setattr(EgoDexReader, "read", read)
    return got


@pytest.fixture(scope="session")
def hand_model():
    """The real HandLandmarker model, built from the mediapipe 0.10.21 wheel once."""
    from openego_assets.detection.model import ensure_model

    return ensure_model()


@pytest.fixture()
def dagster_instance():
    from dagster import DagsterInstance

    with DagsterInstance.ephemeral() as inst:
        yield inst


@pytest.fixture(scope="session", autouse=True)
def _hand_model_dir():
    """The tests are an edge: the platform's `model_dir` setting (OPENEGO_MODEL_DIR; the Makefile
    sets it) becomes the detection code's default, as the CLI passes it to the readers."""
    from openego_assets.detection import model
    from orchestration.settings import Settings

    configured = Settings().model_dir
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(model, "default_model_dir", lambda: configured)
        yield configured


@pytest.fixture(autouse=True)
def _no_user_config(monkeypatch):
    # Tests never pick up a developer's OPENEGO_* settings (the hand-model folder excepted).
    for var in ("OPENEGO_CONFIG", "OPENEGO_DATA_DIR", "OPENEGO_MANO_DIR", "OPENEGO_MAX_QUARANTINE_FRACTION"):
        monkeypatch.delenv(var, raising=False)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
