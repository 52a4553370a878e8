"""Zenoh access control on loopback: user/password authentication from Zenoh's own
configuration (FLEETSAFE_ZENOH_CONFIG), for the router the service owns and the runs' sessions.

A client with the right credentials receives campaign progress and run samples; one with a
wrong password or none cannot open a session on the router at all.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest
import zenoh

from service import telemetry as tm
from service.topology import free_port

USER, PASSWORD = "fleetsafe", "correct horse battery staple"


def write_config(path: Path, port: int, *, user: str | None, password: str | None,
                 dictionary: Path | None = None) -> Path:  # fmt: skip
    """A Zenoh config file: the router's (with the user dictionary) or a client's."""
    usrpwd: dict[str, str] = {}
    if user is not None and password is not None:
        usrpwd.update(user=user, password=password)
    if dictionary is not None:
        usrpwd["dictionary_file"] = str(dictionary)
    endpoint = [f"tcp/127.0.0.1:{port}"]
    cfg: dict[str, object] = {
        "mode": "client",
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"auth": {"usrpwd": usrpwd}},
    }
    if dictionary is not None:  # the router listens (its mode is set by the hub)
        cfg["listen"] = {"endpoints": endpoint}
    else:
        cfg["connect"] = {"endpoints": endpoint, "timeout_ms": 2000}
    path.write_text(json.dumps(cfg))
    return path


@pytest.fixture
def secured(tmp_path: Path):  # type: ignore[no-untyped-def]
    port = free_port()
    users = tmp_path / "users.txt"
    users.write_text(f"{USER}:{PASSWORD}\n")
    users.chmod(0o600)
    router_cfg = write_config(tmp_path / "router.json5", port, user=USER, password=PASSWORD,
                              dictionary=users)  # fmt: skip
    hub = tm.Hub(tm.TelemetrySettings(zenoh_config=str(router_cfg)))
    assert hub.mode == "router"
    try:
        yield hub, port, tmp_path
    finally:
        hub.close()


def open_client(path: Path) -> zenoh.Session:
    return zenoh.open(zenoh.Config.from_file(str(path)))


def test_a_client_with_the_credentials_receives_progress_and_run_samples(secured) -> None:  # type: ignore[no-untyped-def]
    hub, port, d = secured
    good = write_config(d / "good.json5", port, user=USER, password=PASSWORD)
    got: list[str] = []
    seen = threading.Event()
    with open_client(good) as sub_session:

        def on_sample(s: zenoh.Sample) -> None:
            got.append(str(s.key_expr))
            if any(k.endswith("/step") for k in got) and any(k.endswith("progress") for k in got):
                seen.set()

        sub = sub_session.declare_subscriber("fleetsafe/**", on_sample)
        # A run's session, configured like a worker's (role "run") from the same kind of file.
        run_cfg = tm.zenoh_config(tm.TelemetrySettings(zenoh_config=str(good)), role="run")
        with zenoh.open(run_cfg) as run_session:
            deadline = time.monotonic() + 10
            while not seen.is_set() and time.monotonic() < deadline:
                hub.progress("c1", {"done": 1, "total": 2})
                run_session.put("fleetsafe/c1/r1/step", json.dumps({"t_s": 1.0}))
                seen.wait(0.2)
        sub.undeclare()
    assert seen.is_set(), got
    assert "fleetsafe/c1/progress" in got and "fleetsafe/c1/r1/step" in got


@pytest.mark.parametrize("password", ["wrong password", None])
def test_a_client_without_the_right_password_cannot_open_a_session(secured, password) -> None:  # type: ignore[no-untyped-def]
    _hub, port, d = secured
    bad = write_config(d / "bad.json5", port, user=USER if password else None, password=password)
    t0 = time.monotonic()
    with pytest.raises(zenoh.ZError):
        open_client(bad)
    assert time.monotonic() - t0 < 15
    # The router is unharmed: an authorised client still gets through.
    good = write_config(d / "good.json5", port, user=USER, password=PASSWORD)
    with open_client(good) as s:
        assert s.info.zid() is not None
