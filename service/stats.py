"""Campaign statistics: one row per (scenario, variant, mu, penetration rate) group of runs.

Inputs are the store's tables (`service.store.Store.campaign_run_table` and
``campaign_event_table``): one row per finished run and one row per hazard responder. The output
columns and their units are documented in `COLUMNS` (that dict is the reference).

Intervals come from statsmodels rather than hand-rolled formulas. The collision rate is
collisions per hazard, and a hazard can end in more than one collision (secondary ones), so the
rate can exceed 1: it is treated as a Poisson rate, the collisions a Poisson count with the
hazards as exposure (`poisson_rate_interval`, `rate_ratio_interval`):

- ``collision_rate_ci_low/high``: exact (Garwood, chi-square based) interval of the count
  (``confint_poisson(method="exact-c")``) divided by the hazards. It always contains the rate.
- ``collision_rate_change_ci_low/high``: interval of the rate ratio rate / rate0 against the
  penetration-0 group of the same scenario, variant and mu, minus 1: the log-rate-ratio (Wald)
  interval, var(log ratio) = 1/k + 1/k0 (``confint_poisson_2indep(method="wald-log")``), centred
  on the point estimate ``collision_rate_change``; when the group has no collision (k = 0, the
  log is undefined) the exact conditional interval instead: k of k + k0 is binomial given the
  sum, its Clopper-Pearson interval (``proportion_confint(method="beta")``) turned into a ratio,
  so the lower bound is -1, the point estimate. Undefined (nan) where the point estimate is
  (no penetration-0 group, or rate0 = 0).

Both treat hazards as independent, which they are not quite (hazards of one run share its
traffic); with many runs per group the difference is small. `collision_rate_columns` computes
these columns from a table's counts alone, so a stored table's intervals can be restated with
these methods (`fleetsafe regress` does so for its baseline).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
from statsmodels.stats.proportion import proportion_confint
from statsmodels.stats.rates import confint_poisson, confint_poisson_2indep

__all__ = [
    "COLUMNS",
    "EVENT_COLUMNS",
    "GROUP_KEYS",
    "RATE_COLUMNS",
    "RUN_COLUMNS",
    "campaign_statistics",
    "collision_rate_columns",
    "poisson_rate_interval",
    "rate_ratio_interval",
    "results_json",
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
    "collision_rate_ci_low": "lower bound of the 95 % exact Poisson (Garwood, chi-square) "
    "interval of the collision rate: of the collisions as a Poisson count with the hazards as "
    "exposure, divided by the hazards [1/event]; contains collision_rate (which can exceed 1: "
    "secondary collisions); nan without hazards",
    "collision_rate_ci_high": "upper bound of that exact Poisson interval [1/event]",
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
    "percentile of the monitored pairs' time to collision [s], each run's to its 0.05 s bin's "
    "lower edge; a pair not closing within 10 s counts as 10 s or more, so 10 means 95 % or "
    "more of the pairs were not closing within 10 s; a run that monitored no pair counts as "
    "inf, so the median is inf (null in JSON) when most runs (for an even count, either "
    "middle one) monitored none, as at penetration 0",
    "collision_rate_change": "relative change of collision_rate against the penetration-0 group "
    "of the same scenario, variant and mu: rate / rate0 - 1 [-]; 0 in that group itself; nan "
    "without such a group or when rate0 is 0",
    "collision_rate_change_ci_low": "lower bound of the 95 % interval of the Poisson rate ratio "
    "rate / rate0, minus 1 [-]: log-rate-ratio interval with var = 1/collisions + "
    "1/collisions0, or, when the group has no collision, the exact conditional interval "
    "(Clopper-Pearson of collisions of collisions + collisions0), whose lower bound is -1; nan "
    "where collision_rate_change is; 0 in the baseline group",
    "collision_rate_change_ci_high": "upper bound of that rate-ratio interval, minus 1 [-]",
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


def poisson_rate_interval(
    k: npt.ArrayLike, exposure: npt.ArrayLike, confidence: float = 0.95
) -> tuple[Any, Any]:
    """Exact (Garwood) interval of a Poisson rate k / exposure (statsmodels), vectorised.

    ``confint_poisson(method="exact-c")``: chi-square quantiles of the count, divided by the
    exposure; the lower bound is 0 for k = 0. ``k`` and ``exposure`` broadcast; scalars give a
    pair of floats, arrays a pair of arrays. An exposure of 0 (or a nan) gives (nan, nan).
    ValueError for a negative count or exposure.
    """
    _check_confidence(confidence)
    scalar = np.ndim(k) == 0 and np.ndim(exposure) == 0
    k_a, n_a = np.broadcast_arrays(np.asarray(k, dtype=float), np.asarray(exposure, dtype=float))
    if np.any(k_a < 0) or np.any(n_a < 0):
        raise ValueError("poisson_rate_interval needs k >= 0 and exposure >= 0")
    low = np.full(k_a.shape, np.nan)
    high = np.full(k_a.shape, np.nan)
    ok = (n_a > 0) & np.isfinite(k_a) & np.isfinite(n_a)
    if np.any(ok):
        lo, hi = confint_poisson(k_a[ok], n_a[ok], method="exact-c", alpha=1.0 - confidence)
        low[ok] = lo
        high[ok] = hi
    if scalar:
        return float(low[()]), float(high[()])
    return low, high


def rate_ratio_interval(
    k1: npt.ArrayLike,
    n1: npt.ArrayLike,
    k0: npt.ArrayLike,
    n0: npt.ArrayLike,
    confidence: float = 0.95,
) -> tuple[FloatArray, FloatArray]:
    """Interval of the ratio (k1 / n1) / (k0 / n0) of two Poisson rates (statsmodels).

    Both counts positive: the log-rate-ratio (Wald) interval, var(log ratio) = 1/k1 + 1/k0
    (``confint_poisson_2indep(method="wald-log")``), which is centred on the point estimate.
    One count 0: the exact conditional interval: given k1 + k0, k1 is binomial with
    p = n1 R / (n1 R + n0), so the Clopper-Pearson interval of k1 of k1 + k0
    (``proportion_confint(method="beta")``) maps to R = p / (1 - p) * n0 / n1: [0, finite] for
    k1 = 0, [finite, inf] for k0 = 0. Vectorised; nan where both counts are 0 or an exposure is
    0 (or any input is nan).
    """
    _check_confidence(confidence)
    alpha = 1.0 - confidence
    arrs = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (k1, n1, k0, n0)))
    a1, b1, a0, b0 = (np.atleast_1d(x) for x in arrs)
    low = np.full(a1.shape, np.nan)
    high = np.full(a1.shape, np.nan)
    valid = np.isfinite(a1) & np.isfinite(a0) & (b1 > 0) & (b0 > 0)
    both = valid & (a1 > 0) & (a0 > 0)
    if np.any(both):
        lo, hi = confint_poisson_2indep(
            a1[both], b1[both], a0[both], b0[both], method="wald-log", compare="ratio", alpha=alpha
        )
        low[both] = lo
        high[both] = hi
    one = valid & ((a1 > 0) != (a0 > 0))
    if np.any(one):
        lo_p, hi_p = proportion_confint(a1[one], a1[one] + a0[one], alpha=alpha, method="beta")
        scale = b0[one] / b1[one]
        with np.errstate(divide="ignore"):
            low[one] = np.asarray(lo_p, dtype=float) / (1.0 - np.asarray(lo_p, dtype=float))
            high[one] = np.asarray(hi_p, dtype=float) / (1.0 - np.asarray(hi_p, dtype=float))
        low[one] *= scale
        high[one] *= scale
    return low, high


RATE_COLUMNS = (
    "collision_rate",
    "collision_rate_ci_low",
    "collision_rate_ci_high",
    "collision_rate_change",
    "collision_rate_change_ci_low",
    "collision_rate_change_ci_high",
)
"""The columns `collision_rate_columns` computes from a table's counts."""


def collision_rate_columns(groups: pd.DataFrame, confidence: float = 0.95) -> pd.DataFrame:
    """The `RATE_COLUMNS` of a statistics table, from its `GROUP_KEYS`, hazards and collisions.

    One row per row of ``groups`` (same index). ``campaign_statistics`` uses it, and it
    restates a stored table's collision-rate columns with the current methods (only counts are
    read, so the result depends on nothing else).
    """
    _check_confidence(confidence)
    _require(groups, (*GROUP_KEYS, "hazards", "collisions"), "groups")
    hazards = pd.to_numeric(groups["hazards"], errors="coerce").astype(float)
    collisions = pd.to_numeric(groups["collisions"], errors="coerce").astype(float)
    out = pd.DataFrame(index=groups.index)
    out["collision_rate"] = _ratio(collisions, hazards)
    low, high = poisson_rate_interval(collisions.to_numpy(), hazards.to_numpy(), confidence)
    out["collision_rate_ci_low"] = low
    out["collision_rate_ci_high"] = high

    # Relative change against the penetration-0 group of the same scenario, variant and mu.
    base_keys = ["scenario", "variant", "mu"]
    frame = pd.DataFrame({k: groups[k].to_numpy() for k in base_keys})
    frame["_p"] = pd.to_numeric(groups["penetration_rate"], errors="coerce").to_numpy(float)
    frame["_k"] = collisions.to_numpy()
    frame["_n"] = hazards.to_numpy()
    frame["_rate"] = out["collision_rate"].to_numpy()
    base = frame.loc[frame["_p"] == 0, [*base_keys, "_rate", "_k", "_n"]]
    base = base.drop_duplicates(subset=base_keys, keep="first")
    base = base.rename(columns={"_rate": "_rate0", "_k": "_k0", "_n": "_n0"})
    merged = frame.merge(base, on=base_keys, how="left")  # keeps the left rows' order
    rate0 = merged["_rate0"].astype(float)
    rate = merged["_rate"].astype(float)
    change = (rate / rate0.where(rate0 > 0) - 1.0).where(rate.notna())
    lo, hi = rate_ratio_interval(
        merged["_k"].to_numpy(float),
        merged["_n"].to_numpy(float),
        merged["_k0"].to_numpy(float),
        merged["_n0"].to_numpy(float),
        confidence,
    )
    defined = change.notna().to_numpy()
    ch_lo = np.where(defined, lo - 1.0, np.nan)
    ch_hi = np.where(defined, hi - 1.0, np.nan)
    is_base = (merged["_p"] == 0).to_numpy() & defined
    ch_lo[is_base] = 0.0
    ch_hi[is_base] = 0.0
    out["collision_rate_change"] = change.to_numpy()
    out["collision_rate_change_ci_low"] = ch_lo
    out["collision_rate_change_ci_high"] = ch_hi
    return out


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
    means = ("utilisation_mean", "workload_mean", "conflict_share")
    for name in means:
        value = pd.to_numeric(events[name], errors="coerce").astype(float)
        e[f"_w_{name}"] = value * samples
        # Each mean over the samples of the events that have it (a NaN is no value: its
        # samples must not count in the denominator).
        e[f"_n_{name}"] = samples.where(value.notna(), 0.0)
    for name in ("utilisation_max", "workload_max"):
        e[name] = pd.to_numeric(events[name], errors="coerce").astype(float)
    g = e.groupby(list(GROUP_KEYS), sort=True, dropna=False)
    sums = g[[*(f"_w_{n}" for n in means), *(f"_n_{n}" for n in means)]].sum()
    out = pd.DataFrame(index=sums.index)
    for name in ("conflict_share", "utilisation_mean", "workload_mean"):
        out[name] = _ratio(sums[f"_w_{name}"], sums[f"_n_{name}"])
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
    documented in `COLUMNS`; see `collision_rate_columns`). Empty ``runs`` gives an empty frame
    with the columns.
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
    rates = collision_rate_columns(out, confidence)
    for c in RATE_COLUMNS:
        out[c] = rates[c]
    out["collisions_per_million_vkm"] = _ratio(collisions, out["vehicle_km"]) * 1e6
    out["auto_activations_per_hazard"] = _ratio(out["auto_activations"], hazards)
    out["guidance_activations_per_hazard"] = _ratio(out["guidance_activations"], hazards)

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
