"""Pydantic models of the canonical records; every reader, writer, SQL view and the API use these."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Annotated, Any, Literal

import pyarrow as pa
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from schemas.arrow_types import CONFIDENCE_TYPE, JOINTS_TYPE, VISIBLE_TYPE
from schemas.sources import SOURCE_IDS, Actor, Origin, Redistribution, Source, Split


class _Record(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=False, use_enum_values=True)


class Arrow:
    """`Annotated[T, Arrow(pa_type)]`: the column's Arrow type where the default mapping of T
    (str -> string, float -> float64, int -> int64, bool, datetime -> timestamp[us, UTC],
    list[str] -> list<string>, enums -> string) is not the stored one."""

    def __init__(self, type_: pa.DataType):
        self.type = type_


# The warehouse rows. Each model is the one definition of its table: schemas/tables.py derives
# the Arrow schema from it and sql/ the DuckDB view's columns from that (tests/test_schema.py).


class Recording(_Record):
    """One recording (episode/demo/sequence) of a source: the `recordings` table row.

    Readers build it with `openego_assets.recording.make_recording`, which derives the id,
    frame count, duration and license.
    """

    recording_id: str
    source: Source
    native_id: str
    task: str | None = None
    subject: str | None = None
    environment: str | None = None
    fps: float = Field(gt=0)
    num_frames: int = Field(ge=0)
    duration_s: float = Field(ge=0)
    width: Annotated[int | None, Arrow(pa.int32())] = None
    height: Annotated[int | None, Arrow(pa.int32())] = None
    intrinsics: Annotated[list[float] | None, Arrow(pa.list_(pa.float64(), 9))] = Field(
        default=None, description="3x3 pinhole K, row-major"
    )
    # Full camera model as JSON ({"model": "pinhole"} or e.g. a fisheye with its parameters):
    # the pinhole K alone cannot project fisheye images (HOT3D).
    camera_model: str | None = None
    video_uri: str | None = None
    raw_uri: str | None = Field(default=None, description="where the native files of this recording are")
    license_id: str
    # JSON: what the conversion did to this recording beyond the reader's defaults (a default
    # intrinsic used, hands estimated without depth, rows repaired and how many, which MANO
    # variant matched the shipped keypoints, ...). Null when nothing is worth saying.
    provenance: str | None = Field(
        default=None, description="JSON: what the conversion did beyond the reader's defaults"
    )

    @field_validator("intrinsics")
    @classmethod
    def _k_shape(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and len(v) != 9:
            raise ValueError(f"intrinsics must have 9 values (3x3 row-major), got {len(v)}")
        return v

    @model_validator(mode="after")
    def _id_is_source_and_native_id(self) -> Recording:
        if self.recording_id != f"{self.source}/{self.native_id}":
            raise ValueError(
                f"recording_id {self.recording_id!r} is not '<source>/<native id>' "
                f"({self.source!r}, {self.native_id!r})"
            )
        return self


class HandFrameRow(_Record):
    """One frame of a recording's hands: the `hand_frames` table row (written from HandFrames arrays)."""

    recording_id: str
    frame_index: Annotated[int, Arrow(pa.int32())]
    t_s: float
    source_ts_ns: int | None = None  # the source's own clock
    left_joints: Annotated[list[list[float]], Arrow(JOINTS_TYPE)]  # 21x3 float32, camera frame, m
    right_joints: Annotated[list[list[float]], Arrow(JOINTS_TYPE)]
    left_visible: Annotated[list[bool], Arrow(VISIBLE_TYPE)]
    right_visible: Annotated[list[bool], Arrow(VISIBLE_TYPE)]
    # The source's own per-joint tracking score (EgoDex); null for sources that have none.
    left_confidence: Annotated[list[float] | None, Arrow(CONFIDENCE_TYPE)] = None
    right_confidence: Annotated[list[float] | None, Arrow(CONFIDENCE_TYPE)] = None


class Primitive(_Record):
    """A timestamped language primitive: who does what to which objects, when."""

    primitive_id: str
    recording_id: str
    t_start: float
    t_end: float
    actor: Actor
    objects: list[str] = Field(default_factory=list)
    label: str
    origin: Origin
    # Free text on where the times and words come from, when `origin` alone does not say it
    # (e.g. CaptainCook4D steps were timed on the GoPro video, not the HoloLens clock).
    origin_detail: str | None = None

    @field_validator("recording_id")
    @classmethod
    def _well_formed_id(cls, v: str) -> str:
        source, sep, native = v.partition("/")
        if not sep or not native or source not in SOURCE_IDS:
            raise ValueError(f"recording_id {v!r} is not '<source>/<native id>' with a known source")
        return v

    @model_validator(mode="after")
    def _ends_after_it_starts(self) -> Primitive:
        if not self.t_end >= self.t_start:  # also refuses NaN
            raise ValueError(
                f"primitive {self.primitive_id} ends ({self.t_end}) before it starts ({self.t_start})"
            )
        return self


# --- primitive verification (issue 12) ---------------------------------------------------------


class PrimitiveScore(_Record):
    """How well a primitive agrees with what the hands do, and its refined span: `primitive_scores`.

    One row per primitive of every origin (openego_assets/annotation/scoring.py). The primitive's
    own row keeps its original span and actor; the refinement lives here, beside the scores.
    """

    primitive_id: str
    recording_id: str
    origin: Origin
    actor: Actor
    # Named hand's share of the motion in the span (single hand), or the balance of the two
    # hands (both_hands); null for `person` or when neither hand moves.
    actor_agreement: float | None = None
    # The acting hand's motion onset (its reach toward the named object when tracked) minus t_start.
    onset_drift_s: float | None = None
    end_drift_s: float | None = None  # nearest motion offset of the acting hand minus t_end (not judged)
    coverage: float = Field(ge=0.0, le=1.0)  # share of the span's frames with the actor's wrist visible
    actor_ok: bool | None = None  # actor_agreement at or above its threshold, or the object evidence says so
    boundaries_ok: bool | None = None  # |onset_drift_s| within its threshold
    refined: bool = False  # the refinement changed the span or the actor
    t_start_refined: float
    t_end_refined: float
    actor_refined: Actor
    scorer: str


class LicenseInfo(_Record):
    """A source's license: the `license_manifest` table row (facts in openego_assets/licenses.py)."""

    source: Source
    license_id: str
    license_url: str
    attribution: str
    commercial_use: bool
    derivatives_allowed: bool
    redistribution: Redistribution
    notes: str = ""


class SplitRow(_Record):
    """Which split a recording is in: the `splits` table row."""

    recording_id: str
    split: Split


# --- tasks (issue 12: uniform tasks) ---------------------------------------------------------


class TaskTextOrigin(StrEnum):
    SOURCE_NAME = "source_name"  # normalized from the source's own task name
    SOURCE_ID = "source_id"  # the source gives only an id; the text is that id, unchanged
    NONE = "none"  # the source gives no task for this recording


class TaskRow(_Record):
    """A recording's task, the source's words and ours: the `tasks` table row
    (built by openego_assets.tasks from the recordings; used by the API's `task` filter)."""

    recording_id: str
    source_task_id: str | None = Field(default=None, description="the source's own task id, if any")
    source_task_name: str | None = Field(default=None, description="the source's own task name, as given")
    task_text: str | None = Field(
        default=None,
        description="normalized: lower-case words, no underscores (the id where no name is known)",
    )
    task_text_origin: TaskTextOrigin
    notes: str | None = Field(default=None, description="why the text is what it is, when not plain")


class QuarantineEntry(_Record):
    """A recording (or file) refused as bad data: the `quarantine` table row."""

    source: Source
    recording_id: str | None
    file: str
    reason: str
    quarantined_at: datetime


class EvaluationMetricRow(_Record):
    """A model's held-out error at one horizon (overall, for one source, or for one primitive actor):
    `evaluation_metrics`."""

    model_id: str
    horizon: Annotated[int, Arrow(pa.int32())]
    aed: float
    fed: float
    dtw: float
    n_windows: int
    source: str | None = None  # null on overall and per-actor rows
    # Actor of the primitive behind the window's prompt (left_hand, ..., no_primitive); null on
    # overall and per-source rows.
    actor: str | None = None


class SourceRoot(_Record):
    """One place to read a source from: which reader, which directory."""

    reader: str
    root: str
    options: dict[str, Any] = Field(
        default_factory=dict, description="reader settings, e.g. a confidence threshold"
    )


DEFAULT_DATA_DIR = "data/demo"  # the one default data directory (settings, CLI, API, training)


class PlatformConfig(_Record):
    """Where the warehouse lives and where each source is read from (the YAML config's mapping)."""

    data_dir: str = DEFAULT_DATA_DIR
    sources: dict[str, list[SourceRoot]] = Field(default_factory=dict)
    split_seed: int = 0
    heldout_fraction: float = Field(default=0.1, ge=0.0, lt=1.0)
    split_by: Literal["recording", "subject", "environment"] = "recording"
    mano_model_dir: str | None = Field(
        default=None,
        description="folder with MANO_RIGHT.pkl / MANO_LEFT.pkl (never shipped); reaches the HOI4D and "
        "HO-Cap readers unless a root's own `mano_model_dir` option overrides it",
    )
