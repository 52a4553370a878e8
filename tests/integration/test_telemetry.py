"""Live telemetry for real (service/telemetry.py): Zenoh sessions on loopback, a router hub, runs
publishing from other processes, subscribers, the latest/** queryable, the liveliness token,
runs without a router and reconnection, the publish policy, FLEETSAFE_TELEMETRY=off, the JSON
Schema and the encoding cost.

Each test uses its own free TCP port. The publishers and the subscriber of the multi-process
tests are this file run as a script (``python test_telemetry.py publish|subscribe ARGS``).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
import zenoh

from service import telemetry as tm
from service.topology import free_port

ROOT = Path(__file__).resolve().parents[2]
THIS = Path(__file__).resolve()
ENV_VARS = (
    "FLEETSAFE_TELEMETRY", "FLEETSAFE_ZENOH_MODE", "FLEETSAFE_ZENOH_LISTEN",
    "FLEETSAFE_ZENOH_CONNECT", "FLEETSAFE_ZENOH_CONFIG", "FLEETSAFE_EVERY_K_STEPS",
    "FLEETSAFE_ONLY_EQUIPPED", "FLEETSAFE_THREAT_ODCA_MIN_MPS2", "FLEETSAFE_THREAT_TTC_MAX_S",
    "FLEETSAFE_EVERYTHING",
)  # fmt: skip
INF, NAN = float("inf"), float("nan")
SPECIAL_IDS = ["car 1/a", "b*#?$", "ü-3", "plain", "~tilde", "%pct"]
"""The fleet of `special_fleet`: ids with key-expression specials, spaces and non-ASCII."""
SELECTED_PERIODIC = {"car 1/a", "plain", "~tilde"}
"""Who the default thresholds publish at a k-th step (see `special_fleet`)."""


# --------------------------------------------------------------------------- helpers
def settings(port: int, **kw: Any) -> tm.TelemetrySettings:
    return tm.TelemetrySettings(zenoh_connect=f"tcp/127.0.0.1:{port}", **kw)


def clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ENV_VARS}
    env["PYTHONPATH"] = str(ROOT)
    env.update(extra)
    return env


def client_session(port: int) -> zenoh.Session:
    """A plain Zenoh client of the hub, like any outside subscriber."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("connect/retry", '{"period_init_ms": 100, "period_max_ms": 500}')
    return zenoh.open(cfg)


def drain(sub: Any, into: list[tuple[str, str]]) -> int:
    """Move every queued sample of ``sub`` into ``into`` as (key, payload); how many moved."""
    n = 0
    while (sample := sub.try_recv()) is not None:
        into.append((str(sample.key_expr), sample.payload.to_string()))
        n += 1
    return n


def wait_for(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.01)


def _no_constant(name: str) -> Any:
    raise ValueError(f"non-strict JSON constant {name}")


_VALIDATOR: jsonschema.Draft202012Validator | None = None


def validated(payload: str) -> dict[str, Any]:
    """``payload`` parsed as strict JSON and validated against service/telemetry_schema.json."""
    global _VALIDATOR
    if _VALIDATOR is None:
        schema = json.loads(tm.SCHEMA_PATH.read_text())
        jsonschema.Draft202012Validator.check_schema(schema)
        _VALIDATOR = jsonschema.Draft202012Validator(schema)
    doc = json.loads(payload, parse_constant=_no_constant)
    errors = sorted(_VALIDATOR.iter_errors(doc), key=str)
    assert not errors, f"{payload[:300]} does not validate: {errors[0]}"
    assert doc["schema"] == tm.SCHEMA_ID
    return dict(doc)


def special_fleet(k: int = 0) -> dict[str, Any]:
    """Six vehicles at step ``k``; with the default thresholds a k-th step publishes
    `SELECTED_PERIODIC` ("plain" is in an intervention: it is published at every step)."""
    return {
        "vehicle": list(SPECIAL_IDS),
        "lane": ["main_0", "main_1", "main_0", "main_2", "main_1", "main_0"],
        "x_m": np.array([10.0, 20.0, 30.0, 40.0, 50.0, 60.0]) + 3.0 * k,
        "y_m": np.array([0.0, 3.2, 0.0, 6.4, 3.2, 0.0]),
        "speed_mps": np.full(6, 30.0),
        "accel_mps2": np.array([0.0, -1.0, 0.5, -7.0, 0.0, 0.1]),
        "equipped": np.array([True, True, False, True, True, True]),
        "leader": [None, "car 1/a", "b*#?$", "ü-3", None, "plain"],
        "gap_m": np.array([NAN, 12.0, 15.0, 4.0, INF, 30.0]),
        "ttc_s": np.array([3.0, INF, 1.0, 0.8, 8.0, 12.0]),
        "dca": np.array([2.0, NAN, 5.0, 7.5, -1.0, 0.5]),
        "odca": np.array([2.0, NAN, 5.0, 7.5, -1.0, 0.5]),
        "pdca": np.array([4.0, NAN, 6.0, 9.0, 1.0, 2.0]),
        "laca_right": np.array([-1.4, NAN, -2.0, -3.0, INF, -1.0]),
        "laca_left": np.array([10.0, NAN, 2.0, 3.0, -INF, 1.0]),
        "utilisation": np.array([0.1, 0.0, 0.2, 0.95, 0.0, 0.05]),
        "guidance_torque_nm": np.array([0.0, 0.0, 0.0, 2.5, 0.0, 0.0]),
        "cooperation_state": np.array([0, 1, 2, 3, 4, 7]),
        "mode": ["manual", "manual", "manual", "automatic", "guidance", "manual"],
        "intervening": np.array([False, False, False, True, False, False]),
    }


def fleet(n: int, seed: int = 0) -> dict[str, Any]:
    """A synthetic all-equipped fleet of ``n`` vehicles: ODCA ~ N(-0.2, 1) m/s^2 (2 % unknown),
    TTC finite for 10 % (0.5-30 s): the default policy selects ~4 % at a k-th step (~15 % with
    an ODCA bound of 1 m/s^2, the default before)."""
    rng = np.random.default_rng(seed)
    ids = [f"flow.{i}" for i in range(n)]
    odca = rng.normal(-0.2, 1.0, n)
    odca[rng.random(n) < 0.02] = np.nan
    ttc = np.full(n, np.inf)
    closing = rng.random(n) < 0.1
    ttc[closing] = rng.uniform(0.5, 30.0, int(closing.sum()))
    intervening = np.zeros(n, dtype=bool)
    intervening[:3] = True
    return {
        "vehicle": ids,
        "lane": [f"main_{i % 3}" for i in range(n)],
        "x_m": rng.uniform(0.0, 5000.0, n),
        "y_m": rng.choice([0.0, 3.2, 6.4], n),
        "speed_mps": rng.uniform(20.0, 36.0, n),
        "accel_mps2": rng.normal(0.0, 0.5, n),
        "equipped": np.ones(n, dtype=bool),
        "leader": [None, *ids[:-1]],
        "gap_m": rng.uniform(5.0, 80.0, n),
        "ttc_s": ttc,
        "dca": odca.copy(),
        "odca": odca,
        "pdca": odca + 3.0,
        "laca_right": rng.normal(-2.0, 1.0, n),
        "laca_left": rng.normal(2.0, 1.0, n),
        "utilisation": rng.uniform(0.0, 0.3, n),
        "guidance_torque_nm": np.where(intervening, 2.0, 0.0),
        "cooperation_state": np.where(intervening, 2, 0),
        "mode": ["guidance" if i < 3 else "manual" for i in range(n)],
        "intervening": intervening,
    }


EVENTS: list[tuple[str, dict[str, Any]]] = [
    ("hazard_start", {"time_s": 0.2, "vehicle": "b*#?$", "decel_mps2": np.float64(7.2)}),
    ("intervention_start", {"time_s": 0.3, "vehicle": "plain", "side": "right"}),
    ("collision", {"time_s": 0.4, "a": "plain", "b": "ü-3", "rel_speed_mps": np.inf}),
    ("intervention_end", {"vehicle": "plain", "outcome": "collision"}),
    ("run_end", {"summary": {"collisions": np.int64(1), "ttc_p5_s": np.nan, "ok": True}}),
]


def publish_main(args: dict[str, Any]) -> None:
    """A run in its own process: connect, wait for a subscriber, publish, close."""
    st = settings(args["port"], **args.get("settings", {}))
    tel = tm.open_run_telemetry(campaign=args["campaign"], run=args["run"], settings=st)
    assert isinstance(tel, tm.RunTelemetry)
    if not tel.wait_connected(10.0):
        sys.exit("no connection to the hub")
    wait_for(tel.matched, 10.0, "a subscriber")
    for k in range(args["steps"]):
        tel.step(0.1 * k, k, special_fleet(k))
        time.sleep(0.005)
    for kind, payload in EVENTS:
        tel.event(kind, payload)
    tel.close()
    print(json.dumps({"samples": tel.published_samples, "steps": tel.published_steps}))


def subscribe_main(args: dict[str, Any]) -> None:
    """A subscriber in its own process: every fleetsafe sample until each run has ended."""
    session = client_session(args["port"])
    sub = session.declare_subscriber("fleetsafe/**", zenoh.handlers.RingChannel(1 << 16))
    print("ready", flush=True)
    got: list[tuple[str, str]] = []
    ended: set[str] = set()
    deadline = time.monotonic() + args["timeout_s"]
    while len(ended) < args["runs"] and time.monotonic() < deadline:
        if not drain(sub, got):
            time.sleep(0.005)
        ended = {json.loads(p)["run"] for k, p in got if k.endswith("/event/run_end")}
    sub.undeclare()
    session.close()
    print(json.dumps(got))


def spawn(role: str, args: dict[str, Any]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, str(THIS), role, json.dumps(args)],
        cwd=ROOT,
        env=clean_env(),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def finish(proc: subprocess.Popen[str], timeout_s: float = 30.0) -> str:
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f"{proc.args!r} timed out: {err[-2000:]}") from None
    assert proc.returncode == 0, f"{proc.args!r} exited {proc.returncode}: {err[-2000:]}"
    return out


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(autouse=True)
def _no_fleetsafe_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ENV_VARS:
        monkeypatch.delenv(name, raising=False)


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def hub(port: int) -> Iterator[tm.Hub]:
    h = tm.endpoint_owner(settings(port))
    assert isinstance(h, tm.Hub) and h.mode == "router"
    yield h
    h.close()


@pytest.fixture
def client(hub: tm.Hub, port: int) -> Iterator[zenoh.Session]:
    s = client_session(port)
    yield s
    s.close()


# --------------------------------------------------------------------------- tests
def test_samples_from_a_run_process_reach_a_subscriber_and_validate(
    hub: tm.Hub, client: zenoh.Session, port: int
) -> None:
    """A run in another process publishes through the router; every payload (threat, step,
    event, progress) received over Zenoh validates against the JSON Schema."""
    sub = client.declare_subscriber("fleetsafe/**", zenoh.handlers.RingChannel(1 << 16))
    steps = 6
    proc = spawn(
        "publish",
        {"port": port, "campaign": "camp 1", "run": "run/7", "steps": steps,
         "settings": {"every_k_steps": 2}},
    )  # fmt: skip
    got: list[tuple[str, str]] = []
    wait_for(
        lambda: drain(sub, got) >= 0 and any(k.endswith("/event/run_end") for k, _ in got),
        20.0,
        "the run_end event",
    )
    stats = json.loads(finish(proc))
    hub.progress("camp 1", {"done": 3, "failed": 0, "total": 8})
    wait_for(
        lambda: drain(sub, got) >= 0 and any("/progress" in k for k, _ in got), 10.0, "progress"
    )
    sub.undeclare()

    docs = [(key, validated(payload)) for key, payload in got]
    prefix = "fleetsafe/camp%201/run%2F7"
    threat = [(k, d) for k, d in docs if d["type"] == "threat"]
    batches = [d for _, d in docs if d["type"] == "step"]
    events = [(k, d) for k, d in docs if d["type"] == "event"]
    progress = [(k, d) for k, d in docs if d["type"] == "progress"]

    # Threat samples: the k-th steps' selection plus the intervening vehicle at every step.
    expected = [
        (k, vid) for k in range(steps) for vid in SPECIAL_IDS
        if vid == "plain" or (k % 2 == 0 and vid in SELECTED_PERIODIC)
    ]  # fmt: skip
    assert sorted((d["step_index"], d["vehicle"]) for _, d in threat) == sorted(expected)
    assert stats["samples"] == len(expected)
    for key, d in threat:
        chunk = key.removeprefix(f"{prefix}/vehicle/").removesuffix("/threat")
        assert tm.unescape_chunk(chunk) == d["vehicle"]
        assert key == tm.threat_key("camp 1", "run/7", d["vehicle"])
        assert (d["campaign"], d["run"]) == ("camp 1", "run/7")
    car = next(d for _, d in threat if d["vehicle"] == "car 1/a" and d["step_index"] == 2)
    assert car["x_m"] == pytest.approx(16.0) and car["time_s"] == pytest.approx(0.2)
    assert car["gap_m"] is None and car["leader"] is None and car["cooperation_state"] is None
    plain = next(d for _, d in threat if d["vehicle"] == "plain")
    assert plain["mode"] == "automatic" and plain["intervening"] and plain["cooperation_state"] == 3
    tilde = next(d for _, d in threat if d["vehicle"] == "~tilde")
    assert tilde["laca_right"] is None and tilde["laca_left"] is None and tilde["gap_m"] is None

    # Batches: one per step, each with the vehicles published at that step.
    assert sorted(d["step_index"] for d in batches) == list(range(steps))
    for d in batches:
        assert d["n_vehicles"] == 6
        want = {vid for k, vid in expected if k == d["step_index"]}
        assert {e["vehicle"] for e in d["vehicles"]} == want

    # Events, reliable: all five kinds, in order, numpy values and inf made JSON.
    assert [d["kind"] for _, d in events] == [kind for kind, _ in EVENTS]
    assert [k for k, _ in events] == [f"{prefix}/event/{kind}" for kind, _ in EVENTS]
    collision = next(d for _, d in events if d["kind"] == "collision")
    assert collision["data"]["rel_speed_mps"] is None and collision["time_s"] == 0.4
    end = next(d for _, d in events if d["kind"] == "run_end")
    assert end["data"]["summary"] == {"collisions": 1, "ttc_p5_s": None, "ok": True}
    assert end["time_s"] == pytest.approx(0.1 * (steps - 1))  # the last step's time
    assert [k for k, _ in progress] == ["fleetsafe/camp%201/progress"]
    assert progress[0][1]["counts"] == {"done": 3, "failed": 0, "total": 8}


def test_two_run_processes_one_subscriber_process(hub: tm.Hub, port: int) -> None:
    """Two runs in two processes, a subscriber in a third, all clients of the router: the
    subscriber sees both runs' samples."""
    sub = spawn("subscribe", {"port": port, "runs": 2, "timeout_s": 25.0})
    assert sub.stdout is not None
    assert sub.stdout.readline().strip() == "ready"
    pubs = [
        spawn("publish", {"port": port, "campaign": "c2", "run": run, "steps": 5})
        for run in ("run-a", "run-b")
    ]
    for p in pubs:
        finish(p)
    got = json.loads(finish(sub))
    seen: dict[tuple[str, str], int] = {}
    for key, payload in got:
        d = validated(payload)
        assert key.startswith(f"fleetsafe/c2/{d['run']}/")
        seen[(d["run"], d["type"])] = seen.get((d["run"], d["type"]), 0) + 1
    for run in ("run-a", "run-b"):
        # every_k_steps=5 (default) over 5 steps: step 0 publishes 3 vehicles, steps 1-4 "plain"
        assert seen[(run, "threat")] == 3 + 4
        assert seen[(run, "step")] == 5
        assert seen[(run, "event")] == len(EVENTS)


def test_latest_queryable_and_liveliness_token(
    hub: tm.Hub, client: zenoh.Session, port: int
) -> None:
    """latest/** answers each vehicle's latest sample (and the latest batch); the alive token
    is visible while the run is open and gone after close()."""
    alive = tm.alive_key("local", "r 3")
    tokens = client.liveliness().declare_subscriber(alive, zenoh.handlers.RingChannel(64))
    tel = tm.open_run_telemetry(campaign=None, run="r 3", settings=settings(port))
    assert isinstance(tel, tm.RunTelemetry) and tel.wait_connected(10.0)
    for k in range(4):
        tel.step(0.1 * k, k, special_fleet(k))  # k-th steps: 0 (the default every 5th)

    def get(selector: str) -> dict[str, dict[str, Any]]:
        return {
            str(r.ok.key_expr): validated(r.ok.payload.to_string())
            for r in client.get(selector, timeout=5.0)
            if r.ok is not None
        }

    prefix = "fleetsafe/local/r%203/latest"
    wait_for(lambda: len(get(f"{prefix}/**")) > 0, 10.0, "the queryable")
    everything = get(f"{prefix}/**")
    assert set(everything) == {f"{prefix}/step"} | {
        tm.latest_key("local", "r 3", vid) for vid in SELECTED_PERIODIC
    }
    latest = {d["vehicle"]: d for k, d in everything.items() if "/vehicle/" in k}
    assert latest["plain"]["step_index"] == 3 and latest["plain"]["x_m"] == pytest.approx(49.0)
    assert latest["car 1/a"]["step_index"] == 0 and latest["car 1/a"]["type"] == "threat"
    assert everything[f"{prefix}/step"]["step_index"] == 3
    one = get(tm.latest_key("local", "r 3", "car 1/a"))
    assert list(one) == [f"{prefix}/vehicle/car%201%2Fa"]
    assert one[f"{prefix}/vehicle/car%201%2Fa"] == latest["car 1/a"]
    assert set(get(f"{prefix}/vehicle/*")) == set(everything) - {f"{prefix}/step"}
    assert get(tm.latest_key("local", "r 3", "b*#?$")) == {}  # never published

    def alive_now() -> list[str]:
        return [str(r.ok.key_expr) for r in client.liveliness().get(alive, timeout=2.0) if r.ok]

    wait_for(lambda: alive_now() == ["fleetsafe/local/r%203/alive"], 5.0, "the token")
    tel.close()
    tel.close()  # idempotent
    tel.step(1.0, 10, special_fleet())  # no-ops after close
    tel.event("run_end", {})
    wait_for(lambda: alive_now() == [], 5.0, "the token to go")
    kinds: list[zenoh.SampleKind] = []

    def token_deleted() -> bool:
        while (s := tokens.try_recv()) is not None:
            kinds.append(s.kind)
        return zenoh.SampleKind.DELETE in kinds

    wait_for(token_deleted, 5.0, "the liveliness DELETE")
    assert kinds[0] == zenoh.SampleKind.PUT
    tokens.undeclare()


def _latest_answers(client: zenoh.Session, run: str) -> dict[str, str]:
    return {
        str(r.ok.key_expr): r.ok.payload.to_string()
        for r in client.get(f"fleetsafe/local/{tm.escape_chunk(run)}/latest/**", timeout=5.0)
        if r.ok is not None
    }


def test_with_no_subscriber_nothing_is_written_or_put_and_latest_answers_the_same(
    hub: tm.Hub, client: zenoh.Session, port: int
) -> None:
    """While no subscriber matches any of a run's keys, its steps are neither encoded nor put
    (`unheard_steps`); latest/** still answers each vehicle's latest sample and the latest
    batch, the same bytes as when a subscriber listened. A subscriber that comes gets the
    next steps."""
    steps = [(0.1 * k, 5 * (k // 2) + k % 2, special_fleet(k)) for k in range(6)]

    def run_steps(tel: tm.RunTelemetry) -> None:
        for t, k, v in steps:
            tel.step(t, k, v, hold=True)
        tel.flush()

    quiet = tm.RunTelemetry(campaign=None, run="q", settings=settings(port))
    try:
        assert quiet.wait_connected(10.0) and not quiet.heard()
        run_steps(quiet)
        assert quiet.published_steps == quiet.published_samples == 0
        assert quiet.unheard_steps == len(steps)
        wait_for(lambda: len(_latest_answers(client, "q")) > 0, 10.0, "the queryable")
        unheard = _latest_answers(client, "q")
        assert _latest_answers(client, "q") == unheard  # written once, kept
    finally:
        quiet.close()
    sub = client.declare_subscriber("fleetsafe/local/q/**", zenoh.handlers.RingChannel(1 << 10))
    got: list[tuple[str, str]] = []
    loud = tm.RunTelemetry(campaign=None, run="q", settings=settings(port))
    try:
        assert loud.wait_connected(10.0)
        wait_for(loud.heard, 10.0, "the subscriber")
        run_steps(loud)
        assert loud.unheard_steps == 0 and loud.published_steps == len(steps)
        heard = _latest_answers(client, "q")
        wait_for(lambda: drain(sub, got) == 0 and len(got) >= loud.published_samples, 10.0,
                 "the samples")  # fmt: skip
    finally:
        loud.close()
        sub.undeclare()
    assert unheard == heard and len(heard) == 1 + len(SELECTED_PERIODIC)
    last = {k.replace("/vehicle/", "/latest/vehicle/").removesuffix("/threat"): p
            for k, p in got if "/vehicle/" in k}  # fmt: skip
    assert {k: p for k, p in heard.items() if "/vehicle/" in k} == last


def test_a_subscriber_that_comes_mid_run_gets_the_next_steps(
    hub: tm.Hub, client: zenoh.Session, port: int
) -> None:
    tel = tm.RunTelemetry(campaign=None, run="late", settings=settings(port, everything=True))
    try:
        assert tel.wait_connected(10.0)
        tel.step(0.0, 0, special_fleet(0))
        assert tel.unheard_steps == 1 and tel.published_steps == 0
        sub = client.declare_subscriber("fleetsafe/local/late/step", zenoh.handlers.RingChannel(64))
        wait_for(tel.heard, 10.0, "the subscriber")
        tel.step(0.1, 1, special_fleet(1))
        got: list[tuple[str, str]] = []
        wait_for(lambda: drain(sub, got) >= 0 and len(got) == 1, 10.0, "the step")
        assert json.loads(got[0][1])["step_index"] == 1 and tel.published_steps == 1
        sub.undeclare()
        wait_for(lambda: not tel.heard(), 10.0, "the subscriber to go")
        tel.step(0.2, 2, special_fleet(2))
        assert tel.unheard_steps == 2
    finally:
        tel.close()


def test_steps_notice_a_subscriber_within_the_heard_interval_on_their_own(
    hub: tm.Hub, client: zenoh.Session, port: int
) -> None:
    """`step` takes Zenoh's answer on whether anyone listens for `_HEARD_FOR_S`, then asks
    again: a subscriber that comes while nobody calls `heard` gets the steps from then on."""
    tel = tm.RunTelemetry(campaign=None, run="quietly", settings=settings(port, everything=True))
    try:
        assert tel.wait_connected(10.0)
        tel.step(0.0, 0, special_fleet(0))
        assert tel.unheard_steps == 1
        sub = client.declare_subscriber(
            "fleetsafe/local/quietly/step", zenoh.handlers.RingChannel(64)
        )
        # Zenoh knows of the subscriber (asked without `heard`, which would refresh `step`'s).
        wait_for(lambda: tm._matching(tel._probe, unknown=False), 10.0, "the subscriber")
        time.sleep(tm._HEARD_FOR_S + 0.01)
        tel.step(0.1, 1, special_fleet(1))
        assert tel.unheard_steps == 1 and tel.published_steps == 1
        got: list[tuple[str, str]] = []
        wait_for(lambda: drain(sub, got) >= 0 and len(got) == 1, 10.0, "the step")
        assert json.loads(got[0][1])["step_index"] == 1
        sub.undeclare()
    finally:
        tel.close()


def test_held_steps_go_out_together_in_order_before_an_event(
    hub: tm.Hub, client: zenoh.Session, port: int
) -> None:
    """step(..., hold=True) (a run's steps): the puts wait, up to `_HOLD_STEPS` steps, and
    then go out in the order they came; an event sends the held steps first; the latest/**
    queryable answers a held step at once; a step without hold goes out at once."""
    sub = client.declare_subscriber("fleetsafe/local/held/**", zenoh.handlers.FifoChannel(4096))
    tel = tm.RunTelemetry(campaign=None, run="held", settings=settings(port))
    try:
        assert tel.wait_connected(10.0)
        wait_for(tel.matched, 10.0, "the subscriber")
        tel.step(0.0, 0, special_fleet(0), hold=True)
        tel.step(0.1, 1, special_fleet(1), hold=True)
        assert tel.published_steps == 0  # held, not handed to Zenoh yet
        got: list[tuple[str, str]] = []
        time.sleep(0.3)
        drain(sub, got)
        assert got == []
        answers = list(client.get("fleetsafe/local/held/latest/step", timeout=5.0))
        assert validated(answers[0].ok.payload.to_string())["step_index"] == 1
        tel.event("collision", {"time_s": 0.1, "vehicle_a": "plain"})
        assert tel.published_steps == 2
        wait_for(
            lambda: (
                drain(sub, got) >= 0
                and any("/event/" in k for k, _ in got)
                and sum(k.endswith("/step") for k, _ in got) == 2
            ),
            10.0,
            "the event and the two held steps",
        )
        steps = [validated(p)["step_index"] for k, p in got if k.endswith("/step")]
        assert steps == [0, 1]
        plain = [validated(p)["step_index"] for k, p in got if k.endswith("/vehicle/plain/threat")]
        assert plain == [0, 1]  # in an intervention: published at both steps, in order
        # A full hold goes out by itself; the steps of one key stay in order.
        for k in range(2, 2 + tm._HOLD_STEPS):
            tel.step(0.1 * k, k, special_fleet(k), hold=True)
        assert tel.published_steps == 2 + tm._HOLD_STEPS
        tel.step(5.0, 50, special_fleet(), hold=True)
        tel.step(5.1, 51, special_fleet())  # without hold: both at once
        assert tel.published_steps == 4 + tm._HOLD_STEPS
        wait_for(
            lambda: (
                drain(sub, got) >= 0
                and sum(k.endswith("/step") for k, _ in got) == 4 + tm._HOLD_STEPS
            ),
            10.0,
            "every step",
        )
        steps = [validated(p)["step_index"] for k, p in got if k.endswith("/step")]
        assert steps == [0, 1, *range(2, 2 + tm._HOLD_STEPS), 50, 51]
        tel.step(6.0, 60, special_fleet(), hold=True)
    finally:
        tel.close()  # sends the held step before the session closes
    assert tel.published_steps == 5 + tm._HOLD_STEPS


def test_past_the_publisher_cap_only_the_vehicles_gone_are_undeclared(
    hub: tm.Hub, client: zenoh.Session, port: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A long run declares more per-vehicle publishers than `_MAX_VEHICLE_PUBLISHERS`: those
    of vehicles that left are undeclared, not those of vehicles still there but not published
    at that step (they would be declared again at their next sample)."""
    monkeypatch.setattr(tm, "_MAX_VEHICLE_PUBLISHERS", 4)
    sub = client.declare_subscriber("fleetsafe/**", zenoh.handlers.RingChannel(1 << 10))
    tel = tm.RunTelemetry(campaign=None, run="cap", settings=settings(port, everything=True))
    try:
        assert tel.wait_connected(10.0)
        wait_for(tel.heard, 10.0, "the subscriber")
        first = fleet(10)
        tel.step(0.0, 0, first)  # every vehicle published: 10 publishers
        assert len(tel._vehicle_pubs) == 10
        # Eight of them left; one new vehicle, published alone (a policy's selection).
        stay, new = first["vehicle"][:2], "flow.new"
        one = {**fleet(1), "vehicle": [new]}
        tel.step(0.1, 1, one, n_vehicles=3, selected=True, present=[*stay, new])
        assert set(tel._vehicle_pubs) == {*stay, new}
    finally:
        tel.close()
        sub.undeclare()


def test_policy_select_is_vectorised_and_follows_the_rules(monkeypatch: pytest.MonkeyPatch) -> None:
    eq = np.array([True, True, True, False, True, True, False])
    odca = np.array([3.5, 2.5, np.nan, 9.0, -2.0, 3.0, 0.0])
    ttc = np.array([np.inf, 12.0, 4.0, 1.0, 9.99, np.nan, 30.0])
    iv = np.array([False, False, False, False, False, False, True])
    p = tm.PublishPolicy()  # the default: odca > 3 or ttc < 10, equipped, every 5th step
    assert p == tm.PublishPolicy.from_settings(tm.TelemetrySettings())
    assert p.select(0, eq, odca, ttc, iv).tolist() == [1, 0, 1, 0, 1, 0, 1]
    assert p.select(10, eq, odca, ttc, iv).dtype == np.bool_
    assert p.select(3, eq, odca, ttc, iv).tolist() == [0, 0, 0, 0, 0, 0, 1]
    everyone = tm.PublishPolicy(only_equipped=False)
    assert everyone.select(5, eq, odca, ttc, iv).tolist() == [1, 0, 1, 1, 1, 0, 1]
    no_threshold = tm.PublishPolicy(ttc_max_s=np.inf, every_k_steps=2)
    assert not no_threshold.threat_filter
    assert no_threshold.select(4, eq, odca, ttc, iv).tolist() == [1, 1, 1, 0, 1, 1, 1]
    assert no_threshold.select(5, eq, odca, ttc, iv).tolist() == [0, 0, 0, 0, 0, 0, 1]
    assert tm.PublishPolicy(everything=True).select(7, eq, odca, ttc, iv).all()
    assert tm.PublishPolicy(everything=True).periodic(7) and not p.periodic(7)
    with pytest.raises(ValueError):
        tm.PublishPolicy(every_k_steps=0)
    # Vectorised: a large fleet agrees with the rules written element by element.
    n = 100_000
    rng = np.random.default_rng(4)
    eq_n, iv_n = rng.random(n) < 0.5, rng.random(n) < 0.01
    odca_n = np.where(rng.random(n) < 0.05, np.nan, rng.normal(0.0, 3.0, n))
    ttc_n = np.where(rng.random(n) < 0.7, np.inf, rng.uniform(0.0, 40.0, n))
    t0 = time.perf_counter()
    got = p.select(0, eq_n, odca_n, ttc_n, iv_n)
    assert time.perf_counter() - t0 < 0.05  # ~1 ms: no Python loop over vehicles
    with np.errstate(invalid="ignore"):
        want = iv_n | (eq_n & ((odca_n > 3.0) | (ttc_n < 10.0)))
    assert np.array_equal(got, want)
    # Settings from the environment.
    monkeypatch.setenv("FLEETSAFE_EVERY_K_STEPS", "3")
    monkeypatch.setenv("FLEETSAFE_ONLY_EQUIPPED", "false")
    monkeypatch.setenv("FLEETSAFE_THREAT_TTC_MAX_S", "inf")
    monkeypatch.setenv("FLEETSAFE_ZENOH_MODE", "PEER")
    monkeypatch.setenv("FLEETSAFE_ZENOH_CONNECT", "tcp/10.0.0.1:7447, tcp/10.0.0.2:7447")
    s = tm.TelemetrySettings()
    assert (s.every_k_steps, s.only_equipped, s.zenoh_mode) == (3, False, "peer")
    assert tm.PublishPolicy.from_settings(s) == tm.PublishPolicy(3, False, 3.0, np.inf, False)
    cfg = tm.zenoh_config(s, role="run")
    assert json.loads(cfg.get_json("mode")) == "peer"
    two = ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert json.loads(cfg.get_json("connect/endpoints")) == two
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    router = tm.zenoh_config(s, role="router")
    assert json.loads(router.get_json("mode")) == "router"
    assert json.loads(router.get_json("listen/endpoints")) == two
    monkeypatch.setenv("FLEETSAFE_ZENOH_CONFIG", "/nonexistent/zenoh.json5")
    with pytest.raises(ValueError, match="no such Zenoh configuration file"):
        tm.TelemetrySettings()


def test_policy_select_rows_is_select_from_the_rows_that_can_pass() -> None:
    """`PublishPolicy.select_rows` (the runs' sparse form: the monitored rows and the
    interventions only) gives `select`'s rows wherever it answers, and answers for every
    step of a policy that picks from the equipped with a threat filter."""
    rng = np.random.default_rng(5)
    policies = [
        tm.PublishPolicy(),
        tm.PublishPolicy(every_k_steps=3, odca_min_mps2=0.5, ttc_max_s=4.0),
        tm.PublishPolicy(only_equipped=False),
        tm.PublishPolicy(ttc_max_s=np.inf),
        tm.PublishPolicy(everything=True),
    ]
    answered = 0
    for trial in range(400):
        n = int(rng.integers(0, 60))
        eq = rng.random(n) < 0.4
        known = np.flatnonzero(eq & (rng.random(n) < 0.8))  # equipped with a leader
        odca_k = np.where(rng.random(known.size) < 0.1, np.nan, rng.normal(0.5, 1.5, known.size))
        ttc_k = np.where(rng.random(known.size) < 0.5, np.inf, rng.uniform(0, 30, known.size))
        odca, ttc = np.full(n, np.nan), np.full(n, np.nan)
        odca[known], ttc[known] = odca_k, ttc_k
        iv_rows = rng.choice(n, int(rng.integers(0, min(n, 4) + 1)), replace=False).tolist()
        iv = np.zeros(n, np.bool_)
        iv[iv_rows] = True
        pol = policies[trial % len(policies)]
        k = int(rng.integers(0, 12))
        got = pol.select_rows(k, known, odca_k, ttc_k, iv_rows)
        if got is None:
            assert pol.periodic(k)
            assert pol.everything or not pol.only_equipped or not pol.threat_filter
            continue
        answered += 1
        assert got.dtype == np.int64
        assert got.tolist() == np.flatnonzero(pol.select(k, eq, odca, ttc, iv)).tolist()
    assert answered > 200


def test_escaping_is_deterministic_reversible_and_makes_valid_keys() -> None:
    ids = [*SPECIAL_IDS, "", "a/b/c", "**", "$*", "@admin", "x?y=1#z", "a b", ".", "..", "%2F"]
    chunks = [tm.escape_chunk(i) for i in ids]
    assert len(set(chunks)) == len(ids)
    for i, c in zip(ids, chunks, strict=True):
        assert tm.unescape_chunk(c) == i and tm.escape_chunk(i) == c
        assert not set(c) & set("/*$#? @~") or c == "~"
        key = tm.threat_key(i or "local", i or "r", i)
        assert str(zenoh.KeyExpr(key)) == key  # valid and canonical
    assert tm.escape_chunk("car 1/a") == "car%201%2Fa" and tm.escape_chunk("") == "~"
    assert tm.step_key("c", "r") == "fleetsafe/c/r/step"
    assert tm.event_key("c", "r", "collision") == "fleetsafe/c/r/event/collision"
    assert tm.progress_key("c") == "fleetsafe/c/progress"
    assert tm.latest_key("c", "r") == "fleetsafe/c/r/latest/step"


def test_telemetry_off_is_null_and_never_imports_zenoh() -> None:
    code = (
        "import sys\n"
        "import numpy as np\n"
        "from service import telemetry as tm\n"
        "t = tm.open_run_telemetry(campaign=None, run='r')\n"
        "assert isinstance(t, tm.NullTelemetry) and t.campaign == 'local', t\n"
        "assert not t.wants_step(0, True)\n"
        "t.step(0.0, 0, {'vehicle': ['a']})\n"
        "t.event('collision', {'a': 1})\n"
        "t.close()\n"
        "h = tm.endpoint_owner()\n"
        "assert isinstance(h, tm.NullHub), h\n"
        "h.progress('c', {'done': 1})\n"
        "h.close()\n"
        "assert 'zenoh' not in sys.modules\n"
        "print('ok')\n"
    )
    for value in ("off", "OFF", "false", "0"):
        out = subprocess.run(
            [sys.executable, "-c", code],
            cwd=ROOT,
            env=clean_env(FLEETSAFE_TELEMETRY=value),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


@pytest.mark.serial  # wall-time bounds: run alone (see the Makefile's unit)
def test_no_router_never_blocks_then_telemetry_resumes(port: int) -> None:
    """Without a router a client run cannot open a session: step() goes on, quickly and
    without raising, and telemetry starts once the router appears; when the router dies and
    comes back, the client session reconnects by itself and samples flow again."""
    st = settings(port)
    t0 = time.perf_counter()
    tel = tm.RunTelemetry(campaign="c5", run="r5", settings=st)
    assert time.perf_counter() - t0 < 3.0 and not tel.connected
    big = fleet(1000, seed=5)
    t0 = time.perf_counter()
    for k in range(200):
        tel.step(0.1 * k, k, big)
        if k == 100:
            tel.event("hazard_start", {"k": k})
    elapsed = time.perf_counter() - t0
    assert elapsed < 5.0, f"200 steps of 1000 vehicles without a router took {elapsed:.2f} s"
    assert tel.published_samples == 0

    hub = tm.endpoint_owner(st)
    sub_session = client_session(port)
    try:
        sub = sub_session.declare_subscriber("fleetsafe/c5/r5/**", zenoh.handlers.RingChannel(4096))
        got: list[tuple[str, str]] = []
        k = 200

        def step_until(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
            nonlocal k
            deadline = time.monotonic() + timeout_s
            while not cond():
                assert time.monotonic() < deadline, f"timed out waiting for {what}"
                tel.step(0.1 * k, k, big)
                k += 1
                drain(sub, got)
                time.sleep(0.01)

        step_until(lambda: any(key.endswith("/threat") for key, _ in got), 15.0, "samples")
        assert tel.connected
        validated(got[-1][1])

        hub.close()  # the router goes away: the run goes on
        t0 = time.perf_counter()
        for _ in range(50):
            tel.step(0.1 * k, k, big)
            k += 1
        assert time.perf_counter() - t0 < 3.0
        restart_k = k
        hub = tm.endpoint_owner(st)
        assert isinstance(hub, tm.Hub) and hub.mode == "router"
        got.clear()

        def after_restart() -> bool:
            return any(json.loads(p)["step_index"] > restart_k for _, p in got)

        step_until(after_restart, 15.0, "samples after the router restarted")
    finally:
        tel.close()
        sub_session.close()
        hub.close()


def test_peer_mode_from_a_zenoh_config_file(port: int, tmp_path: Path) -> None:
    """FLEETSAFE_ZENOH_CONFIG: a JSON5 file (here: a peer) is the base configuration. A peer
    opens without a router and connects to it in the background once it is there."""
    path = tmp_path / "zenoh.json5"
    path.write_text(
        "{\n  // a peer that reaches the hub\n  mode: 'peer',\n"
        f"  connect: {{ endpoints: ['tcp/127.0.0.1:{port}'] }},\n"
        "  listen: { endpoints: [] },\n  scouting: { multicast: { enabled: false } },\n}\n"
    )
    st = tm.TelemetrySettings(zenoh_config=str(path))
    assert json.loads(tm.zenoh_config(st, role="run").get_json("mode")) == "peer"
    tel = tm.open_run_telemetry(campaign=None, run="peer-run", settings=st)
    assert isinstance(tel, tm.RunTelemetry)
    hub = tm.endpoint_owner(settings(port))
    sub_session = client_session(port)
    try:
        assert tel.connected  # a peer's session opens at once
        sub = sub_session.declare_subscriber(
            "fleetsafe/local/peer-run/**", zenoh.handlers.RingChannel(256)
        )
        wait_for(tel.matched, 10.0, "the peer to reach the router and see the subscriber")
        tel.step(0.0, 0, special_fleet())
        got: list[tuple[str, str]] = []
        wait_for(lambda: drain(sub, got) >= 0 and len(got) >= 4, 10.0, "the peer's samples")
        assert {validated(p)["type"] for _, p in got} == {"step", "threat"}
    finally:
        tel.close()
        sub_session.close()
        hub.close()


def test_encoding_cost_per_1000_vehicles(
    hub: tm.Hub, client: zenoh.Session, port: int, capsys: pytest.CaptureFixture[str]
) -> None:
    """step() for 1000 all-equipped vehicles, a subscriber listening: the default policy's cost
    per step, and publishing everything at every step for comparison (loose bounds only)."""
    sub = client.declare_subscriber("fleetsafe/**", zenoh.handlers.RingChannel(1 << 12))
    big = fleet(1000, seed=6)
    lines = []
    for name, kw in (("default", {}), ("everything", {"everything": True})):
        tel = tm.RunTelemetry(campaign="cost", run=name, settings=settings(port, **kw))
        try:
            assert tel.wait_connected(10.0)
            wait_for(tel.matched, 10.0, "the subscriber")
            steps = 100
            for k in range(10):  # warm the caches and the per-vehicle publishers
                tel.step(0.1 * k, k * 5, big)
            n0 = tel.published_samples
            t0 = time.perf_counter()
            for k in range(steps):
                tel.step(0.1 * k, k, big)
            per_step_ms = 1e3 * (time.perf_counter() - t0) / steps
            per_step_samples = (tel.published_samples - n0) / steps
        finally:
            tel.close()
        lines.append(
            f"telemetry {name}: {per_step_ms:.3f} ms per step of 1000 vehicles "
            f"({per_step_samples:.0f} samples per step)"
        )
        limit_ms = 5.0 if name == "default" else 100.0
        assert per_step_ms < limit_ms, lines[-1]
    drain(sub, [])
    sub.undeclare()
    with capsys.disabled():
        print("\n" + "\n".join(lines))


if __name__ == "__main__":
    {"publish": publish_main, "subscribe": subscribe_main}[sys.argv[1]](json.loads(sys.argv[2]))


def test_a_real_sumo_run_streams_validated_threat_samples_and_events():
    """End to end: a traffic run (libsumo) with the assist publishes through the hub."""
    from service.scenario import load_scenario, with_overrides
    from service.traffic import RunConfig, run

    port = free_port()
    st = settings(port)
    hub = tm.endpoint_owner(st)
    try:
        client = client_session(port)
        sub = client.declare_subscriber("fleetsafe/**", zenoh.handlers.RingChannel(1 << 16))
        s = with_overrides(load_scenario("paper-ds1"), drivers=3)
        cfg = RunConfig(scenario=s, penetration_rate=1.0, mu=0.6, variant="auto", seed=1,
                        pattern=s.pair_study.patterns[2])  # fmt: skip
        tel = tm.open_run_telemetry(campaign=None, run="ds1/P3", settings=st)
        assert tel.wait_connected(10.0)
        wait_for(tel.matched, 10.0, "the subscriber to match")
        result = run(cfg, tel)
        tel.close()
        got: list[tuple[str, str]] = []
        # run_end is sent at a higher priority than the samples (DATA_HIGH against DATA_LOW)
        # and may overtake the last of them: wait for both.
        wait_for(lambda: drain(sub, got) >= 0 and any(k.endswith("run_end") for k, _ in got)
                 and sum(k.endswith("/threat") for k, _ in got) >= tel.published_samples,
                 20.0, "run_end and every published sample")  # fmt: skip
        sub.undeclare()
        client.close()
    finally:
        hub.close()
    docs = [(k, validated(p)) for k, p in got]
    kinds = {k.rsplit("/", 1)[1] for k, _ in docs if "/event/" in k}
    assert {"hazard_start", "intervention_start", "run_end"} <= kinds
    threats = [d for k, d in docs if k.endswith("/threat")]
    assert threats and all(k.startswith("fleetsafe/local/") for k, _ in docs)
    # One sample per published vehicle per published step reached the subscriber.
    assert len(threats) == tel.published_samples
    assert any(d["mode"] == "automatic" for d in threats)
    end = next(d for k, d in docs if k.endswith("/event/run_end"))
    assert end["data"]["summary"]["auto_activations"] == result.summary["auto_activations"]
    # The events equal the run's own records.
    n_hazards = sum(1 for k, _ in docs if k.endswith("/event/hazard_start"))
    n_collisions = sum(1 for k, _ in docs if k.endswith("/event/collision"))
    assert n_hazards == result.summary["hazards"]
    assert n_collisions == len(result.collisions)


def test_watch_prints_json_lines_of_a_live_run():
    from service.scenario import load_scenario, with_overrides
    from service.traffic import RunConfig, run

    port = free_port()
    st = settings(port)
    hub = tm.endpoint_owner(st)
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "watch", "--json", "--seconds", "12",
             "--connect", f"tcp/127.0.0.1:{port}"],
            cwd=ROOT, env=clean_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        s = with_overrides(load_scenario("paper-ds1"), drivers=2)
        cfg = RunConfig(scenario=s, penetration_rate=1.0, mu=0.6, variant="auto", seed=1,
                        pattern=s.pair_study.patterns[2])  # fmt: skip
        tel = tm.open_run_telemetry(campaign="c1", run="r1", settings=st)
        wait_for(tel.matched, 10.0, "the watcher to subscribe")
        run(cfg, tel)
        tel.close()
        out, err = proc.communicate(timeout=30)
    finally:
        hub.close()
    lines = [json.loads(ln) for ln in out.splitlines() if ln.strip()]
    keys = {d["key"] for d in lines}
    assert "fleetsafe/c1/r1/event/run_end" in keys, err[-500:]
    assert any(k.endswith("/threat") for k in keys)
    assert all(d["payload"]["schema"] == tm.SCHEMA_ID for d in lines)


SLOW_SUBSCRIBER = """
import sys, time, zenoh
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", '["tcp/127.0.0.1:%d"]')
with zenoh.open(conf) as session:
    sub = session.declare_subscriber("fleetsafe/**", lambda sample: time.sleep(%g))
    print("ready", flush=True)
    time.sleep(120)
"""


@pytest.mark.serial  # wall-time bounds: run alone (see the Makefile's unit)
def test_a_slow_subscriber_does_not_slow_the_run():
    from service.scenario import load_scenario, with_overrides
    from service.traffic import RunConfig, run

    port = free_port()
    st = settings(port, everything=True)
    s = with_overrides(load_scenario("motorway-hazards"), duration_s=90.0)
    cfg = RunConfig(scenario=s, penetration_rate=1.0, mu=0.8, variant="auto", seed=2)
    hub = tm.endpoint_owner(st)
    slow = None

    def timed() -> float:
        tel = tm.open_run_telemetry(campaign=None, run="slow", settings=st)
        try:
            t0 = time.perf_counter()
            run(cfg, tel)
            return time.perf_counter() - t0
        finally:
            tel.close()

    def stop(proc: subprocess.Popen[str] | None) -> None:
        if proc is not None:
            proc.kill()
            proc.wait(10)

    def timed_with(delay_s: float) -> float:
        nonlocal slow
        slow = subprocess.Popen(
            [sys.executable, "-c", SLOW_SUBSCRIBER % (port, delay_s)], cwd=ROOT,
            env=clean_env(), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        )  # fmt: skip
        assert slow.stdout is not None and slow.stdout.readline().strip() == "ready"
        try:
            return timed()
        finally:
            stop(slow)
            slow = None

    alone: list[float] = []
    with_slow: list[float] = []
    try:
        # The fastest of three each, in alternating pairs: on 2 cores a single run's wall
        # time scatters by ~0.4 s, and the machine's speed drifts within a minute. "Alone":
        # with a subscriber that keeps up (with none at all the run writes and puts nothing).
        for _ in range(3):
            alone.append(timed_with(0.0))
            with_slow.append(timed_with(0.05))
    finally:
        stop(slow)
        hub.close()
    # Within each pair (run back to back, so the machine's drift cancels): the median pair's
    # run with the slow subscriber within 15 % + 0.3 s of the one with a subscriber that keeps
    # up. The fastest of each three compared across pairs failed on one lucky run alone (alone
    # 1.59, 2.16, 1.05 s; with it 1.68, 1.94, 1.72 s: pair differences -0.15, -0.54, +0.51 s).
    excess = sorted(w - 1.15 * a for a, w in zip(alone, with_slow, strict=True))
    assert excess[1] < 0.3, (alone, with_slow)


@pytest.mark.serial  # wall-time bounds: run alone (see the Makefile's unit)
def test_a_frozen_subscriber_stalls_no_run_and_starves_no_other_subscriber(
    hub: tm.Hub, port: int
) -> None:
    # A subscriber that stops reading (SIGSTOP) fills its queue in the router; events must not
    # wait for room there (a run would stall up to Zenoh's 5 s before the router drops it,
    # and the router would hold back everyone else's samples meanwhile).
    frozen = subprocess.Popen(
        [sys.executable, "-c", SLOW_SUBSCRIBER % (port, 0.05)], cwd=ROOT, env=clean_env(),
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    healthy = None
    try:
        assert frozen.stdout is not None and frozen.stdout.readline().strip() == "ready"
        os.kill(frozen.pid, signal.SIGSTOP)
        healthy = spawn("subscribe", {"port": port, "runs": 1, "timeout_s": 60})
        assert healthy.stdout is not None and healthy.stdout.readline().strip() == "ready"
        st = settings(port, everything=True)
        tel = tm.open_run_telemetry(campaign="c", run="r", settings=st)
        assert isinstance(tel, tm.RunTelemetry) and tel.wait_connected(10.0)
        time.sleep(0.5)  # both subscriptions known to the router
        cars = fleet(100)
        n, slowest = 300, 0.0
        t0 = time.perf_counter()
        for i in range(n):  # samples fill the buffers towards the frozen one, then events
            tel.step(0.1 * i, i, cars)
            t = time.perf_counter()
            tel.event("collision", {"time_s": 0.1 * i, "a": "x" * 200, "b": f"v{i}"})
            slowest = max(slowest, time.perf_counter() - t)
            time.sleep(0.002)
        tel.event("run_end", {"summary": {"collisions": n}})
        tel.close()
        elapsed = time.perf_counter() - t0
        got = json.loads(finish(healthy, 60.0))
    finally:
        os.kill(frozen.pid, signal.SIGCONT)
        frozen.kill()
        frozen.wait(10)
        if healthy is not None and healthy.poll() is None:
            healthy.kill()
    assert slowest < 0.5 and elapsed < 6.0, (slowest, elapsed)
    kinds = [json.loads(p)["kind"] for k, p in got if "/event/" in k]
    assert kinds.count("collision") == n and kinds[-1] == "run_end"


def test_an_unheard_run_keeps_the_columns_of_no_vehicle_gone(
    hub: tm.Hub, client: zenoh.Session, port: int
) -> None:
    """Unheard samples keep their step's columns; those of vehicles that left are written
    every `_WRITE_GONE_EVERY` unheard steps, so only vehicles still present hold columns."""
    tel = tm.RunTelemetry(campaign=None, run="gone", settings=settings(port, everything=True))
    n_steps, every = 120, tm._WRITE_GONE_EVERY
    try:
        assert tel.wait_connected(10.0) and not tel.heard()
        for k in range(n_steps):
            v = {**fleet(3, seed=k), "vehicle": [f"s{k}.{i}" for i in range(3)]}
            tel.step(0.1 * k, k, v, present=v["vehicle"])  # the vehicles of step k only
        last_written = (n_steps // every) * every - 1  # the last step that wrote the gone
        lazy = {vid: p for vid, p in tel._latest.items() if isinstance(p, tm._Unencoded)}
        assert lazy and {p.step_index for p in lazy.values()} == set(range(last_written, n_steps))
        assert len(tel._latest) == 3 * n_steps
        answers = _latest_answers(client, "gone")
        assert len(answers) == 1 + 3 * n_steps  # every vehicle's latest sample, and the batch
        for k in (0, last_written - 1, n_steps - 1):
            got = json.loads(answers[tm.latest_key("local", "gone", f"s{k}.1")])
            assert got["step_index"] == k and got["vehicle"] == f"s{k}.1"
    finally:
        tel.close()


def test_one_columns_object_kept_from_two_steps_answers_each_its_own(
    hub: tm.Hub, client: zenoh.Session, port: int
) -> None:
    # The same columns passed at two steps (a k-th step, then one that publishes the vehicle
    # in an intervention only): each kept sample is written with its own step's time.
    base = special_fleet(0)
    cols = tm.StepColumns(
        np.array([base[f] for f in tm.FLOAT_FIELDS], dtype=np.float64),
        np.array([base[f] for f in tm.BOOL_FIELDS], dtype=np.bool_),
        {f: base[f] for f in ("vehicle", "lane", "leader", "cooperation_state", "mode")},
    )
    tel = tm.RunTelemetry(campaign=None, run="twice", settings=settings(port))
    try:
        assert tel.wait_connected(10.0) and not tel.heard()
        tel.step(0.0, 0, cols)  # k-th: SELECTED_PERIODIC
        tel.step(0.1, 1, cols)  # "plain" only
        wait_for(lambda: len(_latest_answers(client, "twice")) > 0, 10.0, "the queryable")
        got = {json.loads(p)["vehicle"]: json.loads(p) for k, p in
               _latest_answers(client, "twice").items() if "/vehicle/" in k}  # fmt: skip
    finally:
        tel.close()
    assert set(got) == SELECTED_PERIODIC
    assert {v: (d["step_index"], d["time_s"]) for v, d in got.items()} == {
        "plain": (1, 0.1),
        "car 1/a": (0, 0.0),
        "~tilde": (0, 0.0),
    }


def _published_batches(port: int, run: str, p: float, **policy: Any) -> dict[int, list[dict]]:
    """The batches (``step`` key) of a short dense-hazard motorway run, by step index."""
    from service.scenario import load_scenario, with_overrides
    from service.traffic import RunConfig, TrafficRun

    s = with_overrides(
        load_scenario("motorway-hazards"), duration_s=80.0, hazard_rate_per_veh_h=60.0
    )
    st = settings(port, **policy)
    client = client_session(port)
    try:
        sub = client.declare_subscriber(
            f"fleetsafe/local/{run}/step", zenoh.handlers.RingChannel(1 << 14)
        )
        tel = tm.RunTelemetry(campaign=None, run=run, settings=st)
        assert tel.wait_connected(10.0)
        wait_for(tel.heard, 10.0, "the subscriber")
        cfg = RunConfig(scenario=s, penetration_rate=p, mu=0.8, variant="guided", seed=3)
        TrafficRun(cfg, tel).run()
        tel.close()
        got: list[tuple[str, str]] = []
        wait_for(
            lambda: drain(sub, got) >= 0 and len(got) >= tel.published_steps, 20.0, "the steps"
        )
        sub.undeclare()
    finally:
        client.close()
    assert len(got) == tel.published_steps
    return {(d := json.loads(body))["step_index"]: d["vehicles"] for _, body in got}


def test_a_runs_default_policy_publishes_what_the_policy_picks_from_every_vehicle(
    hub: tm.Hub, port: int
) -> None:
    """The same run published twice: every vehicle on every k-th step (no threat filter, not
    only the equipped; the interventions between), and with the default policy. Each step of
    the second publishes exactly the vehicles the policy's rule picks from the first's rows
    (an intervention every step; on every k-th step also each equipped vehicle with ODCA
    above or TTC below its bound), and every k-th step is published."""
    every = _published_batches(
        port, "every", 0.5, only_equipped=False, threat_odca_min_mps2=-math.inf
    )
    default = _published_batches(port, "policy", 0.5)
    pol = tm.PublishPolicy.from_settings(tm.TelemetrySettings())
    n_steps = max(every) + 1
    assert {k for k in range(n_steps) if pol.periodic(k)} <= set(every)
    picked_threat = picked_intervening = 0
    for k in range(n_steps):
        rows = every.get(k, [])  # no batch: no intervention (and not a k-th step)
        sure: set[str] = set()
        unsure: set[str] = set()  # a value within the 4 decimals' rounding of a bound
        for r in rows:
            if r["intervening"]:
                sure.add(r["vehicle"])
                continue
            if not (pol.periodic(k) and r["equipped"]):
                continue
            odca, ttc = r["odca"], r["ttc_s"]
            near = (odca is not None and abs(odca - pol.odca_min_mps2) <= 1e-4) or (
                ttc is not None and abs(ttc - pol.ttc_max_s) <= 1e-4
            )
            hit = (odca is not None and odca > pol.odca_min_mps2) or (
                ttc is not None and ttc < pol.ttc_max_s
            )
            (unsure if near else sure if hit else set()).add(r["vehicle"])
        if k not in default:
            assert not sure and not pol.periodic(k), k
            continue
        got = {r["vehicle"] for r in default[k]}
        assert sure <= got <= sure | unsure, k
        # The published rows are the same values as every vehicle's of the step.
        by_id = {r["vehicle"]: r for r in rows}
        assert all(by_id[r["vehicle"]] == r for r in default[k]), k
        picked_intervening += sum(r["intervening"] for r in default[k])
        picked_threat += sum(not r["intervening"] for r in default[k])
    # Both parts of the rule were exercised: interventions between the k-th steps too.
    assert picked_threat > 20 and picked_intervening > 20
    assert any(r["intervening"] for k, v in default.items() if not pol.periodic(k) for r in v)
    # ... and k-th steps with no vehicle to publish still published their (empty) batch.
    assert any(pol.periodic(k) and not v for k, v in default.items())
