"""fleetsafe runs on the reference scenario: penetration x telemetry, one subscriber each time.

The runs execute in one child process (`python -m bench.runs`, like a campaign's worker), in
rounds: every configuration once per round, so that load from elsewhere on the machine spreads
over all of them. This process owns the Zenoh endpoint (a router on a free loopback port, as
`fleetsafe run` / `campaign run` do) and holds the one subscriber, which counts what arrives.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from bench.common import ROOT, figure, free_port, run_process_env

PENETRATIONS = (0.0, 0.1, 0.5, 1.0)
TELEMETRY = ("off", "default", "everything")
NO_HAZARDS = ((0.0, "off"), (0.1, "default"))
"""Configurations also run without the hazard model (no hazard event, so no event vehicle for
fleetsafe to drive): what a run costs before its first event, against the same floor. The
first is fleetsafe stepping and reading SUMO with nothing to compute, the second the 10 %
target's configuration with its monitoring and telemetry but no event."""
BREAKDOWN = ((0.1, "default"), (1.0, "default"), (1.0, "everything"))
"""Configurations whose CPU time is split by part of the step loop (bench/breakdown.py)."""
VARIANT = "guided"
"""The whole assist: monitoring, automatic avoidance and haptic guidance."""


class _Counter:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.threat = 0
        self.steps = 0

    def __call__(self, sample: Any) -> None:
        key = str(sample.key_expr)
        with self.lock:
            if key.endswith("/threat"):
                self.threat += 1
            elif key.endswith("/step"):
                self.steps += 1

    def take(self) -> tuple[int, int]:
        with self.lock:
            out = (self.threat, self.steps)
            self.threat = self.steps = 0
        return out


def measure_runs(
    quick: bool, repeat: int, floor: Callable[[], float] | None = None
) -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[float]]:
    """One figure per (penetration, telemetry), and per `NO_HAZARDS` configuration without the
    hazard model (``hazard_model`` false): run wall time, samples published/received; the
    CPU-time split of one more run of each `BREAKDOWN` configuration; and, when ``floor`` is
    given (a plain-sumo timer), plain sumo timed right before every run (each figure's
    ``floor_s``, the same order as its samples, and all of them returned), so that each run's
    ratio is taken against the floor of the same seconds: this machine's speed drifts by tens
    of percent within an invocation, and within a round of runs."""
    from service.telemetry import TelemetrySettings, endpoint_owner

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    hub = endpoint_owner(TelemetrySettings(telemetry="on", zenoh_connect=endpoint))
    counter = _Counter()
    session = getattr(hub, "session", None)
    if session is None:
        raise RuntimeError(f"could not open the Zenoh endpoint {endpoint}")
    sub = session.declare_subscriber("fleetsafe/bench/**", counter)
    configs = [(p, t, True) for p in PENETRATIONS for t in TELEMETRY]
    configs += [(p, t, False) for p, t in NO_HAZARDS]
    samples: dict[tuple[float, str, bool], list[dict[str, Any]]] = {c: [] for c in configs}
    job = {"quick": quick, "endpoint": endpoint}
    child = subprocess.Popen(
        [sys.executable, "-m", "bench.runs"],
        cwd=ROOT,
        env=run_process_env(),  # the allocator of fleetsafe's run processes
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert child.stdin is not None and child.stdout is not None
    try:
        child.stdin.write(json.dumps(job) + "\n")
        floors: list[float] = []
        for rep in range(repeat):
            for p, t, hz in configs:
                fl = floor() if floor is not None else None
                if fl is not None:
                    floors.append(fl)
                counter.take()
                req = {"penetration": p, "telemetry": t, "hazards": hz, "rep": rep}
                child.stdin.write(json.dumps(req) + "\n")
                child.stdin.flush()
                line = child.stdout.readline()
                if not line:
                    raise RuntimeError("the benchmark run process ended early")
                res = json.loads(line)
                time.sleep(0.3 if t != "off" else 0.0)  # samples still in flight
                res["received_samples"], res["received_steps"] = counter.take()
                res["floor_s"] = fl
                samples[(p, t, hz)].append(res)
        breakdowns = []
        for p, t in BREAKDOWN[1:2] if quick else BREAKDOWN:
            req = {"penetration": p, "telemetry": t, "rep": "breakdown", "breakdown": True}
            child.stdin.write(json.dumps(req) + "\n")
            child.stdin.flush()
            res = json.loads(child.stdout.readline())
            breakdowns.append({"penetration": p, "telemetry": t, **res["breakdown_cpu_s"]})
        child.stdin.write("{}\n")
        child.stdin.flush()
        child.wait(60)
    finally:
        if child.poll() is None:
            child.kill()
        sub.undeclare()
        hub.close()
    out = []
    for (p, t, hz), rs in samples.items():
        out.append(
            figure(
                [r["wall_s"] for r in rs],
                penetration=p,
                telemetry=t,
                hazard_model=hz,
                variant=VARIANT,
                hazards=rs[0]["hazards"],
                collisions=rs[0]["collisions"],
                vehicle_steps=rs[0]["vehicle_steps"],
                published_samples=rs[0]["published_samples"],
                received_samples=rs[0]["received_samples"],
                telemetry_step_s=figure([r["telemetry_step_s"] for r in rs])["median"],
                floor_s=[round(r["floor_s"], 4) for r in rs if r["floor_s"] is not None],
            )
        )
    return out, breakdowns, floors


def _child() -> None:
    """The run process: read the job, then one run per request line, one JSON line back."""
    from bench.reference import MU, SEED, reference
    from service.scenario import with_overrides
    from service.telemetry import TelemetrySettings, open_run_telemetry
    from service.traffic import RunConfig, TrafficRun

    job = json.loads(sys.stdin.readline())
    ref = reference(job["quick"])
    calm = with_overrides(ref.scenario, hazard_rate_per_veh_h=0.0)
    if calm.hazard.times_s:  # the reference's hazards are all random ones
        raise RuntimeError("the reference scenario schedules hazards; NO_HAZARDS needs none")
    for line in sys.stdin:
        req = json.loads(line)
        if not req:
            return
        p, mode = float(req["penetration"]), str(req["telemetry"])
        settings = TelemetrySettings(
            telemetry="off" if mode == "off" else "on",
            zenoh_connect=job["endpoint"],
            everything=mode == "everything",
        )
        tel = open_run_telemetry(
            campaign="bench",
            run=f"p{p:g}-{mode}{'' if req.get('hazards', True) else '-calm'}-{req['rep']}",
            settings=settings,
        )
        wait = getattr(tel, "wait_connected", None)
        if wait is not None and not wait(10.0):
            raise RuntimeError("the run's telemetry did not connect to the endpoint")
        timed = _TimedTelemetry(tel)
        scenario = ref.scenario if req.get("hazards", True) else calm
        cfg = RunConfig(scenario=scenario, penetration_rate=p, mu=MU, variant=VARIANT, seed=SEED)
        tr = TrafficRun(cfg, timed)
        vehicle_steps = 0
        step = tr._step

        def counted(arr: Any, step: Any = step) -> None:
            nonlocal vehicle_steps
            vehicle_steps += arr.n
            step(arr)

        tr._step = counted  # type: ignore[method-assign]
        breakdown: dict[str, float] | None = None
        t0 = time.perf_counter()
        if req.get("breakdown"):
            from bench.breakdown import instrumented_run

            result, breakdown = instrumented_run(tr.run)
        else:
            result = tr.run()
        wall = time.perf_counter() - t0
        tel.close()
        print(
            json.dumps(
                {
                    "wall_s": wall,
                    "hazards": result.summary["hazards"],
                    "collisions": result.summary["collisions"],
                    "vehicle_steps": vehicle_steps,
                    "published_samples": int(getattr(tel, "published_samples", 0)),
                    "telemetry_step_s": timed.step_s,
                    "breakdown_cpu_s": breakdown,
                }
            ),
            flush=True,
        )


class _TimedTelemetry:
    """The run's telemetry, with the time spent in its ``step`` (encoding and publishing)."""

    def __init__(self, tel: Any) -> None:
        self._tel = tel
        self.step_s = 0.0

    def step(self, *args: Any, **kwargs: Any) -> None:
        t0 = time.perf_counter()
        self._tel.step(*args, **kwargs)
        self.step_s += time.perf_counter() - t0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._tel, name)


if __name__ == "__main__":
    _child()
