"""The browser dashboard: server-rendered pages over the same services as the API.

Routers stay thin: each page calls services (``app.services``) and renders a template from
``templates/``; every number comes from the scoring library. Errors are shown in the page
(``_route.PageRoute``); who is asking comes from ``app.web.deps`` (the same identity stack as the API).
"""

from fastapi import APIRouter

from app.web.pages import (
    admin,
    arenas,
    assets,
    auth,
    campaigns,
    checkpoints,
    grades,
    grading,
    home,
    schedules,
    sites,
    snapshots,
    tables,
    tasks,
    videos,
)

pages_router = APIRouter()
for _module in (assets, auth, home, campaigns, checkpoints, grading, grades, tasks, tables,
                snapshots, schedules, arenas, sites, videos, admin):
    pages_router.include_router(_module.router)

__all__ = ["pages_router"]
