"""Bulk import of trials (tidy CSV or JSON rows) and the CSV export."""

import json
from dataclasses import asdict
from typing import Annotated, Any, NamedTuple

from fastapi import APIRouter, Depends, Query, Request, Response, status
from pydantic import AfterValidator, BaseModel

from app.core.errors import InvalidData, UnsupportedMediaType
from app.models._types import check_name
from app.services import exports, imports
from app.web.api._common import OptionalSlug, ensure_unicode
from app.web.deps import CacheDep, GraderUser, Reader, SessionDep

router = APIRouter(tags=["imports"])
PolicyName = Annotated[str | None, Query(max_length=200), AfterValidator(
    lambda v: v if v is None else check_name(v))]

_ROW_SCHEMA = {"type": "object", "required": ["task", "policy", "trial", "stage", "score"],
               "properties": {"task": {"type": "string"}, "policy": {"type": "string"},
                              "trial": {"type": "integer"}, "stage": {"type": "integer"},
                              "score": {"type": "integer"}, "intervention": {"type": "boolean"},
                              "grader": {"type": "string"}, "notes": {"type": "string"}}}


class ImportResult(BaseModel):
    import_id: int
    benchmark: str
    trials: int
    stage_scores: int
    campaigns: list[int]
    created_policies: list[str]
    replayed: bool = False


class Body(NamedTuple):
    """A request body as received: its media type, bytes and (multipart) file name."""

    ctype: str
    data: bytes
    filename: str


async def read_body(request: Request, user: GraderUser) -> Body:
    """The body, read on the event loop after the sender is known (parsing happens later)."""
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype != "multipart/form-data":
        return Body(ctype, await request.body(), "")
    upload = (await request.form()).get("file")
    if upload is None:
        raise InvalidData("the multipart body needs a field 'file' with the CSV")
    if isinstance(upload, str):
        return Body("text/csv", upload.encode("utf-8"), "upload.csv")
    return Body("text/csv", await upload.read(), (upload.filename or "upload.csv")[:200])


@router.post(
    "/imports/trials", response_model=ImportResult, status_code=status.HTTP_201_CREATED,
    responses={200: {"model": ImportResult, "description": "These rows were imported before "
                     "(a retry): the first import's report, nothing stored again"}},
    openapi_extra={"requestBody": {"required": True, "content": {
        "text/csv": {"schema": {"type": "string"}},
        "multipart/form-data": {"schema": {"type": "object", "required": ["file"],
                                           "properties": {"file": {"type": "string",
                                                                   "format": "binary"}}}},
        "application/json": {"schema": {"oneOf": [
            {"type": "array", "items": _ROW_SCHEMA},
            {"type": "object", "required": ["rows"],
             "properties": {"rows": {"type": "array", "items": _ROW_SCHEMA}}},
        ]}},
    }}},
)
def import_trials(
    response: Response, session: SessionDep, cache: CacheDep, user: GraderUser,
    body: Annotated[Body, Depends(read_body)],
    create_policies: Annotated[bool, Query(description="Create policies the rows name.")] = False,
    benchmark: OptionalSlug = None,
    off_schedule_reason: Annotated[str, Query(max_length=2000, description=(
        "Why these trials are recorded outside the schedule that drives their campaign "
        "(needed then: 409 off_schedule without it); kept in the schedule's history."))] = "",
):
    """Import trials all-or-nothing: the tidy CSV (task,policy,trial,stage,score,intervention
    [,grader,notes]) as a ``text/csv`` body or
    a multipart field ``file``, or the same rows as JSON. Every bad row is reported with its
    line; nothing is stored unless everything is valid. Sending the same rows again (a retry)
    answers 200 with the first import's report and stores nothing. Rows going into a campaign
    a schedule drives need ``off_schedule_reason``, as a trial recorded outside it does."""
    csv_text, rows, source = _payload(body)
    report = imports.import_trials(session, csv_text=csv_text, rows=rows, source=source,
                                   benchmark=benchmark, create_policies=create_policies,
                                   actor=user, cache=cache,
                                   off_schedule_reason=off_schedule_reason)
    if report.replayed:
        response.status_code = status.HTTP_200_OK
    return ImportResult(**asdict(report))


@router.get("/exports/trials", response_class=Response,
            responses={200: {"content": {"text/csv": {"schema": {"type": "string"}}}}})
def export_trials(session: SessionDep, cache: CacheDep, user: Reader,
                  benchmark: OptionalSlug = None, task: OptionalSlug = None,
                  policy: PolicyName = None):
    """Stored trials as the tidy CSV; importing it elsewhere gives the same rows back.
    Tasks with an open blind campaign are left out for graders and viewers."""
    body = exports.export_trials_csv(session, benchmark=benchmark, task=task, policy=policy,
                                     cache=cache, viewer=user)
    return Response(content=body, media_type="text/csv; charset=utf-8",
                    headers={"Content-Disposition": 'attachment; filename="trials.csv"'})


def _payload(body: Body) -> tuple[str | None, list[dict[str, Any]] | None, str]:
    if body.ctype in ("text/csv", "text/plain", "application/csv"):
        return _decode(body.data), None, body.filename or "upload.csv"
    if body.ctype == "application/json":
        try:
            doc = json.loads(_decode(body.data))
        except ValueError as exc:
            raise InvalidData(f"not valid JSON: {exc}") from None
        ensure_unicode(doc)
        rows = doc.get("rows") if isinstance(doc, dict) else doc
        if not isinstance(rows, list):
            raise InvalidData('expected a JSON list of rows or {"rows": [...]}')
        return None, rows, "upload.json"
    raise UnsupportedMediaType(
        f"send the trials as text/csv, multipart/form-data (field 'file') or application/json "
        f"(got '{body.ctype or 'none'}')")


def _decode(body: bytes) -> str:
    try:
        return body.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InvalidData(f"the file is not UTF-8 text (byte {exc.start})") from None
