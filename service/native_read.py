"""Bulk reads of SUMO vehicle state in C++: the run loop's reads at ~60 ns a value, not ~210.

Reading speed and lane position of every vehicle every step is the largest part of fleetsafe's
own time in a run. Through the Python bindings each value costs a Python string converted to
a C++ one, the lookup of the vehicle in SUMO and a Python float (~0.21 us here); the lookup
alone is ~0.06 us. `native_read.cpp` calls the same libsumo C++ getters in a loop over the
step's ids into numpy arrays: same functions, same values to the last bit (tests compare them).
The same call (`NativeReader.read`) walks the lanes' vehicle lists for each vehicle's lane and,
where those lists are checked to be the (lane, position) sort of the vehicles, returns that
order and each vehicle's same-lane leader, which the run would otherwise sort for every step;
given the equipped vehicles (by slot), it also gathers their pairs with their leaders (gap,
speeds, accelerations) for the monitoring, where numpy took ~15 calls a step. Its outputs are
two blocks allocated per step: in a run, taking an array's address for ctypes costs ~1-5 us
(``arr.ctypes.data``), once per output array before.

The source is compiled on first use with the system C++ compiler (``$CXX`` or ``c++``, ~1 s)
against the libsumo module Python has loaded and SUMO's shipped headers, and cached by
content (``FLEETSAFE_NATIVE_CACHE_DIR``, default ``$XDG_CACHE_HOME/fleetsafe`` or
``~/.cache/fleetsafe``). Where that is not possible (no compiler, no headers, a cache that
cannot be written, ``FLEETSAFE_NATIVE_READ=off``) the runs read through the Python bindings,
with the same results, and a warning says why once.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

log = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("native_read.cpp")
VERSION = 5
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
        _remove_stale_builds(out_dir)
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


def _remove_stale_builds(out_dir: Path) -> None:
    """Remove the temporary files of builds that ended without their rename (a process killed
    while it compiled): those older than twice the compile's time limit, so that no build
    still running loses its file."""
    cutoff = time.time() - 2.0 * _COMPILE_TIMEOUT_S
    for stale in out_dir.glob(".native_read-*.so"):
        with contextlib.suppress(OSError):
            if stale.stat().st_mtime < cutoff:
                stale.unlink()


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
        "fsr_read": [ctypes.c_longlong, _P, _P, ctypes.c_int, ctypes.c_int, _P, _L, _P, _P],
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


NO_ACCEL, ALL_ACCEL, PAIRS_ACCEL = 0, 1, 2
"""`NativeReader.read`'s ``accel``: no accelerations, every row's, the monitored pairs' only."""


class StepRead(NamedTuple):
    """What `NativeReader.read` read (see there)."""

    speed: np.ndarray
    """Speed [m/s], negative speeds as 0 (what ``np.maximum(v, 0.0)`` makes of them)."""
    pos: np.ndarray
    accel: np.ndarray | None
    """Acceleration [m/s^2]; with ``accel=PAIRS_ACCEL`` NaN in the rows not read (None: none
    read, as when the pairs were not asked for)."""
    code: np.ndarray | None
    """Lane codes; rows on no listed lane hold the fill (final only where ``sorted`` is set)."""
    sorted: tuple[np.ndarray, np.ndarray] | None
    """(order, leader), where SUMO's lane lists gave them."""
    pairs: tuple[np.ndarray, ...] | None
    """The flagged rows' same-lane pairs (see `NativeReader.read`), where they were read."""


class NativeReader:
    """The step's vehicles read in C++: `set_ids` whenever the set changes, then reads by row.

    Every read returns None when SUMO raised (or a row is out of range); the caller then
    reads the same values through the Python bindings."""

    def __init__(self, lib: Any) -> None:
        self._lib = lib
        self.version = -1
        """Which id list the library holds (the caller's counter, -1: none)."""
        self.n = 0
        self._rows: tuple[np.ndarray, np.ndarray] | None = None
        self._rows_at = (0, 0)
        self._flags: np.ndarray | None = None
        self._flags_at = 0

    def set_ids(self, ids: list[str], version: int) -> None:
        data = _joined(ids)
        self.n = int(self._lib.fsr_set_ids(data, len(data)))
        self.version = version
        self._rows = None

    def set_rows(self, slot: np.ndarray, length_m: np.ndarray) -> None:
        """Each row's slot (int64) and length [m] (float64), for the pairs of `read`: until
        the next `set_ids`. Held here (the C++ side reads them by address)."""
        if slot.shape != (self.n,) or length_m.shape != (self.n,):
            raise ValueError(f"set_rows wants one slot and one length per row ({self.n})")
        slot = np.ascontiguousarray(slot, dtype=np.int64)
        length_m = np.ascontiguousarray(length_m, dtype=np.float64)
        self._rows = (slot, length_m)
        self._rows_at = (slot.ctypes.data, length_m.ctypes.data)

    @property
    def has_rows(self) -> bool:
        """Whether `set_rows` was given for the current ids."""
        return self._rows is not None

    def set_lanes(self, lanes: list[str]) -> None:
        data = _joined(lanes)
        self._lib.fsr_set_lanes(data, len(data))

    def read(
        self, *, accel: int, lanes: int | None, flags: np.ndarray | None = None
    ) -> StepRead | None:
        """Speed [m/s] (negative as 0), lane position [m] and, with ``accel`` `ALL_ACCEL`,
        acceleration [m/s^2] (0 where SUMO has none, as `service.sumo_adapter.sumo_accel`
        gives it) of every row, with `PAIRS_ACCEL` that of the pairs' members below only (NaN
        in the other rows, and in all of them where the order was not claimed: SUMO reports no
        NaN; none at all, ``accel`` None, without ``flags``, `set_rows` or ``lanes``);
        with ``lanes`` (the code of "on no lane") also the lane codes and, where
        SUMO's lane lists give them, the (lane, position) order and same-lane leaders (see
        `fsr_read`). With ``flags`` (bool by slot; slots past its end: not flagged) too, and
        `set_rows` given, where the accelerations and the order were read: the pairs of the
        flagged rows that have a leader, in row order, as seven arrays (followers, their
        leaders, the gap [m] (the leader's lane position - its length - the follower's), the
        follower's and the leader's speed and acceleration). None when SUMO raised.

        Two blocks are allocated per step (their addresses are what a ctypes call costs,
        ~1-5 us each in a run), the arrays are views of them."""
        n = self.n
        rows = self._rows
        pairs = flags is not None and rows is not None and accel and lanes is not None
        f = np.empty((8 if pairs else 3) * n)
        ix = np.empty(5 * n + 1 if pairs else 3 * n, dtype=np.int64) if lanes is not None else None
        flag_at = 0
        if pairs:
            assert flags is not None
            if flags is not self._flags:
                flags = np.ascontiguousarray(flags, dtype=np.bool_)
                self._flags, self._flags_at = flags, flags.ctypes.data
            flag_at = self._flags_at
        got = self._lib.fsr_read(
            0 if lanes is None else lanes,
            f.ctypes.data,
            None if ix is None else ix.ctypes.data,
            int(accel) if pairs else int(accel == ALL_ACCEL),
            int(lanes is not None),
            flag_at or None,
            0 if flags is None else flags.size,
            self._rows_at[0] or None,
            self._rows_at[1] or None,
        )
        if got < 0:
            return None
        code = order = leader = None
        found: tuple[np.ndarray, ...] | None = None
        if ix is not None:
            code, order, leader = ix[:n], ix[n : 2 * n], ix[2 * n : 3 * n]
            k = int(ix[5 * n]) if pairs else -1
            if k >= 0:
                found = (
                    ix[3 * n : 3 * n + k], ix[4 * n : 4 * n + k], f[3 * n : 3 * n + k],
                    f[4 * n : 4 * n + k], f[5 * n : 5 * n + k], f[6 * n : 6 * n + k],
                    f[7 * n : 7 * n + k],
                )  # fmt: skip
        sorted_ = (order, leader) if got == 1 and order is not None and leader is not None else None
        acc = f[2 * n : 3 * n] if accel == ALL_ACCEL or (accel and pairs) else None
        return StepRead(f[:n], f[n : 2 * n], acc, code, sorted_, found)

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
