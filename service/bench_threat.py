"""Measure `fleetsafe threat` throughput: python -m service.bench_threat --rows 1000000."""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from assist.threat import ThreatParams
from service.threat_io import compute_pairs, read_pairs, write_atomic_csv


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rows", type=int, default=1_000_000, help="number of pairs")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "pairs.csv", Path(tmp) / "metrics.csv"
        random_pairs(args.rows).to_csv(src, index=False)
        t0 = time.perf_counter()
        df, cols = read_pairs(src, 0.8)
        t1 = time.perf_counter()
        out = compute_pairs(cols, ThreatParams())
        t2 = time.perf_counter()
        for name, values in out.items():
            df[name] = values
        write_atomic_csv(df, dst)
        t3 = time.perf_counter()
    total = t3 - t0
    print(
        f"{args.rows:,} rows: read {t1 - t0:.2f} s, compute {t2 - t1:.2f} s, "
        f"write {t3 - t2:.2f} s, total {total:.2f} s = {args.rows / total:,.0f} rows/s "
        f"(compute alone {args.rows / (t2 - t1):,.0f} rows/s)"
    )


if __name__ == "__main__":
    main()
