"""The paper's tables, as JSON, CSV, LaTeX or Markdown."""

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Response

from app.api._common import OptionalSlug
from app.deps import CacheDep, Reader, SessionDep
from app.models._types import SLUG_PATTERN
from app.services import results

router = APIRouter(prefix="/tables", tags=["tables"])
TableName = Literal["success-matrix", "task-detail", "long-horizon", "ablation"]
Names = Annotated[list[str] | None, Query(max_length=100,
                                          description="Repeat, or separate with commas.")]


@router.get("/{table}", response_class=Response, responses={200: {"content": {
    "application/json": {}, "text/csv": {}, "application/x-latex": {}, "text/markdown": {}}}})
def get_table(
    table: TableName, session: SessionDep, cache: CacheDep, _: Reader,
    task: OptionalSlug = None, tasks: Names = None, policies: Names = None,
    reference: Annotated[str | None, Query(max_length=200)] = None,
    criterion: Annotated[str, Query(pattern=SLUG_PATTERN)] = "success",
    format: Literal["json", "csv", "latex", "md"] = "json",
    benchmark: OptionalSlug = None,
):
    """One of the tables of ``vitaceval table``; JSON is ``{"rows": [...], "meta": {...}}``."""
    out = results.table(session, name=table, benchmark=benchmark, task=task,
                        tasks=_split(tasks), policies=_split(policies), reference=reference,
                        criterion=criterion, fmt=format, cache=cache)
    return Response(content=out.body, media_type=out.media_type)


def _split(values: list[str] | None) -> list[str] | None:
    if not values:
        return None
    out = [v.strip() for value in values for v in value.split(",") if v.strip()]
    return out or None
