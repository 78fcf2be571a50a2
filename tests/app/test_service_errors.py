"""One JSON error shape for everything: domain errors, validation, routing, crashes."""

from __future__ import annotations

from fastapi.testclient import TestClient

API = "/api/v1"


def shape(r) -> dict:
    body = r.json()
    assert list(body) == ["error"] and sorted(body["error"]) == ["code", "details", "message"]
    assert body["error"]["message"]
    return body["error"]


def test_unknown_route_and_wrong_method(client, viewer):
    assert shape(client.get(f"{API}/nothing-here", headers=viewer))["code"] == "not_found"
    r = client.put(f"{API}/tasks", headers=viewer, json={})
    assert r.status_code == 405 and shape(r)["code"] == "method_not_allowed"


def test_validation_errors_point_at_the_field(client, grader, campaign):
    r = client.post(f"{API}/trials", headers=grader, json={"campaign_id": campaign["id"]})
    err = shape(r)
    assert r.status_code == 422 and err["code"] == "invalid_request"
    assert err["details"]["problems"][0]["loc"] == ["body", "scores"]
    r = client.post(f"{API}/trials", headers=grader, json={
        "campaign_id": campaign["id"], "scores": [{"score": 1}, {"score": 1}],
        "started_at": "2026-01-01T10:00:00Z", "ended_at": "2026-01-01T09:00:00Z"})
    assert r.status_code == 422 and "ended_at is before started_at" in shape(r)["message"]


def test_a_crash_is_a_500_in_the_same_shape_without_internals(app, viewer):
    def boom():
        raise RuntimeError("secret internals")

    app.add_api_route("/boom", boom)
    with TestClient(app, raise_server_exceptions=False) as c:
        r = c.get("/boom", headers=viewer)
    assert r.status_code == 500
    err = shape(r)
    assert err["code"] == "internal" and "secret" not in r.text


def test_health_needs_no_login(client):
    r = client.get(f"{API}/health")
    assert r.status_code == 200 and r.json()["status"] == "ok"


def test_openapi_and_docs_are_served(client):
    assert client.get("/docs").status_code == 200
    paths = client.get("/openapi.json").json()["paths"]
    for path in ("/api/v1/tasks/{slug}/leaderboard", "/api/v1/tables/{table}",
                 "/api/v1/imports/trials", "/api/v1/exports/trials",
                 "/api/v1/trials/{trial_id}/history"):
        assert path in paths
