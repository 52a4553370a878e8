"""fleetsafe's processes load OpenBLAS with one thread unless told otherwise: numpy's and
scipy's thread pools spun ~0.2 s of CPU at each run process's start, taken from the runs
beside it on a machine whose cores the workers share (`service/__init__.py`)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

PROBE = (
    "import json, os\n"
    "import service\n"
    "import numpy, scipy.linalg\n"
    "from service.run_process import child_environment\n"
    "print(json.dumps({'threads': len(os.listdir('/proc/self/task')),\n"
    "                  'own': os.environ.get('OPENBLAS_NUM_THREADS'),\n"
    "                  'child': child_environment().get('OPENBLAS_NUM_THREADS')}))\n"
)


def _probe(**extra: str) -> dict[str, object]:
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    env.update(extra)
    out = subprocess.run(
        [sys.executable, "-c", PROBE], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    got: dict[str, object] = json.loads(out.stdout)
    return got


def test_a_fleetsafe_process_and_its_run_processes_get_one_blas_thread() -> None:
    got = _probe()
    # numpy and scipy loaded, and no thread beside the main one: no BLAS pool started.
    assert got == {"threads": 1, "own": "1", "child": "1"}


def test_an_empty_value_counts_as_unset() -> None:
    # OpenBLAS takes an empty value as none, and then starts a thread per core.
    got = _probe(OPENBLAS_NUM_THREADS=" ")
    assert got == {"threads": 1, "own": "1", "child": "1"}


def test_a_thread_count_the_environment_sets_is_kept() -> None:
    import numpy as np

    got = _probe(OPENBLAS_NUM_THREADS="2")
    assert got["own"] == "2"
    assert got["child"] == "2"
    assert isinstance(got["threads"], int)
    blas = str(np.__config__.CONFIG["Build Dependencies"]["blas"]["name"])
    # OpenBLAS starts at most one thread per core (another BLAS reads other variables).
    if "openblas" in blas.lower() and len(os.sched_getaffinity(0)) >= 2:
        assert got["threads"] > 1  # the pools it asked for
