"""The run figures of a benchmark invocation as one chart: time per configuration against the
plain-sumo floor, the SSM device and the targets.

python -m bench.plot [RESULTS.json] [--out FILE.png]   (`python -m bench` draws it too)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from bench.common import ROOT

TELEMETRY_COLOURS = {"off": "#4c72b0", "default": "#dd8452", "everything": "#c44e52"}


def plot_results(results: dict[str, Any], path: Path) -> Path:
    """Horizontal bars [s] of plain sumo (the floor), the SSM device, the bare libsumo clients
    (`bench.client_floor`: what any in-process client pays), the runs without the hazard model
    and every fleetsafe run configuration (grouped by penetration, coloured by telemetry),
    with lines at the 1.3x and 2x targets; writes ``path`` (PNG) and returns it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_data = results["figures"]
    # The runs' floor is plain sumo timed before each run (older files: between rounds, or at
    # the start only); a run's ratio is its own (the median of run / the floor before it).
    first = float(fig_data["plain_sumo_s"]["median"])
    paired = fig_data.get("plain_sumo_paired_s") or fig_data.get("plain_sumo_in_rounds_s") or {}
    floor = float(paired.get("median") or first)
    runs = fig_data.get("fleetsafe_runs", [])
    labels: list[str] = []
    values: list[float] = []
    ratios: list[float] = []
    colours: list[str] = []
    labels.append("plain sumo (the floor)")
    values.append(floor)
    ratios.append(1.0)
    colours.append("#222222")
    ssm = fig_data.get("ssm_sumo_s")
    if ssm:
        labels.append("SUMO + SSM device (TTC DRAC PET)")
        values.append(float(ssm["median"]))
        ratios.append(float(ssm["median"]) / first)
        colours.append("#8c8c8c")
    pre = fig_data.get("plain_sumo_run_allocator_s")
    if pre:  # plain sumo under the run processes' allocator (mimalloc)
        labels.append("plain sumo under the runs' allocator")
        values.append(float(pre["median"]))
        ratios.append(float(pre["median"]) / first)
        colours.append("#555555")
    client = fig_data.get("libsumo_client") or {}
    for mode, text in (("step", "libsumo client: step only"),
                       ("read", "libsumo client: step + read every vehicle")):  # fmt: skip
        if mode in client:
            labels.append(text)
            values.append(float(client[mode]["median"]))
            ratios.append(float(client[mode]["ratio"]))
            colours.append("#b0b0b0")
    for r in fig_data.get("fleetsafe_runs_no_hazards", []):
        labels.append(f"p={r['penetration']:g}, telemetry {r['telemetry']}, no hazard model")
        values.append(float(r["median"]))
        ratios.append(float(r.get("ratio") or float(r["median"]) / floor))
        colours.append("#c9c9a3")
    order = list(TELEMETRY_COLOURS)
    for r in sorted(runs, key=lambda r: (r["penetration"], order.index(r["telemetry"]))):
        labels.append(f"p={r['penetration']:g}, telemetry {r['telemetry']}")
        values.append(float(r["median"]))
        ratios.append(float(r.get("ratio") or float(r["median"]) / floor))
        colours.append(TELEMETRY_COLOURS.get(r["telemetry"], "#55a868"))
    fig, ax = plt.subplots(figsize=(8.5, 0.38 * len(labels) + 1.6))
    y = list(range(len(labels)))[::-1]
    ax.barh(y, values, color=colours)
    for yi, v, q in zip(y, values, ratios, strict=True):
        ax.text(v, yi, f" {v:.1f} s ({q:.1f}x)", va="center", fontsize=8)
    ax.set_yticks(y, labels, fontsize=8)
    targets = ((1.3, ":", "target at 10 %: 1.3x"), (2.0, "--", "target at 100 %: 2x"))
    for mult, style, text in targets:
        ax.axvline(mult * floor, color="black", linestyle=style, linewidth=1, label=text)
    ax.legend(loc="upper right", fontsize=8)
    scen = results.get("scenario", {})
    m = results.get("machine", {})
    ax.set_xlabel("run wall time [s] (median)")
    ax.set_xlim(0, max([*values, 2.0 * floor]) * 1.25)
    ax.set_title(
        f"{scen.get('name', '?')}, {scen.get('duration_s', 0):g} s; plain sumo {floor:.2f} s; "
        f"{m.get('cores', '?')} cores",
        fontsize=9,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.plot", description=__doc__)
    p.add_argument(
        "results",
        type=Path,
        nargs="?",
        default=ROOT / "bench" / "results.json",
        help="results JSON of `python -m bench` (default bench/results.json)",
    )
    p.add_argument("--out", type=Path, default=None, help="PNG to write (default: next to it)")
    a = p.parse_args(argv)
    try:
        results = json.loads(a.results.read_text())
        float(results["figures"]["plain_sumo_s"]["median"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        p.error(f"{a.results}: not a results file of `python -m bench` ({exc})")
    out = plot_results(results, a.out or a.results.with_suffix(".png"))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
