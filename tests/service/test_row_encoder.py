"""The compiled telemetry row writer (service/row_encoder.py) against the Python one: the same
bytes for every kind of value, and the values JSON readers get back."""

from __future__ import annotations

import json

import numpy as np

from service.telemetry import FLOAT_DECIMALS, FLOAT_FIELDS, VEHICLE_FIELDS, RunTelemetry


def _encoder() -> RunTelemetry:
    # Only the token cache of a RunTelemetry is used by its row writers (no session here).
    tel = RunTelemetry.__new__(RunTelemetry)
    tel._tokens = {None: "null"}
    return tel


def _batch(rng: np.random.Generator, m: int) -> dict[str, object]:
    ids = [f"veh.{rng.integers(1000)}", 'v\u00e9/h "x"\\', "", "f_0.12"]
    v: dict[str, object] = {
        "vehicle": [ids[int(rng.integers(4))] for _ in range(m)],
        "lane": [f"main_{rng.integers(3)}" for _ in range(m)],
        "leader": [None if rng.random() < 0.3 else f"l{rng.integers(50)}" for _ in range(m)],
        "mode": [str(x) for x in rng.choice(["manual", "guidance", "automatic"], m)],
        "equipped": rng.random(m) < 0.5,
        "intervening": rng.random(m) < 0.2,
        "cooperation_state": rng.choice([0, 1, 2, 3, 4, 5, 2.5, -1, np.nan], m),
    }
    for name in FLOAT_FIELDS:
        a = rng.normal(0.0, 10.0 ** float(rng.integers(-6, 9)), m)
        kind = int(rng.integers(6))
        if kind == 0:
            a[rng.random(m) < 0.3] = np.nan
        elif kind == 1:
            a[rng.random(m) < 0.3] = np.inf * rng.choice([-1.0, 1.0])
        elif kind == 2:
            a = np.round(a, int(rng.integers(0, 6)))  # ties at the fourth decimal, integers
        elif kind == 3:
            a[rng.random(m) < 0.3] = -0.0
            a[rng.random(m) < 0.2] = -0.00004  # rounds to -0.0
        elif kind == 4 and rng.random() < 0.2:
            a[0] = rng.choice([-1.0, 1.0]) * 10.0 ** float(rng.integers(11, 17))  # slow path
        elif kind == 5 and rng.random() < 0.05:
            a[0] = 1e306  # rounding overflows: written unrounded
        v[name] = a
    return v


def test_compiled_rows_are_the_python_rows_byte_for_byte():
    tel = _encoder()
    rng = np.random.default_rng(3)
    rows_seen = slow_seen = 0
    for trial in range(2500):
        m = int(rng.integers(1, 30))
        v = _batch(rng, m)
        idx = np.arange(m) if trial % 2 else np.flatnonzero(rng.random(m) < 0.7)
        if idx.size == 0:
            continue
        fast, slow = tel._rows(v, idx), tel._rows_py(v, idx)
        assert fast == slow
        rows_seen += len(fast)
        slow_seen += sum(
            1
            for i in idx.tolist()
            if any(abs(v[f][i]) >= 1e11 for f in FLOAT_FIELDS)  # type: ignore[index]
        )
    assert rows_seen > 20_000 and slow_seen > 50  # both paths were exercised


def test_rows_read_back_as_the_rounded_values():
    tel = _encoder()
    rng = np.random.default_rng(4)
    v = _batch(rng, 200)
    idx = np.arange(200)
    for row, i in zip(tel._rows(v, idx), idx.tolist(), strict=True):
        obj = json.loads(row)
        assert list(obj) == list(VEHICLE_FIELDS)
        for name in FLOAT_FIELDS:
            x = float(v[name][i])  # type: ignore[index]
            want = float(np.round(x, FLOAT_DECIMALS)) if np.isfinite(x) else None
            if want is not None and not np.isfinite(want):
                want = x  # rounding overflowed: the value as it is
            got = obj[name]
            assert got == want and (got is None or np.signbit(got) == np.signbit(want)), name
        assert obj["vehicle"] == v["vehicle"][i]  # type: ignore[index]
        assert obj["equipped"] is bool(v["equipped"][i])  # type: ignore[index]
