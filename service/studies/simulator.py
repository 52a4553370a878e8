"""The report's driving-simulator studies, run in SUMO for every condition.

Study 1 (`paper-ds1`): patterns P1..P4, without the system (``off``) and with automatic
avoidance (``auto``), every driver equipped. Study 2 (`paper-ds2`): mu 0.6 and 0.8, without the
system, system A (``auto``) and system B (``guided``). The same seed gives the same drivers in
every condition, so conditions are compared on paired samples, as in the report.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from service.assist_config import run_config_overrides
from service.scenario import Scenario, load_scenario, with_overrides
from service.traffic import RunConfig, RunResult, run

ROW_KEYS = (
    "variant",
    "drivers",
    "collisions",
    "auto_activations",
    "guidance_activations",
    "decel_max_mean",
    "lat_accel_max_mean",
    "utilisation_max_mean",
    "utilisation_mean_mean",
    "odca_max_mean",
    "laca_max_mean",
)


def condition_row(result: RunResult) -> dict[str, Any]:
    """One table row: counts, and means over drivers of each driver's max or mean."""
    ev = result.events
    n = len(ev)

    def mean(col: str) -> float:
        return float(ev[col].mean()) if n else float("nan")

    return {
        "variant": result.summary["variant"],
        "drivers": n,
        "collisions": int(ev["collision"].sum()) if n else 0,
        "auto_activations": int((ev["auto_activations"] > 0).sum()) if n else 0,
        "guidance_activations": int((ev["guidance_activations"] > 0).sum()) if n else 0,
        "decel_max_mean": mean("decel_max_mps2"),
        "lat_accel_max_mean": mean("lat_accel_max_mps2"),
        "utilisation_max_mean": mean("utilisation_max"),
        "utilisation_mean_mean": mean("utilisation_mean"),
        "odca_max_mean": mean("odca_max_mps2"),
        "laca_max_mean": mean("laca_max_mps2"),
    }


def _scenario(
    name: str,
    drivers: int | None,
    step_length_s: float | None,
    population: Mapping[str, float] | None = None,
) -> Scenario:
    return with_overrides(
        load_scenario(name), drivers=drivers, step_length_s=step_length_s, population=population
    )


def study1(
    *,
    drivers: int | None = None,
    seed: int = 1,
    step_length_s: float | None = None,
    variants: tuple[str, ...] = ("off", "auto"),
    on_run: Callable[[str], None] | None = None,
    population: Mapping[str, float] | None = None,
) -> list[dict[str, Any]]:
    """Rows per pattern and variant (keys: pattern + ROW_KEYS).

    ``population`` overrides fields of the scenario's driver population
    (`assist.driver.DriverPopulation`), e.g. a fitted reaction time.
    """
    s = _scenario("paper-ds1", drivers, step_length_s, population)
    assert s.pair_study is not None
    rows = []
    for variant in variants:
        for pattern in s.pair_study.patterns:
            if on_run:
                on_run(f"study 1 {pattern.name} {variant}")
            cfg = RunConfig(
                scenario=s,
                penetration_rate=1.0,
                mu=s.defaults.mu,
                variant=variant,
                seed=seed,
                pattern=pattern,
                **run_config_overrides(),  # FLEETSAFE_ASSIST_* of this process
            )
            rows.append({"pattern": pattern.name, **condition_row(run(cfg))})
    return rows


def study2(
    *,
    drivers: int | None = None,
    seed: int = 1,
    step_length_s: float | None = None,
    variants: tuple[str, ...] = ("off", "auto", "guided"),
    on_run: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """Rows per mu and variant (keys: mu + ROW_KEYS)."""
    s = _scenario("paper-ds2", drivers, step_length_s)
    assert s.pair_study is not None
    rows = []
    for pattern in s.pair_study.patterns:
        mu = pattern.mu if pattern.mu is not None else s.defaults.mu
        for variant in variants:
            if on_run:
                on_run(f"study 2 mu {mu:g} {variant}")
            cfg = RunConfig(
                scenario=s,
                penetration_rate=1.0,
                mu=mu,
                variant=variant,
                seed=seed,
                pattern=pattern,
                **run_config_overrides(),  # FLEETSAFE_ASSIST_* of this process
            )
            rows.append({"mu": mu, **condition_row(run(cfg))})
    return rows
