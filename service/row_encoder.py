"""Telemetry rows written by compiled code: the bytes `RunTelemetry` would write in Python.

A published step's rows (one JSON object per vehicle, `service.telemetry.VEHICLE_FIELDS` in
order) were the largest part of publishing: ~13 float fields rounded and formatted, strings,
booleans and the cooperation state, joined by a template (~180 us a step of 13 rows). Here
one numba loop writes all rows into a byte buffer (~25 us with the gathering around it).

The text is the same, byte for byte. A float is written as the shortest decimal text that
reads back as ``np.round(x, 4)`` (what ``json`` writes for that value): with
``n = rint(x * 1e4)``, ``round(x, 4)`` is the double nearest ``n / 1e4``, and for
``|n| < 2**50`` the decimal ``n / 1e4`` (trailing zeros dropped, one kept) is that double's
shortest text, since every other text of four or fewer decimals is at least 1e-4 away while
the double's spacing there is below 2e-5. Rows with a larger value (|x| > ~1.1e11, or
non-finite rounding) are flagged and written by the Python path instead; non-finite values
are ``null``, -0.0 is ``-0.0``. Tests compare both paths on random rows.
"""

from __future__ import annotations

import functools
import itertools
from typing import Any

import numpy as np

_FAST_LIMIT = float(2**50)
"""|x * 1e4| below which the compiled formatting is exact (see the module docstring)."""

KIND_STR, KIND_FLOAT, KIND_BOOL, KIND_COOP = 0, 1, 2, 3


def _encode_rows_py(  # pragma: no cover - runs compiled
    keys: Any,
    key_off: Any,
    kind: Any,
    col: Any,
    floats: Any,
    bools: Any,
    coop: Any,
    sblob: Any,
    soff: Any,
    out: Any,
    row_end: Any,
    slow: Any,
) -> int:
    """Write every row into ``out``; ``row_end[i]`` is where row i ends; ``slow[i]`` is set
    (and the row's bytes are not to be used) where a float is outside the exact range.
    Returns the number of rows set slow."""
    m = row_end.size
    n_fields = kind.size
    digits = np.empty(24, dtype=np.uint8)
    fd = np.empty(4, dtype=np.uint8)
    pos = 0
    n_slow = 0
    for i in range(m):
        slow[i] = False
        for f in range(n_fields):
            # The field's key text: '{"name":' for the first, ',"name":' after.
            for b in range(key_off[f], key_off[f + 1]):
                out[pos] = keys[b]
                pos += 1
            k = kind[f]
            c = col[f]
            if k == KIND_STR:  # a JSON string token (quoted, escaped) or null, from the blob
                s = c * m + i
                for b in range(soff[s], soff[s + 1]):
                    out[pos] = sblob[b]
                    pos += 1
            elif k == KIND_FLOAT:
                x = floats[c, i]
                if not np.isfinite(x):
                    for ch in (110, 117, 108, 108):  # null
                        out[pos] = ch
                        pos += 1
                    continue
                y = np.rint(x * 10000.0)
                if not abs(y) < _FAST_LIMIT:
                    slow[i] = True
                    continue
                if y < 0.0 or (y == 0.0 and np.signbit(y)):
                    out[pos] = 45  # -
                    pos += 1
                q = int(abs(y))
                whole, frac = q // 10000, q % 10000
                nd = 0
                while True:
                    digits[nd] = 48 + whole % 10
                    nd += 1
                    whole //= 10
                    if whole == 0:
                        break
                for d in range(nd - 1, -1, -1):
                    out[pos] = digits[d]
                    pos += 1
                out[pos] = 46  # .
                pos += 1
                for d in range(3, -1, -1):
                    fd[d] = 48 + frac % 10
                    frac //= 10
                last = 0
                for d in range(4):
                    if fd[d] != 48:
                        last = d
                for d in range(last + 1):
                    out[pos] = fd[d]
                    pos += 1
            elif k == KIND_BOOL:
                if bools[c, i]:
                    for ch in (116, 114, 117, 101):  # true
                        out[pos] = ch
                        pos += 1
                else:
                    for ch in (102, 97, 108, 115, 101):  # false
                        out[pos] = ch
                        pos += 1
            else:  # KIND_COOP
                a_c = coop[i]
                if a_c >= 1.0 and a_c <= 4.0 and np.rint(a_c) == a_c:
                    out[pos] = 48 + int(a_c)
                    pos += 1
                else:
                    for ch in (110, 117, 108, 108):  # null
                        out[pos] = ch
                        pos += 1
        out[pos] = 125  # }
        pos += 1
        row_end[i] = pos
        if slow[i]:
            n_slow += 1
    return n_slow


@functools.cache
def _kernel() -> Any:
    import numba

    return numba.njit(cache=True, error_model="numpy", nogil=True)(_encode_rows_py)


class RowEncoder:
    """Encodes rows of ``fields`` (kinds: str, float, bool, coop) into JSON object texts."""

    def __init__(self, fields: tuple[str, ...], kinds: dict[str, int]) -> None:
        self.fields = fields
        key_parts = [("{" if j == 0 else ",") + f'"{name}":' for j, name in enumerate(fields)]
        self._keys = np.frombuffer("".join(key_parts).encode("ascii"), dtype=np.uint8).copy()
        self._key_off = np.cumsum([0, *map(len, key_parts)]).astype(np.int64)
        self._kind = np.array([kinds[name] for name in fields], dtype=np.int64)
        counters = {KIND_STR: 0, KIND_FLOAT: 0, KIND_BOOL: 0, KIND_COOP: 0}
        col = []
        for name in fields:
            k = kinds[name]
            col.append(counters[k])
            counters[k] += 1
        self._col = np.array(col, dtype=np.int64)
        self.by_kind = {
            k: [n for n in fields if kinds[n] == k]
            for k in (KIND_STR, KIND_FLOAT, KIND_BOOL, KIND_COOP)
        }
        """Field names of each kind, in the order their columns are passed."""
        self._fixed = int(self._key_off[-1]) + 1  # keys and the closing brace

    def encode(
        self,
        str_tokens: list[str],
        floats: np.ndarray,
        bools: np.ndarray,
        coop: np.ndarray,
    ) -> tuple[list[str], list[int]]:
        """Row texts and the rows flagged slow, in order (their texts are empty: write them in
        Python).

        ``str_tokens``: the string fields' JSON tokens (ASCII, as ``json`` writes them), field
        after field (in `by_kind` order), m each; ``floats`` (n_float, m) float64; ``bools``
        (n_bool, m); ``coop`` (m,) float64."""
        m = floats.shape[1]
        if m == 0:
            return [], []
        sblob = np.frombuffer("".join(str_tokens).encode("ascii"), dtype=np.uint8)
        # token s is blob[soff[s]:soff[s + 1]]
        soff = np.array(list(itertools.accumulate(map(len, str_tokens), initial=0)), dtype=np.int64)
        n_float = floats.shape[0]
        out = np.empty(m * (self._fixed + 26 * n_float + 8) + sblob.size, dtype=np.uint8)
        row_end = np.empty(m, dtype=np.int64)
        slow = np.empty(m, dtype=np.bool_)
        n_slow = _kernel()(
            self._keys, self._key_off, self._kind, self._col,
            np.ascontiguousarray(floats, dtype=np.float64),
            np.ascontiguousarray(bools, dtype=np.bool_),
            np.ascontiguousarray(coop, dtype=np.float64),
            sblob, soff, out, row_end, slow,
        )  # fmt: skip
        ends = row_end.tolist()
        text = out[: ends[-1]].tobytes().decode("ascii")
        rows = [text[a:b] for a, b in zip([0, *ends[:-1]], ends, strict=True)]
        if not n_slow:
            return rows, []
        at = np.flatnonzero(slow).tolist()
        for i in at:
            rows[i] = ""
        return rows, at


def warm() -> None:
    """Compile the kernel now (or load it from numba's cache)."""
    kinds = {"s": KIND_STR, "x": KIND_FLOAT, "b": KIND_BOOL, "c": KIND_COOP}
    RowEncoder(("s", "x", "b", "c"), kinds).encode(
        ['"a"'], np.ones((1, 1)), np.ones((1, 1), dtype=np.bool_), np.ones(1)
    )
