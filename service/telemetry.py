"""Live per-vehicle threat telemetry over Zenoh.

Key expressions (``<campaign>``, ``<run>`` and ``<vehicle>`` escaped by `escape_chunk`; runs
outside a campaign use the campaign id ``local``):

- ``fleetsafe/<campaign>/<run>/vehicle/<vehicle>/threat``: one threat sample per vehicle and
  published step (congestion control DROP, priority DATA_LOW).
- ``fleetsafe/<campaign>/<run>/step``: one batch sample per published step holding every vehicle
  published at that step (DROP, DATA_LOW).
- ``fleetsafe/<campaign>/<run>/event/<kind>``: run events, kinds `EVENT_KINDS` (reliable,
  DATA_HIGH, DROP: dropped only towards a subscriber whose queue is full, one that does not
  keep up; waiting for room would stall the run and the router's delivery to the others).
- ``fleetsafe/<campaign>/progress``: campaign progress from the endpoint owner (`Hub.progress`;
  reliable, DATA_HIGH, DROP).
- ``fleetsafe/<campaign>/<run>/latest/**``: a queryable; ``latest/vehicle/<vehicle>`` answers
  that vehicle's latest published threat sample, ``latest/step`` the latest batch; wildcards
  (``latest/**``, ``latest/vehicle/*``) answer every match.
- ``fleetsafe/<campaign>/<run>/alive``: a liveliness token, declared while the run is open.

Escaping: an id becomes one key-expression chunk by percent-encoding (UTF-8) every character
but ASCII letters, digits, ``-``, ``_`` and ``.``; so ``/ * $ # ? % ~ @``, spaces and non-ASCII
characters are encoded (``"a/b c"`` -> ``a%2Fb%20c``) and the empty id is ``~``. The mapping is
deterministic and reversible (`unescape_chunk`).

Payloads are strict JSON (UTF-8, no NaN or Infinity: non-finite floats are ``null``), each with
``"schema": "fleetsafe.telemetry/1"`` (`SCHEMA_ID`) and ``"type"`` (``threat``, ``step``,
``event`` or ``progress``); ``service/telemetry_schema.json`` (JSON Schema draft 2020-12)
documents every field. Floats are rounded to 4 decimals (0.1 mm, 0.1 ms, 1e-4 m/s^2). A
change that breaks a reader bumps the version in `SCHEMA_ID`.

Publish policy (`PublishPolicy`, from `TelemetrySettings`): at every k-th step (``step_index %
every_k_steps == 0``) the vehicles that are equipped (unless ``only_equipped`` is false) and
under threat (``odca > threat_odca_min_mps2`` or ``ttc_s < threat_ttc_max_s``; an infinite
``threat_ttc_max_s`` or ``-inf`` ``threat_odca_min_mps2`` turns the threat filter off); at every
step the vehicles in an intervention (``intervening``); ``everything`` publishes every vehicle at
every step. The default, equipped vehicles with ODCA > 3 m/s^2 (SUMO's SSM device logs a
conflict where DRAC exceeds 3 m/s^2 by default; ODCA adds the braking delay and the leader's
deceleration) or TTC < 10 s every 5th step plus every step for the vehicles of a hazard event
(they are ``intervening``), selects 0.9 % of the vehicles at a k-th step on motorway-hazards at
100 % penetration (ODCA > 1 m/s^2 would select 10.4 %, ODCA > 0 50 %: ODCA's median there is
~0.06 m/s^2, and ODCA > 1 m/s^2 is everyday car following). The budget that sets it: telemetry
is to cost at most ~10 % of a run at 100 % penetration. On the 600 s reference run (`make bench`,
docs/benchmarks.md) building and publishing its ~7,400 samples take ~0.49 s of the main thread's
CPU against 5.11 s for the rest of the run (9.6 %; with ODCA > 1 m/s^2, ~31,000 samples, 0.88 s
against 5.19 s, 16.9 %), every vehicle every step ~6 s (tests/integration/test_telemetry.py
measures the cost per 1000 vehicles). A step's
batch is published when it has a vehicle to publish, and at every k-th step even when empty (a
heartbeat). A run's steps are published with ``step(..., hold=True)``: their puts wait for
those of up to 8 published steps, 64 puts at most (the first waits no longer than the next
published step after 50 ms of wall time) and go to Zenoh together, in the order they came.
A run makes one burst of puts per published step between stretches of other work, and
Zenoh's first put of a burst costs the publishing thread ~10x the next ones. A run event, a
step without ``hold``, `RunTelemetry.flush` (the end of the run) and `close` send the held
puts first: every key still sees the run's order, the steps before an event are handed to
Zenoh before it (events travel at a higher priority, so a subscriber to ``**`` may get one
before a step's batch, held or not), and the ``latest/**`` queryable answers each step at
once. Each vehicle key has a publisher of its own (a put on the session instead, which
resolves the key's route each time, cost a run at every vehicle every step ~3 us more a put).
While no subscriber matches any of a run's keys (Zenoh's matching status of a publisher on the
run's prefix ``fleetsafe/<campaign>/<run>/**``, which is never put to), a step is neither
written nor put (`RunTelemetry.unheard_steps` counts them): the latest samples keep the step's
columns and are written when ``latest/**`` asks for them, the same bytes as when they were
published. A campaign nobody watches so pays for building the rows only; the run events are
put as always. A subscriber that comes gets the steps from the next one on.
`RunTelemetry.wants_step` tells the run engine when it need not build ``v``;
`needs_threat` when the other vehicles' indices matter, and `select` which rows to build
(``step(..., selected=True)``).

Sessions: the process that runs the work opens the one endpoint (`endpoint_owner`: a router
session listening on ``FLEETSAFE_ZENOH_LISTEN``, else ``FLEETSAFE_ZENOH_CONNECT``, by default
``tcp/127.0.0.1:7447``, multicast scouting off); runs connect to it as clients
(``FLEETSAFE_ZENOH_MODE=client``, the default, or ``peer``). Every session routes through the
router, so a subscriber connected to the endpoint sees every run. A client session cannot open
while no router listens: `RunTelemetry` then keeps retrying in a background thread (0.1 s
doubling to 2 s) and drops telemetry until it is connected; an open client session reconnects
by itself when the router comes back. Publishing never raises: a failure is logged (rate
limited) and the run goes on. ``FLEETSAFE_ZENOH_CONFIG`` names a Zenoh JSON5 file used as the
base configuration; only the ``FLEETSAFE_ZENOH_*`` settings set explicitly override it.
``FLEETSAFE_TELEMETRY=off`` turns everything off without importing zenoh.
"""

from __future__ import annotations

import atexit
import functools
import json
import logging
import math
import threading
import time
import weakref
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Annotated, Any, Literal, NamedTuple
from urllib.parse import quote, unquote

import numpy as np
from pydantic import Field, field_validator
from pydantic_core import PydanticCustomError
from pydantic_settings import BaseSettings, SettingsConfigDict

from service.row_encoder import KIND_BOOL, KIND_COOP, KIND_FLOAT, KIND_STR, RowEncoder

if TYPE_CHECKING:
    import zenoh

log = logging.getLogger("fleetsafe.telemetry")

SCHEMA_ID = "fleetsafe.telemetry/1"
"""Value of every payload's ``schema`` field; the suffix is the payload format's version."""
ROOT = "fleetsafe"
LOCAL_CAMPAIGN = "local"
"""Campaign id of runs outside a campaign."""
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
EVENT_KINDS = ("hazard_start", "intervention_start", "intervention_end", "collision", "run_end")
MODES = ("manual", "guidance", "automatic")
FLOAT_DECIMALS = 4
SCHEMA_PATH = Path(__file__).with_name("telemetry_schema.json")
"""The JSON Schema (draft 2020-12) of every payload."""

FLOAT_FIELDS = (
    "x_m", "y_m", "speed_mps", "accel_mps2", "gap_m", "ttc_s", "dca", "odca", "pdca",
    "laca_right", "laca_left", "utilisation", "guidance_torque_nm",
)  # fmt: skip
VEHICLE_FIELDS = (
    "vehicle", "lane", "x_m", "y_m", "speed_mps", "accel_mps2", "equipped", "leader", "gap_m",
    "ttc_s", "dca", "odca", "pdca", "laca_right", "laca_left", "utilisation",
    "guidance_torque_nm", "cooperation_state", "mode", "intervening",
)  # fmt: skip
"""Fields of one vehicle's entry, in payload order (a threat sample adds the header fields)."""
_ROW_TEMPLATE = "{" + ",".join(f'"{k}":%s' for k in VEHICLE_FIELDS) + "}"
_STR_FIELDS = frozenset({"vehicle", "lane", "leader", "mode"})
_BOOL_FIELDS = frozenset({"equipped", "intervening"})
BOOL_FIELDS = tuple(name for name in VEHICLE_FIELDS if name in _BOOL_FIELDS)
FLOAT_ROW = {name: j for j, name in enumerate(FLOAT_FIELDS)}
"""Row of each float field in `StepColumns.floats`."""
BOOL_ROW = {name: j for j, name in enumerate(BOOL_FIELDS)}
"""Row of each bool field in `StepColumns.bools`."""


class StepColumns(Mapping[str, Any]):
    """One step's selected vehicles for `RunTelemetry.step` (``selected=True``), the float
    fields as one (len(FLOAT_FIELDS), m) float64 block and the bool fields as one
    (len(BOOL_FIELDS), m) block, both in payload order (the row writer takes them as they
    are), the other fields in ``others``. Reads like the mapping of fields it stands for."""

    def __init__(self, floats: np.ndarray, bools: np.ndarray, others: dict[str, Any]) -> None:
        self.floats = floats
        self.bools = bools
        self._others = others

    def __getitem__(self, key: str) -> Any:
        j = FLOAT_ROW.get(key)
        if j is not None:
            return self.floats[j]
        j = BOOL_ROW.get(key)
        if j is not None:
            return self.bools[j]
        return self._others[key]

    def __iter__(self) -> Iterator[str]:
        yield from FLOAT_FIELDS
        yield from BOOL_FIELDS
        yield from self._others

    def __len__(self) -> int:
        return len(FLOAT_FIELDS) + len(BOOL_FIELDS) + len(self._others)


_OPEN_WAIT_S = 2.0
"""How long `RunTelemetry()` waits for its first connection attempt before returning [s]."""
_RETRY_FIRST_S = 0.1
_RETRY_MAX_S = 2.0
_WARN_EVERY_S = 60.0
_HOLD_STEPS = 8
"""Published steps whose puts `RunTelemetry.step` holds and hands to Zenoh together: Zenoh's
first put after a stretch of other work costs the publishing thread ~10x the next ones (its
transmission task wakes up), and a run puts one burst per published step."""
_HOLD_S = 0.05
"""... and the longest [s, wall] a held put waits for the next published step to join it ..."""
_HOLD_PUTS = 64
"""... and how many puts are held at most (a precaution: a burst stays within Zenoh's queue
for the data's priority, two 64 KB batches or ~200 samples, past which a put waits for room
before it drops; steps that publish many vehicles, everything every step ~215, are not held)."""
_HEARD_FOR_S = 0.02
"""How long [s] `RunTelemetry.step` takes Zenoh's answer on whether anyone listens as still
true (asking costs ~15 us of a published step inside a run; a subscriber's declaration takes
milliseconds to reach the run anyway)."""
_MAX_VEHICLE_PUBLISHERS = 4096
"""Declared per-vehicle publishers kept before those of absent vehicles are undeclared."""
_MAX_TOKEN_CACHE = 200_000
_JOIN_S = 2.0

_ENC = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode


@functools.cache
def _row_encoder() -> RowEncoder:
    kinds = {
        name: KIND_STR if name in _STR_FIELDS else KIND_BOOL if name in _BOOL_FIELDS
        else KIND_COOP if name == "cooperation_state" else KIND_FLOAT
        for name in VEHICLE_FIELDS
    }  # fmt: skip
    enc = RowEncoder(VEHICLE_FIELDS, kinds)
    assert tuple(enc.by_kind[KIND_FLOAT]) == FLOAT_FIELDS
    assert tuple(enc.by_kind[KIND_BOOL]) == BOOL_FIELDS
    return enc


# --------------------------------------------------------------------------- keys
def escape_chunk(text: str) -> str:
    """One key-expression chunk for an id: percent-encoded (see the module docstring)."""
    if text == "":
        return "~"
    return quote(text, safe="").replace("~", "%7E")


def unescape_chunk(chunk: str) -> str:
    """The id that `escape_chunk` turned into ``chunk``."""
    return "" if chunk == "~" else unquote(chunk)


def run_prefix(campaign: str, run: str) -> str:
    """``fleetsafe/<campaign>/<run>``, escaped."""
    return f"{ROOT}/{escape_chunk(campaign)}/{escape_chunk(run)}"


def threat_key(campaign: str, run: str, vehicle: str) -> str:
    return f"{run_prefix(campaign, run)}/vehicle/{escape_chunk(vehicle)}/threat"


def step_key(campaign: str, run: str) -> str:
    return f"{run_prefix(campaign, run)}/step"


def event_key(campaign: str, run: str, kind: str) -> str:
    return f"{run_prefix(campaign, run)}/event/{escape_chunk(kind)}"


def progress_key(campaign: str) -> str:
    return f"{ROOT}/{escape_chunk(campaign)}/progress"


def alive_key(campaign: str, run: str) -> str:
    return f"{run_prefix(campaign, run)}/alive"


def latest_key(campaign: str, run: str, vehicle: str | None = None) -> str:
    """``.../latest/vehicle/<vehicle>``, or ``.../latest/step`` for ``vehicle=None``."""
    tail = "step" if vehicle is None else f"vehicle/{escape_chunk(vehicle)}"
    return f"{run_prefix(campaign, run)}/latest/{tail}"


# --------------------------------------------------------------------------- settings
_ON_OFF = {"on": "on", "1": "on", "true": "on", "yes": "on"} | {
    "off": "off", "0": "off", "false": "off", "no": "off"
}  # fmt: skip


class TelemetrySettings(BaseSettings):
    """Telemetry settings: environment variables prefixed FLEETSAFE_ (FLEETSAFE_TELEMETRY,
    FLEETSAFE_ZENOH_MODE, FLEETSAFE_EVERY_K_STEPS, ...)."""

    model_config = SettingsConfigDict(env_prefix="FLEETSAFE_", extra="ignore", frozen=True)

    telemetry: Literal["on", "off"] = "on"
    """``off`` disables telemetry (no zenoh import)."""
    zenoh_mode: Literal["peer", "client"] = "client"
    """Mode of the runs' sessions (the endpoint owner is always a router)."""
    zenoh_listen: str = ""
    """Comma-separated endpoints to listen on: the router's (empty: ``zenoh_connect``'s), and a
    peer's (empty: none)."""
    zenoh_connect: str = DEFAULT_ENDPOINT
    """Comma-separated endpoints the runs connect to."""
    zenoh_config: str | None = None
    """A Zenoh JSON5 configuration file used as the base configuration."""
    zenoh_router: Literal["own", "external"] = "own"
    """``own``: the endpoint owner (service, campaign run) is the router on the endpoint;
    ``external``: a router runs elsewhere (zenohd in the deployment) and the owner joins it as a
    client like the runs do."""
    every_k_steps: Annotated[int, Field(ge=1)] = 5
    """Publish the threat-selected vehicles at every k-th step."""
    only_equipped: bool = True
    """Select equipped vehicles only (vehicles in an intervention are published regardless)."""
    threat_odca_min_mps2: float = 3.0
    """Under threat: ODCA above this [m/s^2] (the deceleration above which SUMO's SSM device
    logs a conflict by DRAC, 3 m/s^2; ODCA > 0 holds for half the vehicles of dense motorway
    traffic: no filter) ..."""
    threat_ttc_max_s: float = 10.0
    """... or TTC below this [s]; ``inf`` (or ODCA minimum ``-inf``) turns the filter off."""
    everything: bool = False
    """Publish every vehicle at every step (overrides the rest of the policy)."""

    @field_validator("telemetry", mode="before")
    @classmethod
    def _on_off(cls, value: Any) -> Any:
        return _ON_OFF.get(value.strip().lower(), value) if isinstance(value, str) else value

    @field_validator("zenoh_mode", mode="before")
    @classmethod
    def _lower(cls, value: Any) -> Any:
        return value.strip().lower() if isinstance(value, str) else value

    @field_validator("zenoh_connect")
    @classmethod
    def _some_endpoint(cls, value: str) -> str:
        if not _endpoints(value):  # the router would listen on nothing, the runs find nobody
            raise PydanticCustomError(
                "no_endpoint",
                "names no endpoint ({value!r}): give one or more, comma-separated, e.g. {eg}",
                {"value": value, "eg": DEFAULT_ENDPOINT},
            )
        return value

    @field_validator("zenoh_config")
    @classmethod
    def _config_exists(cls, value: str | None) -> str | None:
        if value is not None and value.strip() == "":
            return None
        if value is not None and not Path(value).is_file():
            raise ValueError(f"no such Zenoh configuration file: {value}")
        return value


def _endpoints(text: str) -> list[str]:
    return [e.strip() for e in text.split(",") if e.strip()]


def zenoh_config(settings: TelemetrySettings, *, role: Literal["router", "run"]) -> zenoh.Config:
    """The Zenoh configuration of the endpoint owner (``router``) or of a run's session.

    Without FLEETSAFE_ZENOH_CONFIG: the mode, the endpoints, multicast scouting off and a quick
    reconnection (0.1 s doubling to 1 s). With it: that file, overridden by the
    FLEETSAFE_ZENOH_MODE/LISTEN/CONNECT settings that are set explicitly (the router's mode is
    always ``router``).
    """
    import zenoh

    explicit = settings.model_fields_set
    path = settings.zenoh_config
    base = path is None
    cfg = zenoh.Config() if path is None else zenoh.Config.from_file(path)

    def put(key: str, value: Any) -> None:
        cfg.insert_json5(key, json.dumps(value))

    listen, connect = _endpoints(settings.zenoh_listen), _endpoints(settings.zenoh_connect)
    if role == "router":
        put("mode", "router")
        if base or explicit & {"zenoh_listen", "zenoh_connect"}:
            put("listen/endpoints", listen or connect)
        if base:
            put("connect/endpoints", [])
    else:
        mode = settings.zenoh_mode
        if base or "zenoh_mode" in explicit:
            put("mode", mode)
        if base or "zenoh_connect" in explicit:
            put("connect/endpoints", connect)
        if mode == "peer" and (base or "zenoh_listen" in explicit):
            put("listen/endpoints", listen)
    if base:
        put("scouting/multicast/enabled", False)
        put("scouting/delay", 100)
        if role == "run" and settings.zenoh_mode == "client":
            put("connect/timeout_ms", 0)  # one attempt per open: RunTelemetry retries
        elif role == "run":
            put("connect/exit_on_failure", False)  # a peer opens and connects in background
        put("connect/retry", {"period_init_ms": 100, "period_max_ms": 1000})
    return cfg


# --------------------------------------------------------------------------- policy
@dataclass(frozen=True)
class PublishPolicy:
    """Which vehicles a step publishes (see the module docstring)."""

    every_k_steps: int = 5
    only_equipped: bool = True
    odca_min_mps2: float = 3.0
    ttc_max_s: float = 10.0
    everything: bool = False

    def __post_init__(self) -> None:
        if self.every_k_steps < 1:
            raise ValueError(f"every_k_steps must be >= 1, got {self.every_k_steps}")

    @classmethod
    def from_settings(cls, settings: TelemetrySettings) -> PublishPolicy:
        return cls(
            every_k_steps=settings.every_k_steps,
            only_equipped=settings.only_equipped,
            odca_min_mps2=settings.threat_odca_min_mps2,
            ttc_max_s=settings.threat_ttc_max_s,
            everything=settings.everything,
        )

    @property
    def threat_filter(self) -> bool:
        """Whether the threat thresholds filter (an infinite bound turns them off)."""
        return not (self.ttc_max_s == math.inf or self.odca_min_mps2 == -math.inf)

    def periodic(self, step_index: int) -> bool:
        """Whether ``step_index`` is a k-th step (its batch is published even when empty)."""
        return self.everything or step_index % self.every_k_steps == 0

    def select(
        self,
        step_index: int,
        equipped: np.ndarray,
        odca: np.ndarray,
        ttc: np.ndarray,
        intervening: np.ndarray,
    ) -> np.ndarray:
        """Boolean mask of the vehicles to publish at ``step_index`` (vectorised; NaN ODCA or
        TTC is no threat)."""
        eq = np.asarray(equipped, dtype=np.bool_)
        if self.everything:
            return np.ones(eq.shape, dtype=np.bool_)
        sel = np.array(intervening, dtype=np.bool_, copy=True).reshape(eq.shape)
        if step_index % self.every_k_steps == 0:
            pick = eq if self.only_equipped else np.ones(eq.shape, dtype=np.bool_)
            if self.threat_filter:
                odca_a = np.asarray(odca, dtype=np.float64)
                ttc_a = np.asarray(ttc, dtype=np.float64)
                pick = pick & ((odca_a > self.odca_min_mps2) | (ttc_a < self.ttc_max_s))
            sel |= pick
        return sel

    def select_rows(
        self,
        step_index: int,
        candidates: np.ndarray,
        odca: np.ndarray,
        ttc: np.ndarray,
        intervening: Sequence[int],
    ) -> np.ndarray | None:
        """`select` as sorted row indices, from the rows the threat filter can pick alone:
        ``candidates`` (sorted, each once) every equipped row whose ODCA / TTC are known
        (``odca``, ``ttc``: theirs; any other row's count as NaN, no threat), ``intervening``
        the rows in an intervention. None where the policy picks from every vehicle
        (``everything``, not only the equipped, no threat filter): ask `select`."""
        if not self.periodic(step_index):
            return np.array(sorted(set(intervening)), dtype=np.int64)
        if self.everything or not self.only_equipped or not self.threat_filter:
            return None
        rows = candidates[(odca > self.odca_min_mps2) | (ttc < self.ttc_max_s)]
        if len(intervening):  # sorted, each row once (np.union1d costs ~30 us)
            rows = np.array(sorted(set(rows.tolist()).union(intervening)), dtype=np.int64)
        return rows


# --------------------------------------------------------------------------- encoding
def _json_value(value: Any) -> Any:
    """``value`` made strict-JSON-able: numpy scalars and arrays to Python, non-finite floats
    to None, mappings and sequences recursively, anything else to its str."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _json_value(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [_json_value(v) for v in value]
    return str(value)


def _float_token_columns(v: Mapping[str, Any], idx: np.ndarray) -> list[list[str]]:
    """JSON tokens of every float field at ``idx``, rounded, non-finite as ``null``: one numpy
    pass and one encode for all the float fields together."""
    f = np.empty((len(FLOAT_FIELDS), idx.size))
    for j, name in enumerate(FLOAT_FIELDS):
        f[j] = np.asarray(v[name], dtype=np.float64)[idx]
    with np.errstate(over="ignore", invalid="ignore"):
        r = np.round(f, FLOAT_DECIMALS)
    r = np.where(np.isfinite(r), r, f)  # rounding overflows only for |x| > 1e304
    fin = np.isfinite(f)
    if fin.all():
        lists: Any = r.tolist()
    else:
        obj = r.astype(object)
        obj[~fin] = None
        lists = obj.tolist()
    return [part.split(",") for part in _ENC(lists)[2:-2].split("],[")]


def _coop_tokens(values: Any, idx: np.ndarray) -> list[str]:
    """JSON tokens of cooperation states 1-4; 0 (unknown) or anything else is ``null``."""
    a = np.asarray(values, dtype=np.float64)[idx]
    ok = (a >= 1) & (a <= 4) & (np.round(a) == a)
    obj = np.where(ok, a, 0).astype(np.int64).astype(object)
    obj[~ok] = None
    return _ENC(obj.tolist())[1:-1].split(",")


def _take(seq: Any, idx: list[int]) -> list[Any]:
    if isinstance(seq, np.ndarray):
        return list(seq[idx].tolist())
    return [seq[i] for i in idx]


class _RateLimitedLog:
    """Logs a failure at the first occurrence, then at most once per `_WARN_EVERY_S`."""

    def __init__(self, level: int = logging.WARNING) -> None:
        self.level = level
        self._last: dict[str, float] = {}
        self._count: dict[str, int] = {}

    def __call__(self, what: str, exc: BaseException) -> None:
        now = time.monotonic()
        self._count[what] = self._count.get(what, 0) + 1
        if now - self._last.get(what, -math.inf) >= _WARN_EVERY_S:
            self._last[what] = now
            n = self._count[what]
            log.log(self.level, "telemetry: %s failed (%d times so far): %s", what, n, exc)


# --------------------------------------------------------------------------- run telemetry
_WRITE_GONE_EVERY = 50
"""Every this many unheard steps, the kept samples of the vehicles gone are written
(`RunTelemetry._write_gone`): at most the vehicles present, each with one step's columns,
hold columns in memory."""


class _Unencoded(NamedTuple):
    """A sample kept unencoded while nobody listened: the step's columns ``v``, its row (a
    vehicle's sample) or rows (the step's selection: its batch), its time [s], index and
    number of vehicles."""

    v: Mapping[str, Any]
    rows: Any  # int | np.ndarray
    t_s: float
    step_index: int
    n: int


def _matching(pub: Any, *, unknown: bool) -> bool:
    """Whether a subscriber matches publisher ``pub``'s key (``unknown`` where there is no
    publisher or Zenoh cannot tell)."""
    if pub is None:
        return unknown
    try:
        status = pub.matching_status  # a MatchingStatus (the stub says bool)
        return bool(getattr(status, "matching", status))
    except Exception:
        return unknown


def _when(t_s: float, step_index: int) -> str:
    """A sample's ``"time_s":...,"step_index":...,`` text (a finite float's JSON text is its
    ``repr``, as `json` writes it)."""
    t = round(float(t_s), 6)
    t_tok = repr(t) if math.isfinite(t) else "null"
    return f'"time_s":{t_tok},"step_index":{int(step_index)},'


class RunTelemetry:
    """One run's telemetry: a session (client to the endpoint by default), the publishers, the
    ``latest/**`` queryable and the ``alive`` liveliness token. Never raises on publishing."""

    enabled = True

    def __init__(
        self, *, campaign: str | None, run: str, settings: TelemetrySettings | None = None
    ) -> None:
        import zenoh

        self._z = zenoh
        self.settings = settings or TelemetrySettings()
        self.campaign = LOCAL_CAMPAIGN if campaign is None else str(campaign)
        self.run = str(run)
        if not self.campaign or not self.run:
            raise ValueError("campaign and run ids must not be empty")
        self.policy = PublishPolicy.from_settings(self.settings)
        self._prefix = run_prefix(self.campaign, self.run)
        ids = f'"campaign":{_ENC(self.campaign)},"run":{_ENC(self.run)},'
        self._threat_head = f'{{"schema":{_ENC(SCHEMA_ID)},"type":"threat",{ids}'
        self._step_head = f'{{"schema":{_ENC(SCHEMA_ID)},"type":"step",{ids}'
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._first_try = threading.Event()
        self._closed = False
        self._session: zenoh.Session | None = None
        self._token: zenoh.LivelinessToken | None = None
        self._step_pub: zenoh.Publisher | None = None
        self._probe: zenoh.Publisher | None = None
        """A publisher on the run's whole prefix (``<prefix>/**``), never put to: its matching
        status says whether any subscriber matches any of the run's keys (`heard`)."""
        self._event_pubs: dict[str, zenoh.Publisher] = {}
        self._vehicle_pubs: dict[str, zenoh.Publisher] = {}
        self._held: list[tuple[str | None, str]] = []
        """Puts not handed to Zenoh yet (vehicle None: the step batch), in the order they came."""
        self._held_steps = 0
        self._held_samples = 0
        self._held_since = 0.0
        self._chunks: dict[str, str] = {}
        self._tokens: dict[str | None, str] = {None: "null"}
        self._latest: dict[str, str | _Unencoded] = {}
        self._latest_step: str | _Unencoded | None = None
        self._last_t_s: float | None = None
        self._fail = _RateLimitedLog()
        self._no_session = _RateLimitedLog(logging.INFO)
        self.published_steps = 0
        self.published_samples = 0
        """Counters of what step() handed to Zenoh (held steps count once they are sent: see
        `flush`)."""
        self.unheard_steps = 0
        """Steps with something to publish that no subscriber would have received (nothing
        encoded or put: see `step`)."""
        self._heard = False
        self._heard_until = 0.0  # [s, time.monotonic]: `_heard_now` asks again from then on
        self._serve_thread: threading.Thread | None = None
        self._thread = threading.Thread(
            target=self._connect_loop, name=f"fleetsafe-telemetry-{self.run}", daemon=True
        )
        _OPEN.add(self)
        self._thread.start()
        self._first_try.wait(_OPEN_WAIT_S)

    # ------------------------------------------------------------ session
    @property
    def connected(self) -> bool:
        """Whether a session is open (a client's may still be between reconnections)."""
        return self._session is not None

    def wait_connected(self, timeout_s: float) -> bool:
        """Wait until a session is open; True if it is."""
        deadline = time.monotonic() + timeout_s
        while self._session is None and not self._closed and time.monotonic() < deadline:
            time.sleep(0.01)
        return self._session is not None

    def _connect_loop(self) -> None:
        z = self._z
        delay = _RETRY_FIRST_S
        while not self._stop.is_set():
            try:
                config = zenoh_config(self.settings, role="run")
            except Exception as exc:  # an unreadable FLEETSAFE_ZENOH_CONFIG: no telemetry
                log.error("telemetry: bad Zenoh configuration, telemetry off: %s", exc)
                break
            try:
                session = z.open(config)
            except Exception as exc:  # no router yet (client mode), ...
                self._no_session("opening a Zenoh session (telemetry dropped meanwhile)", exc)
                self._first_try.set()
                self._stop.wait(delay)
                delay = min(2.0 * delay, _RETRY_MAX_S)
                continue
            try:
                self._declare(session)
            except Exception as exc:
                self._fail("declaring the run's Zenoh entities", exc)
                session.close()
                self._stop.wait(delay)
                continue
            with self._lock:
                closed = self._closed
                if not closed:
                    self._session = session
            if closed:  # close() came while we connected
                session.close()
                if self._serve_thread is not None:
                    self._serve_thread.join(_JOIN_S)
            break
        self._first_try.set()

    def _declare(self, session: zenoh.Session) -> None:
        z = self._z
        json_enc = z.Encoding.APPLICATION_JSON
        self._probe = session.declare_publisher(f"{self._prefix}/**")
        self._step_pub = session.declare_publisher(
            f"{self._prefix}/step",
            encoding=json_enc,
            congestion_control=z.CongestionControl.DROP,
            priority=z.Priority.DATA_LOW,
        )
        self._event_pubs = {
            kind: session.declare_publisher(
                event_key(self.campaign, self.run, kind),
                encoding=json_enc,
                # DROP: a subscriber that stops reading fills its queue in the router, and
                # BLOCK would wait for room there (the run, and the router's delivery to
                # every other subscriber, up to Zenoh's 5 s before it drops that one).
                congestion_control=z.CongestionControl.DROP,
                priority=z.Priority.DATA_HIGH,
                reliability=z.Reliability.RELIABLE,
            )
            for kind in EVENT_KINDS
        }
        queryable = session.declare_queryable(
            f"{self._prefix}/latest/**", z.handlers.FifoChannel(256)
        )
        # A channel and a daemon thread, not a Python callback: callback handlers run on a
        # non-daemon thread that keeps the interpreter from exiting while the session is open.
        self._serve_thread = threading.Thread(
            target=self._serve, args=(queryable,), name=f"fleetsafe-latest-{self.run}", daemon=True
        )
        self._serve_thread.start()
        self._token = session.liveliness().declare_token(alive_key(self.campaign, self.run))

    def _serve(self, queryable: Any) -> None:
        while True:
            try:
                query = queryable.recv()
            except Exception:  # the channel closed with the session
                return
            try:
                self._answer(query)
            except Exception as exc:
                self._fail("answering a latest/** query", exc)
            finally:
                query.drop()

    def _answer(self, query: Any) -> None:
        json_enc = self._z.Encoding.APPLICATION_JSON
        wanted = query.key_expr
        text = str(wanted)
        with self._lock:
            exact = "*" not in text and "$" not in text
            if exact:
                chunk = text.rsplit("/", 1)[-1]
                vid = unescape_chunk(chunk)
                payload = self._latest.get(vid)
                kept = [(vid, payload)] if payload is not None else []
            else:
                kept = list(self._latest.items())
            step = self._latest_step
        # What was kept unencoded is written now, outside the lock (the run goes on).
        items = self._encoded(kept)
        if isinstance(step, _Unencoded):
            lazy_step = step
            rows = self._rows(step.v, step.rows) if step.rows.size else []
            step = self._batch(_when(step.t_s, step.step_index), step.n, rows)
            with self._lock:
                if self._latest_step is lazy_step:
                    self._latest_step = step
        step_k = f"{self._prefix}/latest/step"
        if step is not None and wanted.intersects(step_k):
            query.reply(step_k, step, encoding=json_enc)
        for vid, payload in items:
            key = f"{self._prefix}/latest/vehicle/{self._chunk(vid)}"
            if (key == text) if exact else wanted.intersects(key):
                query.reply(key, payload, encoding=json_enc)

    # ------------------------------------------------------------ encoding
    def _chunk(self, vid: str) -> str:
        c = self._chunks.get(vid)
        if c is None:
            if len(self._chunks) > _MAX_TOKEN_CACHE:
                self._chunks.clear()
            c = self._chunks[vid] = escape_chunk(vid)
        return c

    def _str_tokens(self, values: list[Any]) -> list[str]:
        cache = self._tokens
        if len(cache) > _MAX_TOKEN_CACHE:
            cache.clear()
            cache[None] = "null"
        try:  # every value seen before (most steps): one C loop
            return list(map(cache.__getitem__, values))
        except KeyError:
            pass
        get = cache.get
        out = []
        for s in values:
            t = get(s)
            if t is None:
                t = cache[s] = _ENC(s)
            out.append(t)
        return out

    def _rows(self, v: Mapping[str, Any], idx: np.ndarray) -> list[str]:
        """One JSON object per selected vehicle, written by `service.row_encoder` (compiled;
        the same bytes as `_rows_py`, which writes the rows it flags)."""
        enc = _row_encoder()
        whole = idx.size == len(v["vehicle"])  # idx is sorted and unique: every row, in order
        ii = idx.tolist()
        strs: list[Any] = []  # every string field's values, field after field
        for name in enc.by_kind[KIND_STR]:
            col = v[name]
            strs.extend(col if whole and isinstance(col, list) else _take(col, ii))
        strs = self._str_tokens(strs)
        if isinstance(v, StepColumns):  # the run's blocks, in the writer's order already
            floats, bools = v.floats, v.bools
        else:  # every field of a kind in one call (a field at a time costs ~1 us a field)
            floats = np.array([v[name] for name in enc.by_kind[KIND_FLOAT]], dtype=np.float64)
            bools = np.array([v[name] for name in enc.by_kind[KIND_BOOL]], dtype=np.bool_)
        coop = np.asarray(v["cooperation_state"], dtype=np.float64)
        if not whole:
            floats, bools, coop = floats[:, idx], bools[:, idx], coop[idx]
        rows, slow = enc.encode(strs, floats, bools, coop)
        if slow:
            for i, row in zip(slow, self._rows_py(v, idx[slow]), strict=True):
                rows[i] = row
        return rows

    def _rows_py(self, v: Mapping[str, Any], idx: np.ndarray) -> list[str]:
        """One JSON object per selected vehicle: each column encoded once, rows by template."""
        ii = idx.tolist()
        floats = iter(_float_token_columns(v, idx))
        cols: list[list[str]] = []
        for name in VEHICLE_FIELDS:
            if name in _STR_FIELDS:
                cols.append(self._str_tokens(_take(v[name], ii)))
            elif name in _BOOL_FIELDS:
                b = np.asarray(v[name], dtype=np.bool_)[idx]
                cols.append(["true" if x else "false" for x in b.tolist()])
            elif name == "cooperation_state":
                cols.append(_coop_tokens(v[name], idx))
            else:
                cols.append(next(floats))  # FLOAT_FIELDS are in VEHICLE_FIELDS' order
        return [_ROW_TEMPLATE % t for t in zip(*cols, strict=True)]

    def _batch(self, when: str, n: int, rows: list[str]) -> str:
        """A step's batch sample of its written vehicle ``rows``."""
        return self._step_head + when + f'"n_vehicles":{n},"vehicles":[' + ",".join(rows) + "]}"

    def _encoded(self, items: list[tuple[str, str | _Unencoded]]) -> list[tuple[str, str]]:
        """``items`` (vehicle, sample) with the samples kept unencoded (`step` while nobody
        listened) written, those of one step in one call; each is kept written in `_latest`
        unless a newer sample replaced it meanwhile. Called without the lock."""
        lazy: dict[tuple[int, int, float], list[tuple[int, str, _Unencoded]]] = {}
        out: list[tuple[str, str]] = []
        for k, (vid, p) in enumerate(items):
            if isinstance(p, _Unencoded):  # grouped by step (one columns object may be two)
                lazy.setdefault((id(p.v), p.step_index, p.t_s), []).append((k, vid, p))
            out.append((vid, p if isinstance(p, str) else ""))
        written: list[tuple[str, _Unencoded, str]] = []
        for group in lazy.values():
            group.sort(key=lambda e: int(e[2].rows))
            first = group[0][2]
            rows = self._rows(first.v, np.array([int(e[2].rows) for e in group], np.int64))
            head = self._threat_head + _when(first.t_s, first.step_index)
            for (k, vid, p), row in zip(group, rows, strict=True):
                out[k] = (vid, head + row[1:])
                written.append((vid, p, out[k][1]))
        if written:
            with self._lock:
                latest = self._latest
                for vid, p, sample in written:
                    if latest.get(vid) is p:
                        latest[vid] = sample
        return out

    def _write_gone(self, present: set[str]) -> None:
        """Write the kept samples of the vehicles that are gone: an unencoded sample keeps its
        step's columns in memory, and a vehicle that left never replaces its last one."""
        with self._lock:
            gone = [
                (vid, p) for vid, p in self._latest.items()
                if isinstance(p, _Unencoded) and vid not in present
            ]  # fmt: skip
        if gone:
            self._encoded(gone)

    def heard(self) -> bool:
        """Whether a subscriber somewhere matches one of this run's keys (Zenoh's matching
        status of a publisher on the run's prefix; True where it cannot be told). `step`
        asks again once the answer is `_HEARD_FOR_S` old."""
        self._heard = heard = _matching(self._probe, unknown=True)
        self._heard_until = time.monotonic() + _HEARD_FOR_S
        return heard

    def _heard_now(self) -> bool:
        """`heard`, asked again only once its last answer is `_HEARD_FOR_S` old."""
        if time.monotonic() < self._heard_until:
            return self._heard
        return self.heard()

    # ------------------------------------------------------------ API
    def wants_step(self, step_index: int, any_intervening: bool = False) -> bool:
        """Whether `step` would publish anything at ``step_index`` (a k-th step, or a vehicle in
        an intervention): on other steps the caller may skip building ``v`` and `step`."""
        return not self._closed and (any_intervening or self.policy.periodic(step_index))

    def matched(self) -> bool:
        """Whether a subscriber somewhere matches this run's batch key (diagnostics, tests)."""
        return self._session is not None and _matching(self._step_pub, unknown=False)

    def needs_threat(self, step_index: int) -> bool:
        """Whether the policy looks at the threat indices of every vehicle at ``step_index``
        (a k-th step, or everything): on other steps only vehicles in an intervention are
        published and the caller need not compute the others' indices."""
        return not self._closed and self.policy.periodic(step_index)

    def select(
        self,
        step_index: int,
        equipped: np.ndarray,
        odca: np.ndarray,
        ttc: np.ndarray,
        intervening: np.ndarray,
    ) -> np.ndarray:
        """Indices of the vehicles the policy publishes at ``step_index`` (see
        `PublishPolicy.select`): a caller may build ``v`` for those rows only and pass
        ``selected=True`` to `step`."""
        return np.flatnonzero(self.policy.select(step_index, equipped, odca, ttc, intervening))

    def step(
        self,
        t_s: float,
        step_index: int,
        v: Mapping[str, Any],
        *,
        n_vehicles: int | None = None,
        selected: bool = False,
        hold: bool = False,
        present: Sequence[str] | None = None,
    ) -> None:
        """Apply the policy and publish this step's batch and per-vehicle samples; update the
        latest-sample map. ``v`` holds one entry per vehicle (see the module docstring); with
        ``selected=True`` it holds the rows `select` chose, all published, and ``n_vehicles``
        is the step's number of vehicles (the batch's ``n_vehicles``). ``hold``: the puts may
        wait for those of the next published steps (see the module docstring; `flush`).
        ``present``: the ids of every vehicle of the step (default those of ``v``): past
        `_MAX_VEHICLE_PUBLISHERS` declared publishers, those of the vehicles gone are
        undeclared (not those of vehicles that are there, but not published this step).
        While nobody listens (`heard`) nothing is written or put, and ``v`` is kept for the
        ``latest/**`` answers: its arrays must not change after the call."""
        if self._closed:
            return
        self._last_t_s = float(t_s)
        n = len(v["vehicle"])
        columns = isinstance(v, StepColumns)
        intervening = v.get("intervening")
        if intervening is None:
            intervening = np.zeros(n, dtype=np.bool_)
        if selected:
            idx = np.arange(n)
            n = n if n_vehicles is None else int(n_vehicles)
        else:
            equipped = np.asarray(v["equipped"], dtype=np.bool_)
            sel = self.policy.select(step_index, equipped, v["odca"], v["ttc_s"], intervening)
            idx = np.flatnonzero(sel)
        if idx.size == 0 and not self.policy.periodic(step_index):
            return
        if not columns:
            v = dict(v, intervening=intervening)
        ii = idx.tolist()
        vids = list(v["vehicle"]) if selected else _take(v["vehicle"], ii)
        if self._session is None or self._step_pub is None or not self._heard_now():
            # Nobody would receive it: nothing is written or put. The latest samples keep the
            # step's columns, written if ``latest/**`` is asked for them.
            if self._held:
                self.flush()  # what was held for a subscriber that has gone
            self.unheard_steps += 1
            t, k = float(t_s), int(step_index)
            with self._lock:
                self._latest.update(zip(vids, (_Unencoded(v, j, t, k, n) for j in ii), strict=True))
                self._latest_step = _Unencoded(v, idx, t, k, n)
            if self.unheard_steps % _WRITE_GONE_EVERY == 0:
                self._write_gone(set(v["vehicle"] if present is None else present))
            return
        when = _when(t_s, step_index)
        rows = self._rows(v, idx) if idx.size else []
        threat_head = self._threat_head + when
        samples = [threat_head + r[1:] for r in rows]
        batch = self._batch(when, n, rows)
        with self._lock:
            self._latest.update(zip(vids, samples, strict=True))
            self._latest_step = batch
        held = self._held
        if not held:
            self._held_since = time.monotonic()
        held.append((None, batch))
        held.extend(zip(vids, samples, strict=True))
        pubs = self._vehicle_pubs
        if len(pubs) > _MAX_VEHICLE_PUBLISHERS and len(pubs) > 2 * n:
            self._prune_publishers(set(v["vehicle"] if present is None else present))
        self._held_steps += 1
        self._held_samples += len(samples)
        if (
            not hold
            or self._held_steps >= _HOLD_STEPS
            or len(held) >= _HOLD_PUTS
            or time.monotonic() - self._held_since >= _HOLD_S
        ):
            self.flush()

    def flush(self) -> None:
        """Hand the held puts of the last published steps to Zenoh now (``step(...,
        hold=True)`` holds those of up to `_HOLD_STEPS` steps, or `_HOLD_S`; an event, a step
        without ``hold`` and `close` send them first)."""
        held = self._held
        if not held:
            return
        self._held = []
        steps, samples = self._held_steps, self._held_samples
        self._held_steps = self._held_samples = 0
        session, step_pub = self._session, self._step_pub
        if session is None or step_pub is None:
            return
        pubs = self._vehicle_pubs
        try:
            for vid, payload in held:
                if vid is None:
                    step_pub.put(payload)
                    continue
                pub = pubs.get(vid)
                if pub is None:
                    pub = pubs[vid] = self._declare_vehicle(session, vid)
                pub.put(payload)
            self.published_steps += steps
            self.published_samples += samples
        except Exception as exc:
            self._fail("publishing a step", exc)

    def _declare_vehicle(self, session: zenoh.Session, vid: str) -> zenoh.Publisher:
        z = self._z
        return session.declare_publisher(
            f"{self._prefix}/vehicle/{self._chunk(vid)}/threat",
            encoding=z.Encoding.APPLICATION_JSON,
            congestion_control=z.CongestionControl.DROP,
            priority=z.Priority.DATA_LOW,
        )

    def _prune_publishers(self, present: set[str]) -> None:
        for vid in [k for k in self._vehicle_pubs if k not in present]:
            self._vehicle_pubs.pop(vid).undeclare()

    def event(self, kind: str, payload: Mapping[str, Any]) -> None:
        """Publish a run event (reliable, DATA_HIGH, congestion control DROP). ``kind`` is one of
        `EVENT_KINDS`; ``payload`` (JSON-able; numpy values and non-finite floats are fine) is
        sent as ``data``. Its ``time_s``, else the last step's time, is the event's time."""
        if kind not in EVENT_KINDS:
            raise ValueError(f"unknown telemetry event kind {kind!r}; one of {EVENT_KINDS}")
        if self._closed:
            return
        data = _json_value(dict(payload))
        t = data.get("time_s")
        if not isinstance(t, int | float) or isinstance(t, bool):
            t = self._last_t_s
        body = {
            "schema": SCHEMA_ID,
            "type": "event",
            "campaign": self.campaign,
            "run": self.run,
            "kind": kind,
            "time_s": _json_value(t),
            "wall_time_unix_s": round(time.time(), 3),
            "data": data,
        }
        pub = self._event_pubs.get(kind)
        if self._session is None or pub is None:
            log.debug("telemetry: not connected, event %s dropped", kind)
            return
        if self._held:  # the steps before the event go out before it, as they came
            self.flush()
        try:
            pub.put(_ENC(body))
        except Exception as exc:
            self._fail("publishing an event", exc)

    def close(self) -> None:
        """Undeclare the liveliness token, close the session and end the threads; idempotent.

        Also run at interpreter exit for a telemetry left open: a thread of ours still inside
        Zenoh when the interpreter finalises would abort the process."""
        if not self._closed:
            self.flush()  # the held steps first
        with self._lock:
            if self._closed:
                return
            self._closed = True
            session, self._session = self._session, None
        _OPEN.discard(self)
        self._stop.set()
        if session is not None:
            try:
                if self._token is not None:
                    self._token.undeclare()
                session.close()  # flushes what was put, closes the queryable's channel
            except Exception as exc:
                self._fail("closing the session", exc)
        for thread in (self._serve_thread, self._thread):
            if thread is not None and thread is not threading.current_thread():
                thread.join(_JOIN_S)

    def __enter__(self) -> RunTelemetry:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


_OPEN: weakref.WeakSet[RunTelemetry] = weakref.WeakSet()
"""Open run telemetries, closed at interpreter exit."""


@atexit.register
def _close_open_telemetry() -> None:
    for tel in list(_OPEN):
        tel.close()


class NullTelemetry:
    """`RunTelemetry`'s methods doing nothing (FLEETSAFE_TELEMETRY=off)."""

    enabled = False
    connected = False

    def __init__(self, *, campaign: str | None = None, run: str = "", settings: Any = None) -> None:
        self.campaign = LOCAL_CAMPAIGN if campaign is None else campaign
        self.run = run

    def wants_step(self, step_index: int, any_intervening: bool = False) -> bool:
        """Never."""
        return False

    def needs_threat(self, step_index: int) -> bool:
        """Never."""
        return False

    def select(
        self,
        step_index: int,
        equipped: np.ndarray,
        odca: np.ndarray,
        ttc: np.ndarray,
        intervening: np.ndarray,
    ) -> np.ndarray:
        """Nothing."""
        return np.zeros(0, dtype=np.int64)

    def matched(self) -> bool:
        return False

    def step(
        self,
        t_s: float,
        step_index: int,
        v: Mapping[str, Any],
        *,
        n_vehicles: int | None = None,
        selected: bool = False,
        hold: bool = False,
        present: Sequence[str] | None = None,
    ) -> None:
        """Nothing."""

    def flush(self) -> None:
        """Nothing."""

    def event(self, kind: str, payload: Mapping[str, Any]) -> None:
        """Nothing."""

    def close(self) -> None:
        """Nothing."""

    def __enter__(self) -> NullTelemetry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_run_telemetry(
    *, campaign: str | None, run: str, settings: TelemetrySettings | None = None
) -> RunTelemetry | NullTelemetry:
    """A run's telemetry: `NullTelemetry` when FLEETSAFE_TELEMETRY=off (zenoh is not imported),
    else `RunTelemetry`. ``campaign=None`` is ``local``."""
    settings = settings or TelemetrySettings()
    if settings.telemetry == "off":
        return NullTelemetry(campaign=campaign, run=run)
    return RunTelemetry(campaign=campaign, run=run, settings=settings)


# --------------------------------------------------------------------------- endpoint owner
class Hub:
    """The endpoint owner's session: a router listening on the endpoint, through which every
    run's session routes; publishes campaign progress.

    If the endpoint cannot be opened (another process owns it), the hub joins it as a client;
    if that fails too, it logs a warning and publishes nothing. With
    ``FLEETSAFE_ZENOH_ROUTER=external`` (a zenohd router elsewhere, as in docker/compose.yaml)
    it joins ``FLEETSAFE_ZENOH_CONNECT`` straight away, as the runs do."""

    enabled = True

    def __init__(self, settings: TelemetrySettings | None = None) -> None:
        import zenoh

        self._z = zenoh
        self.settings = settings or TelemetrySettings()
        self.mode: str | None = None
        self._session: zenoh.Session | None = None
        self._fail = _RateLimitedLog()
        if self.settings.zenoh_router == "external":  # zenohd elsewhere: join it as a run does
            try:
                self._session = zenoh.open(zenoh_config(self.settings, role="run"))
                self.mode = self.settings.zenoh_mode
            except Exception as exc:
                log.warning("telemetry: cannot join the external router: %s", exc)
            return
        try:
            self._session = zenoh.open(zenoh_config(self.settings, role="router"))
            self.mode = "router"
        except Exception as exc:
            log.warning("telemetry: cannot listen on the endpoint (%s); joining it", exc)
            try:
                self._session = zenoh.open(zenoh_config(self.settings, role="run"))
                self.mode = self.settings.zenoh_mode
            except Exception as exc2:
                log.warning("telemetry: no Zenoh session, no campaign progress: %s", exc2)

    @property
    def session(self) -> zenoh.Session | None:
        """The hub's session (None if it could not open one)."""
        return self._session

    def progress(self, campaign: str | None, counts: Mapping[str, int]) -> None:
        """Publish ``{"counts": counts}`` on ``fleetsafe/<campaign>/progress`` (reliable,
        DROP). ``counts`` maps a name (e.g. ``done``, ``failed``, ``total``) to a count >= 0."""
        campaign = LOCAL_CAMPAIGN if campaign is None else str(campaign)
        clean: dict[str, int] = {}
        for k, c in counts.items():
            value = int(c)
            if value != c or value < 0:
                raise ValueError(f"progress count {k}={c!r} is not an integer >= 0")
            clean[str(k)] = value
        body = {
            "schema": SCHEMA_ID,
            "type": "progress",
            "campaign": campaign,
            "wall_time_unix_s": round(time.time(), 3),
            "counts": clean,
        }
        if self._session is None:
            return
        z = self._z
        try:
            self._session.put(
                progress_key(campaign),
                _ENC(body),
                encoding=z.Encoding.APPLICATION_JSON,
                congestion_control=z.CongestionControl.DROP,  # as events: never waits
                priority=z.Priority.DATA_HIGH,
            )
        except Exception as exc:
            self._fail("publishing progress", exc)

    def close(self) -> None:
        """Close the session; idempotent."""
        session, self._session = self._session, None
        if session is not None:
            try:
                session.close()
            except Exception as exc:
                self._fail("closing the hub", exc)

    def __enter__(self) -> Hub:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class NullHub:
    """`Hub`'s methods doing nothing (FLEETSAFE_TELEMETRY=off)."""

    enabled = False
    mode = None
    session = None

    def progress(self, campaign: str | None, counts: Mapping[str, int]) -> None:
        """Nothing."""

    def close(self) -> None:
        """Nothing."""

    def __enter__(self) -> NullHub:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def endpoint_owner(settings: TelemetrySettings | None = None) -> Hub | NullHub:
    """The main process's hub (a router on the endpoint), or `NullHub` when telemetry is off."""
    settings = settings or TelemetrySettings()
    if settings.telemetry == "off":
        return NullHub()
    return Hub(settings)


__all__ = [
    "EVENT_KINDS",
    "LOCAL_CAMPAIGN",
    "SCHEMA_ID",
    "SCHEMA_PATH",
    "VEHICLE_FIELDS",
    "Hub",
    "NullHub",
    "NullTelemetry",
    "PublishPolicy",
    "RunTelemetry",
    "TelemetrySettings",
    "endpoint_owner",
    "escape_chunk",
    "open_run_telemetry",
    "unescape_chunk",
    "zenoh_config",
]
