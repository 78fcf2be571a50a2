"""Bad input gets a 4xx with a message a person can act on, and nothing is stored."""

from __future__ import annotations

import pytest
from sqlalchemy import text

API = "/api/v1"


@pytest.fixture
def nothing_stored(db):
    """After the test: no trial, score or policy was added."""
    before = {t: db.exec(text(f"SELECT count(*) FROM {t}")).one()[0]
              for t in ("trial", "stage_score", "policy", "campaign")}
    yield
    db.rollback()
    after = {t: db.exec(text(f"SELECT count(*) FROM {t}")).one()[0] for t in before}
    assert after == before


def message(r, status: int, *needles: str) -> dict:
    assert r.status_code == status, r.text
    err = r.json()["error"]
    for needle in needles:
        assert needle in err["message"], err
    return err


def trial(campaign_id, *values, **extra):
    return {"campaign_id": campaign_id, "scores": [{"score": v} for v in values], **extra}


@pytest.mark.parametrize(("score", "needle"), [
    (4, "less than or equal to 3"), (-1, "greater than or equal to 0"),
    ("3", "valid integer"), (2.5, "valid integer"), (True, "valid integer"),
    (None, "valid integer"),
])
def test_score_outside_0_3_or_not_an_integer(client, grader, campaign, nothing_stored,
                                             score, needle):
    body = {"campaign_id": campaign["id"], "scores": [{"score": 3}, {"score": score}]}
    err = message(client.post(f"{API}/trials", headers=grader, json=body), 422, needle)
    assert err["details"]["problems"][0]["loc"] == ["body", "scores", "1", "score"]
    assert "body.scores.1.score" in err["message"]


@pytest.mark.parametrize("values", [(3,), (3, 2, 1)])
def test_wrong_number_of_stages(client, grader, campaign, nothing_stored, values):
    r = client.post(f"{API}/trials", headers=grader, json=trial(campaign["id"], *values))
    err = message(r, 422, "has 2 stages", f"got {len(values)}")
    assert err["code"] == "wrong_stage_count"


def test_unknown_campaign_task_and_policy(client, grader, researcher, rubric, nothing_stored):
    message(client.post(f"{API}/trials", headers=grader, json=trial(999, 3, 3)), 404,
            "no campaign with id 999")
    r = client.post(f"{API}/campaigns", headers=researcher,
                    json={"task": "juggling", "policy": "ACT"})
    assert message(r, 404, "no task 'juggling'")["details"]["known"][0] == "book_flip"
    r = client.post(f"{API}/campaigns", headers=researcher,
                    json={"task": "peg_insertion", "policy": "GPT-9"})
    assert "ViTacFormer" in message(r, 404, "no policy 'GPT-9'")["details"]["known"]
    csv = "task,policy,trial,stage,score,intervention\njuggling,ACT,1,1,3,false\n"
    r = client.post(f"{API}/imports/trials", headers={**grader, "Content-Type": "text/csv"},
                    content=csv)
    message(r, 422, "unknown task 'juggling'")
    message(client.get(f"{API}/tasks/juggling/leaderboard", headers=grader), 404, "juggling")


def test_duplicate_trial_index_in_a_campaign(client, grader, campaign, db):
    assert client.post(f"{API}/trials", headers=grader,
                       json=trial(campaign["id"], 3, 3, index=4)).status_code == 201
    r = client.post(f"{API}/trials", headers=grader, json=trial(campaign["id"], 1, 1, index=4))
    assert message(r, 409, "already has a trial 4")["code"] == "duplicate_trial_index"
    assert db.exec(text("SELECT count(*) FROM trial")).one()[0] == 1
    csv = ("task,policy,trial,stage,score,intervention\n"
           "peg_insertion,ACT,1,1,3,false\npeg_insertion,ACT,1,2,3,false\n"
           "peg_insertion,ACT,1,2,2,false\n")
    r = client.post(f"{API}/imports/trials", headers={**grader, "Content-Type": "text/csv"},
                    content=csv)
    message(r, 422, "duplicate score")
    assert db.exec(text("SELECT count(*) FROM trial")).one()[0] == 1


def test_oversized_body(client, grader, rubric, nothing_stored):
    big = "task,policy,trial,stage,score,intervention\n" + "x" * (3 * 1024 * 1024)
    r = client.post(f"{API}/imports/trials", headers={**grader, "Content-Type": "text/csv"},
                    content=big)
    err = message(r, 413, "larger than the limit")
    assert err["details"]["limit_bytes"] == 2 * 1024 * 1024

    def chunks():
        for _ in range(48):
            yield b"y" * 65536

    r = client.post(f"{API}/imports/trials", headers={**grader, "Content-Type": "text/csv"},
                    content=chunks())
    message(r, 413, "larger than the limit")


def test_wrong_content_type(client, grader, campaign, nothing_stored):
    r = client.post(f"{API}/trials", headers={**grader, "Content-Type": "text/plain"},
                    content=b'{"campaign_id": 1, "scores": [{"score": 3}, {"score": 3}]}')
    assert message(r, 415, "application/json")["code"] == "unsupported_media_type"
    r = client.post(f"{API}/imports/trials", headers={**grader, "Content-Type": "application/xml"},
                    content=b"<trials/>")
    message(r, 415, "text/csv", "multipart/form-data", "application/json")


@pytest.mark.parametrize(("body", "needle"), [
    (b"", "empty"),
    (b"task,policy\npeg_insertion,ACT\n", "missing column"),
    (b'task,policy,trial,stage,score,intervention\n"peg_insertion,ACT,1,1,3,false\n',
     "not a readable CSV"),
    (b"task,policy,trial,stage,score,intervention\npeg_insertion,ACT,1,1,3,maybe\n"
     b"peg_insertion,ACT,1,2,3,false\n", "'maybe' is not true/false"),
    (b"task,policy,trial,stage,score,intervention\npeg_insertion,ACT,one,1,3,false\n",
     "'one' is not a trial number"),
    (b"task,policy,trial,stage,score,intervention\npeg_insertion,ACT,1,1,3,false\n",
     "missing stage(s) 2"),
    (b"\xff\xfe\x00t\x00a\x00s\x00k", "not UTF-8"),
])
def test_malformed_csv(client, grader, rubric, nothing_stored, body, needle):
    r = client.post(f"{API}/imports/trials", headers={**grader, "Content-Type": "text/csv"},
                    content=body)
    assert r.status_code == 422, r.text
    assert needle in r.json()["error"]["message"], r.json()


@pytest.mark.parametrize("name", ["Bad\x07Bell", "Two\nLines", "Nul\x00Byte", "Tab\tHere",
                                  "Esc\x1b[31m"])
def test_names_with_control_characters(client, researcher, grader, campaign, nothing_stored,
                                       name):
    r = client.post(f"{API}/policies", headers=researcher,
                    json={"benchmark": "vitacformer", "name": name})
    message(r, 422, "control characters")
    r = client.post(f"{API}/trials", headers=grader,
                    json=trial(campaign["id"], 3, 3, grader=name))
    message(r, 422, "control characters")
    csv = ("task,policy,trial,stage,score,intervention\n"
           f'peg_insertion,"{name}",1,1,3,false\npeg_insertion,"{name}",1,2,3,false\n')
    r = client.post(f"{API}/imports/trials?create_policies=true",
                    headers={**researcher, "Content-Type": "text/csv"},
                    content=csv.encode("utf-8", "surrogatepass"))
    assert r.status_code == 422, r.text


def test_malformed_json_and_bad_if_match(client, grader, campaign, nothing_stored):
    r = client.post(f"{API}/trials", headers={**grader, "Content-Type": "application/json"},
                    content=b'{"campaign_id": 1, "scores": [')
    assert message(r, 422, "JSON")["code"] == "invalid_request"
    r = client.patch(f"{API}/trials/1", headers={**grader, "If-Match": "banana"},
                     json={"notes": "x"})
    message(r, 400, "If-Match")


def test_huge_numbers_are_refused_not_overflowed(client, grader, campaign, nothing_stored):
    message(client.get(f"{API}/trials/{2**70}", headers=grader), 422, "less than or equal")
    message(client.post(f"{API}/trials", headers=grader,
                        json=trial(campaign["id"], 3, 3, index=2**40)), 422, "index")


def test_control_characters_in_imported_grader_or_notes(client, grader, rubric,
                                                        nothing_stored):
    csv = ('task,policy,trial,stage,score,intervention,grader,notes\n'
           'peg_insertion,ACT,1,1,3,false,"ann\x00",\n'
           'peg_insertion,ACT,1,2,3,false,ann,"bell\x07"\n')
    r = client.post(f"{API}/imports/trials", headers={**grader, "Content-Type": "text/csv"},
                    content=csv.encode())
    err = message(r, 422, "control characters")
    assert {p["field"] for p in err["details"]["problems"]} == {"grader", "notes"}


def test_lone_surrogates_are_refused(client, grader, admin, rubric, nothing_stored):
    rows = ('[{"task": "peg_insertion", "policy": "ACT\\ud800", "trial": 1, "stage": 1, '
            '"score": 3}]')
    r = client.post(f"{API}/imports/trials", content=rows.encode(),
                    headers={**grader, "Content-Type": "application/json"})
    message(r, 422, "surrogate")
    r = client.post(f"{API}/users", content=b'{"username": "zed", "password": "abc\\udc00defgh"}',
                    headers={**admin, "Content-Type": "application/json"})
    message(r, 422, "unicode")
    r = client.post(f"{API}/users", content=b'{"username": "zed", "password": "abcdefgh", '
                    b'"full_name": "Z\\ud800"}', headers={**admin, "Content-Type": "application/json"})
    assert r.status_code == 422 and r.json()["error"]["code"] == "invalid_request"


def test_nul_bytes_in_query_and_form_fields_are_not_a_server_error(client, grader, rubric, db):
    r = client.get(f"{API}/exports/trials?policy=AC%00T", headers=grader)
    message(r, 422, "control characters")
    page = client.get("/login")
    token = page.text.split('name="csrf_token" value="')[1].split('"')[0]
    r = client.post("/login", data={"username": "ad\x00min", "password": "whatever-1",
                                    "csrf_token": token})
    assert r.status_code == 401


def test_import_naming_odd_tasks_with_two_benchmarks(client, grader, admin, rubric,
                                                     nothing_stored):
    second = {"benchmark": {"name": "other"}, "tasks": [{
        "slug": "stack", "name": "Stack", "stages": [
            {"name": "Pick", "weight": 1, "levels": ["0", "1", "2", "3"]}],
        "criteria": [{"name": "success", "min_scores": 3}]}]}
    assert client.post(f"{API}/benchmarks/documents", headers=admin,
                       json=second).status_code == 201
    rows = [{"task": "t\x00", "policy": "ACT", "trial": 1, "stage": 1, "score": 3}]
    r = client.post(f"{API}/imports/trials", headers=grader, json=rows)
    message(r, 422, "several benchmarks")


@pytest.mark.parametrize("url", [
    f"{API}/tables/ablation?tasks=peg_insertion,a%00b",
    f"{API}/tables/success?policies=ACT%00",
    f"{API}/tasks/peg%00insertion/leaderboard",
])
def test_a_url_with_a_nul_character_is_refused_not_a_server_error(client, grader, paper, url):
    # PostgreSQL cannot compare text with a NUL: looking the name up used to fail with a 500.
    err = message(client.get(url, headers=grader), 422, "NUL")
    assert err["code"] == "invalid_url"
    ok = client.get(url.replace("%00", ""), headers=grader)
    assert ok.status_code < 500, ok.text
