"""Authorisation, CORS and the body limit of a real server (uvicorn over HTTP, real SQLite)."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys

import httpx
import pytest

from api.process import ROOT, ServerProcess

ADMIN, SUBMIT, READ = "admin-key-1", "submit-key-2", "read-key-3"
ORIGIN = "https://dashboard.example"
SPEC = {"name": "tiny", "scenario": "motorway-hazards", "penetration_rates": [0.0],
        "mu": [0.8], "variants": ["off"], "seeds": 1, "duration_s": 61.0}  # fmt: skip
QUIET = {"FLEETSAFE_TELEMETRY": "off", "FLEETSAFE_DISPATCH": "false"}


def bearer(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


@pytest.fixture(scope="module")
def locked(tmp_path_factory):
    """Reads need a key; one CORS origin allowed; a 4 KiB body limit."""
    data = tmp_path_factory.mktemp("locked") / "data"
    env = {**QUIET, "FLEETSAFE_API_KEYS": f"admin:{ADMIN},submit:{SUBMIT},read:{READ}",
           "FLEETSAFE_READS_NEED_KEY": "true", "FLEETSAFE_CORS_ORIGINS": ORIGIN,
           "FLEETSAFE_MAX_BODY_BYTES": "4096"}  # fmt: skip
    with ServerProcess(data, env=env) as s:
        yield s


@pytest.fixture(scope="module")
def default(tmp_path_factory):
    """The defaults: reads open, no CORS origin."""
    data = tmp_path_factory.mktemp("default") / "data"
    with ServerProcess(data, env={**QUIET, "FLEETSAFE_API_KEYS": SUBMIT}) as s:
        yield s


def test_no_key_is_401_a_low_scope_is_403_and_each_scope_does_its_part(locked):
    u = locked.url
    r = httpx.get(f"{u}/campaigns")
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert r.headers["content-type"].startswith("application/problem+json")
    assert httpx.get(f"{u}/campaigns", headers=bearer("not-a-key")).status_code == 401
    assert httpx.get(f"{u}/campaigns", headers={"Authorization": READ}).status_code == 401
    assert httpx.get(f"{u}/campaigns", headers=bearer(READ)).status_code == 200
    assert httpx.get(f"{u}/metrics").status_code == 401
    assert httpx.get(f"{u}/metrics", headers=bearer(READ)).status_code == 200
    assert httpx.get(f"{u}/health").status_code == 200  # liveness stays open

    refused = httpx.post(f"{u}/campaigns", json=SPEC, headers=bearer(READ))
    assert refused.status_code == 403 and "scope submit" in refused.json()["detail"]
    ok = httpx.post(f"{u}/campaigns", json=SPEC, headers=bearer(SUBMIT))
    assert ok.status_code == 202
    cid = ok.json()["id"]
    assert httpx.post(f"{u}/campaigns/{cid}/cancel", headers=bearer(READ)).status_code == 403
    assert httpx.post(f"{u}/campaigns/{cid}/cancel", headers=bearer(SUBMIT)).json()["status"] == (
        "cancelled"
    )
    assert httpx.get(f"{u}/keys", headers=bearer(SUBMIT)).status_code == 403
    listed = httpx.get(f"{u}/keys", headers=bearer(ADMIN))
    assert listed.status_code == 200
    assert {k["scope"] for k in listed.json()} == {"admin", "submit", "read"}
    for key in (ADMIN, SUBMIT, READ):  # neither keys nor their hashes are ever shown
        assert key not in listed.text
    assert "sha256" not in listed.text


def test_a_key_created_and_revoked_with_the_cli_works_and_stops_without_a_restart(locked):
    made = subprocess.run(
        [sys.executable, "-m", "service.cli", "keys", "create", "--scope", "submit", "--json",
         "--data", str(locked.data_dir)],
        capture_output=True, text=True, cwd=ROOT, timeout=60, check=True,
    )  # fmt: skip
    rec = json.loads(made.stdout)
    h = bearer(rec["key"])
    assert httpx.get(f"{locked.url}/campaigns", headers=h).status_code == 200
    revoked = subprocess.run(
        [sys.executable, "-m", "service.cli", "keys", "revoke", rec["id"], "--json",
         "--data", str(locked.data_dir)],
        capture_output=True, text=True, cwd=ROOT, timeout=60, check=True,
    )  # fmt: skip
    out = json.loads(revoked.stdout)
    assert out["id"] == rec["id"] and out["revoked_at"] and "key" not in out
    r = httpx.get(f"{locked.url}/campaigns", headers=h)
    assert r.status_code == 401 and "revoked" in r.json()["detail"]


def test_cors_is_closed_by_default_and_open_only_to_configured_origins(default, locked):
    pre = {"Origin": "https://elsewhere.example", "Access-Control-Request-Method": "POST",
           "Access-Control-Request-Headers": "authorization,content-type"}  # fmt: skip
    for server in (default, locked):
        r = httpx.options(f"{server.url}/campaigns", headers=pre)
        assert "access-control-allow-origin" not in r.headers
        got = httpx.get(f"{server.url}/health", headers={"Origin": pre["Origin"]})
        assert "access-control-allow-origin" not in got.headers
    r = httpx.options(f"{locked.url}/campaigns", headers={**pre, "Origin": ORIGIN})
    assert r.status_code == 200 and r.headers["access-control-allow-origin"] == ORIGIN
    assert "POST" in r.headers["access-control-allow-methods"]
    r = httpx.options(f"{default.url}/campaigns", headers={**pre, "Origin": ORIGIN})
    assert "access-control-allow-origin" not in r.headers


def stored(server: ServerProcess) -> tuple[list[tuple], list[tuple]]:
    with sqlite3.connect(server.data_dir / "fleetsafe.sqlite3") as db:
        return (
            db.execute("SELECT * FROM campaigns ORDER BY id").fetchall(),
            db.execute("SELECT * FROM runs ORDER BY id").fetchall(),
        )


def test_bodies_over_the_limit_are_413_announced_or_chunked_and_nothing_is_stored(locked):
    before = stored(locked)
    big = json.dumps({**SPEC, "name": "x" * 5000}).encode()
    r = httpx.post(f"{locked.url}/campaigns", content=big,
                   headers={**bearer(SUBMIT), "content-type": "application/json"})  # fmt: skip
    assert r.status_code == 413 and "4096 bytes" in r.json()["detail"]

    def chunks():  # no Content-Length: sent with Transfer-Encoding: chunked
        for i in range(0, len(big), 1000):
            yield big[i : i + 1000]

    r = httpx.post(f"{locked.url}/campaigns", content=chunks(),
                   headers={**bearer(SUBMIT), "content-type": "application/json"})  # fmt: skip
    assert r.status_code == 413
    assert r.headers["content-type"].startswith("application/problem+json")
    small = json.dumps(SPEC).encode()
    r = httpx.post(f"{locked.url}/campaigns", content=iter([small[:20], small[20:]]),
                   headers={**bearer(SUBMIT), "content-type": "application/json"})  # fmt: skip
    assert r.status_code == 202  # a chunked body under the limit is read whole
    httpx.post(f"{locked.url}/campaigns/{r.json()['id']}/cancel", headers=bearer(SUBMIT))
    after = stored(locked)
    assert set(before[0]) <= set(after[0]) and len(after[0]) == len(before[0]) + 1
