"""Two benchmark invocations side by side: each figure's ratio to its own plain-sumo floor
before and after, and the targets in each.

python -m bench.compare BEFORE.json AFTER.json [--json]

This machine's speed drifts between invocations (docs/benchmarks.md), so runs are compared by
their ratios to the plain sumo timed beside them, not by their seconds; the seconds are shown
too. A configuration present in one file only is listed with the other side empty.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

SCHEMA = "fleetsafe.bench/1"


class CompareError(ValueError):
    """A results file that cannot be compared (unreadable, not a benchmark's results)."""


def load_results(path: Path) -> dict[str, Any]:
    """A `python -m bench` results file; CompareError naming the file if it is not one."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CompareError(f"{path}: cannot read it as JSON: {exc}") from None
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise CompareError(f"{path}: not a benchmark results file (schema {SCHEMA!r})")
    if not isinstance(data.get("figures"), dict):
        raise CompareError(f"{path}: it has no figures")
    return data


def _run_label(r: dict[str, Any]) -> str:
    hz = "" if r.get("hazard_model", True) else ", no hazard model"
    return f"p={r['penetration']:g}, telemetry {r['telemetry']}{hz}"


def _rows(results: dict[str, Any]) -> dict[str, tuple[float | None, float | None]]:
    """Figure label -> (median seconds, ratio to plain sumo) of one invocation."""
    fig = results["figures"]
    out: dict[str, tuple[float | None, float | None]] = {}
    if "plain_sumo_s" in fig:
        out["plain sumo"] = (fig["plain_sumo_s"]["median"], 1.0)
    if "ssm_sumo_s" in fig:
        out["sumo + SSM device"] = (fig["ssm_sumo_s"]["median"], fig["ssm_sumo_s"].get("ratio"))
    pre = fig.get("plain_sumo_run_allocator_s")
    if pre:
        out["plain sumo under the runs' allocator"] = (pre["median"], pre.get("ratio"))
    for mode, what in (("step", "simulationStep only"), ("read", "step + read every vehicle")):
        c = (fig.get("libsumo_client") or {}).get(mode)
        if c:
            out[f"libsumo client: {what}"] = (c["median"], c.get("ratio"))
    for r in [*fig.get("fleetsafe_runs_no_hazards", []), *fig.get("fleetsafe_runs", [])]:
        out[f"fleetsafe {_run_label(r)}"] = (r["median"], r.get("ratio"))
    camp = fig.get("campaign")
    if camp:
        out["campaign, 1 worker"] = (camp["workers_1_s"]["median"], None)
        out["campaign, 2 workers"] = (camp["workers_2_s"]["median"], None)
        out["campaign speed-up, 2 over 1"] = (None, camp.get("speedup_2_over_1"))
    thr = fig.get("threat")
    if thr:
        out["fleetsafe threat (x: rows/s)"] = (thr["total_s"]["median"], thr.get("rows_per_s"))
    return out


def compare(before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    """Every figure of either invocation: its seconds and ratios before and after, and the
    relative change of the ratio (after / before - 1; for throughputs too, so + is faster
    there); the targets with their values and whether each was met, before and after."""
    a, b = _rows(before), _rows(after)
    figures = []
    for label in [*a, *(k for k in b if k not in a)]:
        s0, r0 = a.get(label, (None, None))
        s1, r1 = b.get(label, (None, None))
        change = r1 / r0 - 1.0 if r0 and r1 is not None and math.isfinite(r0) else None
        figures.append(
            {
                "figure": label,
                "before_s": s0,
                "after_s": s1,
                "before_ratio": r0,
                "after_ratio": r1,
                "ratio_change": change,
            }
        )
    t0 = {t["name"]: t for t in before.get("targets", [])}
    t1 = {t["name"]: t for t in after.get("targets", [])}
    targets = [
        {
            "target": name,
            "want": (t1.get(name) or t0[name])["target"],
            "higher_is_better": (t1.get(name) or t0[name])["higher_is_better"],
            "before": t0.get(name, {}).get("value"),
            "before_met": t0.get(name, {}).get("met"),
            "after": t1.get(name, {}).get("value"),
            "after_met": t1.get(name, {}).get("met"),
        }
        for name in [*t0, *(k for k in t1 if k not in t0)]
    ]
    return {
        "before": {k: before.get(k) for k in ("started_unix_s", "machine")},
        "after": {k: after.get(k) for k in ("started_unix_s", "machine")},
        "run_allocators": [run_allocator(before), run_allocator(after)],
        "figures": figures,
        "targets": targets,
    }


def run_allocator(results: dict[str, Any]) -> str:
    """The allocator an invocation's runs and libsumo clients ran under (files from before it
    was recorded: the system's malloc)."""
    return str((results.get("machine") or {}).get("run_allocator") or "system")


def _num(x: float | None, fmt: str) -> str:
    return "" if x is None else format(x, fmt)


def print_comparison(cmp: dict[str, Any], before: Path, after: Path) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=escape(f"{before} -> {after} (x: ratio to the invocation's plain sumo)"))
    for col in ("figure", "before [s]", "after [s]", "before x", "after x", "change of x"):
        table.add_column(col, justify="left" if col == "figure" else "right")
    for f in cmp["figures"]:
        ch = f["ratio_change"]
        table.add_row(
            escape(f["figure"]), _num(f["before_s"], ".2f"), _num(f["after_s"], ".2f"),
            _num(f["before_ratio"], ".3g"), _num(f["after_ratio"], ".3g"),
            "" if ch is None else f"{100.0 * ch:+.1f} %",
        )  # fmt: skip
    console = Console()
    console.print(table)
    for t in cmp["targets"]:
        want = (">=" if t["higher_is_better"] else "<=") + f" {t['want']:g}"
        ends = [
            "" if v is None else f"{v:.3g} ({'met' if met else 'missed'})"
            for v, met in ((t["before"], t["before_met"]), (t["after"], t["after_met"]))
        ]
        console.print(f"target {t['target']} ({want}): {ends[0] or '-'} -> {ends[1] or '-'}")
    a0, a1 = cmp["run_allocators"]
    if a0 != a1:
        console.print(
            f"[yellow]the runs ran under different allocators ({a0} before, {a1} after): the "
            "changes of their ratios include the allocator's effect on SUMO itself (see "
            '"plain sumo under the runs\' allocator")[/yellow]'
        )
    m0, m1 = cmp["before"]["machine"] or {}, cmp["after"]["machine"] or {}
    if (m0.get("cpu_model"), m0.get("cores")) != (m1.get("cpu_model"), m1.get("cores")):
        console.print(
            f"[yellow]the two ran on different machines ({m0.get('cpu_model')}, "
            f"{m0.get('cores')} cores; {m1.get('cpu_model')}, {m1.get('cores')} cores): "
            "their ratios differ with the machine[/yellow]"
        )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m bench.compare",
        description="Compare two benchmark invocations (bench/results.json files) by each "
        "figure's ratio to the plain sumo timed in the same invocation.",
    )
    p.add_argument("before", type=Path, help="the earlier results JSON")
    p.add_argument("after", type=Path, help="the later results JSON")
    p.add_argument("--json", action="store_true", help="print the comparison as JSON")
    a = p.parse_args(argv)
    try:
        before, after = load_results(a.before), load_results(a.after)
    except CompareError as exc:
        print(f"bench.compare: error: {exc}", file=sys.stderr)
        return 2
    cmp = compare(before, after)
    if a.json:
        print(json.dumps(cmp, indent=2))
    else:
        print_comparison(cmp, a.before, a.after)
    return 0


if __name__ == "__main__":
    sys.exit(main())
