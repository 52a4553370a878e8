"""`fleetsafe threat` throughput: read, compute and write of n random (ego, leader) pairs.

The files are in a temporary folder (the target's figure), and also in memory (/dev/shm, where
there is one): on a shared machine the disk's speed moves the write by seconds.

python -m bench.threat --rows 1000000
"""

from __future__ import annotations

import argparse
import contextlib
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from assist.threat import ThreatParams
from bench.common import figure
from service.threat_io import compute_pairs, read_pairs, with_outputs, write_atomic_csv


def random_pairs(n: int, seed: int = 0) -> pd.DataFrame:
    """n plausible (ego, leader) states in SPEC.md conventions."""
    rng = np.random.default_rng(seed)
    return pd.DataFrame(
        {
            "xr": -rng.uniform(0.5, 80.0, n),
            "yr": rng.uniform(-3.0, 3.0, n),
            "vf": rng.uniform(0.0, 35.0, n),
            "vp": rng.uniform(0.0, 35.0, n),
            "af": rng.uniform(-8.0, 2.0, n),
            "ap": rng.uniform(-8.0, 2.0, n),
            "vry": rng.normal(0.0, 0.5, n),
            "ary": rng.normal(0.0, 0.5, n),
            "apy": rng.normal(0.0, 0.3, n),
            "wf": rng.uniform(1.6, 2.0, n),
            "wp": rng.uniform(1.6, 2.5, n),
        }
    )


def measure_once(src: Path, dst: Path) -> dict[str, float]:
    """Phases of one `fleetsafe threat` on ``src`` [s]: what `service.threat_io.run_threat`
    does, timed per phase."""
    t0 = time.perf_counter()
    df, cols = read_pairs(src, 0.8)
    t1 = time.perf_counter()
    out = compute_pairs(cols, ThreatParams())
    t2 = time.perf_counter()
    write_atomic_csv(with_outputs(df, out), dst)
    t3 = time.perf_counter()
    return {"read_s": t1 - t0, "compute_s": t2 - t1, "write_s": t3 - t2, "total_s": t3 - t0}


MEMORY_DIR = Path("/dev/shm")
"""A RAM-backed folder (Linux): the same command with both files in memory, to tell this
machine's disk from fleetsafe's own work."""


def _phases(runs: list[dict[str, float]], rows: int) -> dict[str, Any]:
    phases = {k: figure([r[k] for r in runs]) for k in runs[0]}
    return {
        **phases,
        "rows_per_s": rows / phases["total_s"]["median"],
        "compute_rows_per_s": rows / phases["compute_s"]["median"],
    }


def measure_threat(rows: int, repeat: int) -> dict[str, Any]:
    """Median phases over ``repeat`` runs, and rows per second end to end and compute alone,
    with the files in a temporary folder (on disk here); and, where `MEMORY_DIR` is writable,
    the same with them in memory (``in_memory``; None elsewhere), the two interleaved."""
    mem_ok = MEMORY_DIR.is_dir() and os.access(MEMORY_DIR, os.W_OK)
    with contextlib.ExitStack() as stack:
        disk = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="fleetsafe-bench-")))
        places = [disk]
        if mem_ok:
            mem = stack.enter_context(
                tempfile.TemporaryDirectory(prefix="fleetsafe-bench-", dir=MEMORY_DIR)
            )
            places.append(Path(mem))
        for d in places:
            random_pairs(rows).to_csv(d / "pairs.csv", index=False)
        runs: list[list[dict[str, float]]] = [[] for _ in places]
        for _ in range(repeat):
            for k, d in enumerate(places):
                runs[k].append(measure_once(d / "pairs.csv", d / "metrics.csv"))
    return {
        "rows": rows,
        **_phases(runs[0], rows),
        "in_memory": _phases(runs[1], rows) if mem_ok else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rows", type=int, default=1_000_000, help="number of pairs")
    parser.add_argument("--repeat", type=int, default=3, help="repetitions (median)")
    args = parser.parse_args()
    if args.rows < 1 or args.repeat < 1:
        parser.error("--rows and --repeat must be >= 1")
    r = measure_threat(args.rows, args.repeat)
    for where, f in (("temporary folder", r), (f"in memory ({MEMORY_DIR})", r["in_memory"])):
        if f is None:
            continue
        print(
            f"{args.rows:,} rows, files in a {where}: read {f['read_s']['median']:.2f} s, "
            f"compute {f['compute_s']['median']:.2f} s, write {f['write_s']['median']:.2f} s, "
            f"total {f['total_s']['median']:.2f} s = {f['rows_per_s']:,.0f} rows/s (compute "
            f"alone {f['compute_rows_per_s']:,.0f} rows/s; medians of {args.repeat})"
        )


if __name__ == "__main__":
    main()
