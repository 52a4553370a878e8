"""`fleetsafe watch`: a live view of the telemetry bus (or JSON lines for piping).

Subscribes to a key expression (default `fleetsafe/**`) through a client session connected to
the endpoint, and shows the most threatened vehicles (highest ODCA), the recent run events and
campaign progress, refreshed a few times a second; `--json` prints one JSON object per sample
instead: {"key": ..., "payload": ...}.
"""

from __future__ import annotations

import json
import sys
import time
from collections import deque
from typing import Any


def _session(connect: str) -> Any:
    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps("client"))
    cfg.insert_json5("connect/endpoints", json.dumps([e.strip() for e in connect.split(",")]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(cfg)


def watch(keyexpr: str, *, connect: str, as_json: bool, seconds: float | None) -> int:
    """Run the view until Ctrl-C or for ``seconds``; return an exit code."""
    import zenoh

    try:
        session = _session(connect)
    except Exception as exc:
        print(f"fleetsafe watch: cannot connect to {connect}: {exc}", file=sys.stderr)
        return 1
    sub = session.declare_subscriber(keyexpr, zenoh.handlers.RingChannel(1 << 16))
    deadline = None if seconds is None else time.monotonic() + seconds
    vehicles: dict[str, dict[str, Any]] = {}
    events: deque[tuple[str, dict[str, Any]]] = deque(maxlen=8)
    progress: dict[str, dict[str, Any]] = {}
    live = None
    if not as_json:
        from rich.live import Live

        live = Live(refresh_per_second=4)
        live.start()
    try:
        while deadline is None or time.monotonic() < deadline:
            got = 0
            while (sample := sub.try_recv()) is not None:
                got += 1
                key, text = str(sample.key_expr), sample.payload.to_string()
                if as_json:
                    try:
                        payload: Any = json.loads(text)
                    except ValueError:
                        payload = text
                    print(json.dumps({"key": key, "payload": payload}), flush=True)
                    continue
                doc = json.loads(text)
                kind = doc.get("type")
                if kind == "threat":
                    vehicles[f"{doc.get('run')}/{doc.get('vehicle')}"] = doc
                elif kind == "event":
                    events.append((key, doc))
                elif kind == "progress":
                    progress[str(doc.get("campaign"))] = doc
            if live is not None:
                live.update(_render(vehicles, events, progress))
            if not got:
                time.sleep(0.05)
    except KeyboardInterrupt:
        pass
    finally:
        if live is not None:
            live.stop()
        sub.undeclare()
        session.close()
    return 0


def _render(
    vehicles: dict[str, dict[str, Any]],
    events: deque[tuple[str, dict[str, Any]]],
    progress: dict[str, dict[str, Any]],
) -> Any:
    from rich.console import Group
    from rich.table import Table

    def num(v: Any) -> str:
        return "-" if v is None else f"{v:.2f}" if isinstance(v, float) else str(v)

    top = sorted(vehicles.values(), key=lambda d: -(d.get("odca") or 0.0))[:10]
    t = Table(title="Most threatened vehicles (latest sample)")
    for col in ("run", "vehicle", "mode", "speed", "gap", "TTC", "ODCA", "PDCA", "LACA R/L", "η"):
        t.add_column(col)
    for d in top:
        t.add_row(
            str(d.get("run")), str(d.get("vehicle")), str(d.get("mode")),
            num(d.get("speed_mps")), num(d.get("gap_m")), num(d.get("ttc_s")),
            num(d.get("odca")), num(d.get("pdca")),
            f"{num(d.get('laca_right'))}/{num(d.get('laca_left'))}", num(d.get("utilisation")),
        )  # fmt: skip
    e = Table(title="Recent events")
    e.add_column("key")
    e.add_column("data")
    for key, doc in events:
        e.add_row(key, json.dumps(doc.get("data", {}))[:90])
    p = Table(title="Campaign progress")
    p.add_column("campaign")
    p.add_column("counts")
    for cid, doc in progress.items():
        p.add_row(cid, json.dumps(doc.get("counts", {})))
    return Group(t, e, p)
