"""Writing a run's results to a folder: summary.json, events and collisions as CSV and Parquet."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from service.traffic import RunResult


def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else ("inf" if v > 0 else "-inf")
    return v


def jsonable_summary(summary: dict[str, Any]) -> dict[str, Any]:
    """The summary with non-finite floats as strict JSON allows ("inf", null)."""
    return {k: _jsonable(v) for k, v in summary.items()}


def write_run(result: RunResult, out: Path) -> None:
    """Write summary.json, events.{csv,parquet}, collisions.csv, sumo_collisions.csv."""
    out.mkdir(parents=True, exist_ok=True)
    summary = jsonable_summary(result.summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    result.events.to_csv(out / "events.csv", index=False)
    result.events.to_parquet(out / "events.parquet", index=False)
    result.collisions.to_csv(out / "collisions.csv", index=False)
    result.sumo_collisions.to_csv(out / "sumo_collisions.csv", index=False)
