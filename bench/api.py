"""The REST API under concurrent clients: each submits a one-run campaign and polls it until
it is done; latency of every request (a real uvicorn server over HTTP, local workers)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from bench.common import ROOT, free_port

KEY = "bench-key-0123456789"
POLL_S = 0.2
"""Pause between two polls of one client [s]."""


def _percentiles(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms, dtype=np.float64)
    if a.size == 0:
        return {"n": 0, "p50_ms": float("nan"), "p99_ms": float("nan"), "max_ms": float("nan")}
    return {
        "n": int(a.size),
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
    }


def measure_api(tmp: Path, clients: int, duration_s: float) -> dict[str, Any]:
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    data = tmp / "api-data"
    env = dict(
        os.environ,
        FLEETSAFE_DATA_DIR=str(data),
        FLEETSAFE_API_KEYS=KEY,
        FLEETSAFE_WORKERS="2",
        FLEETSAFE_ZENOH_CONNECT=f"tcp/127.0.0.1:{free_port()}",
    )
    env.pop("FLEETSAFE_ZENOH_LISTEN", None)
    log = open(tmp / "api-server.log", "wb")  # closed below
    cmd = [sys.executable, "-m", "uvicorn", "--factory", "api.app:create_app",
           "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning"]  # fmt: skip
    server = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=log)
    try:
        deadline = time.monotonic() + 60.0
        while True:
            try:
                if httpx.get(url + "/health", timeout=1.0).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline or server.poll() is not None:
                raise RuntimeError(f"the API server did not come up; see {tmp / 'api-server.log'}")
            time.sleep(0.2)
        return _load(url, clients, duration_s)
    finally:
        server.terminate()
        try:
            server.wait(30)
        except subprocess.TimeoutExpired:
            server.kill()
        log.close()


def _load(url: str, clients: int, duration_s: float) -> dict[str, Any]:
    submit_ms: list[float] = []
    poll_ms: list[float] = []
    errors: list[str] = []
    lock = threading.Lock()
    barrier = threading.Barrier(clients)
    done_s: list[float] = []

    def client(i: int) -> None:
        body = {
            "name": f"bench-{i}",
            "scenario": "motorway-hazards",
            "penetration_rates": [0.25],
            "mu": [0.8],
            "variants": ["guided"],
            "seeds": [i + 1],
            "duration_s": duration_s,
        }
        headers = {"Authorization": f"Bearer {KEY}"}
        with httpx.Client(base_url=url, timeout=60.0) as http:
            barrier.wait()
            t_start = time.perf_counter()
            t0 = time.perf_counter()
            r = http.post("/campaigns", json=body, headers=headers)
            dt = 1e3 * (time.perf_counter() - t0)
            if r.status_code != 202:
                with lock:
                    errors.append(f"POST {r.status_code}: {r.text[:200]}")
                return
            with lock:
                submit_ms.append(dt)
            loc = r.headers["Location"]
            deadline = time.monotonic() + 600.0
            while time.monotonic() < deadline:
                t0 = time.perf_counter()
                g = http.get(loc)
                dt = 1e3 * (time.perf_counter() - t0)
                with lock:
                    poll_ms.append(dt)
                if g.status_code != 200:
                    with lock:
                        errors.append(f"GET {g.status_code}")
                    return
                prog = g.json().get("progress", {})
                if prog and prog.get("queued", 1) + prog.get("running", 1) == 0:
                    with lock:
                        done_s.append(time.perf_counter() - t_start)
                    return
                time.sleep(POLL_S)
            with lock:
                errors.append("campaign not done within 600 s")

    threads = [threading.Thread(target=client, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    every = submit_ms + poll_ms
    return {
        "clients": clients,
        "poll_interval_s": POLL_S,
        "campaign_duration_s": duration_s,
        "all": _percentiles(every),
        "submit": _percentiles(submit_ms),
        "poll": _percentiles(poll_ms),
        "campaigns_done": len(done_s),
        "last_done_s": max(done_s) if done_s else float("nan"),
        "errors": errors[:10],
    }
