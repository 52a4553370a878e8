"""Embedded SQLite store of campaigns, their runs and the runs' results (stdlib ``sqlite3``).

A *run* is one simulation; a *campaign* is a grid of runs. The store is the single source of
truth of the service: which runs are queued, running, done, failed or cancelled, and the summary
and per-responder event rows of every finished run. Its guarantees:

- **No finished run is lost or counted twice.** `Store.finish_run` stores a run's summary and
  events and marks it done in one transaction; a second finish of the same run is a no-op that
  returns False (the ``run_events`` primary key ``(run_id, seq)`` enforces it once more).
- **No run is handed out twice at once.** `Store.claim_runs` picks and marks runs in one
  ``BEGIN IMMEDIATE`` transaction, so concurrent claimers (threads or processes) serialise.
- **Crash recovery.** `Store.requeue_interrupted` (call it at service start, while no other worker
  process uses the same data directory) puts runs left "running" by a crash back in the queue.

The database is ``<data_dir>/fleetsafe.sqlite3`` in WAL mode (readers never block the writer),
``synchronous=NORMAL`` (a committed transaction survives a process crash; a power loss may lose
the last transactions but never corrupts the file), foreign keys on, and a busy timeout of 30 s.
One `Store` may be shared by the threads of a process (each thread gets its own connection; those
of threads that have ended are closed when a new one is opened) and several processes may open
the same directory (SQLite's file locking). Create stores after forking; a connection inherited
through ``fork`` is never used.

JSON columns (campaign and run specs, summaries, events) are written with ``allow_nan=True``, so
``inf`` and ``nan`` floats round-trip (SQLite stores the text as is). NumPy scalars and arrays are
converted to Python values.

Schema changes are forward migrations: ``_MIGRATIONS[n]`` brings a database from version ``n - 1``
to ``n``; they run in order, in one transaction, when a store is opened. A database without a
``meta`` table is version 0. A database newer than this code is refused (`StoreError`).

Every database problem surfaces as a `StoreError` whose message says what went wrong and what to
do (unwritable directory, disk full, corrupt file, newer schema, database busy).
"""

from __future__ import annotations

import errno
import functools
import json
import os
import sqlite3
import tempfile
import threading
import uuid
import weakref
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, ParamSpec, TypeVar, cast

import numpy as np

if TYPE_CHECKING:  # pandas is imported where a table is built: opening a store does not need it
    import pandas as pd

__all__ = [
    "CAMPAIGN_STATUSES",
    "DB_FILENAME",
    "IDENTITY_FIELDS",
    "RUN_STATUSES",
    "SCHEMA_VERSION",
    "Store",
    "StoreError",
]

DB_FILENAME = "fleetsafe.sqlite3"
MIN_FREE_BYTES = 16 * 2**20
"""Free space a data directory needs when a store opens [bytes]."""
BUSY_TIMEOUT_S = 30.0
"""How long a connection waits for another one's write lock before giving up [s]."""

CAMPAIGN_STATUSES = ("queued", "running", "done", "failed", "cancelled")
RUN_STATUSES = ("queued", "running", "done", "failed", "cancelled")
_FINISHED_CAMPAIGN = ("done", "failed", "cancelled")

IDENTITY_FIELDS = ("scenario", "variant", "mu", "penetration_rate", "seed")
"""Run spec fields that identify a run in the run and event tables: where a summary or event
carries a field of the same name, the spec's value is kept (for other shared names the stored
record's value is kept, e.g. an event's own ``pattern``)."""

SCHEMA_VERSION = 1
"""Schema version this code reads and writes (recorded in the ``meta`` table)."""

_STATUS_CHECK = "CHECK (status IN ('queued', 'running', 'done', 'failed', 'cancelled'))"

_MIGRATIONS: dict[int, list[str]] = {
    1: [
        "CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
        f"""CREATE TABLE campaigns (
            id TEXT PRIMARY KEY,
            name TEXT NOT NULL,
            spec TEXT NOT NULL,
            status TEXT NOT NULL {_STATUS_CHECK},
            created_at TEXT NOT NULL,
            updated_at TEXT NOT NULL
        )""",
        "CREATE INDEX campaigns_created ON campaigns (created_at)",
        "CREATE INDEX campaigns_status_created ON campaigns (status, created_at)",
        f"""CREATE TABLE runs (
            id INTEGER PRIMARY KEY AUTOINCREMENT,
            campaign_id TEXT NOT NULL REFERENCES campaigns (id) ON DELETE CASCADE,
            key TEXT NOT NULL,
            spec TEXT NOT NULL,
            status TEXT NOT NULL {_STATUS_CHECK},
            attempts INTEGER NOT NULL DEFAULT 0,
            error TEXT,
            started_at TEXT,
            finished_at TEXT,
            summary TEXT,
            UNIQUE (campaign_id, key)
        )""",
        "CREATE INDEX runs_campaign_status ON runs (campaign_id, status)",
        "CREATE INDEX runs_status ON runs (status, id)",
        """CREATE TABLE run_events (
            run_id INTEGER NOT NULL REFERENCES runs (id) ON DELETE CASCADE,
            seq INTEGER NOT NULL,
            data TEXT NOT NULL,
            PRIMARY KEY (run_id, seq)
        ) WITHOUT ROWID""",
    ],
}
"""Forward migrations: ``_MIGRATIONS[n]`` takes a database from version n - 1 to n."""

_FIX_DIR = "set FLEETSAFE_DATA_DIR to a writable folder"

P = ParamSpec("P")
R = TypeVar("R")


class StoreError(RuntimeError):
    """The store cannot do its work; the message says why and what to do."""


# ---------------------------------------------------------------------------------------- helpers
def _now() -> str:
    """The current time as ISO-8601 UTC with microseconds (sorts lexicographically)."""
    return datetime.now(UTC).isoformat(timespec="microseconds")


def _json_default(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, Path):
        return str(v)
    raise TypeError(f"value of type {type(v).__name__} is not JSON serialisable: {v!r}")


def _dumps(v: Any) -> str:
    """JSON text that round-trips inf and nan (NaN / Infinity tokens, read back by `_loads`)."""
    return json.dumps(v, allow_nan=True, default=_json_default, separators=(",", ":"))


def _loads(s: str | None) -> Any:
    return None if s is None else json.loads(s)


def _describe(exc: sqlite3.Error, path: Path) -> str:
    """A message for a SQLite error that says what to do about it."""
    msg = str(exc)
    low = msg.lower()
    if "disk is full" in low or "disk full" in low:
        return f"disk full writing {path} ({msg}): free space on that disk or {_FIX_DIR} elsewhere"
    if "not a database" in low or "malformed" in low or "corrupt" in low:
        return (
            f"{path} is corrupt or not a fleetsafe database ({msg}): move it away (the service "
            "then starts with an empty store) or restore it from a backup"
        )
    if "readonly" in low or "read-only" in low or "unable to open" in low:
        return f"cannot write {path} ({msg}): {_FIX_DIR}"
    if "locked" in low or "busy" in low:
        return (
            f"{path} stayed locked by another connection for more than {BUSY_TIMEOUT_S:g} s "
            f"({msg}); retry, or look for a stuck process using that data directory"
        )
    return f"database error on {path}: {type(exc).__name__}: {msg}"


def _guarded(fn: Callable[P, R]) -> Callable[P, R]:
    """Turn any `sqlite3.Error` raised by a `Store` method into a `StoreError`."""

    @functools.wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return fn(*args, **kwargs)
        except sqlite3.Error as exc:
            store = args[0]
            assert isinstance(store, Store)
            raise StoreError(_describe(exc, store.path)) from exc

    return wrapper


def _check_status(status: str, allowed: Sequence[str], what: str) -> None:
    if status not in allowed:
        raise ValueError(f"{what} status must be one of {', '.join(allowed)}; got {status!r}")


def _check_page(limit: int, offset: int) -> None:
    if limit < 0 or offset < 0:
        raise ValueError(f"limit and offset must be >= 0; got limit={limit}, offset={offset}")


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts as one level with dotted keys ({"a": {"b": 1}} -> {"a.b": 1})."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, f"{name}."))
        else:
            out[name] = v
    return out


def _merge_record(base: dict[str, Any], record: dict[str, Any]) -> dict[str, Any]:
    """``base`` (run id, key, flattened spec) plus a summary or event row; see IDENTITY_FIELDS."""
    row = dict(base)
    for k, v in record.items():
        if k in IDENTITY_FIELDS and k in base:
            continue
        if k in ("run_id", "key"):
            continue
        row[k] = v
    return row


# ------------------------------------------------------------------------------------------ store
class Store:
    """Campaigns, runs and results in ``<data_dir>/fleetsafe.sqlite3``; see the module docstring.

    Methods that take an unknown run id raise `KeyError`; bad arguments raise `ValueError`;
    database problems raise `StoreError`.
    """

    def __init__(self, data_dir: Path | str) -> None:
        self.data_dir = Path(data_dir).expanduser()
        self.path = self.data_dir / DB_FILENAME
        self._prepare_dir()
        self._lock = threading.Lock()
        self._local = threading.local()
        # Every open connection with (a weak reference to) the thread that opened it: threads
        # come and go (the API's worker threads are discarded when idle), so the connections of
        # threads that have ended are closed whenever a new one is opened (`_take_dead`).
        self._conns: list[tuple[weakref.ref[threading.Thread], sqlite3.Connection]] = []
        self._pid = os.getpid()
        self._closed = False
        try:
            self._open()
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ opening
    def _prepare_dir(self) -> None:
        d = self.data_dir
        try:
            d.mkdir(parents=True, exist_ok=True)
        except FileExistsError:
            raise StoreError(
                f"data directory {d} exists but is not a directory: {_FIX_DIR}"
            ) from None
        except OSError as exc:
            raise StoreError(
                f"cannot create data directory {d} ({exc.strerror or exc}): {_FIX_DIR}"
            ) from exc
        if not d.is_dir():
            raise StoreError(f"data directory {d} is not a directory: {_FIX_DIR}")
        try:  # a real write: os.access is wrong for root and for read-only mounts
            with tempfile.TemporaryFile(dir=d, prefix=".fleetsafe-probe-") as probe:
                probe.write(b"\0" * 4096)
                probe.flush()
                os.fsync(probe.fileno())
        except OSError as exc:
            if exc.errno in (errno.ENOSPC, errno.EDQUOT):
                raise StoreError(
                    f"disk full: cannot write in data directory {d} ({exc.strerror}): free "
                    f"space on that disk or {_FIX_DIR} elsewhere"
                ) from exc
            raise StoreError(
                f"data directory {d} is not writable ({exc.strerror or exc}): {_FIX_DIR}"
            ) from exc
        st = os.statvfs(d)
        free = st.f_bavail * st.f_frsize
        if free < MIN_FREE_BYTES:
            raise StoreError(
                f"disk full: only {free / 2**20:.1f} MiB free for data directory {d} (at least "
                f"{MIN_FREE_BYTES // 2**20} MiB needed): free space on that disk or {_FIX_DIR} "
                "elsewhere"
            )
        if self.path.exists() and not self.path.is_file():
            raise StoreError(f"{self.path} exists but is not a file: move it away or {_FIX_DIR}")

    @_guarded
    def _open(self) -> None:
        conn = self._conn()
        mode = conn.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        if str(mode).lower() != "wal":
            raise StoreError(
                f"{self.path}: SQLite refused WAL mode (got {mode!r}); the data directory must be "
                f"on a local file system: {_FIX_DIR}"
            )
        self._migrate(conn)

    @staticmethod
    def _read_version(conn: sqlite3.Connection) -> int:
        has_meta = conn.execute(
            "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'meta'"
        ).fetchone()
        if not has_meta:
            return 0
        row = conn.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        if row is None:
            return 0
        try:
            return int(row[0])
        except ValueError:
            raise sqlite3.DatabaseError(
                f"corrupt: meta.schema_version is not an integer: {row[0]!r}"
            ) from None

    def _migrate(self, conn: sqlite3.Connection) -> None:
        target = SCHEMA_VERSION
        version = self._read_version(conn)
        if version == target:
            return
        if version > target:
            raise StoreError(
                f"{self.path} has schema version {version}, newer than this fleetsafe "
                f"(version {target}): upgrade fleetsafe, or {_FIX_DIR} other than this one"
            )
        with self._tx() as c:
            version = self._read_version(c)  # another process may have migrated meanwhile
            if version > target:
                raise StoreError(
                    f"{self.path} has schema version {version}, newer than this fleetsafe "
                    f"(version {target}): upgrade fleetsafe, or {_FIX_DIR} other than this one"
                )
            for v in range(version + 1, target + 1):
                if v not in _MIGRATIONS:
                    raise StoreError(f"no migration to schema version {v} (internal error)")
                for sql in _MIGRATIONS[v]:
                    try:
                        c.execute(sql)
                    except sqlite3.OperationalError as exc:
                        raise StoreError(
                            f"cannot migrate {self.path} to schema version {v} ({exc}); the file "
                            "may not be a fleetsafe database: move it away or restore a backup"
                        ) from exc
            c.execute(
                "INSERT INTO meta (key, value) VALUES ('schema_version', ?) "
                "ON CONFLICT (key) DO UPDATE SET value = excluded.value",
                (str(target),),
            )

    # -------------------------------------------------------------- connections
    def _conn(self) -> sqlite3.Connection:
        """This thread's connection (opened on first use)."""
        if self._closed:
            raise StoreError(f"store on {self.path} is closed")
        pid = os.getpid()
        if pid != self._pid:  # forked: never touch the parent's connections
            with self._lock:
                self._local = threading.local()
                self._conns = []
                self._pid = pid
        conn: sqlite3.Connection | None = getattr(self._local, "conn", None)
        if conn is None:
            conn = sqlite3.connect(
                self.path, timeout=BUSY_TIMEOUT_S, isolation_level=None, check_same_thread=False
            )
            try:
                conn.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
                conn.execute("PRAGMA foreign_keys = ON")
                conn.execute("PRAGMA synchronous = NORMAL")
            except BaseException:
                conn.close()
                raise
            self._local.conn = conn
            with self._lock:
                dead = self._take_dead()
                self._conns.append((weakref.ref(threading.current_thread()), conn))
            for old in dead:
                try:
                    old.close()
                except sqlite3.Error:  # pragma: no cover - closing is best effort
                    pass
        return conn

    def _take_dead(self) -> list[sqlite3.Connection]:
        """Drop the connections of threads that have ended from `_conns` and return them.

        Call it holding `_lock`; the caller closes them (allowed from any thread: connections
        are opened with ``check_same_thread=False``, and a thread that has ended uses none).
        """
        live: list[tuple[weakref.ref[threading.Thread], sqlite3.Connection]] = []
        dead: list[sqlite3.Connection] = []
        for ref, conn in self._conns:
            thread = ref()
            if thread is not None and thread.is_alive():
                live.append((ref, conn))
            else:
                dead.append(conn)
        self._conns = live
        return dead

    @contextmanager
    def _tx(self, *, immediate: bool = True) -> Iterator[sqlite3.Connection]:
        """One transaction on this thread's connection: committed on success, else rolled back.

        ``immediate`` takes the write lock at the start (no upgrade deadlock between writers);
        a deferred transaction gives readers one consistent snapshot.
        """
        conn = self._conn()
        conn.execute("BEGIN IMMEDIATE" if immediate else "BEGIN")
        try:
            yield conn
            # Inside the try: a COMMIT that fails (disk full, I/O error, a deferred constraint)
            # does not always end the transaction, and one left open would hold the write lock
            # for every later call on this connection and every other one.
            conn.execute("COMMIT")
        except BaseException:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            raise

    def close(self) -> None:
        """Close every connection of this store (idempotent)."""
        with self._lock:
            self._closed = True
            conns, self._conns = self._conns, []
        for _, conn in conns:
            try:
                conn.close()
            except sqlite3.Error:  # pragma: no cover - closing is best effort
                pass
        self._local = threading.local()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @_guarded
    def schema_version(self) -> int:
        """The schema version recorded in the database."""
        return self._read_version(self._conn())

    # ---------------------------------------------------------------- campaigns
    @_guarded
    def create_campaign(
        self, *, name: str, spec: dict[str, Any], runs: list[tuple[str, dict[str, Any]]]
    ) -> str:
        """Insert a campaign (status "queued") and its runs (queued, 0 attempts) atomically.

        ``runs`` is a list of (key, run spec); keys must be unique within the campaign and there
        must be at least one run. Returns the campaign id (32 hex digits).
        """
        if not runs:
            raise ValueError("a campaign needs at least one run")
        seen: set[str] = set()
        for key, _ in runs:
            if key in seen:
                raise ValueError(f"run keys must be unique within a campaign; {key!r} repeats")
            seen.add(key)
        cid = uuid.uuid4().hex
        now = _now()
        spec_json = _dumps(spec)
        rows = [(cid, str(k), _dumps(s)) for k, s in runs]
        with self._tx() as c:
            c.execute(
                "INSERT INTO campaigns (id, name, spec, status, created_at, updated_at) "
                "VALUES (?, ?, ?, 'queued', ?, ?)",
                (cid, name, spec_json, now, now),
            )
            c.executemany(
                "INSERT INTO runs (campaign_id, key, spec, status, attempts) "
                "VALUES (?, ?, ?, 'queued', 0)",
                rows,
            )
        return cid

    @staticmethod
    def _counts(c: sqlite3.Connection, ids: Sequence[str]) -> dict[str, dict[str, int]]:
        out = {i: dict.fromkeys((*RUN_STATUSES, "total"), 0) for i in ids}
        if not ids:
            return out
        for cid in ids:  # indexed (runs_campaign_status); no limit on SQL variables
            for status, n in c.execute(
                "SELECT status, COUNT(*) FROM runs WHERE campaign_id = ? GROUP BY status", (cid,)
            ):
                out[cid][status] = n
                out[cid]["total"] += n
        return out

    @staticmethod
    def _campaign_dict(row: tuple[Any, ...], counts: dict[str, int]) -> dict[str, Any]:
        cid, name, spec, status, created_at, updated_at = row
        return {
            "id": cid,
            "name": name,
            "spec": _loads(spec),
            "status": status,
            "created_at": created_at,
            "updated_at": updated_at,
            "counts": counts,
        }

    _CAMPAIGN_COLS = "id, name, spec, status, created_at, updated_at"

    @_guarded
    def get_campaign(self, campaign_id: str) -> dict[str, Any] | None:
        """The campaign with its run counts per status (and "total"), or None if unknown."""
        with self._tx(immediate=False) as c:
            row = c.execute(
                f"SELECT {self._CAMPAIGN_COLS} FROM campaigns WHERE id = ?", (campaign_id,)
            ).fetchone()
            if row is None:
                return None
            counts = self._counts(c, [campaign_id])[campaign_id]
        return self._campaign_dict(row, counts)

    @_guarded
    def list_campaigns(
        self, *, status: str | None = None, limit: int = 50, offset: int = 0
    ) -> tuple[list[dict[str, Any]], int]:
        """Campaigns newest first (as `get_campaign`), one page, and how many match in all."""
        _check_page(limit, offset)
        where, args = "", cast(tuple[Any, ...], ())
        if status is not None:
            _check_status(status, CAMPAIGN_STATUSES, "campaign")
            where, args = "WHERE status = ?", (status,)
        with self._tx(immediate=False) as c:
            total = c.execute(f"SELECT COUNT(*) FROM campaigns {where}", args).fetchone()[0]
            rows = c.execute(
                f"SELECT {self._CAMPAIGN_COLS} FROM campaigns {where} "
                "ORDER BY created_at DESC, rowid DESC LIMIT ? OFFSET ?",
                (*args, limit, offset),
            ).fetchall()
            counts = self._counts(c, [r[0] for r in rows])
        return [self._campaign_dict(r, counts[r[0]]) for r in rows], int(total)

    @_guarded
    def set_campaign_status(self, campaign_id: str, status: str) -> None:
        """Set a campaign's status (queued|running|done|failed|cancelled); KeyError if unknown."""
        _check_status(status, CAMPAIGN_STATUSES, "campaign")
        with self._tx() as c:
            cur = c.execute(
                "UPDATE campaigns SET status = ?, updated_at = ? WHERE id = ?",
                (status, _now(), campaign_id),
            )
            if cur.rowcount == 0:
                raise KeyError(f"unknown campaign {campaign_id!r}")

    @_guarded
    def cancel_campaign(self, campaign_id: str) -> bool:
        """Cancel a campaign: its queued runs become "cancelled", the campaign "cancelled".

        Running runs are left for the caller to stop (their results are still stored when they
        finish). False if the id is unknown or the campaign has already finished.
        """
        now = _now()
        with self._tx() as c:
            row = c.execute("SELECT status FROM campaigns WHERE id = ?", (campaign_id,)).fetchone()
            if row is None or row[0] in _FINISHED_CAMPAIGN:
                return False
            c.execute(
                "UPDATE runs SET status = 'cancelled', finished_at = ? "
                "WHERE campaign_id = ? AND status = 'queued'",
                (now, campaign_id),
            )
            c.execute(
                "UPDATE campaigns SET status = 'cancelled', updated_at = ? WHERE id = ?",
                (now, campaign_id),
            )
        return True

    @staticmethod
    def _complete_if_finished(c: sqlite3.Connection, campaign_id: str, now: str) -> None:
        """A campaign without queued or running runs is over: "done" if a run of it is done,
        "failed" if every run failed (a cancelled one keeps its status)."""
        left, done = c.execute(
            "SELECT COALESCE(SUM(status IN ('queued', 'running')), 0), "
            "COALESCE(SUM(status = 'done'), 0) FROM runs WHERE campaign_id = ?",
            (campaign_id,),
        ).fetchone()
        if left == 0:
            c.execute(
                "UPDATE campaigns SET status = ?1, updated_at = ?2 WHERE id = ?3 AND "
                "(status IN ('queued', 'running') OR (status = 'failed' AND ?1 = 'done'))",
                ("done" if done else "failed", now, campaign_id),
            )

    # --------------------------------------------------------------------- runs
    _RUN_COLS = (
        "id, campaign_id, key, spec, status, attempts, error, started_at, finished_at, summary"
    )

    @staticmethod
    def _run_dict(row: tuple[Any, ...]) -> dict[str, Any]:
        rid, cid, key, spec, status, attempts, error, started, finished, summary = row
        return {
            "id": rid,
            "campaign_id": cid,
            "key": key,
            "spec": _loads(spec),
            "status": status,
            "attempts": attempts,
            "error": error,
            "started_at": started,
            "finished_at": finished,
            "summary": _loads(summary),
        }

    @_guarded
    def get_run(self, run_id: int) -> dict[str, Any] | None:
        """One run (as in `list_runs`), or None if unknown."""
        row = (
            self._conn()
            .execute(f"SELECT {self._RUN_COLS} FROM runs WHERE id = ?", (int(run_id),))
            .fetchone()
        )
        return None if row is None else self._run_dict(row)

    @_guarded
    def list_runs(
        self, campaign_id: str, *, status: str | None = None, limit: int = 100, offset: int = 0
    ) -> tuple[list[dict[str, Any]], int]:
        """A campaign's runs in id order, one page, and how many match in all."""
        _check_page(limit, offset)
        where, args = "WHERE campaign_id = ?", cast(tuple[Any, ...], (campaign_id,))
        if status is not None:
            _check_status(status, RUN_STATUSES, "run")
            where, args = where + " AND status = ?", (campaign_id, status)
        with self._tx(immediate=False) as c:
            total = c.execute(f"SELECT COUNT(*) FROM runs {where}", args).fetchone()[0]
            rows = c.execute(
                f"SELECT {self._RUN_COLS} FROM runs {where} ORDER BY id LIMIT ? OFFSET ?",
                (*args, limit, offset),
            ).fetchall()
        return [self._run_dict(r) for r in rows], int(total)

    @_guarded
    def claim_runs(self, *, limit: int, campaign_id: str | None = None) -> list[dict[str, Any]]:
        """Atomically take up to ``limit`` queued runs of campaigns that are not cancelled.

        Oldest campaign first, then run id order; only of ``campaign_id`` if given. The runs
        become "running" with attempts + 1 and started_at now, their campaigns "running" if they
        were "queued". Returns the runs (as in `list_runs`, after the update).
        """
        if limit <= 0:
            return []
        now = _now()
        where, args = "", cast(tuple[Any, ...], ())
        if campaign_id is not None:
            where, args = "AND r.campaign_id = ?", (campaign_id,)
        cols = ", ".join(f"r.{c.strip()}" for c in self._RUN_COLS.split(","))
        with self._tx() as c:
            rows = c.execute(
                f"SELECT {cols} FROM runs r JOIN campaigns k ON k.id = r.campaign_id "
                f"WHERE r.status = 'queued' AND k.status != 'cancelled' {where} "
                "ORDER BY k.created_at, k.rowid, r.id LIMIT ?",
                (*args, int(limit)),
            ).fetchall()
            # executemany, not IN (...): no limit on SQL variables however many runs are claimed
            c.executemany(
                "UPDATE runs SET status = 'running', attempts = attempts + 1, started_at = ?, "
                "finished_at = NULL WHERE id = ?",
                [(now, r[0]) for r in rows],
            )
            c.executemany(
                "UPDATE campaigns SET status = 'running', updated_at = ? "
                "WHERE id = ? AND status = 'queued'",
                [(now, cid) for cid in dict.fromkeys(r[1] for r in rows)],
            )
        claimed = []
        for r in rows:  # as the rows now are (nothing else wrote them inside the transaction)
            d = self._run_dict(r)
            d.update(status="running", attempts=d["attempts"] + 1, started_at=now, finished_at=None)
            claimed.append(d)
        return claimed

    @_guarded
    def finish_run(
        self, run_id: int, *, summary: dict[str, Any], events: list[dict[str, Any]]
    ) -> bool:
        """Store a run's result and mark it done, in one transaction.

        Already done: nothing changes, returns False (a result is never counted twice). Otherwise
        (running, or queued/failed/cancelled meanwhile: a finished result is never thrown away)
        stores the summary and the events (``seq`` = position in ``events``), clears the error,
        sets finished_at, completes the campaign if no queued or running run is left, and returns
        True. KeyError for an unknown run.
        """
        run_id = int(run_id)
        summary_json = _dumps(summary)
        event_rows = [(run_id, i, _dumps(e)) for i, e in enumerate(events)]
        now = _now()
        with self._tx() as c:
            row = c.execute(
                "SELECT status, campaign_id FROM runs WHERE id = ?", (run_id,)
            ).fetchone()
            if row is None:
                raise KeyError(f"unknown run {run_id}")
            status, cid = row
            if status == "done":
                return False
            c.execute(
                "UPDATE runs SET status = 'done', summary = ?, error = NULL, finished_at = ? "
                "WHERE id = ?",
                (summary_json, now, run_id),
            )
            c.executemany("INSERT INTO run_events (run_id, seq, data) VALUES (?, ?, ?)", event_rows)
            self._complete_if_finished(c, cid, now)
        return True

    @_guarded
    def fail_run(self, run_id: int, *, error: str, retry: bool) -> None:
        """Record a failed attempt of a run.

        ``retry``: back to "queued" (attempts kept; a finished campaign becomes "running"
        again); else "failed". A run of a cancelled campaign becomes "cancelled" either way (a
        cancel kills its runs: on a last attempt too, that is not a failure). The error is
        stored either way. A run already done is left as it is. Then the campaign completion
        check of `finish_run`. KeyError for an unknown run.
        """
        run_id = int(run_id)
        now = _now()
        with self._tx() as c:
            row = c.execute(
                "SELECT r.status, r.campaign_id, k.status FROM runs r "
                "JOIN campaigns k ON k.id = r.campaign_id WHERE r.id = ?",
                (run_id,),
            ).fetchone()
            if row is None:
                raise KeyError(f"unknown run {run_id}")
            status, cid, campaign_status = row
            if status == "done":
                return
            if retry and campaign_status != "cancelled":
                c.execute(
                    "UPDATE runs SET status = 'queued', error = ?, started_at = NULL, "
                    "finished_at = NULL WHERE id = ?",
                    (error, run_id),
                )
                c.execute(  # a run put back into a campaign that had completed
                    "UPDATE campaigns SET status = 'running', updated_at = ? "
                    "WHERE id = ? AND status IN ('done', 'failed')",
                    (now, cid),
                )
            else:
                new = "cancelled" if campaign_status == "cancelled" else "failed"
                c.execute(
                    "UPDATE runs SET status = ?, error = ?, finished_at = ? WHERE id = ?",
                    (new, error, now, run_id),
                )
            self._complete_if_finished(c, cid, now)

    @_guarded
    def requeue_interrupted(self) -> int:
        """Put every "running" run back in the queue (at service start, after a crash).

        Runs of cancelled campaigns become "cancelled" instead (and their campaigns complete).
        Returns how many runs were requeued. Call it only while no other process is running runs
        of this data directory: it cannot tell their runs from interrupted ones.
        """
        now = _now()
        with self._tx() as c:
            n = c.execute(
                "UPDATE runs SET status = 'queued', started_at = NULL WHERE status = 'running' "
                "AND campaign_id IN (SELECT id FROM campaigns WHERE status != 'cancelled')"
            ).rowcount
            cancelled = [
                r[0]
                for r in c.execute(
                    "SELECT DISTINCT campaign_id FROM runs WHERE status = 'running'"
                ).fetchall()
            ]
            c.execute(
                "UPDATE runs SET status = 'cancelled', finished_at = ? WHERE status = 'running'",
                (now,),
            )
            for cid in cancelled:
                self._complete_if_finished(c, cid, now)
        return int(n)

    @_guarded
    def requeue_runs(self, run_ids: Sequence[int], *, reason: str) -> int:
        """Put these runs, if still "running", back in the queue without counting the attempt.

        For a graceful shutdown: the runs were stopped by the service, not failed, so their
        attempt counter goes back by one and ``reason`` is recorded as their last error. Runs of
        cancelled campaigns become "cancelled". Returns how many runs were requeued.
        """
        now = _now()
        n = 0
        with self._tx() as c:
            for rid in run_ids:
                row = c.execute(
                    "SELECT r.status, r.campaign_id, k.status FROM runs r "
                    "JOIN campaigns k ON k.id = r.campaign_id WHERE r.id = ?",
                    (int(rid),),
                ).fetchone()
                if row is None or row[0] != "running":
                    continue
                if row[2] == "cancelled":
                    c.execute(
                        "UPDATE runs SET status = 'cancelled', finished_at = ? WHERE id = ?",
                        (now, int(rid)),
                    )
                    self._complete_if_finished(c, row[1], now)
                    continue
                c.execute(
                    "UPDATE runs SET status = 'queued', started_at = NULL, error = ?, "
                    "attempts = MAX(attempts - 1, 0) WHERE id = ?",
                    (reason, int(rid)),
                )
                n += 1
        return n

    @_guarded
    def status_counts(self) -> dict[str, dict[str, int]]:
        """{"runs": {status: n}, "campaigns": {status: n}} over the whole store (every status)."""
        out = {
            "runs": dict.fromkeys(RUN_STATUSES, 0),
            "campaigns": dict.fromkeys(CAMPAIGN_STATUSES, 0),
        }
        with self._tx(immediate=False) as c:
            for status, n in c.execute("SELECT status, COUNT(*) FROM runs GROUP BY status"):
                out["runs"][status] = int(n)
            for status, n in c.execute("SELECT status, COUNT(*) FROM campaigns GROUP BY status"):
                out["campaigns"][status] = int(n)
        return out

    # ------------------------------------------------------------------- tables
    @_guarded
    def campaign_run_table(self, campaign_id: str) -> pd.DataFrame:
        """One row per done run: run_id, key, the flattened run spec, then every summary field.

        Nested spec dicts become dotted columns. See IDENTITY_FIELDS for shared names. An
        unknown campaign or one without done runs gives an empty frame (columns run_id, key).
        """
        return self._run_table(self._conn(), campaign_id)

    @_guarded
    def campaign_event_table(self, campaign_id: str) -> pd.DataFrame:
        """One row per stored event of a campaign's done runs, in (run id, seq) order.

        Columns: run_id, key, the flattened run spec (scenario, variant, mu, penetration_rate,
        seed, ...), then the event's fields. Empty frame (run_id, key) if there are none.
        """
        with self._tx(immediate=False) as c:
            return self._event_table(c, campaign_id)

    @_guarded
    def campaign_snapshot(
        self, campaign_id: str
    ) -> tuple[dict[str, Any] | None, pd.DataFrame, pd.DataFrame]:
        """The campaign (as `get_campaign`), its run table and its event table, from one read.

        All three come from one read transaction (one WAL snapshot), so a run finishing
        meanwhile is in all of them or in none: the run counts, the run rows and the event rows
        agree. Calling `get_campaign`, `campaign_run_table` and `campaign_event_table` one after
        the other can mix runs finished between the calls. An unknown campaign gives
        ``(None, empty, empty)`` (the tables as for an unknown id).
        """
        with self._tx(immediate=False) as c:
            row = c.execute(
                f"SELECT {self._CAMPAIGN_COLS} FROM campaigns WHERE id = ?", (campaign_id,)
            ).fetchone()
            campaign = (
                None
                if row is None
                else self._campaign_dict(row, self._counts(c, [campaign_id])[campaign_id])
            )
            runs = self._run_table(c, campaign_id)
            events = self._event_table(c, campaign_id)
        return campaign, runs, events

    @staticmethod
    def _run_table(c: sqlite3.Connection, campaign_id: str) -> pd.DataFrame:
        """`campaign_run_table` read on ``c`` (inside the caller's transaction, if any)."""
        rows = c.execute(
            "SELECT id, key, spec, summary FROM runs WHERE campaign_id = ? AND status = 'done' "
            "ORDER BY id",
            (campaign_id,),
        ).fetchall()
        import pandas as pd

        records = []
        for rid, key, spec, summary in rows:
            base = {"run_id": rid, "key": key, **_flatten(_loads(spec) or {})}
            records.append(_merge_record(base, _loads(summary) or {}))
        if not records:
            return pd.DataFrame({"run_id": pd.Series(dtype="int64"), "key": pd.Series(dtype=str)})
        return pd.DataFrame.from_records(records)

    @staticmethod
    def _event_table(c: sqlite3.Connection, campaign_id: str) -> pd.DataFrame:
        """`campaign_event_table` read on ``c``; call it inside a read transaction (two SELECTs)."""
        runs = {
            rid: {"run_id": rid, "key": key, **_flatten(_loads(spec) or {})}
            for rid, key, spec in c.execute(
                "SELECT id, key, spec FROM runs WHERE campaign_id = ? AND status = 'done'",
                (campaign_id,),
            )
        }
        events = c.execute(
            "SELECT e.run_id, e.data FROM run_events e JOIN runs r ON r.id = e.run_id "
            "WHERE r.campaign_id = ? AND r.status = 'done' ORDER BY e.run_id, e.seq",
            (campaign_id,),
        ).fetchall()
        records = [_merge_record(runs[rid], _loads(data) or {}) for rid, data in events]
        import pandas as pd

        if not records:
            return pd.DataFrame({"run_id": pd.Series(dtype="int64"), "key": pd.Series(dtype=str)})
        return pd.DataFrame.from_records(records)
