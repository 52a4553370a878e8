"""`fleetsafe regress` for real: the quick selection of the nightly suite in SUMO.

One baseline is made by this code (module fixture); the same code passes against it exactly,
a deliberately degraded assist (automatic avoidance off through FLEETSAFE_ASSIST_AUTO_AVOIDANCE)
is reported as regressed with exit code 1, a deliberately improved one (against a baseline made
with the report's zero LACA margin, which side-swipes at 50 km/h) as improved with exit code 0,
and the same suite over HTTP and on a Dask cluster gives the identical results (a Dask worker
started with other FLEETSAFE_ASSIST_* values too: the runs carry the submitter's).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from api.process import ServerProcess

pytestmark = [pytest.mark.sumo, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
SUITE = ROOT / "regression" / "nightly.toml"
REPO_BASELINE = ROOT / "regression" / "baselines" / "nightly.json"


def regress(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    e = dict(os.environ, FLEETSAFE_TELEMETRY="off")
    for k in list(e):
        if k.startswith("FLEETSAFE_ASSIST_"):
            del e[k]
    e.update(env or {})
    return subprocess.run(
        [sys.executable, "-m", "service.cli", "regress", *args],
        cwd=ROOT,
        env=e,
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.fixture(scope="module")
def made(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A baseline of the quick selection made by this code, and its report."""
    d = tmp_path_factory.mktemp("regress")
    base, report = d / "baseline.json", d / "r0"
    r = regress(str(SUITE), "--quick", "--baseline", str(base), "--update-baseline",
                "--report", str(report), "--workers", "2")  # fmt: skip
    assert r.returncode == 0, r.stderr
    return {"dir": d, "baseline": base, "report": report}


def comparison(report: Path) -> dict:
    return json.loads((report / "comparison.json").read_text())


def verdicts(report: Path, metric: str) -> dict[str, str]:
    return {
        f"{case}/{m['group']}": m["verdict"]
        for case, c in comparison(report)["cases"].items()
        for m in c["metrics"]
        if m["metric"] == metric
    }


def test_the_baseline_records_what_produced_it(made: dict[str, Path]) -> None:
    b = json.loads(made["baseline"].read_text())
    assert b["format"] == "fleetsafe-regression-baseline"
    assert set(b["cases"]) == {"ds1-auto", "motorway-quick"}
    prov = b["cases"]["ds1-auto"]["produced_by"]
    assert prov["sumo"].startswith("1.28") and prov["fleetsafe"]
    assert len(prov["commit"]) == 40
    assert prov["assist"] == {
        "auto_avoidance": True,
        "activation_factor": 0.95,
        "lateral_margin_m": 0.3,
    }
    rows = b["cases"]["ds1-auto"]["rows"]
    assert rows and all(r["hazards"] == 96 for r in rows)  # 24 drivers x 4 patterns


def test_the_same_code_passes_with_identical_results(made: dict[str, Path]) -> None:
    report = made["dir"] / "r1"
    r = regress(str(SUITE), "--quick", "--baseline", str(made["baseline"]),
                "--report", str(report), "--workers", "2")  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    comp = comparison(report)
    assert comp["verdict"] == "ok"
    for case in comp["cases"].values():
        assert case["exact"] == [] and case["missing_groups"] == []
        assert {m["verdict"] for m in case["metrics"]} == {"unchanged"}
    summary = (report / "summary.md").read_text()
    assert "identical to the baseline" in summary and "Holm" in summary
    junit = ET.parse(report / "junit.xml").getroot()
    assert int(junit.get("failures", "-1")) == 0 and int(junit.get("tests", "0")) > 10
    assert (report / "ds1-auto.png").stat().st_size > 5000
    # Its results are the baseline's rows, value for value.
    res = json.loads((report / "results.json").read_text())
    base = json.loads(made["baseline"].read_text())
    for name in ("ds1-auto", "motorway-quick"):
        assert res["cases"][name]["rows"] == base["cases"][name]["rows"]


def test_a_degraded_assist_is_reported_as_regressed(made: dict[str, Path]) -> None:
    report = made["dir"] / "degraded"
    r = regress(str(SUITE), "--quick", "--baseline", str(made["baseline"]),
                "--report", str(report), "--workers", "2",
                env={"FLEETSAFE_ASSIST_AUTO_AVOIDANCE": "false"})  # fmt: skip
    assert r.returncode == 1, r.stdout + r.stderr
    assert "REGRESSED" in r.stdout
    v = verdicts(report, "collision_rate")
    assert v["ds1-auto/auto mu=0.6 p=1"] == "regressed"
    # With nobody equipped the assist has no effect: that group is identical.
    assert v["motorway-quick/guided mu=0.8 p=0"] == "unchanged"
    exact_groups = {d["group"] for d in comparison(report)["cases"]["motorway-quick"]["exact"]}
    assert "guided mu=0.8 p=0" not in exact_groups
    junit = ET.parse(report / "junit.xml").getroot()
    failed = [tc.get("name") for tc in junit.iter("testcase") if tc.find("failure") is not None]
    assert "auto mu=0.6 p=1 collision_rate" in failed
    md = (report / "summary.md").read_text()
    assert "**regressed**" in md and "FLEETSAFE" not in md
    history = (report / "history.jsonl").read_text().splitlines()
    assert json.loads(history[-1])["verdict"] == "regressed"
    # The trend plot reads that history.
    h = subprocess.run(
        [sys.executable, "-m", "service.cli", "regress", "history", str(report / "history.jsonl"),
         "--out", str(report / "trend")],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert h.returncode == 0, h.stderr
    assert (report / "trend" / "history-ds1-auto.png").stat().st_size > 5000


def test_an_improved_assist_is_reported_as_improved_not_as_a_failure(
    made: dict[str, Path],
) -> None:
    # A baseline made with the report's exact LACA target (no margin beyond w/2) ...
    worse = made["dir"] / "margin0.json"
    r = regress(str(SUITE), "--quick", "--case", "ds1-auto", "--baseline", str(worse),
                "--update-baseline", "--workers", "2",
                env={"FLEETSAFE_ASSIST_LATERAL_MARGIN_M": "0"})  # fmt: skip
    assert r.returncode == 0, r.stderr
    # ... against which this code's results (the fixture's) are better.
    report = made["dir"] / "improved"
    saved = made["report"] / "results.json"
    r = regress(str(SUITE), "--quick", "--case", "ds1-auto", "--baseline", str(worse),
                "--results", str(saved), "--report", str(report))  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    v = verdicts(report, "collision_rate")
    assert v == {"ds1-auto/auto mu=0.6 p=1": "improved"}
    assert comparison(report)["cases"]["ds1-auto"]["exact"]  # the values did change
    assert not (report / "history.jsonl").exists()  # re-judged results are not a night


def test_a_night_that_lost_its_hazards_or_a_metric_fails(made: dict[str, Path]) -> None:
    # This code's results with one group's hazards gone and another's utilisation nulled,
    # judged again: before, every verdict was "unchanged" (not comparable) and the night passed.
    doc = json.loads((made["report"] / "results.json").read_text())
    for r in doc["cases"]["motorway-quick"]["rows"]:
        if r["penetration_rate"] == 1.0:
            r.update(
                hazards=0, responders=0, collisions=0, collision_rate=None, utilisation_p95=None
            )
            r.update(auto_activations_per_hazard=None, guidance_activations_per_hazard=None)
    for r in doc["cases"]["ds1-auto"]["rows"]:
        r["utilisation_p95"] = None
    saved = made["dir"] / "lost.json"
    saved.write_text(json.dumps(doc))
    report = made["dir"] / "lost"
    r = regress(str(SUITE), "--quick", "--baseline", str(made["baseline"]),
                "--results", str(saved), "--report", str(report))  # fmt: skip
    assert r.returncode == 1, r.stdout + r.stderr
    assert "REGRESSED" in r.stdout and "missing" in r.stdout
    assert verdicts(report, "collision_rate")["motorway-quick/guided mu=0.8 p=1"] == "missing"
    assert verdicts(report, "collision_rate")["motorway-quick/guided mu=0.8 p=0"] == "unchanged"
    assert verdicts(report, "utilisation_p95") == {
        "ds1-auto/auto mu=0.6 p=1": "missing",
        "motorway-quick/guided mu=0.8 p=0": "unchanged",
        "motorway-quick/guided mu=0.8 p=1": "missing",
    }
    assert "**missing**" in (report / "summary.md").read_text()
    junit = ET.parse(report / "junit.xml").getroot()
    failed = {tc.get("name") for tc in junit.iter("testcase") if tc.find("failure") is not None}
    assert "guided mu=0.8 p=1 collision_rate" in failed
    assert "auto mu=0.6 p=1 utilisation_p95" in failed


def test_missing_or_corrupt_baselines_exit_2_and_change_nothing(
    made: dict[str, Path], tmp_path: Path
) -> None:
    r = regress(str(SUITE), "--quick", "--baseline", str(tmp_path / "nope.json"))
    assert r.returncode == 2 and "does not exist" in r.stderr and "--update-baseline" in r.stderr
    bad = tmp_path / "bad.json"
    text = made["baseline"].read_text()[:200]
    bad.write_text(text)
    r = regress(str(SUITE), "--quick", "--baseline", str(bad), "--update-baseline")
    assert r.returncode == 2 and "corrupt" in r.stderr
    assert bad.read_text() == text
    assert "Traceback" not in r.stderr


def test_a_changed_case_definition_needs_a_new_baseline(
    made: dict[str, Path], tmp_path: Path
) -> None:
    suite = tmp_path / "suite.toml"
    suite.write_text(SUITE.read_text().replace("seeds = [1, 2]\n", "seeds = [1, 2, 3]\n", 1))
    r = regress(str(suite), "--quick", "--baseline", str(made["baseline"]))
    assert r.returncode == 2
    assert "motorway-quick was baselined with a different definition (seeds)" in r.stderr


def test_bad_arguments_exit_2_naming_them(made: dict[str, Path]) -> None:
    r = regress(str(SUITE), "--quick", "--case", "nope", "--baseline", str(made["baseline"]))
    assert r.returncode == 2 and "--case: no case nope" in r.stderr
    r = regress(str(SUITE), "--quick", "--baseline", str(made["baseline"]),
                env={"FLEETSAFE_ASSIST_ACTIVATION_FACTOR": "7"})  # fmt: skip
    assert r.returncode == 2 and "FLEETSAFE_ASSIST_ACTIVATION_FACTOR" in r.stderr
    r = regress(str(SUITE), "--quick", "--baseline", str(made["baseline"]),
                "--url", "http://127.0.0.1:9")  # fmt: skip
    assert r.returncode == 2 and "--url http://127.0.0.1:9" in r.stderr


# --------------------------------------------------------------------------- other executors
@pytest.fixture
def service(tmp_path: Path) -> Iterator[str]:
    env = {"FLEETSAFE_WORKERS": "2", "FLEETSAFE_API_KEYS": "regress-key",
           "FLEETSAFE_TELEMETRY": "off"}  # fmt: skip
    with ServerProcess(tmp_path / "svc", env=env) as server:
        yield server.url


def test_over_http_the_suite_gives_the_baseline_exactly(
    made: dict[str, Path], service: str, tmp_path: Path
) -> None:
    report = tmp_path / "http"
    r = regress(str(SUITE), "--quick", "--case", "ds1-auto", "--baseline", str(made["baseline"]),
                "--url", service, "--key", "regress-key", "--report", str(report))  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert comparison(report)["cases"]["ds1-auto"]["exact"] == []
    # What produced the results is the service's code, reported by /health.
    prov = json.loads((report / "results.json").read_text())["produced_by"]
    assert prov["executor"] == f"service {service}"
    health = httpx.get(service + "/health").json()["versions"]
    assert prov["commit"] == health["commit"] and len(prov["commit"]) == 40
    assert prov["assist"] == health["assist"] and prov["assist"]["auto_avoidance"] is True


def test_over_http_a_case_cancelled_on_the_service_stops_the_night(tmp_path: Path) -> None:
    # Its runs will never all finish: regress must say so instead of polling to its limit.
    env = {"FLEETSAFE_DISPATCH": "false", "FLEETSAFE_API_KEYS": "regress-key",
           "FLEETSAFE_TELEMETRY": "off"}  # fmt: skip
    with ServerProcess(tmp_path / "svc", env=env) as server:
        e = {k: v for k, v in os.environ.items() if not k.startswith("FLEETSAFE_")}
        night = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "regress", str(SUITE), "--quick", "--case",
             "ds1-auto", "--baseline", str(REPO_BASELINE), "--url", server.url, "--key",
             "regress-key"],
            cwd=ROOT, env={**e, "FLEETSAFE_TELEMETRY": "off"}, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            auth = {"Authorization": "Bearer regress-key"}
            deadline = time.monotonic() + 60
            while not (items := httpx.get(f"{server.url}/campaigns").json()["items"]):
                assert time.monotonic() < deadline and night.poll() is None, night.stderr
                time.sleep(0.1)
            cid = items[0]["id"]
            assert httpx.post(f"{server.url}/campaigns/{cid}/cancel", headers=auth).is_success
            _, err = night.communicate(timeout=60)
        finally:
            if night.poll() is None:
                night.kill()
    assert night.returncode == 2, err
    assert "ds1-auto were cancelled on the service" in err


def test_over_http_a_night_refused_a_case_leaves_nothing_queued_on_the_service(
    tmp_path: Path,
) -> None:
    # The third case (48 runs) is over the service's run limit: the two cases submitted before
    # it are cancelled there, not left to run for nobody.
    env = {"FLEETSAFE_DISPATCH": "false", "FLEETSAFE_API_KEYS": "regress-key",
           "FLEETSAFE_TELEMETRY": "off", "FLEETSAFE_MAX_RUNS": "10"}  # fmt: skip
    with ServerProcess(tmp_path / "svc", env=env) as server:
        r = regress(str(SUITE), "--baseline", str(REPO_BASELINE), "--url", server.url,
                    "--key", "regress-key")  # fmt: skip
        assert r.returncode == 2, r.stdout + r.stderr
        assert "refused case motorway-penetration" in r.stderr
        items = httpx.get(f"{server.url}/campaigns").json()["items"]
    assert len(items) == 2 and {c["status"] for c in items} == {"cancelled"}, items


def test_on_a_dask_cluster_the_suite_gives_the_baseline_exactly(
    made: dict[str, Path], tmp_path: Path, dask_cluster, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The worker is started with the automatic avoidance off (ds1's collisions 0 -> 38 of 96
    # where a run uses it); each run carries this process's assist settings, so its own
    # environment changes nothing.
    monkeypatch.setenv("FLEETSAFE_ASSIST_AUTO_AVOIDANCE", "false")
    cluster = dask_cluster(["--nthreads", "2"], n_workers=1)
    monkeypatch.delenv("FLEETSAFE_ASSIST_AUTO_AVOIDANCE")
    report = tmp_path / "dask"
    r = regress(str(SUITE), "--quick", "--case", "ds1-auto", "--baseline", str(made["baseline"]),
                "--dask", cluster.address, "--report", str(report))  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert comparison(report)["cases"]["ds1-auto"]["exact"] == []
    produced = json.loads((report / "results.json").read_text())["produced_by"]
    assert produced["executor"] == f"dask {cluster.address}" and produced["workers"] == 1
    assert produced["assist"]["auto_avoidance"] is True  # what the runs carried
    assert "other assist" not in r.stderr
