"""Bulk import (CSV body, multipart file, JSON rows) and export: all-or-nothing, round trip."""

from __future__ import annotations

import io

import pandas as pd
from sqlalchemy import event, text

API = "/api/v1"
CSV = {"Content-Type": "text/csv"}


def count(db, table: str) -> int:
    return db.exec(text(f"SELECT count(*) FROM {table}")).one()[0]


def test_paper_csv_round_trips_byte_for_byte(paper_csv, client, researcher, rubric):
    original = paper_csv.read_text(encoding="utf-8")
    r = client.post(f"{API}/imports/trials", headers={**researcher, **CSV}, content=original)
    assert r.status_code == 201, r.text
    assert r.json()["trials"] == 350 and r.json()["stage_scores"] == 970
    exported = client.get(f"{API}/exports/trials", headers=researcher)
    assert exported.status_code == 200
    assert exported.headers["content-type"].startswith("text/csv")
    assert exported.text == original


def test_multipart_upload_and_filtered_export(paper_csv, client, researcher, rubric):
    original = paper_csv.read_bytes()
    r = client.post(f"{API}/imports/trials", headers=researcher,
                    files={"file": ("paper.csv", original, "text/csv")})
    assert r.status_code == 201, r.text
    part = client.get(f"{API}/exports/trials?task=vase_wipe&policy=ACT", headers=researcher).text
    frame = pd.read_csv(io.StringIO(part))
    assert set(frame["task"]) == {"vase_wipe"} and set(frame["policy"]) == {"ACT"}
    full = pd.read_csv(io.BytesIO(original), keep_default_na=False)
    want = full[(full.task == "vase_wipe") & (full.policy == "ACT")].reset_index(drop=True)
    pd.testing.assert_frame_equal(pd.read_csv(io.StringIO(part), keep_default_na=False), want)


def test_json_rows_import(client, researcher, rubric, db):
    rows = [{"task": "cap_twist", "policy": "ACT", "trial": t, "stage": s, "score": 2,
             "intervention": s == 2, "grader": "sam", "notes": f"t{t}s{s}"}
            for t in (1, 2) for s in (1, 2)]
    r = client.post(f"{API}/imports/trials", headers=researcher, json={"rows": rows})
    assert r.status_code == 201, r.text
    assert (r.json()["trials"], count(db, "stage_score")) == (2, 4)
    back = pd.read_csv(io.StringIO(client.get(f"{API}/exports/trials", headers=researcher).text))
    assert list(back["notes"]) == ["t1s1", "t1s2", "t2s1", "t2s2"]
    assert list(back["intervention"]) == [False, True, False, True]


def test_one_bad_row_stores_nothing_and_names_its_line(paper_csv, client, grader, rubric, db):
    lines = paper_csv.read_text().splitlines()
    lines[700] = lines[700].rsplit(",", 4)[0] + ",7,false,paper,"
    r = client.post(f"{API}/imports/trials", headers={**grader, **CSV},
                    content="\n".join(lines) + "\n")
    assert r.status_code == 422
    err = r.json()["error"]
    assert err["code"] == "invalid_trials"
    assert err["details"]["problems"] == [
        {"line": 701, "field": "score", "message": "'7' is not an integer score 0–3"}]
    assert "line 701" in err["message"]
    assert count(db, "trial") == 0 and count(db, "campaign") == 0


def test_unknown_policy_is_an_error_unless_asked_to_create(client, grader, researcher,
                                                          rubric, db):
    body = ("task,policy,trial,stage,score,intervention\n"
            "peg_insertion,Octo,1,1,3,false\npeg_insertion,Octo,1,2,3,false\n")
    r = client.post(f"{API}/imports/trials", headers={**grader, **CSV}, content=body)
    assert r.status_code == 422 and r.json()["error"]["code"] == "unknown_policy"
    assert "create_policies=true" in r.json()["error"]["message"]
    r = client.post(f"{API}/imports/trials?create_policies=true", headers={**grader, **CSV},
                    content=body)
    assert r.status_code == 403
    assert count(db, "trial") == 0
    r = client.post(f"{API}/imports/trials?create_policies=true",
                    headers={**researcher, **CSV}, content=body)
    assert r.status_code == 201 and r.json()["created_policies"] == ["Octo"]
    names = [p["name"] for p in client.get(f"{API}/policies?limit=50",
                                           headers=grader).json()["items"]]
    assert "Octo" in names


def test_a_resent_import_is_a_retry_and_overlapping_trials_a_conflict(paper_csv, client, researcher,
                                                                       rubric, db):
    body = paper_csv.read_text()
    first = client.post(f"{API}/imports/trials", headers={**researcher, **CSV}, content=body)
    assert first.status_code == 201
    again = client.post(f"{API}/imports/trials", headers={**researcher, **CSV}, content=body)
    assert again.status_code == 200 and again.json()["replayed"] is True
    assert again.json()["import_id"] == first.json()["import_id"]
    assert again.json()["trials"] == first.json()["trials"] == 350
    assert count(db, "trial") == 350
    overlapping = body.replace("paper,\n", "paper,retyped\n", 1)  # one note differs: not a retry
    r = client.post(f"{API}/imports/trials", headers={**researcher, **CSV}, content=overlapping)
    assert r.status_code == 409 and r.json()["error"]["code"] == "duplicate_trial_index"
    assert len(r.json()["error"]["details"]["problems"]) == 200
    assert count(db, "trial") == 350


def test_new_trials_append_to_the_open_campaign(client, grader, rubric, db):
    one = "task,policy,trial,stage,score,intervention\npeg_insertion,DP,{n},1,3,false\n" \
          "peg_insertion,DP,{n},2,1,false\n"
    for n in (1, 2):
        r = client.post(f"{API}/imports/trials", headers={**grader, **CSV},
                        content=one.format(n=n))
        assert r.status_code == 201
    assert count(db, "campaign") == 1 and count(db, "trial") == 2


def test_trial_numbers_between_stored_ones_are_free_and_stored_ones_are_not(client, grader,
                                                                             rubric, db):
    def body(*numbers: int) -> str:
        return "task,policy,trial,stage,score,intervention\n" + "".join(
            f"peg_insertion,DP,{n},1,3,false\npeg_insertion,DP,{n},2,1,false\n" for n in numbers)

    def post(*numbers: int):
        return client.post(f"{API}/imports/trials", headers={**grader, **CSV},
                           content=body(*numbers))

    assert post(1, 3).status_code == 201
    assert post(2, 4).status_code == 201  # 2 lies between 1 and 3, and is free
    taken = post(5, 3)
    assert taken.status_code == 409, taken.text
    assert [p["trial"] for p in taken.json()["error"]["details"]["problems"]] == [3]
    assert count(db, "trial") == 4 and count(db, "campaign") == 1


def test_a_one_trial_import_sends_few_statements(app, client, grader, rubric):
    """A station's import: who is asking, the benchmark and the retry check, the rubric key,
    the tasks, blind campaigns, the version bump, the retry check under the lock, the batch,
    the target campaign with its overlap count, the outcome count and the tally (the rows
    themselves go to the driver in bulk, not counted here)."""
    one = ("task,policy,trial,stage,score,intervention\npeg_insertion,DP,{n},1,3,false\n"
           "peg_insertion,DP,{n},2,1,false\n")
    assert client.post(f"{API}/imports/trials", headers={**grader, **CSV},
                       content=one.format(n=1)).status_code == 201
    sent: list[str] = []

    def note(_conn, _cursor, statement, *_):  # noqa: ANN001
        sent.append(statement)

    event.listen(app.state.engine, "before_cursor_execute", note)
    try:
        r = client.post(f"{API}/imports/trials", headers={**grader, **CSV}, content=one.format(n=2))
    finally:
        event.remove(app.state.engine, "before_cursor_execute", note)
    assert r.status_code == 201, r.text
    assert len(sent) <= 15, "\n".join(sent)  # 15: the off-schedule check


def test_export_with_no_trials_is_just_the_header(client, grader, rubric):
    r = client.get(f"{API}/exports/trials", headers=grader)
    assert r.status_code == 200
    assert r.text == "task,policy,trial,stage,score,intervention,grader,notes\n"


def test_text_with_backslashes_tabs_and_line_breaks_is_stored_as_sent(client, researcher,
                                                                       rubric, db):
    """PostgreSQL takes an import's rows as COPY text, where these characters are special."""
    awkward = ["back\\slash", "tab\there", "two\nlines", "\\N", "a\\tb", "\\\\", "naïve, \"q\"",
               "\\.", "end\\"]
    names = [a for a in awkward if "\t" not in a and "\n" not in a]  # names are one line
    rows = [{"task": "cap_twist", "policy": "ACT", "trial": t, "stage": s, "score": 2,
             "intervention": False, "grader": names[t % len(names)], "notes": awkward[-t] + str(s),
             "initial_condition": awkward[(t + 3) % len(awkward)], "block": t if t % 2 else None}
            for t in range(1, len(awkward) + 1) for s in (1, 2)]
    r = client.post(f"{API}/imports/trials", headers=researcher, json={"rows": rows})
    assert r.status_code == 201, r.text
    stored = db.exec(text('SELECT t."index", t.grader, t.initial_condition, t.block, s.stage, '
                          "s.rationale FROM trial t JOIN stage_score s ON s.trial_id = t.id "
                          'ORDER BY t."index", s.stage')).all()
    assert [tuple(row) for row in stored] == [
        (r["trial"], r["grader"], r["initial_condition"], r["block"], r["stage"], r["notes"])
        for r in rows]


def test_an_imported_trial_names_who_imported_it(client, make_user, rubric, db):
    """The importer is the import batch's author, read by each trial's history; the trial rows
    carry no author of their own (a NULL key the database need not check per trial)."""
    head = "task,policy,trial,stage,score,intervention,grader,notes\n"
    someone = make_user("researcher", username="rita")
    r = client.post(f"{API}/imports/trials", headers={**someone, **CSV},
                    content=head + "cap_twist,ACT,1,1,3,false,sam,\ncap_twist,ACT,1,2,2,false,sam,\n")
    assert r.status_code == 201, r.text
    from app.services import imports
    imports.import_trials(db, csv_text=head + "cap_twist,ACT,2,1,1,false,sam,\n"
                          "cap_twist,ACT,2,2,0,false,sam,\n", source="cli.csv", actor=None)
    ids = dict(db.exec(text('SELECT "index", id FROM trial')).all())
    first = [client.get(f"{API}/trials/{ids[n]}/history", headers=someone).json()[0]
             for n in (1, 2)]
    assert [(e["action"], e["actor"], e["changes"].get("grader")) for e in first] == [
        ("create", "rita", "sam"), ("create", "cli", None)]
    assert first[1]["changes"]["source"] == "cli.csv"
    assert count(db, "trial WHERE created_by_id IS NOT NULL") == 0
