"""A campaign of runs with 1 and with 2 local workers: throughput and parallel efficiency.

Each measurement is a real `fleetsafe campaign run SPEC.toml --workers N` (its own data folder,
one child process per run, the default telemetry on a free loopback port). Its serial parts
come from the store's run times: how long after the command's start its first run started
(the imports, the store, the Zenoh endpoint, the campaign's creation) and how long the command
ran after its last run ended (the statistics, the result files, the figure)."""

from __future__ import annotations

import os
import sys
import time
from datetime import datetime
from pathlib import Path
from statistics import median
from typing import Any

from bench.common import figure, free_port, timed_run
from bench.reference import MU, Reference
from service.store import Store


def _spec(ref: Reference, runs: int, path: Path) -> Path:
    s = ref.scenario
    path.write_text(
        "\n".join(
            [
                'name = "bench"',
                f'scenario = "{s.name}"',
                "penetration_rates = [0.25]",
                f"mu = [{MU}]",
                'variants = ["guided"]',
                f"seeds = {runs}",
                f"duration_s = {s.duration_s}",
                f"hazard_rate_per_veh_h = {s.hazard.rate_per_veh_h}",
                "",
            ]
        )
    )
    return path


def _serial_parts(data: Path, start_unix_s: float, wall_s: float) -> tuple[float, float]:
    """Seconds from the command's start to its first run's start, and from its last run's end
    to the command's end (the store's UTC times of the runs' last attempts)."""
    with Store(data) as store:
        (campaign,), _ = store.list_campaigns(limit=1)  # the command's own data folder
        runs, _ = store.list_runs(campaign["id"], status="done", limit=100_000)
    starts = [datetime.fromisoformat(r["started_at"]).timestamp() for r in runs]
    ends = [datetime.fromisoformat(r["finished_at"]).timestamp() for r in runs]
    return min(starts) - start_unix_s, start_unix_s + wall_s - max(ends)


def measure_campaign(ref: Reference, tmp: Path, runs: int, repeat: int) -> dict[str, Any]:
    spec = _spec(ref, runs, tmp / "bench-campaign.toml")
    times: dict[int, list[float]] = {1: [], 2: []}
    before: dict[int, list[float]] = {1: [], 2: []}
    after: dict[int, list[float]] = {1: [], 2: []}
    timeout = 120.0 + runs * (30.0 + 10.0 * ref.duration_s)
    for rep in range(repeat):
        # A round is the two campaigns back to back, in alternating order: this machine's
        # speed drifts within minutes, and a drift then slows either side alike.
        for workers in (1, 2) if rep % 2 == 0 else (2, 1):
            data = tmp / f"campaign-{workers}-{rep}"
            env = dict(
                os.environ,
                FLEETSAFE_ZENOH_CONNECT=f"tcp/127.0.0.1:{free_port()}",
                FLEETSAFE_DATA_DIR=str(data),
            )
            env.pop("FLEETSAFE_ZENOH_LISTEN", None)
            cmd = [sys.executable, "-m", "service.cli", "campaign", "run", str(spec),
                   "--workers", str(workers), "--data", str(data), "--out", str(data / "out"),
                   "--json"]  # fmt: skip
            t0 = time.time()
            times[workers].append(timed_run(cmd, env=env, timeout_s=timeout))
            first, last = _serial_parts(data, t0, times[workers][-1])
            before[workers].append(first)
            after[workers].append(last)
    one, two = figure(times[1]), figure(times[2])
    thr1 = runs / one["median"]
    thr2 = runs / two["median"]
    rounds = [a / b for a, b in zip(times[1], times[2], strict=True)]
    paired = median(rounds)
    return {
        "runs": runs,
        "workers_1_s": one,
        "workers_2_s": two,
        "throughput_1_runs_per_min": 60.0 * thr1,
        "throughput_2_runs_per_min": 60.0 * thr2,
        "speedup_2_over_1": paired,
        "speedup_samples": [round(x, 3) for x in rounds],
        "speedup_of_medians": thr2 / thr1,
        "parallel_efficiency": paired / 2.0,
        # The command's serial parts [s]: before its first run started, after its last ended.
        "before_first_run_s": {str(w): figure(before[w]) for w in (1, 2)},
        "after_last_run_s": {str(w): figure(after[w]) for w in (1, 2)},
    }
