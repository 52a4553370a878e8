"""Cost of a Zenoh ``put`` as a run makes them: in bursts between stretches of other work.

A run publishes once per published step: the step's batch and one sample per selected vehicle,
then ~1 ms of SUMO and assist work before the next step's burst. This measures what a ``put``
costs the publishing thread in that pattern, against the same puts back to back:

- this process owns the endpoint (a router on a free loopback port, as `fleetsafe run` does)
  and holds one subscriber on ``fleetsafe/zenoh-bench/**`` that counts what arrives;
- a child process (a run's place) opens a client session, declares one publisher per key (as
  `RunTelemetry` does per vehicle), then for each burst size k sends ``--bursts`` bursts of k
  puts of a ``--payload-bytes`` JSON-sized payload, each burst followed by ``--gap-ms`` of busy
  Python work; it reports the main thread's CPU time and wall time per put.

``python -m bench.zenoh_put [--bursts N] [--sizes 1,5,30] [--gap-ms 1.0] [--payload-bytes 600]
[--json]``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time
from typing import Any

from bench.common import ROOT, free_port

KEY_ROOT = "fleetsafe/zenoh-bench"


def _busy(seconds: float) -> None:
    """Python work on this thread for ``seconds`` of wall time (holds the GIL, as a step does)."""
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def _child(job: dict[str, Any]) -> dict[str, Any]:
    """The publishing side (run in the child process): one figure per burst size."""
    import zenoh

    from service.telemetry import TelemetrySettings, zenoh_config

    settings = TelemetrySettings(telemetry="on", zenoh_connect=job["endpoint"])
    session = zenoh.open(zenoh_config(settings, role="run"))
    try:
        time.sleep(0.3)  # the router learns of the subscriber's interest
        payload = "x" * int(job["payload_bytes"])
        sizes = [int(k) for k in job["sizes"]]
        pubs = [
            session.declare_publisher(
                f"{KEY_ROOT}/vehicle/v{i}/threat",
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.DATA_LOW,
            )
            for i in range(max(sizes))
        ]
        gap_s = float(job["gap_ms"]) / 1000.0
        bursts = int(job["bursts"])
        out: dict[str, Any] = {"burst": {}}
        for k in sizes:
            cpu = wall = 0.0
            for _ in range(bursts):
                c0, w0 = time.thread_time(), time.perf_counter()
                for pub in pubs[:k]:
                    pub.put(payload)
                cpu += time.thread_time() - c0
                wall += time.perf_counter() - w0
                _busy(gap_s)
            n = bursts * k
            out["burst"][str(k)] = {"cpu_us": cpu / n * 1e6, "wall_us": wall / n * 1e6, "puts": n}
        n = bursts * max(sizes)
        c0, w0 = time.thread_time(), time.perf_counter()
        for i in range(n):
            pubs[i % len(pubs)].put(payload)
        out["back_to_back"] = {
            "cpu_us": (time.thread_time() - c0) / n * 1e6,
            "wall_us": (time.perf_counter() - w0) / n * 1e6,
            "puts": n,
        }
        out["published"] = sum(f["puts"] for f in out["burst"].values()) + n
        return out
    finally:
        session.close()


class _Count:
    def __init__(self) -> None:
        self.n = 0
        self._lock = threading.Lock()

    def __call__(self, sample: Any) -> None:
        with self._lock:
            self.n += 1


def measure_puts(
    bursts: int = 1000, sizes: tuple[int, ...] = (1, 5, 30), gap_ms: float = 1.0, payload: int = 600
) -> dict[str, Any]:
    """Per-put cost in bursts of each size and back to back (see the module docstring)."""
    from service.telemetry import TelemetrySettings, endpoint_owner

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    hub = endpoint_owner(TelemetrySettings(telemetry="on", zenoh_connect=endpoint))
    session = getattr(hub, "session", None)
    if session is None:
        raise RuntimeError(f"could not open the Zenoh endpoint {endpoint}")
    count = _Count()
    sub = session.declare_subscriber(f"{KEY_ROOT}/**", count)
    job = {
        "endpoint": endpoint,
        "bursts": bursts,
        "sizes": list(sizes),
        "gap_ms": gap_ms,
        "payload_bytes": payload,
    }
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "bench.zenoh_put", "--child"],
            input=json.dumps(job),
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=600,
        )
        if proc.returncode != 0:
            raise RuntimeError(f"the publishing process failed: {proc.stderr[-2000:]}")
        res: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
        time.sleep(0.3)  # samples still in flight
        res["received"] = count.n
    finally:
        sub.undeclare()
        hub.close()
    res.update(gap_ms=gap_ms, payload_bytes=payload, bursts=bursts)
    return res


def _sizes(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"--sizes: {text!r} is not a list of integers") from None
    if not sizes or any(not 1 <= k <= 1000 for k in sizes):
        raise argparse.ArgumentTypeError(f"--sizes: each burst size must be in [1, 1000]: {text!r}")
    return sizes


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(
        prog="python -m bench.zenoh_put",
        description="What a Zenoh put costs the publishing thread in bursts between other work "
        "(as a run publishes) and back to back, on loopback through a router.",
    )
    p.add_argument("--bursts", type=int, default=1000, help="bursts per size, in [1, 100000]")
    p.add_argument("--sizes", type=_sizes, default=(1, 5, 30), help="burst sizes (default 1,5,30)")
    p.add_argument(
        "--gap-ms", type=float, default=1.0, help="busy work between bursts [ms], in [0, 100]"
    )
    p.add_argument("--payload-bytes", type=int, default=600, help="payload size, in [1, 65000]")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        print(json.dumps(_child(json.loads(sys.stdin.read()))), flush=True)
        return
    if not 1 <= a.bursts <= 100_000:
        p.error(f"--bursts must be in [1, 100000], got {a.bursts}")
    if not 0.0 <= a.gap_ms <= 100.0:
        p.error(f"--gap-ms must be in [0, 100], got {a.gap_ms:g}")
    if not 1 <= a.payload_bytes <= 65_000:
        p.error(f"--payload-bytes must be in [1, 65000], got {a.payload_bytes}")
    r = measure_puts(a.bursts, a.sizes, a.gap_ms, a.payload_bytes)
    if a.json:
        print(json.dumps(r, indent=2))
        return
    print(f"Zenoh put of {a.payload_bytes} B, {a.gap_ms:g} ms of other work between bursts:")
    print("  burst size   main-thread CPU per put   wall per put")
    for k, f in r["burst"].items():
        print(f"  {k:>10}   {f['cpu_us']:>17.1f} us   {f['wall_us']:>9.1f} us")
    b = r["back_to_back"]
    print(f"  back to back {b['cpu_us']:>16.1f} us   {b['wall_us']:>9.1f} us")
    print(f"published {r['published']:,}, received {r['received']:,} (congestion control DROP)")


if __name__ == "__main__":
    main()
