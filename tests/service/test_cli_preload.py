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


_SET_UP = """
import os, sys
from pathlib import Path
import service.runner

class Stop:  # the runner, stopped where the runs would start: what is loaded by then
    def __init__(self, **kw):
        pass

    def start(self):
        names = ("pandas", "numba", "polars", "libsumo", "statsmodels", "service.traffic")
        print(" ".join(m for m in names if m in sys.modules), flush=True)
        os._exit(0)

service.runner.CampaignRunner = Stop
data, which = Path(sys.argv[1]), sys.argv[2]
if which == "campaign run":
    spec = data / "c.toml"
    spec.write_text('name = "t"\\nscenario = "motorway-hazards"\\npenetration_rates = [0.5]\\n'
                    'mu = [0.8]\\nvariants = ["guided"]\\nseeds = 2\\n')
    from service.cli import main
    main(["campaign", "run", str(spec), "--workers", "1", "--data", str(data / "d"), "--json"])
else:
    from service.regress import load_suite, run_local
    loaded = load_suite(Path("regression/nightly.toml"))
    run_local(loaded, list(loaded.suite.cases[:1]), workers=1, data_dir=data / "d")
print("the runner was not started", flush=True)
"""


@pytest.mark.parametrize("command", ["campaign run", "regress"])
def test_setting_up_a_campaign_does_not_import_the_simulation(tmp_path: Path, command: str) -> None:
    # What `campaign run` and `regress` do before their first run (the spec, the store, the
    # executor and its prestarted run process, the Zenoh endpoint, the campaign's creation
    # with the submitter's assist settings) leaves pandas, numba, the statistics and the run
    # loop to the run processes and to the end.
    import os
    import subprocess

    out = subprocess.run(
        [sys.executable, "-c", _SET_UP, str(tmp_path), command],
        capture_output=True, text=True, timeout=120,
        env={**os.environ, "FLEETSAFE_TELEMETRY": "off"}, cwd=Path(__file__).parents[2],
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == [], out.stdout
