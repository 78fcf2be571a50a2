"""Every page's server time on the demo data, right after each grade (wall and CPU, p50 / p95).

    PYTHONPATH=. python bench/pages_budget.py [--rounds 8] [--postgres URL]

The demo (``serve --demo``: the paper's benchmark and trials, the demo arena) plus what a lab
adds: a campaign with two grades per trial that two graders work on, a schedule of two policies,
two snapshots and three checkpoints with offline reports linked to graded campaigns. Each round
one grader records a trial and the other grades it (every cache keyed by a data version is now
stale); then every page is requested by an admin, and the pages a researcher and a grader use
by them, first right after the write and once more.

Times come from the app's ``Server-Timing`` header (``VITACEVAL_SERVER_TIMING``): ``app`` is the
wall time from the request's arrival to its answer, ``cpu`` the process CPU time over it. The
requests are in process (``TestClient``: no network) and one at a time, so CPU time is the
server's work; on a machine shared with other processes wall time grows with the load and CPU
time does not (``uptime`` says how shared it is).
"""

from __future__ import annotations

import argparse
import os
import re
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.core.migrate import upgrade
from app.core.settings import Settings
from app.models import (
    CampaignCreate,
    GradeCreate,
    Job,
    PolicyCreate,
    Role,
    ScheduleCreate,
    SnapshotCreate,
    StageScoreBase,
    TrialCreate,
)
from app.services import campaigns, grades, policies, schedules, seed, snapshots, trials, users
from app.services.arena_demo import seed_demo_arena
from app.web.main import create_app
from app.web.middleware import server_timing

PASSWORDS = {"admin": "admin-pass-1", "rhea": "researcher-pass-1", "grace": "grader-pass-1",
             "hana": "grader-pass-2"}
ROLES = {"admin": Role.admin, "rhea": Role.researcher, "grace": Role.grader, "hana": Role.grader}
WEIGHTS = b"\x00bench-weights" * 50


@dataclass
class Lab:
    """The ids the pages need, the signed-in clients and the users that write."""

    double: int
    schedule: int
    arms: list[int]
    arena: int
    checkpoints: list[int]
    snapshots: list[int]
    first_trial: int
    clients: dict[str, TestClient]
    actors: dict[str, object]
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))


def sign_in(app, username: str) -> TestClient:
    """A client signed in through the login form."""
    client = TestClient(app)
    page = client.get("/login")
    r = client.post("/login", data={"username": username, "password": PASSWORDS[username],
                                    "csrf_token": _csrf(page.text), "next": "/"},
                    follow_redirects=False)
    assert r.status_code == 303, r.text
    return client


def _csrf(html: str) -> str:
    return re.search(r'name="csrf_token" value="([^"]+)"', html).group(1)


def _scores(*values: int) -> list[StageScoreBase]:
    return [StageScoreBase(score=int(v)) for v in values]


def _checkpoint(client: TestClient, policy: str, name: str) -> int:
    """Upload a checkpoint file through the page's form; its id."""
    html = client.get("/checkpoints/new").text
    policy_id = re.search(rf'<option value="(\d+)"[^>]*>{re.escape(policy)}\b', html).group(1)
    r = client.post("/checkpoints/upload", data={"policy_id": policy_id,
                                                 "csrf_token": _csrf(html)},
                    files=[("files", (name, WEIGHTS))], follow_redirects=False)
    assert r.status_code == 303, r.text[:300]
    return int(r.headers["location"].rsplit("/", 1)[1])


def build_lab(app, db: Session) -> Lab:
    """The demo, and what a lab adds to it."""
    seed.seed_paper(db, with_trials=True)
    actors = {n: users.create_user(db, username=n, role=r, password=PASSWORDS[n])
              for n, r in ROLES.items()}
    admin = actors["admin"]
    arena = seed_demo_arena(db, actor=admin)
    double = campaigns.create_campaign(db, actor=admin, data=CampaignCreate(
        task="cap_twist", policy="HATO", planned_trials=10, grades_per_trial=2))
    arms = [campaigns.create_campaign(db, actor=admin, data=CampaignCreate(
        task="book_flip", policy=p, planned_trials=6)).id for p in ("ACT", "DP")]
    sched = schedules.create_schedule(db, actor=admin, data=ScheduleCreate(
        task="book_flip", campaign_ids=arms, n_blocks=3, seed=4,
        initial_conditions=["book left", "book right", "book centre"]))
    clients = {n: sign_in(app, n) for n in ("admin", "rhea", "hana")}
    ids = []
    for k, (offline, s1) in enumerate(((0.1, 3), (0.3, 1), (0.2, 2))):
        name = f"Ckpt{k}"
        policies.create_policy(db, actor=admin, data=PolicyCreate(
            benchmark="vitacformer", name=name, role="baseline", family="test"))
        cid = _checkpoint(clients["admin"], name, f"{name}.pt")
        camp = campaigns.create_campaign(db, actor=admin, data=CampaignCreate(
            task="peg_insertion", policy=name, planned_trials=3, checkpoint_id=cid))
        for _ in range(3):
            trials.create_trial(db, actor=admin, data=TrialCreate(
                campaign_id=camp.id, scores=_scores(s1, 2)))
        db.add(Job(kind="evaluate", status="succeeded", progress=1.0, checkpoint_id=cid,
                   spec={}, result={"metrics": {"action_l1_joint": offline}, "trivial": {},
                                    "episodes": [0], "latency_ms": {"p50": 10.0, "p95": 20.0},
                                    "throughput": {"windows": 4, "episodes_per_s": 1.0}}))
        ids.append(cid)
    db.commit()
    vase = [c.id for c in campaigns.campaign_rows(db, viewer=None, secret="x",
                                                  task="vase_wipe")[0]]
    snaps = [snapshots.create_snapshot(db, actor=admin, data=SnapshotCreate(
        name=f"vase wipe {i}", campaign_ids=vase[:i + 1])).id for i in range(2)]
    first = trials.create_trial(db, actor=actors["grace"], data=TrialCreate(
        campaign_id=double.id, scores=_scores(3, 2)))[0]
    return Lab(double=double.id, schedule=sched.id, arms=arms, arena=arena.id,
               checkpoints=ids, snapshots=snaps, first_trial=first.id, clients=clients,
               actors=actors)


def pages(lab: Lab) -> list[tuple[str, str]]:
    """(who, path): every page as the admin, and those a researcher and a grader use."""
    slugs = ["peg_insertion", "cap_twist", "vase_wipe", "book_flip", "make_hamburger"]
    admin = [
        "/", "/grade", "/campaigns", "/campaigns/new", f"/campaigns/{lab.double}",
        f"/campaigns/{lab.arms[0]}", f"/campaigns/{lab.double}/grade",
        *[f"/tasks/{s}" for s in slugs], "/tables", "/tables/comparison", "/tables/ablation",
        "/tables/long-horizon", "/checkpoints", "/checkpoints/new",
        *[f"/checkpoints/{c}" for c in lab.checkpoints], "/datasets", "/adjudication",
        f"/trials/{lab.first_trial}/edit", "/schedules", "/schedules/new",
        f"/schedules/{lab.schedule}", "/snapshots", f"/snapshots/{lab.snapshots[-1]}",
        f"/snapshots/compare?old={lab.snapshots[0]}&new={lab.snapshots[1]}",
        "/arenas", f"/arenas/{lab.arena}", "/admin", "/admin/tasks",
        "/admin/tasks/peg_insertion", "/admin/policies", "/admin/users", "/tokens",
    ]
    researcher = ["/", "/tasks/cap_twist", f"/campaigns/{lab.double}", f"/arenas/{lab.arena}"]
    grader = ["/", "/grade", f"/campaigns/{lab.double}", f"/campaigns/{lab.double}/grade",
              "/tasks/cap_twist", f"/trials/{lab.first_trial}/grade"]
    return ([("admin", p) for p in admin] + [("rhea", p) for p in researcher]
            + [("hana", p) for p in grader])


def grade_round(db: Session, lab: Lab) -> None:
    """grace records a trial of the double-graded campaign and hana grades it."""
    trial, _ = trials.create_trial(db, actor=lab.actors["grace"], data=TrialCreate(
        campaign_id=lab.double, scores=_scores(*lab.rng.integers(0, 4, 2))))
    grades.submit_grade(db, trial_id=trial.id, actor=lab.actors["hana"], data=GradeCreate(
        scores=_scores(*lab.rng.integers(0, 4, 2))))


def request(lab: Lab, who: str, path: str) -> dict[str, float]:
    """One page: its Server-Timing durations (ms)."""
    r = lab.clients[who].get(path, follow_redirects=False)
    assert r.status_code in (200, 303, 307), (who, path, r.status_code, r.text[:300])
    timing = server_timing(r.headers)
    assert {"app", "cpu"} <= timing.keys(), f"no Server-Timing on {path}"
    return timing


def measure(db: Session, lab: Lab, rounds: int) -> dict[str, dict[str, list[float]]]:
    """``{"who path": {"wall": [...], "cpu": [...]}}`` over ``rounds`` grades."""
    every = pages(lab)
    for who, path in every:  # imports, templates, first queries: once per process
        request(lab, who, path)
    times: dict[str, dict[str, list[float]]] = {}
    for _ in range(rounds):
        grade_round(db, lab)
        for _again in range(2):  # right after the grade, and once more
            for who, path in every:
                t = request(lab, who, path)
                slot = times.setdefault(f"{_role(who)} {path}", {"wall": [], "cpu": []})
                slot["wall"].append(t["app"])
                slot["cpu"].append(t["cpu"])
    return times


def _role(who: str) -> str:
    return {"admin": "admin", "rhea": "researcher", "hana": "grader"}[who]


def report(times: dict[str, dict[str, list[float]]]) -> list[str]:
    """A line per page, slowest CPU p95 first, and the figures over every request."""
    lines = [f"{'wall p50':>9} {'p95':>7} {'cpu p50':>9} {'p95':>7}  page (ms)"]
    for page, t in sorted(times.items(), key=lambda kv: -np.percentile(kv[1]["cpu"], 95)):
        lines.append(f"{np.median(t['wall']):9.1f} {np.percentile(t['wall'], 95):7.1f} "
                     f"{np.median(t['cpu']):9.1f} {np.percentile(t['cpu'], 95):7.1f}  {page}")
    wall = [x for t in times.values() for x in t["wall"]]
    cpu = [x for t in times.values() for x in t["cpu"]]
    lines.append(f"all {len(times)} pages, {len(wall)} requests: wall p50 {np.median(wall):.1f} "
                 f"p95 {np.percentile(wall, 95):.1f} ms; CPU p50 {np.median(cpu):.1f} "
                 f"p95 {np.percentile(cpu, 95):.1f} ms")
    load = os.getloadavg()[0]
    lines.append(f"load average {load:.1f} on {os.cpu_count()} cores")
    return lines


def main() -> None:
    """Build the lab in a fresh data dir, measure, print."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--postgres", help="a PostgreSQL URL of an empty database to use "
                                           "instead of SQLite")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp), secret_key="bench", server_timing=True,
                            database_url=args.postgres)
        upgrade(settings)
        app = create_app(settings)
        # started as serve starts it (the lifespan: the heap at start-up is frozen)
        with TestClient(app), Session(app.state.engine, expire_on_commit=False) as db:
            lab = build_lab(app, db)
            times = measure(db, lab, args.rounds)
        print(f"page server time after a grade, {args.rounds} rounds × 2 requests "
              f"({'PostgreSQL' if args.postgres else 'SQLite'})")
        print("\n".join(report(times)))
        app.state.engine.dispose()


if __name__ == "__main__":
    main()
