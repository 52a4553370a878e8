"""FLEETSAFE_ZENOH_ROUTER=external: the endpoint owner joins a router that runs elsewhere (as
the service does with zenohd in docker/compose.yaml) instead of trying to be the router."""

from __future__ import annotations

import json
import logging
import threading
import time

import pytest
import zenoh

from service import telemetry as tm
from service.topology import free_port


def test_an_external_router_is_joined_without_trying_to_listen(
    caplog: pytest.LogCaptureFixture,
) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = tm.Hub(tm.TelemetrySettings(zenoh_connect=endpoint))  # stands in for zenohd
    assert router.mode == "router"
    try:
        with caplog.at_level(logging.WARNING, logger=tm.log.name):
            hub = tm.Hub(tm.TelemetrySettings(zenoh_connect=endpoint, zenoh_router="external"))
        assert hub.mode == "client"
        assert not [r for r in caplog.records if "cannot listen" in r.getMessage()]
        got = threading.Event()
        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"client"')
        cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        with zenoh.open(cfg) as sub_session:
            sub = sub_session.declare_subscriber("fleetsafe/*/progress", lambda s: got.set())
            deadline = time.monotonic() + 10
            while not got.is_set() and time.monotonic() < deadline:
                hub.progress("c1", {"done": 1, "total": 1})
                got.wait(0.2)
            sub.undeclare()
        hub.close()
        assert got.is_set()
    finally:
        router.close()


def test_an_unreachable_external_router_leaves_telemetry_off_with_a_warning(
    caplog: pytest.LogCaptureFixture,
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with caplog.at_level(logging.WARNING, logger=tm.log.name):
        hub = tm.Hub(tm.TelemetrySettings(zenoh_connect=endpoint, zenoh_router="external"))
    assert hub.session is None
    assert any("external router" in r.getMessage() for r in caplog.records)
    hub.progress("c1", {"done": 0})  # publishes nothing, raises nothing
    hub.close()
