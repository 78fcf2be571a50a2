"""The task page: rubric, leaderboard and charts of one task."""

from __future__ import annotations

from fastapi import APIRouter, Request

from app import charts
from app.deps import SessionDep
from app.pages._common import cache, cached, secret
from app.pages._deps import PageReader
from app.pages._render import query, render
from app.pages._route import PageRoute
from app.services import pages_support, tasks

router = APIRouter(route_class=PageRoute, include_in_schema=False)


@router.get("/tasks/{slug}")
def task_page(request: Request, slug: str, session: SessionDep, user: PageReader,
              criterion: str | None = None):
    """Rubric, sortable leaderboard (n, HNS ± CI, k/n with CI per criterion) and charts."""
    task = tasks.get_task(session, slug=slug)
    names = [c.name for c in task.criteria]
    chosen = criterion if criterion in names else names[0]
    if pages_support.results_hidden(session, task=slug, viewer=user):
        view = {"rows": [], "meta": {}, "figures": {}, "hidden": True}
    else:
        key = ("pages:task-view", *pages_support.data_version(session, task=slug), slug, chosen)
        view = cached(request, key, lambda: _view(request, session, task, chosen))
    return render(request, "tasks/task.html", {
        "task": task, **view, "criterion": chosen,
        "table_name": "long-horizon" if task.horizon == "long" else "task-detail",
        "table_query": query(task=slug),
        "campaigns": pages_support.campaign_rows(session, viewer=user, secret=secret(request),
                                                 task=slug, limit=50),
    })


def _view(request: Request, session, task, criterion: str) -> dict:
    """The leaderboard and the charts' JSON: what the page needs from the numbers."""
    board = pages_support.leaderboard_data(session, task=task.slug, criterion=criterion,
                                           cache=cache(request))
    rows = board["rows"]
    figures = {}
    if rows:
        frame = charts.leaderboard_frame(rows, criterion)
        figures["hns"] = charts.to_json(charts.hns_chart(frame))
        figures["stages"] = charts.to_json(
            charts.stage_heatmap(frame, [s.name for s in task.stages]))
        if task.horizon == "long":
            funnel = pages_support.stage_funnel(session, task=task.slug, cache=cache(request))
            figures["funnel"] = charts.to_json(charts.funnel_chart(funnel))
    for r in rows:
        r.pop("hns_values", None)  # drawn already; the page need not keep thousands of them
    return {"rows": rows, "meta": board.get("meta", {}), "figures": figures}
