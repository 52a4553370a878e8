"""API keys: stored hashed, scoped, revocable; the `fleetsafe keys` commands on a real folder."""

from __future__ import annotations

import json
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from service.keys import KeysError, KeyStore, allows, hash_key, parse_env_keys

ROOT = Path(__file__).resolve().parents[2]


def test_a_created_key_verifies_with_its_scope_and_only_its_hash_is_stored(tmp_path):
    keys = KeyStore(tmp_path)
    key, rec = keys.create(scope="submit", name="ci runner")
    assert rec.scope == "submit" and rec.name == "ci runner" and len(key) >= 40
    assert keys.verify(key) == rec
    assert keys.verify(key + "x") is None and keys.verify("") is None
    text = (tmp_path / "api_keys.json").read_text()
    assert key not in text and hash_key(key) in text
    assert stat.S_IMODE((tmp_path / "api_keys.json").stat().st_mode) == 0o600


def test_scopes_are_ordered():
    assert allows("admin", "submit") and allows("admin", "read") and allows("submit", "read")
    assert not allows("read", "submit") and not allows("submit", "admin")
    assert allows("read", "read")


def test_a_revoked_key_stops_working_for_a_store_that_already_read_the_file(tmp_path):
    server_view = KeyStore(tmp_path)  # as the service holds it
    key, rec = KeyStore(tmp_path).create(scope="read")
    assert server_view.verify(key) is not None
    KeyStore(tmp_path).revoke(rec.id)  # another process: `fleetsafe keys revoke`
    assert server_view.verify(key) is None
    assert server_view.records()[0].revoked_at is not None


def test_unknown_ids_and_scopes_are_refused_naming_the_accepted_values(tmp_path):
    keys = KeyStore(tmp_path)
    with pytest.raises(KeysError, match="scope must be one of read, submit, admin"):
        keys.create(scope="root")
    _, rec = keys.create(scope="read")
    with pytest.raises(KeysError, match=f"known ids: {rec.id}"):
        keys.revoke("nope")


def test_environment_keys_default_to_admin_and_take_a_scope_prefix(tmp_path):
    assert parse_env_keys(["k1", "read:k2", "submit:k3", "weird:k4"]) == [
        ("admin", "k1"), ("read", "k2"), ("submit", "k3"), ("admin", "weird:k4"),
    ]  # fmt: skip
    keys = KeyStore(tmp_path, ["k1", "read:k2"])
    assert keys.verify("k1").scope == "admin" and keys.verify("k2").scope == "read"
    assert keys.verify("read:k2") is None
    with pytest.raises(KeysError, match="FLEETSAFE_API_KEYS"):
        keys.revoke("env1")
    assert keys.ensure_one() is None  # keys exist: nothing is created


def test_first_start_creates_one_admin_key_once(tmp_path):
    key = KeyStore(tmp_path).ensure_one()
    assert key is not None and KeyStore(tmp_path).verify(key).scope == "admin"
    assert KeyStore(tmp_path).ensure_one() is None


def test_first_start_hashes_of_earlier_versions_are_imported_as_admin_keys(tmp_path):
    (tmp_path / "api_keys.sha256").write_text(hash_key("old-key") + "\n")
    keys = KeyStore(tmp_path)
    assert keys.ensure_one() is None
    assert keys.verify("old-key").scope == "admin"
    assert not (tmp_path / "api_keys.sha256").exists()


def test_a_corrupt_key_file_is_reported_not_ignored(tmp_path):
    (tmp_path / "api_keys.json").write_text("{not json")
    with pytest.raises(KeysError, match="not a valid key file"):
        KeyStore(tmp_path).verify("k")


def keys_cli(*args: str, data: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "service.cli", "keys", *args, "--data", str(data)],
        capture_output=True, text=True, cwd=ROOT, timeout=60,
    )  # fmt: skip


def test_keys_commands_create_list_and_revoke(tmp_path):
    made = keys_cli("create", "--scope", "submit", "--name", "nightly", "--json", data=tmp_path)
    assert made.returncode == 0, made.stderr
    created = json.loads(made.stdout)
    assert created["scope"] == "submit" and "sha256" not in created
    listed = json.loads(keys_cli("list", "--json", data=tmp_path).stdout)
    assert [k["id"] for k in listed] == [created["id"]]
    assert "sha256" not in listed[0] and created["key"] not in json.dumps(listed)
    assert KeyStore(tmp_path).verify(created["key"]) is not None
    assert keys_cli("revoke", created["id"], data=tmp_path).returncode == 0
    assert KeyStore(tmp_path).verify(created["key"]) is None
    bad = keys_cli("revoke", "nope", data=tmp_path)
    assert bad.returncode == 2 and "no key with id 'nope'" in bad.stderr
    assert "Traceback" not in bad.stderr
