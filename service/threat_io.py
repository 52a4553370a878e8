"""`fleetsafe threat`: batch threat indices on recorded (ego, leader) pairs from a CSV file.

Input columns (SI, SPEC.md conventions): xr, yr, vf, vp, af, ap, vry, ary, apy, wf, wp and
optionally mu. Output: the input rows with dca, odca, pdca, laca_right, laca_left, ttc, thw and
two flags that use mu: ``brake_insufficient`` (ODCA > mu g: braking alone cannot avoid) and
``steer_feasible`` (the smaller |LACA| <= mu g). Infinite values are written as ``inf``.
The output is written to a temporary file next to the target and renamed into place, so a
failure never leaves a partial file.
"""

from __future__ import annotations

import csv
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import polars as pl

from assist.constants import G_MPS2
from assist.threat import ThreatParams, compute_threat
from service.cores import usable_cores

REQUIRED_COLUMNS = ("xr", "yr", "vf", "vp", "af", "ap", "vry", "ary", "apy", "wf", "wp")
OUTPUT_COLUMNS = ("dca", "odca", "pdca", "laca_right", "laca_left", "ttc", "thw")


class InputError(ValueError):
    """Bad input, with a message naming the row and column."""


def _check_numeric(raw: pd.Series, column: str, source: str) -> np.ndarray:
    values = pd.to_numeric(raw, errors="coerce")
    bad = values.isna().to_numpy() | ~np.isfinite(values.to_numpy(dtype=np.float64))
    if bad.any():
        i = int(np.argmax(bad))
        text = raw.iloc[i]
        shown = "an empty value" if pd.isna(text) or text == "" else f"{text!r}"
        raise InputError(
            f"{source}: row {i + 1} (line {i + 2}), column {column!r}: {shown} is not a finite "
            "number"
        )
    return values.to_numpy(dtype=np.float64)


def _check_range(values: np.ndarray, ok: np.ndarray, column: str, rule: str, source: str) -> None:
    if not ok.all():
        i = int(np.argmin(ok))
        raise InputError(
            f"{source}: row {i + 1} (line {i + 2}), column {column!r}: {float(values[i])!r} is "
            f"out of range; {rule}"
        )


def _header(path: Path) -> list[str]:
    with path.open(newline="", encoding="utf-8", errors="replace") as f:
        return next(csv.reader(f), [])


def _read_frame(path: Path) -> pl.DataFrame:
    """The CSV as a frame: numeric columns parsed by polars (all cores); when polars cannot
    parse the file as typed columns (a word in a number column beyond the rows it infers the
    types from, ragged rows), every column as text, for the checks to name the bad cell."""
    source = str(path)
    names = [c.strip() for c in _header(path)]
    repeated = sorted({c for c in names if names.count(c) > 1})
    if repeated:  # which one would count? (polars renames the second, silently)
        raise InputError(
            f"{source}: column(s) {', '.join(repr(c) for c in repeated)} appear more than once "
            "in the header; each column once"
        )
    try:
        df = pl.read_csv(path, infer_schema_length=10_000)
    except Exception:  # polars raises several types for malformed or odd CSV
        try:
            with warnings.catch_warnings():
                # Rows longer than the header: by default pandas takes the first column for
                # an index and shifts every value one column left, silently.
                warnings.simplefilter("error", pd.errors.ParserWarning)
                frame = pd.read_csv(path, dtype=str, keep_default_na=False, index_col=False)
            df = pl.from_pandas(frame)
        except pd.errors.ParserWarning:
            raise InputError(
                f"{source}: rows with more fields than the header's {len(_header(path))} "
                "columns; every row needs exactly one value per header column"
            ) from None
        except Exception as exc:  # pandas' message names the line (ragged rows, quoting)
            raise InputError(f"{source}: not a readable CSV file ({exc})") from exc
    if df.height and df.null_count().sum_horizontal().item():
        # Blank lines (a trailing newline too many, CRLF files) come out as rows of nothing
        # but nulls; like pandas and pyarrow, the reader skips them (a row of bare commas,
        # which has no value either, goes with them).
        df = df.filter(~pl.all_horizontal(pl.all().is_null()))
    return df.rename({c: str(c).strip() for c in df.columns})


def _numeric(df: pl.DataFrame, column: str, source: str) -> np.ndarray:
    s = df[column]
    if s.dtype.is_numeric() and s.null_count() == 0:
        # Integers as float64 first (polars may infer 128-bit integers numpy has no type for).
        values = s.cast(pl.Float64).to_numpy()
        if np.isfinite(values).all():
            return values
    return _check_numeric(s.to_pandas(), column, source)


def read_pairs(path: Path, default_mu: float) -> tuple[pl.DataFrame, dict[str, np.ndarray]]:
    """Read and validate a pairs CSV; return the frame and its numeric columns."""
    source = str(path)
    if not path.is_file():
        raise InputError(f"{source}: no such input file")
    df = _read_frame(path)
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        raise InputError(
            f"{source}: missing column(s) {', '.join(missing)}; required columns are "
            f"{', '.join(REQUIRED_COLUMNS)} (optional: mu)"
        )
    cols: dict[str, np.ndarray] = {c: _numeric(df, c, source) for c in REQUIRED_COLUMNS}
    for c in ("vf", "vp"):
        _check_range(cols[c], cols[c] >= 0.0, c, "speeds must be >= 0 m/s", source)
    for c in ("wf", "wp"):
        _check_range(cols[c], cols[c] > 0.0, c, "widths must be > 0 m", source)
    if "mu" in df.columns:
        mu = _numeric(df, "mu", source)
        _check_range(mu, (mu > 0.0) & (mu <= 1.2), "mu", "mu must be in (0, 1.2]", source)
    else:
        mu = np.full(df.height, default_mu)
    cols["mu"] = mu
    return df, cols


def _threads() -> int:
    return min(4, usable_cores())


def _chunks(n: int, rows_per_chunk: int) -> list[slice]:
    return [slice(a, min(a + rows_per_chunk, n)) for a in range(0, n, rows_per_chunk)] or [
        slice(0, 0)
    ]


PARALLEL_ROWS = 200_000
"""Batches of at least this many rows are computed in row chunks on several threads (the
compiled kernel releases the GIL); the indices are elementwise, so the result is the same as
in one piece."""

COMPILED_ROWS = 20_000
"""Batches of at least this many rows go through `service.compiled.compute_threat` (one
compiled pass per pair, the same values to the last bit as `assist.threat.compute_threat`;
~0.11 s for 10^6 rows on one core against 0.66-1.05 s for numpy's). Smaller ones stay with
numpy: importing numba and loading the cached kernel (~0.5 s) would cost more than it saves."""


def _compute_chunk(
    cols: dict[str, np.ndarray], params: ThreatParams, *, compiled: bool = False
) -> dict[str, np.ndarray]:
    if compiled:
        from service.compiled import compute_threat as compiled_threat

        idx = compiled_threat(*(cols[c] for c in REQUIRED_COLUMNS), params)
    else:
        idx = compute_threat(*(cols[c] for c in REQUIRED_COLUMNS), params)
    out = {name: np.asarray(getattr(idx, name)) for name in OUTPUT_COLUMNS}
    limit = cols["mu"] * G_MPS2
    out["brake_insufficient"] = idx.odca > limit
    out["steer_feasible"] = np.minimum(np.abs(idx.laca_right), np.abs(idx.laca_left)) <= limit
    return out


def compute_pairs(cols: dict[str, np.ndarray], params: ThreatParams) -> dict[str, np.ndarray]:
    """The output columns for validated numeric inputs."""
    n = len(cols["xr"])
    compiled = n >= COMPILED_ROWS
    if compiled:
        from service.compiled import warm_threat

        warm_threat()  # compiled or loaded once here, not by several threads at once
    workers = _threads()
    if n < PARALLEL_ROWS or workers == 1:
        return _compute_chunk(cols, params, compiled=compiled)
    from concurrent.futures import ThreadPoolExecutor

    parts = _chunks(n, -(-n // workers))
    with ThreadPoolExecutor(workers) as pool:
        outs = list(
            pool.map(
                lambda sl: _compute_chunk(
                    {k: v[sl] for k, v in cols.items()}, params, compiled=compiled
                ),
                parts,
            )
        )
    return {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}


def with_outputs(df: pl.DataFrame, out: dict[str, np.ndarray]) -> pl.DataFrame:
    """The input rows with the output columns after them (an input column of the same name is
    replaced)."""
    return df.with_columns([pl.Series(name, values) for name, values in out.items()])


def write_atomic_csv(df: pl.DataFrame, path: Path) -> None:
    """Write df as CSV to path through a temporary file renamed into place.

    polars formats the floats (shortest text that reads back as the same double) on all
    cores: about 2x faster than pyarrow's writer, which was most of a large file's time."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        df.write_csv(tmp, null_value="")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def run_threat(
    input_path: Path, output_path: Path, *, params: ThreatParams, default_mu: float
) -> int:
    """Read, compute and write; return the number of rows written."""
    df, cols = read_pairs(input_path, default_mu)
    result = with_outputs(df, compute_pairs(cols, params))
    write_atomic_csv(result, output_path)
    return result.height
