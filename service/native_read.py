"""Bulk reads of SUMO vehicle state in C++: the run loop's reads at ~60 ns a value, not ~210.

Reading speed and lane position of every vehicle every step is the largest part of fleetsafe's
own time in a run. Through the Python bindings each value costs a Python string converted to
a C++ one, the lookup of the vehicle in SUMO and a Python float (~0.21 us here); the lookup
alone is ~0.06 us. `native_read.cpp` calls the same libsumo C++ getters in a loop over the
step's ids into numpy arrays: same functions, same values to the last bit (tests compare them).
The same call (`NativeReader.read`) walks the lanes' vehicle lists for each vehicle's lane and,
where those lists are checked to be the (lane, position) sort of the vehicles, returns that
order and each vehicle's same-lane leader, which the run would otherwise sort for every step.

The source is compiled on first use with the system C++ compiler (``$CXX`` or ``c++``, ~1 s)
against the libsumo module Python has loaded and SUMO's shipped headers, and cached by
content (``FLEETSAFE_NATIVE_CACHE_DIR``, default ``$XDG_CACHE_HOME/fleetsafe`` or
``~/.cache/fleetsafe``). Where that is not possible (no compiler, no headers, a cache that
cannot be written, ``FLEETSAFE_NATIVE_READ=off``) the runs read through the Python bindings,
with the same results, and a warning says why once.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

log = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("native_read.cpp")
VERSION = 3
"""Interface version of `native_read.cpp` (`fsr_version`)."""
_FLAGS = ["-O2", "-std=c++17", "-shared", "-fPIC"]
_COMPILE_TIMEOUT_S = 300.0


class NativeUnavailable(RuntimeError):
    """The C++ reader cannot be built or loaded here (the message says why)."""


def enabled() -> bool:
    """Whether FLEETSAFE_NATIVE_READ allows the C++ reader (on by default)."""
    value = os.environ.get("FLEETSAFE_NATIVE_READ", "on").strip().lower()
    if value in ("on", "1", "true", "yes", ""):
        return True
    if value in ("off", "0", "false", "no"):
        return False
    raise ValueError(f"FLEETSAFE_NATIVE_READ must be 'on' or 'off', got {value!r}")


def cache_dir() -> Path:
    """Where compiled readers are kept (FLEETSAFE_NATIVE_CACHE_DIR, else the user cache)."""
    explicit = os.environ.get("FLEETSAFE_NATIVE_CACHE_DIR")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "fleetsafe"


def _libsumo_module() -> Path:
    import libsumo

    raw = getattr(libsumo, "_libsumo", None)
    path = getattr(raw, "__file__", None)
    if not path:
        raise NativeUnavailable("the libsumo module has no shared library to link against")
    return Path(path).resolve()


def _include_dir() -> Path:
    import sumo

    inc = Path(sumo.SUMO_HOME) / "include"
    if not (inc / "libsumo" / "Vehicle.h").is_file():
        raise NativeUnavailable(f"SUMO's C++ headers are not in {inc}")
    return inc


def _compiler_name() -> str:
    return os.environ.get("CXX") or "c++"


def _compiler() -> str:
    cxx = _compiler_name()
    found = shutil.which(cxx)
    if found is None:
        raise NativeUnavailable(f"no C++ compiler ({cxx!r} not found; install g++ or set CXX)")
    return found


def build(directory: Path | None = None) -> Path:
    """The compiled reader for this libsumo, built now unless the cache has it; its path."""
    module = _libsumo_module()
    src = SOURCE.read_bytes()
    st = module.stat()
    parts = [src, _compiler_name().encode(), " ".join(_FLAGS).encode(), str(module).encode()]
    parts.append(f"{st.st_size}:{st.st_mtime_ns}".encode())
    key = hashlib.sha256(b"\0".join(parts)).hexdigest()[:20]
    out_dir = directory if directory is not None else cache_dir()
    target = out_dir / f"native_read-{key}.so"
    if target.is_file():
        return target  # built before: neither compiler nor headers are needed
    inc = _include_dir()
    cxx = _compiler()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=".native_read-", suffix=".so", dir=out_dir)
        os.close(fd)
    except OSError as exc:
        raise NativeUnavailable(f"cannot write the cache {out_dir}: {exc}") from exc
    tmp = Path(tmp_name)
    lib_dir = module.parent
    cmd = [
        cxx, *_FLAGS, f"-I{inc}", str(SOURCE), "-o", str(tmp),
        f"-L{lib_dir}", f"-l:{module.name}", f"-Wl,-rpath,{lib_dir}",
    ]  # fmt: skip
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=_COMPILE_TIMEOUT_S)
    except (OSError, subprocess.TimeoutExpired) as exc:
        tmp.unlink(missing_ok=True)
        raise NativeUnavailable(f"compiling {SOURCE.name} failed: {exc}") from exc
    if proc.returncode != 0:
        tmp.unlink(missing_ok=True)
        tail = "; ".join((proc.stderr or proc.stdout).strip().splitlines()[-3:])
        raise NativeUnavailable(f"compiling {SOURCE.name} failed: {tail}")
    os.replace(tmp, target)  # atomic: concurrent builders each write their own file
    return target


_P = ctypes.c_void_p
_L = ctypes.c_long


@functools.cache
def _open(path: Path) -> Any:
    lib = ctypes.PyDLL(str(path))  # PyDLL: the GIL stays held while SUMO is called
    if lib.fsr_version() != VERSION:
        raise NativeUnavailable("the cached reader has another interface version; clear the cache")
    for name, args in {
        "fsr_set_ids": [ctypes.c_char_p, _L],
        "fsr_set_lanes": [ctypes.c_char_p, _L],
        "fsr_read": [ctypes.c_longlong, _P, _P, _P, _P, _P, _P],
        "fsr_lanes": [ctypes.c_longlong, _P, _P, _P, _P],
        "fsr_accel": [_P, _L, _P],
        "fsr_geometry": [_P, _L, _P, _P],
    }.items():
        fn = getattr(lib, name)
        fn.argtypes = args
        fn.restype = _L if name.startswith("fsr_set") else ctypes.c_int
    return lib


_warned = False


def load() -> Any | None:
    """The loaded reader, or None (with one warning saying why) where it is unavailable."""
    global _warned
    if not enabled():
        return None
    try:
        return _open(build())
    except (NativeUnavailable, OSError) as exc:
        if not _warned:
            _warned = True
            log.warning(
                "fleetsafe: reading SUMO through the Python bindings (same values, slower): %s",
                exc,
            )
        return None


def _joined(names: list[str]) -> bytes:
    return ("\0".join(names) + "\0").encode() if names else b""


class StepRead(NamedTuple):
    """What `NativeReader.read` read (see there)."""

    speed: np.ndarray
    pos: np.ndarray
    accel: np.ndarray | None
    code: np.ndarray | None
    """Lane codes; rows on no listed lane hold the fill (final only where ``sorted`` is set)."""
    sorted: tuple[np.ndarray, np.ndarray] | None
    """(order, leader), where SUMO's lane lists gave them."""


class NativeReader:
    """The step's vehicles read in C++: `set_ids` whenever the set changes, then reads by row.

    Every read returns None when SUMO raised (or a row is out of range); the caller then
    reads the same values through the Python bindings."""

    def __init__(self, lib: Any) -> None:
        self._lib = lib
        self.version = -1
        """Which id list the library holds (the caller's counter, -1: none)."""
        self.n = 0

    def set_ids(self, ids: list[str], version: int) -> None:
        data = _joined(ids)
        self.n = int(self._lib.fsr_set_ids(data, len(data)))
        self.version = version

    def set_lanes(self, lanes: list[str]) -> None:
        data = _joined(lanes)
        self._lib.fsr_set_lanes(data, len(data))

    def read(self, *, accel: bool, lanes: int | None) -> StepRead | None:
        """Speed [m/s], lane position [m] and, with ``accel``, acceleration [m/s^2] (0 where
        SUMO has none, as `service.sumo_adapter.sumo_accel` gives it) of every row; with
        ``lanes`` (the code of "on no lane") also the lane codes and, where SUMO's lane lists
        give them, the (lane, position) order and same-lane leaders (see `fsr_read`). None
        when SUMO raised."""
        n = self.n
        speed, pos = np.empty(n), np.empty(n)
        acc = np.empty(n) if accel else None
        code = order = leader = None
        if lanes is not None:
            code, order, leader = (np.empty(n, dtype=np.int64) for _ in range(3))
        got = self._lib.fsr_read(
            0 if lanes is None else lanes,
            speed.ctypes.data,
            pos.ctypes.data,
            None if acc is None else acc.ctypes.data,
            None if code is None else code.ctypes.data,
            None if order is None else order.ctypes.data,
            None if leader is None else leader.ctypes.data,
        )
        if got < 0:
            return None
        sorted_ = (order, leader) if got == 1 and order is not None and leader is not None else None
        return StepRead(speed, pos, acc, code, sorted_)

    def lanes(
        self, fill: int, pos: np.ndarray
    ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None] | None:
        """The lanes part of `read` for given lane positions ``pos`` [m] (one per row): the
        codes and, where the lists give them, (order, leader). None when SUMO raised or
        ``pos`` is not one per row."""
        n = self.n
        pos = np.ascontiguousarray(pos, dtype=np.float64)
        if pos.shape != (n,):
            return None
        code, order, leader = (np.empty(n, dtype=np.int64) for _ in range(3))
        got = self._lib.fsr_lanes(
            fill, pos.ctypes.data, code.ctypes.data, order.ctypes.data, leader.ctypes.data
        )
        if got < 0:
            return None
        return code, ((order, leader) if got == 1 else None)

    def accel(self, rows: np.ndarray) -> np.ndarray | None:
        rows = np.ascontiguousarray(rows, dtype=np.int64)
        out = np.empty(rows.size)
        if self._lib.fsr_accel(rows.ctypes.data, rows.size, out.ctypes.data) != 0:
            return None
        return out

    def geometry(
        self, rows: np.ndarray | None, *, angles: bool = True
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """(x, y) rows and angles of ``rows`` (every vehicle when None)."""
        if rows is None:
            m, rows_p = self.n, None
        else:
            rows = np.ascontiguousarray(rows, dtype=np.int64)
            m, rows_p = rows.size, rows.ctypes.data
        xy = np.empty((m, 2))
        ang = np.empty(m) if angles else np.zeros(0)
        ang_p = ang.ctypes.data if angles else None
        if self._lib.fsr_geometry(rows_p, m, xy.ctypes.data, ang_p) != 0:
            return None
        return xy, ang


def warm() -> Path | None:
    """Build (or find) the reader now, e.g. at image build time; its path or None."""
    try:
        return build()
    except NativeUnavailable as exc:
        log.warning("fleetsafe: native reader not built: %s", exc)
        return None
