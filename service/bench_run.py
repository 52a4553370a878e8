"""Time a fleetsafe run against plain `sumo` on the same network, demand and step length.

python -m service.bench_run motorway-hazards --penetration 0.25 --variant auto
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
import time
from pathlib import Path

from service.scenario import load_scenario
from service.sumo_adapter import sumo_binary
from service.traffic import RunConfig, run


def plain_sumo_s(scenario_name: str, mu: float, seed: int) -> float:
    """Wall time of the `sumo` binary alone on the scenario's network and demand."""
    from service.scenario import write_route_file
    from sumo_nets import network_path

    s = load_scenario(scenario_name)
    with tempfile.TemporaryDirectory() as tmp:
        routes = write_route_file(s, Path(tmp) / "r.rou.xml", mu=mu)
        cmd = [
            sumo_binary(), "-n", str(network_path(s.network)), "-r", str(routes),
            "--step-length", f"{s.step_length_s:g}", "--end", f"{s.duration_s:g}",
            "--seed", str(seed), "--no-step-log", "true", "--duration-log.disable", "true",
        ]  # fmt: skip
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        return time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("scenario", default="motorway-hazards", nargs="?")
    p.add_argument("--penetration", type=float, default=0.25)
    p.add_argument("--variant", default="auto", choices=["off", "auto", "guided"])
    p.add_argument("--mu", type=float, default=0.8)
    p.add_argument("--seed", type=int, default=1)
    a = p.parse_args()
    base = plain_sumo_s(a.scenario, a.mu, a.seed)
    s = load_scenario(a.scenario)
    r = run(
        RunConfig(
            scenario=s, penetration_rate=a.penetration, mu=a.mu, variant=a.variant, seed=a.seed
        )
    )
    fs = r.summary["wall_time_s"]
    print(
        f"{a.scenario} ({s.duration_s:g} s simulated, penetration {a.penetration:g}, {a.variant}): "
        f"plain sumo {base:.2f} s, fleetsafe {fs:.2f} s = {fs / base:.1f}x; "
        f"{r.summary['hazards']} hazards, {r.summary['collisions']} collisions"
    )


if __name__ == "__main__":
    main()
