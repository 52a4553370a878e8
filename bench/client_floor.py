"""What any in-process libsumo client pays on the reference before doing any work of its own.

Two clients of SUMO through libsumo, on the same network, route file, step length and options
as plain sumo (the floor) and as fleetsafe's runs:

- ``step``: libsumo started, ``simulationStep`` for every step, closed: nothing read;
- ``read``: the same, and every step fleetsafe's own reader of SUMO state
  (`service.sumo_adapter.SumoSim.read`, accelerations included as from 5 % penetration):
  speed, lane position, acceleration and lane of every vehicle, what a client that monitors
  every vehicle cannot do without.

Each runs in a fresh process (as a run does in a campaign worker) and is timed from SUMO's start
to its close (as `TrafficRun.run` is, without the process start); plain sumo is timed right
before each, and each ratio is the median of client / the floor before it. There is no hazard
model here (no stopped vehicles, no queues behind them): a lower bound for a run of the
reference, whose SUMO step also simulates the queues its hazards cause.

python -m bench.client_floor [--quick] [--repeat N]: the figures alone, as JSON.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bench.common import ROOT, figure, paired_ratios, run_process_env
from bench.reference import MU, SEED, Reference, plain_sumo_timer, reference, sumo_timeout_s

MODES = ("step", "read")


def _client(mode: str, quick: bool, routes: Path) -> dict[str, float]:
    """One client run in this process: wall time [s] from SUMO's start to its close, and the
    vehicle-steps it read (0 for ``step``)."""
    from service.native_read import ALL_ACCEL
    from service.sumo_adapter import SumoSim
    from sumo_nets import network_path

    s = reference(quick).scenario
    n_steps = round(s.duration_s / s.step_length_s)
    vehicle_steps = 0
    t0 = time.perf_counter()
    sim = SumoSim(
        net_file=network_path(s.network),
        route_file=routes,
        step_length_s=s.step_length_s,
        seed=SEED,
        end_s=s.duration_s,
    )
    try:
        sim.read_accel = ALL_ACCEL
        if mode == "read":
            for _ in range(n_steps):
                sim.step()
                vehicle_steps += sim.read().n
        else:
            for _ in range(n_steps):
                sim.step()
    finally:
        sim.close()
    return {"wall_s": time.perf_counter() - t0, "vehicle_steps": float(vehicle_steps)}


def _client_process(mode: str, ref: Reference, routes: Path) -> dict[str, float]:
    cmd = [sys.executable, "-m", "bench.client_floor", "--child", mode, str(routes)]
    if ref.quick:
        cmd.append("--quick")
    proc = subprocess.run(
        cmd, capture_output=True, text=True, cwd=ROOT, timeout=sumo_timeout_s(ref), check=False,
        env=run_process_env(),  # as fleetsafe's runs: the allocator of its run processes
    )  # fmt: skip
    if proc.returncode != 0:
        raise RuntimeError(f"the {mode} client failed: {(proc.stderr or proc.stdout)[-2000:]}")
    out: dict[str, float] = json.loads(proc.stdout.strip().splitlines()[-1])
    return out


def measure_client_floor(
    ref: Reference, tmp: Path, repeat: int, plain_once: Callable[[], float] | None = None
) -> dict[str, Any]:
    """Both clients ``repeat`` times, in rounds (step, read), each after a plain sumo run."""
    plain_once = plain_once or plain_sumo_timer(ref, tmp)
    routes = tmp / "routes.rou.xml"  # written by plain_sumo_timer
    samples: dict[str, list[float]] = {m: [] for m in MODES}
    floors: dict[str, list[float]] = {m: [] for m in MODES}
    vehicle_steps = 0.0
    for _ in range(repeat):
        for mode in MODES:
            floors[mode].append(round(plain_once(), 4))  # as the figures record them
            r = _client_process(mode, ref, routes)
            samples[mode].append(round(r["wall_s"], 4))
            vehicle_steps = max(vehicle_steps, r["vehicle_steps"])
    out: dict[str, Any] = {}
    for mode in MODES:
        out[mode] = figure(
            samples[mode], floor_s=floors[mode], **paired_ratios(samples[mode], floors[mode])
        )
    out["read"]["vehicle_steps"] = int(vehicle_steps)
    out["read_over_step_s"] = out["read"]["median"] - out["step"]["median"]
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.client_floor", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("--quick", action="store_true", help="70 s of the reference")
    p.add_argument("--repeat", type=int, default=3, help="repetitions (median), in [1, 100]")
    p.add_argument("--child", nargs=2, metavar=("MODE", "ROUTES"), help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        mode, routes = a.child
        if mode not in MODES:
            p.error(f"--child mode must be one of {', '.join(MODES)}, got {mode!r}")
        print(json.dumps(_client(mode, a.quick, Path(routes))), flush=True)
        return 0
    if not 1 <= a.repeat <= 100:
        p.error(f"--repeat must be in [1, 100], got {a.repeat}")
    ref = reference(a.quick)
    with tempfile.TemporaryDirectory(prefix="fleetsafe-bench-client-") as tmp:
        result = measure_client_floor(ref, Path(tmp), a.repeat)
    print(json.dumps({"mu": MU, "seed": SEED, **result}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
