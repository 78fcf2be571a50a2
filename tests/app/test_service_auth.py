"""Accounts and roles: 401 without or with bad credentials, 403 for a role that is too low,
hashed tokens and passwords, browser sign-in with a signed cookie and CSRF checks."""

from __future__ import annotations

import re

import pytest
from sqlalchemy import text

from app.core import security
from app.models import ApiToken, User
from app.services import users
from tests.conftest import APP_PASSWORD_HASHER


def scores(*values: int) -> list[dict]:
    return [{"score": v} for v in values]


def error(r) -> dict:
    body = r.json()
    assert set(body) == {"error"} and set(body["error"]) == {"code", "message", "details"}
    return body["error"]


def test_no_credentials_is_401_with_the_error_shape(client, rubric):
    r = client.get("/api/v1/tasks")
    assert r.status_code == 401
    assert r.headers["www-authenticate"] == "Bearer"
    assert error(r)["code"] == "not_authenticated"


@pytest.mark.parametrize("header", ["Bearer vte_not-a-real-token", "Basic YWRtaW46YWRtaW4=",
                                    "Bearer "])
def test_bad_credentials_are_401(client, rubric, header):
    r = client.get("/api/v1/tasks", headers={"Authorization": header})
    assert r.status_code == 401, r.text
    assert error(r)["code"] == "not_authenticated"


def test_role_matrix(client, rubric, admin, researcher, grader, viewer, campaign):
    trial = {"campaign_id": campaign["id"], "scores": scores(3, 2)}
    policy = {"benchmark": "vitacformer", "name": "New policy"}
    task = {"benchmark": "vitacformer", "slug": "new_task", "name": "New task",
            "stages": [{"name": "Only", "weight": 1, "levels": ["a", "b", "c", "d"]}],
            "criteria": [{"name": "success", "min_scores": 3}]}
    expect = {  # role -> (trial, policy, task, users list)
        "viewer": (403, 403, 403, 403), "grader": (201, 403, 403, 403),
        "researcher": (201, 201, 403, 403), "admin": (201, 409, 201, 200),
    }
    for role, headers in (("viewer", viewer), ("grader", grader),
                          ("researcher", researcher), ("admin", admin)):
        got = (client.post("/api/v1/trials", headers=headers, json=trial).status_code,
               client.post("/api/v1/policies", headers=headers, json=policy).status_code,
               client.post("/api/v1/tasks", headers=headers, json=task).status_code,
               client.get("/api/v1/users", headers=headers).status_code)
        assert got == expect[role], role
        assert client.get("/api/v1/tasks", headers=headers).status_code == 200


def test_forbidden_explains_the_role_needed(client, rubric, viewer):
    r = client.post("/api/v1/policies", headers=viewer,
                    json={"benchmark": "vitacformer", "name": "X"})
    assert r.status_code == 403
    assert "researcher" in error(r)["message"] and "viewer" in error(r)["message"]


def test_tokens_are_stored_hashed_and_can_be_revoked(client, db, make_user):
    headers = make_user("grader", username="gina")
    r = client.post("/api/v1/auth/tokens", headers=headers, json={"name": "laptop"})
    assert r.status_code == 201
    token = r.json()["token"]
    stored = db.exec(text("SELECT token_hash FROM api_token")).scalars().all()
    assert security.hash_token(token) in stored and token not in stored
    assert all(token not in str(row) for row in db.exec(text("SELECT * FROM api_token")).all())
    mine = {"Authorization": f"Bearer {token}"}
    assert client.get("/api/v1/auth/me", headers=mine).json()["username"] == "gina"
    assert client.delete(f"/api/v1/auth/tokens/{r.json()['id']}", headers=mine).status_code == 200
    assert client.get("/api/v1/auth/me", headers=mine).status_code == 401


def test_expired_token_and_deactivated_user_are_401(client, db, make_user, admin):
    headers = make_user("grader", username="old")
    db.exec(text("UPDATE api_token SET expires_at = '2000-01-01 00:00:00' "
                    "WHERE user_id = (SELECT id FROM user_account WHERE username = 'old')"))
    db.commit()
    assert client.get("/api/v1/auth/me", headers=headers).status_code == 401
    fresh = make_user("grader", username="leaver")
    assert client.delete("/api/v1/users/leaver", headers=admin).status_code == 204
    assert client.get("/api/v1/auth/me", headers=fresh).status_code == 401
    assert db.exec(text("SELECT count(*) FROM user_account WHERE username='leaver'")).one()[0] == 1


def test_passwords_are_argon2_hashes(db):
    user = users.create_user(db, username="pat", password="correct horse")
    assert user.password_hash.startswith("$argon2id$")
    assert users.authenticate_password(db, username="pat", password="correct horse") is not None
    assert users.authenticate_password(db, username="pat", password="wrong horse") is None
    assert users.authenticate_password(db, username="nobody", password="x") is None


def test_the_app_hashes_passwords_at_argon2s_recommended_cost(monkeypatch):
    # The suite hashes at the lowest cost (tests/conftest.py); the app's own hasher is this one.
    monkeypatch.setattr(security, "_hasher", APP_PASSWORD_HASHER)
    made = security.hash_password("correct horse")
    assert made.startswith("$argon2id$v=19$m=65536,t=3,p=4$")
    assert security.verify_password(made, "correct horse")


def _csrf(html: str) -> str:
    return re.search(r'name="csrf_token" value="([^"]+)"', html).group(1)


def _login(client, username="ada", password="lovelace-1815"):
    page = client.get("/login")
    return client.post("/login", data={"username": username, "password": password,
                                       "csrf_token": _csrf(page.text), "next": "/"},
                       follow_redirects=False)


def test_browser_login_sets_a_signed_httponly_samesite_cookie(client, db, rubric):
    users.create_user(db, username="ada", role="researcher", password="lovelace-1815")
    r = _login(client)
    assert r.status_code == 303 and r.headers["location"] == "/"
    cookie = r.headers["set-cookie"]
    assert cookie.startswith(f"{security.SESSION_COOKIE}=")
    assert "HttpOnly" in cookie and "SameSite=lax" in cookie
    assert client.get("/api/v1/auth/me").json()["username"] == "ada"
    home = client.get("/")
    assert home.status_code == 200 and "ada" in home.text
    # A tampered cookie is no session at all.
    value = client.cookies.get(security.SESSION_COOKIE)
    client.cookies.set(security.SESSION_COOKIE, value[:-2] + ("AA" if value[-2:] != "AA" else "BB"))
    assert client.get("/api/v1/auth/me").status_code == 401


def test_login_form_needs_its_csrf_token(client, db):
    users.create_user(db, username="ada", password="lovelace-1815")
    client.get("/login")
    r = client.post("/login", data={"username": "ada", "password": "lovelace-1815",
                                    "csrf_token": "forged"}, follow_redirects=False)
    assert r.status_code == 403 and security.SESSION_COOKIE not in r.headers.get("set-cookie", "")


def test_wrong_password_is_401_and_no_session(client, db):
    users.create_user(db, username="ada", password="lovelace-1815")
    r = _login(client, password="nope-nope")
    assert r.status_code == 401 and "Wrong user name or password" in r.text
    assert client.get("/api/v1/auth/me").status_code == 401


def test_cookie_requests_that_change_things_need_the_csrf_header(client, db, campaign):
    users.create_user(db, username="ada", role="grader", password="lovelace-1815")
    _login(client)
    body = {"campaign_id": campaign["id"], "scores": scores(3, 3)}
    r = client.post("/api/v1/trials", json=body)
    assert r.status_code == 403 and error(r)["code"] == "csrf_failed"
    token = _csrf(client.get("/").text)
    r = client.post("/api/v1/trials", json=body, headers={security.CSRF_HEADER: token})
    assert r.status_code == 201, r.text


def test_logout_needs_csrf_and_ends_the_session(client, db, rubric):
    users.create_user(db, username="ada", password="lovelace-1815")
    _login(client)
    assert client.post("/logout", data={"csrf_token": "wrong"}).status_code == 403
    token = _csrf(client.get("/").text)
    r = client.post("/logout", data={"csrf_token": token}, follow_redirects=False)
    assert r.status_code == 303
    assert client.get("/api/v1/auth/me").status_code == 401


def test_changing_the_password_ends_existing_sessions(client, db, admin, rubric):
    users.create_user(db, username="ada", password="lovelace-1815")
    _login(client)
    assert client.get("/api/v1/auth/me").status_code == 200
    assert client.patch("/api/v1/users/ada", headers=admin,
                        json={"password": "a-new-password"}).status_code == 200
    assert client.get("/api/v1/auth/me").status_code == 401


def test_login_redirects_only_to_this_site(client, db):
    users.create_user(db, username="ada", password="lovelace-1815")
    page = client.get("/login")
    r = client.post("/login", data={"username": "ada", "password": "lovelace-1815",
                                    "csrf_token": _csrf(page.text), "next": "//evil.example"},
                    follow_redirects=False)
    assert r.headers["location"] == "/"


def test_public_read_opens_reads_not_writes(app, client, rubric, campaign):
    assert client.get("/api/v1/tasks").status_code == 401
    app.state.settings.public_read = True
    assert client.get("/api/v1/tasks").status_code == 200
    assert client.get("/api/v1/tasks/peg_insertion/leaderboard").status_code == 200
    r = client.post("/api/v1/trials", json={"campaign_id": campaign["id"], "scores": scores(1, 1)})
    assert r.status_code == 401
    assert client.get("/api/v1/users").status_code == 401


def test_admin_creates_users_over_the_api(client, admin, db):
    r = client.post("/api/v1/users", headers=admin,
                    json={"username": "newbie", "role": "grader", "password": "longenough"})
    assert r.status_code == 201 and r.json()["role"] == "grader"
    assert "password" not in r.text and "argon2" not in r.text
    assert db.get(User, r.json()["id"]).password_hash.startswith("$argon2")
    again = client.post("/api/v1/users", headers=admin,
                        json={"username": "newbie", "password": "longenough"})
    assert again.status_code == 409
    assert db.exec(text("SELECT count(*) FROM api_token")).one()[0] == 1  # admin's only
    assert ApiToken  # the model exists for the type checker
