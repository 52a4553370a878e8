"""Bad settings stop the start: `fleetsafe serve` (and `fleetsafe campaign run`) with a
malformed FLEETSAFE_DASK_ADDRESS, an unreachable Dask scheduler or an out-of-range
FLEETSAFE_ASSIST_* value exits with code 2 and one line naming the variable and what it accepts,
no traceback (docs/operations.md). Before, a malformed address ended uvicorn's start-up in a
traceback (exit 3), and a bad assist setting started a service whose every run then failed."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from service.settings import SettingsError, load_settings
from service.topology import free_port

ROOT = Path(__file__).resolve().parents[2]
START_LIMIT_S = 20.0
"""A bad setting must stop the start well within this [s] (it takes about a second)."""


@pytest.fixture(autouse=True)
def _no_fleetsafe_env(monkeypatch: pytest.MonkeyPatch) -> None:
    """The tests' settings only (none of the caller's FLEETSAFE_* or config file)."""
    for var in list(os.environ):
        if var.upper().startswith("FLEETSAFE_"):
            monkeypatch.delenv(var)


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.upper().startswith("FLEETSAFE_")}
    # A key given, so the first start prints no created key; no telemetry router; one worker.
    env.update(FLEETSAFE_API_KEYS="settings-start-test-key-0123", FLEETSAFE_TELEMETRY="off",
               FLEETSAFE_WORKERS="1")  # fmt: skip
    env.update(extra)
    return env


def _start(args: list[str], env: dict[str, str]) -> tuple[int, str, float]:
    """Run ``python -m service.cli ARGS``: (exit code, stderr, seconds). A command still running
    after START_LIMIT_S (a service that started anyway) is killed, with its process group."""
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "service.cli", *args], cwd=ROOT, env=env, text=True,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
    )  # fmt: skip
    try:
        _, err = proc.communicate(timeout=START_LIMIT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
        pytest.fail(f"still running after {START_LIMIT_S:g} s: the bad setting was accepted\n{err}")
    return proc.returncode, err, time.monotonic() - t0


def _serve(tmp_path: Path, **env: str) -> tuple[int, str, float]:
    args = ["serve", "--host", "127.0.0.1", "--port", str(free_port()),
            "--data", str(tmp_path / "data")]  # fmt: skip
    return _start(args, _env(**env))


def _one_line(stderr: str) -> str:
    assert "Traceback" not in stderr, stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, stderr
    return lines[0]


# ------------------------------------------------------------------------ fleetsafe serve
@pytest.mark.parametrize("address", ["notanaddress", "tcp://scheduler", "tcp://scheduler:0",
                                     "http://scheduler:8786"])  # fmt: skip
def test_serve_with_a_malformed_dask_address_stops_with_exit_2(tmp_path, address):
    rc, err, took = _serve(tmp_path, FLEETSAFE_DASK_ADDRESS=address)
    line = _one_line(err)
    assert rc == 2, err
    assert took < 10, took
    assert line.startswith("fleetsafe serve: error:"), line
    assert f"FLEETSAFE_DASK_ADDRESS: {address!r} is not a Dask scheduler address" in line
    assert "tcp://HOST:PORT" in line and "PORT from 1 to 65535" in line


def test_serve_where_it_cannot_listen_stops_with_exit_2_before_starting(tmp_path):
    # An unknown host name, an address of no interface here, a port another server holds:
    # one line naming --host/--port, before the workers and the store start.
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        taken = busy.getsockname()[1]
        for host, port, words in (
            ("no-such-host.invalid", free_port(), "this machine can resolve"),
            ("192.0.2.1", free_port(), "cannot listen there"),  # TEST-NET-1: no interface
            ("127.0.0.1", taken, "cannot listen there"),
        ):
            args = ["serve", "--host", host, "--port", str(port), "--data", str(tmp_path / "d")]
            rc, err, took = _start(args, _env())
            line = _one_line(err)
            assert rc == 2 and took < 15, err
            assert line.startswith(f"fleetsafe serve: error: --host {host} --port {port}: ")
            assert words in line, line
    assert not (tmp_path / "d").exists()


def test_serve_with_an_activation_factor_out_of_range_stops_with_exit_2(tmp_path):
    rc, err, took = _serve(tmp_path, FLEETSAFE_ASSIST_ACTIVATION_FACTOR="5")
    line = _one_line(err)
    assert rc == 2, err
    assert took < 10, took
    assert line.startswith("fleetsafe serve: error:"), line
    assert "FLEETSAFE_ASSIST_ACTIVATION_FACTOR" in line and "accepted: 0.1 to 2" in line
    assert "got '5'" in line


def test_serve_with_no_scheduler_at_the_dask_address_stops_with_exit_2(tmp_path):
    # Nothing listens on the port; Dask's connect timeout, shortened here (30 s by default).
    address = f"tcp://127.0.0.1:{free_port()}"
    rc, err, took = _serve(
        tmp_path, FLEETSAFE_DASK_ADDRESS=address, DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT="2s"
    )
    line = _one_line(err)
    assert rc == 2, err
    assert took < 15, took
    assert f"no Dask scheduler answers at FLEETSAFE_DASK_ADDRESS={address}" in line, line


# ---------------------------------------------------------------- fleetsafe campaign run
def test_campaign_run_with_an_activation_factor_out_of_range_stops_with_exit_2(tmp_path):
    spec = tmp_path / "c.toml"
    spec.write_text(
        'name = "bad-assist"\nscenario = "motorway-hazards"\npenetration_rates = [0.5]\n'
        'mu = [0.8]\nvariants = ["auto"]\nseeds = 1\nduration_s = 61.0\n'
    )
    data = tmp_path / "data"
    env = _env(FLEETSAFE_ASSIST_ACTIVATION_FACTOR="5", FLEETSAFE_MAX_ATTEMPTS="1")
    rc, err, _ = _start(["campaign", "run", str(spec), "--workers", "1", "--data", str(data),
                         "--out", str(tmp_path / "out")], env)  # fmt: skip
    line = _one_line(err)
    assert rc == 2, err
    assert "FLEETSAFE_ASSIST_ACTIVATION_FACTOR" in line and "accepted: 0.1 to 2" in line
    assert not (data / "fleetsafe.sqlite3").exists()  # stopped before anything ran


def test_fleetsafe_run_applies_the_assist_settings_and_refuses_bad_ones(tmp_path):
    args = ["run", "paper-ds1", "--variant", "auto", "--penetration", "1", "--pattern", "P3",
            "--json"]  # fmt: skip

    def activations(**env: str) -> int:
        cmd = [sys.executable, "-m", "service.cli", *args]
        proc = subprocess.run(cmd, cwd=ROOT, env=_env(**env), capture_output=True, text=True,
                              timeout=120)  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        return int(json.loads(proc.stdout)["auto_activations"])

    assert activations() > 0
    assert activations(FLEETSAFE_ASSIST_AUTO_AVOIDANCE="false") == 0  # as a campaign's runs
    rc, err, _ = _start(args, _env(FLEETSAFE_ASSIST_ACTIVATION_FACTOR="9"))
    assert rc == 2 and "FLEETSAFE_ASSIST_ACTIVATION_FACTOR" in _one_line(err), err


# --------------------------------------------------------------------------- load_settings
@pytest.mark.parametrize(
    "address",
    ["notanaddress", "tcp://scheduler", "scheduler", "tcp://scheduler:0", "scheduler:65536",
     "tcp://:8786", "http://scheduler:8786", "TCP://scheduler:8786", "tcp://::1:8786",
     "tcp://scheduler:8786/", "inproc://10.0.0.1/123/1"],
)  # fmt: skip
def test_load_settings_refuses_a_malformed_dask_address(monkeypatch, address):
    monkeypatch.setenv("FLEETSAFE_DASK_ADDRESS", address)
    with pytest.raises(SettingsError, match=r"FLEETSAFE_DASK_ADDRESS: .*use tcp://HOST:PORT"):
        load_settings()
    with pytest.raises(SettingsError, match="FLEETSAFE_DASK_ADDRESS"):  # --dask too
        load_settings(dask_address=address)


@pytest.mark.parametrize(
    "address",
    ["tcp://127.0.0.1:8786", "scheduler:8786", "tls://dask.example.org:8786",
     "tcp://[::1]:8786", "ws://dask_scheduler:80", "wss://10.1.2.3:65535"],
)  # fmt: skip
def test_load_settings_accepts_dask_address_forms_without_connecting(monkeypatch, address):
    def no_network(*args: object, **kwargs: object) -> None:
        raise AssertionError("load_settings must not connect or resolve names")

    monkeypatch.setattr(socket.socket, "connect", no_network)
    monkeypatch.setattr(socket, "getaddrinfo", no_network)
    monkeypatch.setenv("FLEETSAFE_DASK_ADDRESS", address)
    assert load_settings().dask_address == address


def test_load_settings_takes_an_empty_dask_address_as_unset(monkeypatch):
    monkeypatch.setenv("FLEETSAFE_DASK_ADDRESS", "")
    assert load_settings().dask_address is None


@pytest.mark.parametrize(
    ("var", "value", "accepted"),
    [("ACTIVATION_FACTOR", "5", "0.1 to 2"), ("ACTIVATION_FACTOR", "0.05", "0.1 to 2"),
     ("ACTIVATION_FACTOR", "high", "0.1 to 2"), ("LATERAL_MARGIN_M", "-1", "0 to 2"),
     ("AUTO_AVOIDANCE", "maybe", None)],
)  # fmt: skip
def test_load_settings_refuses_bad_assist_settings(monkeypatch, var, value, accepted):
    monkeypatch.setenv(f"FLEETSAFE_ASSIST_{var}", value)
    with pytest.raises(SettingsError, match=f"FLEETSAFE_ASSIST_{var}: ") as info:
        load_settings()
    if accepted is not None:
        assert f"(accepted: {accepted}; got {value!r})" in str(info.value)


def test_load_settings_names_every_bad_setting_at_once(monkeypatch):
    monkeypatch.setenv("FLEETSAFE_ASSIST_ACTIVATION_FACTOR", "5")
    monkeypatch.setenv("FLEETSAFE_DASK_ADDRESS", "notanaddress")
    monkeypatch.setenv("FLEETSAFE_MAX_ATTEMPTS", "0")
    with pytest.raises(SettingsError) as info:
        load_settings()
    msg = str(info.value)
    for var in ("FLEETSAFE_ASSIST_ACTIVATION_FACTOR", "FLEETSAFE_DASK_ADDRESS",
                "FLEETSAFE_MAX_ATTEMPTS: Input should be greater than or equal to 1 "
                "(accepted: 1 to 10; got '0')"):  # fmt: skip
        assert var in msg, msg


def test_serve_with_bad_telemetry_settings_stops_with_exit_2(tmp_path):
    # An empty endpoint list had the router listen on nothing, silently: no telemetry at all.
    for env, words in (
        ({"FLEETSAFE_ZENOH_CONNECT": " , "}, "FLEETSAFE_ZENOH_CONNECT: names no endpoint"),
        ({"FLEETSAFE_EVERY_K_STEPS": "0"}, "FLEETSAFE_EVERY_K_STEPS: Input should be"),
    ):
        rc, err, took = _serve(tmp_path, **env)
        line = _one_line(err)
        assert rc == 2 and took < 10, err
        assert line.startswith("fleetsafe serve: error:") and words in line, line


def test_load_settings_accepts_good_assist_settings(monkeypatch):
    monkeypatch.setenv("FLEETSAFE_ASSIST_ACTIVATION_FACTOR", "2")
    monkeypatch.setenv("FLEETSAFE_ASSIST_LATERAL_MARGIN_M", "0")
    monkeypatch.setenv("FLEETSAFE_ASSIST_AUTO_AVOIDANCE", "false")
    load_settings()


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["campaign", "run", "{spec}", "--dask", "notanaddress"], "not a Dask scheduler address"),
        (["campaign", "run", "{spec}", "--out", "{file}"], "exists and is not a folder"),
        (["campaign", "run", "{spec}", "--out", "{file}/out"], "cannot be made"),
        (["threat", "--input", "{spec}", "--output", "{dir}"], "is a folder"),
        (["regress", "regression/nightly.toml", "--baseline",
          "regression/baselines/nightly.json", "--quick", "--history", "{dir}"], "is a folder"),
        (["regress", "regression/nightly.toml", "--baseline", "{dir}", "--quick",
          "--update-baseline"], "--baseline"),
        (["run", "motorway-hazards", "--duration", "65", "--out", "{file}"], "not a folder"),
        (["paper", "numerical", "--out", "{file}"], "exists and is not a folder"),
        (["campaign", "submit", "{binary}"], "can't decode"),
        (["regress", "regression/nightly.toml", "--baseline",
          "regression/baselines/nightly.json", "--quick", "--report", "{file}"], "not a folder"),
        (["regress", "history", "{dir}"], "cannot read it as text"),
        (["regress", "history", "{binary}"], "cannot read it as text"),
        (["regress", "history", "{history}"], "not a history record"),
        (["regress", "{binary}", "--baseline", "x.json"], "not UTF-8 text"),
    ],
)  # fmt: skip
def test_bad_paths_and_options_exit_2_with_one_line_before_any_work(tmp_path, args, words):
    spec = tmp_path / "c.toml"
    spec.write_text('name = "c"\nscenario = "motorway-hazards"\npenetration_rates = [0.5]\n'
                    'mu = [0.8]\nvariants = ["off"]\nseeds = 1\nduration_s = 65\n')  # fmt: skip
    (tmp_path / "file").write_text("")
    (tmp_path / "binary").write_bytes(b"\xff\xfe\x00")
    (tmp_path / "history.jsonl").write_text('{"metrics": {"case": 1}}\n')
    names = {"spec": spec, "file": tmp_path / "file", "binary": tmp_path / "binary",
             "dir": tmp_path, "history": tmp_path / "history.jsonl"}  # fmt: skip
    argv = [a.format(**names) for a in args]
    if argv[0] == "campaign" and argv[1] == "run":
        argv += ["--data", str(tmp_path / "data")]
    rc, err, took = _start(argv, _env())
    line = _one_line(err)
    assert rc == 2 and took < 15, err
    assert words in line, line
    assert not (tmp_path / "data" / "fleetsafe.sqlite3").exists()


def test_campaign_run_takes_its_data_folder_from_the_settings(tmp_path):
    spec = tmp_path / "c.toml"
    spec.write_text('name = "c"\nscenario = "motorway-hazards"\npenetration_rates = [0.5]\n'
                    'mu = [0.8]\nvariants = ["off"]\nseeds = 1\nduration_s = 65\n')  # fmt: skip
    data = tmp_path / "from-settings"
    proc = subprocess.run(
        [sys.executable, "-m", "service.cli", "campaign", "run", str(spec), "--out",
         str(tmp_path / "out")],
        cwd=tmp_path, env={**_env(FLEETSAFE_DATA_DIR=str(data)), "PYTHONPATH": str(ROOT)},
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert (data / "fleetsafe.sqlite3").exists()
    assert not (tmp_path / "fleetsafe-data").exists()
