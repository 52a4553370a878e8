"""The driver model's reaction-time fit to study 1, run in SUMO through the CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from assist.driver import DriverPopulation
from service.studies.calibration import outcome_grid

pytestmark = [pytest.mark.sumo, pytest.mark.slow]


def fit_drivers(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "service.cli", "paper", "fit-drivers", *args],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip


def test_the_shipped_reaction_times_are_what_the_fit_gives_and_predict_study1():
    """The population's defaults were fitted with 240 drivers; 48 other ones (seed 2) give
    the same fit within the spread of a 48-driver sample of the other traits, and study 1 run
    with the fit, on other drivers again, lands inside the 99 % binomial range of the fit."""
    proc = fit_drivers("--drivers", "48", "--seed", "2", "--check", "96", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    pop = DriverPopulation()
    assert out["step_length_s"] == 0.1 and out["drivers"] == 48
    assert out["reaction_time_median_s"] == pytest.approx(pop.reaction_time_median_s, abs=0.03)
    assert out["reaction_time_log_sd"] == pytest.approx(pop.reaction_time_log_sd, abs=0.03)
    assert out["practice_factor_per_trial"] == pytest.approx(
        pop.practice_factor_per_trial, abs=0.02
    )
    for row in out["patterns"]:
        # Three parameters describe the four counts: each fitted count inside the 99 %
        # binomial range of the report's ...
        lo, hi = stats.binom.interval(0.99, 24, max(row["report"], 0.5) / 24)
        assert lo <= row["fit"] <= hi, row
        # ... and study 1 with the fit lands inside the 99 % range of the fit's prediction.
        lo, hi = stats.binom.interval(0.99, 96, max(row["fit"], 0.2) / 24)
        assert lo <= row["check"] * 96 / 24 <= hi, row


def test_the_grid_is_the_same_run_in_worker_processes_as_in_one():
    """Each run of the grid is seeded alike wherever it runs: two worker processes give the
    table one process gives, every cell reported once (a coarse grid, one driver: 52 runs)."""
    seen: list[tuple[int, int]] = []
    one = outcome_grid(drivers=1, seed=2, step_length_s=0.2)
    two = outcome_grid(
        drivers=1, seed=2, step_length_s=0.2, workers=2, on_run=lambda d, t: seen.append((d, t))
    )
    assert list(two.crashed) == list(one.crashed) == ["P1", "P2", "P3", "P4"]
    for name, table in one.crashed.items():
        assert np.array_equal(two.crashed[name], table), name
    # the patterns differ (the test would see cells landing in the wrong pattern or column)
    assert len({table.tobytes() for table in one.crashed.values()}) > 1
    total = 4 * (len(one.edges_s) - 1)
    assert seen == [(d, total) for d in range(1, total + 1)]
    assert np.array_equal(two.edges_s, one.edges_s)
