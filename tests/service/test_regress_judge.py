"""The regression's statistical classification and its suite/baseline validation (no SUMO)."""

from __future__ import annotations

import copy
import gc
import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from pydantic import ValidationError

from service.regress import (
    EXIT_OK,
    EXIT_REGRESSED,
    RESTATED_COLUMNS,
    CaseResult,
    Outcome,
    RegressError,
    Tolerance,
    compare,
    compare_case,
    correct_verdicts,
    judge_metric,
    junit_report,
    load_suite,
    markdown_report,
    plot_case,
    provenance,
    read_baseline,
    restate_intervals,
    same_producer,
)
from service.stats import campaign_statistics, results_json
from service.versions import code_versions

ROOT = Path(__file__).resolve().parents[2]
NIGHTLY = ROOT / "regression" / "nightly.toml"
BASELINE = ROOT / "regression" / "baselines" / "nightly.json"


def row(**kw: float | str | None) -> dict[str, object]:
    base: dict[str, object] = {"variant": "auto", "mu": 0.8, "penetration_rate": 1.0}
    base.update(kw)
    return base


LOWER = Tolerance(better="lower", alpha=0.05, min_difference=0.05)


def test_a_significant_rise_in_collision_rate_is_a_regression() -> None:
    v, how, b, c = judge_metric(
        "collision_rate",
        row(collisions=5, hazards=100, collision_rate=0.05),
        row(collisions=30, hazards=100, collision_rate=0.30),
        LOWER,
    )
    assert v == "regressed" and "exact conditional Poisson" in how and "worse" in how
    assert (b, c) == (0.05, 0.30)


def test_the_same_counts_are_unchanged_and_a_fall_is_an_improvement() -> None:
    same = row(collisions=12, hazards=40)
    assert judge_metric("collision_rate", same, same, LOWER)[0] == "unchanged"
    v = judge_metric(
        "collision_rate", row(collisions=30, hazards=60), row(collisions=5, hazards=60), LOWER
    )[0]
    assert v == "improved"


def test_a_difference_within_noise_is_unchanged() -> None:
    # 10/40 against 13/40: p ~ 0.45, far from significant.
    v = judge_metric(
        "collision_rate", row(collisions=10, hazards=40), row(collisions=13, hazards=40), LOWER
    )[0]
    assert v == "unchanged"


def test_a_significant_but_small_difference_is_unchanged_under_min_difference() -> None:
    tol = Tolerance(better="lower", alpha=0.05, min_difference=0.10)
    # 2000/10000 against 2150/10000: p ~ 0.01 but only +0.015 (ratio 1.075 < min_ratio 2).
    v = judge_metric(
        "collision_rate",
        row(collisions=2000, hazards=10000),
        row(collisions=2150, hazards=10000),
        tol,
    )[0]
    assert v == "unchanged"


def test_collisions_beyond_the_hazard_count_are_counted_as_a_poisson_rate() -> None:
    # Secondary collisions: 154 collisions from 148 hazards (the nightly's motorway p=0 groups).
    # A rise is visible (the old binomial cap made every count above 148 "148/148").
    base = row(collisions=154, hazards=148)
    v, how, b, c = judge_metric("collision_rate", base, row(collisions=300, hazards=148), LOWER)
    assert v == "regressed" and "154/148 vs 300/148" in how
    assert (b, c) == (154 / 148, 300 / 148)
    assert judge_metric("collision_rate", row(collisions=300, hazards=148), base, LOWER)[0] == (
        "improved"
    )


def test_better_higher_flips_the_direction() -> None:
    tol = Tolerance(better="higher", tolerance=0.05)
    assert judge_metric("ttc_p5", row(ttc_p5=2.0), row(ttc_p5=1.5), tol)[0] == "regressed"
    assert judge_metric("ttc_p5", row(ttc_p5=2.0), row(ttc_p5=2.5), tol)[0] == "improved"


def test_quantile_tolerance_is_inclusive() -> None:
    tol = Tolerance(better="lower", tolerance=0.1)
    assert (
        judge_metric("utilisation_p95", row(utilisation_p95=0.5), row(utilisation_p95=0.6), tol)[0]
        == "unchanged"
    )
    assert (
        judge_metric("utilisation_p95", row(utilisation_p95=0.5), row(utilisation_p95=0.65), tol)[0]
        == "regressed"
    )


def test_activations_use_a_poisson_rate_test() -> None:
    tol = Tolerance(better="lower", alpha=0.01, min_difference=0.25)
    v, how, *_ = judge_metric(
        "auto_activations_per_hazard",
        row(auto_activations_per_hazard=0.2, hazards=100),
        row(auto_activations_per_hazard=1.0, hazards=100),
        tol,
    )
    assert v == "regressed" and "Poisson" in how


def test_hazards_lost_or_a_metric_nulled_is_missing_and_a_new_one_is_a_note() -> None:
    had = row(collisions=3, hazards=10, auto_activations_per_hazard=0.5, utilisation_p95=0.7)
    lost = row(collisions=0, hazards=0, auto_activations_per_hazard=None, utilisation_p95=None)
    tol = Tolerance(alpha=0.01, min_difference=0.25, tolerance=0.1)
    for metric in ("collision_rate", "auto_activations_per_hazard", "utilisation_p95"):
        v, how, b, c = judge_metric(metric, had, lost, tol)
        assert v == "missing" and c is None and b is not None, (metric, how)
        v, how, b, c = judge_metric(metric, lost, had, tol)
        assert v == "new" and b is None and c is not None, (metric, how)
        assert judge_metric(metric, lost, lost, tol)[0] == "unchanged"
    v, how, *_ = judge_metric("collision_rate", had, lost, LOWER)
    assert "no hazards now" in how
    # Hazards kept but the value nulled.
    nulled = dict(had, auto_activations_per_hazard=None)
    v, how, *_ = judge_metric("auto_activations_per_hazard", had, nulled, tol)
    assert v == "missing" and "null now" in how


def test_interval_overlap_method() -> None:
    tol = Tolerance(method="interval-overlap")
    assert (
        judge_metric(
            "collision_rate", row(collisions=2, hazards=50), row(collisions=30, hazards=50), tol
        )[0]
        == "regressed"
    )
    assert (
        judge_metric(
            "collision_rate", row(collisions=10, hazards=50), row(collisions=14, hazards=50), tol
        )[0]
        == "unchanged"
    )


def test_interval_overlap_uses_the_tolerances_alpha() -> None:
    # 5/50 against 20/50: the 95 % exact intervals are apart, the 99 % ones overlap.
    b, c = row(collisions=5, hazards=50), row(collisions=20, hazards=50)
    v95, how95, *_ = judge_metric("collision_rate", b, c, Tolerance(method="interval-overlap"))
    v99, how99, *_ = judge_metric(
        "collision_rate", b, c, Tolerance(method="interval-overlap", alpha=0.01)
    )
    assert (v95, v99) == ("regressed", "unchanged")
    assert "95 %" in how95 and "99 %" in how99


def test_the_exact_check_lists_every_differing_value() -> None:
    b = [row(collisions=3, hazards=10, utilisation_p95=0.7, runs=2)]
    c = [row(collisions=4, hazards=10, utilisation_p95=0.7, runs=2)]
    comp = compare_case("x", b, c, {})
    assert [(d.metric, d.baseline, d.current) for d in comp.exact] == [("collisions", 3, 4)]
    assert compare_case("x", b, b, {}).exact == []
    lost = compare_case("x", [*b, row(penetration_rate=0.0)], b, {})
    assert lost.missing_groups == ["auto mu=0.8 p=0"]


def test_the_nightly_suite_is_valid_and_has_a_quick_selection() -> None:
    loaded = load_suite(NIGHTLY)
    quick = loaded.suite.selected(quick=True)
    assert 1 <= len(quick) < len(loaded.suite.cases)
    scenarios = {c.scenario for c in loaded.suite.cases}
    assert scenarios == {
        "motorway-hazards",
        "onramp-merge",
        "arterial-queues",
        "paper-ds1",
        "paper-ds2",
    }
    assert all(isinstance(c.seeds, list) and c.seeds for c in loaded.suite.cases)


def test_dask_workers_that_disagree_are_mixed_and_never_one_producer() -> None:
    base = {"fleetsafe": "0.1.0", "sumo": "1.28.0", "libsumo": "1.28.0", "commit": "a" * 40,
            "dirty": False, "python": "3.11.7", "assist": {"activation_factor": 0.95}}  # fmt: skip
    other = {**base, "commit": "b" * 40}
    same = provenance(executor="dask x", workers={"w1": base, "w2": dict(base)})
    assert same["commit"] == "a" * 40 and same["workers"] == 2
    assert same_producer(same, dict(same))  # one clean producer: differences are real
    mixed = provenance(executor="dask x", workers={"w1": base, "w2": other})
    assert mixed["commit"] == "mixed"
    # The runs carried this process's assist settings (the workers' own do not count).
    assert mixed["assist"] == code_versions()["assist"] == same["assist"] != base["assist"]
    # Runs landing on either worker may differ: not a determinism failure to compare.
    assert not same_producer(mixed, dict(mixed))


def test_a_case_tolerance_overrides_the_suite_field_by_field(tmp_path: Path) -> None:
    p = tmp_path / "suite.toml"
    p.write_text(
        "name = 'x'\n[tolerances]\n"
        "collision_rate = { alpha = 0.01, min_difference = 0.05, min_ratio = 3.0 }\n"
        "[[case]]\nname='a'\nscenario='paper-ds1'\npenetration_rates=[1.0]\nmu=[0.8]\n"
        "variants=['auto']\nseeds=[1]\n[case.tolerances]\n"
        "collision_rate = { min_difference = 0.2 }\nodca_max = { tolerance = 0.5 }\n"
    )
    suite = load_suite(p).suite
    tol = suite.tolerances_for(suite.cases[0])
    # The case's field replaces the suite's; the fields it leaves out stay the suite's.
    assert tol["collision_rate"] == Tolerance(alpha=0.01, min_difference=0.2, min_ratio=3.0)
    assert tol["odca_max"] == Tolerance(tolerance=0.5)  # not in the suite: the case's alone
    assert suite.tolerances["collision_rate"].min_difference == 0.05  # the suite's untouched


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("name = 'x'\n[[case]]\nname='a'\nscenario='nowhere'\npenetration_rates=[0.0]\n"
         "mu=[0.8]\nvariants=['auto']\nseeds=[1]\n", "scenario"),
        ("name = 'x'\n[tolerances]\ncollision_ratio = {}\n[[case]]\nname='a'\n"
         "scenario='paper-ds1'\npenetration_rates=[0.0]\nmu=[0.8]\nvariants=['auto']\nseeds=[1]\n",
         "unknown metric(s) collision_ratio"),
        ("name = 'x'\n[[case]]\nname='a'\nscenario='paper-ds1'\npenetration_rates=[1.5]\n"
         "mu=[0.8]\nvariants=['auto']\nseeds=[1]\n", "penetration_rates"),
        ("name = 'x'\n[[case]]\nname='a'\nscenario='paper-ds1'\npenetration_rates=[1.0]\n"
         "mu=[0.8]\nvariants=['auto']\nseeds=[1]\n[case.tolerances]\n"
         "collision_rate={alpha=2}\n", "case[a].tolerances.collision_rate.alpha"),
        ("name = 'x'\n", "case"),
        ("name = 'x'\n[[case]]\nname='../up'\nscenario='paper-ds1'\npenetration_rates=[1.0]\n"
         "mu=[0.8]\nvariants=['auto']\nseeds=[1]\n", "case[../up].name"),
        ("name = \n", "not valid TOML"),
    ],
)  # fmt: skip
def test_bad_suites_name_the_field(tmp_path: Path, text: str, needle: str) -> None:
    p = tmp_path / "suite.toml"
    p.write_text(text)
    with pytest.raises(RegressError) as exc:
        load_suite(p)
    assert needle in str(exc.value)


_ROWS = (
    '{"format": "fleetsafe-regression-baseline", "version": 1, "cases": {"a": {"spec": {}, '
    '"produced_by": {}, "rows": [%s]}}}'
)


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ('{"format": "fleetsafe-regression-baseline", "version": 1, "cas', "not valid JSON"),
        ('{"format": "something-else", "version": 1, "cases": {}}', "format is not"),
        ('{"format": "fleetsafe-regression-baseline", "version": 9, "cases": {}}', "version 9"),
        ('{"format": "fleetsafe-regression-baseline", "version": 1, "cases": {"a": {}}}',
         "case 'a' lacks"),
        ("\x00\xff", "corrupt"),
        (_ROWS % '{"mu": 0.8, "penetration_rate": 0}', "row 0: 'variant' is not a text"),
        (_ROWS % '{"variant": "auto", "mu": "wet", "penetration_rate": 0}',
         "row 0: 'mu' is not a finite number"),
        (_ROWS % '{"variant": "auto", "mu": null, "penetration_rate": 0}', "'mu' is not"),
        (_ROWS % '{"variant": "auto", "mu": 0.8, "penetration_rate": 0, "hazards": "many"}',
         "'hazards' is not a count"),
    ],
)  # fmt: skip
def test_corrupt_baselines_are_refused_with_a_clear_message(
    tmp_path: Path, content: str, needle: str
) -> None:
    p = tmp_path / "b.json"
    p.write_text(content)
    with pytest.raises(RegressError) as exc:
        read_baseline(p)
    assert needle in str(exc.value) and "corrupt" in str(exc.value)
    with pytest.raises(RegressError, match="does not exist"):
        read_baseline(tmp_path / "none.json")
    assert read_baseline(tmp_path / "none.json", missing_ok=True) is None


def test_the_case_plot_copes_with_rates_above_one(tmp_path: Path) -> None:
    # Secondary collisions: 105 collisions from 98 hazards, interval of the capped 98/98.
    rows = [
        row(penetration_rate=0.0, collision_rate=105 / 98, collision_rate_ci_low=0.96,
            collision_rate_ci_high=1.0),
        row(penetration_rate=1.0, collision_rate=0.47, collision_rate_ci_low=0.37,
            collision_rate_ci_high=0.56),
        row(penetration_rate=0.5, collision_rate=None),
    ]  # fmt: skip
    out = tmp_path / "case.png"
    plot_case(compare_case("c", rows, rows, {}), out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------------ size rule and correction
def _nightly_tolerance(metric: str) -> Tolerance:
    return load_suite(NIGHTLY).suite.tolerances[metric]


def test_a_rise_from_zero_counts_by_the_ratio_although_below_min_difference() -> None:
    # ds1-variants guided: 0/288 -> 14/288 collisions, +0.049 < min_difference 0.05.
    tol = _nightly_tolerance("collision_rate")
    assert tol.min_difference == 0.05 and tol.min_ratio == 2.0
    base, cur = row(collisions=0, hazards=288), row(collisions=14, hazards=288)
    v, how, *_ = judge_metric("collision_rate", base, cur, tol)
    assert v == "regressed" and "ratio inf" in how
    # Without the ratio rule it is hidden, as it was.
    no_ratio = tol.model_copy(update={"min_ratio": math.inf})
    v, how, *_ = judge_metric("collision_rate", base, cur, no_ratio)
    assert v == "unchanged" and "below min_difference" in how


def test_noise_at_rates_above_one_is_unchanged() -> None:
    tol = _nightly_tolerance("collision_rate")
    base = row(collisions=154, hazards=148)
    for k in (148, 150, 160):
        v, how, *_ = judge_metric("collision_rate", base, row(collisions=k, hazards=148), tol)
        assert v == "unchanged", how
    # Doubling at a low rate is a change once significant, not before: 3/288 -> 6/288.
    v, how, *_ = judge_metric(
        "collision_rate", row(collisions=3, hazards=288), row(collisions=6, hazards=288), tol
    )
    assert v == "unchanged" and "p=0.25" in how


def test_min_ratio_below_one_is_refused() -> None:
    with pytest.raises(ValidationError, match="min_ratio"):
        Tolerance(min_ratio=0.5)


def _metric(comp: Any, group: str, metric: str) -> Any:
    (m,) = [m for m in comp.metrics if m.group == group and m.metric == metric]
    return m


def test_the_correction_is_over_all_tests_of_a_metric_across_cases() -> None:
    tol = {"collision_rate": Tolerance(alpha=0.05)}
    # 10/100 -> 20/100: one-sided p ~ 0.03: significant alone, not among 4 tests.
    rise = ([row(collisions=10, hazards=100)], [row(collisions=20, hazards=100)])
    flat = ([row(collisions=10, hazards=100)], [row(collisions=11, hazards=100)])
    alone = compare_case("a", *rise, tol)
    assert _metric(alone, "auto mu=0.8 p=1", "collision_rate").verdict == "regressed"
    comps = [compare_case(n, *c, tol, correct=False) for n, c in
             (("a", rise), ("b", flat), ("c", flat), ("d", flat))]  # fmt: skip
    correct_verdicts(comps)
    m = _metric(comps[0], "auto mu=0.8 p=1", "collision_rate")
    assert m.verdict == "unchanged" and m.family_size == 4
    assert m.p_adjusted == pytest.approx(min(1.0, 4 * m.p_value))
    assert "Holm over 4 test(s)" in m.how
    correct_verdicts(comps, method="none")
    assert _metric(comps[0], "auto mu=0.8 p=1", "collision_rate").verdict == "regressed"
    # Different alphas are different families.
    comps[1].metrics[0].alpha = 0.01
    correct_verdicts(comps)
    assert _metric(comps[0], "auto mu=0.8 p=1", "collision_rate").family_size == 3


def _night(base: dict[str, Any], changes: dict[tuple[str, str], dict[str, Any]]) -> list[Any]:
    """The baseline's rows as a night's results (intervals restated as this code computes
    them), with ``changes[(case, variant)]`` applied to the rows of that variant."""
    loaded = load_suite(NIGHTLY)
    results = []
    for c in loaded.suite.cases:
        rows = copy.deepcopy(restate_intervals(base["cases"][c.name]["rows"]))
        for r in rows:
            r.update(changes.get((c.name, r["variant"]), {}))
        results.append(CaseResult(c.name, base["cases"][c.name]["spec"], rows))
    return results


def _outcome(changes: dict[tuple[str, str], dict[str, Any]]) -> Outcome:
    loaded = load_suite(NIGHTLY)
    base = json.loads(BASELINE.read_text())
    prov = dict(base["produced_by"], commit="0" * 40)  # another commit: no determinism check
    return compare(loaded, loaded.suite.cases, base, _night(base, changes), prov)


def test_the_committed_baseline_compares_exactly_with_its_own_counts() -> None:
    # Its intervals were recorded as Wilson / Katz; restated from its counts they are this
    # code's, so it needs no re-recording.
    out = _outcome({})
    assert out.exit_code == EXIT_OK and not out.nondeterministic
    assert all(c.exact == [] for c in out.comparisons)
    assert {m.verdict for c in out.comparisons for m in c.metrics} == {"unchanged"}
    base = json.loads(BASELINE.read_text())
    rows = base["cases"]["motorway-penetration"]["rows"]
    (raw,) = [r for r in rows if r["variant"] == "auto" and not r["penetration_rate"]]
    (p0,) = [
        r for r in restate_intervals(rows) if r["variant"] == "auto" and not r["penetration_rate"]
    ]
    # Restating keeps the counts and the rate, and brackets the rate by its interval.
    assert (p0["collisions"], p0["hazards"]) == (raw["collisions"], raw["hazards"])
    assert p0["collisions"] > 100 and p0["hazards"] > 100  # a well-populated group
    assert p0["collision_rate"] == pytest.approx(p0["collisions"] / p0["hazards"], rel=1e-3)
    assert p0["collision_rate_ci_low"] < p0["collision_rate"] < p0["collision_rate_ci_high"]


def test_in_a_whole_night_a_rise_from_zero_is_still_found_after_the_correction() -> None:
    out = _outcome({("ds1-variants", "guided"): {"collisions": 14, "collision_rate": 14 / 288}})
    assert out.exit_code == EXIT_REGRESSED
    flagged = [(c.name, m.group, m.metric) for c in out.comparisons for m in c.regressed]
    assert flagged == [("ds1-variants", "guided mu=0.6 p=1", "collision_rate")]
    (comp,) = [c for c in out.comparisons if c.name == "ds1-variants"]
    m = _metric(comp, "guided mu=0.6 p=1", "collision_rate")
    assert m.family_size is not None and m.family_size > 20 and m.p_adjusted < 0.05


def test_lost_hazards_or_nulled_metrics_fail_the_night(tmp_path: Path) -> None:
    lost = {"hazards": 0, "responders": 0, "collisions": 0, "collision_rate": None,
            "auto_activations_per_hazard": None, "guidance_activations_per_hazard": None,
            "utilisation_p50": None, "utilisation_p95": None, "workload_p95": None,
            "conflict_share": None}  # fmt: skip
    out = _outcome({("onramp-merge", "guided"): lost})
    assert out.exit_code == EXIT_REGRESSED
    (comp,) = [c for c in out.comparisons if c.name == "onramp-merge"]
    assert comp.missing and not comp.regressed
    assert {m.metric for m in comp.missing} == {
        "collision_rate", "auto_activations_per_hazard", "guidance_activations_per_hazard",
        "utilisation_p50", "utilisation_p95", "workload_p95", "conflict_share",
    }  # fmt: skip
    # guidance activations at p=0 are 0/71 in the baseline: defined, so lost too.
    assert all(m.verdict == "missing" for m in comp.metrics)
    # Only the responder statistics nulled (hazards kept) fails as well.
    out = _outcome({("arterial-queues", "guided"): {"utilisation_p95": None}})
    assert out.exit_code == EXIT_REGRESSED
    (comp,) = [c for c in out.comparisons if c.name == "arterial-queues"]
    assert [(m.group, m.metric) for m in comp.missing] == [
        ("guided mu=0.8 p=0", "utilisation_p95"), ("guided mu=0.8 p=1", "utilisation_p95"),
    ]  # fmt: skip
    suite = load_suite(NIGHTLY).suite
    md = markdown_report(out, suite, quick=False)
    assert "**REGRESSED**" in md and "**missing**" in md and "2 missing" in md
    junit_report(out, suite, tmp_path / "junit.xml")
    failed = [
        tc.get("name")
        for tc in ET.parse(tmp_path / "junit.xml").getroot().iter("testcase")
        if tc.find("failure") is not None
    ]
    assert failed == ["guided mu=0.8 p=0 utilisation_p95", "guided mu=0.8 p=1 utilisation_p95"]


def test_a_new_group_or_a_newly_defined_metric_is_a_note_not_a_failure() -> None:
    tol = {"utilisation_p95": Tolerance(tolerance=0.1), "collision_rate": LOWER}
    b = [row(collisions=0, hazards=0, utilisation_p95=None)]
    c = [row(collisions=2, hazards=40, utilisation_p95=0.6),
         row(penetration_rate=0.5, collisions=1, hazards=40, utilisation_p95=0.5)]  # fmt: skip
    comp = compare_case("x", b, c, tol)
    assert {m.verdict for m in comp.metrics} == {"new"} and comp.new_groups == ["auto mu=0.8 p=0.5"]
    out = Outcome([comp], {}, {}, deterministic_expected=False)
    assert out.exit_code == EXIT_OK


def test_restating_a_stored_table_gives_this_codes_intervals_exactly() -> None:
    def run(**kw: Any) -> dict[str, Any]:
        r = {"scenario": "m", "variant": "auto", "mu": 0.8, "penetration_rate": 0.0, "seed": 1,
             "hazards": 148, "responders": 200, "collisions": 154, "collisions_rear_end": 150,
             "collisions_side_swipe": 4, "collisions_secondary": 40, "auto_activations": 0,
             "guidance_activations": 0, "odca_max": 9.0, "laca_max": 3.0, "ttc_p5_s": 1.5,
             "vehicle_km": 900.0}  # fmt: skip
        r.update(kw)
        return r

    runs = pd.DataFrame(
        [run(), run(seed=2, hazards=11, collisions=3), run(penetration_rate=0.5, collisions=141),
         run(penetration_rate=1.0, collisions=0), run(variant="off", penetration_rate=1.0)]
    )  # fmt: skip
    rows = json.loads(json.dumps(results_json({}, campaign_statistics(runs, pd.DataFrame()))))
    rows = rows["rows"]
    old = copy.deepcopy(rows)
    for r in old:  # as an older table would have them
        for col in RESTATED_COLUMNS:
            r[col] = 0.123
    assert restate_intervals(old) == rows
    assert restate_intervals(rows) == rows


def test_noise_nights_are_rarely_flagged_with_the_correction(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The review's simulation: nights without any real change (baseline and current drawn
    independently from the committed baseline's rates: Poisson collisions and activations) of
    the whole nightly suite. Without the correction about half of them were REGRESSED."""
    # statsmodels' Holm runs a full gc.collect() per call (50 ms with pandas loaded): skip it.
    monkeypatch.setattr(gc, "collect", lambda *a: 0)
    loaded = load_suite(NIGHTLY)
    base = json.loads(BASELINE.read_text())
    rng = np.random.default_rng(20261216)

    def draw(r: dict[str, Any]) -> dict[str, Any]:
        n = r["hazards"]
        k = int(rng.poisson(r["collisions"]))
        d = dict(r, collisions=k, collision_rate=k / n)
        for m in ("auto_activations_per_hazard", "guidance_activations_per_hazard"):
            d[m] = int(rng.poisson(r[m] * n)) / n
        return d

    nights = 200
    flagged = {"holm": 0, "none": 0}
    for _ in range(nights):
        comps = []
        for case in loaded.suite.cases:
            rows = base["cases"][case.name]["rows"]
            b, c = [draw(r) for r in rows], [draw(r) for r in rows]
            comps.append(
                compare_case(case.name, b, c, loaded.suite.tolerances_for(case), correct=False)
            )
        for method in ("none", "holm"):
            correct_verdicts(comps, method=method)
            out = Outcome(comps, {}, {}, deterministic_expected=False)
            flagged[method] += out.exit_code == EXIT_REGRESSED
    tols = loaded.suite.tolerances
    tested = ("collision_rate", "auto_activations_per_hazard", "guidance_activations_per_hazard")
    nominal = sum(tols[m].alpha for m in tested)  # one Holm family per metric: 0.07
    holm, none = flagged["holm"] / nights, flagged["none"] / nights
    assert holm <= nominal + 0.04, (holm, none)
    assert none >= 0.3 and none >= 5 * max(holm, 0.01), (holm, none)
