"""API keys: scoped, stored hashed in the data directory, compared in constant time.

A key has a scope: ``read`` (GET endpoints, where reads need a key), ``submit`` (also submit and
cancel campaigns) or ``admin`` (everything, including the key listing). Scopes are ordered, so a
higher one includes the lower ones.

Keys created with `fleetsafe keys create` live in ``<data_dir>/api_keys.json`` (mode 0600): one
record per key with its id, name, scope, SHA-256 and creation / revocation times; the key itself
is shown once at creation and never stored. Keys may also come from ``FLEETSAFE_API_KEYS``
(comma-separated, ``scope:KEY`` or a bare KEY, which is admin). With neither, the service
creates an admin key at first start and prints it once. Writers of the file take an exclusive
``flock`` on ``api_keys.lock`` and replace the file atomically, so `fleetsafe keys` may run
while the service serves; the service re-reads the file when it changes (a revoked key stops
working at its next request).

A presented key is hashed and compared with *every* known hash by `hmac.compare_digest`, so the
time taken does not depend on which key, if any, matched or on how much of a hash matched.
"""

from __future__ import annotations

import fcntl
import hashlib
import hmac
import json
import os
import secrets
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal, get_args

Scope = Literal["read", "submit", "admin"]
SCOPES: tuple[str, ...] = get_args(Scope)
_RANK = {s: i for i, s in enumerate(SCOPES)}

KEYS_FILE = "api_keys.json"
LOCK_FILE = "api_keys.lock"
LEGACY_FILE = "api_keys.sha256"
"""Hashes of keys created at first start by earlier versions (one per line; admin scope)."""


class KeysError(ValueError):
    """A key command or file that cannot be used; the message says why."""


def hash_key(key: str) -> str:
    """The stored form of a key (SHA-256, hex)."""
    return hashlib.sha256(key.encode()).hexdigest()


def check_scope(scope: str, *, field: str = "scope") -> Scope:
    if scope not in _RANK:
        raise KeysError(f"{field} must be one of {', '.join(SCOPES)}; got {scope!r}")
    return scope  # type: ignore[return-value]


def allows(have: str, need: str) -> bool:
    """Whether a key of scope ``have`` may do what needs scope ``need``."""
    return _RANK[have] >= _RANK[need]


@dataclass(frozen=True)
class KeyRecord:
    """A stored key: everything but the key itself."""

    id: str
    name: str
    scope: str
    sha256: str
    created_at: str
    revoked_at: str | None = None
    source: str = "file"
    """Where the key comes from: "file" (api_keys.json) or "env" (FLEETSAFE_API_KEYS)."""

    def public(self) -> dict[str, str | None]:
        """The record without its hash (what listings show)."""
        d = asdict(self)
        d.pop("sha256")
        return d


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def parse_env_keys(entries: list[str]) -> list[tuple[Scope, str]]:
    """``FLEETSAFE_API_KEYS`` entries as (scope, key); a bare key is admin."""
    out: list[tuple[Scope, str]] = []
    for entry in entries:
        head, sep, rest = entry.partition(":")
        if sep and head in _RANK and rest:
            out.append((check_scope(head), rest))
        else:
            out.append(("admin", entry))
    return out


class KeyStore:
    """The keys of one data directory (file keys plus environment keys)."""

    def __init__(self, data_dir: Path | str, env_keys: list[str] | None = None) -> None:
        self.data_dir = Path(data_dir).expanduser()
        self.path = self.data_dir / KEYS_FILE
        self._env = [
            KeyRecord(
                id=f"env{i + 1}",
                name="FLEETSAFE_API_KEYS",
                scope=scope,
                sha256=hash_key(key),
                created_at="",
                source="env",
            )
            for i, (scope, key) in enumerate(parse_env_keys(env_keys or []))
        ]
        self._lock = threading.Lock()
        self._stamp: tuple[int, int] | None = None
        self._file: list[KeyRecord] = []

    # ------------------------------------------------------------------ file access
    @contextmanager
    def _locked(self) -> Iterator[None]:
        self.data_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.data_dir / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)

    def _read(self) -> list[KeyRecord]:
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            return []
        try:
            data = json.loads(text)
            return [KeyRecord(**{**r, "source": "file"}) for r in data["keys"]]
        except (ValueError, KeyError, TypeError) as exc:
            raise KeysError(
                f"{self.path} is not a valid key file ({exc}); restore it or move it away and "
                "create new keys with `fleetsafe keys create`"
            ) from None

    def _write(self, records: list[KeyRecord]) -> None:
        body = {"version": 1, "keys": [{k: v for k, v in asdict(r).items() if k != "source"}
                                       for r in records]}  # fmt: skip
        fd, tmp = tempfile.mkstemp(dir=self.data_dir, prefix=".api_keys-", suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(body, f, indent=2)
                f.write("\n")
                f.flush()
                os.fsync(f.fileno())
            os.chmod(tmp, 0o600)
            os.replace(tmp, self.path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def _migrate_legacy(self, records: list[KeyRecord]) -> list[KeyRecord]:
        """Import the first-start key hashes of earlier versions (called under the lock)."""
        legacy = self.data_dir / LEGACY_FILE
        if not legacy.exists():
            return records
        known = {r.sha256 for r in records}
        for line in legacy.read_text().splitlines():
            h = line.strip()
            if h and h not in known:
                records.append(KeyRecord(_new_id(records), "first-start key", "admin", h, _now()))
        self._write(records)
        legacy.unlink()
        return records

    # ------------------------------------------------------------------ queries
    def records(self) -> list[KeyRecord]:
        """Every key, environment keys first (re-reads the file when it changed)."""
        try:
            st = os.stat(self.path)
            stamp: tuple[int, int] | None = (st.st_mtime_ns, st.st_ino)
        except FileNotFoundError:
            stamp = None
        with self._lock:
            if stamp != self._stamp:
                self._file = self._read()
                self._stamp = stamp
            return [*self._env, *self._file]

    def active(self) -> list[KeyRecord]:
        return [r for r in self.records() if r.revoked_at is None]

    def verify(self, key: str) -> KeyRecord | None:
        """The active record of a presented key, or None; constant time over the known hashes."""
        given = hash_key(key)
        found: KeyRecord | None = None
        for r in self.active():  # no early exit: every hash is compared
            if hmac.compare_digest(given, r.sha256):
                found = r
        return found

    # ------------------------------------------------------------------ changes
    def create(self, *, scope: str, name: str = "") -> tuple[str, KeyRecord]:
        """A new key of ``scope``: returns (key, record); only the record is stored."""
        scope = check_scope(scope)
        if len(name) > 100 or not name.isprintable():
            raise KeysError("name must be at most 100 printable characters")
        key = "fsk_" + secrets.token_urlsafe(32)
        with self._locked():
            records = self._migrate_legacy(self._read())
            rec = KeyRecord(_new_id(records), name, scope, hash_key(key), _now())
            self._write([*records, rec])
        return key, rec

    def revoke(self, key_id: str) -> KeyRecord:
        """Revoke a stored key by id (it stops working at once); KeysError if unknown."""
        if any(r.id == key_id for r in self._env):
            raise KeysError(
                f"key {key_id} comes from FLEETSAFE_API_KEYS: remove it there and restart"
            )
        with self._locked():
            records = self._migrate_legacy(self._read())
            for i, r in enumerate(records):
                if r.id == key_id:
                    if r.revoked_at is None:
                        records[i] = KeyRecord(**{**asdict(r), "revoked_at": _now()})
                        self._write(records)
                    return records[i]
        known = ", ".join(r.id for r in records) or "none"
        raise KeysError(f"no key with id {key_id!r} (known ids: {known})")

    def ensure_one(self) -> str | None:
        """With no active key at all, create an admin key and return it (else None)."""
        if self._env:
            return None
        legacy = (self.data_dir / LEGACY_FILE).exists()
        if not legacy and any(r.revoked_at is None for r in self._read()):
            return None
        with self._locked():
            records = self._migrate_legacy(self._read())
        self._stamp = None
        if any(r.revoked_at is None for r in records):
            return None
        key, _ = self.create(scope="admin", name="first-start key")
        return key


def _new_id(records: list[KeyRecord]) -> str:
    taken = {r.id for r in records}
    while True:
        kid = secrets.token_hex(4)
        if kid not in taken:
            return kid
