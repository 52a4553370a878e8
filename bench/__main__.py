"""python -m bench [--quick] [--repeat N] [--out bench/results.json] [--only SECTION ...]

Measures fleetsafe against plain sumo and SUMO's SSM device on the reference scenario, plus a
campaign's parallel efficiency, `fleetsafe threat` throughput and the REST API's latency under
concurrent clients; writes the figures as JSON, prints a table and draws the run figures next
to the JSON (results.png; `python -m bench.plot` redraws it) (see bench/__init__.py).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.common import ROOT, figure, load_average, machine, paired_ratios

SECTIONS = ("sumo", "client", "runs", "campaign", "threat", "api")
SCHEMA = "fleetsafe.bench/1"
TARGETS = {
    "ratio_p1_default": 2.0,
    "ratio_p0.1_default": 1.3,
    "ssm_over_p1_default": 3.0,
    "campaign_speedup": 1.7,
    "threat_rows_per_s": 500_000.0,
}


def _args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m bench", description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="a tiny scenario (70 s of the reference with dense hazards), 2-run campaigns, "
        "10^4 threat rows, 3 API clients: checks that the harness works, in well under a minute",
    )
    p.add_argument(
        "--repeat", type=int, default=3, help="repetitions per figure (median), in [1, 100]"
    )
    p.add_argument(
        "--out", type=Path, default=ROOT / "bench" / "results.json", help="results JSON file"
    )
    p.add_argument(
        "--only",
        nargs="+",
        choices=SECTIONS,
        help="measure only these sections (the plain-sumo floor is always measured)",
    )
    a = p.parse_args(argv)
    if not 1 <= a.repeat <= 100:
        p.error(f"--repeat must be in [1, 100], got {a.repeat}")
    return a


def _ratio(x: float, base: float) -> float:
    return x / base if base > 0 and math.isfinite(x) else float("nan")


def run_bench(quick: bool, repeat: int, only: list[str] | None = None) -> dict[str, Any]:
    from bench.reference import measure_sumo, plain_sumo_timer, reference

    sections = set(only or SECTIONS) | {"sumo"}
    ref = reference(quick)
    t_start = time.perf_counter()
    results: dict[str, Any] = {
        "schema": SCHEMA,
        "started_unix_s": round(time.time(), 1),
        "machine": machine(),
        "quick": quick,
        "repeat": repeat,
        "scenario": ref.describe(),
        "figures": {},
    }
    fig = results["figures"]
    with tempfile.TemporaryDirectory(prefix="fleetsafe-bench-") as tmp_s:
        tmp = Path(tmp_s)
        _log("plain sumo and the SSM device")
        fig.update(measure_sumo(ref, tmp, repeat))
        base = fig["plain_sumo_s"]["median"]
        fig["ssm_sumo_s"]["ratio"] = _ratio(fig["ssm_sumo_s"]["median"], base)
        if "plain_sumo_run_allocator_s" in fig:
            pre = fig["plain_sumo_run_allocator_s"]
            pre["ratio"] = _ratio(pre["median"], base)
        if "client" in sections:
            from bench.client_floor import measure_client_floor

            _log("libsumo clients: the step alone, and the step with every vehicle read")
            fig["libsumo_client"] = measure_client_floor(
                ref, tmp, repeat, plain_sumo_timer(ref, tmp)
            )
        if "runs" in sections:
            from bench.runs import measure_runs

            _log("fleetsafe runs: penetration x telemetry")
            runs, breakdowns, floors = measure_runs(quick, repeat, plain_sumo_timer(ref, tmp))
            fig["plain_sumo_paired_s"] = figure(floors)
            for r in runs:
                # The median of each run over the plain sumo timed right before it.
                r.update(paired_ratios(r["samples"], r["floor_s"]))
                # Both against their own floors (the SSM device's is timed next to it).
                r["ssm_over_this"] = _ratio(fig["ssm_sumo_s"]["ratio"], r["ratio"])
                r["ssm_over_this_wall"] = _ratio(fig["ssm_sumo_s"]["median"], r["median"])
            fig["fleetsafe_runs"] = [r for r in runs if r["hazard_model"]]
            fig["fleetsafe_runs_no_hazards"] = [r for r in runs if not r["hazard_model"]]
            fig["breakdown_cpu_s"] = breakdowns
        if "campaign" in sections:
            from bench.campaign import measure_campaign

            _log("campaign with 1 and 2 workers")
            fig["campaign"] = c = measure_campaign(ref, tmp, 2 if quick else 8, repeat)
            floor = fig.get("plain_sumo_paired_s") or fig.get("plain_sumo_s")
            if floor:  # the campaign's wall time per run against one plain sumo run
                for w in (1, 2):
                    per_run = c[f"workers_{w}_s"]["median"] / c["runs"]
                    c[f"per_run_over_plain_sumo_{w}"] = per_run / floor["median"]
        if "threat" in sections:
            from bench.threat import measure_threat

            _log("fleetsafe threat")
            fig["threat"] = measure_threat(10_000 if quick else 1_000_000, repeat)
        if "api" in sections:
            from bench.api import measure_api

            _log("REST API under concurrent clients")
            fig["api"] = measure_api(tmp, 3 if quick else 20, 61.0 if quick else 70.0)
    results["targets"] = _targets(fig)
    results["load_average_at_end"] = load_average()
    results["bench_wall_s"] = round(time.perf_counter() - t_start, 1)
    return results


def _run_of(fig: dict[str, Any], p: float, telemetry: str) -> dict[str, Any] | None:
    for r in fig.get("fleetsafe_runs", []):
        if r["penetration"] == p and r["telemetry"] == telemetry:
            return r
    return None


def _targets(fig: dict[str, Any]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []

    def add(name: str, value: float | None, target: float, higher_is_better: bool) -> None:
        if value is None:
            return
        met = value >= target if higher_is_better else value <= target
        out.append(
            {"name": name, "value": value, "target": target, "higher_is_better": higher_is_better,
             "met": bool(met) if math.isfinite(value) else False}
        )  # fmt: skip

    p1 = _run_of(fig, 1.0, "default")
    p01 = _run_of(fig, 0.1, "default")
    add("ratio_p1_default", p1 and p1["ratio"], TARGETS["ratio_p1_default"], False)
    add("ratio_p0.1_default", p01 and p01["ratio"], TARGETS["ratio_p0.1_default"], False)
    add("ssm_over_p1_default", p1 and p1["ssm_over_this"], TARGETS["ssm_over_p1_default"], True)
    c = fig.get("campaign")
    add("campaign_speedup", c and c["speedup_2_over_1"], TARGETS["campaign_speedup"], True)
    t = fig.get("threat")
    add("threat_rows_per_s", t and t["rows_per_s"], TARGETS["threat_rows_per_s"], True)
    return out


def _log(what: str) -> None:
    print(f"[bench] {what} ...", file=sys.stderr, flush=True)


def _json_safe(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    return x


def print_table(results: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    fig = results["figures"]
    sc = results["scenario"]
    base = fig["plain_sumo_s"]["median"]
    t = Table(
        title=f"{sc['name']}, {sc['duration_s']:g} s at {sc['step_length_s']:g} s steps "
        f"(medians of {results['repeat']}; {results['machine']['cpu_model']}, "
        f"{results['machine']['cores']} cores)"
    )
    for col in ("what", "time [s]", "x plain sumo", "notes"):
        t.add_column(col)
    t.add_row("plain sumo", f"{base:.2f}", "1.00", "the floor (timed with the SSM device)")
    s = fig["ssm_sumo_s"]
    t.add_row("sumo + SSM device (TTC DRAC PET)", f"{s['median']:.2f}", f"{s['ratio']:.2f}", "")
    pre = fig.get("plain_sumo_run_allocator_s")
    if pre:
        t.add_row(
            "plain sumo under the run processes' allocator", f"{pre['median']:.2f}",
            f"{pre['ratio']:.2f}",
            f"{results['machine'].get('run_allocator')}: as fleetsafe's runs and the libsumo "
            "clients below; the ratios stay against plain sumo as shipped",
        )  # fmt: skip
    if "plain_sumo_paired_s" in fig:
        f = fig["plain_sumo_paired_s"]
        t.add_row(
            "plain sumo, before each run", f"{f['median']:.2f}", "1.00",
            f"the floors of the fleetsafe ratios ({min(f['samples']):.2f}-"
            f"{max(f['samples']):.2f} s); a ratio is the median of run / the floor before it",
        )  # fmt: skip
    client = fig.get("libsumo_client")
    if client:
        for mode, what in (("step", "simulationStep only"), ("read", "step + read every vehicle")):
            c = client[mode]
            t.add_row(
                f"libsumo client: {what}", f"{c['median']:.2f}", f"{c['ratio']:.2f}",
                "no fleetsafe work, no hazards: what any in-process client pays"
                if mode == "read" else "",
            )  # fmt: skip
    for r in fig.get("fleetsafe_runs", []):
        t.add_row(
            f"fleetsafe p={r['penetration']:g} telemetry {r['telemetry']}",
            f"{r['median']:.2f}",
            f"{r['ratio']:.2f}",
            f"{r['published_samples']} samples published, {r['received_samples']} received"
            if r["telemetry"] != "off"
            else "",
        )
    for r in fig.get("fleetsafe_runs_no_hazards", []):
        t.add_row(
            f"fleetsafe p={r['penetration']:g} telemetry {r['telemetry']}, no hazard model",
            f"{r['median']:.2f}",
            f"{r['ratio']:.2f}",
            "no event, so no vehicle for fleetsafe to drive: the run before its first hazard",
        )
    if "campaign" in fig:
        c = fig["campaign"]
        per = [c.get(f"per_run_over_plain_sumo_{w}") for w in (1, 2)]
        x1, x2 = (f"{x:.2f} a run" if x is not None else "" for x in per)
        t.add_row(
            f"campaign {c['runs']} runs, 1 worker", f"{c['workers_1_s']['median']:.2f}", x1,
            f"{c['throughput_1_runs_per_min']:.1f} runs/min",
        )  # fmt: skip
        t.add_row(
            f"campaign {c['runs']} runs, 2 workers", f"{c['workers_2_s']['median']:.2f}", x2,
            f"speed-up {c['speedup_2_over_1']:.2f} (rounds "
            + ", ".join(f"{x:.2f}" for x in c["speedup_samples"])
            + f"), efficiency {c['parallel_efficiency']:.2f}",
        )  # fmt: skip
        b, a = c["before_first_run_s"], c["after_last_run_s"]
        t.add_row(
            "campaign: before its first run, after its last", "", "",
            f"1 worker {b['1']['median']:.2f} s, {a['1']['median']:.2f} s; "
            f"2 workers {b['2']['median']:.2f} s, {a['2']['median']:.2f} s",
        )  # fmt: skip
    if "threat" in fig:
        th = fig["threat"]
        t.add_row(
            f"fleetsafe threat, {th['rows']:,} rows", f"{th['total_s']['median']:.2f}", "",
            f"{th['rows_per_s']:,.0f} rows/s (compute {th['compute_rows_per_s']:,.0f} rows/s)",
        )  # fmt: skip
        mem = th.get("in_memory")
        if mem:
            t.add_row(
                "fleetsafe threat, files in memory", f"{mem['total_s']['median']:.2f}", "",
                f"{mem['rows_per_s']:,.0f} rows/s (write {mem['write_s']['median']:.2f} s, "
                f"{th['write_s']['median']:.2f} s on disk)",
            )  # fmt: skip
    if "api" in fig:
        a = fig["api"]
        t.add_row(
            f"REST API, {a['clients']} clients", "", "",
            f"p50 {a['all']['p50_ms']:.1f} ms, p99 {a['all']['p99_ms']:.1f} ms "
            f"({a['all']['n']} requests)",
        )  # fmt: skip
    console = Console()
    console.print(t)
    for b in fig.get("breakdown_cpu_s", []):
        parts = {k: v for k, v in b.items() if k not in ("penetration", "telemetry")}
        main = parts.pop("main_thread_cpu")
        wall = parts.pop("wall")
        shown = ", ".join(f"{k} {v:.2f}" for k, v in parts.items())
        console.print(
            f"CPU split p={b['penetration']:g} telemetry {b['telemetry']} (wall {wall:.2f} s, "
            f"main thread {main:.2f} s): {shown}"
        )
    for tg in results["targets"]:
        mark = "met" if tg["met"] else "MISSED"
        cmp = ">=" if tg["higher_is_better"] else "<="
        want = f"want {cmp} {tg['target']:g}"
        console.print(f"target {tg['name']}: {tg['value']:.3g} ({want}) {mark}")


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    results = run_bench(a.quick, a.repeat, a.only)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(_json_safe(results), indent=2) + "\n")
    print_table(results)
    print(f"wrote {a.out}")
    if results["figures"].get("fleetsafe_runs"):
        from bench.plot import plot_results

        print(f"wrote {plot_results(results, a.out.with_suffix('.png'))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
