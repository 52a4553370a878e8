"""`fleetsafe threat`: CSV in, indices out, bad input refused without partial output."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from assist.threat import ThreatParams, compute_threat
from bench.threat import random_pairs
from service.threat_io import REQUIRED_COLUMNS


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "service.cli", "threat", *args], capture_output=True, text=True
    )


def test_round_trip_adds_the_indices(tmp_path: Path):
    pairs = random_pairs(2000, seed=11)
    pairs["mu"] = np.where(np.arange(len(pairs)) % 2 == 0, 0.3, 1.0)
    src, dst = tmp_path / "pairs.csv", tmp_path / "metrics.csv"
    pairs.to_csv(src, index=False)
    proc = run_cli("--input", str(src), "--output", str(dst), "--delay-brake", "0.2")
    assert proc.returncode == 0, proc.stderr
    out = pd.read_csv(dst)
    assert list(out.columns[: len(pairs.columns)]) == list(pairs.columns)
    expected = compute_threat(
        *(pairs[c].to_numpy() for c in REQUIRED_COLUMNS), ThreatParams(delay_brake_s=0.2)
    )
    for name in ("dca", "odca", "pdca", "laca_right", "laca_left", "ttc", "thw"):
        np.testing.assert_allclose(out[name], getattr(expected, name), rtol=1e-12)
    # mu enters only the flags: the same ODCA is insufficient on ice and fine on dry asphalt.
    lim = pairs["mu"] * 9.8
    np.testing.assert_array_equal(out["brake_insufficient"], expected.odca > lim)


def test_infinite_values_are_written_as_inf(tmp_path: Path):
    row = dict(xr=-20, yr=0, vf=10, vp=15, af=0, ap=0, vry=0, ary=0, apy=0, wf=1.8, wp=1.8)
    src, dst = tmp_path / "p.csv", tmp_path / "m.csv"
    pd.DataFrame([row]).to_csv(src, index=False)
    assert run_cli("--input", str(src), "--output", str(dst)).returncode == 0
    text = dst.read_text()
    header, values = text.strip().splitlines()
    cells = dict(zip(header.split(","), values.split(","), strict=True))
    assert cells["ttc"] == "inf"  # the leader is faster: no collision course


@pytest.mark.parametrize(
    ("mutate", "expected"),
    [
        (lambda df: df.drop(columns=["vry"]), "missing column(s) vry"),
        (lambda df: df.assign(vf=df["vf"].astype(object).where(df.index != 3, "fast")), "row 4"),
        (lambda df: df.assign(wp=df["wp"].where(df.index != 7, -1.8)), "row 8"),
        (lambda df: df.assign(vp=df["vp"].where(df.index != 0, -3.0)), "column 'vp'"),
        (lambda df: df.assign(mu=np.where(df.index == 2, 3.0, 0.8)), "mu must be in (0, 1.2]"),
        (lambda df: df.assign(ap=df["ap"].where(df.index != 5, np.nan)), "empty value"),
    ],
)
def test_bad_input_exits_2_names_row_and_column_and_writes_nothing(tmp_path, mutate, expected):
    src, dst = tmp_path / "pairs.csv", tmp_path / "metrics.csv"
    mutate(random_pairs(10, seed=1)).to_csv(src, index=False)
    proc = run_cli("--input", str(src), "--output", str(dst))
    assert proc.returncode == 2
    assert expected in proc.stderr
    assert not dst.exists()
    assert list(tmp_path.iterdir()) == [src]  # no temporary file left behind either


def test_non_numeric_cell_names_its_column(tmp_path):
    src, dst = tmp_path / "pairs.csv", tmp_path / "metrics.csv"
    df = random_pairs(5, seed=2).astype(object)
    df.loc[2, "vf"] = "fast"
    df.to_csv(src, index=False)
    proc = run_cli("--input", str(src), "--output", str(dst))
    assert proc.returncode == 2
    assert "row 3 (line 4), column 'vf': 'fast' is not a finite number" in proc.stderr


def test_existing_output_is_untouched_on_bad_input(tmp_path):
    src, dst = tmp_path / "pairs.csv", tmp_path / "metrics.csv"
    dst.write_text("precious\n")
    random_pairs(5).drop(columns=["wf"]).to_csv(src, index=False)
    assert run_cli("--input", str(src), "--output", str(dst)).returncode == 2
    assert dst.read_text() == "precious\n"


def test_bad_option_values_are_refused_with_the_range(tmp_path):
    proc = run_cli("--input", "x.csv", "--output", "y.csv", "--mu", "3")
    assert proc.returncode == 2
    assert "--mu must be in (0, 1.2]" in proc.stderr
    proc = run_cli("--input", str(tmp_path / "none.csv"), "--output", str(tmp_path / "o.csv"))
    assert proc.returncode == 2 and "no such input file" in proc.stderr


def test_a_word_deep_in_a_number_column_is_named_by_row(tmp_path):
    # Far beyond the rows the reader infers column types from: still row and column named.
    src, dst = tmp_path / "pairs.csv", tmp_path / "metrics.csv"
    df = random_pairs(30_000, seed=3).astype(object)
    df.loc[25_000, "ary"] = "n/a"
    df.to_csv(src, index=False)
    proc = run_cli("--input", str(src), "--output", str(dst))
    assert proc.returncode == 2
    assert "row 25001 (line 25002), column 'ary': 'n/a' is not a finite number" in proc.stderr
    assert not dst.exists()


def test_other_columns_pass_through_and_padded_names_are_matched(tmp_path):
    src, dst = tmp_path / "pairs.csv", tmp_path / "metrics.csv"
    pairs = random_pairs(50, seed=4)
    pairs.insert(0, "pair_id", [f"ego-{i}, lane 2" for i in range(50)])  # needs quoting
    pairs = pairs.rename(columns={"xr": " xr", "wp": "wp "})
    pairs.to_csv(src, index=False)
    assert run_cli("--input", str(src), "--output", str(dst)).returncode == 0
    out = pd.read_csv(dst)
    assert out["pair_id"].tolist() == pairs["pair_id"].tolist()
    np.testing.assert_array_equal(out["xr"], pairs[" xr"])  # values read back exactly
    assert out["dca"].notna().all()


HEADER = "xr,yr,vf,vp,af,ap,vry,ary,apy,wf,wp"
ROW = "-20,0,10,15,0,0,0,0,0,1.8,1.8"


@pytest.mark.parametrize(
    "text",
    [f"{HEADER}\n{ROW}\n\n", f"{HEADER}\r\n{ROW}\r\n\r\n", f"{HEADER}\n{ROW}\n\n{ROW}\n"],
    ids=["trailing-blank-line", "crlf", "blank-line-between"],
)
def test_blank_lines_are_skipped(tmp_path, text):
    src, dst = tmp_path / "pairs.csv", tmp_path / "metrics.csv"
    src.write_bytes(text.encode())
    proc = run_cli("--input", str(src), "--output", str(dst))
    assert proc.returncode == 0, proc.stderr
    out = pd.read_csv(dst)
    assert len(out) == text.count(ROW) and (out["ttc"] == np.inf).all()


def test_integers_beyond_64_bits_are_numbers_and_ragged_rows_name_their_line(tmp_path):
    src, dst = tmp_path / "pairs.csv", tmp_path / "metrics.csv"
    src.write_text(f"{HEADER},mu\n{ROW},100000000000000000000000\n")
    proc = run_cli("--input", str(src), "--output", str(dst))
    assert proc.returncode == 2
    assert "column 'mu': 1e+23 is out of range; mu must be in (0, 1.2]" in proc.stderr
    src.write_text(f"{HEADER}\n{ROW}\n{ROW},3,4\n")
    proc = run_cli("--input", str(src), "--output", str(dst))
    assert proc.returncode == 2 and "line 3" in proc.stderr and not dst.exists()
    # A column named twice: which one counts is not guessed.
    src.write_text(f"{HEADER},xr\n{ROW},5\n")
    proc = run_cli("--input", str(src), "--output", str(dst))
    assert proc.returncode == 2 and "'xr' appear more than once" in proc.stderr
    assert not dst.exists()
    # Every row one field longer than the header: no value may move to another column.
    src.write_text(f"{HEADER}\n{ROW},5\n{ROW},5\n")
    proc = run_cli("--input", str(src), "--output", str(dst))
    assert proc.returncode == 2 and "more fields than the header" in proc.stderr
    assert not dst.exists()


@pytest.mark.parametrize("threaded", [False, True])
def test_large_batches_take_the_compiled_kernel_with_the_same_bits(monkeypatch, threaded):
    """From COMPILED_ROWS rows on, the batch goes through service.compiled (in row chunks on
    threads from PARALLEL_ROWS): every output column equals numpy's compute_threat bit for bit,
    the flags included."""
    from service import compiled, threat_io

    n = threat_io.COMPILED_ROWS + 123
    if threaded:
        monkeypatch.setattr(threat_io, "PARALLEL_ROWS", n // 3)
        monkeypatch.setattr(threat_io, "_threads", lambda: 3)
    pairs = random_pairs(n, seed=5)
    cols = {c: pairs[c].to_numpy(copy=True) for c in REQUIRED_COLUMNS}
    cols["xr"][::97] = 0.5  # the leader's rear behind the ego's front: contact now
    cols["vf"][::89] = 0.0
    cols["mu"] = np.full(n, 0.6)
    calls = []
    real = compiled.compute_threat
    monkeypatch.setattr(compiled, "compute_threat", lambda *a: calls.append(1) or real(*a))
    params = ThreatParams(delay_brake_s=0.3)
    out = threat_io.compute_pairs(cols, params)
    assert len(calls) == (3 if threaded else 1)
    expected = compute_threat(*(cols[c] for c in REQUIRED_COLUMNS), params)
    for name in threat_io.OUTPUT_COLUMNS:
        got, want = out[name], getattr(expected, name)
        assert got.tobytes() == np.asarray(want, dtype=np.float64).tobytes(), name
    lim = 0.6 * 9.8
    np.testing.assert_array_equal(out["brake_insufficient"], expected.odca > lim)


def test_an_output_that_cannot_be_a_file_exits_2_before_reading(tmp_path: Path):
    src = tmp_path / "pairs.csv"
    random_pairs(50, seed=3).to_csv(src, index=False)
    (tmp_path / "a_file").write_text("x")
    for out, words in ((tmp_path, "is a folder"), (tmp_path / "a_file" / "m.csv", "not a folder")):
        proc = run_cli("--input", str(src), "--output", str(out))
        assert proc.returncode == 2, proc.stderr
        assert f"--output {out}: " in proc.stderr and words in proc.stderr, proc.stderr
        assert "Traceback" not in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "pairs.csv"]


def test_a_file_there_is_replaced_where_its_folder_is_writable(tmp_path: Path):
    # The output is written beside it and renamed into place: a read-only file is no obstacle.
    import os

    from service.paths import unwritable_file

    old = tmp_path / "m.csv"
    old.write_text("old")
    os.chmod(old, 0o444)
    assert unwritable_file(old) is None
    assert unwritable_file(tmp_path / "new" / "deeper" / "m.csv") is None  # folders made
    assert unwritable_file(Path("m.csv")) is None  # a name in the working folder
    assert "is a folder" in (unwritable_file(tmp_path) or "")
