"""The nightly schedule: the cron workflow runs `make nightly` and keeps its report."""

from __future__ import annotations

import re
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]


def test_the_workflow_runs_make_nightly_on_a_schedule_and_keeps_the_report() -> None:
    wf = yaml.safe_load((ROOT / ".github" / "workflows" / "nightly.yml").read_text())
    triggers = wf.get("on", wf.get(True))  # YAML 1.1 reads a bare `on` key as True
    cron = triggers["schedule"][0]["cron"]
    assert len(cron.split()) == 5
    steps = wf["jobs"]["regress"]["steps"]
    runs = [s.get("run", "") for s in steps]
    assert any(r.strip() == "make nightly" for r in runs)
    report = re.search(r"--report (\S+)", (ROOT / "Makefile").read_text())
    assert report is not None
    uploads = [s for s in steps if str(s.get("uses", "")).startswith("actions/upload-artifact")]
    assert uploads and uploads[0]["with"]["path"].rstrip("/") == report.group(1)
    assert wf["jobs"]["regress"]["timeout-minutes"] <= 90


def test_make_nightly_uses_the_committed_suite_and_baseline() -> None:
    mk = (ROOT / "Makefile").read_text()
    target = mk.split("\nnightly:", 1)[1].split("\n\n", 1)[0]
    assert "regression/nightly.toml" in target
    assert "regression/baselines/nightly.json" in target
    assert (ROOT / "regression" / "nightly.toml").is_file()


def test_the_committed_baseline_covers_every_case_of_the_suite_as_defined() -> None:
    from service.regress import check_baseline_cases, load_suite, read_baseline

    loaded = load_suite(ROOT / "regression" / "nightly.toml")
    baseline = read_baseline(ROOT / "regression" / "baselines" / "nightly.json")
    assert baseline is not None
    check_baseline_cases(baseline, loaded, loaded.suite.cases)  # raises if one is stale
    for name, case in baseline["cases"].items():
        prov = case["produced_by"]
        assert len(prov["commit"]) == 40 and prov["sumo"] and prov["fleetsafe"], name
        assert case["rows"], name
