"""Campaign statistics: one row per (scenario, variant, mu, penetration rate) group of runs.

Inputs are the store's tables (`service.store.Store.campaign_run_table` and
``campaign_event_table``): one row per finished run and one row per hazard responder. The output
columns and their units are documented in `COLUMNS` (that dict is the reference).

Intervals come from statsmodels rather than hand-rolled formulas:

- ``collision_rate_ci_low/high``: Wilson score interval (``proportion_confint(method="wilson")``)
  of min(collisions, hazards) successes out of hazards. A hazard can end in more than one
  collision (secondary ones); the cap keeps the count a binomial one, and only matters when a
  group has more collisions than hazards.
- ``collision_rate_change_ci_low/high``: Katz log interval of the ratio of two proportions
  (``confint_proportions_2indep(compare="ratio", method="log")``), the group against the
  penetration-0 group of the same scenario, variant and mu, on the same capped counts, minus 1.
  It is undefined (nan) when either group has no collision (log of zero); the point estimate
  ``collision_rate_change`` is still -1 when the group has none and its baseline some.

Both treat hazards as independent trials, which they are not quite (hazards of one run share
its traffic); with many runs per group the difference is small.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
from statsmodels.stats.proportion import confint_proportions_2indep, proportion_confint

__all__ = [
    "COLUMNS",
    "EVENT_COLUMNS",
    "GROUP_KEYS",
    "RUN_COLUMNS",
    "campaign_statistics",
    "katz_ratio_interval",
    "results_json",
    "wilson_interval",
]

GROUP_KEYS = ("scenario", "variant", "mu", "penetration_rate")

RUN_COLUMNS = (
    *GROUP_KEYS,
    "seed",
    "hazards",
    "responders",
    "collisions",
    "collisions_rear_end",
    "collisions_side_swipe",
    "collisions_secondary",
    "auto_activations",
    "guidance_activations",
    "odca_max",
    "laca_max",
    "ttc_p5_s",
    "vehicle_km",
)
"""Columns `campaign_statistics` needs in ``runs`` (one row per finished run). The runs'
utilisation, workload and conflict columns are not used: those statistics come from the events
(per responder, with their sample counts)."""

EVENT_COLUMNS = (
    *GROUP_KEYS,
    "utilisation_max",
    "utilisation_mean",
    "workload_max",
    "workload_mean",
    "conflict_share",
    "samples",
)
"""Columns `campaign_statistics` needs in ``events`` (one row per hazard responder)."""

COLUMNS: dict[str, str] = {
    "scenario": "scenario name",
    "variant": "assist variant: off (no system), auto (automatic avoidance), guided (haptic "
    "guidance plus the automatic law)",
    "mu": "road friction coefficient [-]",
    "penetration_rate": "share of vehicles equipped with the assist [0..1]",
    "runs": "number of finished runs (seeds) in the group [runs]",
    "vehicle_km": "distance driven by all vehicles, summed over the runs [km]",
    "hazards": "hazard events (hard-braking vehicles), summed over the runs [events]",
    "responders": "hazard responders (followers in the event chains), summed [vehicles]",
    "collisions": "collisions of all types, summed over the runs [collisions]",
    "collisions_rear_end": "rear-end collisions, summed [collisions]",
    "collisions_side_swipe": "side-swipe collisions, summed [collisions]",
    "collisions_secondary": "secondary collisions (not between the hazard vehicle and its first "
    "responder), summed [collisions]",
    "collision_rate": "collisions per hazard: sum collisions / sum hazards [1/event]; nan "
    "without hazards",
    "collision_rate_ci_low": "lower bound of the 95 % Wilson interval of the collision rate, on "
    "min(collisions, hazards) of hazards [1/event]",
    "collision_rate_ci_high": "upper bound of that Wilson interval [1/event]",
    "collisions_per_million_vkm": "collisions per 10^6 vehicle-km [1/(10^6 km)]; nan with no "
    "distance driven",
    "auto_activations_per_hazard": "automatic avoidance activations per hazard [1/event]",
    "guidance_activations_per_hazard": "haptic guidance activations per hazard [1/event]",
    "conflict_share": "share of responder time steps (0.1 s) in driver-guidance conflict "
    "(state II), weighted by each event's samples [0..1]",
    "utilisation_mean": "mean friction utilisation sqrt(ax^2 + ay^2) / (mu g) of the responders, "
    "weighted by each event's samples (0.1 s steps) [-]; <= 1 inside the friction circle",
    "utilisation_p50": "median over responders of their maximum friction utilisation [-]",
    "utilisation_p95": "95th percentile (linear interpolation) over responders of their maximum "
    "friction utilisation [-]",
    "utilisation_max": "largest friction utilisation of any responder [-]",
    "workload_mean": "mean tyre workload sqrt(ax^2 + ay^2) / g of the responders, weighted by "
    "samples [-] (in g; independent of mu)",
    "workload_p50": "median over responders of their maximum tyre workload [-]",
    "workload_p95": "95th percentile (linear interpolation) over responders of their maximum "
    "tyre workload [-]",
    "workload_max": "largest tyre workload of any responder [-]",
    "odca_max": "largest ODCA of any run (monitoring of equipped vehicles and event "
    "participants) [m/s^2]",
    "laca_max": "largest chosen |LACA| of any responder of any run [m/s^2]",
    "ttc_p5": "median over runs (mean of the middle two for an even count) of the run's 5th "
    "percentile of the monitored pairs' time to collision [s], to its 0.05 s bin's lower edge; "
    "a pair not closing within 10 s counts as 10 s or more, so 10 means 95 % or more of the "
    "pairs were not closing within 10 s; inf (null in JSON) when no pair was monitored",
    "collision_rate_change": "relative change of collision_rate against the penetration-0 group "
    "of the same scenario, variant and mu: rate / rate0 - 1 [-]; 0 in that group itself; nan "
    "without such a group or when rate0 is 0",
    "collision_rate_change_ci_low": "lower bound of the 95 % Katz log interval of rate / rate0, "
    "minus 1, on min(collisions, hazards) of hazards of both groups [-]; nan when either group "
    "has no collision or there is no baseline; 0 in the baseline group",
    "collision_rate_change_ci_high": "upper bound of that Katz interval, minus 1 [-]",
}
"""Every output column of `campaign_statistics`, in order, with its meaning and unit."""

_INT_COLUMNS = (
    "runs",
    "hazards",
    "responders",
    "collisions",
    "collisions_rear_end",
    "collisions_side_swipe",
    "collisions_secondary",
)

FloatArray = npt.NDArray[np.float64]


# ---------------------------------------------------------------------------------- intervals
def _check_confidence(confidence: float) -> None:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")


def wilson_interval(
    k: npt.ArrayLike, n: npt.ArrayLike, confidence: float = 0.95
) -> tuple[Any, Any]:
    """Wilson score interval of a binomial proportion k / n (statsmodels), vectorised.

    ``k`` and ``n`` broadcast against each other; scalars give a pair of floats, arrays a pair of
    arrays. ``n == 0`` gives (nan, nan). The bounds always bracket k / n (they are widened by at
    most a rounding error to do so). ValueError unless 0 <= k <= n.
    """
    _check_confidence(confidence)
    scalar = np.ndim(k) == 0 and np.ndim(n) == 0
    k_a, n_a = np.broadcast_arrays(np.asarray(k, dtype=float), np.asarray(n, dtype=float))
    if np.any(k_a < 0) or np.any(k_a > n_a):
        raise ValueError("wilson_interval needs 0 <= k <= n")
    low = np.full(k_a.shape, np.nan)
    high = np.full(k_a.shape, np.nan)
    ok = n_a > 0
    if np.any(ok):
        kk, nn = k_a[ok], n_a[ok]
        lo, hi = proportion_confint(kk, nn, alpha=1.0 - confidence, method="wilson")
        p = kk / nn
        low[ok] = np.minimum(np.asarray(lo, dtype=float), p)
        high[ok] = np.maximum(np.asarray(hi, dtype=float), p)
    if scalar:
        return float(low), float(high)
    return low, high


def katz_ratio_interval(
    k1: npt.ArrayLike,
    n1: npt.ArrayLike,
    k0: npt.ArrayLike,
    n0: npt.ArrayLike,
    confidence: float = 0.95,
) -> tuple[FloatArray, FloatArray]:
    """Katz log interval of the ratio (k1 / n1) / (k0 / n0) of two proportions (statsmodels).

    Vectorised; nan where any of k1, k0 is 0 or n1, n0 is 0 (the log interval is undefined).
    """
    _check_confidence(confidence)
    arrs = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (k1, n1, k0, n0)))
    a1, b1, a0, b0 = (np.atleast_1d(x) for x in arrs)
    low = np.full(a1.shape, np.nan)
    high = np.full(a1.shape, np.nan)
    ok = (a1 > 0) & (a0 > 0) & (b1 > 0) & (b0 > 0)
    if np.any(ok):
        lo, hi = confint_proportions_2indep(
            a1[ok], b1[ok], a0[ok], b0[ok], compare="ratio", method="log", alpha=1 - confidence
        )
        low[ok] = lo
        high[ok] = hi
    return low, high


# --------------------------------------------------------------------------------- statistics
def _empty() -> pd.DataFrame:
    cols: dict[str, pd.Series] = {}
    for c in COLUMNS:
        if c in ("scenario", "variant"):
            cols[c] = pd.Series(dtype=str)
        elif c in _INT_COLUMNS:
            cols[c] = pd.Series(dtype="int64")
        else:
            cols[c] = pd.Series(dtype="float64")
    return pd.DataFrame(cols)


def _require(df: pd.DataFrame, cols: tuple[str, ...], what: str) -> None:
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise ValueError(f"{what} lacks the column(s) {', '.join(missing)}")


def _ratio(num: pd.Series, den: pd.Series) -> pd.Series:
    """num / den, nan where den is 0."""
    den_f = den.astype(float)
    return num.astype(float).div(den_f.where(den_f != 0))


def _event_stats(events: pd.DataFrame) -> pd.DataFrame:
    """Per group: sample-weighted means and quantiles / maxima of the per-responder maxima."""
    e = pd.DataFrame({k: events[k] for k in GROUP_KEYS})
    samples = pd.to_numeric(events["samples"], errors="coerce").astype(float)
    e["samples"] = samples
    for name in ("utilisation_mean", "workload_mean", "conflict_share"):
        e[f"_w_{name}"] = pd.to_numeric(events[name], errors="coerce").astype(float) * samples
    for name in ("utilisation_max", "workload_max"):
        e[name] = pd.to_numeric(events[name], errors="coerce").astype(float)
    g = e.groupby(list(GROUP_KEYS), sort=True, dropna=False)
    sums = g[["samples", "_w_utilisation_mean", "_w_workload_mean", "_w_conflict_share"]].sum()
    out = pd.DataFrame(index=sums.index)
    out["conflict_share"] = _ratio(sums["_w_conflict_share"], sums["samples"])
    out["utilisation_mean"] = _ratio(sums["_w_utilisation_mean"], sums["samples"])
    out["workload_mean"] = _ratio(sums["_w_workload_mean"], sums["samples"])
    for name in ("utilisation", "workload"):
        col = g[f"{name}_max"]
        out[f"{name}_p50"] = col.quantile(0.5)
        out[f"{name}_p95"] = col.quantile(0.95)
        out[f"{name}_max"] = col.max()
    return out


def _canonical(frame: pd.DataFrame) -> pd.DataFrame:
    """The rows sorted by every column that identifies them (stable, content-based)."""
    keys = [c for c in (*GROUP_KEYS, "seed", "key", "pattern", "event_id", "rank", "responder")
            if c in frame.columns]  # fmt: skip
    return frame.sort_values(keys, kind="mergesort").reset_index(drop=True) if keys else frame


def campaign_statistics(
    runs: pd.DataFrame, events: pd.DataFrame, *, confidence: float = 0.95
) -> pd.DataFrame:
    """One row per `GROUP_KEYS` group of ``runs``, sorted by them, with the `COLUMNS`.

    ``runs`` needs `RUN_COLUMNS`, ``events`` `EVENT_COLUMNS` (an empty ``events`` frame may have
    no columns: the event-based columns are then nan). Groups come from ``runs``; events of a
    group without runs are ignored. ``confidence`` applies to both intervals (default 0.95, as
    documented in `COLUMNS`). Empty ``runs`` gives an empty frame with the columns.
    """
    _check_confidence(confidence)
    if len(runs) == 0:
        return _empty()
    _require(runs, RUN_COLUMNS, "runs")
    have_events = len(events) > 0
    if have_events:
        _require(events, EVENT_COLUMNS, "events")
    # Floating-point sums depend on order: put rows in a canonical order first, so the result
    # does not depend on the order in which runs happened to finish (any executor, restarts).
    runs = _canonical(runs)
    if have_events:
        events = _canonical(events)

    r = runs[list(RUN_COLUMNS)].copy()
    for c in RUN_COLUMNS:
        if c not in GROUP_KEYS:
            r[c] = pd.to_numeric(r[c], errors="coerce")
    g = r.groupby(list(GROUP_KEYS), sort=True, dropna=False)
    out = g.agg(
        runs=("seed", "size"),
        vehicle_km=("vehicle_km", "sum"),
        hazards=("hazards", "sum"),
        responders=("responders", "sum"),
        collisions=("collisions", "sum"),
        collisions_rear_end=("collisions_rear_end", "sum"),
        collisions_side_swipe=("collisions_side_swipe", "sum"),
        collisions_secondary=("collisions_secondary", "sum"),
        auto_activations=("auto_activations", "sum"),
        guidance_activations=("guidance_activations", "sum"),
        odca_max=("odca_max", "max"),
        laca_max=("laca_max", "max"),
        ttc_p5=("ttc_p5_s", "median"),
    )
    if have_events:
        out = out.join(_event_stats(events), how="left")
    out = out.reset_index()

    hazards = out["hazards"].astype(float)
    collisions = out["collisions"].astype(float)
    out["collision_rate"] = _ratio(collisions, hazards)
    k_capped = np.minimum(collisions.to_numpy(), hazards.to_numpy())
    low, high = wilson_interval(k_capped, hazards.to_numpy(), confidence)
    out["collision_rate_ci_low"] = low
    out["collision_rate_ci_high"] = high
    out["collisions_per_million_vkm"] = _ratio(collisions, out["vehicle_km"]) * 1e6
    out["auto_activations_per_hazard"] = _ratio(out["auto_activations"], hazards)
    out["guidance_activations_per_hazard"] = _ratio(out["guidance_activations"], hazards)

    # Relative change against the penetration-0 group of the same scenario, variant and mu.
    out["_k"] = k_capped
    out["_n"] = hazards
    base_keys = ["scenario", "variant", "mu"]
    base = out.loc[out["penetration_rate"] == 0, [*base_keys, "collision_rate", "_k", "_n"]]
    base = base.rename(columns={"collision_rate": "_rate0", "_k": "_k0", "_n": "_n0"})
    out = out.merge(base, on=base_keys, how="left")
    rate0 = out["_rate0"].astype(float)
    rate = out["collision_rate"].astype(float)
    out["collision_rate_change"] = (rate / rate0.where(rate0 > 0) - 1.0).where(rate.notna())
    lo, hi = katz_ratio_interval(
        out["_k"].to_numpy(float),
        out["_n"].to_numpy(float),
        out["_k0"].to_numpy(float),
        out["_n0"].to_numpy(float),
        confidence,
    )
    defined = out["collision_rate_change"].notna().to_numpy()
    out["collision_rate_change_ci_low"] = np.where(defined, lo - 1.0, np.nan)
    out["collision_rate_change_ci_high"] = np.where(defined, hi - 1.0, np.nan)
    is_base = (out["penetration_rate"] == 0).to_numpy() & defined
    out.loc[is_base, ["collision_rate_change_ci_low", "collision_rate_change_ci_high"]] = 0.0

    for c in COLUMNS:
        if c not in out.columns:
            out[c] = np.nan
    out = out[list(COLUMNS)].sort_values(list(GROUP_KEYS), kind="stable").reset_index(drop=True)
    for c in _INT_COLUMNS:
        if out[c].notna().all():
            out[c] = out[c].astype("int64")
    return out


# --------------------------------------------------------------------------------------- JSON
def _strict(v: Any) -> Any:
    """A value strict JSON can hold: non-finite floats and missing values become None."""
    if v is None or v is pd.NA or v is pd.NaT:
        return None
    if isinstance(v, Mapping):
        return {str(k): _strict(x) for k, x in v.items()}
    if isinstance(v, list | tuple | np.ndarray):
        return [_strict(x) for x in v]
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, pd.Timestamp):
        return v.isoformat()
    return v


def results_json(campaign: dict[str, Any], table: pd.DataFrame) -> dict[str, Any]:
    """A campaign's statistics as strict JSON (``json.dumps(..., allow_nan=False)`` works).

    ``{"campaign": {id, name, status, created_at, updated_at, counts, spec}, "columns":
    {column: documentation}, "rows": [{column: value}, ...]}``; non-finite floats and missing
    values are None. Keys of ``campaign`` other than these are passed on as well.
    """
    head = {k: campaign.get(k) for k in ("id", "name", "status", "created_at", "updated_at")}
    head.update({k: v for k, v in campaign.items() if k not in head})
    rows = [
        {str(c): _strict(v) for c, v in zip(table.columns, rec, strict=True)}
        for rec in table.itertuples(index=False, name=None)
    ]
    return {
        "campaign": _strict(head),
        "columns": {str(c): COLUMNS.get(str(c), "") for c in table.columns},
        "rows": rows,
    }
