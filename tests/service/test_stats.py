"""Campaign statistics on small hand-built frames, checked against independent computations."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import binomtest, chi2, norm

from service.stats import (
    COLUMNS,
    GROUP_KEYS,
    RATE_COLUMNS,
    campaign_statistics,
    collision_rate_columns,
    poisson_rate_interval,
    rate_ratio_interval,
    results_json,
)
from service.store import Store


def _run(**kw: Any) -> dict[str, Any]:
    row: dict[str, Any] = {
        "scenario": "motorway",
        "variant": "off",
        "mu": 0.8,
        "penetration_rate": 0.0,
        "seed": 1,
        "hazards": 10,
        "responders": 20,
        "collisions": 2,
        "collisions_rear_end": 2,
        "collisions_side_swipe": 0,
        "collisions_secondary": 0,
        "auto_activations": 0,
        "guidance_activations": 0,
        "utilisation_max": 0.9,
        "utilisation_mean": 0.3,
        "workload_max": 1.0,
        "odca_max": 5.0,
        "laca_max": 2.0,
        "ttc_p5_s": 2.0,
        "conflict_share": 0.0,
        "vehicle_km": 100.0,
    }
    row.update(kw)
    return row


def _event(**kw: Any) -> dict[str, Any]:
    row: dict[str, Any] = {
        "scenario": "motorway",
        "variant": "off",
        "mu": 0.8,
        "penetration_rate": 0.0,
        "seed": 1,
        "collision": False,
        "utilisation_max": 0.5,
        "utilisation_mean": 0.2,
        "workload_max": 1.0,
        "workload_mean": 0.5,
        "odca_max_mps2": 4.0,
        "laca_max_mps2": 1.0,
        "auto_activations": 0,
        "guidance_activations": 0,
        "conflict_share": 0.0,
        "samples": 10,
    }
    row.update(kw)
    return row


def _garwood(k: int, n: float) -> tuple[float, float]:
    """The exact Poisson interval of k events in exposure n, from the chi-square quantiles."""
    low = 0.0 if k == 0 else chi2.ppf(0.025, 2 * k) / 2
    return low / n, chi2.ppf(0.975, 2 * k + 2) / 2 / n


def _conditional_ratio(k1: int, n1: float, k0: int, n0: float) -> tuple[float, float]:
    """The exact conditional interval of (k1/n1)/(k0/n0): Clopper-Pearson of k1 of k1 + k0."""
    ci = binomtest(k1, k1 + k0).proportion_ci(confidence_level=0.95, method="exact")
    odds = [p / (1 - p) if p < 1 else math.inf for p in (ci.low, ci.high)]
    return odds[0] * n0 / n1, odds[1] * n0 / n1


def _row(table: pd.DataFrame, **keys: Any) -> pd.Series:
    mask = np.ones(len(table), dtype=bool)
    for k, v in keys.items():
        mask &= (table[k] == v).to_numpy()
    assert mask.sum() == 1, keys
    return table[mask].iloc[0]


# ------------------------------------------------------------------------------------ intervals
@pytest.mark.parametrize(
    ("k", "n"), [(0, 10), (3, 10), (10, 10), (1, 1), (7, 250), (0, 1), (154, 148), (30, 4)]
)
def test_poisson_interval_is_garwoods(k: int, n: int) -> None:
    low, high = poisson_rate_interval(k, n)
    ref_low, ref_high = _garwood(k, n)
    assert low == pytest.approx(ref_low, rel=1e-12, abs=1e-15)
    assert high == pytest.approx(ref_high, rel=1e-12)
    assert low <= k / n <= high


def test_poisson_interval_vectorised_zero_count_and_no_exposure() -> None:
    k = np.array([0, 4, 0, 12])
    n = np.array([20, 9, 0, 9])
    low, high = poisson_rate_interval(k, n)
    assert low.shape == high.shape == (4,)
    assert low[0] == 0.0 and high[0] == pytest.approx(-math.log(0.025) / 20, rel=1e-12)
    assert math.isnan(low[2]) and math.isnan(high[2])
    assert low[3] < 12 / 9 < high[3]  # a rate above 1 is inside its interval
    for i in (0, 1, 3):
        assert (low[i], high[i]) == pytest.approx(_garwood(int(k[i]), int(n[i])), rel=1e-12)
    with pytest.raises(ValueError):
        poisson_rate_interval(-1, 4)


@settings(max_examples=60, deadline=None)
@given(st.integers(min_value=0, max_value=5_000), st.integers(min_value=1, max_value=5_000))
def test_poisson_interval_brackets_the_rate(k: int, n: int) -> None:
    low, high = poisson_rate_interval(k, n)
    assert 0.0 <= low <= k / n < high
    if k == 0:
        assert low == 0.0


def test_rate_ratio_interval_against_the_formulas() -> None:
    k1, n1, k0, n0 = 4, 40, 12, 50
    low, high = rate_ratio_interval(k1, n1, k0, n0)
    rr = (k1 / n1) / (k0 / n0)
    se = math.sqrt(1 / k1 + 1 / k0)  # log rate ratio of two Poisson counts
    z = norm.ppf(0.975)
    assert low[0] == pytest.approx(rr * math.exp(-z * se), rel=1e-12)
    assert high[0] == pytest.approx(rr * math.exp(z * se), rel=1e-12)
    # One count zero: the exact conditional interval; both zero or no exposure: nan.
    low, high = rate_ratio_interval([0, 3, 0, 3], [10, 10, 10, 0], [5, 0, 0, 5], [20, 10, 10, 10])
    assert (low[0], high[0]) == pytest.approx(_conditional_ratio(0, 10, 5, 20), rel=1e-9)
    assert low[0] == 0.0
    assert low[1] == pytest.approx(_conditional_ratio(3, 10, 0, 10)[0], rel=1e-9)
    assert high[1] == math.inf
    assert np.isnan(low[2:]).all() and np.isnan(high[2:]).all()


@settings(max_examples=60, deadline=None)
@given(
    st.integers(min_value=0, max_value=500),
    st.integers(min_value=1, max_value=500),
    st.integers(min_value=1, max_value=500),
    st.integers(min_value=1, max_value=500),
)
def test_rate_ratio_interval_contains_the_point_estimate(
    k1: int, n1: int, k0: int, n0: int
) -> None:
    low, high = rate_ratio_interval(k1, n1, k0, n0)
    rr = (k1 / n1) / (k0 / n0)
    assert low[0] <= rr * (1 + 1e-12) and rr <= high[0] * (1 + 1e-12)


# ----------------------------------------------------------------------------------- statistics
def test_grouping_counts_sums_and_collision_rate() -> None:
    runs = pd.DataFrame(
        [
            _run(seed=1, hazards=4, collisions=3, collisions_rear_end=2, collisions_side_swipe=1),
            _run(seed=2, hazards=16, collisions=1, collisions_rear_end=1, collisions_secondary=1),
            _run(seed=1, variant="auto", penetration_rate=0.5, hazards=5, collisions=0,
                 auto_activations=4, vehicle_km=50.0),
            _run(seed=2, variant="auto", penetration_rate=0.5, hazards=7, collisions=0,
                 auto_activations=2, vehicle_km=70.0, odca_max=9.0, ttc_p5_s=3.0),
            _run(seed=3, variant="auto", penetration_rate=0.5, hazards=8, collisions=0,
                 auto_activations=0, vehicle_km=80.0, ttc_p5_s=1.0),
            _run(seed=1, mu=0.5, hazards=10, collisions=5),
        ]
    )  # fmt: skip
    table = campaign_statistics(runs, pd.DataFrame())
    assert list(table.columns) == list(COLUMNS)
    assert len(table) == 3
    keys = list(table[list(GROUP_KEYS)].itertuples(index=False, name=None))
    assert keys == sorted(keys)

    off = _row(table, variant="off", mu=0.8)
    assert off["runs"] == 2 and off["hazards"] == 20 and off["collisions"] == 4
    assert (off["collisions_rear_end"], off["collisions_side_swipe"]) == (3, 1)
    assert off["collisions_secondary"] == 1 and off["responders"] == 40
    # Pooled rate 4 / 20 = 0.2, not the mean of the run rates (0.75 + 0.0625) / 2.
    assert off["collision_rate"] == pytest.approx(0.2)
    assert (off["collision_rate_ci_low"], off["collision_rate_ci_high"]) == pytest.approx(
        _garwood(4, 20), rel=1e-12
    )
    assert off["collisions_per_million_vkm"] == pytest.approx(4 / 200 * 1e6)

    auto = _row(table, variant="auto")
    assert auto["runs"] == 3 and auto["hazards"] == 20 and auto["vehicle_km"] == 200.0
    assert auto["collision_rate"] == 0.0
    assert auto["collision_rate_ci_low"] == 0.0
    assert auto["collision_rate_ci_high"] == pytest.approx(_garwood(0, 20)[1], rel=1e-12)
    assert auto["auto_activations_per_hazard"] == pytest.approx(6 / 20)
    assert auto["odca_max"] == 9.0 and auto["ttc_p5"] == 2.0  # max; median of 2, 3, 1
    # No events given: the event-based columns are nan.
    assert math.isnan(auto["utilisation_mean"]) and math.isnan(auto["conflict_share"])

    low_mu = _row(table, mu=0.5)
    assert low_mu["runs"] == 1 and low_mu["collision_rate"] == pytest.approx(0.5)


def test_more_collisions_than_hazards_is_a_poisson_rate_with_its_interval_around_it() -> None:
    # The review's case: 200 collisions in 148 hazards at penetration 0, 141 in 153 at 0.5
    # (the capped binomial gave an interval [0.975, 1.0] for a rate of 1.351, and a change of
    # -0.318 with an interval [-0.120, -0.035]).
    runs = pd.DataFrame(
        [
            _run(penetration_rate=0.0, hazards=148, collisions=200),
            _run(penetration_rate=0.5, hazards=153, collisions=141),
        ]
    )
    t = campaign_statistics(runs, pd.DataFrame())
    p0, half = _row(t, penetration_rate=0.0), _row(t, penetration_rate=0.5)
    assert p0["collision_rate"] == pytest.approx(200 / 148)
    assert (p0["collision_rate_ci_low"], p0["collision_rate_ci_high"]) == pytest.approx(
        _garwood(200, 148), rel=1e-12
    )
    assert p0["collision_rate_ci_low"] < p0["collision_rate"] < p0["collision_rate_ci_high"]
    change = (141 / 153) / (200 / 148) - 1
    assert half["collision_rate_change"] == pytest.approx(change)
    assert half["collision_rate_change_ci_low"] < change < half["collision_rate_change_ci_high"]
    lo, hi = rate_ratio_interval(141, 153, 200, 148)
    assert (half["collision_rate_change_ci_low"], half["collision_rate_change_ci_high"]) == (
        pytest.approx((lo[0] - 1, hi[0] - 1), rel=1e-12)
    )


def test_sample_weighted_means_and_quantiles_from_events() -> None:
    runs = pd.DataFrame([_run(seed=1), _run(seed=2)])
    events = pd.DataFrame(
        [
            _event(seed=1, samples=10, utilisation_mean=0.2, workload_mean=1.0,
                   conflict_share=0.0, utilisation_max=0.3, workload_max=2.0),
            _event(seed=1, samples=30, utilisation_mean=0.6, workload_mean=3.0,
                   conflict_share=0.5, utilisation_max=0.9, workload_max=4.0),
            _event(seed=2, samples=60, utilisation_mean=0.1, workload_mean=0.0,
                   conflict_share=0.25, utilisation_max=0.6, workload_max=1.0),
            # another group's event must not leak in
            _event(variant="auto", samples=1000, utilisation_mean=1.0, utilisation_max=1.0),
        ]
    )  # fmt: skip
    row = campaign_statistics(runs, events).iloc[0]
    weighted = (10 * 0.2 + 30 * 0.6 + 60 * 0.1) / 100  # 0.26
    unweighted = (0.2 + 0.6 + 0.1) / 3  # 0.30
    assert row["utilisation_mean"] == pytest.approx(weighted)
    assert abs(row["utilisation_mean"] - unweighted) > 0.03
    assert row["workload_mean"] == pytest.approx((10 * 1.0 + 30 * 3.0) / 100)
    assert row["conflict_share"] == pytest.approx((30 * 0.5 + 60 * 0.25) / 100)
    maxima = [0.3, 0.9, 0.6]
    assert row["utilisation_p50"] == pytest.approx(np.percentile(maxima, 50))
    assert row["utilisation_p95"] == pytest.approx(np.percentile(maxima, 95))
    assert row["utilisation_max"] == 0.9
    assert row["workload_p50"] == 2.0 and row["workload_max"] == 4.0
    assert row["workload_p95"] == pytest.approx(np.percentile([2.0, 4.0, 1.0], 95))


def test_an_event_without_a_value_does_not_weigh_in_the_mean() -> None:
    runs = pd.DataFrame([_run(seed=1), _run(seed=1, variant="auto")])
    events = pd.DataFrame(
        [
            _event(samples=10, utilisation_mean=0.4),
            _event(samples=30, utilisation_mean=float("nan")),
            _event(variant="auto", samples=20, utilisation_mean=float("nan")),
        ]
    )
    table = campaign_statistics(runs, events)
    assert _row(table, variant="off")["utilisation_mean"] == pytest.approx(0.4)  # not 0.1
    assert math.isnan(_row(table, variant="auto")["utilisation_mean"])  # no value, not 0


def test_relative_change_against_penetration_zero() -> None:
    runs = pd.DataFrame(
        [
            _run(variant="off", penetration_rate=0.0, hazards=50, collisions=10),
            _run(variant="off", penetration_rate=0.5, hazards=40, collisions=4),
            _run(variant="auto", penetration_rate=0.0, hazards=50, collisions=12),
            _run(variant="auto", penetration_rate=0.5, hazards=40, collisions=0),
            _run(variant="auto", penetration_rate=1.0, hazards=40, collisions=3),
            _run(variant="auto", mu=0.5, penetration_rate=0.5, hazards=40, collisions=8),
            _run(variant="guided", penetration_rate=0.0, hazards=30, collisions=0),
            _run(variant="guided", penetration_rate=0.5, hazards=30, collisions=2),
        ]
    )
    t = campaign_statistics(runs, pd.DataFrame())

    off = _row(t, variant="off", penetration_rate=0.5)
    assert off["collision_rate_change"] == pytest.approx((4 / 40) / (10 / 50) - 1)  # -0.5
    lo, hi = rate_ratio_interval(4, 40, 10, 50)
    assert off["collision_rate_change_ci_low"] == pytest.approx(lo[0] - 1)
    assert off["collision_rate_change_ci_high"] == pytest.approx(hi[0] - 1)
    assert off["collision_rate_change_ci_low"] < off["collision_rate_change"]
    assert off["collision_rate_change"] < off["collision_rate_change_ci_high"]

    # Per variant: auto is compared with auto at penetration 0 (12 / 50), not with off.
    auto1 = _row(t, variant="auto", penetration_rate=1.0, mu=0.8)
    assert auto1["collision_rate_change"] == pytest.approx((3 / 40) / (12 / 50) - 1)
    auto0 = _row(t, variant="auto", penetration_rate=0.0)
    assert auto0["collision_rate_change"] == 0.0
    assert auto0["collision_rate_change_ci_low"] == auto0["collision_rate_change_ci_high"] == 0.0
    # No collisions at all: -100 %, with the exact conditional interval (0 of 0 + 12).
    auto_half = _row(t, variant="auto", penetration_rate=0.5, mu=0.8)
    assert auto_half["collision_rate_change"] == pytest.approx(-1.0)
    assert auto_half["collision_rate_change_ci_low"] == -1.0
    ref_high = _conditional_ratio(0, 40, 12, 50)[1] - 1
    assert auto_half["collision_rate_change_ci_high"] == pytest.approx(ref_high, rel=1e-9)
    assert -1.0 < auto_half["collision_rate_change_ci_high"] < 0.0
    # Per mu: no penetration-0 group at mu 0.5.
    no_base = _row(t, variant="auto", mu=0.5)
    assert math.isnan(no_base["collision_rate_change"])
    assert math.isnan(no_base["collision_rate_change_ci_high"])
    # Baseline rate 0: undefined.
    guided = _row(t, variant="guided", penetration_rate=0.5)
    assert math.isnan(guided["collision_rate_change"])
    assert math.isnan(_row(t, variant="guided", penetration_rate=0.0)["collision_rate_change"])


def test_the_rate_columns_come_from_the_counts_alone() -> None:
    runs = pd.DataFrame(
        [
            _run(variant="off", penetration_rate=0.0, hazards=50, collisions=60),
            _run(variant="off", penetration_rate=0.5, hazards=40, collisions=4),
            _run(variant="off", penetration_rate=1.0, hazards=0, collisions=0),
            _run(variant="auto", penetration_rate=0.5, hazards=40, collisions=0),
        ]
    )
    t = campaign_statistics(runs, pd.DataFrame())
    counts = t[[*GROUP_KEYS, "hazards", "collisions"]]
    again = collision_rate_columns(counts.iloc[::-1])  # any row order
    pd.testing.assert_frame_equal(again.sort_index(), t[list(RATE_COLUMNS)], check_exact=True)
    none = _row(t, penetration_rate=1.0)
    assert math.isnan(none["collision_rate"]) and math.isnan(none["collision_rate_ci_low"])
    assert math.isnan(none["collision_rate_change"])


def test_empty_inputs_and_missing_columns() -> None:
    empty = campaign_statistics(pd.DataFrame(), pd.DataFrame())
    assert len(empty) == 0 and list(empty.columns) == list(COLUMNS)
    assert results_json({"id": "x"}, empty)["rows"] == []
    with pytest.raises(ValueError, match="vehicle_km"):
        campaign_statistics(pd.DataFrame([_run()]).drop(columns="vehicle_km"), pd.DataFrame())
    with pytest.raises(ValueError, match="samples"):
        campaign_statistics(
            pd.DataFrame([_run()]), pd.DataFrame([_event()]).drop(columns="samples")
        )


def test_results_json_is_strict_json() -> None:
    runs = pd.DataFrame([_run(ttc_p5_s=math.inf, hazards=0, collisions=0)])
    table = campaign_statistics(runs, pd.DataFrame())
    campaign = {
        "id": "abc",
        "name": "grid",
        "status": "done",
        "created_at": "2026-01-01T00:00:00+00:00",
        "updated_at": "2026-01-01T00:00:00+00:00",
        "counts": {"done": 1, "total": 1},
        "spec": {"mu": [0.8], "limit": math.inf},
    }
    out = results_json(campaign, table)
    text = json.dumps(out, allow_nan=False)  # raises on NaN / Infinity
    assert "NaN" not in text and "Infinity" not in text
    assert set(out) == {"campaign", "columns", "rows"}
    for key in ("id", "name", "status", "created_at", "updated_at", "counts", "spec"):
        assert key in out["campaign"]
    assert out["campaign"]["spec"]["limit"] is None
    (row,) = out["rows"]
    assert set(row) == set(COLUMNS) and set(out["columns"]) == set(COLUMNS)
    assert row["ttc_p5"] is None and row["collision_rate"] is None  # inf and nan
    assert row["runs"] == 1 and isinstance(row["runs"], int)
    assert row["scenario"] == "motorway" and row["mu"] == 0.8


def test_statistics_from_the_store_tables(tmp_path: Path) -> None:
    """The store's run and event tables are valid inputs."""
    runs = []
    for variant in ("off", "auto"):
        for p in (0.0, 0.5):
            for seed in (1, 2):
                spec = {"scenario": "motorway", "variant": variant, "mu": 0.8,
                        "penetration_rate": p, "seed": seed, "pattern": None}  # fmt: skip
                runs.append((f"{variant}-{p}-{seed}", spec))
    with Store(tmp_path) as s:
        cid = s.create_campaign(name="grid", spec={}, runs=runs)
        for r in s.claim_runs(limit=len(runs)):
            spec = r["spec"]
            summary = {k: v for k, v in _run(**spec).items() if k not in spec}
            summary["collisions"] = 4 if spec["penetration_rate"] == 0 else 1
            events = [{k: v for k, v in _event().items() if k not in spec} for _ in range(3)]
            s.finish_run(r["id"], summary=summary, events=events)
        table = campaign_statistics(s.campaign_run_table(cid), s.campaign_event_table(cid))
        campaign = s.get_campaign(cid)
    assert campaign is not None
    assert len(table) == 4 and (table["runs"] == 2).all()
    row = _row(table, variant="auto", penetration_rate=0.5)
    assert row["collision_rate"] == pytest.approx(2 / 20)
    assert row["collision_rate_change"] == pytest.approx((2 / 20) / (8 / 20) - 1)
    assert row["utilisation_mean"] == pytest.approx(0.2)
    json.dumps(results_json(campaign, table), allow_nan=False)
