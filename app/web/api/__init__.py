"""The JSON API under /api/v1: one router per resource."""

import anyio
from fastapi import APIRouter, Depends, Request

from app.core.db import ping
from app.web.api import (
    arenas,
    auth,
    benchmarks,
    campaigns,
    evaluations,
    grades,
    imports,
    policies,
    schedules,
    sites,
    snapshots,
    stations,
    tables,
    tasks,
    trials,
    users,
    videos,
)
from app.web.deps import require_json

api_router = APIRouter()
_json = [Depends(require_json)]


# First: FastAPI tries the routes in order, and monitors ask for this one every few seconds.
@api_router.get("/health", tags=["health"])
async def health(request: Request) -> dict:
    """Whether the service and its database answer. The query runs in a worker thread, in
    one hop there and back: a sync route with a session dependency takes three, and under
    load each hop waits its turn for the interpreter."""
    database = await anyio.to_thread.run_sync(ping, request.app.state.engine)
    return {"status": "ok", "database": database}


# The stations' writes and the leaderboards next (their paths overlap no other router's).
api_router.include_router(imports.router)
for module_router in (trials.router, tasks.router):
    api_router.include_router(module_router, dependencies=_json)
# Before the checkpoints router, whose /checkpoints/{id} would otherwise catch /checkpoints/files.
api_router.include_router(evaluations.router)
for module_router in (auth.router, users.router, benchmarks.router, policies.router,
                      policies.checkpoints, campaigns.router, tables.router, snapshots.router,
                      schedules.router, schedules.comparisons, schedules.plans, grades.router,
                      arenas.router, sites.router):
    api_router.include_router(module_router, dependencies=_json)
api_router.include_router(benchmarks.document_router)
# The station's and the videos' routes (a chunk is a raw body, so no JSON rule on the router).
api_router.include_router(videos.router)
for module_router in (stations.router, stations.assignments, videos.trial_videos):
    api_router.include_router(module_router, dependencies=_json)
