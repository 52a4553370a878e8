"""Profile one reference run's step loop with pyinstrument: where the time goes, by call.

python -m bench.profile [--penetration P] [--variant V] [--telemetry off|default|everything]
                        [--quick] [--out FILE.html] [--interval S]

Runs `TrafficRun.run` on the reference scenario (as `python -m bench` does; telemetry through
a Zenoh endpoint this process owns on a free loopback port, with one subscriber) under
pyinstrument's sampling profiler, writes the interactive HTML profile and prints the call
tree of the step loop. The compiled kernels are loaded before the profile starts, so it shows
the steady state of a run, not numba's start-up. Use it before and after a change to the hot
path (`bench/breakdown.py` splits the same run by part, in CPU time).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from bench.common import ROOT, free_port

TELEMETRY = ("off", "default", "everything")
VARIANTS = ("off", "auto", "guided")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m bench.profile",
        description=(
            "Profile one run of the reference scenario (motorway-hazards, 600 s; --quick: 70 s "
            "with dense hazards) with pyinstrument: writes an HTML profile and prints the call "
            "tree of the step loop."
        ),
    )
    add = p.add_argument  # fmt: off
    add(
        "--penetration",
        type=float,
        default=1.0,
        help="share of equipped vehicles, in [0, 1] (default 1)",
    )
    add("--variant", choices=VARIANTS, default="guided", help="assist variant (default guided)")
    add(
        "--telemetry",
        choices=TELEMETRY,
        default="default",
        help="publish policy: off, the default one, or every vehicle every step (default)",
    )
    add("--quick", action="store_true", help="the 70 s scenario of `python -m bench --quick`")
    add(
        "--interval",
        type=float,
        default=0.001,
        help="sampling interval [s], in [0.0001, 0.1] (default 0.001)",
    )
    add(
        "--out",
        type=Path,
        default=ROOT / "out" / "profile.html",
        help="HTML profile to write (default out/profile.html)",
    )
    # fmt: on
    return p


def profile_run(
    *, penetration: float, variant: str, telemetry: str, quick: bool, interval_s: float
) -> tuple[Any, dict[str, Any]]:
    """Run the reference once under pyinstrument; return the profiler and the run's summary."""
    from pyinstrument import Profiler

    from bench.reference import MU, SEED, reference
    from service.compiled import warm
    from service.telemetry import TelemetrySettings, endpoint_owner, open_run_telemetry
    from service.traffic import RunConfig, TrafficRun

    warm()
    cfg = RunConfig(
        scenario=reference(quick).scenario,
        penetration_rate=penetration,
        mu=MU,
        variant=variant,
        seed=SEED,
    )
    hub = sub = tel = None
    try:
        if telemetry != "off":
            endpoint = f"tcp/127.0.0.1:{free_port()}"
            on = TelemetrySettings(telemetry="on", zenoh_connect=endpoint)
            hub = endpoint_owner(on)
            session = getattr(hub, "session", None)
            if session is None:
                raise RuntimeError(f"could not open the Zenoh endpoint {endpoint}")
            sub = session.declare_subscriber("fleetsafe/profile/**", lambda _sample: None)
            settings = TelemetrySettings(
                telemetry="on", zenoh_connect=endpoint, everything=telemetry == "everything"
            )
            tel = open_run_telemetry(campaign="profile", run="reference", settings=settings)
            wait = getattr(tel, "wait_connected", None)
            if wait is not None and not wait(10.0):
                raise RuntimeError("the run's telemetry did not connect to the endpoint")
        run = TrafficRun(cfg, tel)
        profiler = Profiler(interval=interval_s)
        profiler.start()
        try:
            result = run.run()
        finally:
            profiler.stop()
    finally:
        if tel is not None:
            tel.close()
        if sub is not None:
            sub.undeclare()
        if hub is not None:
            hub.close()
    return profiler, dict(result.summary)


def main(argv: list[str] | None = None) -> int:
    p = _parser()
    a = p.parse_args(argv)
    if not 0.0 <= a.penetration <= 1.0:
        p.error(f"--penetration must be in [0, 1], got {a.penetration}")
    if not 1e-4 <= a.interval <= 0.1:
        p.error(f"--interval must be in [0.0001, 0.1] s, got {a.interval}")
    t0 = time.perf_counter()
    profiler, summary = profile_run(
        penetration=a.penetration,
        variant=a.variant,
        telemetry=a.telemetry,
        quick=a.quick,
        interval_s=a.interval,
    )
    wall = time.perf_counter() - t0
    print(profiler.output_text(unicode=True, color=sys.stdout.isatty()))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(profiler.output_html(), encoding="utf-8")
    print(
        f"run: {summary.get('duration_s')} s simulated, {summary.get('hazards')} hazards, "
        f"{summary.get('collisions')} collisions; {wall:.1f} s with the profiler; "
        f"HTML profile in {a.out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
