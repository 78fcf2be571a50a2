"""Bulk import of trials (tidy CSV or JSON rows) and the CSV export."""

import json
from dataclasses import asdict
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response, status
from pydantic import AfterValidator, BaseModel

from app.api._common import OptionalSlug, ensure_unicode
from app.deps import CacheDep, GraderUser, Reader, SessionDep
from app.errors import Forbidden, InvalidData, UnsupportedMediaType
from app.models import Role
from app.models._types import check_name
from app.services import imports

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


@router.post(
    "/imports/trials", response_model=ImportResult, status_code=status.HTTP_201_CREATED,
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
async def import_trials(
    request: Request, session: SessionDep, cache: CacheDep, user: GraderUser,
    create_policies: Annotated[bool, Query(description="Create policies the rows name.")] = False,
    benchmark: OptionalSlug = None,
):
    """Import trials all-or-nothing: the tidy CSV (task,policy,trial,stage,score,intervention
    [,grader,notes]) as a ``text/csv`` body or
    a multipart field ``file``, or the same rows as JSON. Every bad row is reported with its
    line; nothing is stored unless everything is valid."""
    if create_policies and Role(user.role).rank < Role.researcher.rank:
        raise Forbidden("creating policies needs the researcher role")
    csv_text, rows, source = await _payload(request)
    report = imports.import_trials(session, csv_text=csv_text, rows=rows, source=source,
                                   benchmark=benchmark, create_policies=create_policies,
                                   actor=user, cache=cache)
    return ImportResult(**asdict(report))


@router.get("/exports/trials", response_class=Response,
            responses={200: {"content": {"text/csv": {"schema": {"type": "string"}}}}})
def export_trials(session: SessionDep, cache: CacheDep, user: Reader,
                  benchmark: OptionalSlug = None, task: OptionalSlug = None,
                  policy: PolicyName = None):
    """Stored trials as the tidy CSV; importing it elsewhere gives the same rows back.
    Tasks with an open blind campaign are left out for graders and viewers."""
    body = imports.export_trials_csv(session, benchmark=benchmark, task=task, policy=policy,
                                     cache=cache, viewer=user)
    return Response(content=body, media_type="text/csv; charset=utf-8",
                    headers={"Content-Disposition": 'attachment; filename="trials.csv"'})


async def _payload(request: Request) -> tuple[str | None, list[dict[str, Any]] | None, str]:
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype in ("text/csv", "text/plain", "application/csv"):
        return _decode(await request.body()), None, "upload.csv"
    if ctype == "multipart/form-data":
        form = await request.form()
        upload = form.get("file")
        if upload is None:
            raise InvalidData("the multipart body needs a field 'file' with the CSV")
        if isinstance(upload, str):
            return upload, None, "upload.csv"
        name = (upload.filename or "upload.csv")[:200]
        return _decode(await upload.read()), None, name
    if ctype == "application/json":
        try:
            doc = json.loads(_decode(await request.body()))
        except ValueError as exc:
            raise InvalidData(f"not valid JSON: {exc}") from None
        ensure_unicode(doc)
        rows = doc.get("rows") if isinstance(doc, dict) else doc
        if not isinstance(rows, list):
            raise InvalidData('expected a JSON list of rows or {"rows": [...]}')
        return None, rows, "upload.json"
    raise UnsupportedMediaType(
        f"send the trials as text/csv, multipart/form-data (field 'file') or application/json "
        f"(got '{ctype or 'none'}')")


def _decode(body: bytes) -> str:
    try:
        return body.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InvalidData(f"the file is not UTF-8 text (byte {exc.start})") from None
