"""Shared helpers: medians, free ports, the machine description, timing of subprocesses."""

from __future__ import annotations

import os
import platform
import statistics
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from service.topology import free_port
from service.versions import dist_version

ROOT = Path(__file__).resolve().parents[1]
__all__ = [
    "ROOT", "figure", "free_port", "load_average", "machine", "median", "paired_ratios",
    "run_process_env", "timed_run",
]  # fmt: skip


def median(values: Sequence[float]) -> float:
    return float(statistics.median(values)) if values else float("nan")


def figure(samples: Sequence[float], **extra: Any) -> dict[str, Any]:
    """A timed figure: the median of the samples, the samples themselves, and extras."""
    return {"median": median(samples), "samples": [round(float(s), 4) for s in samples], **extra}


def paired_ratios(samples: Sequence[float], floors: Sequence[float]) -> dict[str, Any]:
    """Each sample over the floor timed right before it: their median (``ratio``) and each
    quotient (``ratio_samples``)."""
    pairs = [w / f for w, f in zip(samples, floors, strict=True)]
    return {"ratio": median(pairs), "ratio_samples": [round(x, 3) for x in pairs]}


def run_process_env() -> dict[str, str]:
    """This process's environment with the memory allocator fleetsafe's run processes start
    with (`service.allocator`: mimalloc where installed, unless FLEETSAFE_ALLOCATOR says
    otherwise), for the benchmark's own run and client processes."""
    from service.allocator import preloaded

    return preloaded(dict(os.environ))


def timed_run(cmd: list[str], *, env: dict[str, str] | None = None, timeout_s: float) -> float:
    """Wall time [s] of a subprocess that must succeed."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout_s)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout)[-2000:]
        raise RuntimeError(f"{cmd[0]} failed with exit code {proc.returncode}: {tail}")
    return wall


def machine() -> dict[str, Any]:
    """CPU model, core count, load average and software versions of this machine."""
    model = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = list(os.getloadavg())
    except OSError:
        load = []
    return {
        "cpu_model": model,
        "cores": os.cpu_count(),
        "load_average_at_start": [round(x, 2) for x in load],
        "python": platform.python_version(),
        "numpy": dist_version("numpy"),
        "numba": dist_version("numba"),
        "polars": dist_version("polars"),
        "sumo": dist_version("eclipse-sumo"),
        "eclipse_zenoh": dist_version("eclipse-zenoh"),
        "run_allocator": _run_allocator(),
        "platform": platform.platform(),
    }


def load_average() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []


def _run_allocator() -> str:
    """The allocator of the run processes (and of the benchmark's runs and clients)."""
    from service.allocator import library

    return "mimalloc" if library() else "system"
