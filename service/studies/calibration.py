"""Fit of the human driver model's reaction times to the report's study 1 (`paper-ds1`).

Study 1's drivers met four braking leaders (P1..P4, in that order) without any system, and the
report gives how many of 24 crashed in each: 10, 1, 19 and 13. The model's drivers react a
log-normal reaction time rt after the leader's brake lights come on (median m, log-sd s),
shortened by a practice factor f per earlier trial (expectancy); the rest of a driver (brake
level, whether and how they also steer) is drawn from the population as in any run.

A driver's response starts at the first control step at or after stimulus + rt, so in a run
with step dt every rt in one cell ((j - 1) dt, j dt] of the step grid acts the same. The fit
uses that:

1. `outcome_grid`: study 1 run in SUMO through the whole model with every driver given the
   same reaction time, the middle of each cell in turn (the other traits are the population's,
   drawn from the same seeded stream in every run, so each driver is the same driver in every
   run): a table per pattern of which driver crashes in which cell;
2. `fit_reaction_times`: the (m, s, f) that make the report's counts most likely, with each
   pattern's collision probability the mean over the drivers of the probability mass, under
   the log-normal of rt f^trial, of the cells in which that driver crashes (the product of the
   four binomial likelihoods; three parameters, four counts. The counts share their drivers,
   so this is a composite likelihood: the point estimate stands, its deviance is descriptive).

Nothing but study 1's counts without the system enters the fit; what the system does is not
looked at. ``fleetsafe paper fit-drivers`` runs it and prints the fit and each pattern's
predicted count.
"""

from __future__ import annotations

import functools
import math
import multiprocessing
from collections.abc import Callable, Mapping
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, stats

from service.scenario import Scenario, load_scenario, with_overrides
from service.traffic import RunConfig, run

REPORT_STUDY1_COLLISIONS: dict[str, int] = {"P1": 10, "P2": 1, "P3": 19, "P4": 13}
"""Collisions of the report's study 1 without the system, of ``REPORT_STUDY1_DRIVERS``."""
REPORT_STUDY1_DRIVERS = 24

RT_GRID_LOW_S = 0.6
"""Reaction times below this act as this one does in the grid [s] (`outcome_grid` checks that
no driver of any pattern crashes at it)."""
RT_GRID_HIGH_S = 3.2
"""Reaction times above this act as this one does in the grid [s] (`outcome_grid` checks that
most drivers of every pattern crash at it; a driver who survives it is taken to survive any
longer reaction time)."""


class CalibrationError(RuntimeError):
    """The model did not give what the fit needs (the grid does not cover its range, or a run
    lost drivers): a finding about the model, not bad input."""


@dataclass(frozen=True)
class OutcomeGrid:
    """Which driver crashes in which reaction-time cell, per pattern of study 1."""

    edges_s: np.ndarray
    """Cell boundaries [s], shape (cells + 1,): cell j is (edges[j], edges[j+1]]; the first
    cell reaches down to 0 and the last up to infinity."""
    crashed: dict[str, np.ndarray] = field(default_factory=dict)
    """Pattern -> bool array (drivers, cells), in study 1's trial order."""
    step_length_s: float = 0.1
    drivers: int = 0
    seed: int = 1
    sequential_trials: bool = True
    """The patterns are successive trials of the same drivers (the practice factor applies
    once per earlier pattern); False: every pattern is a first encounter."""


def _same_reaction_time(base: Scenario, reaction_time_s: float) -> Scenario:
    """*base* with every driver reacting after exactly ``reaction_time_s`` in every trial; the
    other traits as the population's."""
    return with_overrides(
        base,
        population={
            "reaction_time_median_s": reaction_time_s,
            "reaction_time_log_sd": 0.0,
            "reaction_time_min_s": 0.0,
            "practice_factor_per_trial": 1.0,
        },
    )


MAX_WORKERS = 256
"""Most processes `outcome_grid` runs study 1 in at once (as for a campaign's local workers)."""


def _study1_base(drivers: int, step_length_s: float | None) -> Scenario:
    return with_overrides(load_scenario("paper-ds1"), drivers=drivers, step_length_s=step_length_s)


def _crashed(base: Scenario, reaction_time_s: float, pattern_name: str, seed: int) -> np.ndarray:
    """Which driver of *base*'s study 1 crashes in ``pattern_name`` with every driver reacting
    after ``reaction_time_s`` (bool, one per driver, in the order of their events)."""
    s = _same_reaction_time(base, reaction_time_s)
    assert s.pair_study is not None
    pattern = next(p for p in s.pair_study.patterns if p.name == pattern_name)
    cfg = RunConfig(
        scenario=s, penetration_rate=1.0, mu=s.defaults.mu, variant="off", seed=seed,
        pattern=pattern,
    )  # fmt: skip
    ev = run(cfg).events.sort_values("event_id")
    drivers = s.pair_study.drivers
    if len(ev) != drivers:
        raise CalibrationError(
            f"pattern {pattern.name}: {len(ev)} events, not one per driver ({drivers})"
        )
    return ev["collision"].to_numpy(dtype=bool)


@functools.lru_cache(maxsize=4)
def _cached_base(drivers: int, step_length_s: float | None) -> Scenario:
    return _study1_base(drivers, step_length_s)


def _crashed_in_worker(
    drivers: int, step_length_s: float | None, reaction_time_s: float, pattern_name: str, seed: int
) -> np.ndarray:
    """`_crashed` in a pool process (the scenario loaded once a process)."""
    return _crashed(_cached_base(drivers, step_length_s), reaction_time_s, pattern_name, seed)


def outcome_grid(
    *,
    drivers: int = 240,
    seed: int = 1,
    step_length_s: float | None = None,
    workers: int = 1,
    on_run: Callable[[int, int], None] | None = None,
) -> OutcomeGrid:
    """Run study 1 (no system) once per reaction-time cell of the step grid.

    ``workers`` > 1 runs that many at once, each in a process of its own (started fresh:
    SUMO holds one simulation a process); every run is seeded alike, so the grid is the same
    for any number of workers. ``on_run(done, total)`` is called after each run (progress).

    Raises:
        ValueError: if ``drivers`` is outside [1, 1000] or ``workers`` outside [1, MAX_WORKERS].
        CalibrationError: if a driver of a pattern crashes at the grid's lowest reaction time,
            or most survive its highest (the grid would not cover the fit's range), or a run
            has not one event per driver.
    """
    if not 1 <= drivers <= 1000:
        raise ValueError(f"drivers must be in [1, 1000], got {drivers!r}")
    if not 1 <= workers <= MAX_WORKERS:
        raise ValueError(f"workers must be in [1, {MAX_WORKERS}], got {workers!r}")
    base = _study1_base(drivers, step_length_s)
    assert base.pair_study is not None
    dt = base.step_length_s
    j_lo = math.floor(RT_GRID_LOW_S / dt + 1e-9)
    j_hi = math.ceil(RT_GRID_HIGH_S / dt - 1e-9)
    edges = np.arange(j_lo, j_hi + 1) * dt
    mids = edges[:-1] + 0.5 * dt  # the middle of each cell: clear of float ties at its ends
    patterns = base.pair_study.patterns
    crashed = {p.name: np.zeros((drivers, len(mids)), dtype=bool) for p in patterns}
    cells = [(j, float(rt), p.name) for j, rt in enumerate(mids) for p in patterns]
    total = len(cells)
    if workers == 1:
        for done, (j, rt, name) in enumerate(cells, start=1):
            crashed[name][:, j] = _crashed(base, rt, name, seed)
            if on_run:
                on_run(done, total)
    else:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(workers, total), mp_context=ctx) as pool:
            futures = {
                pool.submit(_crashed_in_worker, drivers, step_length_s, rt, name, seed): (j, name)
                for j, rt, name in cells
            }
            try:
                for done, fut in enumerate(as_completed(futures), start=1):
                    j, name = futures[fut]
                    crashed[name][:, j] = fut.result()
                    if on_run:
                        on_run(done, total)
            except BaseException:
                pool.shutdown(wait=True, cancel_futures=True)
                raise
    for name, table in crashed.items():
        if table[:, 0].any():
            raise CalibrationError(
                f"pattern {name}: {int(table[:, 0].sum())} collisions at a reaction time of "
                f"{mids[0]:.3f} s; lower RT_GRID_LOW_S"
            )
        if table[:, -1].mean() < 0.5:
            raise CalibrationError(
                f"pattern {name}: most drivers survive a reaction time of {mids[-1]:.3f} s; "
                "raise RT_GRID_HIGH_S"
            )
    return OutcomeGrid(edges, crashed, dt, drivers, seed, base.pair_study.sequential_trials)


@dataclass(frozen=True)
class ReactionTimeFit:
    """Maximum-likelihood reaction-time population for study 1's counts."""

    median_s: float
    """Median reaction time of a first encounter [s]."""
    log_sd: float
    """Standard deviation of log reaction time [-]."""
    practice_factor: float
    """Reaction-time multiplier per earlier trial [-]."""
    predicted: dict[str, float]
    """Collision probability of each pattern under the fit [-]."""
    deviance: float
    """Binomial deviance of the fit against the counts [-]: descriptive only. The four counts
    come from the same drivers (each keeps their reaction time over the trials), so it has no
    chi-square distribution to give a p-value."""


def crash_probabilities(
    grid: OutcomeGrid, median_s: float, log_sd: float, practice_factor: float
) -> dict[str, float]:
    """Each pattern's collision probability: the mean over drivers of the log-normal mass
    (of rt f^trial, trial = the pattern's position in study 1, 0 for every pattern when the
    trials are not sequential) of the cells they crash in."""
    out = {}
    inner = np.log(grid.edges_s[1:-1])
    for position, (name, table) in enumerate(grid.crashed.items()):
        trial = position if grid.sequential_trials else 0
        loc = math.log(median_s) + trial * math.log(practice_factor)
        cdf = stats.norm.cdf((inner - loc) / max(log_sd, 1e-9))
        mass = np.diff(np.concatenate(([0.0], cdf, [1.0])))
        out[name] = float((table.astype(np.float64) @ mass).mean())
    return out


def fit_reaction_times(
    grid: OutcomeGrid,
    counts: Mapping[str, int] = REPORT_STUDY1_COLLISIONS,
    drivers: int = REPORT_STUDY1_DRIVERS,
) -> ReactionTimeFit:
    """Median, log-sd and practice factor most likely to give ``counts`` of ``drivers``."""
    if set(grid.crashed) != set(counts):
        raise ValueError(
            f"the grid has patterns {sorted(grid.crashed)}, counts {sorted(counts)}: "
            "they must match"
        )
    k = np.array([counts[name] for name in grid.crashed], dtype=np.float64)
    n = float(drivers)

    def nll(x: np.ndarray) -> float:
        p = np.array(list(crash_probabilities(grid, *_unpack(x)).values()))
        p = np.clip(p, 1e-12, 1.0 - 1e-12)
        return float(-(k * np.log(p) + (n - k) * np.log1p(-p)).sum())

    best = None
    for start in ([math.log(1.5), math.log(0.2), 0.0], [math.log(1.2), math.log(0.4), -0.3]):
        res = optimize.minimize(
            nll, np.array(start), method="Nelder-Mead",
            options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 4000},
        )  # fmt: skip
        if best is None or res.fun < best.fun:
            best = res
    assert best is not None
    median_s, log_sd, factor = _unpack(best.x)
    predicted = crash_probabilities(grid, median_s, log_sd, factor)
    p_hat = np.clip(k / n, 1e-12, 1.0 - 1e-12)
    saturated = float(-(k * np.log(p_hat) + (n - k) * np.log1p(-p_hat)).sum())
    return ReactionTimeFit(
        median_s=median_s,
        log_sd=log_sd,
        practice_factor=factor,
        predicted=predicted,
        deviance=max(2.0 * (float(best.fun) - saturated), 0.0),
    )


def _unpack(x: np.ndarray) -> tuple[float, float, float]:
    """Optimiser coordinates -> (median [s], log-sd [-], practice factor in (0.5, 1.5))."""
    return float(math.exp(x[0])), float(math.exp(x[1])), float(1.0 + 0.5 * math.tanh(x[2]))
