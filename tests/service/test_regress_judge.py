"""The regression's statistical classification and its suite/baseline validation (no SUMO)."""

from __future__ import annotations

from pathlib import Path

import pytest

from service.regress import (
    RegressError,
    Tolerance,
    compare_case,
    judge_metric,
    load_suite,
    plot_case,
    read_baseline,
)

ROOT = Path(__file__).resolve().parents[2]
NIGHTLY = ROOT / "regression" / "nightly.toml"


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
    assert v == "regressed" and "two-proportion" in how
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
    # 2000/10000 against 2150/10000: p < 0.01 but only +0.015.
    v = judge_metric(
        "collision_rate",
        row(collisions=2000, hazards=10000),
        row(collisions=2150, hazards=10000),
        tol,
    )[0]
    assert v == "unchanged"


def test_collisions_beyond_the_hazard_count_are_capped_like_the_statistics() -> None:
    # 12 collisions from 10 hazards count as 10 of 10, the same as 10 of 10.
    v, _how, b, c = judge_metric(
        "collision_rate",
        row(collisions=10, hazards=10),
        row(collisions=12, hazards=10),
        LOWER,
    )
    assert v == "unchanged" and b == c == 1.0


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


def test_groups_without_hazards_are_not_compared() -> None:
    v, how, *_ = judge_metric(
        "collision_rate", row(collisions=0, hazards=0), row(collisions=3, hazards=10), LOWER
    )
    assert v == "unchanged" and "not comparable" in how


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


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ('{"format": "fleetsafe-regression-baseline", "version": 1, "cas', "not valid JSON"),
        ('{"format": "something-else", "version": 1, "cases": {}}', "format is not"),
        ('{"format": "fleetsafe-regression-baseline", "version": 9, "cases": {}}', "version 9"),
        ('{"format": "fleetsafe-regression-baseline", "version": 1, "cases": {"a": {}}}',
         "case 'a' lacks"),
        ("\x00\xff", "corrupt"),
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
