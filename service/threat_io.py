"""`fleetsafe threat`: batch threat indices on recorded (ego, leader) pairs from a CSV file.

Input columns (SI, SPEC.md conventions): xr, yr, vf, vp, af, ap, vry, ary, apy, wf, wp and
optionally mu. Output: the input rows with dca, odca, pdca, laca_right, laca_left, ttc, thw and
two flags that use mu: ``brake_insufficient`` (ODCA > mu g: braking alone cannot avoid) and
``steer_feasible`` (the smaller |LACA| <= mu g). Infinite values are written as ``inf``.
The output is written to a temporary file next to the target and renamed into place, so a
failure never leaves a partial file.
"""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from assist.constants import G_MPS2
from assist.threat import ThreatParams, compute_threat

REQUIRED_COLUMNS = ("xr", "yr", "vf", "vp", "af", "ap", "vry", "ary", "apy", "wf", "wp")
OUTPUT_COLUMNS = ("dca", "odca", "pdca", "laca_right", "laca_left", "ttc", "thw")


class InputError(ValueError):
    """Bad input, with a message naming the row and column."""


def _check_numeric(df: pd.DataFrame, column: str, source: str) -> np.ndarray:
    raw = df[column]
    values = pd.to_numeric(raw, errors="coerce")
    bad = values.isna().to_numpy() | ~np.isfinite(values.to_numpy(dtype=np.float64))
    if bad.any():
        i = int(np.argmax(bad))
        text = raw.iloc[i]
        shown = "an empty value" if pd.isna(text) else f"{text!r}"
        raise InputError(
            f"{source}: row {i + 1} (line {i + 2}), column {column!r}: {shown} is not a finite "
            "number"
        )
    return values.to_numpy(dtype=np.float64)


def _check_range(values: np.ndarray, ok: np.ndarray, column: str, rule: str, source: str) -> None:
    if not ok.all():
        i = int(np.argmin(ok))
        raise InputError(
            f"{source}: row {i + 1} (line {i + 2}), column {column!r}: {values[i]!r} is out of "
            f"range; {rule}"
        )


def read_pairs(path: Path, default_mu: float) -> tuple[pd.DataFrame, dict[str, np.ndarray]]:
    """Read and validate a pairs CSV; return the frame and its numeric columns."""
    source = str(path)
    if not path.is_file():
        raise InputError(f"{source}: no such input file")
    try:
        df = pd.read_csv(path, engine="pyarrow")
    except Exception as exc:  # pyarrow raises several types for malformed CSV
        try:
            df = pd.read_csv(path, dtype=str, keep_default_na=False)
        except Exception:
            raise InputError(f"{source}: not a readable CSV file ({exc})") from exc
    df.columns = [str(c).strip() for c in df.columns]
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        raise InputError(
            f"{source}: missing column(s) {', '.join(missing)}; required columns are "
            f"{', '.join(REQUIRED_COLUMNS)} (optional: mu)"
        )
    cols: dict[str, np.ndarray] = {}
    for c in REQUIRED_COLUMNS:
        if df[c].dtype.kind in "fi" and np.isfinite(df[c].to_numpy(dtype=np.float64)).all():
            cols[c] = df[c].to_numpy(dtype=np.float64)
        else:
            cols[c] = _check_numeric(df, c, source)
    for c in ("vf", "vp"):
        _check_range(cols[c], cols[c] >= 0.0, c, "speeds must be >= 0 m/s", source)
    for c in ("wf", "wp"):
        _check_range(cols[c], cols[c] > 0.0, c, "widths must be > 0 m", source)
    if "mu" in df.columns:
        mu = _check_numeric(df, "mu", source)
        _check_range(mu, (mu > 0.0) & (mu <= 1.2), "mu", "mu must be in (0, 1.2]", source)
    else:
        mu = np.full(len(df), default_mu)
    cols["mu"] = mu
    return df, cols


def _threads() -> int:
    return max(1, min(4, os.cpu_count() or 1))


def _chunks(n: int, rows_per_chunk: int) -> list[slice]:
    return [slice(a, min(a + rows_per_chunk, n)) for a in range(0, n, rows_per_chunk)] or [
        slice(0, 0)
    ]


PARALLEL_ROWS = 200_000
"""Batches of at least this many rows are computed and written in row chunks on several
threads (numpy and pyarrow release the GIL); the indices are elementwise, so the result is the
same bytes as in one piece."""


def _compute_chunk(cols: dict[str, np.ndarray], params: ThreatParams) -> dict[str, np.ndarray]:
    idx = compute_threat(*(cols[c] for c in REQUIRED_COLUMNS), params)
    out = {name: np.asarray(getattr(idx, name)) for name in OUTPUT_COLUMNS}
    limit = cols["mu"] * G_MPS2
    out["brake_insufficient"] = idx.odca > limit
    out["steer_feasible"] = np.minimum(np.abs(idx.laca_right), np.abs(idx.laca_left)) <= limit
    return out


def compute_pairs(cols: dict[str, np.ndarray], params: ThreatParams) -> dict[str, np.ndarray]:
    """The output columns for validated numeric inputs."""
    n = len(cols["xr"])
    workers = _threads()
    if n < PARALLEL_ROWS or workers == 1:
        return _compute_chunk(cols, params)
    from concurrent.futures import ThreadPoolExecutor

    parts = _chunks(n, -(-n // workers))
    with ThreadPoolExecutor(workers) as pool:
        outs = list(
            pool.map(lambda sl: _compute_chunk({k: v[sl] for k, v in cols.items()}, params), parts)
        )
    return {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}


def write_atomic_csv(df: pd.DataFrame, path: Path) -> None:
    """Write df as CSV to path through a temporary file renamed into place."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        table = pa.Table.from_pandas(df, preserve_index=False)
        with open(tmp, "w", encoding="utf-8") as fh:
            # The header is written plainly (pyarrow would quote every name).
            fh.write(",".join(str(c) for c in df.columns) + "\n")
        opts = pacsv.WriteOptions(include_header=False, quoting_style="needed")
        with open(tmp, "ab") as fb:
            n, workers = table.num_rows, _threads()
            if n < PARALLEL_ROWS or workers == 1:
                pacsv.write_csv(table, fb, opts)
            else:
                from concurrent.futures import ThreadPoolExecutor

                def encode(sl: slice) -> bytes:
                    buf = io.BytesIO()
                    pacsv.write_csv(table.slice(sl.start, sl.stop - sl.start), buf, opts)
                    return buf.getvalue()

                parts = _chunks(n, 100_000)
                with ThreadPoolExecutor(workers) as pool:
                    # In order, at most 2 x workers chunks in memory at a time.
                    for k in range(0, len(parts), 2 * workers):
                        for blob in pool.map(encode, parts[k : k + 2 * workers]):
                            fb.write(blob)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def run_threat(
    input_path: Path, output_path: Path, *, params: ThreatParams, default_mu: float
) -> int:
    """Read, compute and write; return the number of rows written."""
    df, cols = read_pairs(input_path, default_mu)
    out = compute_pairs(cols, params)
    result = df.copy()
    for name, values in out.items():
        result[name] = values
    write_atomic_csv(result, output_path)
    return len(result)
