"""Fixtures shared by the integration tests: a real Dask cluster started as processes."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import pytest

from service.topology import free_port

ROOT = Path(__file__).resolve().parents[2]


@dataclass
class DaskCluster:
    address: str
    """tcp://127.0.0.1:PORT of the scheduler."""
    scheduler: subprocess.Popen[bytes]
    workers: list[subprocess.Popen[bytes]]
    """One `dask worker` process per argument list given to the factory."""
    logs: Path
    """Folder of the processes' output (scheduler.log, worker-1.log, ...): where a test that
    hangs on the cluster shows what it waited for."""


StartCluster = Callable[..., DaskCluster]


@pytest.fixture
def dask_cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[StartCluster]:
    """``start(*worker_args, n_workers=N)``: a `dask scheduler` and one `dask worker` process per
    argument list (e.g. ``["--nthreads", "1"]``), returned once N workers have joined (Dask's
    ``Client.wait_for_workers``); every process is stopped at the end of the test. Their output
    goes to files in ``DaskCluster.logs`` (pytest keeps the last runs' temporary folders)."""
    from distributed import Client

    procs: list[subprocess.Popen[bytes]] = []
    files: list[IO[bytes]] = []

    def spawn(cmd: list[str], log: Path) -> subprocess.Popen[bytes]:
        out = log.open("wb")
        files.append(out)
        p = subprocess.Popen(cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT,
                             env=dict(os.environ, FLEETSAFE_TELEMETRY="off"))  # fmt: skip
        procs.append(p)
        return p

    def start(*worker_args: list[str], n_workers: int) -> DaskCluster:
        logs = tmp_path_factory.mktemp("dask-logs")
        port = free_port()
        addr = f"tcp://127.0.0.1:{port}"
        scheduler = spawn(
            [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1",
             "--port", str(port), "--no-dashboard"], logs / "scheduler.log",
        )  # fmt: skip
        workers = [
            spawn(
                [sys.executable, "-m", "dask", "worker", addr, "--no-dashboard", *args],
                logs / f"worker-{i}.log",
            )
            for i, args in enumerate(worker_args, start=1)
        ]
        with Client(addr, timeout=60) as client:
            client.wait_for_workers(n_workers, timeout=60)
        return DaskCluster(addr, scheduler, workers, logs)

    yield start
    # The workers first, each gone before its scheduler is stopped: a worker sent SIGTERM
    # while its scheduler closes can hang in its own close (Dask's plugin removal cancelled
    # mid-way) until it is killed, 20 s of nothing in about half the tests that stop one.
    workers = [p for p in procs if p.args[3] == "worker"]
    schedulers = [p for p in procs if p.args[3] != "worker"]
    for group in (workers, schedulers):
        for p in group:
            if p.poll() is None:
                p.terminate()
        for p in group:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    for out in files:
        out.close()
