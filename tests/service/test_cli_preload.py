"""`fleetsafe campaign run` imports what its end needs (statistics, figure) while the runs
execute, on a core they leave idle: when each rule starts the imports, and that they happen."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from service.cli import END_MODULES, EndPreload


def counts(queued: int, running: int, done: int = 0) -> dict[str, int]:
    return {"queued": queued, "running": running, "done": done, "failed": 0}


def test_with_as_many_workers_as_cores_it_waits_for_the_last_runs() -> None:
    p = EndPreload(2, cores=2, modules=())
    for c in (counts(6, 0), counts(6, 2), counts(0, 2, done=6)):
        p.update(c)
        assert not p.started, c  # every core has a run (or soon will)
    p.update(counts(0, 1, done=7))  # the queue is empty and a worker is idle
    assert p.started
    p.join()


@pytest.mark.parametrize("workers", [1, None])  # None: the runs execute on a Dask cluster
def test_with_a_spare_core_it_starts_once_a_run_has(workers: int | None) -> None:
    p = EndPreload(workers, cores=2, modules=())
    p.update(counts(8, 0))
    assert not p.started  # the command's own start and the first run's come first
    p.update(counts(7, 1))
    assert p.started
    p.join()


def test_it_imports_the_modules_and_a_failing_one_stops_it_quietly(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "fleetsafe_preload_a.py").write_text("VALUE = 1\n")
    (tmp_path / "fleetsafe_preload_c.py").write_text("VALUE = 3\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    names = ("fleetsafe_preload_a", "fleetsafe_preload_missing", "fleetsafe_preload_c")
    for n in names:
        monkeypatch.delitem(sys.modules, n, raising=False)
    p = EndPreload(1, cores=2, modules=names)
    p.join()  # nothing started: returns at once
    assert "fleetsafe_preload_a" not in sys.modules
    p.update(counts(0, 1))
    p.join()
    assert "fleetsafe_preload_a" in sys.modules
    assert "fleetsafe_preload_c" not in sys.modules  # it stopped at the missing one


def test_the_end_modules_exist() -> None:
    import importlib.util

    assert all(importlib.util.find_spec(m) is not None for m in END_MODULES)


def test_setting_up_a_campaign_does_not_import_the_simulation(tmp_path: Path) -> None:
    # What `campaign run` and `regress` do before their first run (the spec, the store, the
    # executor, the Zenoh endpoint, the campaign's creation with the submitter's assist
    # settings) leaves pandas, numba and the run loop to the run processes and to `EndPreload`.
    import os
    import subprocess

    code = (
        "import sys\n"
        "from pathlib import Path\n"
        "import service.cli\n"
        "from service.campaign import CampaignSpec, LocalExecutor\n"
        "from service.runner import submit_campaign\n"
        "from service.store import Store\n"
        "from service.telemetry import endpoint_owner\n"
        "store = Store(Path(sys.argv[1]))\n"
        "spec = CampaignSpec(name='t', scenario='motorway-hazards', penetration_rates=[0.5],\n"
        "                    mu=[0.8], variants=['guided'], seeds=2)\n"
        "ex = LocalExecutor(1)\n"
        "hub = endpoint_owner()\n"
        "submit_campaign(store, spec)\n"
        "hub.close(); ex.shutdown(); store.close()\n"
        "print(' '.join(m for m in ('pandas', 'numba', 'polars', 'libsumo', 'service.traffic')\n"
        "               if m in sys.modules))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path)],
        capture_output=True, text=True, timeout=120, check=True,
        env={**os.environ, "FLEETSAFE_TELEMETRY": "off"},
    )  # fmt: skip
    assert out.stdout.split() == []
