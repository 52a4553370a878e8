"""Load test of a real server: concurrent clients submit small campaigns and poll them.

    python -m api.loadtest [--clients 50] [--seconds 60] [--workers 2] [--json]

Starts `fleetsafe serve` on a free loopback port with a fresh data folder; each client, until
the time is up, submits a one-run campaign (motorway-hazards, 61 s simulated: ~1.5 s of work),
polls it every ``--poll-s`` until it is finished, and now and then lists campaigns. Then every
accepted campaign is waited for, the server is stopped with SIGTERM, and the store is checked
straight from its SQLite file: every accepted campaign is there with its one run, every run is
done with a summary, event rows are stored once, and the server's own metrics counted each
finished run once. Prints latency percentiles per request kind and the integrity checks; exits
1 on any request error or integrity failure.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import sqlite3
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from prometheus_client.parser import text_string_to_metric_families

from api.process import ServerProcess

KEY = "load-test-key"


@dataclass
class Tally:
    """What the clients saw."""

    latencies_s: dict[str, list[float]] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    accepted: list[str] = field(default_factory=list)
    finished: dict[str, dict[str, int]] = field(default_factory=dict)

    def note(self, kind: str, seconds: float) -> None:
        self.latencies_s.setdefault(kind, []).append(seconds)


def campaign_body(client: int, i: int, run_duration_s: float) -> dict[str, Any]:
    rng = random.Random(client * 100_003 + i)  # seeded: the same load every time
    return {
        "name": f"load {client}-{i}",
        "scenario": "motorway-hazards",
        "penetration_rates": [rng.choice([0.0, 0.25, 0.5])],
        "mu": [0.8],
        "variants": [rng.choice(["off", "auto"])],
        "seeds": [client * 10_000 + i],
        "duration_s": run_duration_s,
    }


async def _timed(
    tally: Tally, kind: str, http: httpx.AsyncClient, method: str, url: str, **kw: Any
) -> httpx.Response | None:
    t0 = time.perf_counter()
    try:
        r = await http.request(method, url, **kw)
    except httpx.HTTPError as exc:
        tally.errors.append(f"{kind}: {type(exc).__name__}: {exc}")
        return None
    tally.note(kind, time.perf_counter() - t0)
    return r


async def client_loop(
    n: int, url: str, deadline: float, tally: Tally, poll_s: float, run_duration_s: float
) -> None:
    headers = {"Authorization": f"Bearer {KEY}"}
    rng = random.Random(n)  # seeded: which polls also list campaigns
    async with httpx.AsyncClient(base_url=url, headers=headers, timeout=60) as http:
        i = 0
        while time.monotonic() < deadline:
            r = await _timed(tally, "submit", http, "POST", "/campaigns",
                             json=campaign_body(n, i, run_duration_s))  # fmt: skip
            i += 1
            if r is None:
                continue
            if r.status_code != 202:
                tally.errors.append(f"submit: {r.status_code} {r.text[:200]}")
                continue
            cid = r.json()["id"]
            tally.accepted.append(cid)
            while time.monotonic() < deadline:
                await asyncio.sleep(poll_s)
                g = await _timed(tally, "poll", http, "GET", f"/campaigns/{cid}")
                if g is None:
                    continue
                if g.status_code != 200:
                    tally.errors.append(f"poll: {g.status_code} {g.text[:200]}")
                    continue
                c = g.json()
                if c["status"] in ("done", "failed", "cancelled"):
                    tally.finished[cid] = c["progress"]
                    break
                if rng.random() < 0.2:
                    lst = await _timed(tally, "list", http, "GET", "/campaigns?limit=20")
                    if lst is not None and lst.status_code != 200:
                        tally.errors.append(f"list: {lst.status_code}")


def percentiles_ms(values: list[float]) -> dict[str, float]:
    a = np.asarray(values) * 1000.0
    return {
        "n": int(a.size),
        "p50_ms": round(float(np.percentile(a, 50)), 1),
        "p95_ms": round(float(np.percentile(a, 95)), 1),
        "p99_ms": round(float(np.percentile(a, 99)), 1),
        "max_ms": round(float(a.max()), 1),
    }


def _metric(text: str, name: str, labels: dict[str, str]) -> float:
    for fam in text_string_to_metric_families(text):
        for s in fam.samples:
            if s.name == name and s.labels == labels:
                return float(s.value)
    return 0.0


def integrity(db_path: Path, accepted: list[str], metrics_text: str) -> dict[str, Any]:
    """Checks of the store after the load (read straight from the SQLite file)."""
    with sqlite3.connect(db_path) as db:
        stored = {r[0]: r[1] for r in db.execute("SELECT id, status FROM campaigns")}
        runs = db.execute(
            "SELECT campaign_id, status, summary IS NOT NULL, attempts FROM runs"
        ).fetchall()
        per_run_events = db.execute(
            "SELECT run_id, COUNT(*), MIN(seq), MAX(seq) FROM run_events GROUP BY run_id"
        ).fetchall()
    runs_per_campaign: dict[str, int] = {}
    for cid, *_ in runs:
        runs_per_campaign[cid] = runs_per_campaign.get(cid, 0) + 1
    done = sum(1 for r in runs if r[1] == "done")
    checks = {
        "every accepted campaign is stored": set(accepted) <= set(stored),
        "no campaign stored that was not accepted": set(stored) <= set(accepted),
        "no campaign accepted twice": len(set(accepted)) == len(accepted),
        "every campaign has its one run": all(runs_per_campaign.get(c) == 1 for c in accepted),
        "every campaign is done": all(stored.get(c) == "done" for c in accepted),
        "every run is done with a summary": all(r[1] == "done" and r[2] for r in runs),
        "event rows stored once per run": all(
            lo == 0 and hi == n - 1 for _, n, lo, hi in per_run_events
        ),
        "metrics count every finished run once": (
            _metric(metrics_text, "fleetsafe_runs", {"status": "done"}) == done
            and _metric(metrics_text, "fleetsafe_run_duration_seconds_count", {"outcome": "done"})
            == done
        ),
    }
    return {"campaigns": len(stored), "runs_done": done, "checks": checks}


def run_load(
    *,
    clients: int,
    seconds: float,
    workers: int,
    data_dir: Path,
    poll_s: float = 0.5,
    run_duration_s: float = 61.0,
    drain_s: float = 900.0,
) -> dict[str, Any]:
    """Run the load against a fresh server in ``data_dir``; return the report."""
    env = {"FLEETSAFE_API_KEYS": f"submit:{KEY}", "FLEETSAFE_WORKERS": str(workers),
           "FLEETSAFE_TELEMETRY": "off", "FLEETSAFE_LOG_LEVEL": "WARNING"}  # fmt: skip
    server = ServerProcess(data_dir, env=env)
    server.start()
    tally = Tally()
    try:
        t0 = time.monotonic()
        deadline = t0 + seconds

        async def main() -> None:
            await asyncio.gather(
                *(client_loop(n, server.url, deadline, tally, poll_s, run_duration_s)
                  for n in range(clients))
            )  # fmt: skip

        asyncio.run(main())
        load_s = time.monotonic() - t0
        # drain: every accepted campaign finishes before the store is checked
        drain_until = time.monotonic() + drain_s
        while True:
            c = httpx.get(f"{server.url}/campaigns?limit=1&status=queued", timeout=30).json()
            r = httpx.get(f"{server.url}/campaigns?limit=1&status=running", timeout=30).json()
            if c["total"] + r["total"] == 0:
                break
            if time.monotonic() > drain_until:
                tally.errors.append("drain: campaigns still unfinished")
                break
            time.sleep(0.5)
        drained_s = time.monotonic() - t0
        metrics_text = httpx.get(f"{server.url}/metrics", timeout=30).text
    finally:
        server.stop()
    every = [v for vs in tally.latencies_s.values() for v in vs]
    report = {
        "clients": clients,
        "seconds": round(load_s, 1),
        "workers": workers,
        "requests": len(every),
        "requests_per_s": round(len(every) / load_s, 1),
        "errors": tally.errors[:20],
        "error_count": len(tally.errors),
        "latency": {"all": percentiles_ms(every) if every else {}}
        | {k: percentiles_ms(v) for k, v in sorted(tally.latencies_s.items())},
        "campaigns_accepted": len(tally.accepted),
        "campaigns_finished_while_polled": len(tally.finished),
        "until_all_finished_s": round(drained_s, 1),
        "store": integrity(data_dir / "fleetsafe.sqlite3", tally.accepted, metrics_text),
    }
    report["ok"] = not tally.errors and all(report["store"]["checks"].values())
    return report


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m api.loadtest", description=__doc__.split("\n")[0])
    p.add_argument("--clients", type=int, default=50, help="concurrent clients [-]")
    p.add_argument("--seconds", type=float, default=60.0, help="duration of the load [s]")
    p.add_argument("--workers", type=int, default=2, help="the server's worker processes")
    p.add_argument("--poll-s", type=float, default=0.5, help="poll interval of a client [s]")
    p.add_argument("--run-duration-s", type=float, default=61.0,
                   help="simulated time of each run [s] (> the 60 s warm-up)")  # fmt: skip
    p.add_argument("--data", type=Path, default=None, help="data folder (default: a temporary)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    args = p.parse_args(argv)
    if not (1 <= args.clients <= 1000 and 0 < args.seconds <= 3600 and args.poll_s > 0):
        p.error("--clients must be in [1, 1000], --seconds in (0, 3600], --poll-s > 0")
    with tempfile.TemporaryDirectory(prefix="fleetsafe-load-") as tmp:
        report = run_load(
            clients=args.clients, seconds=args.seconds, workers=args.workers,
            data_dir=args.data or Path(tmp) / "data", poll_s=args.poll_s,
            run_duration_s=args.run_duration_s,
        )  # fmt: skip
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"{report['clients']} clients for {report['seconds']} s against {report['workers']} "
              f"workers: {report['requests']} requests ({report['requests_per_s']}/s), "
              f"{report['error_count']} errors")  # fmt: skip
        for kind, q in report["latency"].items():
            print(f"  {kind:6s} n={q['n']:6d}  p50 {q['p50_ms']:7.1f} ms  p95 {q['p95_ms']:7.1f} ms"
                  f"  p99 {q['p99_ms']:7.1f} ms  max {q['max_ms']:7.1f} ms")  # fmt: skip
        st = report["store"]
        print(f"  campaigns accepted {report['campaigns_accepted']}, runs done {st['runs_done']}, "
              f"all finished after {report['until_all_finished_s']} s")  # fmt: skip
        for name, ok in st["checks"].items():
            print(f"  [{'ok' if ok else 'FAILED'}] {name}")
        for e in report["errors"]:
            print(f"  error: {e}", file=sys.stderr)
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
