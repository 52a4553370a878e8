"""FLEETSAFE_ASSIST_* settings: the defaults are the traffic runs' own, bad values are named."""

from __future__ import annotations

import dataclasses

import pytest

from service.assist_config import AssistSettingsError, load_assist_settings, run_config_overrides
from service.traffic import RunConfig


def test_the_default_settings_reproduce_the_run_config_defaults(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    for var in ("AUTO_AVOIDANCE", "ACTIVATION_FACTOR", "LATERAL_MARGIN_M"):
        monkeypatch.delenv(f"FLEETSAFE_ASSIST_{var}", raising=False)
    defaults = {
        f.name: f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        for f in dataclasses.fields(RunConfig)
    }
    overrides = run_config_overrides()
    assert overrides == {k: defaults[k] for k in overrides}


def test_settings_change_what_the_runs_get(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FLEETSAFE_ASSIST_AUTO_AVOIDANCE", "false")
    monkeypatch.setenv("FLEETSAFE_ASSIST_ACTIVATION_FACTOR", "1.2")
    monkeypatch.setenv("FLEETSAFE_ASSIST_LATERAL_MARGIN_M", "0")
    o = run_config_overrides()
    assert o["auto_avoidance"] is False
    assert o["avoidance"].activation_factor == 1.2
    assert o["threat"].lateral_margin_m == 0.0


@pytest.mark.parametrize(
    ("var", "value"),
    [("ACTIVATION_FACTOR", "7"), ("LATERAL_MARGIN_M", "-1"), ("AUTO_AVOIDANCE", "maybe")],
)
def test_bad_values_name_the_variable(
    monkeypatch: pytest.MonkeyPatch, var: str, value: str
) -> None:
    monkeypatch.setenv(f"FLEETSAFE_ASSIST_{var}", value)
    with pytest.raises(AssistSettingsError, match=f"FLEETSAFE_ASSIST_{var}"):
        load_assist_settings()
