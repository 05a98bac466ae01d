from __future__ import annotations

import io
import json
from typing import Annotated, Literal

import numpy as np
import orjson
import pyarrow as pa
import pyarrow.parquet as pq
from fastapi import APIRouter, Header, HTTPException, Query
from fastapi import Path as PathParam
from fastapi.responses import Response

from api.deps import AccessDep, ServiceDep
from api.frames import FRAME_COLUMNS
from api.index import ClipRow, check_deadline
from api.models import ClipJoints
from api.routes.clips import SPANS_DESCRIPTION, SpansParam
from api.work import run_work
from openego_assets.arrow_utils import fixed_to_numpy
from schemas.joints import JOINT_NAMES, NUM_JOINTS

router = APIRouter(tags=["joints"])

ARROW_TYPE = "application/vnd.apache.arrow.stream"
PARQUET_TYPES = ("application/vnd.apache.parquet", "application/x-parquet")
Format = Literal["json", "arrow", "parquet"]


def choose_format(fmt: str | None, accept: str | None) -> str:
    if fmt is not None:
        return fmt
    accept = (accept or "").lower()
    if ARROW_TYPE in accept:
        return "arrow"
    if any(t in accept for t in PARQUET_TYPES):
        return "parquet"
    return "json"


def _joints_json(clip: ClipRow, table: pa.Table) -> bytes:
    """JSON with null for a joint that has no value (orjson writes NaN as null, never a number)."""
    lj = fixed_to_numpy(table["left_joints"], (NUM_JOINTS, 3), np.float32)
    rj = fixed_to_numpy(table["right_joints"], (NUM_JOINTS, 3), np.float32)
    lv = fixed_to_numpy(table["left_visible"], (NUM_JOINTS,), bool)
    rv = fixed_to_numpy(table["right_visible"], (NUM_JOINTS,), bool)
    fi = table["frame_index"].to_pylist()
    ts = table["t_s"].to_pylist()
    frames = [
        {
            "frame_index": fi[i],
            "t_s": ts[i],
            "left_joints": lj[i],
            "right_joints": rj[i],
            "left_visible": lv[i],
            "right_visible": rv[i],
        }
        for i in range(table.num_rows)
    ]
    body = {
        "clip_id": clip.clip_id,
        "recording_id": clip.recording_id,
        "source": clip.source,
        "t_start": clip.t_start,
        "t_end": clip.t_end,
        "joint_names": list(JOINT_NAMES),
        "frames": frames,
    }
    return orjson.dumps(body, option=orjson.OPT_SERIALIZE_NUMPY)


def _with_meta(clip: ClipRow, table: pa.Table) -> pa.Table:
    meta = {
        "clip_id": clip.clip_id,
        "recording_id": clip.recording_id,
        "source": clip.source,
        "t_start": repr(clip.t_start),
        "t_end": repr(clip.t_end),
        "joint_names": json.dumps(list(JOINT_NAMES)),
        "frame": "camera (OpenCV: x right, y down, z forward), meters",
    }
    return table.replace_schema_metadata(meta)


@router.get(
    "/v1/clips/{clip_id}/joints",
    operation_id="clip_joints",
    response_model=ClipJoints,
    summary="the clip's frames: both hands' 21 joints in the camera frame, with visibility",
    description=f"JSON by default; Arrow IPC stream with `Accept: {ARROW_TYPE}` or `?format=arrow`, "
    f"Parquet with `Accept: {PARQUET_TYPES[0]}` or `?format=parquet`. 404 for a clip this key "
    "may not see, whether it exists or not (the same answer).",
    responses={
        200: {"content": {ARROW_TYPE: {}, PARQUET_TYPES[0]: {}}},
        404: {"description": "no such clip among the sources this key may see"},
    },
)
async def clip_joints(
    service: ServiceDep,
    access: AccessDep,
    clip_id: Annotated[str, PathParam(max_length=1000)],
    format: Annotated[Format | None, Query(description="overrides Accept")] = None,
    accept: Annotated[str | None, Header(include_in_schema=False)] = None,
    spans: Annotated[SpansParam, Query(description=SPANS_DESCRIPTION)] = "original",
) -> Response:
    index, frames, fmt = service.index, service.frames, choose_format(format, accept)
    # Visibility is part of the lookup: a clip of a source this key may not see is a miss, on
    # the same path and with the same answer as an id that does not exist.
    clip = index.clip(clip_id, sorted(access.visible))
    if clip is None:
        raise HTTPException(404, "unknown clip")
    clip = clip.with_spans(spans)

    def work(deadline: float) -> Response:
        table = frames.read(clip.source, clip.recording_id, clip.t_start, clip.t_end)
        check_deadline(deadline)
        if fmt == "arrow":
            sink = pa.BufferOutputStream()
            t = _with_meta(clip, table.select(FRAME_COLUMNS))
            with pa.ipc.new_stream(sink, t.schema) as w:
                w.write_table(t)
            return Response(sink.getvalue().to_pybytes(), media_type=ARROW_TYPE)
        if fmt == "parquet":
            buf = io.BytesIO()
            pq.write_table(_with_meta(clip, table.select(FRAME_COLUMNS)), buf, compression="zstd")
            return Response(buf.getvalue(), media_type=PARQUET_TYPES[0])
        return Response(_joints_json(clip, table), media_type="application/json")

    return await run_work(service, access.principal, work)
