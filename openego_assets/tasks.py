"""The `tasks` table: per recording, the source's task id and name and one normalized task text.

What each reader puts in `Recording.task`, and what the source's id is:

- captaincook4d: the recipe name (`activity_name`); the id is the activity id, the first part of
  the recording id `<activity>_<n>`.
- hoi4d: the task definition's text, else `<Category> T<n>` (no definitions file); the id is the
  `C<k>/T<n>` segments of the native id.
- holoassist: the session's `taskType` (a name, no id).
- egodex: the task folder (`add_remove_lid`): a name written as an id; the text is its words.
- hocap: `task_<n>`, an id with no public map to names: the text stays the id, and says so.
  (The OpenEgo release's HO-Cap demos carry a sentence instead: that is a name.)
- hot3d: no task.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path

import pyarrow as pa

from openego_assets import warehouse
from schemas.records import TaskRow, TaskTextOrigin
from schemas.tables import TASKS

_HOCAP_ID = re.compile(r"task_\d+")
_HOI4D_FALLBACK = re.compile(r"\S+ T\d+")  # "<Category> T<n>": no task definitions file
_CAMEL = re.compile(r"(?<=[a-z])(?=[A-Z])")
_NOT_WORD = re.compile(r"[^\w']+")  # keeps letters, digits and apostrophes (don't, chef's)


def normalize_task_text(name: str) -> str:
    """Lower-case words: underscores, camel case and punctuation become single spaces."""
    words = _NOT_WORD.sub(" ", _CAMEL.sub(" ", name).replace("_", " ")).lower().split()
    return " ".join(w.strip("'") for w in words if w.strip("'"))


def _source_task_id(source: str, native_id: str, task: str | None) -> str | None:
    if source == "captaincook4d":
        m = re.fullmatch(r"(\d+)_\d+", native_id)
        return m.group(1) if m else None
    if source == "hoi4d":
        parts = [p for p in native_id.split("/") if re.fullmatch(r"[CT]\d+", p)]
        return "/".join(parts) if parts else None
    if source == "egodex" or (source == "hocap" and task is not None and _HOCAP_ID.fullmatch(task)):
        return task
    return None


def task_row(source: str, recording_id: str, native_id: str, task: str | None) -> TaskRow:
    """The tasks row of one recording, from its recordings-row fields."""
    task_id = _source_task_id(source, native_id, task)
    if task is None or not task.strip():
        return TaskRow(
            recording_id=recording_id,
            source_task_id=task_id,
            task_text_origin=TaskTextOrigin.NONE,
            notes="the source gives no task for this recording",
        )
    if source == "hocap" and _HOCAP_ID.fullmatch(task):
        return TaskRow(
            recording_id=recording_id,
            source_task_id=task,
            task_text=task,
            task_text_origin=TaskTextOrigin.SOURCE_ID,
            notes="id only: no public map from HO-Cap task ids to names",
        )
    notes = None
    if source == "egodex":
        notes = "name from the task folder, underscores read as spaces"
    elif source == "hoi4d" and _HOI4D_FALLBACK.fullmatch(task):
        notes = "category name and task number: no task definitions file was given"
    return TaskRow(
        recording_id=recording_id,
        source_task_id=task_id,
        source_task_name=task,
        task_text=normalize_task_text(task),
        task_text_origin=TaskTextOrigin.SOURCE_NAME,
        notes=notes,
    )


def task_rows(rows: Iterable[dict]) -> list[TaskRow]:
    """Tasks rows of recordings rows (dicts with source, recording_id, native_id, task)."""
    return [task_row(r["source"], r["recording_id"], r["native_id"], r.get("task")) for r in rows]


def tasks_table(recordings: pa.Table) -> pa.Table:
    """The `tasks` table of a `recordings` table, in its row order."""
    rows = recordings.select(["source", "recording_id", "native_id", "task"]).to_pylist()
    return pa.Table.from_pylist([t.model_dump() for t in task_rows(rows)], schema=TASKS)


def read_task_texts(data_dir: str | Path, sources: Iterable[str] | None = None) -> dict[str, str]:
    """recording_id -> task_text from the warehouse's tasks table (empty where it has none)."""
    t = warehouse.read_table(data_dir, "tasks", sources).select(["recording_id", "task_text"])
    return {r: x for r, x in zip(*(t[c].to_pylist() for c in t.column_names), strict=True) if x}
