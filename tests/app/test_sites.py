"""Many sites, one server: a site reads its own raw arena pairs, those a researcher shares with it
and the global ranking; never another site's raw pairs. Memberships and shares are a
researcher's, and each is in the history."""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.core.settings import Settings
from app.models import Role
from app.services import seed, users
from app.services.history import entity_history
from app.web.main import create_app
from tests.app import test_blind_every_route as walk

API = "/api/v1"
POOL = ["ViTacFormer", "ACT", "DP"]


def _me(client, headers: dict) -> str:
    return client.get(f"{API}/auth/me", headers=headers).json()["username"]


def _join(client, researcher: dict, site: str, *, username: str | None = None, station: str | None = None) -> dict:
    r = client.post(f"{API}/sites/members", headers=researcher,
                    json={"site": site, "username": username, "station": station})
    assert r.status_code == 201, r.text
    return r.json()


def _pair(client, arena_id: int, headers: dict, marker: str, **extra) -> dict:
    draw = client.post(f"{API}/arenas/{arena_id}/draws", headers=headers)
    assert draw.status_code == 201, draw.text
    r = client.post(f"{API}/arenas/{arena_id}/pairs", headers=headers, json={
        "draw_id": draw.json()["id"], "task": "peg_insertion", "a": {"scores": [3, 2]},
        "b": {"scores": [1, 0]}, "preference": "A", "reason": f"{marker} reason",
        "initial_condition": f"{marker} corner", **extra})
    assert r.status_code == 201, r.text
    return r.json()


@pytest.fixture
def labs(client, rubric, researcher, make_user) -> dict:
    """Two sites with a grader each (ana at lab-a, bob at lab-b) and an arena with a pair of each."""
    ana, bob = make_user("grader", "ana"), make_user("grader", "bob")
    _join(client, researcher, "lab-a", username="ana")
    _join(client, researcher, "lab-b", username="bob")
    arena = client.post(f"{API}/arenas", headers=researcher, json={
        "name": "Two labs", "policies": POOL, "tasks": ["peg_insertion"], "seed": 2}).json()
    mine, theirs = _pair(client, arena["id"], ana, "LAB-A"), _pair(client, arena["id"], bob, "LAB-B")
    return {"ana": ana, "bob": bob, "arena": arena["id"], "mine": mine, "theirs": theirs}


def _readable(client, arena_id: int, headers: dict) -> set[str]:
    listed = client.get(f"{API}/arenas/{arena_id}/pairs", headers=headers).json()
    return {p["site"] for p in listed}


def test_a_site_reads_only_its_own_raw_pairs(client, labs, researcher):
    ana, arena = labs["ana"], labs["arena"]
    assert labs["mine"]["site"] == "lab-a" and labs["theirs"]["site"] == "lab-b"
    assert _readable(client, arena, ana) == {"lab-a"}
    assert _readable(client, arena, labs["bob"]) == {"lab-b"}
    assert _readable(client, arena, researcher) == {"lab-a", "lab-b"}
    theirs = labs["theirs"]["id"]
    for path in (f"/arenas/pairs/{theirs}", f"/arenas/pairs/{theirs}/history"):
        r = client.get(API + path, headers=ana)
        assert r.status_code == 404 and r.json()["error"]["message"] == f"no pair with id {theirs}", path
    csv = client.get(f"{API}/arenas/{arena}/pairs.csv", headers=ana)
    assert csv.status_code == 200 and "LAB-A reason" in csv.text and "LAB-B" not in csv.text
    r = client.patch(f"{API}/arenas/pairs/{theirs}", headers=ana, json={
        "version": 1, "reason_for_change": "x", "preference": "B"})
    assert r.status_code == 404
    page = client.get(f"/arenas/{arena}", headers=ana).text
    assert "LAB-A reason" in page and "LAB-B" not in page


def test_the_ranking_counts_every_site_and_cuts_by_site(client, labs, researcher):
    arena = labs["arena"]
    for k in range(4):
        _pair(client, arena, labs["ana" if k % 2 else "bob"], f"more {k}")
    client.post(f"{API}/arenas/{arena}/reveal", headers=researcher)
    board = client.get(f"{API}/arenas/{arena}/ranking", headers=labs["ana"]).json()
    assert board["n_pairs"] == 6  # both sites' pairs
    cut = client.get(f"{API}/arenas/{arena}/ranking", headers=labs["ana"], params={"site": "lab-b"}).json()
    assert cut["n_pairs"] == 3


def test_a_researcher_shares_a_site_per_arena_or_everywhere_and_the_history_says_so(client, labs, researcher, db):
    ana, arena = labs["ana"], labs["arena"]
    other = client.post(f"{API}/arenas", headers=researcher, json={
        "name": "Elsewhere", "policies": POOL, "tasks": ["peg_insertion"], "seed": 4}).json()["id"]
    _pair(client, other, labs["bob"], "LAB-B other")
    r = client.post(f"{API}/sites/shares", headers=researcher, json={
        "site": "lab-b", "with_site": "lab-a", "arena_id": arena, "reason": "joint paper"})
    assert r.status_code == 201, r.text
    assert _readable(client, arena, ana) == {"lab-a", "lab-b"}
    assert _readable(client, other, ana) == set()  # shared in one arena only
    assert client.get(f"{API}/arenas/pairs/{labs['theirs']['id']}", headers=ana).status_code == 200
    assert _readable(client, arena, labs["bob"]) == {"lab-b"}  # a share goes one way
    everywhere = client.post(f"{API}/sites/shares", headers=researcher, json={
        "site": "lab-b", "with_site": "lab-a"}).json()
    assert _readable(client, other, ana) == {"lab-b"}
    again = client.post(f"{API}/sites/shares", headers=researcher, json={"site": "lab-b", "with_site": "lab-a"})
    assert again.status_code == 409 and "every arena" in again.json()["error"]["message"]
    assert client.delete(f"{API}/sites/shares/{everywhere['id']}?reason=paper%20out",
                         headers=researcher).status_code == 204
    assert _readable(client, other, ana) == set()
    assert client.delete(f"{API}/sites/shares/{r.json()['id']}", headers=researcher).status_code == 204
    assert _readable(client, arena, ana) == {"lab-a"}
    kept = entity_history(db, entity="site_share", entity_id=r.json()["id"])
    assert [(h.action, h.reason) for h in kept] == [("create", "joint paper"), ("delete", "")]
    assert [h.reason for h in entity_history(db, entity="site_share", entity_id=everywhere["id"])] == [
        "", "paper out"]


def test_only_researchers_manage_sites_and_members_record_for_their_own(client, labs, researcher, make_user):
    ana, arena = labs["ana"], labs["arena"]
    assert client.post(f"{API}/sites/members", headers=ana, json={"site": "lab-a", "username": "bob"}
                       ).status_code == 403
    assert client.post(f"{API}/sites/shares", headers=ana, json={"site": "lab-b", "with_site": "lab-a"}
                       ).status_code == 403
    assert client.get(f"{API}/sites", headers=ana).status_code == 403
    draw = client.post(f"{API}/arenas/{arena}/draws", headers=ana).json()
    body = {"draw_id": draw["id"], "task": "peg_insertion", "a": {"scores": [3, 2]}, "b": {"scores": [1, 0]},
            "preference": "A", "site": "lab-b"}
    r = client.post(f"{API}/arenas/{arena}/pairs", headers=ana, json=body)
    assert r.status_code == 422 and "you record pairs for site 'lab-a'" in r.json()["error"]["message"]
    loner = make_user("grader")
    r = client.post(f"{API}/arenas/{arena}/pairs", headers=loner, json=body)
    assert r.status_code == 403 and r.json()["error"]["code"] == "not_a_member"
    bad = client.post(f"{API}/sites/members", headers=researcher, json={"site": "Lab A!", "username": "ana"})
    assert bad.status_code == 422
    both = client.post(f"{API}/sites/members", headers=researcher,
                       json={"site": "lab-a", "username": "ana", "station": "rig-1"})
    assert both.status_code == 422 and "either" in both.json()["error"]["message"]
    moved = _join(client, researcher, "lab-b", username="ana")  # one site at a time
    assert moved["site"] == "lab-b"
    assert _readable(client, arena, ana) == {"lab-a", "lab-b"}  # lab-b's, and the pair ana recorded
    sites = {s["name"]: s for s in client.get(f"{API}/sites", headers=researcher).json()}
    assert sites["lab-b"]["users"] == ["bob", "ana"] and sites["lab-a"]["users"] == []
    assert sites["lab-a"]["pairs"] == 1


def test_a_station_token_reads_and_records_as_its_station_s_site(client, labs, researcher, db):
    robot = users.create_user(db, username="robot", role=Role.grader, password=None)
    token = users.create_token(db, user=robot, station="rig-b").token
    station = {"Authorization": f"Bearer {token}"}
    assert _readable(client, labs["arena"], station) == set()  # a station of no site, a user of none
    _join(client, researcher, "lab-b", station="rig-b")
    assert _readable(client, labs["arena"], station) == {"lab-b"}
    pair = _pair(client, labs["arena"], station, "ROBOT")
    assert (pair["site"], pair["station"]) == ("lab-b", "rig-b")
    assert _readable(client, labs["arena"], labs["ana"]) == {"lab-a"}


def test_the_command_line_adds_members_and_shares(labs, client, researcher, settings, monkeypatch):
    import typer
    from typer.testing import CliRunner

    from app.cli import accounts
    from app.core.settings import get_settings

    monkeypatch.setenv("VITACEVAL_DATA_DIR", str(settings.data_dir))
    monkeypatch.setenv("VITACEVAL_DATABASE_URL", settings.database_url)
    get_settings.cache_clear()
    root = typer.Typer()
    accounts.register(root)
    run = CliRunner().invoke
    r = run(root, ["site", "add", "lab-b", "--station", "rig-b"])
    assert r.exit_code == 0 and "station rig-b is now in site 'lab-b'" in r.output, r.output
    r = run(root, ["site", "share", "lab-b", "--with", "lab-a", "--arena", str(labs["arena"]), "--reason", "audit"])
    assert r.exit_code == 0 and f"in arena {labs['arena']}" in r.output, r.output
    assert _readable(client, labs["arena"], labs["ana"]) == {"lab-a", "lab-b"}
    r = run(root, ["site", "add", "Lab B", "--user", "ana"])
    assert r.exit_code == 2 and "error: site: String should match pattern" in r.output, r.output
    r = run(root, ["site", "list"])
    listed = {s["name"]: s for s in __import__("json").loads(r.stdout)}
    assert listed["lab-b"]["stations"] == ["rig-b"] and listed["lab-b"]["shared_with"][0]["with_site"] == "lab-a"
    get_settings.cache_clear()


# --- every route, walked as a site member ------------------------------------------------------


def _site_world(url: str, tmp_path) -> tuple[walk.World, dict]:
    """lab-a (ana, a grader, and station rig-a), lab-b (bob) and lab-c (cleo, whose pairs are
    shared with lab-a in this arena); one pair of each site, marked in its reason and set-up."""
    app = create_app(Settings(data_dir=tmp_path / "data", database_url=url, secret_key="test-secret-key"))
    headers = {}
    with Session(app.state.engine, expire_on_commit=False) as db:
        seed.seed_paper(db, with_trials=True)
        for name, role in {"ana": Role.grader, "bob": Role.grader, "cleo": Role.grader,
                           "rita": Role.researcher}.items():
            user = users.create_user(db, username=name, role=role, password=walk.PASSWORD)
            headers[name] = {"Authorization": f"Bearer {users.create_token(db, user=user).token}"}
        robot = users.create_user(db, username="robot", role=Role.grader, password=None)
        headers["station"] = {"Authorization": f"Bearer {users.create_token(db, user=robot, station='rig-a').token}"}
    c = TestClient(app)
    rita = headers["rita"]
    for name, site in (("ana", "lab-a"), ("bob", "lab-b"), ("cleo", "lab-c")):
        _join(c, rita, site, username=name)
    _join(c, rita, "lab-a", station="rig-a")
    arena = c.post(f"{API}/arenas", headers=rita, json={
        "name": "Three labs", "policies": POOL, "tasks": ["peg_insertion"], "seed": 9}).json()["id"]
    share = c.post(f"{API}/sites/shares", headers=rita, json={"site": "lab-c", "with_site": "lab-a",
                                                              "arena_id": arena}).json()["id"]
    pairs = [_pair(c, arena, headers[who], marker)["id"]
             for who, marker in (("ana", "LAB-A"), ("bob", "SECRET-B"), ("cleo", "SHARED-C"))]
    assert c.post(f"{API}/arenas/{arena}/reveal", headers=rita).status_code == 200
    names = set()
    for template in app.openapi()["paths"]:
        names |= set(re.findall(r"{(\w+)}", template))
    for route in walk._route_table(app.routes):
        names |= set(re.findall(r"{(\w+)}", route.path))
    ids = {n: [1] for n in names}
    ids.update(arena_id=[arena], pair_id=pairs, ext=["csv", "json"], session_id=[10**6], token_id=[10**6],
               member_id=[10**6], share_id=[share], username=["ana"], slug=["peg_insertion"],
               name=["vitacformer"], policy_id=[1], campaign_id=[1], checkpoint_id=[1])
    world = walk.World(app=app, ids=ids)
    world.api = {"ana": TestClient(app, headers=headers["ana"]), "station": TestClient(app, headers=headers["station"])}
    world.pages = {"ana": walk._signed_in(app, "ana")}
    return world, headers


@pytest.mark.slow
def test_no_route_shows_another_site_s_raw_pairs(database_url, tmp_path):
    world, _ = _site_world(database_url, tmp_path)
    api = [c for c in walk._api_calls(world)]
    pages = [c for c in walk._page_calls(world)]
    assert any(c[1].endswith("/pairs") for c in api), "the walk found no pair routes"
    calls = [(who, "api", c) for who in ("ana", "station") for c in api if c[0] == "GET"]
    calls += [("ana", "pages", c) for c in pages if c[0] == "GET"]
    calls += [(who, "api", c) for who in ("ana", "station") for c in api if c[0] != "GET"]
    calls += [("ana", "pages", c) for c in pages if c[0] != "GET"]
    problems, seen = [], {"LAB-A": 0, "SHARED-C": 0}
    for who, face, call in calls:
        status, text = walk._ask(world, who, face, call)
        if "SECRET-B" in text:
            problems.append(f"{who} {call[0]} {call[1]} {call[2]}: shows lab-b's raw pair ({status})")
        for marker in seen:
            seen[marker] += marker in text
    assert not problems, "\n".join(problems[:20])
    assert seen["LAB-A"] >= 4 and seen["SHARED-C"] >= 4, seen  # the walk reached the pairs it may read
