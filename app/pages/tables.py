"""The paper's tables in the browser: comparison (success matrix), ablation, long-horizon.

One table, many renderers: each page asks ``results.table`` (the service behind
``/api/v1/tables``) for the JSON to draw and the LaTeX to preview; downloads are the very
bytes the API returns for the same parameters.
"""

from __future__ import annotations

import json
import re
from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request, Response

import scoring
from app import charts
from app.deps import SessionDep
from app.errors import AppError
from app.pages._common import cache
from app.pages._deps import PageReader
from app.pages._render import query, render
from app.pages._route import PageRoute
from app.services import pages_support, results

router = APIRouter(route_class=PageRoute, include_in_schema=False)
EXTENSIONS = {"csv": "csv", "tex": "latex", "md": "md", "json": "json"}
Names = Annotated[list[str] | None, Query(max_length=100)]
TableName = Literal["success-matrix", "task-detail", "long-horizon", "ablation"]
_SAFE = re.compile(r"[^a-z0-9_-]+")


def split(values: list[str] | None) -> list[str] | None:
    """Repeated or comma-separated names, as the API reads them."""
    if not values:
        return None
    out = [v.strip() for value in values for v in value.split(",") if v.strip()]
    return out or None


@router.get("/tables/{name}.{ext}")
def download(request: Request, name: TableName, ext: str, session: SessionDep, _: PageReader,
             task: str | None = None, tasks: Names = None, policies: Names = None,
             reference: str | None = None, criterion: str = "success",
             benchmark: str | None = None):
    """A table as a file: byte for byte what ``GET /api/v1/tables/{name}`` returns."""
    if ext not in EXTENSIONS:
        raise AppError(f"unknown format '.{ext}'; use .csv, .tex, .md or .json",
                       code="unknown_format")
    out = results.table(session, name=name, benchmark=benchmark, task=task, tasks=split(tasks),
                        policies=split(policies), reference=reference, criterion=criterion,
                        fmt=EXTENSIONS[ext], cache=cache(request))
    stem = "-".join(_SAFE.sub("", part) for part in (name, task or reference or "") if part)
    return Response(content=out.body, media_type=out.media_type, headers={
        "Content-Disposition": f'attachment; filename="{stem}.{ext}"',
        "Cache-Control": "no-store"})


@router.get("/tables")
def tables_home():
    """The comparison page is where tables start."""
    from fastapi.responses import RedirectResponse

    return RedirectResponse("/tables/comparison", status_code=307)


@router.get("/tables/comparison")
def comparison(request: Request, session: SessionDep, user: PageReader,
               tasks: Names = None, policies: Names = None, criterion: str = "success",
               benchmark: str | None = None):
    """Choose tasks and policies; see the success matrix (the seed paper's main table)."""
    choices = pages_support.table_choices(session, benchmark=benchmark)
    chosen_tasks, chosen_policies = split(tasks), split(policies)
    params = dict(tasks=chosen_tasks, policies=chosen_policies, criterion=criterion,
                  benchmark=choices["benchmark"])
    view, error = _table(request, session, "success-matrix", **params)
    matrix = pages_support.matrix_rows(view["rows"], criterion=criterion,
                                       order=choices["policy_names"]) if view else None
    return render(request, "tables/comparison.html", {
        "choices": choices, "chosen_tasks": chosen_tasks or [], "criterion": criterion,
        "chosen_policies": chosen_policies or [], "view": view, "matrix": matrix,
        "error": error, "q": query(**params), "tab": "comparison",
    })


@router.get("/tables/ablation")
def ablation(request: Request, session: SessionDep, user: PageReader,
             reference: str | None = None, tasks: Names = None, criterion: str = "success",
             benchmark: str | None = None):
    """A reference policy against its ablations: Δ success and Δ HNS with intervals, a chart."""
    choices = pages_support.table_choices(session, benchmark=benchmark)
    reference = reference or (choices["references"][0] if choices["references"] else None)
    params = dict(reference=reference, tasks=split(tasks), criterion=criterion,
                  benchmark=choices["benchmark"])
    view, error = _table(request, session, "ablation", **params) if reference else (None, None)
    figure = None
    if view and view["rows"]:
        frame = charts.ablation_frame(view["rows"], criterion)
        figure = charts.to_json(charts.ablation_chart(frame, choices["task_names"]))
    return render(request, "tables/ablation.html", {
        "choices": choices, "reference": reference, "chosen_tasks": split(tasks) or [],
        "criterion": criterion, "view": view, "error": error, "figure": figure,
        "q": query(**params), "tab": "ablation",
    })


@router.get("/tables/long-horizon")
def long_horizon(request: Request, session: SessionDep, user: PageReader,
                 task: str | None = None, benchmark: str | None = None):
    """Per-stage means, overall HNS and both success criteria of a long-horizon task."""
    choices = pages_support.table_choices(session, benchmark=benchmark)
    long_tasks = choices["long_tasks"]
    task = task or (long_tasks[0]["slug"] if long_tasks else None)
    params = dict(task=task, benchmark=choices["benchmark"])
    view, error = _table(request, session, "long-horizon", **params) if task else (None, None)
    figures = {}
    if view and view["rows"]:
        stage_names = next((t["stages"] for t in long_tasks if t["slug"] == task), [])
        funnel = pages_support.stage_funnel(session, task=task, cache=cache(request))
        figures["funnel"] = charts.to_json(charts.funnel_chart(funnel))
        frame = charts.leaderboard_frame(view["rows"], None)
        figures["stages"] = charts.to_json(charts.stage_heatmap(frame, stage_names))
    return render(request, "tables/long_horizon.html", {
        "choices": choices, "task": task, "view": view, "error": error, "figures": figures,
        "q": query(task=task), "tab": "long-horizon",
        "task_info": next((t for t in long_tasks if t["slug"] == task), None),
    })


def _table(request: Request, session, name: str, **params) -> tuple[dict | None, str | None]:
    """The table's JSON (rows, meta) and LaTeX, or the message saying why it cannot be built."""
    try:
        body = results.table(session, name=name, fmt="json", cache=cache(request), **params)
        latex = results.table(session, name=name, fmt="latex", cache=cache(request), **params)
    except (AppError, scoring.ScoringError) as exc:
        return None, getattr(exc, "message", None) or str(exc)
    view = json.loads(body.body)
    view["latex"] = latex.body.decode("utf-8")
    return view, None
