"""`dask worker --preload service.dask_preload`: the worker's task threads start their warm
run processes when the worker starts, so that its first runs start warm.

Each thread of a Dask worker that runs runs keeps a child process for them
(`service.run_process`); without this the first run on each thread starts it (~2-5 s of
imports, numba's cache and the native reader before the simulation). Here one task per
thread of the worker's default executor starts that thread's child (`run_process.prestart`:
it loads what a run needs while it waits), the tasks waiting for one another so that each
thread gets one. The runs' results do not depend on it; a failure is logged, and the runs
start their children as they would without it.
"""

from __future__ import annotations

import logging
from typing import Any

from service.run_process import prestart_threads

log = logging.getLogger("fleetsafe.dask_preload")


def dask_setup(worker: Any) -> None:
    """Dask's preload hook: prestart a warm run process on every task thread of ``worker``."""
    pool = worker.executors["default"]
    if pool is worker.executors.get("offload"):  # runs go to no thread of their own here
        return
    # One per thread the pool may start (`dask worker`: --nthreads; a smaller pool would
    # leave the barrier waiting for tasks that queue behind it).
    n = min(int(worker.state.nthreads), int(getattr(pool, "_max_workers", worker.state.nthreads)))
    if n < 1:
        return
    prestart_threads(pool, n)
    log.info("prestarting %d warm run process(es)", n)
