"""Blind means blind on every face: every route of the app (the OpenAPI document and the
page router table), asked by a grader and by a viewer while two blind campaigns are open.

Two worlds are built the same way, except that the two blind campaigns' policies (and their
checkpoints) are swapped. A grader or viewer who could learn from any answer which policy a
blind campaign is, or any number computed from its trials, would get a different answer in
the two worlds: the test fails on the first route whose answers differ, and on any answer
that names a blind campaign's policy in its title or shows a count including its trials.

Graders are blind to each other too: a double-graded campaign on a visible task holds trials
that a second grader (gabe) graded and gina has not, scored differently in the two worlds;
one of them has a third grade that agrees with gabe's in one world and not in the other, and
gabe's edit of one trial gives a reason that names his scores. Nothing gina or vic reads may
tell the worlds apart: no number, history entry, version or reason.
A route added tomorrow is walked the day it is added; a path parameter the walk has no value
for fails the test and says which.
"""

from __future__ import annotations

import itertools
import json
import re
from dataclasses import dataclass, field

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.core.settings import Settings
from app.models import Role
from app.services import seed, users
from app.web.main import create_app
from tests.app._video import write_video
from vitaceval.client import Client

pytestmark = pytest.mark.slow
API = "/api/v1"
CSV = "task,policy,trial,stage,score,intervention,grader,notes\n"
USERS = {"gina": Role.grader, "vic": Role.viewer, "rita": Role.researcher, "gabe": Role.grader}
PASSWORD = "a-long-password"
# Counts that include the blind trials: cap_twist has 4 (DP) + 6 (ACT, frozen) + 7 + 9
# (blind) = 26 trials, all tasks 34, ACT on cap_twist 13 (or 15 when the worlds swap).
FORBIDDEN_COUNTS = {13, 15, 26, 34, 52, 68}
COUNT_KEYS = {"n", "n_trials", "total", "trials", "stage_scores", "k", "count"}
_MASKS = [
    (re.compile(r"\d{4}-\d{2}-\d{2}([T ]\d{2}:\d{2}(:\d{2}(\.\d+)?)?)?(\+00:00|Z)?"), "<time>"),
    (re.compile(r"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}"), "<uuid>"),
    (re.compile(r"vte_[A-Za-z0-9_-]+"), "<token>"),
    (re.compile(r'(name="csrf_token" value=|name="csrf-token" content=)"[^"]*"'), r"\1<csrf>"),
    (re.compile(r'"csrf_token": ?"[^"]*"'), '"csrf_token": "<csrf>"'),
]


@dataclass
class World:
    """One world: its app, clients per user, and the ids the walk fills paths with."""

    app: object
    api: dict[str, TestClient] = field(default_factory=dict)
    pages: dict[str, TestClient] = field(default_factory=dict)
    ids: dict[str, list] = field(default_factory=dict)


def _import(client: TestClient, headers: dict, rows: list[tuple]) -> None:
    body = CSV + "".join(f"{t},{p},{n},{s},{sc},false,gina,\n" for t, p, n, s, sc in rows)
    r = client.post(f"{API}/imports/trials", headers={**headers, "Content-Type": "text/csv"},
                    content=body)
    assert r.status_code == 201, r.text


def _trials(task: str, policy: str, n: int, scores: tuple[int, int]) -> list[tuple]:
    return [(task, policy, i, s, scores[s - 1]) for i in range(1, n + 1) for s in (1, 2)]


def _build(url: str, tmp_path, swap: bool) -> World:
    """Rubric, four users, visible trials on two tasks, and two blind campaigns on cap_twist
    whose policies are (ACT, Quokka), or (Quokka, ACT) when ``swap``; two snapshots of the
    visible campaigns."""
    settings = Settings(data_dir=tmp_path / f"data-{swap}", database_url=url,
                        secret_key="test-secret-key")
    app = create_app(settings)
    world = World(app=app)
    headers = {}
    with Session(app.state.engine, expire_on_commit=False) as db:
        seed.seed_paper(db, with_trials=False)
        for name, role in USERS.items():
            user = users.create_user(db, username=name, role=role, password=PASSWORD)
            headers[name] = {"Authorization": f"Bearer {users.create_token(db, user=user).token}"}
    c = TestClient(app)
    rita = headers["rita"]
    quokka = c.post(f"{API}/policies", headers=rita, json={"benchmark": "vitacformer",
                                                           "name": "Quokka"}).json()
    act = next(p for p in c.get(f"{API}/policies?limit=100", headers=rita).json()["items"]
               if p["name"] == "ACT")
    ckpt = {p["name"]: c.post(f"{API}/checkpoints", headers=rita, json={
        "policy_id": p["id"], "name": f"{p['name']} epoch 50", "sha256": "b" * 64}).json()["id"]
        for p in (act, quokka)}
    _import(c, rita, _trials("peg_insertion", "ViTacFormer", 5, (3, 2))
            + _trials("peg_insertion", "ACT", 3, (3, 0)) + _trials("cap_twist", "DP", 4, (2, 1))
            + _trials("cap_twist", "ACT", 6, (3, 3)))
    frozen = c.get(f"{API}/campaigns?task=cap_twist", headers=rita).json()["items"][-1]
    assert c.patch(f"{API}/campaigns/{frozen['id']}", headers=rita, json={
        "version": frozen["version"], "status": "frozen"}).status_code == 200
    first, second = ("Quokka", "ACT") if swap else ("ACT", "Quokka")
    blind = [c.post(f"{API}/campaigns", headers=rita, json={
        "task": "cap_twist", "policy": p, "blind": True, "planned_trials": planned,
        "checkpoint_id": ckpt[p]}).json()["id"] for p, planned in ((first, 10), (second, 12))]
    _import(c, rita, _trials("cap_twist", first, 7, (3, 3)))  # one by one: ids in the
    _import(c, rita, _trials("cap_twist", second, 9, (1, 0)))  # same order in both worlds
    schedule = c.post(f"{API}/schedules", headers=rita, json={
        "task": "cap_twist", "campaign_ids": blind, "n_blocks": 2, "seed": 7,
        "name": f"{first} on Cap Twist against {second}",
        "initial_conditions": ["cap loose", "cap tight"]}).json()
    assert len(schedule["slots"]) == 4, schedule
    arena = c.post(f"{API}/arenas", headers=rita, json={
        "name": "Cap Twist arena", "policies": [first, second, "DP"], "checkpoints": [ckpt[first]],
        "tasks": ["cap_twist"], "open_tasks": ["stack the cups"], "seed": 5}).json()
    arena_pairs = []
    for scores in ([3, 3], [1, 0]):  # the same draws and outcomes in both worlds, names swapped
        draw = c.post(f"{API}/arenas/{arena['id']}/draws", headers=rita).json()
        arena_pairs.append(c.post(f"{API}/arenas/{arena['id']}/pairs", headers=rita, json={
            "draw_id": draw["id"], "task": "cap_twist", "a": {"scores": scores}, "b": {"scores": [2, 2]},
            "preference": "A", "reason": "A finished the twist"}).json()["id"])
    video, upload = _station_run(app, c, rita, schedule, tmp_path / f"video-{swap}")
    trials = c.get(f"{API}/trials?limit=1000", headers=rita).json()["items"]
    peg = [p["id"] for p in c.get(f"{API}/campaigns?task=peg_insertion", headers=rita).json()[
        "items"]]
    snaps = [c.post(f"{API}/snapshots", headers=rita, json={"name": name, "campaign_ids": ids}
                    ).json()["id"] for name, ids in (("peg", peg), ("peg+cap", [*peg, frozen["id"]]))]
    double, owed = _double_graded(c, rita, headers["gabe"], swap)
    world.ids = {
        "campaign_id": [*blind, frozen["id"], double], "policy_id": [act["id"], quokka["id"]],
        "checkpoint_id": [ckpt["ACT"], ckpt["Quokka"]],
        "trial_id": [next(t["id"] for t in trials if t["campaign_id"] == cid) for cid in blind]
        + owed,
        "slug": ["cap_twist", "peg_insertion"], "name": ["vitacformer"], "job_id": [1],
        "dataset_id": [1], "username": ["gina"], "token_id": [3], "filename": ["x.pt"],
        "session_id": [10**6],  # nobody's: ending a live session would sign the walk out
        "ext": ["csv", "tex", "md", "json"], "snapshot_id": snaps, "other_id": snaps[::-1],
        "schedule_id": [schedule["id"]], "slot_id": [s["id"] for s in schedule["slots"][:2]],
        "arena_id": [arena["id"]], "pair_id": arena_pairs,
        "sha256": [video], "upload_id": [upload], "code": ["A", "B"], "n": [0],
        "member_id": [1], "share_id": [1],
    }
    for name in ("gina", "vic"):
        world.api[name] = TestClient(app, headers=headers[name])
        world.pages[name] = _signed_in(app, name)
    world.api["rita"] = TestClient(app, headers=rita)
    return world


def _station_run(app, c: TestClient, rita: dict, schedule: dict, folder) -> tuple[str, str]:
    """A station run of the first blind slot with a video (metadata naming a policy, stripped
    on the way in), and an upload of rita's in progress; the video's sha256 and the upload's id."""
    folder.mkdir()
    with Session(app.state.engine, expire_on_commit=False) as db:
        sam = users.create_user(db, username="sam", role=Role.grader, password=None)
        token = users.create_token(db, user=sam, station="robot-1").token
    station = TestClient(app, headers={"Authorization": f"Bearer {token}"})
    assert c.post(f"{API}/schedules/{schedule['id']}/station", headers=rita,
                  json={"station": "robot-1"}).status_code == 200
    video = Client("http://testserver", token, http=station).upload_video(
        write_video(folder / "Quokka_run.mp4", title="Quokka epoch 50"))
    slot = schedule["slots"][0]["id"]
    assert station.post(f"{API}/station/runs", json={
        "client_uuid": "00000000-0000-4000-8000-000000000001", "slot_id": slot, "exit_status": 0,
        "started_at": "2026-12-23T10:00:00Z", "ended_at": "2026-12-23T10:01:00Z",
        "video_sha256": video.sha256}).status_code == 201
    upload = c.post(f"{API}/videos/uploads", headers=rita,
                    json={"sha256": "c" * 64, "size_bytes": 10_000}).json()["id"]
    return video.sha256, upload


def _double_graded(c: TestClient, rita: dict, gabe: dict, swap: bool) -> tuple[int, list[int]]:
    """DP on peg_insertion, three grades per trial: gabe's three trials (scores differ between
    the worlds), a notes edit whose reason names his scores, and a third grade (by hana,
    recorded by rita) of his last trial that agrees with him only in the first world."""
    cid = c.post(f"{API}/campaigns", headers=rita, json={
        "task": "peg_insertion", "policy": "DP", "grades_per_trial": 3}).json()["id"]
    mine = [(1, 0), (0, 0), (2, 1)] if swap else [(3, 2), (3, 3), (2, 1)]
    ids = []
    for s1, s2 in mine:
        r = c.post(f"{API}/trials", headers=gabe, json={
            "campaign_id": cid, "scores": [{"score": s1}, {"score": s2}]})
        assert r.status_code == 201, r.text
        ids.append(r.json()["id"])
    r = c.patch(f"{API}/trials/{ids[0]}", headers=gabe, json={
        "version": 1, "notes": f"stage 2 looked like a {mine[0][1]}",
        "reason": f"stage1 was a {mine[0][0]}, stage2 a {mine[0][1]}"})
    assert r.status_code == 200, r.text
    third = [(2, 1), (0, 0)][swap]
    r = c.post(f"{API}/trials/{ids[2]}/grades", headers=rita, json={
        "grader": "hana", "scores": [{"score": third[0]}, {"score": third[1]}]})
    assert r.status_code == 201, r.text
    return cid, [ids[0], ids[2]]


def _signed_in(app, username: str) -> TestClient:
    client = TestClient(app)
    form = client.get("/login").text
    token = re.search(r'name="csrf_token" value="([^"]+)"', form).group(1)
    r = client.post("/login", data={"username": username, "password": PASSWORD,
                                    "csrf_token": token, "next": "/"}, follow_redirects=False)
    assert r.status_code == 303, r.text
    page = client.get("/").text
    client.csrf = re.search(r'name="csrf-token" content="([^"]+)"', page) or re.search(
        r'name="csrf_token" value="([^"]+)"', client.get("/tokens").text)
    client.csrf = client.csrf.group(1)
    return client


# --- what to call ------------------------------------------------------------------------------


def _query_probes(names: set[str], ids: dict, enums: dict[str, list]) -> list[dict]:
    """No query, then each known parameter alone with each value worth trying."""
    values = {"task": ["cap_twist"], "tasks": ["cap_twist", "cap_twist,peg_insertion"],
              "policy": ["ACT", "Quokka"], "policies": ["ACT", "Quokka"],
              "policy_id": ids["policy_id"], "campaign_id": ids["campaign_id"][:2],
              "checkpoint_id": ids["checkpoint_id"], "criterion": ["success"],
              "reference": ["ACT"], "status": ["open"], "ci": ["true"]}
    probes = [{}]
    for name in sorted(names):
        for value in enums.get(name) or values.get(name, []):
            probes.append({name: value})
    if {"format", "task"} <= names:
        probes += [{"format": f, "task": "cap_twist"} for f in enums.get("format", [])]
    return probes


def _paths(template: str, ids: dict) -> list[str]:
    names = re.findall(r"{(\w+)}", template)
    missing = [n for n in names if n not in ids]
    assert not missing, (f"the blind walk has no value for {missing} in {template}: add one "
                         "to World.ids in tests/app/test_blind_every_route.py")
    out = []
    for combo in itertools.product(*(ids[n] for n in names)):
        path = template
        for n, v in zip(names, combo, strict=True):
            path = path.replace("{" + n + "}", str(v))
        out.append(path)
    return out


def _api_calls(world: World) -> list[tuple[str, str, dict, dict | None]]:
    """(method, path, query, json body) for every operation of the OpenAPI document."""
    calls = []
    doc = world.app.openapi()
    for template, operations in doc["paths"].items():
        for method, op in operations.items():
            params = {p["name"]: p for p in op.get("parameters", []) if p["in"] == "query"}
            enums = {n: p["schema"].get("enum") for n, p in params.items()
                     if p.get("schema", {}).get("enum")}
            ids = {**world.ids, **{p["name"]: p["schema"]["enum"] for p in op.get(
                "parameters", []) if p["in"] == "path" and p["schema"].get("enum")}}
            for path in _paths(template, ids):
                probes = _query_probes(set(params), world.ids, enums) \
                    if method == "get" else [{}]
                calls += [(method.upper(), API + path if not path.startswith(API) else path,
                           q, None if method == "get" else {}) for q in probes]
    return calls


def _page_calls(world: World) -> list[tuple[str, str, dict, dict | None]]:
    """(method, path, query, form) for every page route (form posts carry only the token)."""
    calls = []
    for route in _route_table(world.app.routes):
        if route.path.startswith(API) or route.path in ("/logout", "/login"):
            continue
        dependant = getattr(route, "dependant", None)
        names = {p.name for p in dependant.query_params} if dependant else set()
        for method in sorted(route.methods - {"HEAD"}):
            for path in _paths(route.path, world.ids):
                probes = _query_probes(names, world.ids, {}) if method == "GET" else [{}]
                calls += [(method, path, q, None if method == "GET" else {}) for q in probes]
    return calls


def _route_table(routes):
    """Every route with a path and methods, through included routers (FastAPI nests them)."""
    for route in routes:
        if hasattr(route, "effective_route_contexts"):
            yield from _route_table(route.effective_route_contexts())
        elif getattr(route, "methods", None) and getattr(route, "path", None):
            yield route


def _write_probes(world: World) -> list[tuple[str, str, dict, object]]:
    """Writes whose error messages could name a blind campaign or its policy."""
    blind = world.ids["campaign_id"][0]
    rows = CSV + "cap_twist,ACT,1,1,3,false,,\ncap_twist,ACT,1,2,3,false,,\n"
    return [
        ("POST", f"{API}/imports/trials", {}, ("text/csv", rows)),
        ("POST", f"{API}/imports/trials", {}, ("text/csv", rows.replace(",1,", ",99,"))),
        ("POST", f"{API}/trials", {}, {"campaign_id": blind, "index": 1,
                                       "scores": [{"score": 3}, {"score": 3}]}),
    ]


# --- asking and comparing ----------------------------------------------------------------------


def _ask(world: World, who: str, face: str, call) -> tuple[int, str]:
    method, path, query, body = call
    client = (world.api if face == "api" else world.pages)[who]
    kwargs: dict = {"params": query, "follow_redirects": False}
    if isinstance(body, tuple):
        kwargs.update(content=body[1], headers={"Content-Type": body[0]})
    elif body is not None and face == "api":
        kwargs["json"] = body
    elif body is not None:
        kwargs["data"] = {"csrf_token": client.csrf}
    r = client.request(method, path, **kwargs)
    return r.status_code, _normalised(r.text)


def _normalised(text: str) -> str:
    for pattern, replacement in _MASKS:
        text = pattern.sub(replacement, text)
    return text


def _leaks(text: str) -> list[str]:
    """Titles that name a blind campaign's policy, and counts that include its trials."""
    found = [t for t in ("ACT on Cap Twist", "Quokka on Cap Twist") if t in text]
    try:
        doc = json.loads(text)
    except ValueError:
        doc = None
    if doc is not None:
        found += [f"{k}={v}" for k, v in _items(doc) if k in COUNT_KEYS and v in FORBIDDEN_COUNTS]
    else:
        found += [m.group(0) for m in re.finditer(
            r"(?<![\w.:/#=%-])(?:13|15|26|34|52|68)(?:\.0)?(?![\w.:%-]|,\d)", text)]
    return found


def _items(doc, key: str = ""):
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _items(v, k)
    elif isinstance(doc, list):
        for v in doc:
            yield from _items(v, key)
    elif isinstance(doc, int) and not isinstance(doc, bool):
        yield key, doc


def test_graders_and_viewers_learn_nothing_from_any_route(database_url, second_database_url,
                                                         tmp_path):
    second = second_database_url
    worlds = [_build(database_url, tmp_path, swap=False), _build(second, tmp_path, swap=True)]
    calls = [("api", c) for c in _api_calls(worlds[0])] + \
        [("pages", c) for c in _page_calls(worlds[0])]
    writes = [("api", c) for c in _write_probes(worlds[0])]
    assert len({c[1][1] for c in calls}) > 60, "the walk found too few routes"
    reads = [c for c in calls if c[1][0] == "GET"]
    writes = [c for c in calls if c[1][0] != "GET"] + writes  # after every read: they change
    walk = itertools.chain(itertools.product(("gina", "vic"), reads),  # both worlds alike
                           itertools.product(("gina", "vic"), writes))
    problems, answered = _walk(worlds, walk)
    assert not problems, "\n".join(problems[:20])
    assert answered > 150, f"only {answered} answers were 200: the walk is not reaching pages"
    _check_what_stays_visible(worlds[0])


def _walk(worlds: list[World], walk) -> tuple[list[str], int]:
    """Ask both worlds every call; what differs or leaks, and how many answers were 200."""
    problems, answered = [], 0
    for who, (face, call) in walk:
        answers = [_ask(w, who, face, call) for w in worlds]
        answered += answers[0][0] == 200
        where = f"{who} {call[0]} {call[1]} {call[2]}"
        if answers[0] != answers[1]:
            problems.append(f"{where}: the answer depends on which policy the blind campaigns "
                            f"are or on what another grader scored ({answers[0][0]} vs "
                            f"{answers[1][0]}): "
                            f"{_first_difference(*answers)}")
        for _status, text in answers if not call[1].startswith("/static/") else ():
            if leaks := _leaks(text):
                problems.append(f"{where}: {leaks[:3]}")
    return problems, answered


def _first_difference(a: tuple[int, str], b: tuple[int, str]) -> str:
    i = next((i for i, (x, y) in enumerate(zip(a[1], b[1], strict=False)) if x != y), min(len(a[1]),
                                                                           len(b[1])))
    return f"…{a[1][max(i - 80, 0):i + 80]!r} vs …{b[1][max(i - 80, 0):i + 80]!r}"


def _check_what_stays_visible(world: World) -> None:
    """The walk proves nothing if everything were hidden: other tasks stay visible, graders
    import into them, researchers see the blind campaigns as they are."""
    gina, rita = world.api["gina"], world.api["rita"]
    board = gina.get(f"{API}/tasks/peg_insertion/leaderboard").json()
    assert "rows" in board, board
    assert {r["policy"]: r["n"] for r in board["rows"]} == {"ViTacFormer": 5, "ACT": 3}
    assert board["meta"]["grading"]["awaiting"] == 3  # gabe's trials, said on the board
    full = rita.get(f"{API}/tasks/peg_insertion/leaderboard").json()
    assert {r["policy"]: r["n"] for r in full["rows"]} == {"ViTacFormer": 5, "ACT": 3, "DP": 3}
    assert gina.get(f"{API}/tasks/cap_twist/leaderboard").status_code == 403
    r = gina.post(f"{API}/imports/trials", headers={"Content-Type": "text/csv"},
                  content=CSV + "cap_twist,DP,99,1,3,false,,\ncap_twist,DP,99,2,3,false,,\n")
    assert r.status_code == 403 and r.json()["error"]["code"] == "blind_import"
    assert "campaign " not in r.json()["error"]["message"].replace("blind campaign", "")
    r = gina.post(f"{API}/imports/trials", headers={"Content-Type": "text/csv"},
                  content=CSV + "peg_insertion,Quokka,1,1,3,false,,\npeg_insertion,Quokka,1,2,3,false,,\n")
    assert r.status_code == 201, r.text
    full = rita.get(f"{API}/tasks/cap_twist/leaderboard").json()
    assert {r["policy"]: r["n"] for r in full["rows"]} == {"DP": 4, "ACT": 13, "Quokka": 9}
    blind = rita.get(f"{API}/campaigns/{world.ids['campaign_id'][0]}").json()
    assert blind["policy"] == "ACT" and blind["checkpoint_id"] == world.ids["checkpoint_id"][0]
    assert blind["name"] == "Blind campaign on Cap Twist"
