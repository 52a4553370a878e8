"""A catalogue of bad requests against a real server: each is a 4xx problem+json naming the
field, and the store (read straight from its SQLite file) is the same before and after."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys

import httpx
import pytest

from api.process import ServerProcess

KEY = "catalogue-key"
GOOD = {"name": "good", "scenario": "motorway-hazards", "penetration_rates": [0.0, 0.5],
        "mu": [0.8], "variants": ["off"], "seeds": 2, "duration_s": 61.0}  # fmt: skip
UNKNOWN = "0123456789abcdef0123456789abcdef"
JSON = {"Authorization": f"Bearer {KEY}", "content-type": "application/json"}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    data = tmp_path_factory.mktemp("catalogue") / "data"
    env = {"FLEETSAFE_TELEMETRY": "off", "FLEETSAFE_DISPATCH": "false",
           "FLEETSAFE_API_KEYS": f"submit:{KEY}", "FLEETSAFE_MAX_RUNS": "100",
           "FLEETSAFE_MAX_BODY_BYTES": "20000"}  # fmt: skip
    with ServerProcess(data, env=env) as s:
        r = httpx.post(f"{s.url}/campaigns", json=GOOD, headers=JSON)
        assert r.status_code == 202
        s.campaign = r.json()["id"]  # type: ignore[attr-defined]
        yield s


def body(**changes):
    return json.dumps({**GOOD, **changes}).encode()


def without(field):
    return json.dumps({k: v for k, v in GOOD.items() if k != field}).encode()


# (case, method, path, body bytes or None, status, field named in the problem)
CASES = [
    ("malformed JSON", "POST", "/campaigns", b'{"name": "x",', 422, "body"),
    ("not an object", "POST", "/campaigns", b"[1, 2, 3]", 422, "body"),
    ("empty body", "POST", "/campaigns", b"", 422, "body"),
    ("body not UTF-8", "POST", "/campaigns", b'{"name": "\xff\xfe"}', 400, "body"),
    ("JSON nested too deep", "POST", "/campaigns", b"[" * 5000 + b"]" * 5000, 400, "body"),
    ("an integer too long", "POST", "/campaigns", b'{"seeds": ' + b"9" * 5000 + b"}", 400,
     "body"),
    ("NaN penetration", "POST", "/campaigns", b'{"penetration_rates": [NaN]}', 422,
     "penetration_rates"),
    ("penetration 1.5", "POST", "/campaigns", body(penetration_rates=[1.5]), 422,
     "penetration_rates"),
    ("penetration -0.1", "POST", "/campaigns", body(penetration_rates=[-0.1]), 422,
     "penetration_rates"),
    ("penetration as text", "POST", "/campaigns", body(penetration_rates="half"), 422,
     "penetration_rates"),
    ("no penetration", "POST", "/campaigns", body(penetration_rates=[]), 422,
     "penetration_rates"),
    ("repeated penetration", "POST", "/campaigns", body(penetration_rates=[0.5, 0.5]), 422,
     "penetration_rates"),
    ("mu 0", "POST", "/campaigns", body(mu=[0.0]), 422, "mu"),
    ("mu 3", "POST", "/campaigns", body(mu=[3.0]), 422, "mu"),
    ("mu as a string", "POST", "/campaigns", body(mu=["0.8"]), 422, "mu"),
    ("mu missing", "POST", "/campaigns", without("mu"), 422, "mu"),
    ("mu values equal in run keys", "POST", "/campaigns", body(mu=[0.8000001, 0.8000002]), 422,
     "mu"),
    ("rates equal in run keys", "POST", "/campaigns",
     body(penetration_rates=[0.1234561, 0.1234562]), 422, "penetration_rates"),
    ("a repeated rate", "POST", "/campaigns", body(penetration_rates=[0.5, 0.5]), 422,
     "penetration_rates"),
    ("negative seed count", "POST", "/campaigns", body(seeds=-2), 422, "seeds"),
    ("zero seeds", "POST", "/campaigns", body(seeds=0), 422, "seeds"),
    ("huge seed count", "POST", "/campaigns", body(seeds=10**12), 422, "seeds"),
    ("seed count as float", "POST", "/campaigns", body(seeds=2.5), 422, "seeds"),
    ("negative seed", "POST", "/campaigns", body(seeds=[-1]), 422, "seeds"),
    ("grid over the limit", "POST", "/campaigns", body(seeds=60), 422, "grid"),
    ("unknown scenario", "POST", "/campaigns", body(scenario="no-such-scenario"), 422,
     "scenario"),
    ("scenario as a path", "POST", "/campaigns", body(scenario="../../etc/passwd"), 422,
     "scenario"),
    ("scenario as a repository file", "POST", "/campaigns",
     body(scenario="sumo_nets/scenarios/motorway-hazards.toml"), 422, "scenario"),
    ("unknown variant", "POST", "/campaigns", body(variants=["magic"]), 422, "variants"),
    ("negative duration", "POST", "/campaigns", body(duration_s=-5), 422, "duration_s"),
    ("duration inside the warm-up", "POST", "/campaigns", body(duration_s=10), 422,
     "duration_s"),
    ("NaN duration", "POST", "/campaigns", b'{"duration_s": NaN}', 422, "duration_s"),
    ("zero and minus zero", "POST", "/campaigns", body(penetration_rates=[0.0, -0.0]), 422,
     "penetration_rates"),
    ("a seed too large", "POST", "/campaigns", body(seeds=[2**31]), 422, "seeds.0"),
    ("seeds true", "POST", "/campaigns", body(seeds=True), 422, "seeds"),
    ("negative hazard rate", "POST", "/campaigns", body(hazard_rate_per_veh_h=-1), 422,
     "hazard_rate_per_veh_h"),
    ("unknown field", "POST", "/campaigns", body(priority="high"), 422, "priority"),
    ("name with a path", "POST", "/campaigns", body(name="../../etc/passwd"), 422, "name"),
    ("name with a NUL", "POST", "/campaigns", body(name="a\x00b"), 422, "name"),
    ("empty name", "POST", "/campaigns", body(name=""), 422, "name"),
    ("oversized body", "POST", "/campaigns", body(name="x" * 30000), 413, ""),
    ("unknown campaign", "GET", f"/campaigns/{UNKNOWN}", None, 404, "campaign_id"),
    ("unknown campaign runs", "GET", f"/campaigns/{UNKNOWN}/runs", None, 404, "campaign_id"),
    ("unknown campaign results", "GET", f"/campaigns/{UNKNOWN}/results", None, 404,
     "campaign_id"),
    ("cancel an unknown campaign", "POST", f"/campaigns/{UNKNOWN}/cancel", None, 404,
     "campaign_id"),
    ("malformed campaign id", "GET", "/campaigns/not-an-id", None, 422, "campaign_id"),
    # %2F arrives decoded: these paths match no endpoint at all
    ("path trick in the id", "GET", "/campaigns/..%2F..%2Fetc%2Fpasswd", None, 404,
     "no endpoint"),
    ("path trick in the plot name", "GET", "/campaigns/{cid}/plots/..%2F..%2Fetc%2Fpasswd.png",
     None, 404, "no endpoint"),
    ("dot segments in the plot name", "GET", "/campaigns/{cid}/plots/..%2Eplot.png", None, 422,
     "name"),
    ("unknown plot", "GET", "/campaigns/{cid}/plots/secret.png", None, 422, "name"),
    ("unknown results format", "GET", "/campaigns/{cid}/results?format=xml", None, 422,
     "format"),
    ("unknown status filter", "GET", "/campaigns?status=lost", None, 422, "status"),
    ("page size 0", "GET", "/campaigns?limit=0", None, 422, "limit"),
    ("page size over 500", "GET", "/campaigns?limit=501", None, 422, "limit"),
    ("negative offset", "GET", "/campaigns/{cid}/runs?offset=-1", None, 422, "offset"),
    ("offset as text", "GET", "/campaigns?offset=ten", None, 422, "offset"),
    ("bad content-length", "POST", "/campaigns", None, 400, "content-length"),
]  # fmt: skip


def snapshot(server: ServerProcess) -> tuple[list[tuple], list[tuple]]:
    with sqlite3.connect(server.data_dir / "fleetsafe.sqlite3") as db:
        return (
            db.execute("SELECT * FROM campaigns ORDER BY id").fetchall(),
            db.execute("SELECT * FROM runs ORDER BY id").fetchall(),
        )


@pytest.mark.parametrize(("case", "method", "path", "content", "status", "field"), CASES,
                         ids=[c[0] for c in CASES])  # fmt: skip
def test_bad_input_is_a_4xx_naming_the_field_and_changes_nothing(
    server, case, method, path, content, status, field
):
    before = snapshot(server)
    url = server.url + path.replace("{cid}", server.campaign)
    headers = dict(JSON)
    if case == "bad content-length":
        import socket

        with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
            s.sendall(b"POST /campaigns HTTP/1.1\r\nHost: x\r\nContent-Length: -5\r\n\r\n")
            answer = s.recv(4096).decode(errors="replace")
        assert answer.startswith("HTTP/1.1 400")
        assert snapshot(server) == before
        return
    r = httpx.request(method, url, content=content, headers=headers, timeout=30)
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    problem = r.json()
    assert problem["status"] == status and problem["title"] and problem["detail"]
    named = [e["field"] for e in problem.get("errors") or []]
    assert field in " ".join(named) or problem["detail"].startswith(field), problem
    assert "root:" not in r.text  # no file content ever comes back
    assert snapshot(server) == before


def test_a_number_out_of_range_is_told_its_accepted_range_in_the_field_it_has(server):
    for change, field, accepted in (
        ({"seeds": 0}, "seeds", "a seed count (an integer from 1 to 10000"),
        ({"seeds": [2**31]}, "seeds.0", "integers from 0 to 2147483647"),
        ({"mu": [float("nan")]}, "mu.0", "0 < mu <= 1.2"),
        ({"duration_s": 1e9}, "duration_s", "0 < duration_s <= 86400"),
        ({"penetration_rates": [2]}, "penetration_rates.0", "0 <= penetration_rates <= 1"),
    ):
        r = httpx.post(f"{server.url}/campaigns", content=body(**change), headers=JSON)
        assert r.status_code == 422, r.text
        (err,) = r.json()["errors"]  # one error, in the form the value has
        assert err["field"] == field and accepted in err["message"], err


def test_a_long_list_of_bad_values_gets_its_first_errors_and_a_count(server):
    r = httpx.post(f"{server.url}/campaigns", content=body(mu=[2.0] * 500), headers=JSON)
    assert r.status_code == 422, r.text[:500]
    errors = r.json()["errors"]
    assert len(errors) == 20 and len(r.content) < 20_000
    assert [e["field"] for e in errors] == [f"mu.{i}" for i in range(20)]
    assert errors[0]["message"].endswith("(accepted: a finite number, 0 < mu <= 1.2)")
    assert r.json()["errors_omitted"] == 480 and r.json()["detail"].endswith("and 480 more errors")


def test_the_good_campaign_was_stored_with_its_grid(server):
    campaigns, runs = snapshot(server)
    assert [c[0] for c in campaigns] == [server.campaign] and len(runs) == 4


def test_cancelling_a_finished_campaign_is_a_conflict_that_changes_nothing(tmp_path):
    # A campaign that is done (or failed) cannot be cancelled: 409 naming its status, the store
    # unchanged; one already cancelled answers as it is (a repeated cancel is no error).
    from service.store import Store

    env = {"FLEETSAFE_TELEMETRY": "off", "FLEETSAFE_DISPATCH": "false",
           "FLEETSAFE_API_KEYS": f"submit:{KEY}"}  # fmt: skip
    with ServerProcess(tmp_path / "data", env=env) as s:
        done, other = (
            httpx.post(f"{s.url}/campaigns", json=GOOD, headers=JSON).json()["id"] for _ in (0, 1)
        )
        with Store(s.data_dir) as store:  # the runs of the first finish, as workers would
            for run in store.claim_runs(limit=10, campaign_id=done):
                store.finish_run(run["id"], summary={"hazards": 0, "collisions": 0}, events=[])
        assert httpx.get(f"{s.url}/campaigns/{done}", headers=JSON).json()["status"] == "done"
        before = snapshot(s)
        r = httpx.post(f"{s.url}/campaigns/{done}/cancel", headers=JSON)
        assert r.status_code == 409, r.text
        assert r.headers["content-type"].startswith("application/problem+json")
        assert "is done" in r.json()["detail"] and r.json()["detail"].startswith("campaign_id")
        assert snapshot(s) == before
        # The command says so and exits 0: a script's cleanup that cancels is no failure.
        cmd = subprocess.run(
            [sys.executable, "-m", "service.cli", "campaign", "cancel", done, "--url", s.url,
             "--key", KEY], capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert cmd.returncode == 0 and cmd.stdout.strip() == "done", cmd.stderr
        assert "nothing to cancel" in cmd.stderr
        first = httpx.post(f"{s.url}/campaigns/{other}/cancel", headers=JSON)
        again = httpx.post(f"{s.url}/campaigns/{other}/cancel", headers=JSON)
        assert (first.status_code, again.status_code) == (200, 200)
        assert first.json()["status"] == again.json()["status"] == "cancelled"


def test_a_query_parameter_of_the_wrong_type_is_told_its_range(server):
    for path, accepted in (
        ("/campaigns?limit=abc", "an integer from 1 to 500"),
        ("/campaigns?offset=ten", "an integer from 0 to 1000000000"),
        (f"/campaigns/{server.campaign}/runs?limit=many", "an integer from 1 to 1000"),
    ):
        r = httpx.get(server.url + path, headers=JSON)
        assert r.status_code == 422, r.text
        (err,) = r.json()["errors"]
        assert err["message"].endswith(f"(accepted: {accepted})"), err
