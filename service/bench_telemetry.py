"""Cost of live telemetry on a run: the same run with and without it, and the sample rate.

python -m service.bench_telemetry [SCENARIO] [--duration S] [--penetration P]
"""

from __future__ import annotations

import argparse
import time

from service.scenario import load_scenario, with_overrides
from service.telemetry import TelemetrySettings, endpoint_owner, open_run_telemetry
from service.traffic import RunConfig, run


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("scenario", nargs="?", default="motorway-hazards")
    p.add_argument("--duration", type=float, default=300.0)
    p.add_argument("--penetration", type=float, default=1.0)
    a = p.parse_args()
    s = with_overrides(load_scenario(a.scenario), duration_s=a.duration)
    cfg = RunConfig(scenario=s, penetration_rate=a.penetration, mu=0.8, variant="auto", seed=1)
    t0 = time.perf_counter()
    run(cfg)
    off = time.perf_counter() - t0
    for label, st in (
        ("default policy", TelemetrySettings()),
        ("every vehicle every step", TelemetrySettings(everything=True)),
    ):
        hub = endpoint_owner(st)
        tel = open_run_telemetry(campaign=None, run="bench", settings=st)
        try:
            t0 = time.perf_counter()
            run(cfg, tel)
            on = time.perf_counter() - t0
        finally:
            tel.close()
            hub.close()
        samples = getattr(tel, "published_samples", 0)
        print(
            f"{a.scenario} {a.duration:g} s at penetration {a.penetration:g}: without telemetry "
            f"{off:.2f} s, with ({label}) {on:.2f} s (+{100 * (on / off - 1):.1f} %), "
            f"{samples} vehicle samples = {samples / on:,.0f} samples/s"
        )


if __name__ == "__main__":
    main()
