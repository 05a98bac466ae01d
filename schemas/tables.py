"""Arrow schemas of the warehouse tables, derived from the one definition of each row in
schemas/records.py; the SQL views' columns are derived from these (sql.views_sql)."""

from __future__ import annotations

import types
import typing
from datetime import datetime
from enum import Enum

import pyarrow as pa
from pydantic import BaseModel

from schemas.arrow_types import CONFIDENCE_TYPE, JOINTS_TYPE, VISIBLE_TYPE
from schemas.records import (
    Arrow,
    EvaluationMetricRow,
    HandFrameRow,
    LicenseInfo,
    Primitive,
    PrimitiveScore,
    QuarantineEntry,
    Recording,
    SplitRow,
    TaskRow,
)

__all__ = ["CONFIDENCE_TYPE", "JOINTS_TYPE", "VISIBLE_TYPE", "TABLES", "UNPARTITIONED", "ROW_MODELS"]

_SCALARS: dict[type, pa.DataType] = {
    str: pa.string(),
    float: pa.float64(),
    int: pa.int64(),
    bool: pa.bool_(),
    datetime: pa.timestamp("us", tz="UTC"),
}


def _arrow_type(annotation: typing.Any) -> pa.DataType:
    """The default Arrow type of a Python annotation (Optional unwrapped, enums as strings)."""
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        if len(args) != 1:
            raise TypeError(f"no Arrow type for the union {annotation}")
        return _arrow_type(args[0])
    if typing.get_origin(annotation) is list:
        return pa.list_(_arrow_type(args[0]))
    if isinstance(annotation, type) and issubclass(annotation, Enum):
        return pa.string()
    if annotation in _SCALARS:
        return _SCALARS[annotation]
    raise TypeError(f"no Arrow type for {annotation}: annotate the field with Arrow(...)")


def arrow_schema(model: type[BaseModel]) -> pa.Schema:
    """The table's Arrow schema: one nullable column per model field, in field order."""
    fields = []
    for name, info in model.model_fields.items():
        explicit = [m for m in info.metadata if isinstance(m, Arrow)]
        fields.append(pa.field(name, explicit[0].type if explicit else _arrow_type(info.annotation)))
    return pa.schema(fields)


# Table name -> its row model. Each table is a Parquet dataset under <data-dir>/warehouse/<table>/,
# hive-partitioned by source (source=<id>/...) except the ones listed in UNPARTITIONED.
ROW_MODELS: dict[str, type[BaseModel]] = {
    "recordings": Recording,
    "hand_frames": HandFrameRow,
    "primitives": Primitive,
    "license_manifest": LicenseInfo,
    "splits": SplitRow,
    "quarantine": QuarantineEntry,
    "evaluation_metrics": EvaluationMetricRow,
    "tasks": TaskRow,
    # issue 12: primitive verification
    "primitive_scores": PrimitiveScore,
}
TABLES: dict[str, pa.Schema] = {name: arrow_schema(m) for name, m in ROW_MODELS.items()}
UNPARTITIONED: frozenset[str] = frozenset({"evaluation_metrics"})

RECORDINGS = TABLES["recordings"]
HAND_FRAMES = TABLES["hand_frames"]
PRIMITIVES = TABLES["primitives"]
LICENSE_MANIFEST = TABLES["license_manifest"]
SPLITS = TABLES["splits"]
TASKS = TABLES["tasks"]
QUARANTINE = TABLES["quarantine"]
EVALUATION_METRICS = TABLES["evaluation_metrics"]
PRIMITIVE_SCORES = TABLES["primitive_scores"]
