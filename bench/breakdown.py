"""Where a run's time goes: CPU time of the main thread per part of the step loop.

Wraps the parts of `service.traffic.TrafficRun` and `service.sumo_adapter.SumoSim` with
thread-CPU timers for one run (the wrapping costs ~1 us a call). CPU time, not wall time, so
that other load on the machine does not blur the split; the threads of Zenoh are reported
separately (process CPU time minus the main thread's).
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

PARTS: dict[str, tuple[str, str]] = {
    "sumo_step": ("service.sumo_adapter:SumoSim", "step"),
    "sumo_read": ("service.sumo_adapter:SumoSim", "read"),
    "monitor": ("service.traffic:TrafficRun", "_monitor"),
    "events_control": ("service.traffic:TrafficRun", "_control"),
    "events_collisions": ("service.traffic:TrafficRun", "_collisions"),
    "hazard_start": ("service.traffic:TrafficRun", "_start_random_hazards"),
    "telemetry_build": ("service.traffic:TrafficRun", "_publish"),
    "telemetry_encode_publish": ("service.telemetry:RunTelemetry", "step"),
}
"""Name -> (module:class, method). Nested parts (the telemetry's step inside `_publish`, the
final monitoring flush) are subtracted from their caller."""
_NESTED = {"telemetry_build": "telemetry_encode_publish"}


def instrumented_run(run: Callable[[], Any]) -> tuple[Any, dict[str, float]]:
    """Call ``run()`` with the parts timed; return its result and CPU seconds per part."""
    import importlib

    acc: dict[str, float] = defaultdict(float)
    saved: list[tuple[Any, str, Any]] = []
    for name, (where, method) in PARTS.items():
        mod, cls_name = where.split(":")
        cls = getattr(importlib.import_module(mod), cls_name)
        orig = getattr(cls, method)

        def timed(*a: Any, _orig: Any = orig, _name: str = name, **k: Any) -> Any:
            t0 = time.thread_time()
            try:
                return _orig(*a, **k)
            finally:
                acc[_name] += time.thread_time() - t0

        saved.append((cls, method, orig))
        setattr(cls, method, timed)
    p0, t0, w0 = time.process_time(), time.thread_time(), time.perf_counter()
    try:
        result = run()
    finally:
        for cls, method, orig in saved:
            setattr(cls, method, orig)
    main_cpu = time.thread_time() - t0
    out = dict(acc)
    for outer, inner in _NESTED.items():
        if outer in out:
            out[outer] -= out.get(inner, 0.0)
    out["other_main_thread"] = main_cpu - sum(out.get(n, 0.0) for n in PARTS)
    out["main_thread_cpu"] = main_cpu
    out["other_threads_cpu"] = (time.process_time() - p0) - main_cpu
    out["wall"] = time.perf_counter() - w0
    return result, {k: round(v, 3) for k, v in out.items()}
