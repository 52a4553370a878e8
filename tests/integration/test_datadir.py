"""A data directory the service cannot use at start (read-only, disk full, not a directory): one
clear line naming the folder and what to do, exit code 73, no traceback, no restart loop.

Read-only and full file systems are real: a tmpfs mounted (read-only, or tiny and filled) in a
private user and mount namespace (`unshare`), where the command then runs."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from api.process import ROOT, free_port

EXIT_DATA_DIR = 73


def env() -> dict[str, str]:
    e = {k: v for k, v in os.environ.items() if not k.startswith("FLEETSAFE_")}
    e["FLEETSAFE_TELEMETRY"] = "off"
    e["PYTHONPATH"] = str(ROOT)
    return e


def serve_cmd(data: Path) -> str:
    return (f"{sys.executable} -m service.cli serve --host 127.0.0.1 --port {free_port()} "
            f"--data {data}")  # fmt: skip


def make_store(data: Path) -> str:
    """A shell command creating a store (and a key) in ``data``."""
    return (f"{sys.executable} -c \"from service.store import Store; Store('{data}').close()\" && "
            f"{sys.executable} -m service.cli keys create --scope read --data {data} >/dev/null "
            "2>&1")  # fmt: skip


def _unshare_works() -> bool:
    if shutil.which("unshare") is None:
        return False
    probe = subprocess.run(
        ["unshare", "--user", "--map-root-user", "--mount", "sh", "-c",
         "d=$(mktemp -d) && mount -t tmpfs -o size=64k tmpfs $d && umount $d && rmdir $d"],
        capture_output=True, timeout=20,
    )  # fmt: skip
    return probe.returncode == 0


needs_namespaces = pytest.mark.skipif(
    not _unshare_works(), reason="needs unshare with user and mount namespaces (util-linux)"
)


def in_namespace(script: str, mnt: Path) -> subprocess.CompletedProcess[str]:
    """Run ``script`` (sh) with a fresh tmpfs at ``mnt`` in a private mount namespace."""
    mnt.mkdir(parents=True, exist_ok=True)
    return subprocess.run(
        ["unshare", "--user", "--map-root-user", "--mount", "sh", "-c", script],
        capture_output=True, text=True, timeout=120, cwd=ROOT, env=env(),
    )  # fmt: skip


def assert_clear_refusal(p: subprocess.CompletedProcess[str], *words: str) -> None:
    assert p.returncode == EXIT_DATA_DIR, (p.returncode, p.stdout, p.stderr)
    err = p.stderr.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    assert err.startswith("fleetsafe serve: error:") or err.startswith("fleetsafe: error:"), err
    for w in words:
        assert w in err, err


@needs_namespaces
def test_a_read_only_data_directory_is_refused_clearly(tmp_path):
    mnt = tmp_path / "mnt"
    script = (
        f"mount -t tmpfs -o size=32m tmpfs {mnt} && "
        f"{make_store(mnt / 'data')} && mount -o remount,ro {mnt} && "
        f"exec {serve_cmd(mnt / 'data')}"
    )
    p = in_namespace(script, mnt)
    assert_clear_refusal(p, f"{mnt}/data", "not writable", "Read-only file system",
                         "FLEETSAFE_DATA_DIR")  # fmt: skip


@needs_namespaces
def test_a_data_directory_that_cannot_be_created_is_refused_clearly(tmp_path):
    mnt = tmp_path / "mnt"
    script = f"mount -t tmpfs -o ro,size=1m tmpfs {mnt} && exec {serve_cmd(mnt / 'data')}"
    p = in_namespace(script, mnt)
    assert_clear_refusal(p, "cannot create data directory", "Read-only file system")


@needs_namespaces
@pytest.mark.parametrize("existing", [False, True], ids=["new", "existing-store"])
def test_a_full_disk_is_refused_clearly(tmp_path, existing):
    mnt = tmp_path / "mnt"
    make = f"{make_store(mnt / 'data')} && " if existing else ""
    script = (
        f"mount -t tmpfs -o size=32m tmpfs {mnt} && {make}"
        f"(dd if=/dev/zero of={mnt}/filler bs=64k 2>/dev/null; true) && "
        f"exec {serve_cmd(mnt / 'data')}"
    )
    p = in_namespace(script, mnt)
    assert_clear_refusal(p, "disk full", f"{mnt}/data")


def test_a_data_directory_that_is_a_file_is_refused_clearly_by_serve_and_the_factory(tmp_path):
    blocker = tmp_path / "data"
    blocker.write_text("not a folder")
    p = subprocess.run(
        serve_cmd(blocker).split(), capture_output=True, text=True, timeout=60, cwd=ROOT, env=env()
    )
    assert_clear_refusal(p, "not a directory", str(blocker))
    factory = subprocess.run(
        [sys.executable, "-m", "uvicorn", "--factory", "api.app:create_app",
         "--port", str(free_port())],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
        env={**env(), "FLEETSAFE_DATA_DIR": str(blocker)},
    )  # fmt: skip
    assert factory.returncode == EXIT_DATA_DIR and "Traceback" not in factory.stderr
    assert f"fleetsafe: error: data directory {blocker} exists but is not a directory" in (
        factory.stderr
    )
    bad = subprocess.run(
        serve_cmd(tmp_path / "ok").split(), capture_output=True, text=True, timeout=60, cwd=ROOT,
        env={**env(), "FLEETSAFE_MAX_ATTEMPTS": "0"},
    )  # fmt: skip
    assert bad.returncode == 2 and "FLEETSAFE_MAX_ATTEMPTS" in bad.stderr
    assert "Traceback" not in bad.stderr
