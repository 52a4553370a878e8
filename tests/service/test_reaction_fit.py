"""The reaction-time fit's likelihood, on outcome grids made up for the purpose, and the
command's refusals of bad arguments (no SUMO)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from service.studies.calibration import OutcomeGrid, crash_probabilities, fit_reaction_times

EDGES_S = np.round(np.arange(6, 33) * 0.1, 10)  # cells (0.6, 0.7] ... (3.1, 3.2]


def threshold_grid(thresholds_s: dict[str, np.ndarray]) -> OutcomeGrid:
    """Each driver crashes in every cell above their threshold (a cell edge)."""
    upper = EDGES_S[1:]
    crashed = {name: upper[None, :] > t[:, None] + 1e-9 for name, t in thresholds_s.items()}
    return OutcomeGrid(EDGES_S, crashed, 0.1, len(next(iter(thresholds_s.values()))), 1)


def test_a_sharp_threshold_gives_the_log_normal_tail_beyond_it():
    grid = threshold_grid({"A": np.full(10, 1.7), "B": np.full(10, 1.2)})
    p = crash_probabilities(grid, 1.5, 0.2, 0.9)
    # A is trial 0, B trial 1: rt * 0.9 > 1.2 for B.
    assert p["A"] == pytest.approx(stats.norm.sf((np.log(1.7) - np.log(1.5)) / 0.2))
    assert p["B"] == pytest.approx(stats.norm.sf((np.log(1.2) - np.log(1.5 * 0.9)) / 0.2))


def test_a_driver_who_always_or_never_crashes_counts_fully():
    grid = OutcomeGrid(
        EDGES_S,
        {"A": np.ones((1, len(EDGES_S) - 1), dtype=bool), "B": np.zeros((1, 26), dtype=bool)},
    )
    p = crash_probabilities(grid, 1.5, 0.3, 1.0)
    assert p["A"] == pytest.approx(1.0)
    assert p["B"] == 0.0


def test_the_fit_recovers_the_population_that_made_the_counts():
    rng = np.random.default_rng(3)
    # Four patterns with drivers whose thresholds scatter over a few cells.
    thresholds = {
        name: rng.choice(np.array(base) + np.array([0.0, 0.1, -0.1]), size=300)
        for name, base in (("P1", 1.7), ("P2", 2.1), ("P3", 1.3), ("P4", 1.3))
    }
    grid = threshold_grid(thresholds)
    truth = (1.7, 0.2, 0.9)
    n = 1_000_000
    counts = {k: round(v * n) for k, v in crash_probabilities(grid, *truth).items()}
    fit = fit_reaction_times(grid, counts, n)
    assert fit.median_s == pytest.approx(truth[0], abs=0.005)
    assert fit.log_sd == pytest.approx(truth[1], abs=0.005)
    assert fit.practice_factor == pytest.approx(truth[2], abs=0.003)
    assert fit.deviance < 0.1
    for name, c in counts.items():
        assert fit.predicted[name] * n == pytest.approx(c, rel=0.01)


def test_counts_of_other_patterns_than_the_grids_are_refused():
    grid = threshold_grid({"P1": np.full(3, 1.7)})
    with pytest.raises(ValueError, match="they must match"):
        fit_reaction_times(grid, {"P9": 3}, 24)


def test_without_sequential_trials_no_pattern_gets_the_practice_factor():
    sequential = threshold_grid({"A": np.full(10, 1.7), "B": np.full(10, 1.7)})
    first_each = OutcomeGrid(sequential.edges_s, sequential.crashed, 0.1, 10, 1, False)
    # The second trial's faster reactions crash less; without trials both are first ones.
    p = crash_probabilities(sequential, 1.5, 0.2, 0.8)
    assert p["B"] < p["A"]
    p = crash_probabilities(first_each, 1.5, 0.2, 0.8)
    assert p["A"] == p["B"]


def fit_drivers(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "service.cli", "paper", "fit-drivers", *args],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--drivers", "0"], "--drivers must be in [1, 1000]"),
        (["--check", "-1"], "--check must be in [0, 1000]"),
        (["--step", "2"], "--step must be in [0.01, 1]"),
        (["--seed", str(2**31 - 1)], "--seed must be in [0, 2147483646]"),
        (["--workers", "0"], "--workers must be in [1, 256]"),
    ],
)
def test_bad_fit_arguments_are_refused_before_sumo_starts(args, message):
    proc = fit_drivers(*args)
    assert proc.returncode == 2
    assert message in proc.stderr
