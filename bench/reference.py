"""The reference scenario and what SUMO alone costs on it: plain `sumo` and its SSM device."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from bench.common import figure, run_process_env, timed_run
from service.scenario import Scenario, load_scenario, with_overrides, write_route_file
from service.sumo_adapter import sumo_binary

REFERENCE = "motorway-hazards"
MU = 0.8
SEED = 1
# The collision settings fleetsafe starts SUMO with (service/sumo_adapter.py): the floor is
# the same simulation without fleetsafe.
SUMO_OPTIONS = [
    "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true",
    "--collision.action", "warn", "--collision.check-junctions", "true",
    "--collision.mingap-factor", "0", "--time-to-teleport", "-1",
]  # fmt: skip
SSM_OPTIONS = ["--device.ssm.probability", "1", "--device.ssm.measures", "TTC DRAC PET"]


@dataclass(frozen=True)
class Reference:
    """The scenario one invocation measures (the reference, or the tiny one of --quick)."""

    scenario: Scenario
    quick: bool

    @property
    def duration_s(self) -> float:
        return self.scenario.duration_s

    def describe(self) -> dict[str, object]:
        s = self.scenario
        return {
            "name": s.name,
            "network": s.network,
            "duration_s": s.duration_s,
            "step_length_s": s.step_length_s,
            "vehicles_per_hour": sum(d.vehicles_per_hour for d in s.demand),
            "hazard_rate_per_veh_h": s.hazard.rate_per_veh_h,
            "mu": MU,
            "seed": SEED,
            "quick": self.quick,
        }


def reference(quick: bool) -> Reference:
    """The reference scenario, or for --quick 70 s of it with dense hazards (events happen in
    the 10 s after the 60 s warm-up, so every code path runs)."""
    s = load_scenario(REFERENCE)
    if quick:
        s = with_overrides(s, duration_s=70.0, hazard_rate_per_veh_h=40.0)
    return Reference(s, quick)


def sumo_command(ref: Reference, routes: Path, *, ssm_file: Path | None = None) -> list[str]:
    from sumo_nets import network_path

    s = ref.scenario
    cmd = [
        sumo_binary(), "-n", str(network_path(s.network)), "-r", str(routes),
        "--step-length", f"{s.step_length_s:g}", "--end", f"{s.duration_s:g}",
        "--seed", str(SEED), *SUMO_OPTIONS,
    ]  # fmt: skip
    if ssm_file is not None:
        cmd += [*SSM_OPTIONS, "--device.ssm.file", str(ssm_file)]
    return cmd


def plain_sumo_timer(ref: Reference, tmp: Path) -> Callable[[], float]:
    """A function that runs plain sumo on the reference once and returns its wall time [s]
    (the floor, measured again between the fleetsafe runs: see `bench.runs.measure_runs`)."""
    routes = tmp / "routes.rou.xml"
    if not routes.exists():
        write_route_file(ref.scenario, routes, mu=MU)
    cmd = sumo_command(ref, routes)
    timeout = sumo_timeout_s(ref)
    return lambda: timed_run(cmd, timeout_s=timeout)


def sumo_timeout_s(ref: Reference) -> float:
    """How long one sumo run of the reference may take before the benchmark gives up [s]."""
    return 60.0 + 20.0 * ref.duration_s


def measure_sumo(ref: Reference, tmp: Path, repeat: int) -> dict[str, dict[str, object]]:
    """Plain sumo and sumo with the SSM device on every vehicle, ``repeat`` times each
    (interleaved, so that a burst of load on the machine hits both alike)."""
    routes = write_route_file(ref.scenario, tmp / "routes.rou.xml", mu=MU)
    timeout = sumo_timeout_s(ref)
    plain_once = plain_sumo_timer(ref, tmp)
    # Plain sumo again under the allocator of fleetsafe's run processes (mimalloc where it is
    # installed): the floor as shipped stays the ratios' base; this one says what of a run's
    # ratio the allocator accounts for.
    env = run_process_env()
    preload = env.get("LD_PRELOAD") != os.environ.get("LD_PRELOAD")
    plain: list[float] = []
    ssm: list[float] = []
    plain_preloaded: list[float] = []
    for _ in range(repeat):
        plain.append(plain_once())
        ssm.append(
            timed_run(sumo_command(ref, routes, ssm_file=tmp / "ssm.xml"), timeout_s=timeout)
        )
        if preload:
            plain_preloaded.append(timed_run(sumo_command(ref, routes), env=env, timeout_s=timeout))
    out = {
        "plain_sumo_s": figure(plain, command=" ".join(sumo_command(ref, routes)[1:])),
        "ssm_sumo_s": figure(ssm, measures="TTC DRAC PET", probability=1.0),
    }
    if preload:
        out["plain_sumo_run_allocator_s"] = figure(plain_preloaded, ld_preload=env["LD_PRELOAD"])
    return out


if __name__ == "__main__":  # python -m bench.reference: the two SUMO figures alone
    import json
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        print(json.dumps(measure_sumo(reference("--quick" in sys.argv), Path(d), 3), indent=2))
