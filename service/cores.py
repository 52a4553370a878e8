"""How many CPU cores this process may keep busy: the cores its affinity mask allows, bounded
by a CPU quota of its control group (a container started with ``--cpus 2`` on a 16-core
host sees 16 cores but is given the time of 2). The default number of local workers, the
campaign's spare-core rule and `fleetsafe threat`'s threads follow it.

Standard library only: the command line's set-up imports it."""

from __future__ import annotations

import math
import os
from pathlib import Path

CGROUP_ROOT = Path("/sys/fs/cgroup")


def affinity_cores() -> int:
    """Cores the affinity mask allows (every core where the platform has no mask)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def usable_cores() -> int:
    """`affinity_cores`, at most the cgroup CPU quota rounded up (at least 1)."""
    n = affinity_cores()
    quota = cgroup_cpu_quota()
    if quota is not None:
        n = min(n, max(1, math.ceil(quota - 1e-9)))
    return n


def cgroup_cpu_quota(
    root: Path = CGROUP_ROOT, self_cgroup: Path = Path("/proc/self/cgroup")
) -> float | None:
    """The CPU time this process's control group may use, in cores (quota / period), the
    smallest along its path to the root; None where no quota is set or none can be read.
    cgroup v2 (``cpu.max``: ``max 100000`` or ``200000 100000``) and v1 (``cpu.cfs_quota_us``,
    ``-1`` for none, over ``cpu.cfs_period_us``)."""
    try:
        lines = self_cgroup.read_text().splitlines()
    except OSError:
        return None
    limits: list[float] = []
    for line in lines:
        _, controllers, path = [*line.split(":", 2), "", ""][:3]
        rel = path.strip().lstrip("/")
        if controllers == "":  # v2: one unified tree
            for d in _up(root / rel, root):
                limits += _v2_limit(d / "cpu.max")
        elif "cpu" in controllers.split(","):
            for base in (root / controllers, root / "cpu", root / "cpu,cpuacct"):
                if base.is_dir():
                    for d in _up(base / rel, base):
                        limits += _v1_limit(d)
                    break
    return min(limits) if limits else None


def _up(start: Path, top: Path) -> list[Path]:
    """``start`` and its parents up to ``top``, both included."""
    out = [start]
    while start != top and top in start.parents:
        start = start.parent
        out.append(start)
    return out


def _v2_limit(cpu_max: Path) -> list[float]:
    try:
        quota, period = cpu_max.read_text().split()[:2]
        if quota != "max" and float(period) > 0:
            return [float(quota) / float(period)]
    except (OSError, ValueError):
        pass
    return []


def _v1_limit(d: Path) -> list[float]:
    try:
        quota = float((d / "cpu.cfs_quota_us").read_text())
        period = float((d / "cpu.cfs_period_us").read_text())
        if quota > 0 and period > 0:
            return [quota / period]
    except (OSError, ValueError):
        pass
    return []
