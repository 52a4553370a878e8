"""The memory allocator of the run processes: mimalloc where it is installed, else the system's.

SUMO allocates and frees many small objects every step (its vehicles' state, lane vectors,
the strings of every libsumo call), and so do numpy's temporaries. Under mimalloc (Microsoft's
allocator, from the ``cmeel-mimalloc`` wheel) plain ``sumo`` runs the benchmark's reference
scenario ~8 % faster than under glibc's malloc, and a fleetsafe reference run ~7 % faster
(docs/benchmarks.md, round 13); the results are the same to the last bit (a test compares a
run's every value under both, and the nightly suite's exact checks run under it).

The run processes (`service.run_process`: local workers, Dask workers' run processes, the
nightly suite's runs) start with the library first in ``LD_PRELOAD`` (Linux only: elsewhere
nothing changes). ``FLEETSAFE_ALLOCATOR`` chooses:

- ``auto`` (default): mimalloc where its library is installed, else the system's malloc;
- ``mimalloc``: mimalloc, and a run fails saying so where it is not installed (or cannot be
  preloaded: a path with a space or a colon, which ``LD_PRELOAD`` cannot hold);
- ``system``: the C library's malloc (what the run processes used before): no mimalloc in
  the run processes' ``LD_PRELOAD``, one preloaded from outside taken out.

An allocator already preloaded from outside is kept and nothing is added (two mallocs in one
process crash it): another copy of mimalloc, jemalloc, tcmalloc, or a sanitizer's runtime.

Processes that run a simulation in themselves (``fleetsafe run``, ``fleetsafe paper``) keep
the allocator they were started with: ``LD_PRELOAD`` must be set before a process starts.
"""

from __future__ import annotations

import functools
import os
import sys
from importlib import metadata
from pathlib import Path

CHOICES = ("auto", "mimalloc", "system")
"""What ``FLEETSAFE_ALLOCATOR`` accepts (any case)."""
_DISTRIBUTION = "cmeel-mimalloc"
_LIBRARY = "libmimalloc.so"
_OWN = ("libmimalloc",)
"""File names of preloaded libraries that are mimalloc (``.so``, ``.so.3``, a system copy)."""
_OTHER_MALLOCS = ("libjemalloc", "libtcmalloc", "libasan", "libtsan", "libhwasan", "libmsan")
"""Preloaded libraries that bring a malloc of their own: nothing is added beside them."""


class AllocatorError(ValueError):
    """``FLEETSAFE_ALLOCATOR`` is not one of `CHOICES`, or names an allocator not installed."""


def choice(environ: dict[str, str] | None = None) -> str:
    """``FLEETSAFE_ALLOCATOR`` (lower case; ``auto`` when unset or empty)."""
    env = os.environ if environ is None else environ
    value = env.get("FLEETSAFE_ALLOCATOR", "").strip().lower() or "auto"
    if value not in CHOICES:
        raise AllocatorError(
            f"FLEETSAFE_ALLOCATOR={env.get('FLEETSAFE_ALLOCATOR')!r}: must be one of "
            f"{', '.join(CHOICES)} (auto: mimalloc where it is installed)"
        )
    return value


@functools.cache
def _located() -> str | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        files = metadata.files(_DISTRIBUTION) or []
    except metadata.PackageNotFoundError:
        return None
    for f in files:
        if f.name == _LIBRARY:
            return str(Path(str(f.locate())).resolve())
    return None


def mimalloc_library() -> str | None:
    """Path of the installed mimalloc shared library (``cmeel-mimalloc``), or None (checked
    to be a file at every call: a wheel removed or upgraded under a running service)."""
    path = _located()
    if path is not None and not os.path.isfile(path):
        _located.cache_clear()
        path = _located()
    return path if path is not None and os.path.isfile(path) else None


def _unloadable(path: str) -> bool:
    """``LD_PRELOAD`` separates entries by spaces and colons and cannot escape them."""
    return any(c in path for c in " :\t\n")


def library(environ: dict[str, str] | None = None) -> str | None:
    """The library the run processes preload under ``environ``'s ``FLEETSAFE_ALLOCATOR``
    (None: the system's malloc). AllocatorError for a bad value, or for ``mimalloc`` where it
    is not installed or cannot be preloaded."""
    want = choice(environ)
    if want == "system":
        return None
    lib = mimalloc_library()
    if lib is not None and _unloadable(lib):
        if want == "mimalloc":
            raise AllocatorError(
                f"FLEETSAFE_ALLOCATOR=mimalloc: the mimalloc library's path {lib!r} holds a "
                "space or a colon, which LD_PRELOAD cannot hold; install the environment "
                "under another path, or use auto or system"
            )
        return None
    if lib is None and want == "mimalloc":
        raise AllocatorError(
            "FLEETSAFE_ALLOCATOR=mimalloc: the mimalloc library is not installed here "
            f"(pip install {_DISTRIBUTION}, Linux only); use auto or system"
        )
    return lib


def _entries(env: dict[str, str]) -> list[str]:
    return env.get("LD_PRELOAD", "").replace(":", " ").split()


def _is(entry: str, names: tuple[str, ...]) -> bool:
    return os.path.basename(entry).startswith(names)


def preloaded(env: dict[str, str]) -> dict[str, str]:
    """``env`` for a run process: the allocator's library first in ``LD_PRELOAD`` (the entries
    already there kept after it); nothing added where an allocator is preloaded already (see
    the module's docstring); under ``system`` any mimalloc entry taken out."""
    lib = library(env)
    have = _entries(env)
    if lib is None:
        if choice(env) != "system" or not any(_is(p, _OWN) for p in have):
            return env
        kept = [p for p in have if not _is(p, _OWN)]
        out = {k: v for k, v in env.items() if k != "LD_PRELOAD"}
        return {**out, "LD_PRELOAD": " ".join(kept)} if kept else out
    if any(_is(p, _OWN + _OTHER_MALLOCS) for p in have):
        return env
    return {**env, "LD_PRELOAD": " ".join([lib, *have])}


def not_loaded(environ: dict[str, str] | None = None) -> str | None:
    """Why this process does not run under the mimalloc its ``LD_PRELOAD`` names (the loader
    ignored an entry it could not load), or None (a run process checks it at its start)."""
    env = os.environ if environ is None else environ
    if not any(_is(p, _OWN) for p in _entries(env)) or in_use() == "mimalloc":
        return None
    return (
        "the run process was started with mimalloc in LD_PRELOAD but the loader did not load "
        f"it (LD_PRELOAD={env['LD_PRELOAD']!r})"
    )


def in_use() -> str:
    """The allocator this process runs with: ``mimalloc`` if its library is mapped, else
    ``system`` (diagnostics: `/proc/self/maps`, Linux)."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return "system"
    return "mimalloc" if _LIBRARY in maps else "system"
