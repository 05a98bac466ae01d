"""HTTP routes of the query API."""

from __future__ import annotations

from typing import Annotated, Literal

import orjson
from fastapi import APIRouter, Query
from fastapi.responses import Response

from api.deps import AccessDep, ServiceDep
from api.models import ClipsPage
from api.query import (
    MAX_CURSOR_CHARS,
    MAX_LIMIT,
    MAX_TASK_CHARS,
    MAX_TEXT_CHARS,
    MAX_TEXT_TERMS,
    ClipQuery,
    run_clip_query,
)
from api.work import run_work

router = APIRouter(tags=["clips"])

SourceParam = Literal["captaincook4d", "hoi4d", "holoassist", "egodex", "hot3d", "hocap"]
ActorParam = Literal["left_hand", "right_hand", "both_hands", "person"]
SpansParam = Literal["original", "refined"]
SPANS_DESCRIPTION = (
    "original: the primitive's own span; refined: snapped to the hands' motion (docs/primitives.md)"
)


def _page_body(page, spans: str = "original") -> bytes:
    rows = [r.with_spans(spans) for r in page.items]
    items = [
        {
            "clip_id": r.clip_id,
            "recording_id": r.recording_id,
            "source": r.source,
            "task": r.task,
            "actor": r.actor,
            "label": r.label,
            "objects": list(r.objects),
            "t_start": r.t_start,
            "t_end": r.t_end,
            "score": r.score,
        }
        for r in rows
    ]
    # The body is the ClipsPage model (see response_model, and the schemathesis test); written
    # directly, since revalidating 1,000 items costs more than the query.
    return orjson.dumps({"items": items, "withheld": page.withheld, "next_cursor": page.next_cursor})


# OpenAPI links (followed by the stateful schemathesis test): a page's cursor to the next page of
# the same query, and its first clip to that clip's joints.
_SAME_QUERY = {
    p: f"$request.query.{p}" for p in ("task", "actor", "text", "source", "commercial_use", "limit")
}
LINKS = {
    "NextPage": {
        "operationId": "list_clips",
        "parameters": {**_SAME_QUERY, "cursor": "$response.body#/next_cursor"},
    },
    "FirstClipJoints": {
        "operationId": "clip_joints",
        "parameters": {"clip_id": "$response.body#/items/0/clip_id"},
    },
}


@router.get(
    "/v1/clips",
    operation_id="list_clips",
    responses={200: {"links": LINKS}},
    response_model=ClipsPage,
    summary="clips (primitive time spans) by task, actor, text or source",
    description="Filters combine (AND). `text` is BM25 full-text search over primitive labels and "
    f"objects, with porter stemming (at most {MAX_TEXT_CHARS} characters and {MAX_TEXT_TERMS} "
    "distinct words); results are then ranked by score. Only sources this key may see are searched; "
    "`withheld` lists the others and why (the same for every query).",
)
async def list_clips(
    service: ServiceDep,
    access: AccessDep,
    task: Annotated[
        str | None,
        Query(
            max_length=MAX_TASK_CHARS,
            description="substring of the task: the source's name or id, or its normalized text",
        ),
    ] = None,
    actor: ActorParam | None = None,
    text: Annotated[str | None, Query(max_length=MAX_TEXT_CHARS)] = None,
    source: SourceParam | None = None,
    commercial_use: Annotated[
        bool | None, Query(description="only sources whose license allows (true) / forbids (false) it")
    ] = None,
    limit: Annotated[int, Query(ge=1, le=MAX_LIMIT)] = 50,
    cursor: Annotated[str | None, Query(max_length=MAX_CURSOR_CHARS)] = None,
    spans: Annotated[SpansParam, Query(description=SPANS_DESCRIPTION)] = "original",
) -> Response:
    q = ClipQuery(task, actor, text, source, commercial_use, limit, cursor)
    index, settings = service.index, service.settings

    def work(deadline: float) -> bytes:
        page = run_clip_query(
            index, access, q, service.cursors, max_limit=settings.max_limit, deadline=deadline
        )
        return _page_body(page, spans)

    body = await run_work(service, access.principal, work)
    return Response(body, media_type="application/json")
